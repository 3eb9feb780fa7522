//! Geometry: the object's 3-D points from the registered depth frame. Inside a predicted box,
//! back-project valid depth with the intrinsics, remove the supporting plane (RANSAC on a ring
//! of pixels around the box, which is mostly table), and keep the connected depth cluster at the
//! box's centre, rejecting background behind and clutter beside it. Each object's cloud also
//! gives its oriented box and the plane it stands on ([`pose`]) and its mask in the image
//! ([`mask`]). Clouds are written as PLY.

pub mod mask;
pub mod plane;
pub mod ply;
pub mod pose;

use crate::camera::Intrinsics;
use crate::frame::DepthFrame;
use plane::Plane;
use pose::Grasp;

/// The object's points in the camera optical frame (metres) with their colours.
#[derive(Clone, Debug, Default)]
pub struct Cloud {
    /// x, y, z per point.
    pub points: Vec<[f32; 3]>,
    /// RGB per point.
    pub colours: Vec<[u8; 3]>,
    /// Depth-frame pixel index of each point.
    pub pixels: Vec<u32>,
    /// The grid step the box's pixels were read on: each point stands for the step×step block
    /// of depth pixels it opens, which the object's mask covers (1 for all but huge boxes).
    pub step: u32,
    /// The plane fitted to the ring of depth around the box (none when the ring is no plane).
    pub support: Option<Plane>,
    /// The object's oriented box and supporting plane; none for a plural answer's cloud (several
    /// objects have no one box to grasp) or a cloud too small to orient.
    pub grasp: Option<Grasp>,
}

/// Why a box yielded no points.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum NoCloud {
    /// Every depth pixel in the box is invalid.
    #[error("no valid depth inside the box")]
    NoValidDepth,
    /// Everything valid lies on or behind the supporting plane.
    #[error("only the supporting surface is visible inside the box")]
    OnlySupport,
}

/// The depths in metres at which a camera sees the scenes grounding is for: a frame whose median
/// valid depth lies outside was almost surely read in the wrong units.
pub const PLAUSIBLE_DEPTH_M: (f32, f32) = (0.1, 10.0);

/// A warning naming the likely unit mistake when a depth frame's median valid depth lies
/// outside [`PLAUSIBLE_DEPTH_M`] (None when it lies inside, or nothing is valid).
pub fn implausible_units(depth: &DepthFrame) -> Option<String> {
    // Every k-th pixel is enough for a median, and keeps a 4K frame cheap.
    let step = (depth.metres.len() / 65_536).max(1);
    let mut z: Vec<f32> = depth.metres.iter().step_by(step).copied().filter(|v| v.is_finite()).collect();
    if z.is_empty() {
        return None;
    }
    let mid = z.len() / 2;
    let median = *z.select_nth_unstable_by(mid, f32::total_cmp).1;
    let (near, far) = PLAUSIBLE_DEPTH_M;
    if median < near {
        Some(format!(
            "the depth frame's median valid depth is {median:.3} m, nearer than any camera sees a scene ({near}-{far} m): its units are likely wrong. A float TIFF holds metres (leave depth_scale out, or send 1); a 16-bit PNG is read as millimetres unless depth_scale gives its units per metre; a mask or an 8-bit image is not depth"
        ))
    } else if median > far {
        Some(format!(
            "the depth frame's median valid depth is {median:.1} m, farther than the scenes grounding is for ({near}-{far} m): its units are likely wrong. 16-bit millimetres need depth_scale=1000 (the default for a PNG; 1 reads them as metres), other units their count per metre (e.g. 5000 for a TUM-style depth PNG)"
        ))
    } else {
        None
    }
}

/// Axial noise of a Kinect-class sensor at depth z (metres), for distance-aware thresholds.
fn sigma(z: f32) -> f32 {
    0.0012 + 0.0019 * (z - 0.4).powi(2)
}

/// Most depth pixels a cloud is extracted from: a larger box is read on a regular grid (every
/// `step`-th pixel each way), so that one cloud's buffers stay a few megabytes whatever the
/// frame's size (a 4096² frame's full-frame box alone would take hundreds).
pub const MAX_CLOUD_PIXELS: usize = 1 << 18;

