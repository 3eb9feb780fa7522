//! Depth uploads: a 16-bit PNG (16UC1, units given by `depth_scale`, millimetres by default;
//! 0 = invalid) or a 32-bit float TIFF (32FC1, metres; non-finite = invalid), registered to the
//! RGB frame; and the intrinsics to back-project it with (ROS REP 118 conventions).

use std::io::Cursor;

use image::{DynamicImage, ImageFormat, ImageReader};

use super::InputError;
use crate::camera::{CameraError, GivenIntrinsics, Intrinsics};
use crate::frame::DepthFrame;

fn invalid(msg: impl Into<String>) -> InputError {
    InputError::InvalidDepth(msg.into())
}

/// Decodes a depth image into metres; `scale` is units per metre (None: 1000 for PNG, 1 for TIFF).
pub fn decode(bytes: &[u8], scale: Option<f32>, max_pixels: u64) -> Result<DepthFrame, InputError> {
    if bytes.is_empty() {
        return Err(invalid("the `depth` field is empty (0 bytes)"));
    }
    if is_tiff(bytes) {
        return decode_tiff(bytes, scale.unwrap_or(1.0), max_pixels);
    }
    let bytes = &*super::image::without_compressed_metadata(bytes);
    let (w, h) = png_size(bytes, max_pixels)?;
    let mut reader = ImageReader::new(Cursor::new(bytes)).with_guessed_format().map_err(|e| invalid(e.to_string()))?;
    reader.limits(super::image::pixel_limits(w, h));
    let img = reader.decode().map_err(|e| invalid(format!("unreadable depth PNG: {e}")))?;
    let DynamicImage::ImageLuma16(g) = img else {
        return Err(invalid(format!("the depth PNG is {:?}; send single-channel 16-bit depth (16UC1), e.g. millimetres", img.color())));
    };
    Ok(from_units(w, h, g.into_raw(), scale))
}

/// Whether the bytes are a TIFF (either byte order).
pub fn is_tiff(bytes: &[u8]) -> bool {
    bytes.starts_with(b"II*\0") || bytes.starts_with(b"MM\0*")
}

/// A depth PNG's size from its header (under the header pass's memory limit), within `max_pixels`.
fn png_size(bytes: &[u8], max_pixels: u64) -> Result<(u32, u32), InputError> {
    let bytes = &*super::image::without_compressed_metadata(bytes);
    let mut reader = ImageReader::new(Cursor::new(bytes)).with_guessed_format().map_err(|e| invalid(e.to_string()))?;
    reader.limits(super::image::header_limits());
    if reader.format() != Some(ImageFormat::Png) {
        return Err(invalid("depth must be a 16-bit PNG (millimetres) or a 32-bit float TIFF (metres)"));
    }
    let (w, h) = reader.into_dimensions().map_err(|e| invalid(format!("unreadable depth PNG: {e}")))?;
    check_pixels(w, h, max_pixels)?;
    Ok((w, h))
}

/// The bytes decoding a depth upload allocates at its peak, and what the decoded frame (metres
/// as `f32`) keeps; read from its header, refusing what [`decode`] would refuse for its size.
pub fn cost(bytes: &[u8], max_pixels: u64) -> Result<(u64, u64), InputError> {
    if bytes.is_empty() {
        return Err(invalid("the `depth` field is empty (0 bytes)"));
    }
    let (w, h) = if is_tiff(bytes) {
        let mut dec = tiff::decoder::Decoder::new(Cursor::new(bytes)).map_err(|e| invalid(format!("unreadable depth TIFF: {e}")))?;
        let (w, h) = dec.dimensions().map_err(|e| invalid(format!("unreadable depth TIFF: {e}")))?;
        check_pixels(w, h, max_pixels)?;
        (w, h)
    } else {
        png_size(bytes, max_pixels)?
    };
    let px = w as u64 * h as u64;
    // A PNG decodes to u16 and then to f32; a TIFF decodes to f32 in one buffer, counted the same.
    Ok((px * (2 + 4), px * 4))
}

/// Raw little-endian u16 depth (a WebSocket frame's payload) of `width`×`height` pixels.
pub fn decode_raw_u16(bytes: &[u8], width: u32, height: u32, scale: Option<f32>) -> Result<DepthFrame, InputError> {
    let need = width as usize * height as usize * 2;
    if bytes.len() != need {
        return Err(invalid(format!("raw u16 depth of {width}×{height} needs {need} bytes, got {}", bytes.len())));
    }
    Ok(from_units(width, height, bytes.chunks_exact(2).map(|c| u16::from_le_bytes([c[0], c[1]])).collect(), scale))
}

