//! The `multipart/mixed` body of `POST /ground?format=multipart`: the JSON answer and the box's
//! PLY in one response (RFC 2046), so that a robot wanting both pays one inference.

use super::schema::GroundResponse;

/// The body and its Content-Type: the JSON answer as the first part and, when given, the PLY
/// (with its point count) as the second.
pub(crate) fn mixed(json: &GroundResponse, ply: Option<(&[u8], usize)>) -> (Vec<u8>, String) {
    // Answers are plain data (strings, numbers, options): serialising them cannot fail.
    mixed_raw(&serde_json::to_vec(json).unwrap_or_default(), ply)
}

/// [`mixed`] of JSON already written.
fn mixed_raw(json: &[u8], ply: Option<(&[u8], usize)>) -> (Vec<u8>, String) {
    let boundary = boundary(&[json, ply.map_or(&[][..], |(b, _)| b)]);
    let mut body = Vec::with_capacity(json.len() + ply.map_or(0, |(b, _)| b.len()) + 256);
    let mut part = |headers: &str, content: &[u8]| {
        body.extend_from_slice(format!("--{boundary}\r\n{headers}\r\n\r\n").as_bytes());
        body.extend_from_slice(content);
        body.extend_from_slice(b"\r\n");
    };
    part("Content-Type: application/json", json);
    if let Some((bytes, points)) = ply {
        part(&format!("Content-Type: application/x-ply\r\nContent-Disposition: attachment; filename=\"cloud.ply\"\r\nX-Zsg-Points: {points}"), bytes);
    }
    body.extend_from_slice(format!("--{boundary}--\r\n").as_bytes());
    (body, format!("multipart/mixed; boundary={boundary}"))
}

/// A boundary that occurs in none of the parts (a binary PLY may hold any bytes).
fn boundary(parts: &[&[u8]]) -> String {
    let seed = parts.iter().map(|p| p.len() as u32).fold(0x5a5a_5a5a, |h, n| crate::hash::hash32(h ^ n));
    (0u32..)
        .map(|i| format!("zsg-{:08x}{:08x}", crate::hash::hash32(seed.wrapping_add(i)), crate::hash::hash32(!seed ^ i)))
        .find(|b| parts.iter().all(|p| !p.windows(b.len()).any(|w| w == b.as_bytes())))
        .unwrap_or_else(|| unreachable!("a 64-bit boundary absent from the parts exists among 2^32 tries"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_boundary_avoids_every_byte_run_of_the_parts() {
        // The boundary a 40-byte part would get, then a 40-byte part that holds it.
        let first = boundary(&[&[0u8; 40]]);
        let mut holding = first.as_bytes().to_vec();
        holding.resize(40, 0);
        let second = boundary(&[&holding]);
        assert_ne!(first, second);
        assert!(!holding.windows(second.len()).any(|w| w == second.as_bytes()));
    }

    #[test]
    fn the_body_holds_the_json_then_the_ply_between_boundaries() {
        let (body, content_type) = mixed_raw(b"{\"found\":true}", Some((b"ply\nend_header\n", 0)));
        let boundary = content_type.strip_prefix("multipart/mixed; boundary=").unwrap();
        let text = String::from_utf8(body).unwrap();
        let parts: Vec<&str> = text.split(&format!("--{boundary}")).collect();
        assert_eq!(parts.len(), 4, "{text}");
        assert!(parts[1].contains("application/json\r\n\r\n{\"found\":true}\r\n"), "{text}");
        assert!(parts[2].contains("X-Zsg-Points: 0\r\n\r\nply\nend_header\n\r\n"), "{text}");
        assert_eq!(parts[3], "--\r\n");
    }
}
