//! Bilinear resize of an RGB8 image straight into the model's normalised CHW float tensor, with
//! OpenCV `INTER_LINEAR` sampling (pixel centres at +0.5, edge clamping), as in training.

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

/// Resizes interleaved RGB8 `width`×`height` to `out_w`×`out_h`, normalised, as CHW f32.
pub fn resize_normalise(rgb: &[u8], width: usize, height: usize, out_w: usize, out_h: usize, n: Normalise) -> Vec<f32> {
    let (xs, ys) = (taps(width, out_w), taps(height, out_h));
    let plane = out_w * out_h;
    let mut out = vec![0f32; 3 * plane];
    let (mul, add): (Vec<f32>, Vec<f32>) = (0..3).map(|c| (1.0 / (n.scale * n.std[c]), -n.mean[c] / n.std[c])).unzip();
    for (oy, &(y0, y1, fy)) in ys.iter().enumerate() {
        let (r0, r1) = (&rgb[y0 * width * 3..][..width * 3], &rgb[y1 * width * 3..][..width * 3]);
        for (ox, &(x0, x1, fx)) in xs.iter().enumerate() {
            for c in 0..3 {
                let top = r0[x0 * 3 + c] as f32 * (1.0 - fx) + r0[x1 * 3 + c] as f32 * fx;
                let bottom = r1[x0 * 3 + c] as f32 * (1.0 - fx) + r1[x1 * 3 + c] as f32 * fx;
                out[c * plane + oy * out_w + ox] = (top * (1.0 - fy) + bottom * fy) * mul[c] + add[c];
            }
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
    fn upsampling_clamps_at_the_edges() {
        let rgb = vec![10u8, 20, 30, 50, 60, 70];
        let out = resize_normalise(&rgb, 2, 1, 4, 1, RAW);
        assert_eq!(&out[..4], &[10.0, 20.0, 40.0, 50.0]);
    }
}
