//! RGB ↔ YUV for 8-bit pixels with OpenCV's coefficients (`COLOR_RGB2YUV` / `COLOR_YUV2RGB`),
//! so CLAHE runs on the same luma plane the training pipeline (OpenCV) used.
//!
//! CLAHE changes only Y. Converting back with U and V unchanged adds the same ΔY to R, G and B
//! (the inverse's Y coefficient is 1 for each), so the request path computes Y alone and shifts
//! RGB by ΔY — a third of the work of a full round trip, within 2 levels of OpenCV's 8-bit path
//! (tested below).

/// Splits interleaved RGB8 into Y, U, V planes (OpenCV COLOR_RGB2YUV; the tests' reference).
#[cfg(test)]
pub fn rgb_to_yuv(rgb: &[u8]) -> (Vec<u8>, Vec<u8>, Vec<u8>) {
    let n = rgb.len() / 3;
    let (mut y, mut u, mut v) = (Vec::with_capacity(n), Vec::with_capacity(n), Vec::with_capacity(n));
    for px in rgb.chunks_exact(3) {
        let (r, g, b) = (px[0] as f32, px[1] as f32, px[2] as f32);
        let luma = 0.299 * r + 0.587 * g + 0.114 * b;
        let yy = luma.round().clamp(0.0, 255.0);
        y.push(yy as u8);
        u.push(((b - yy) * 0.492 + 128.0).round().clamp(0.0, 255.0) as u8);
        v.push(((r - yy) * 0.877 + 128.0).round().clamp(0.0, 255.0) as u8);
    }
    (y, u, v)
}

/// The luma plane (Y of YUV), rounded.
pub fn luma(rgb: &[u8]) -> Vec<u8> {
    // 0.299, 0.587, 0.114 in 16.16 fixed point; the sum of the weights is exactly 65536.
    rgb.chunks_exact(3).map(|p| ((19_595 * p[0] as u32 + 38_470 * p[1] as u32 + 7_471 * p[2] as u32 + 32_768) >> 16) as u8).collect()
}

/// Adds each pixel's luma change `new − old` to its R, G and B (the YUV → RGB inverse with U, V held).
pub fn shift_luma(rgb: &mut [u8], old: &[u8], new: &[u8]) {
    for ((px, &o), &n) in rgb.chunks_exact_mut(3).zip(old).zip(new) {
        let d = n as i16 - o as i16;
        for c in px {
            *c = (*c as i16 + d).clamp(0, 255) as u8;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The full inverse, as OpenCV's COLOR_YUV2RGB: the reference the luma shift is checked against.
    fn yuv_to_rgb(y: &[u8], u: &[u8], v: &[u8], out: &mut [u8]) {
        for (i, px) in out.chunks_exact_mut(3).enumerate() {
            let (yy, uu, vv) = (y[i] as f32, u[i] as f32 - 128.0, v[i] as f32 - 128.0);
            px[0] = (yy + 1.140 * vv).round().clamp(0.0, 255.0) as u8;
            px[1] = (yy - 0.395 * uu - 0.581 * vv).round().clamp(0.0, 255.0) as u8;
            px[2] = (yy + 2.032 * uu).round().clamp(0.0, 255.0) as u8;
        }
    }

    #[test]
    fn round_trip_is_within_two_levels_for_in_gamut_colours() {
        // Channels within 60..200 keep U and V inside 0..=255, so nothing clips.
        let rgb: Vec<u8> = (0..3 * 4096).map(|i| 60 + ((i * 37 + i / 3 * 11) % 141) as u8).collect();
        let (y, u, v) = rgb_to_yuv(&rgb);
        let mut back = vec![0u8; rgb.len()];
        yuv_to_rgb(&y, &u, &v, &mut back);
        let worst = rgb.iter().zip(&back).map(|(a, b)| (*a as i32 - *b as i32).abs()).max().unwrap();
        assert!(worst <= 2, "worst {worst}");
        let (y, u, v) = rgb_to_yuv(&[0, 0, 0, 128, 128, 128, 255, 255, 255]);
        assert_eq!((y, u, v), (vec![0, 128, 255], vec![128; 3], vec![128; 3]));
    }

    #[test]
    fn luma_shift_matches_the_full_round_trip_within_two_levels() {
        let rgb: Vec<u8> = (0..3 * 4096).map(|i| 60 + ((i * 37 + i / 3 * 11) % 141) as u8).collect();
        let (y, u, v) = rgb_to_yuv(&rgb);
        assert!(luma(&rgb).iter().zip(&y).all(|(a, b)| (*a as i32 - *b as i32).abs() <= 1));
        // Brighten every luma value by a varying amount, as CLAHE would.
        let y2: Vec<u8> = y.iter().enumerate().map(|(i, v)| v.saturating_add((i % 30) as u8)).collect();
        let mut full = vec![0u8; rgb.len()];
        yuv_to_rgb(&y2, &u, &v, &mut full);
        let mut fast = rgb.clone();
        shift_luma(&mut fast, &y, &y2);
        let worst = full.iter().zip(&fast).map(|(a, b)| (*a as i32 - *b as i32).abs()).max().unwrap();
        assert!(worst <= 2, "worst {worst}");
    }
}