/// The grid step that brings a `w`×`h` box within [`MAX_CLOUD_PIXELS`].
pub fn cloud_step(w: usize, h: usize) -> usize {
    let mut step = 1;
    while w.div_ceil(step) * h.div_ceil(step) > MAX_CLOUD_PIXELS {
        step += 1;
    }
    step
}

/// Extracts the object's cloud inside `bbox` (x1, y1, x2, y2 in RGB pixels). `k` are the depth
/// frame's intrinsics; `rgb` (row-major RGB8, `rgb_w`×`rgb_h`) supplies colours. A box of more
/// than [`MAX_CLOUD_PIXELS`] depth pixels is read on the grid of [`cloud_step`].
pub fn extract(depth: &DepthFrame, k: &Intrinsics, rgb: &[u8], rgb_w: u32, rgb_h: u32, bbox: [f32; 4]) -> Result<Cloud, NoCloud> {
    let (dw, dh) = (depth.width as usize, depth.height as usize);
    let (sx, sy) = (dw as f32 / rgb_w as f32, dh as f32 / rgb_h as f32);
    let clampx = |v: f32| (v.max(0.0) as usize).min(dw);
    let clampy = |v: f32| (v.max(0.0) as usize).min(dh);
    let (x0, y0, x1, y1) = (clampx((bbox[0] * sx).floor()), clampy((bbox[1] * sy).floor()), clampx((bbox[2] * sx).ceil()), clampy((bbox[3] * sy).ceil()));
    if x1 <= x0 || y1 <= y0 {
        return Err(NoCloud::NoValidDepth);
    }
    let step = cloud_step(x1 - x0, y1 - y0);
    let z_at = |u: usize, v: usize| {
        let z = depth.metres[v * dw + u];
        (z.is_finite() && z > 0.0).then_some(z)
    };
    // Support plane from a ring around the box.
    let (mx, my) = (((x1 - x0) * 15 / 100).max(6), ((y1 - y0) * 15 / 100).max(6));
    let (rx0, ry0, rx1, ry1) = (x0.saturating_sub(mx), y0.saturating_sub(my), (x1 + mx).min(dw), (y1 + my).min(dh));
    let mut ring = Vec::new();
    for v in (ry0..ry1).step_by(2 * step) {
        for u in (rx0..rx1).step_by(2 * step) {
            let inside = u >= x0 && u < x1 && v >= y0 && v < y1;
            if !inside {
                if let Some(z) = z_at(u, v) {
                    ring.push(k.backproject(u as f32, v as f32, z));
                }
            }
        }
    }
    let support = plane::ransac(&ring, 0.008, 80, 0x5eed).filter(|(_, inliers)| *inliers * 10 >= ring.len() * 3).map(|(p, _)| plane::refine(&ring, p, 0.008).facing_origin());
    // Points above the plane, in a grid (of the box's pixels, or every step-th) so clusters can
    // be grown.
    let (bw, bh) = ((x1 - x0).div_ceil(step), (y1 - y0).div_ceil(step));
    let mut kept = vec![f32::NAN; bw * bh];
    let mut any_valid = false;
    for (gy, v) in (y0..y1).step_by(step).enumerate() {
        for (gx, u) in (x0..x1).step_by(step).enumerate() {
            let Some(z) = z_at(u, v) else { continue };
            any_valid = true;
            let p = k.backproject(u as f32, v as f32, z);
            let above = support.as_ref().is_none_or(|pl: &Plane| pl.distance(p) > (2.5 * sigma(z)).max(0.004));
            if above {
                kept[gy * bw + gx] = z;
            }
        }
    }
    if !any_valid {
        return Err(NoCloud::NoValidDepth);
    }
    let component = central_cluster(&kept, bw, bh).ok_or(NoCloud::OnlySupport)?;
    let mut cloud = Cloud { support, step: step as u32, ..Cloud::default() };
    for i in component {
        let (u, v) = (x0 + (i % bw) * step, y0 + (i / bw) * step);
        let z = kept[i];
        cloud.points.push(k.backproject(u as f32, v as f32, z));
        let (ru, rv) = (((u as f32 + 0.5) / sx) as usize, ((v as f32 + 0.5) / sy) as usize);
        let o = (rv.min(rgb_h as usize - 1) * rgb_w as usize + ru.min(rgb_w as usize - 1)) * 3;
        cloud.colours.push([rgb[o], rgb[o + 1], rgb[o + 2]]);
        cloud.pixels.push((v * dw + u) as u32);
    }
    Ok(cloud)
}

