//! A stream's `capture` message: the newest frame recorded as a fine-tuning sample with the
//! boxes the client says are right, through the same checks and capture set as `POST /captures`.

use std::io::Cursor;

use super::frames;
use super::protocol::{DepthEncoding, Frame, RgbEncoding};
use super::stream::Settings;
use crate::api::capture::CapturedSample;
use crate::api::error::ApiError;
use crate::api::AppState;
use crate::capture::NewCapture;
use crate::input::{options as check, InputError};

/// Records `frame` with `boxes` and the phrase (`query`, or the stream's) and teaches it; what was stored.
pub(super) async fn capture(app: &AppState, frame: Option<Frame>, st: Settings, query: Option<String>, boxes: Vec<[f32; 4]>) -> Result<CapturedSample, ApiError> {
    let frame = frame.ok_or_else(|| ApiError::OutOfTurn("there is no frame to capture yet: send a frame first, then the capture message".into()))?;
    let query = query.or(st.query.clone()).ok_or(ApiError::NeedsQuery)?;
    check::query(&query, &app.limits)?;
    check::boxes_valid(&boxes)?;
    let max_pixels = app.limits.image_pixels;
    let new = app
        .grounder
        .cpu()
        .run(move || -> Result<(crate::frame::RgbFrame, NewCapture), InputError> {
            let (rgb, depth) = frames::decode(&frame, &st, max_pixels)?;
            check::boxes_within(&boxes, rgb.width, rgb.height)?;
            let (rgb_bytes, rgb_ext) = match frame.rgb_encoding {
                RgbEncoding::Jpeg => (frame.rgb, "jpg"),
                RgbEncoding::Png => (frame.rgb, "png"),
                RgbEncoding::Raw => (png(::image::RgbImage::from_raw(rgb.width, rgb.height, rgb.pixels.clone()))?, "png"),
            };
            let depth_png = match frame.depth_encoding {
                DepthEncoding::None => None,
                DepthEncoding::Png16 => Some(frame.depth),
                DepthEncoding::RawU16 => {
                    let units: Vec<u16> = frame.depth.chunks_exact(2).map(|c| u16::from_le_bytes([c[0], c[1]])).collect();
                    Some(png(::image::ImageBuffer::<::image::Luma<u16>, _>::from_raw(frame.width as u32, frame.height as u32, units))?)
                }
            };
            let (width, height) = (rgb.width, rgb.height);
            Ok((
                rgb,
                NewCapture {
                    rgb: rgb_bytes,
                    rgb_ext,
                    depth_png,
                    depth_scale: st.depth_scale.unwrap_or(crate::input::depth::DEFAULT_DEPTH_SCALE),
                    intrinsics: st.intrinsics.and(depth.map(|(_, k)| k)),
                    width,
                    height,
                    query,
                    boxes,
                },
            ))
        })
        .await
        .map_err(|e| ApiError::Internal(e.to_string()))??;
    let (rgb, new) = new;
    crate::api::capture::record(app, &rgb, new, "a stream").await
}

/// A raw frame (its size already checked by the parser) as PNG.
fn png<P: ::image::PixelWithColorType>(img: Option<::image::ImageBuffer<P, Vec<P::Subpixel>>>) -> Result<Vec<u8>, InputError>
where
    [P::Subpixel]: ::image::EncodableLayout,
{
    let img = img.ok_or_else(|| InputError::InvalidImage("the raw payload does not fill the frame".into()))?;
    let mut out = Vec::new();
    img.write_to(&mut Cursor::new(&mut out), ::image::ImageFormat::Png).map_err(|e| InputError::InvalidImage(e.to_string()))?;
    Ok(out)
}
