//! Bilinear resize of an RGB8 image straight into the model's normalised CHW float tensor (or,
//! where CLAHE follows the resize, to RGB8 and then normalised), with OpenCV `INTER_LINEAR`
//! sampling (pixel centres at +0.5, edge clamping), as in training.

/// Normalisation applied after resizing: `(value / scale − mean) / std` per channel.
#[derive(Clone, Copy, Debug)]
pub struct Normalise {
    /// Divisor bringing 0..255 to the model's range (255 for 0..1).
    pub scale: f32,
    /// Per-channel mean (R, G, B) after scaling.
    pub mean: [f32; 3],
    /// Per-channel standard deviation after scaling.
    pub std: [f32; 3],
}

fn taps(src: usize, dst: usize) -> Vec<(usize, usize, f32)> {
    let scale = src as f32 / dst as f32;
    (0..dst)
        .map(|d| {
            let s = ((d as f32 + 0.5) * scale - 0.5).max(0.0);
            let i0 = (s.floor() as usize).min(src - 1);
            let i1 = (i0 + 1).min(src - 1);
            (i0, i1, s - i0 as f32)
        })
        .collect()
}

/// One source row blended across at the output's columns (interleaved RGB, f32).
fn blend_row(row: &[u8], xs: &[(usize, usize, f32)], out: &mut [f32]) {
    for (o, &(x0, x1, fx)) in out.chunks_exact_mut(3).zip(xs) {
        let (a, b) = (&row[x0 * 3..x0 * 3 + 3], &row[x1 * 3..x1 * 3 + 3]);
        for c in 0..3 {
            o[c] = a[c] as f32 * (1.0 - fx) + b[c] as f32 * fx;
        }
    }
}

/// Bilinear resize: `emit(channel, output index, value)` for every output value (f32, unrounded).
/// Separable: each source row is blended across once however many output rows read it, then
/// the two rows an output row lies between are blended down (the same arithmetic, value for
/// value, as blending the four neighbours at once).
#[inline(always)]
fn resize_each(rgb: &[u8], width: usize, height: usize, out_w: usize, out_h: usize, mut emit: impl FnMut(usize, usize, f32)) {
    let (xs, ys) = (taps(width, out_w), taps(height, out_h));
    let row = |y: usize| &rgb[y * width * 3..][..width * 3];
    // The blended rows held: (source row, values) for the top and the bottom of the output row.
    let (mut top, mut bottom) = ((usize::MAX, vec![0f32; out_w * 3]), (usize::MAX, vec![0f32; out_w * 3]));
    for (oy, &(y0, y1, fy)) in ys.iter().enumerate() {
        if top.0 != y0 {
            if bottom.0 == y0 {
                std::mem::swap(&mut top, &mut bottom);
            } else {
                blend_row(row(y0), &xs, &mut top.1);
                top.0 = y0;
            }
        }
        if bottom.0 != y1 {
            blend_row(row(y1), &xs, &mut bottom.1);
            bottom.0 = y1;
        }
        for (ox, (t, b)) in top.1.chunks_exact(3).zip(bottom.1.chunks_exact(3)).enumerate() {
            for c in 0..3 {
                emit(c, oy * out_w + ox, t[c] * (1.0 - fy) + b[c] * fy);
            }
        }
    }
}

/// Resizes interleaved RGB8 `width`×`height` to `out_w`×`out_h`, normalised, as CHW f32.
pub fn resize_normalise(rgb: &[u8], width: usize, height: usize, out_w: usize, out_h: usize, n: Normalise) -> Vec<f32> {
    let plane = out_w * out_h;
    let mut out = vec![0f32; 3 * plane];
    let (mul, add): (Vec<f32>, Vec<f32>) = (0..3).map(|c| (1.0 / (n.scale * n.std[c]), -n.mean[c] / n.std[c])).unzip();
    resize_each(rgb, width, height, out_w, out_h, |c, i, v| out[c * plane + i] = v * mul[c] + add[c]);
    out
}

/// The box (x1, y1, x2, y2 in pixels) of interleaved RGB8 `width`×`height`, grown on each side
/// by `margin` of its size and clipped to the image (at least one pixel), resized to
/// `side`×`side` and normalised.
pub fn crop_resize_normalise(rgb: &[u8], width: usize, height: usize, b: [f32; 4], margin: f32, side: usize, n: Normalise) -> Vec<f32> {
    let (mx, my) = (margin * (b[2] - b[0]), margin * (b[3] - b[1]));
    let x1 = ((b[0] - mx).floor().max(0.0) as usize).min(width.saturating_sub(1));
    let y1 = ((b[1] - my).floor().max(0.0) as usize).min(height.saturating_sub(1));
    let x2 = ((b[2] + mx).ceil().max(0.0) as usize).clamp(x1 + 1, width);
    let y2 = ((b[3] + my).ceil().max(0.0) as usize).clamp(y1 + 1, height);
    let mut crop = Vec::with_capacity(3 * (x2 - x1) * (y2 - y1));
    for y in y1..y2 {
        crop.extend_from_slice(&rgb[3 * (y * width + x1)..3 * (y * width + x2)]);
    }
    resize_normalise(&crop, x2 - x1, y2 - y1, side, side, n)
}

