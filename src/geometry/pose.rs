//! Grasp geometry from an object's cloud: its oriented 3-D box and the plane it stands on.
//!
//! With a supporting plane the box's up axis is the plane's normal (a mug standing on a table
//! is upright whatever the camera's tilt), its yaw the angle of the smallest rectangle holding
//! the points seen from above, and its height the object's top above the plane. Without one
//! the box follows the points' principal axes. Both read a thinned cloud after an outlier
//! filter, so pixels flying off the object's silhouette neither tilt nor swell it.

use super::plane::{cross, dot, Plane};

/// An oriented bounding box in the camera optical frame (metres).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OrientedBox {
    /// Centre of the box.
    pub centre: [f32; 3],
    /// Full lengths along the box's own x, y and z axes.
    pub extents: [f32; 3],
    /// The box's axes as a unit quaternion (x, y, z, w): its columns are the box's x, y and z
    /// axes in the camera frame.
    pub rotation: [f32; 4],
}

/// The surface the object stands on, as the ring of depth around its box shows it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Support {
    /// Unit normal n of the plane n·p + offset = 0, pointing up (to the camera's side).
    pub normal: [f32; 3],
    /// The plane's offset (the camera's distance from it, metres).
    pub offset: f32,
    /// How high the object's top stands above the plane (metres).
    pub height: f32,
}

/// What a grasp planner needs of one object.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Grasp {
    /// The object's oriented box.
    pub oriented_box: OrientedBox,
    /// The plane the object stands on, when one was found around it.
    pub support: Option<Support>,
}

/// Points the box is computed from; a larger cloud is thinned evenly (its shape does not change,
/// and the cost of an answer stays below a millisecond whatever the box's size).
const MAX_POINTS: usize = 4096;

/// The outlier filter ranks points by their distance from the cloud's median point and cuts
/// at the first gap wider than this share of the median distance (or than [`MIN_GAP_M`]) beyond
/// the median: an object's surface is sampled densely, so its points' distances run on without
/// gaps, and a pixel flying far behind or beside it stands apart.
const GAP_SHARE: f32 = 0.25;

/// The smallest gap that cuts (metres): a few pixels' spacing on a near object.
const MIN_GAP_M: f32 = 0.01;

/// Share of the heights ignored at the top: the object's top is where the highest points lie
/// but for a few that noise lifts.
const TOP_TRIM: f32 = 0.02;

/// Lowest visible points within this of the plane mean the object stands on it, and its box
/// reaches down to the plane (the camera cannot see where an object meets the table).
const STANDING_M: f32 = 0.02;

/// The oriented box of `points` (and, with `support`, the plane it stands on); None for fewer
/// than four points.
pub fn grasp(points: &[[f32; 3]], support: Option<&Plane>) -> Option<Grasp> {
    let step = points.len().div_ceil(MAX_POINTS).max(1);
    let thinned: Vec<[f32; 3]> = points.iter().step_by(step).copied().collect();
    let kept = inliers(&thinned);
    if kept.len() < 4 {
        return None;
    }
    Some(match support {
        Some(plane) => standing(&kept, plane),
        None => Grasp { oriented_box: principal(&kept), support: None },
    })
}

/// The points on the near side of the first wide gap in their distances from the median point.
fn inliers(points: &[[f32; 3]]) -> Vec<[f32; 3]> {
    if points.len() < 8 {
        return points.to_vec();
    }
    let centre = [0, 1, 2].map(|k| median(points.iter().map(|p| p[k]).collect()));
    let dist: Vec<f32> = points.iter().map(|p| norm(sub(*p, centre))).collect();
    let mut sorted = dist.clone();
    sorted.sort_unstable_by(f32::total_cmp);
    let mid = sorted[sorted.len() / 2];
    let gap = (GAP_SHARE * mid).max(MIN_GAP_M);
    let limit = sorted[sorted.len() / 2..].windows(2).find(|w| w[1] - w[0] > gap).map_or(f32::INFINITY, |w| w[0]);
    points.iter().zip(&dist).filter(|(_, d)| **d <= limit).map(|(p, _)| *p).collect()
}