/// The connected cluster (4-neighbours, depth jump below 2 cm + 2 % of z) that covers most of the
/// box's central region; ties go to the larger cluster.
fn central_cluster(z: &[f32], w: usize, h: usize) -> Option<Vec<usize>> {
    let mut label = vec![u32::MAX; z.len()];
    let (cx0, cx1, cy0, cy1) = (w / 4, w - w / 4, h / 4, h - h / 4);
    let mut best: Option<(usize, usize, Vec<usize>)> = None;
    let mut stack = Vec::new();
    let mut next = 0u32;
    for start in 0..z.len() {
        if z[start].is_nan() || label[start] != u32::MAX {
            continue;
        }
        let mut members = Vec::new();
        label[start] = next;
        stack.push(start);
        while let Some(i) = stack.pop() {
            members.push(i);
            let (x, y) = (i % w, i / w);
            let zi = z[i];
            let mut visit = |j: usize| {
                if label[j] == u32::MAX && !z[j].is_nan() && (z[j] - zi).abs() < 0.02 + 0.02 * zi {
                    label[j] = next;
                    stack.push(j);
                }
            };
            if x > 0 {
                visit(i - 1);
            }
            if x + 1 < w {
                visit(i + 1);
            }
            if y > 0 {
                visit(i - w);
            }
            if y + 1 < h {
                visit(i + w);
            }
        }
        next += 1;
        let central = members.iter().filter(|&&i| (cx0..cx1.max(cx0 + 1)).contains(&(i % w)) && (cy0..cy1.max(cy0 + 1)).contains(&(i / w))).count();
        if best.as_ref().is_none_or(|(c, n, _)| (central, members.len()) > (*c, *n)) {
            best = Some((central, members.len(), members));
        }
    }
    best.map(|(_, _, m)| m)
}

/// Clouds for several answers of one frame. An answer is one box, or the objects' boxes of a
/// plural answer, whose cloud is their clouds together (one cluster per object: the union box's
/// centre may well be empty table between them).
/// A single object's cloud carries its grasp geometry.
pub fn clouds(depth: &DepthFrame, k: &Intrinsics, rgb: &[u8], rgb_w: u32, rgb_h: u32, answers: impl Iterator<Item = Vec<[f32; 4]>>) -> Vec<Result<Cloud, NoCloud>> {
    answers
        .map(|parts| match parts.as_slice() {
            [one] => extract(depth, k, rgb, rgb_w, rgb_h, *one).map(with_grasp),
            _ => merged(parts.into_iter().map(|b| extract(depth, k, rgb, rgb_w, rgb_h, b))),
        })
        .collect()
}

/// The cloud with its oriented box and supporting plane.
pub fn with_grasp(mut cloud: Cloud) -> Cloud {
    cloud.grasp = pose::grasp(&cloud.points, cloud.support.as_ref());
    cloud
}

/// The points of every part that has some (each pixel once); the first part's error if none has.
fn merged(parts: impl Iterator<Item = Result<Cloud, NoCloud>>) -> Result<Cloud, NoCloud> {
    let (mut out, mut first_error, mut any) = (Cloud::default(), None, false);
    let mut seen = std::collections::HashSet::new();
    for part in parts {
        match part {
            Ok(c) => {
                any = true;
                out.step = out.step.max(c.step);
                for ((p, col), px) in c.points.into_iter().zip(c.colours).zip(c.pixels) {
                    if seen.insert(px) {
                        out.points.push(p);
                        out.colours.push(col);
                        out.pixels.push(px);
                    }
                }
            }
            Err(e) => {
                first_error.get_or_insert(e);
            }
        }
    }
    match (any, first_error) {
        (false, Some(e)) => Err(e),
        _ => Ok(out),
    }
}

/// Centroid, minimum and maximum of a cloud.
pub fn summary(c: &Cloud) -> ([f32; 3], [f32; 3], [f32; 3]) {
    let n = c.points.len().max(1) as f32;
    let mut sum = [0f32; 3];
    let (mut lo, mut hi) = ([f32::MAX; 3], [f32::MIN; 3]);
    for p in &c.points {
        for k in 0..3 {
            sum[k] += p[k];
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    ([sum[0] / n, sum[1] / n, sum[2] / n], lo, hi)
}