/// Resizes interleaved RGB8 `width`×`height` to `out_w`×`out_h`, still RGB8 (rounded, as
/// OpenCV's 8-bit resize keeps it): for work that must follow the resize, such as CLAHE at the
/// model's input size.
pub fn resize_rgb8(rgb: &[u8], width: usize, height: usize, out_w: usize, out_h: usize) -> Vec<u8> {
    let mut out = vec![0u8; 3 * out_w * out_h];
    resize_each(rgb, width, height, out_w, out_h, |c, i, v| out[i * 3 + c] = (v + 0.5) as u8);
    out
}

/// Interleaved RGB8 (already at the model's size) → normalised CHW f32.
pub fn normalise(rgb: &[u8], n: Normalise) -> Vec<f32> {
    let plane = rgb.len() / 3;
    let mut out = vec![0f32; 3 * plane];
    for c in 0..3 {
        let (mul, add) = (1.0 / (n.scale * n.std[c]), -n.mean[c] / n.std[c]);
        for (o, px) in out[c * plane..][..plane].iter_mut().zip(rgb.chunks_exact(3)) {
            *o = px[c] as f32 * mul + add;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const RAW: Normalise = Normalise { scale: 1.0, mean: [0.0; 3], std: [1.0; 3] };

    #[test]
    fn halving_averages_pixel_pairs_and_normalisation_applies() {
        // 4×1 image with R = 0, 100, 200, 255 -> 2×1: centres fall between pixel pairs.
        let rgb: Vec<u8> = [0u8, 100, 200, 255].iter().flat_map(|&r| [r, 0, 0]).collect();
        let out = resize_normalise(&rgb, 4, 1, 2, 1, RAW);
        assert_eq!(&out[..2], &[50.0, 227.5]);
        let n = Normalise { scale: 255.0, mean: [0.5, 0.0, 0.0], std: [0.5, 1.0, 1.0] };
        let out = resize_normalise(&rgb, 4, 1, 4, 1, n);
        assert!((out[3] - 1.0).abs() < 1e-6 && (out[0] + 1.0).abs() < 1e-6);
    }

    #[test]
    fn the_8_bit_resize_rounds_what_the_float_one_computes_and_normalise_matches_it() {
        let rgb: Vec<u8> = (0..7 * 5 * 3).map(|i| (i * 37 % 256) as u8).collect();
        let float = resize_normalise(&rgb, 7, 5, 3, 4, RAW);
        let small = resize_rgb8(&rgb, 7, 5, 3, 4);
        let plane = 3 * 4;
        for (i, px) in small.chunks_exact(3).enumerate() {
            for c in 0..3 {
                assert_eq!(px[c], float[c * plane + i].round() as u8, "pixel {i} channel {c}");
            }
        }
        let n = Normalise { scale: 255.0, mean: [0.485, 0.456, 0.406], std: [0.229, 0.224, 0.225] };
        let direct = resize_normalise(&rgb, 3, 4, 3, 4, n);
        let two_step = normalise(&resize_rgb8(&rgb, 3, 4, 3, 4), n);
        assert!(direct.iter().zip(&two_step).all(|(a, b)| (a - b).abs() < 1e-5));
    }

    #[test]
    fn upsampling_clamps_at_the_edges() {
        let rgb = vec![10u8, 20, 30, 50, 60, 70];
        let out = resize_normalise(&rgb, 2, 1, 4, 1, RAW);
        assert_eq!(&out[..4], &[10.0, 20.0, 40.0, 50.0]);
    }

    #[test]
    fn a_crop_holds_its_boxs_pixels_with_the_margin_and_stays_inside_the_image() {
        // 8×4: the left half red, the right half blue.
        let rgb: Vec<u8> = (0..32).flat_map(|i| if i % 8 < 4 { [200, 0, 0] } else { [0, 0, 200] }).collect();
        let raw = Normalise { scale: 1.0, mean: [0.0; 3], std: [1.0; 3] };
        let left = crop_resize_normalise(&rgb, 8, 4, [0.0, 0.0, 3.0, 4.0], 0.1, 2, raw);
        assert_eq!(left.len(), 3 * 2 * 2);
        assert!(left[..4].iter().all(|&v| v == 200.0) && left[8..].iter().all(|&v| v == 0.0), "red only: {left:?}");
        // The margin reaches into the blue half.
        let wide = crop_resize_normalise(&rgb, 8, 4, [0.0, 0.0, 3.5, 4.0], 0.25, 2, raw);
        assert!(wide[8..].iter().any(|&v| v > 0.0));
        // A box outside the image still gives a crop of the right size, from its edge.
        assert_eq!(crop_resize_normalise(&rgb, 8, 4, [20.0, 20.0, 30.0, 30.0], 0.1, 2, raw).len(), 12);
    }
}
