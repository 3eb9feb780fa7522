//! PLY writer: `binary_little_endian 1.0` (or ASCII) with `float x y z` and `uchar red green
//! blue` per vertex, the property names MeshLab and Open3D read. Non-finite points are dropped.

use super::Cloud;

/// PLY encodings.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PlyFormat {
    /// binary_little_endian 1.0.
    Binary,
    /// ascii 1.0.
    Ascii,
}

/// Serialises a cloud.
pub fn write(cloud: &Cloud, format: PlyFormat) -> Vec<u8> {
    let keep: Vec<usize> = (0..cloud.points.len()).filter(|&i| cloud.points[i].iter().all(|v| v.is_finite())).collect();
    let enc = match format {
        PlyFormat::Binary => "binary_little_endian",
        PlyFormat::Ascii => "ascii",
    };
    let mut out = format!(
        "ply\nformat {enc} 1.0\ncomment zsg-serve object cloud, camera optical frame, metres\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n",
        keep.len()
    )
    .into_bytes();
    for i in keep {
        let (p, c) = (cloud.points[i], cloud.colours[i]);
        match format {
            PlyFormat::Binary => {
                for v in p {
                    out.extend_from_slice(&v.to_le_bytes());
                }
                out.extend_from_slice(&c);
            }
            PlyFormat::Ascii => out.extend_from_slice(format!("{} {} {} {} {} {}\n", p[0], p[1], p[2], c[0], c[1], c[2]).as_bytes()),
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn binary_layout_and_nan_dropping() {
        let c = Cloud { points: vec![[1.0, 2.0, 3.0], [f32::NAN, 0.0, 1.0]], colours: vec![[9, 8, 7], [1, 1, 1]], pixels: vec![0, 1], ..Cloud::default() };
        let b = write(&c, PlyFormat::Binary);
        let header_end = b.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
        let header = std::str::from_utf8(&b[..header_end]).unwrap();
        assert!(header.contains("element vertex 1\n") && header.starts_with("ply\nformat binary_little_endian 1.0\n"));
        assert_eq!(b.len() - header_end, 15);
        assert_eq!(&b[header_end..header_end + 4], &1.0f32.to_le_bytes());
        assert_eq!(&b[header_end + 12..], &[9, 8, 7]);
        let a = String::from_utf8(write(&c, PlyFormat::Ascii)).unwrap();
        assert!(a.ends_with("end_header\n1 2 3 9 8 7\n"));
    }
}
