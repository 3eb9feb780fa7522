//! Contrast Limited Adaptive Histogram Equalisation on an 8-bit plane, following OpenCV's
//! `cv::CLAHE::apply` step for step (tile layout with BORDER_REFLECT_101 padding, integer clip
//! limit, residual redistribution, bilinear LUT interpolation) so that the server's input
//! matches what the model saw in training within ±1 grey level.

/// CLAHE settings: OpenCV's `clipLimit` and `tileGridSize`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize, utoipa::ToSchema)]
pub struct ClaheParams {
    /// Contrast limit relative to a uniform histogram (OpenCV `clipLimit`); 0 disables clipping.
    pub clip_limit: f32,
    /// Tiles across (OpenCV `tileGridSize.width`).
    pub tiles_x: usize,
    /// Tiles down (OpenCV `tileGridSize.height`).
    pub tiles_y: usize,
}

const HIST: usize = 256;

/// `v` (within 0..=255, as a blend of LUT entries is) rounded half to even, as OpenCV rounds:
/// adding and taking away 2^23 leaves the rounding to the FPU, where `round_ties_even` would be
/// a library call per pixel on baseline x86-64.
#[inline]
fn round_u8(v: f32) -> u8 {
    const SHIFT: f32 = 8_388_608.0;
    ((v + SHIFT) - SHIFT) as u8
}

fn reflect101(i: isize, n: usize) -> usize {
    let n = n as isize;
    if n == 1 {
        return 0;
    }
    let mut i = i;
    while i < 0 || i >= n {
        i = if i < 0 { -i } else { 2 * (n - 1) - i };
    }
    i as usize
}

/// Applies CLAHE to `plane` (row-major, `width`×`height`) in place.
pub fn apply(plane: &mut [u8], width: usize, height: usize, p: ClaheParams) {
    let (tx, ty) = (p.tiles_x.max(1), p.tiles_y.max(1));
    if width == 0 || height == 0 {
        return;
    }
    // OpenCV pads on the bottom/right to a multiple of the grid unless both sides divide evenly.
    let (ext_w, ext_h) = if width.is_multiple_of(tx) && height.is_multiple_of(ty) { (width, height) } else { (width + tx - width % tx, height + ty - height % ty) };
    let (tile_w, tile_h) = (ext_w / tx, ext_h / ty);
    let tile_area = (tile_w * tile_h) as f32;
    let clip = if p.clip_limit > 0.0 { ((p.clip_limit * tile_area / HIST as f32) as i64).max(1) } else { 0 };
    let lut_scale = (HIST - 1) as f32 / tile_area;
    let src = plane.to_vec();
    let at = |x: usize, y: usize| -> u8 {
        if x < width && y < height {
            src[y * width + x]
        } else {
            src[reflect101(y as isize, height) * width + reflect101(x as isize, width)]
        }
    };
    let mut luts = vec![0u8; tx * ty * HIST];
    for t_y in 0..ty {
        for t_x in 0..tx {
            let mut hist = [0i64; HIST];
            let (x0, x1) = (t_x * tile_w, (t_x + 1) * tile_w);
            for y in t_y * tile_h..(t_y + 1) * tile_h {
                if y < height && x1 <= width {
                    // Inside the image (every tile but the padded last row and column): a plain slice.
                    for &v in &src[y * width + x0..y * width + x1] {
                        hist[v as usize] += 1;
                    }
                } else {
                    for x in x0..x1 {
                        hist[at(x, y) as usize] += 1;
                    }
                }
            }
            if clip > 0 {
                let mut clipped = 0;
                for h in hist.iter_mut() {
                    if *h > clip {
                        clipped += *h - clip;
                        *h = clip;
                    }
                }
                let batch = clipped / HIST as i64;
                let mut residual = clipped - batch * HIST as i64;
                for h in hist.iter_mut() {
                    *h += batch;
                }
                if residual != 0 {
                    let step = (HIST as i64 / residual).max(1) as usize;
                    let mut i = 0;
                    while i < HIST && residual > 0 {
                        hist[i] += 1;
                        i += step;
                        residual -= 1;
                    }
                }
            }
            let lut = &mut luts[(t_y * tx + t_x) * HIST..][..HIST];
            let mut sum = 0i64;
            for (i, h) in hist.iter().enumerate() {
                sum += h;
                lut[i] = (sum as f32 * lut_scale).round_ties_even().clamp(0.0, 255.0) as u8;
            }
        }
    }
    let (inv_tw, inv_th) = (1.0f32 / tile_w as f32, 1.0f32 / tile_h as f32);
    let cols: Vec<(usize, usize, f32)> = (0..width)
        .map(|x| {
            let txf = x as f32 * inv_tw - 0.5;
            let t1 = txf.floor();
            let xa = txf - t1;
            let (t1, t2) = ((t1 as isize).max(0) as usize, ((t1 as isize + 1) as usize).min(tx - 1));
            (t1 * HIST, t2 * HIST, xa)
        })
        .collect();
    for y in 0..height {
        let tyf = y as f32 * inv_th - 0.5;
        let t1 = tyf.floor();
        let ya = tyf - t1;
        let (ty1, ty2) = ((t1 as isize).max(0) as usize, ((t1 as isize + 1) as usize).min(ty - 1));
        let (row1, row2) = (&luts[ty1 * tx * HIST..][..tx * HIST], &luts[ty2 * tx * HIST..][..tx * HIST]);
        for (x, &(i1, i2, xa)) in cols.iter().enumerate() {
            let v = src[y * width + x] as usize;
            let xa1 = 1.0 - xa;
            let top = row1[i1 + v] as f32 * xa1 + row1[i2 + v] as f32 * xa;
            let bottom = row2[i1 + v] as f32 * xa1 + row2[i2 + v] as f32 * xa;
            plane[y * width + x] = round_u8(top * (1.0 - ya) + bottom * ya);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_flat_plane_stays_nearly_flat_and_a_ramp_gains_contrast() {
        let p = ClaheParams { clip_limit: 2.0, tiles_x: 8, tiles_y: 8 };
        let mut flat = vec![100u8; 64 * 48];
        apply(&mut flat, 64, 48, p);
        let (lo, hi) = (*flat.iter().min().unwrap(), *flat.iter().max().unwrap());
        assert_eq!(lo, hi, "flat input must map to one level");
        // A low-contrast ramp 100..=115 is stretched.
        let mut ramp: Vec<u8> = (0..64 * 48).map(|i| 100 + ((i % 64) / 4) as u8).collect();
        apply(&mut ramp, 64, 48, ClaheParams { clip_limit: 4.0, ..p });
        let spread = *ramp.iter().max().unwrap() as i32 - *ramp.iter().min().unwrap() as i32;
        assert!(spread > 15, "spread {spread}: no contrast gained");
    }

    #[test]
    fn reflect_101_mirrors_without_repeating_the_edge() {
        assert_eq!(reflect101(-1, 5), 1);
        assert_eq!(reflect101(5, 5), 3);
        assert_eq!(reflect101(6, 5), 2);
        assert_eq!(reflect101(3, 1), 0);
    }
}
