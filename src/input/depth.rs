//! Depth uploads: a 16-bit PNG (16UC1, units given by `depth_scale`, millimetres by default;
//! 0 = invalid) or a 32-bit float TIFF (32FC1, metres; non-finite = invalid), registered to the
//! RGB frame; and the intrinsics to back-project it with (ROS REP 118 conventions).

use std::io::Cursor;

use image::{DynamicImage, ImageFormat, ImageReader};

use super::InputError;
use crate::dataset::Intrinsics;
use crate::geometry::DepthFrame;

/// The Kinect-like default intrinsics of DESIGN.md (RGB-D Scenes' camera), scaled to a frame.
pub fn default_intrinsics(width: u32, height: u32) -> Intrinsics {
    Intrinsics { fx: 570.3 * width as f32 / 640.0, fy: 570.3 * height as f32 / 480.0, cx: width as f32 / 2.0, cy: height as f32 / 2.0 }
}

fn invalid(msg: impl Into<String>) -> InputError {
    InputError::InvalidDepth(msg.into())
}

/// Decodes a depth image into metres; `scale` is units per metre (None: 1000 for PNG, 1 for TIFF).
pub fn decode(bytes: &[u8], scale: Option<f32>, max_pixels: u64) -> Result<DepthFrame, InputError> {
    if bytes.is_empty() {
        return Err(invalid("the `depth` field is empty (0 bytes)"));
    }
    if bytes.starts_with(b"II*\0") || bytes.starts_with(b"MM\0*") {
        return decode_tiff(bytes, scale.unwrap_or(1.0), max_pixels);
    }
    let reader = ImageReader::new(Cursor::new(bytes)).with_guessed_format().map_err(|e| invalid(e.to_string()))?;
    if reader.format() != Some(ImageFormat::Png) {
        return Err(invalid("depth must be a 16-bit PNG (millimetres) or a 32-bit float TIFF (metres)"));
    }
    let (w, h) = reader.into_dimensions().map_err(|e| invalid(format!("unreadable depth PNG: {e}")))?;
    check_pixels(w, h, max_pixels)?;
    let img = ImageReader::new(Cursor::new(bytes)).with_guessed_format().map_err(|e| invalid(e.to_string()))?.decode().map_err(|e| invalid(format!("unreadable depth PNG: {e}")))?;
    let DynamicImage::ImageLuma16(g) = img else {
        return Err(invalid(format!("the depth PNG is {:?}; send single-channel 16-bit depth (16UC1), e.g. millimetres", img.color())));
    };
    let per_unit = 1.0 / scale.unwrap_or(1000.0);
    Ok(DepthFrame { width: w, height: h, metres: g.into_raw().into_iter().map(|v| if v == 0 { f32::NAN } else { v as f32 * per_unit }).collect() })
}

fn check_pixels(w: u32, h: u32, max_pixels: u64) -> Result<(), InputError> {
    let pixels = w as u64 * h as u64;
    if pixels > max_pixels {
        return Err(InputError::ImageTooLarge { width: w, height: h, pixels, limit: max_pixels });
    }
    Ok(())
}

fn decode_tiff(bytes: &[u8], scale: f32, max_pixels: u64) -> Result<DepthFrame, InputError> {
    use tiff::decoder::{Decoder, DecodingResult, Limits};
    let mut dec = Decoder::new(Cursor::new(bytes)).map_err(|e| invalid(format!("unreadable depth TIFF: {e}")))?;
    let (w, h) = dec.dimensions().map_err(|e| invalid(format!("unreadable depth TIFF: {e}")))?;
    check_pixels(w, h, max_pixels)?;
    let mut limits = Limits::default();
    limits.decoding_buffer_size = (w as usize * h as usize * 4).max(1) + 1024;
    dec = dec.with_limits(limits);
    match dec.colortype().map_err(|e| invalid(e.to_string()))? {
        tiff::ColorType::Gray(32) => {}
        other => return Err(invalid(format!("the depth TIFF is {other:?}; send single-channel 32-bit float metres (32FC1)"))),
    }
    match dec.read_image().map_err(|e| invalid(format!("unreadable depth TIFF: {e}")))? {
        DecodingResult::F32(v) if v.len() == (w * h) as usize => {
            Ok(DepthFrame { width: w, height: h, metres: v.into_iter().map(|z| if z.is_finite() && z > 0.0 { z / scale } else { f32::NAN }).collect() })
        }
        _ => Err(invalid("the depth TIFF is not 32-bit float; send 32FC1 metres")),
    }
}