/// Depth units per metre when none is given: millimetres, as 16-bit depth cameras write them.
pub const DEFAULT_DEPTH_SCALE: f32 = 1000.0;

/// 16-bit depth units (0 = invalid) to metres; `scale` is units per metre (None: millimetres).
fn from_units(width: u32, height: u32, units: Vec<u16>, scale: Option<f32>) -> DepthFrame {
    let per_unit = 1.0 / scale.unwrap_or(DEFAULT_DEPTH_SCALE);
    DepthFrame { width, height, metres: units.into_iter().map(|v| metres_or_invalid(v as f32 * per_unit)).collect() }
}

/// A depth in metres, or NaN (invalid) for what no sensor measures: zero, negative, non-finite
/// (checked after scaling, which can round a tiny value to zero or a huge one to infinity).
fn metres_or_invalid(z: f32) -> f32 {
    if z.is_finite() && z > 0.0 {
        z
    } else {
        f32::NAN
    }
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
        DecodingResult::F32(v) if v.len() == (w * h) as usize => Ok(DepthFrame { width: w, height: h, metres: v.into_iter().map(|z| metres_or_invalid(z / scale)).collect() }),
        _ => Err(invalid("the depth TIFF is not 32-bit float; send 32FC1 metres")),
    }
}

/// The warning for a `camera_info` whose distortion back-projection does not apply, if it has one.
pub fn distortion_warning(camera_info: &str) -> Option<String> {
    Intrinsics::camera_info_distorts(camera_info)
        .then(|| "camera_info's distortion (D) is not applied: the cloud is back-projected with K alone; rectify the depth frame first for exact points".to_string())
}

/// The warning for a depth frame read with the default camera's intrinsics (none were given).
pub fn default_intrinsics_warning() -> String {
    format!(
        "no intrinsics came with the depth frame, so it was read with a default camera's (fx = fy = {} px at 640×480, scaled to the frame): the cloud's metres are off for any other camera; send fx, fy, cx, cy or camera_info",
        crate::camera::DEFAULT_FOCAL_640
    )
}

/// Intrinsics from a ROS-style `camera_info` JSON field (with the frame size they are for, when it says).
pub fn from_camera_info(text: &str) -> Result<GivenIntrinsics, InputError> {
    Intrinsics::from_camera_info(text).map_err(|e| InputError::InvalidField { field: "camera_info", problem: e.to_string() })
}

/// Intrinsics given in `field`, if they can back-project.
pub fn check(k: Intrinsics, field: &'static str) -> Result<Intrinsics, InputError> {
    k.checked().map_err(|e| InputError::InvalidField { field, problem: e.to_string() })
}

/// The intrinsics to read `depth` with, registered to a `rgb_w`×`rgb_h` image (see [`Intrinsics::for_depth`]).
pub fn resolve(depth: &DepthFrame, rgb_w: u32, rgb_h: u32, given: Option<GivenIntrinsics>) -> Result<Intrinsics, InputError> {
    Intrinsics::for_depth(given, (depth.width, depth.height), (rgb_w, rgb_h)).map_err(|e| match e {
        CameraError::SizeMismatch { depth, image } => InputError::DepthSize { depth, image },
        e @ CameraError::OtherSize { .. } => InputError::InvalidField { field: "camera_info", problem: e.to_string() },
        other => InputError::InvalidField { field: "intrinsics", problem: other.to_string() },
    })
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
    fn raw_u16_depth_must_fill_its_frame() {
        let d = decode_raw_u16(&[0xe8, 0x03, 0, 0], 2, 1, None).unwrap();
        assert!((d.metres[0] - 1.0).abs() < 1e-6 && d.metres[1].is_nan());
        assert!(matches!(decode_raw_u16(&[0xe8, 0x03, 0], 2, 1, None), Err(InputError::InvalidDepth(m)) if m.contains("needs 4 bytes")));
    }

    #[test]
    fn camera_problems_name_their_field_and_sizes_must_match_without_intrinsics() {
        assert!(matches!(from_camera_info(r#"{"K": [1, 2]}"#), Err(InputError::InvalidField { field: "camera_info", .. })));
        assert!(matches!(check(Intrinsics { fx: -1.0, fy: 1.0, cx: 0.0, cy: 0.0 }, "fx"), Err(InputError::InvalidField { field: "fx", .. })));
        let d = DepthFrame { width: 320, height: 240, metres: vec![1.0; 320 * 240] };
        assert!(matches!(resolve(&d, 640, 480, None), Err(InputError::DepthSize { depth: (320, 240), image: (640, 480) })));
    }
}
