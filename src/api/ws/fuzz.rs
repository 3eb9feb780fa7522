//! Random-input tests of what a stream client sends: binary frames (random bytes and valid
//! frames with random damage) through the header parser, the cost estimate and the decoders,
//! and control messages (random JSON objects over the protocol's keys) through the parser and
//! the settings update. Nothing may panic; what is accepted must be consistent (payload lengths,
//! decoded sizes within the reserved memory, settings within their limits). See `crate::fuzz`.

use proptest::prelude::*;

use super::frames;
use super::protocol::{parse_frame, Control, HEADER_LEN, MAGIC, VERSION};
use super::stream::{update, Slot};
use crate::fuzz::{damage, damaged};
use crate::input::Limits;

fn header(rgb_code: u8, depth_code: u8, width: u16, height: u16, rgb: &[u8], depth: &[u8]) -> Vec<u8> {
    let mut b = MAGIC.to_vec();
    b.extend_from_slice(&[VERSION, rgb_code, depth_code, 0]);
    b.extend_from_slice(&7u64.to_le_bytes());
    b.extend_from_slice(&1u64.to_le_bytes());
    b.extend_from_slice(&width.to_le_bytes());
    b.extend_from_slice(&height.to_le_bytes());
    b.extend_from_slice(&(rgb.len() as u32).to_le_bytes());
    b.extend_from_slice(&(depth.len() as u32).to_le_bytes());
    b.extend_from_slice(rgb);
    b.extend_from_slice(depth);
    b
}

/// Random bytes, or a frame whose header is right for its payloads, then damaged.
fn frame_bytes() -> impl Strategy<Value = Vec<u8>> {
    let valid = (1u16..12, 1u16..12, 0u8..3, 0u8..3, any::<u8>(), damage()).prop_map(|(w, h, rc, dc, seed, edits)| {
        let px = w as usize * h as usize;
        let rgb = match rc {
            2 => vec![seed; px * 3],
            code => {
                let img = ::image::RgbImage::from_pixel(w as u32, h as u32, ::image::Rgb([seed, 2, 3]));
                let format = if code == 0 { ::image::ImageFormat::Jpeg } else { ::image::ImageFormat::Png };
                let mut out = Vec::new();
                img.write_to(&mut std::io::Cursor::new(&mut out), format).unwrap();
                out
            }
        };
        let depth = match dc {
            0 => Vec::new(),
            1 => {
                let img = ::image::ImageBuffer::<::image::Luma<u16>, _>::from_pixel(w as u32, h as u32, ::image::Luma([seed as u16 * 10]));
                let mut out = Vec::new();
                img.write_to(&mut std::io::Cursor::new(&mut out), ::image::ImageFormat::Png).unwrap();
                out
            }
            _ => vec![seed; px * 2],
        };
        damaged(header(rc, dc, w, h, &rgb, &depth), &edits)
    });
    prop_oneof![prop::collection::vec(any::<u8>(), 0..80), valid]
}

/// A JSON value of any type, for a control message's fields.
fn json_value() -> impl Strategy<Value = serde_json::Value> {
    use serde_json::{json, Value};
    prop_oneof![
        Just(Value::Null),
        any::<bool>().prop_map(Value::Bool),
        any::<i64>().prop_map(|v| json!(v)),
        (-2.0f64..2000.0).prop_map(|v| json!(v)),
        "[ a-z]{0,12}".prop_map(Value::String),
        Just(json!("continuous")),
        Just(json!("on_query")),
        Just(json!("bgr")),
        Just(json!({"fx": 500, "fy": 500, "cx": 320, "cy": 240})),
        (0usize..1500).prop_map(|n| json!("x".repeat(n))),
    ]
}

/// A JSON object over the protocol's keys (and one it does not know), with values of any type.
fn control_text() -> impl Strategy<Value = String> {
    let keys = prop::sample::select(vec!["type", "query", "mode", "top_k", "min_score", "min_confidence", "clahe", "intrinsics", "depth_scale", "clouds", "channel_order", "other"]);
    let kind = prop::sample::select(vec!["config", "query", "frame", ""]);
    (kind, prop::collection::vec((keys, json_value()), 0..6)).prop_map(|(kind, fields)| {
        let mut o = serde_json::Map::new();
        o.insert("type".into(), serde_json::json!(kind));
        for (k, v) in fields {
            o.insert(k.into(), v);
        }
        serde_json::Value::Object(o).to_string()
    })
}

proptest! {
    #![proptest_config(crate::fuzz::config())]

    #[test]
    fn fuzz_stream_frames_parse_decode_or_are_refused_consistently(bytes in frame_bytes()) {
        let Ok(frame) = parse_frame(&bytes) else { return Ok(()) };
        prop_assert_eq!(frame.rgb.len() + frame.depth.len() + HEADER_LEN, bytes.len());
        let max_pixels = 1 << 20;
        let cost = frames::cost(&frame, max_pixels);
        let settings = Slot::default().settings;
        if let Ok((rgb, depth)) = frames::decode(&frame, &settings, max_pixels) {
            prop_assert_eq!(rgb.pixels.len(), rgb.width as usize * rgb.height as usize * 3);
            let cost = cost.unwrap();
            let held = rgb.pixels.len() + depth.as_ref().map_or(0, |(d, _)| d.metres.len() * 4);
            prop_assert!(cost.held >= held as u64 && cost.peak >= cost.held);
        }
    }

    #[test]
    fn fuzz_control_messages_parse_and_apply_or_are_refused_leaving_valid_settings(texts in prop::collection::vec(control_text(), 1..5), calibrated in any::<bool>()) {
        let limits = Limits::default();
        let mut slot = Slot::default();
        for text in texts {
            let Ok(control) = serde_json::from_str::<Control>(&text) else { continue };
            let _ = update(&mut slot, control, calibrated, &limits);
            let st = &slot.settings;
            prop_assert!((1..=limits.top_k).contains(&st.top_k));
            prop_assert!((0.0..=1.0).contains(&st.min_score));
            prop_assert!(st.query.as_ref().is_none_or(|q| !q.trim().is_empty() && q.len() <= limits.query_bytes));
            prop_assert!(calibrated || st.min_confidence.is_none());
        }
    }
}