/// Intrinsics from a ROS-style `camera_info` JSON: `K` or `k`, row-major 3×3.
pub fn from_camera_info(text: &str) -> Result<Intrinsics, InputError> {
    let bad = |p: String| InputError::InvalidField { field: "camera_info", problem: p };
    let v: serde_json::Value = serde_json::from_str(text).map_err(|e| bad(format!("not JSON: {e}")))?;
    let k = v.get("K").or_else(|| v.get("k")).ok_or_else(|| bad("needs a `K` (or `k`) array of 9 numbers, row-major".into()))?;
    let k: Vec<f32> = k.as_array().ok_or_else(|| bad("`K` must be an array".into()))?.iter().filter_map(|x| x.as_f64().map(|f| f as f32)).collect();
    if k.len() != 9 {
        return Err(bad(format!("`K` must hold 9 numbers, found {}", k.len())));
    }
    check(Intrinsics { fx: k[0], fy: k[4], cx: k[2], cy: k[5] }, "camera_info")
}

/// Checks intrinsics for plausibility.
pub fn check(k: Intrinsics, field: &'static str) -> Result<Intrinsics, InputError> {
    let ok = [k.fx, k.fy, k.cx, k.cy].iter().all(|v| v.is_finite()) && k.fx > 0.0 && k.fy > 0.0;
    if ok {
        Ok(k)
    } else {
        Err(InputError::InvalidField { field, problem: format!("focal lengths must be positive and finite, got fx {} fy {}", k.fx, k.fy) })
    }
}

/// Picks the intrinsics for the depth frame: given ones, or the defaults when depth and RGB
/// share a size; a size mismatch without intrinsics is refused.
pub fn resolve(depth: &DepthFrame, rgb_w: u32, rgb_h: u32, given: Option<Intrinsics>) -> Result<Intrinsics, InputError> {
    match given {
        Some(k) => Ok(k),
        None if (depth.width, depth.height) == (rgb_w, rgb_h) => Ok(default_intrinsics(rgb_w, rgb_h)),
        None => Err(InputError::DepthSize { depth: (depth.width, depth.height), image: (rgb_w, rgb_h) }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn png16(w: u32, h: u32, v: u16) -> Vec<u8> {
        let mut out = Vec::new();
        image::ImageBuffer::<image::Luma<u16>, _>::from_pixel(w, h, image::Luma([v])).write_to(&mut Cursor::new(&mut out), ImageFormat::Png).unwrap();
        out
    }

    #[test]
    fn png16_in_millimetres_and_scale() {
        let d = decode(&png16(4, 2, 1500), None, 100).unwrap();
        assert_eq!((d.width, d.height), (4, 2));
        assert!((d.metres[0] - 1.5).abs() < 1e-6);
        let d = decode(&png16(4, 2, 5000), Some(5000.0), 100).unwrap();
        assert!((d.metres[3] - 1.0).abs() < 1e-6);
        assert!(decode(&png16(4, 2, 0), None, 100).unwrap().metres.iter().all(|z| z.is_nan()));
    }

    #[test]
    fn wrong_kinds_of_depth_are_refused() {
        let mut rgb8 = Vec::new();
        image::GrayImage::from_pixel(4, 4, image::Luma([9])).write_to(&mut Cursor::new(&mut rgb8), ImageFormat::Png).unwrap();
        assert!(matches!(decode(&rgb8, None, 100), Err(InputError::InvalidDepth(m)) if m.contains("16-bit")));
        let full = png16(64, 64, 1000);
        assert!(matches!(decode(&full[..full.len() / 2], None, 1 << 20), Err(InputError::InvalidDepth(_))));
        assert!(matches!(decode(b"nope", None, 100), Err(InputError::InvalidDepth(_))));
        assert!(matches!(decode(&png16(20, 20, 1), None, 100), Err(InputError::ImageTooLarge { .. })));
    }

    #[test]
    fn camera_info_k_maps_onto_intrinsics_and_sizes_must_match_without_it() {
        let k = from_camera_info(r#"{"k": [525.0, 0, 319.5, 0, 526.0, 239.5, 0, 0, 1], "width": 640}"#).unwrap();
        assert_eq!(k, Intrinsics { fx: 525.0, fy: 526.0, cx: 319.5, cy: 239.5 });
        assert!(from_camera_info(r#"{"K": [1, 2]}"#).is_err());
        let d = DepthFrame { width: 320, height: 240, metres: vec![1.0; 320 * 240] };
        assert!(matches!(resolve(&d, 640, 480, None), Err(InputError::DepthSize { depth: (320, 240), image: (640, 480) })));
        assert_eq!(resolve(&d, 320, 240, None).unwrap(), default_intrinsics(320, 240));
        assert_eq!(default_intrinsics(320, 240).fx, 285.15);
    }
}
