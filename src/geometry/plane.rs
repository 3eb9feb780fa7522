//! Plane fitting by RANSAC with a deterministic sampler, so the same frame gives the same cloud.

use crate::hash::hash32;

/// A plane n·x + d = 0 with unit normal n.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plane {
    /// Unit normal.
    pub n: [f32; 3],
    /// Offset.
    pub d: f32,
}

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
pub(crate) fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}
pub(crate) fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

impl Plane {
    /// Through three points, if they are not collinear.
    pub(crate) fn through(a: [f32; 3], b: [f32; 3], c: [f32; 3]) -> Option<Plane> {
        let n = cross(sub(b, a), sub(c, a));
        let len = dot(n, n).sqrt();
        (len > 1e-9).then(|| {
            let n = [n[0] / len, n[1] / len, n[2] / len];
            Plane { n, d: -dot(n, a) }
        })
    }
    /// Signed distance.
    pub fn distance(&self, p: [f32; 3]) -> f32 {
        dot(self.n, p) + self.d
    }
    /// The same plane oriented so the camera (origin) has positive distance.
    pub(crate) fn facing_origin(self) -> Plane {
        if self.d < 0.0 {
            Plane { n: [-self.n[0], -self.n[1], -self.n[2]], d: -self.d }
        } else {
            self
        }
    }
}

/// Least-squares refinement: the plane through the inliers' centroid whose normal is the
/// direction of least variance (power iteration on tr(C)·I − C, started from the RANSAC normal).
pub(crate) fn refine(points: &[[f32; 3]], start: Plane, threshold: f32) -> Plane {
    let inl: Vec<[f32; 3]> = points.iter().copied().filter(|p| start.distance(*p).abs() < threshold).collect();
    if inl.len() < 3 {
        return start;
    }
    let n = inl.len() as f64;
    let mut c = [0f64; 3];
    for p in &inl {
        for k in 0..3 {
            c[k] += p[k] as f64 / n;
        }
    }
    let mut cov = [[0f64; 3]; 3];
    for p in &inl {
        let d = [p[0] as f64 - c[0], p[1] as f64 - c[1], p[2] as f64 - c[2]];
        for (i, row) in cov.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v += d[i] * d[j] / n;
            }
        }
    }
    let tr = cov[0][0] + cov[1][1] + cov[2][2];
    let mut v = [start.n[0] as f64, start.n[1] as f64, start.n[2] as f64];
    for _ in 0..50 {
        let mut w = [0f64; 3];
        for i in 0..3 {
            w[i] = tr * v[i] - (cov[i][0] * v[0] + cov[i][1] * v[1] + cov[i][2] * v[2]);
        }
        let len = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
        if len < 1e-18 {
            return start;
        }
        v = [w[0] / len, w[1] / len, w[2] / len];
    }
    let nrm = [v[0] as f32, v[1] as f32, v[2] as f32];
    let cf = [c[0] as f32, c[1] as f32, c[2] as f32];
    Plane { n: nrm, d: -dot(nrm, cf) }
}

/// The plane with most inliers within `threshold` over `iterations` samples, and its inlier count.
pub(crate) fn ransac(points: &[[f32; 3]], threshold: f32, iterations: u32, seed: u32) -> Option<(Plane, usize)> {
    if points.len() < 3 {
        return None;
    }
    let n = points.len() as u32;
    let mut best: Option<(Plane, usize)> = None;
    for it in 0..iterations {
        let pick = |k: u32| points[(hash32(seed ^ hash32(it * 3 + k)) % n) as usize];
        let Some(pl) = Plane::through(pick(0), pick(1), pick(2)) else { continue };
        let inliers = points.iter().filter(|p| pl.distance(**p).abs() < threshold).count();
        if best.is_none_or(|(_, b)| inliers > b) {
            best = Some((pl, inliers));
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ransac_finds_the_dominant_plane_among_outliers() {
        let mut pts = Vec::new();
        for i in 0..400 {
            let (x, y) = ((i % 20) as f32 * 0.02, (i / 20) as f32 * 0.02);
            pts.push([x, y, 1.0 + 0.5 * x]);
        }
        for i in 0..100 {
            pts.push([i as f32 * 0.003, 0.1, 0.5 + (i % 7) as f32 * 0.01]);
        }
        let (pl, inliers) = ransac(&pts, 0.005, 100, 1).unwrap();
        assert!(inliers >= 400);
        let pl = pl.facing_origin();
        assert!(pl.d > 0.0 && pl.distance([0.1, 0.1, 0.5]) > 0.0, "points nearer the camera are above the plane");
        assert!(pl.distance([0.1, 0.1, 1.05]).abs() < 1e-4);
        // Refinement on noisy points recovers the plane better than any 3-point sample.
        let noisy: Vec<[f32; 3]> = (0..400)
            .map(|i| {
                let (x, y) = ((i % 20) as f32 * 0.02, (i / 20) as f32 * 0.02);
                [x, y, 1.0 + 0.5 * x + if i % 2 == 0 { 0.002 } else { -0.002 }]
            })
            .collect();
        let (raw, _) = ransac(&noisy, 0.006, 50, 3).unwrap();
        let fine = refine(&noisy, raw, 0.006).facing_origin();
        let err = |p: Plane| noisy.iter().map(|q| p.distance([q[0], q[1], 1.0 + 0.5 * q[0]]).abs()).fold(0.0f32, f32::max);
        assert!(err(fine) < 5e-4 && err(fine) <= err(raw.facing_origin()), "refined plane off by {} (raw {})", err(fine), err(raw.facing_origin()));
    }
}
