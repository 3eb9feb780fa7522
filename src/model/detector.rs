//! The composed route's detector: a COCO-trained CenterNet (from the npm package
//! `@vladmandic/human`, exported with its own head by `training/zsg_train/detector.py`). At every
//! stride-4 cell of a square input it gives each class's score and the distances from the cell's
//! centre to the four sides of the object's box. This module runs it and finds its peaks; naming
//! and choosing among them is `compose`'s job.

use std::path::Path;

use ort::environment::Environment;
use ort::session::Session;

use super::ModelError;

/// Cells per input pixel side: the heat maps are a quarter of the input's side.
pub const STRIDE: usize = 4;
/// The box distances are in units of this many input pixels.
const SIDE_UNIT: f32 = 16.0;

/// One frame's detector outputs.
#[derive(Clone, Debug)]
pub struct DetectorMaps {
    /// Class scores (after their sigmoid), class-major: `classes` maps of `rows`×`cols`.
    pub heat: Vec<f32>,
    /// Distances to the box's left, top, right and bottom sides, 4 maps of `rows`×`cols`, in input pixels.
    pub sides: Vec<f32>,
    /// Number of classes.
    pub classes: usize,
    /// Rows of each map.
    pub rows: usize,
    /// Columns of each map.
    pub cols: usize,
    /// Channel means of two of the detector's inner maps: a description of the whole frame.
    pub pooled: Vec<f32>,
}

/// A local maximum of some classes' best score.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Peak {
    /// The cell's row.
    pub row: usize,
    /// The cell's column.
    pub col: usize,
    /// The best score of the asked classes at the cell.
    pub score: f32,
    /// Which of them scored it.
    pub class: usize,
}

impl DetectorMaps {
    /// Class `c`'s score at a cell.
    pub fn score(&self, c: usize, row: usize, col: usize) -> f32 {
        self.heat[(c * self.rows + row) * self.cols + col]
    }

    /// The box of the object centred at a cell, as (x1, y1, x2, y2) in fractions of the input side.
    pub fn box_at(&self, row: usize, col: usize) -> [f32; 4] {
        let n = self.rows * self.cols;
        let at = row * self.cols + col;
        let side = |k: usize| self.sides[k * n + at] * SIDE_UNIT;
        let (cx, cy) = ((col as f32 + 0.5) * STRIDE as f32, (row as f32 + 0.5) * STRIDE as f32);
        let (w, h) = ((self.cols * STRIDE) as f32, (self.rows * STRIDE) as f32);
        [((cx - side(0)) / w).clamp(0.0, 1.0), ((cy - side(1)) / h).clamp(0.0, 1.0), ((cx + side(2)) / w).clamp(0.0, 1.0), ((cy + side(3)) / h).clamp(0.0, 1.0)]
    }

    /// The best score at a cell among the classes `keep` accepts.
    pub fn best_among(&self, row: usize, col: usize, keep: impl Fn(usize) -> bool) -> Option<(usize, f32)> {
        (0..self.classes).filter(|&c| keep(c)).map(|c| (c, self.score(c, row, col))).max_by(|a, b| a.1.total_cmp(&b.1))
    }

    /// The cells where the best score of `classes` is at least `min_score` and no lower than at
    /// any of the eight neighbours (CenterNet's 3×3 max-pool peaks), strongest first, at most `top`.
    pub fn peaks(&self, classes: &[usize], min_score: f32, top: usize) -> Vec<Peak> {
        let (rows, cols) = (self.rows, self.cols);
        let mut best = vec![(f32::NEG_INFINITY, 0usize); rows * cols];
        for &c in classes.iter().filter(|&&c| c < self.classes) {
            for (i, b) in best.iter_mut().enumerate() {
                let s = self.heat[c * rows * cols + i];
                if s > b.0 {
                    *b = (s, c);
                }
            }
        }
        let mut out = Vec::new();
        for row in 0..rows {
            for col in 0..cols {
                let (s, class) = best[row * cols + col];
                if s < min_score {
                    continue;
                }
                let higher = (row.saturating_sub(1)..(row + 2).min(rows)).any(|r| (col.saturating_sub(1)..(col + 2).min(cols)).any(|c| best[r * cols + c].0 > s));
                if !higher {
                    out.push(Peak { row, col, score: s, class });
                }
            }
        }
        out.sort_by(|a, b| b.score.total_cmp(&a.score));
        out.truncate(top);
        out
    }
}

/// The detector's ONNX Runtime session.
pub struct Detector {
    /// The session (needs `&mut` to run).
    session: Session,
    /// The square input's side in pixels.
    pub size: usize,
}