/// The box of an object on `plane`: z up along the normal, x along the longer side of the
/// smallest rectangle that holds the points projected onto the plane.
fn standing(points: &[[f32; 3]], plane: &Plane) -> Grasp {
    let up = plane.n;
    // Horizontal axes: the camera's x made horizontal (the optical axis when x is vertical).
    let e1 = horizontal(up, [1.0, 0.0, 0.0]).or_else(|| horizontal(up, [0.0, 0.0, 1.0])).unwrap_or([1.0, 0.0, 0.0]);
    let e2 = cross(up, e1);
    let flat: Vec<[f32; 2]> = points.iter().map(|p| [dot(e1, *p), dot(e2, *p)]).collect();
    let mut heights: Vec<f32> = points.iter().map(|p| plane.distance(*p)).collect();
    let top_at = ((heights.len() - 1) as f32 * (1.0 - TOP_TRIM)).round() as usize;
    let top = *heights.select_nth_unstable_by(top_at, f32::total_cmp).1;
    let lowest = heights.iter().copied().fold(f32::INFINITY, f32::min);
    let bottom = if lowest < STANDING_M { 0.0 } else { lowest };
    let top = top.max(bottom + 1e-3);

    let (angle, lo, hi) = smallest_rectangle(&flat);
    let (c, s) = (angle.cos(), angle.sin());
    let mut ax = [c * e1[0] + s * e2[0], c * e1[1] + s * e2[1], c * e1[2] + s * e2[2]];
    let mut ay = cross(up, ax);
    let (mut ex, mut ey) = (hi[0] - lo[0], hi[1] - lo[1]);
    let (mid_u, mid_v) = ((lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0);
    // The rectangle's centre back in the plane's coordinates (u along ax, v along ay).
    let (a, b) = (c * mid_u - s * mid_v, s * mid_u + c * mid_v);
    if ey > ex {
        (ex, ey) = (ey, ex);
        (ax, ay) = (ay, ax.map(|v| -v));
    }
    let t = (bottom + top) / 2.0 - plane.d;
    let centre = [0, 1, 2].map(|k| a * e1[k] + b * e2[k] + t * up[k]);
    Grasp { oriented_box: OrientedBox { centre, extents: [ex, ey, top - bottom], rotation: quaternion(ax, ay, up) }, support: Some(Support { normal: up, offset: plane.d, height: top }) }
}

/// `v` with its component along `up` removed, normalised; None when `v` is (nearly) vertical.
fn horizontal(up: [f32; 3], v: [f32; 3]) -> Option<[f32; 3]> {
    let along = dot(up, v);
    let h = sub(v, up.map(|u| u * along));
    let len = norm(h);
    (len > 0.3).then(|| h.map(|x| x / len))
}

/// The angle (radians, in [0, π/2)) of the smallest-area rectangle holding `flat`, and that
/// rectangle's corners in its own axes: a coarse sweep, then a fine one around the best angle.
fn smallest_rectangle(flat: &[[f32; 2]]) -> (f32, [f32; 2], [f32; 2]) {
    let span = |angle: f32| {
        let (c, s) = (angle.cos(), angle.sin());
        let (mut lo, mut hi) = ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]);
        for p in flat {
            let (u, v) = (c * p[0] + s * p[1], -s * p[0] + c * p[1]);
            lo = [lo[0].min(u), lo[1].min(v)];
            hi = [hi[0].max(u), hi[1].max(v)];
        }
        ((hi[0] - lo[0]) * (hi[1] - lo[1]), lo, hi)
    };
    let degrees = |d: f32| d.to_radians();
    let best_of = |angles: &mut dyn Iterator<Item = f32>| angles.map(|a| (a, span(a))).min_by(|x, y| x.1 .0.total_cmp(&y.1 .0));
    let Some((coarse, _)) = best_of(&mut (0..18).map(|k| degrees(5.0 * k as f32))) else { return (0.0, [0.0; 2], [0.0; 2]) };
    let Some((fine, (_, lo, hi))) = best_of(&mut (-5..=5).map(|k| coarse + degrees(0.5 * k as f32))) else { return (0.0, [0.0; 2], [0.0; 2]) };
    (fine, lo, hi)
}

