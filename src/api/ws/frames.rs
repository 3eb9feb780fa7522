//! A stream frame's payloads decoded with the stream's depth settings, through the same input
//! decoders as the `POST /ground` form.

use super::protocol::{ChannelOrder, DepthEncoding, Frame, RgbEncoding};
use super::stream::Settings;
use crate::camera::Intrinsics;
use crate::frame::{DepthFrame, RgbFrame};
use crate::input::{self, DecodeCost, InputError};

/// What decoding a frame will cost, from its payloads' headers (raw payloads: their size).
pub(super) fn cost(f: &Frame, max_pixels: u64) -> Result<DecodeCost, InputError> {
    let px = f.width as u64 * f.height as u64;
    let (image_peak, image_held) = match f.rgb_encoding {
        RgbEncoding::Raw => (px * 3, px * 3),
        _ => {
            let h = input::image::header(&f.rgb, max_pixels)?;
            (h.decode_bytes(), h.frame_bytes())
        }
    };
    let depth = match f.depth_encoding {
        DepthEncoding::None => None,
        DepthEncoding::Png16 => Some(input::depth::cost(&f.depth, max_pixels)?),
        DepthEncoding::RawU16 => Some((px * 4, px * 4)),
    };
    Ok(DecodeCost::of(image_peak, image_held, depth))
}

/// A frame's decoded RGB, and its depth with the intrinsics to read it.
pub(super) type Decoded = (RgbFrame, Option<(DepthFrame, Intrinsics)>);

/// Decodes a frame's RGB and depth, and picks the intrinsics to read its depth with.
pub(super) fn decode(f: &Frame, st: &Settings, max_pixels: u64) -> Result<Decoded, InputError> {
    let rgb = match f.rgb_encoding {
        RgbEncoding::Raw => {
            let mut pixels = f.rgb.clone();
            if st.channel_order == ChannelOrder::Bgr {
                pixels.chunks_exact_mut(3).for_each(|p| p.swap(0, 2));
            }
            RgbFrame { width: f.width as u32, height: f.height as u32, pixels, orientation: 1, transparent: false }
        }
        _ => input::image::decode_rgb(&f.rgb, max_pixels)?,
    };
    let depth = match f.depth_encoding {
        DepthEncoding::None => None,
        DepthEncoding::Png16 => Some(input::depth::decode(&f.depth, st.depth_scale, max_pixels)?),
        DepthEncoding::RawU16 => Some(input::depth::decode_raw_u16(&f.depth, f.width as u32, f.height as u32, st.depth_scale)?),
    };
    let depth = match depth {
        Some(d) => {
            let k = input::depth::resolve(&d, rgb.width, rgb.height, st.intrinsics)?;
            Some((d, k))
        }
        None => None,
    };
    Ok((rgb, depth))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn raw(rgb: Vec<u8>) -> Frame {
        Frame { id: 1, timestamp_us: 0, width: 2, height: 1, rgb_encoding: RgbEncoding::Raw, depth_encoding: DepthEncoding::None, rgb, depth: Vec::new() }
    }

    #[test]
    fn a_raw_bgr_frame_is_read_blue_first_and_an_rgb_one_as_sent() {
        let f = raw(vec![10, 20, 30, 40, 50, 60]);
        let mut st = Settings::default();
        assert_eq!(decode(&f, &st, 1 << 20).unwrap().0.pixels, vec![10, 20, 30, 40, 50, 60]);
        st.channel_order = ChannelOrder::Bgr;
        assert_eq!(decode(&f, &st, 1 << 20).unwrap().0.pixels, vec![30, 20, 10, 60, 50, 40]);
    }
}
