//! The ray caster: one primary ray per pixel, a shadow ray to the point light, Lambert plus
//! Blinn–Phong shading. It yields the clean (noise-free) frame and exact per-pixel ground truth
//! — depth, instance id, surface albedo and highlight — that the sensor model and the labels use.

use rayon::prelude::*;

use super::catalog::Material;
use super::math::{value_noise, Vec3};
use super::scene::{Scene, Surface};

/// The clean render of a scene with per-pixel ground truth.
pub(crate) struct Render {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Shaded colour per pixel, row-major, in [0, 1].
    pub rgb: Vec<Vec3>,
    /// Depth (camera z, metres) per pixel; 0 where the ray escaped.
    pub depth: Vec<f32>,
    /// Instance id per pixel: 0 = background, k + 1 = object k.
    pub ids: Vec<u16>,
    /// Albedo luminance, so the depth sensor can drop dark surfaces as a Kinect does.
    pub albedo: Vec<f32>,
    /// Specular highlight strength, so the depth sensor can drop shiny spots.
    pub highlight: Vec<f32>,
    /// Per object: sum of the camera-frame points of its visible pixels and their count.
    pub visible: Vec<(Vec3, u32)>,
}

struct Shade {
    t: f32,
    normal: Vec3,
    material: Material,
    id: u16,
}

/// Screen-space rectangle of each object's bounding sphere, to skip objects per pixel.
fn screen_rects(scene: &Scene, width: u32, height: u32) -> Vec<(f32, f32, f32, f32)> {
    scene
        .objects
        .iter()
        .map(|o| {
            let r = o.bound_radius;
            let mut rect = (f32::MAX, f32::MAX, f32::MIN, f32::MIN);
            for k in 0..8 {
                let corner = o.bound_center + Vec3::new(if k & 1 == 0 { -r } else { r }, if k & 2 == 0 { -r } else { r }, if k & 4 == 0 { -r } else { r });
                match scene.camera.project(corner) {
                    Some((u, v)) => rect = (rect.0.min(u), rect.1.min(v), rect.2.max(u), rect.3.max(v)),
                    None => return (0.0, 0.0, width as f32, height as f32),
                }
            }
            rect
        })
        .collect()
}

fn surface_albedo(surface: Surface, seed: u32, x: f32, y: f32) -> Vec3 {
    match surface {
        Surface::Wood(base) => {
            let n = value_noise(seed, x * 3.0, y * 40.0);
            let grain = 0.5 + 0.5 * ((x * 28.0 + n * 6.0).sin());
            base * (0.8 + 0.25 * grain)
        }
        Surface::Granite(base) => {
            let fine = value_noise(seed, x * 260.0, y * 260.0);
            let coarse = value_noise(seed ^ 7, x * 30.0, y * 30.0);
            let speck = if fine > 0.82 {
                0.45
            } else if fine < 0.12 {
                1.25
            } else {
                1.0
            };
            base * ((0.85 + 0.2 * coarse) * speck)
        }
        Surface::Laminate(base) => base * (0.95 + 0.06 * value_noise(seed, x * 8.0, y * 8.0)),
        Surface::Tiles(base, size) => {
            let (fx, fy) = ((x / size).rem_euclid(1.0), (y / size).rem_euclid(1.0));
            let grout = 0.012 / size;
            if fx < grout || fy < grout {
                base * 0.55
            } else {
                let cell = value_noise(seed, (x / size).floor() + 0.5, (y / size).floor() + 0.5);
                base * (0.9 + 0.15 * cell)
            }
        }
        Surface::Carpet(base) => base * (0.8 + 0.35 * value_noise(seed, x * 400.0, y * 400.0)),
    }
}

