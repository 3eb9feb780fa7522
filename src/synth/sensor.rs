//! The sensor model: turns the clean render into what a Kinect-class RGB-D camera delivers —
//! RGB with mild blur and noise, depth in millimetres with distance-dependent noise,
//! disparity quantisation and holes at edges, on dark surfaces and on specular highlights.

use super::math::{hash_normal, hash_unit, Vec3};
use super::render::Render;

/// Knobs of the sensor model, drawn per scene.
#[derive(Clone, Copy, Debug)]
pub(crate) struct SensorParams {
    /// Seed for the per-pixel noise.
    pub seed: u32,
    /// Standard deviation of RGB noise in grey levels.
    pub rgb_noise: f32,
    /// Weight of the 3×3 blur mixed into each pixel (0 = sharp).
    pub blur: f32,
    /// Whether depth gets noise and holes (false gives exact ground-truth depth).
    pub depth_noise: bool,
}

/// RGB8 bytes of the frame.
pub(crate) fn rgb8(r: &Render, p: SensorParams) -> Vec<u8> {
    let (w, h) = (r.width as usize, r.height as usize);
    let mut out = vec![0u8; w * h * 3];
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let mut c = r.rgb[i];
            if p.blur > 0.0 {
                let mut sum = Vec3::default();
                for (dx, dy) in [(-1i32, 0i32), (1, 0), (0, -1), (0, 1)] {
                    let (xx, yy) = ((x as i32 + dx).clamp(0, w as i32 - 1) as usize, (y as i32 + dy).clamp(0, h as i32 - 1) as usize);
                    sum = sum + r.rgb[yy * w + xx];
                }
                c = c * (1.0 - p.blur) + sum * (p.blur / 4.0);
            }
            let n = hash_normal(p.seed, i as u32) * p.rgb_noise;
            for (k, v) in [c.x, c.y, c.z].into_iter().enumerate() {
                // Gamma-encode the linear shading for display, then add sensor noise.
                let g = v.max(0.0).powf(1.0 / 2.2) * 255.0 + n;
                out[i * 3 + k] = g.round().clamp(0.0, 255.0) as u8;
            }
        }
    }
    out
}

/// Depth in millimetres (0 = invalid), as a 16UC1 frame.
pub(crate) fn depth_mm(r: &Render, p: SensorParams) -> Vec<u16> {
    let (w, h) = (r.width as usize, r.height as usize);
    let baseline_fx = 0.075 * crate::camera::DEFAULT_FOCAL_640 * (r.width as f32 / 640.0);
    let mut out = vec![0u16; w * h];
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let z = r.depth[i];
            if !(0.3..=6.0).contains(&z) {
                continue;
            }
            if !p.depth_noise {
                out[i] = (z * 1000.0).round() as u16;
                continue;
            }
            let key = i as u32 ^ 0x9e37_79b9;
            let edge = [(1i32, 0i32), (-1, 0), (0, 1), (0, -1)].iter().any(|&(dx, dy)| {
                let (xx, yy) = (x as i32 + dx, y as i32 + dy);
                xx >= 0 && yy >= 0 && xx < w as i32 && yy < h as i32 && (r.depth[yy as usize * w + xx as usize] - z).abs() > 0.03
            });
            let drop = (edge && hash_unit(p.seed, key) < 0.6) || (r.albedo[i] < 0.09 && hash_unit(p.seed ^ 1, key) < 0.6) || (r.highlight[i] > 0.35 && hash_unit(p.seed ^ 2, key) < 0.8);
            if drop {
                continue;
            }
            // Axial noise of a structured-light sensor grows with the square of distance.
            let sigma = 0.0012 + 0.0019 * (z - 0.4).powi(2);
            let noisy = z + hash_normal(p.seed ^ 3, key) * sigma;
            // Disparity is measured in 1/8 pixel steps: quantise in disparity, not depth.
            let disparity = (baseline_fx / noisy * 8.0).round() / 8.0;
            out[i] = (baseline_fx / disparity * 1000.0).round().clamp(0.0, 65_535.0) as u16;
        }
    }
    out
}
