//! The comparison of `grasp_eval`, shared with the test that keeps its figures in bounds.

use zsg_serve::dataset::{ObjectRecord, PlaneRecord};
use zsg_serve::frame::DepthFrame;
use zsg_serve::geometry::{self, pose};
use zsg_serve::synth::{generate_scene, scene::Style, SynthConfig};

/// Objects with fewer visible pixels are too occluded or far to measure a size on.
pub(crate) const MIN_PIXELS: u32 = 400;

/// A horizontal extent ratio from which an object's yaw is defined (the "elongated").
pub(crate) const ELONGATED: f32 = 1.5;

fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

fn unit(a: [f32; 3]) -> [f32; 3] {
    let l = dot(a, a).sqrt();
    a.map(|v| v / l)
}

/// How wide a box with horizontal axes `x`, `y` and extents `ex`, `ey` is along direction `d`.
fn width_along(x: [f32; 3], y: [f32; 3], ex: f32, ey: f32, d: [f32; 3]) -> f32 {
    ex * dot(x, d).abs() + ey * dot(y, d).abs()
}

#[derive(Default)]
pub(crate) struct Errors {
    /// Angle between the box's z axis and the object's true up (degrees).
    pub(crate) up_deg: Vec<f32>,
    /// |height above the plane − true height| / true height.
    pub(crate) height: Vec<f32>,
    /// Relative error of the horizontal extent across the view.
    pub(crate) across: Vec<f32>,
    /// Relative error of the horizontal extent along the view (|·|), and signed.
    pub(crate) along: Vec<f32>,
    pub(crate) along_signed: Vec<f32>,
    /// Angle between the box's x axis and an elongated object's long axis (degrees, mod 180°).
    pub(crate) yaw_deg: Vec<f32>,
    /// Objects measured, and those that gave no cloud or no plane.
    pub(crate) objects: usize,
    pub(crate) no_cloud: usize,
    pub(crate) no_plane: usize,
}

pub(crate) fn median(v: &mut [f32]) -> f32 {
    v.sort_by(f32::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f32::NAN)
}

impl Errors {
    fn add(&mut self, obj: &ObjectRecord, plane: &PlaneRecord, g: &pose::Grasp) {
        let Some(truth) = obj.pose else { return };
        let Some(support) = g.support else {
            self.no_plane += 1;
            return;
        };
        let [tx, ty, tz] = pose::axes(truth.rotation);
        let [bx, by, bz] = pose::axes(g.oriented_box.rotation);
        self.up_deg.push(dot(bz, tz).clamp(-1.0, 1.0).acos().to_degrees());
        self.height.push((support.height - truth.extents[2]).abs() / truth.extents[2]);
        // The view's horizontal direction at the object, and the horizontal across it.
        let up = plane.normal;
        let ray = unit(truth.centre);
        let along = unit([0, 1, 2].map(|k| ray[k] - dot(ray, up) * up[k]));
        let across = cross(up, along);
        let [ex, ey, _] = g.oriented_box.extents;
        let true_across = width_along(tx, ty, truth.extents[0], truth.extents[1], across);
        let true_along = width_along(tx, ty, truth.extents[0], truth.extents[1], along);
        self.across.push((width_along(bx, by, ex, ey, across) - true_across).abs() / true_across);
        let signed = (width_along(bx, by, ex, ey, along) - true_along) / true_along;
        self.along.push(signed.abs());
        self.along_signed.push(signed);
        let (long, short) = if truth.extents[0] >= truth.extents[1] { (tx, truth.extents[0] / truth.extents[1]) } else { (ty, truth.extents[1] / truth.extents[0]) };
        if short >= ELONGATED {
            self.yaw_deg.push(dot(long, bx).abs().clamp(0.0, 1.0).acos().to_degrees());
        }
    }
}

/// The errors over every object with at least [`MIN_PIXELS`] visible pixels in `scenes` held-out
/// tabletop scenes of `seed`, each cut with its ground-truth box.
pub(crate) fn measure(scenes: usize, seed: u64) -> Errors {
    let cfg = SynthConfig { scenes, seed, styles: vec![Style::Desk, Style::Kitchen, Style::MeetingRoom, Style::SmallTable], ..SynthConfig::default() };
    let mut e = Errors::default();
    for i in 0..cfg.scenes {
        let s = generate_scene(&cfg, i);
        let (w, h) = (s.record.width, s.record.height);
        let depth = DepthFrame { width: w, height: h, metres: s.depth.iter().map(|&mm| if mm == 0 { f32::NAN } else { mm as f32 / 1000.0 }).collect() };
        let plane = s.record.support_plane.expect("rendered scenes record their table");
        for obj in s.record.objects.iter().filter(|o| o.pixels >= MIN_PIXELS) {
            e.objects += 1;
            let cloud = geometry::clouds(&depth, &s.record.intrinsics, &s.rgb, w, h, std::iter::once(vec![obj.bbox])).remove(0);
            match cloud.ok().and_then(|c| c.grasp) {
                Some(g) => e.add(obj, &plane, &g),
                None => e.no_cloud += 1,
            }
        }
    }
    e
}