/// The box along the points' principal axes (x the direction of most spread), for a cloud with
/// no plane under it.
fn principal(points: &[[f32; 3]]) -> OrientedBox {
    let n = points.len() as f64;
    let mean = [0, 1, 2].map(|k| points.iter().map(|p| p[k] as f64).sum::<f64>() / n);
    let mut cov = [[0f64; 3]; 3];
    for p in points {
        let d = [0, 1, 2].map(|k| p[k] as f64 - mean[k]);
        for (i, row) in cov.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v += d[i] * d[j] / n;
            }
        }
    }
    let axes = eigenvectors(cov);
    let ax = axes[0].map(|v| v as f32);
    let ay = axes[1].map(|v| v as f32);
    let az = cross(ax, ay);
    let frame = [ax, ay, az];
    let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
    for p in points {
        for k in 0..3 {
            let u = dot(frame[k], *p);
            lo[k] = lo[k].min(u);
            hi[k] = hi[k].max(u);
        }
    }
    let mid = [0, 1, 2].map(|k| (lo[k] + hi[k]) / 2.0);
    let centre = [0, 1, 2].map(|k| mid[0] * ax[k] + mid[1] * ay[k] + mid[2] * az[k]);
    OrientedBox { centre, extents: [0, 1, 2].map(|k| hi[k] - lo[k]), rotation: quaternion(ax, ay, az) }
}

/// Unit eigenvectors of a symmetric 3×3 matrix, by decreasing eigenvalue (cyclic Jacobi).
fn eigenvectors(mut a: [[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let mut v = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    for _ in 0..32 {
        let off = a[0][1].abs() + a[0][2].abs() + a[1][2].abs();
        if off < 1e-18 {
            break;
        }
        for (p, q) in [(0, 1), (0, 2), (1, 2)] {
            if a[p][q].abs() < 1e-30 {
                continue;
            }
            let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
            let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
            let (c, s) = (1.0 / (t * t + 1.0).sqrt(), t / (t * t + 1.0).sqrt());
            for row in a.iter_mut() {
                let (akp, akq) = (row[p], row[q]);
                row[p] = c * akp - s * akq;
                row[q] = s * akp + c * akq;
            }
            let (rp, rq) = (a[p], a[q]);
            a[p] = [0, 1, 2].map(|k| c * rp[k] - s * rq[k]);
            a[q] = [0, 1, 2].map(|k| s * rp[k] + c * rq[k]);
            for row in v.iter_mut() {
                let (vp, vq) = (row[p], row[q]);
                row[p] = c * vp - s * vq;
                row[q] = s * vp + c * vq;
            }
        }
    }
    let mut order = [0, 1, 2];
    order.sort_by(|&i, &j| a[j][j].total_cmp(&a[i][i]));
    order.map(|c| [v[0][c], v[1][c], v[2][c]])
}

/// The unit quaternion (x, y, z, w) of the rotation whose columns are `x`, `y`, `z`.
pub fn quaternion(x: [f32; 3], y: [f32; 3], z: [f32; 3]) -> [f32; 4] {
    let (m00, m11, m22) = (x[0], y[1], z[2]);
    let trace = m00 + m11 + m22;
    let q = if trace > 0.0 {
        let s = (trace + 1.0).sqrt() * 2.0;
        [(y[2] - z[1]) / s, (z[0] - x[2]) / s, (x[1] - y[0]) / s, s / 4.0]
    } else if m00 > m11 && m00 > m22 {
        let s = (1.0 + m00 - m11 - m22).sqrt() * 2.0;
        [s / 4.0, (y[0] + x[1]) / s, (z[0] + x[2]) / s, (y[2] - z[1]) / s]
    } else if m11 > m22 {
        let s = (1.0 + m11 - m00 - m22).sqrt() * 2.0;
        [(y[0] + x[1]) / s, s / 4.0, (z[1] + y[2]) / s, (z[0] - x[2]) / s]
    } else {
        let s = (1.0 + m22 - m00 - m11).sqrt() * 2.0;
        [(z[0] + x[2]) / s, (z[1] + y[2]) / s, s / 4.0, (x[1] - y[0]) / s]
    };
    let len = q.iter().map(|v| v * v).sum::<f32>().sqrt();
    q.map(|v| v / len)
}

/// The rotation's columns (x, y, z axes) from a unit quaternion (x, y, z, w).
pub fn axes(q: [f32; 4]) -> [[f32; 3]; 3] {
    let [x, y, z, w] = q;
    [
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + z * w), 2.0 * (x * z - y * w)],
        [2.0 * (x * y - z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z + x * w)],
        [2.0 * (x * z + y * w), 2.0 * (y * z - x * w), 1.0 - 2.0 * (x * x + y * y)],
    ]
}