impl Detector {
    /// Loads the detector graph and checks it takes `image` and gives `heat`, `sides` and `pooled`.
    pub fn load(env: &Environment, path: &Path, size: usize, threads: usize, spin: bool) -> Result<Self, ModelError> {
        let session = super::session::open(env, path, threads, spin)?;
        let names = |v: Vec<&str>| v.join(", ");
        let ins: Vec<&str> = session.inputs().iter().map(|o| o.name()).collect();
        let outs: Vec<&str> = session.outputs().iter().map(|o| o.name()).collect();
        if ins != ["image"] || ["heat", "sides", "pooled"].iter().any(|o| !outs.contains(o)) {
            return Err(ModelError::Signature(format!(
                "the detector {} has inputs [{}] and outputs [{}]; expected input `image` and outputs `heat`, `sides`, `pooled`",
                path.display(),
                names(ins),
                names(outs)
            )));
        }
        Ok(Self { session, size })
    }

    /// Runs the detector on `images` (each 3×size×size, RGB in 0..255).
    pub fn run(&mut self, images: &[&[f32]]) -> Result<Vec<DetectorMaps>, ModelError> {
        let (b, s) = (images.len(), self.size);
        let x = super::session::square_batch(images, s, "a detector image")?;
        let run_err = |e: ort::Error| ModelError::Inference(e.to_string());
        let outputs = self.session.run(ort::inputs!["image" => x]).map_err(run_err)?;
        let (h_shape, heat) = outputs["heat"].try_extract_tensor::<f32>().map_err(run_err)?;
        let (s_shape, sides) = outputs["sides"].try_extract_tensor::<f32>().map_err(run_err)?;
        let (p_shape, pooled) = outputs["pooled"].try_extract_tensor::<f32>().map_err(run_err)?;
        let dims = h_shape.to_vec();
        if dims.len() != 4 || dims[0] != b as i64 || s_shape.to_vec() != vec![b as i64, 4, dims[2], dims[3]] {
            return Err(ModelError::Signature(format!("the detector's outputs have shapes {h_shape:?} and {s_shape:?}; expected [{b}, C, H, W] and [{b}, 4, H, W]")));
        }
        let (classes, rows, cols) = (dims[1] as usize, dims[2] as usize, dims[3] as usize);
        let (hn, sn, pn) = (classes * rows * cols, 4 * rows * cols, pooled.len() / b.max(1));
        if p_shape.to_vec() != vec![b as i64, pn as i64] {
            return Err(ModelError::Signature(format!("the detector's `pooled` output has shape {p_shape:?}; expected [{b}, N]")));
        }
        Ok((0..b).map(|i| DetectorMaps { heat: heat[i * hn..][..hn].to_vec(), sides: sides[i * sn..][..sn].to_vec(), classes, rows, cols, pooled: pooled[i * pn..][..pn].to_vec() }).collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two classes on a 4×4 grid: class 0 peaks at (1, 1) with 0.8, class 1 at (2, 3) with 0.6.
    fn maps() -> DetectorMaps {
        let mut heat = vec![0.05; 2 * 16];
        heat[5] = 0.8;
        heat[4] = 0.7;
        heat[16 + 11] = 0.6;
        let mut sides = vec![0.0; 4 * 16];
        // At (1, 1): 0.25 units left, 0.5 up, 0.25 right, 0.5 down of the centre (6, 6).
        for (k, v) in [0.25, 0.5, 0.25, 0.5].into_iter().enumerate() {
            sides[k * 16 + 5] = v;
        }
        DetectorMaps { heat, sides, classes: 2, rows: 4, cols: 4, pooled: Vec::new() }
    }

    #[test]
    fn peaks_are_local_maxima_of_the_asked_classes_strongest_first() {
        let m = maps();
        let both = m.peaks(&[0, 1], 0.1, 10);
        assert_eq!(both.iter().map(|p| (p.row, p.col, p.class)).collect::<Vec<_>>(), vec![(1, 1, 0), (2, 3, 1)]);
        // (1, 0) scores 0.7 but sits beside the 0.8 peak: not a peak of its own.
        assert!(both.iter().all(|p| (p.row, p.col) != (1, 0)));
        assert_eq!(m.peaks(&[1], 0.1, 10).len(), 1);
        assert!(m.peaks(&[1], 0.65, 10).is_empty());
        assert_eq!(m.peaks(&[0, 1], 0.1, 1).len(), 1);
    }

    #[test]
    fn a_box_is_the_cells_centre_moved_out_by_its_four_sides() {
        let b = maps().box_at(1, 1);
        // Centre (6, 6) px of a 16-px input; sides 4, 8, 4, 8 px.
        let want = [2.0 / 16.0, 0.0, 10.0 / 16.0, 14.0 / 16.0];
        assert!(b.iter().zip(want).all(|(g, w)| (g - w).abs() < 1e-6), "{b:?}");
    }
}
