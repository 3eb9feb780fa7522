//! The object's mask: the image pixels whose depth pixels its cloud was cut from, as COCO's
//! run-length encoding (what pycocotools, Roboflow and COCO result files read): runs of 0s and
//! 1s alternating, from a run of 0s, down each column in turn, their lengths written in
//! pycocotools' compact string form.

use super::Cloud;

/// A mask in COCO's compressed run-length encoding.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize, utoipa::ToSchema)]
pub struct Rle {
    /// The image's height and width, in that order (as COCO writes them).
    pub size: [u32; 2],
    /// The run lengths in pycocotools' string encoding.
    pub counts: String,
}

/// The image pixels (row-major, `image` = width×height) the cloud's depth pixels cover: each image
/// pixel is the object's when the depth pixel it reads from (as the cloud's colours are read, by
/// scale) is one the cloud kept, or lies in the block a kept grid point stands for.
pub fn pixels(cloud: &Cloud, depth: (u32, u32), image: (u32, u32)) -> Vec<bool> {
    let (dw, dh) = (depth.0 as usize, depth.1 as usize);
    let step = cloud.step.max(1) as usize;
    let mut kept = vec![false; dw * dh];
    for &px in &cloud.pixels {
        let (u, v) = (px as usize % dw, px as usize / dw);
        for y in v..(v + step).min(dh) {
            kept[y * dw + u..y * dw + (u + step).min(dw)].fill(true);
        }
    }
    let (w, h) = (image.0 as usize, image.1 as usize);
    let (sx, sy) = (dw as f32 / w as f32, dh as f32 / h as f32);
    let mut out = vec![false; w * h];
    for y in 0..h {
        let v = (((y as f32 + 0.5) * sy) as usize).min(dh - 1);
        for x in 0..w {
            let u = (((x as f32 + 0.5) * sx) as usize).min(dw - 1);
            out[y * w + x] = kept[v * dw + u];
        }
    }
    out
}

/// The COCO run-length encoding of a row-major `width`×`height` mask.
pub fn encode(mask: &[bool], width: u32, height: u32) -> Rle {
    let (w, h) = (width as usize, height as usize);
    let mut counts: Vec<i64> = Vec::new();
    let (mut current, mut run) = (false, 0i64);
    for x in 0..w {
        for y in 0..h {
            if mask[y * w + x] != current {
                counts.push(run);
                current = !current;
                run = 0;
            }
            run += 1;
        }
    }
    counts.push(run);
    Rle { size: [height, width], counts: compress(&counts) }
}

/// pycocotools' `rleToString`: each count (after the first two, less the count two before it)
/// in 5-bit groups, low first, 0x20 marking that more follow, each offset by 48 into printable ASCII.
fn compress(counts: &[i64]) -> String {
    let mut out = String::new();
    for (i, &c) in counts.iter().enumerate() {
        let mut x = if i > 2 { c - counts[i - 2] } else { c };
        loop {
            let mut group = x & 0x1f;
            x >>= 5;
            let more = if group & 0x10 != 0 { x != -1 } else { x != 0 };
            if more {
                group |= 0x20;
            }
            out.push(char::from(b'0' + group as u8));
            if !more {
                break;
            }
        }
    }
    out
}

/// The run lengths of a compressed encoding (the inverse of [`compress`]), for tests and tools.
pub fn counts(s: &str) -> Vec<i64> {
    let (bytes, mut out, mut i) = (s.as_bytes(), Vec::new(), 0);
    while i < bytes.len() {
        let (mut x, mut k) = (0i64, 0);
        loop {
            let c = (bytes[i] - b'0') as i64;
            i += 1;
            x |= (c & 0x1f) << (5 * k);
            k += 1;
            if c & 0x20 == 0 {
                if c & 0x10 != 0 {
                    x |= -1 << (5 * k);
                }
                break;
            }
        }
        let n = out.len();
        out.push(if n > 2 { x + out[n - 2] } else { x });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runs_go_down_the_columns_from_a_run_of_zeros_and_read_back() {
        // 3×2, row-major: [1 0 1 / 1 1 0]. Column-major: 1 1 | 0 1 | 1 0 → runs 0,2,1,2,1.
        let mask = [true, false, true, true, true, false];
        let rle = encode(&mask, 3, 2);
        assert_eq!(rle.size, [2, 3]);
        assert_eq!(counts(&rle.counts), vec![0, 2, 1, 2, 1]);
        // Long and signed deltas survive the compact form.
        for runs in [vec![0, 5000, 3, 120_000, 7], vec![10, 1, 2000, 1, 1, 40]] {
            assert_eq!(counts(&compress(&runs)), runs);
        }
        // An empty mask is one run of zeros.
        assert_eq!(counts(&encode(&[false; 6], 3, 2).counts), vec![6]);
    }

    #[test]
    fn a_cloud_read_on_a_grid_covers_its_blocks_and_a_smaller_depth_frame_scales_up() {
        let cloud = Cloud { pixels: vec![5], step: 2, ..Cloud::default() };
        // Depth 4×4, the point at (1, 1) standing for (1..3, 1..3).
        let m = pixels(&cloud, (4, 4), (4, 4));
        let on: Vec<usize> = (0..16).filter(|&i| m[i]).collect();
        assert_eq!(on, vec![5, 6, 9, 10]);
        // The same depth frame under an 8×8 image: each depth pixel is 2×2 image pixels.
        let m = pixels(&Cloud { step: 1, ..cloud }, (4, 4), (8, 8));
        let on: Vec<usize> = (0..64).filter(|&i| m[i]).collect();
        assert_eq!(on, vec![18, 19, 26, 27]);
    }
}