fn median(mut v: Vec<f32>) -> f32 {
    let mid = v.len() / 2;
    *v.select_nth_unstable_by(mid, f32::total_cmp).1
}

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn norm(a: [f32; 3]) -> f32 {
    dot(a, a).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The visible surface (top and the two faces towards a camera at the origin) of a box of
    /// `size` standing on the plane y = 0.5 (camera optical frame: y down), yawed by `yaw`
    /// about the plane's normal, centred below (x, z).
    fn seen_box(size: [f32; 3], yaw: f32, at: [f32; 2]) -> Vec<[f32; 3]> {
        let (c, s) = (yaw.cos(), yaw.sin());
        let mut pts = Vec::new();
        let n = 40;
        for i in 0..=n {
            for j in 0..=n {
                let (a, b) = (i as f32 / n as f32 - 0.5, j as f32 / n as f32 - 0.5);
                // Top face (height size[2]), then the two faces at local -y and -x.
                for local in [[a * size[0], b * size[1], size[2]], [a * size[0], -size[1] / 2.0, (b + 0.5) * size[2]], [-size[0] / 2.0, a * size[1], (b + 0.5) * size[2]]] {
                    let (x, z) = (c * local[0] - s * local[1], s * local[0] + c * local[1]);
                    pts.push([at[0] + x, 0.5 - local[2], at[1] + z]);
                }
            }
        }
        pts
    }

    fn table() -> Plane {
        Plane { n: [0.0, -1.0, 0.0], d: 0.5 }
    }

    #[test]
    fn a_box_on_a_table_stands_upright_with_its_size_yaw_and_height() {
        let yaw = 0.6f32;
        let mut pts = seen_box([0.2, 0.08, 0.12], yaw, [0.05, 1.0]);
        // A few flying pixels far behind the object must not swell the box.
        pts.extend((0..20).map(|i| [0.05, 0.45, 1.4 + i as f32 * 0.01]));
        let g = grasp(&pts, Some(&table())).unwrap();
        let b = g.oriented_box;
        let [ax, _, az] = axes(b.rotation);
        assert!(dot(az, [0.0, -1.0, 0.0]) > 0.999, "up axis {az:?}");
        for (got, want) in b.extents.iter().zip([0.2, 0.08, 0.12]) {
            assert!((got - want).abs() < 0.006, "extents {:?}", b.extents);
        }
        // The long side's direction in the plane (x, z), up to a half turn.
        let err = (ax[2].atan2(ax[0]) - yaw).rem_euclid(std::f32::consts::PI);
        assert!(err.min(std::f32::consts::PI - err) < 0.02, "yaw off by {err}");
        assert!((b.centre[0] - 0.05).abs() < 0.005 && (b.centre[1] - 0.44).abs() < 0.005 && (b.centre[2] - 1.0).abs() < 0.005, "centre {:?}", b.centre);
        let s = g.support.unwrap();
        assert!((s.height - 0.12).abs() < 0.005 && s.offset == 0.5);
    }

    #[test]
    fn the_rotation_is_a_unit_quaternion_of_a_right_handed_frame() {
        let g = grasp(&seen_box([0.1, 0.3, 0.05], 2.0, [0.0, 0.8]), Some(&table())).unwrap();
        let q = g.oriented_box.rotation;
        assert!((q.iter().map(|v| v * v).sum::<f32>() - 1.0).abs() < 1e-5);
        let [x, y, z] = axes(q);
        let c = cross(x, y);
        assert!(dot(c, z) > 0.9999, "x × y = {c:?}, z = {z:?}");
        assert!(g.oriented_box.extents[0] >= g.oriented_box.extents[1], "x is the longer side");
    }

    #[test]
    fn without_a_plane_the_box_follows_the_points_principal_axes() {
        // A rod along (1, 1, 0)/√2 with a little thickness.
        let d = [std::f32::consts::FRAC_1_SQRT_2, std::f32::consts::FRAC_1_SQRT_2, 0.0];
        let pts: Vec<[f32; 3]> = (0..2000)
            .map(|i| {
                let t = i as f32 / 2000.0 * 0.3 - 0.15;
                let wobble = ((i * 7919) % 13) as f32 / 13.0 * 0.02 - 0.01;
                [t * d[0] - wobble * d[1], t * d[1] + wobble * d[0], 1.0 + ((i * 104729) % 7) as f32 * 0.002]
            })
            .collect();
        let b = grasp(&pts, None).unwrap().oriented_box;
        let [x, _, _] = axes(b.rotation);
        assert!(dot(x, d).abs() > 0.999, "principal axis {x:?}");
        assert!((b.extents[0] - 0.3).abs() < 0.01 && b.extents[1] < 0.03, "extents {:?}", b.extents);
    }

    #[test]
    fn too_few_points_make_no_box() {
        assert!(grasp(&[[0.0, 0.0, 1.0]; 3], None).is_none());
    }
}
