//! RGB ↔ YUV for 8-bit pixels with OpenCV's coefficients (`COLOR_RGB2YUV` / `COLOR_YUV2RGB`),
//! so CLAHE runs on the same luma plane the training pipeline (OpenCV) used.

/// Splits interleaved RGB8 into Y, U, V planes.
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

/// Joins Y, U, V planes back into interleaved RGB8.
pub fn yuv_to_rgb(y: &[u8], u: &[u8], v: &[u8], out: &mut [u8]) {
    for (i, px) in out.chunks_exact_mut(3).enumerate() {
        let (yy, uu, vv) = (y[i] as f32, u[i] as f32 - 128.0, v[i] as f32 - 128.0);
        px[0] = (yy + 1.140 * vv).round().clamp(0.0, 255.0) as u8;
        px[1] = (yy - 0.395 * uu - 0.581 * vv).round().clamp(0.0, 255.0) as u8;
        px[2] = (yy + 2.032 * uu).round().clamp(0.0, 255.0) as u8;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
}