fn trace(scene: &Scene, rects: &[(f32, f32, f32, f32)], u: f32, v: f32, origin: Vec3, dir: Vec3) -> Option<Shade> {
    let mut best: Option<Shade> = None;
    let mut t_max = f32::INFINITY;
    for (k, obj) in scene.objects.iter().enumerate() {
        let r = rects[k];
        if u < r.0 || u > r.2 || v < r.1 || v > r.3 {
            continue;
        }
        for part in &obj.parts {
            if let Some(h) = part.prim.intersect(origin, dir, 1e-4, t_max) {
                t_max = h.t;
                let material = if h.top { part.top } else { part.body };
                best = Some(Shade { t: h.t, normal: h.normal, material, id: k as u16 + 1 });
            }
        }
    }
    let matte = |rgb: Vec3| Material { rgb, specular: 0.05 };
    if let Some(table) = &scene.table {
        if let Some(h) = table.intersect(origin, dir, 1e-4, t_max) {
            let p = origin + dir * h.t;
            let mut albedo = surface_albedo(scene.surface, scene.texture_seed, p.x, p.y);
            if !h.top {
                albedo = albedo * 0.6; // the table's edge
            }
            let spec = if matches!(scene.surface, Surface::Laminate(_)) { 0.35 } else { 0.12 };
            t_max = h.t;
            best = Some(Shade { t: h.t, normal: h.normal, material: Material { rgb: albedo, specular: spec }, id: 0 });
        }
    }
    // Floor, back wall and side walls close the room.
    let mut env = |t: f32, normal: Vec3, rgb: Vec3| {
        if t > 1e-4 && t < t_max {
            t_max = t;
            best = Some(Shade { t, normal, material: matte(rgb), id: 0 });
        }
    };
    if dir.z < 0.0 {
        let t = (scene.floor_z - origin.z) / dir.z;
        let p = origin + dir * t;
        let surface = if scene.table.is_some() { scene.floor } else { scene.surface };
        env(t, Vec3::new(0.0, 0.0, 1.0), surface_albedo(surface, scene.texture_seed ^ 0x55, p.x, p.y));
    }
    let (back, side) = scene.walls;
    if dir.y > 0.0 {
        env((back - origin.y) / dir.y, Vec3::new(0.0, -1.0, 0.0), scene.wall);
    }
    if dir.x.abs() > 0.0 {
        let wall_x = side.copysign(dir.x);
        env((wall_x - origin.x) / dir.x, Vec3::new(-dir.x.signum(), 0.0, 0.0), scene.wall * 0.9);
    }
    best
}

fn in_shadow(scene: &Scene, point: Vec3, to_light: Vec3, dist: f32) -> bool {
    scene.objects.iter().any(|o| {
        let oc = o.bound_center - point;
        let along = oc.dot(to_light);
        if along < -o.bound_radius || along > dist + o.bound_radius || oc.dot(oc) - along * along > o.bound_radius * o.bound_radius {
            return false;
        }
        o.parts.iter().any(|p| p.prim.may_hit(point, to_light, dist) && p.prim.intersect(point, to_light, 1e-4, dist).is_some())
    })
}

/// Renders `scene` at `width`×`height`: the clean frame plus ground truth.
pub(crate) fn render(scene: &Scene, width: u32, height: u32) -> Render {
    let rects = screen_rects(scene, width, height);
    let cam = &scene.camera;
    let k = cam.intrinsics;
    let n = (width * height) as usize;
    let mut rgb = vec![Vec3::default(); n];
    let mut depth = vec![0.0f32; n];
    let mut ids = vec![0u16; n];
    let mut albedo = vec![0.0f32; n];
    let mut highlight = vec![0.0f32; n];
    rgb.par_chunks_mut(width as usize)
        .zip(depth.par_chunks_mut(width as usize))
        .zip(ids.par_chunks_mut(width as usize))
        .zip(albedo.par_chunks_mut(width as usize).zip(highlight.par_chunks_mut(width as usize)))
        .enumerate()
        .for_each(|(v, (((rgb_row, depth_row), id_row), (alb_row, hl_row)))| {
            for u in 0..width as usize {
                // Pixel centres sit at integer coordinates (the OpenCV / ROS convention), so the
                // stored depth back-projects exactly with X = (u − cx)·Z/fx.
                let d_cam = Vec3::new((u as f32 - k.cx) / k.fx, (v as f32 - k.cy) / k.fy, 1.0);
                let dir = cam.to_world.apply(d_cam);
                let Some(hit) = trace(scene, &rects, u as f32, v as f32, cam.position, dir) else { continue };
                let p = cam.position + dir * hit.t;
                let to_light = scene.light.position - p;
                let dist = to_light.length();
                let l = to_light * (1.0 / dist);
                let lit = if in_shadow(scene, p + hit.normal * 1e-3, l, dist) { 0.0 } else { 1.0 };
                let diffuse = hit.normal.dot(l).max(0.0) * lit * scene.light.intensity;
                let view = -dir.normalize();
                let half = (l + view).normalize();
                let spec = hit.material.specular * hit.normal.dot(half).max(0.0).powi(48) * lit;
                let m = hit.material.rgb;
                let shaded = m.hadamard(scene.light.tint) * (scene.light.ambient + diffuse) + scene.light.tint * spec;
                rgb_row[u] = shaded;
                depth_row[u] = hit.t;
                id_row[u] = hit.id;
                alb_row[u] = 0.3 * m.x + 0.59 * m.y + 0.11 * m.z;
                hl_row[u] = spec;
            }
        });
    let mut visible = vec![(Vec3::default(), 0u32); scene.objects.len()];
    for (i, &id) in ids.iter().enumerate() {
        if id > 0 {
            let (u, v) = ((i as u32 % width) as f32, (i as u32 / width) as f32);
            // Through the world and back: the centroid is of the 3-D hit points themselves.
            let dir = cam.to_world.apply(Vec3::new((u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0));
            let p = cam.to_camera(cam.position + dir * depth[i]);
            let e = &mut visible[id as usize - 1];
            e.0 = e.0 + p;
            e.1 += 1;
        }
    }
    Render { width, height, rgb, depth, ids, albedo, highlight, visible }
}
