//! Point-cloud extraction on rendered scenes with ground-truth masks, using the ground-truth box:
//! precision and recall of the object's visible points and the centroid error, over 200 scenes;
//! and each object's oriented box and supporting plane against the renderer's true pose.

use zsg_serve::frame::DepthFrame;
use zsg_serve::geometry::{self, clouds, extract};
use zsg_serve::synth::{generate_scene, SynthConfig};

#[test]
fn ground_truth_boxes_give_precise_complete_clouds() {
    let cfg = SynthConfig { scenes: 200, seed: 4242, ..SynthConfig::default() };
    let (mut precision, mut recall, mut centroid_err) = (Vec::new(), Vec::new(), Vec::new());
    let mut empty = 0;
    let mut by_cat = std::collections::BTreeMap::new();
    for i in 0..cfg.scenes {
        let s = generate_scene(&cfg, i);
        let (w, h) = (s.record.width, s.record.height);
        let depth = DepthFrame { width: w, height: h, metres: s.depth.iter().map(|&mm| if mm == 0 { f32::NAN } else { mm as f32 / 1000.0 }).collect() };
        let mut targets: Vec<u16> = s.samples.iter().flat_map(|q| q.target_ids.clone()).collect();
        targets.sort_unstable();
        targets.dedup();
        for id in targets {
            let obj = &s.record.objects[id as usize - 1];
            let Ok(cloud) = extract(&depth, &s.record.intrinsics, &s.rgb, w, h, obj.bbox) else {
                empty += 1;
                continue;
            };
            let on_object = cloud.pixels.iter().filter(|&&p| s.mask[p as usize] == id).count();
            let visible_valid = s.mask.iter().zip(&s.depth).filter(|(m, d)| **m == id && **d > 0).count();
            precision.push(on_object as f64 / cloud.pixels.len() as f64);
            recall.push(on_object as f64 / visible_valid.max(1) as f64);
            by_cat.entry(obj.category.clone()).or_insert_with(Vec::new).push(*recall.last().unwrap());
            let c = zsg_serve::geometry::summary(&cloud).0;
            centroid_err.push(((c[0] - obj.centroid[0]).powi(2) + (c[1] - obj.centroid[1]).powi(2) + (c[2] - obj.centroid[2]).powi(2)).sqrt() as f64);
        }
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    for (c, v) in &by_cat {
        println!("recall {c}: {:.3} ({})", mean(v), v.len());
    }
    centroid_err.sort_by(f64::total_cmp);
    let median = centroid_err[centroid_err.len() / 2];
    println!("objects {} (no cloud {empty}): mean precision {:.3}, mean recall {:.3}, median centroid error {:.1} mm", precision.len(), mean(&precision), mean(&recall), median * 1000.0);
    assert!(precision.len() >= 400);
    assert!(mean(&precision) >= 0.95, "precision {:.3}", mean(&precision));
    assert!(mean(&recall) >= 0.90, "recall {:.3}", mean(&recall));
    assert!(median <= 0.01, "median centroid error {median} m");
}

#[test]
fn a_plural_answer_gets_every_objects_points() {
    // Plural queries on rendered scenes: the answer's cloud from its objects' ground-truth boxes
    // holds each object's points (the union box alone keeps one cluster, the one at its centre).
    let cfg = SynthConfig { scenes: 60, seed: 4343, ..SynthConfig::default() };
    let (mut plurals, mut covered, mut union_covered) = (0, 0, 0);
    for i in 0..cfg.scenes {
        let s = generate_scene(&cfg, i);
        let (w, h) = (s.record.width, s.record.height);
        let depth = DepthFrame { width: w, height: h, metres: s.depth.iter().map(|&mm| if mm == 0 { f32::NAN } else { mm as f32 / 1000.0 }).collect() };
        for q in s.samples.iter().filter(|q| q.target_ids.len() > 1) {
            let parts: Vec<[f32; 4]> = q.target_ids.iter().map(|&id| s.record.objects[id as usize - 1].bbox).collect();
            let union = parts.iter().fold([f32::MAX, f32::MAX, f32::MIN, f32::MIN], |u, b| [u[0].min(b[0]), u[1].min(b[1]), u[2].max(b[2]), u[3].max(b[3])]);
            let clouds = clouds(&depth, &s.record.intrinsics, &s.rgb, w, h, [parts, vec![union]].into_iter());
            let has_all = |c: &Result<zsg_serve::geometry::Cloud, _>| c.as_ref().is_ok_and(|c| q.target_ids.iter().all(|&id| c.pixels.iter().filter(|&&p| s.mask[p as usize] == id).count() >= 20));
            plurals += 1;
            covered += has_all(&clouds[0]) as usize;
            union_covered += has_all(&clouds[1]) as usize;
            if let Ok(c) = &clouds[0] {
                let mut px = c.pixels.clone();
                px.sort_unstable();
                px.dedup();
                assert_eq!(px.len(), c.pixels.len(), "a pixel shared by two objects' boxes is one point");
            }
        }
    }
    println!("plural queries {plurals}: every object in the cloud {covered} (from the union box alone {union_covered})");
    assert!(plurals >= 20);
    assert!(covered as f64 >= 0.9 * plurals as f64, "{covered} of {plurals}");
    assert!(union_covered < covered);
}

#[test]
fn depth_in_the_wrong_units_is_named_and_plausible_depth_is_not() {
    let frame = |z: f32| DepthFrame { width: 4, height: 4, metres: vec![z; 16] };
    // A mask PNG read as millimetres, a metres TIFF read with depth_scale 1000, millimetres read
    // with depth_scale 1: each told what the mistake likely is.
    let mask = geometry::implausible_units(&frame(0.005)).unwrap();
    assert!(mask.contains("0.005 m") && mask.contains("float TIFF holds metres") && mask.contains("mask"), "{mask}");
    assert!(geometry::implausible_units(&frame(0.0012)).unwrap().contains("leave depth_scale out"));
    let far = geometry::implausible_units(&frame(1243.0)).unwrap();
    assert!(far.contains("1243.0 m") && far.contains("depth_scale=1000"), "{far}");
    assert_eq!(geometry::implausible_units(&frame(0.85)), None);
    assert_eq!(geometry::implausible_units(&DepthFrame { width: 2, height: 1, metres: vec![f32::NAN; 2] }), None);
}

#[test]
fn a_box_over_millions_of_depth_pixels_is_read_on_a_grid_with_the_same_object_and_centre() {
    // A 4000x3000 frame: a wall at 1 m and, in front of it at 0.8 m, a 1000x1000-pixel block.
    let (w, h) = (4000u32, 3000u32);
    let inside = |u: u32, v: u32| (1500..2500).contains(&u) && (1000..2000).contains(&v);
    let metres = (0..h).flat_map(|v| (0..w).map(move |u| if inside(u, v) { 0.8 } else { 1.0 })).collect();
    let depth = DepthFrame { width: w, height: h, metres };
    let rgb = vec![128u8; (w * h * 3) as usize];
    let k = zsg_serve::camera::Intrinsics { fx: 3000.0, fy: 3000.0, cx: 2000.0, cy: 1500.0 };
    let bbox = [1400.0, 900.0, 2600.0, 2100.0]; // 1.44 million depth pixels
    let cloud = extract(&depth, &k, &rgb, w, h, bbox).unwrap();
    let n = cloud.points.len();
    assert!((geometry::MAX_CLOUD_PIXELS / 3..=geometry::MAX_CLOUD_PIXELS).contains(&n), "{n} points");
    assert!(cloud.pixels.iter().all(|&p| inside(p % w, p / w)), "a point off the block");
    assert!(cloud.points.iter().all(|p| (p[2] - 0.8).abs() < 1e-4));
    let c = geometry::summary(&cloud).0;
    assert!(c[0].abs() < 0.005 && c[1].abs() < 0.005 && (c[2] - 0.8).abs() < 1e-3, "centroid {c:?}");
    // A box within the limit is read pixel by pixel, as before.
    assert_eq!(geometry::cloud_step(512, 512), 1);
    assert_eq!(geometry::cloud_step(1200, 1200), 3);
}

#[path = "../../examples/grasp_eval/measure.rs"]
#[allow(dead_code)] // the example reads fields this test does not
mod measure;

/// The oriented boxes and supporting planes of rendered objects, cut with their true boxes, are
/// as close to the renderer's true poses as the README says (`examples/grasp_eval` measures the
/// same on more scenes).
#[test]
fn rendered_objects_get_upright_boxes_of_their_true_size_height_and_yaw() {
    // Seed 77 is neither the example's held-out seed nor a training set's.
    let mut e = measure::measure(12, 77);
    assert!(e.objects >= 40, "only {} objects measured", e.objects);
    assert!(e.no_cloud + e.no_plane <= e.objects / 10, "{} without a cloud, {} without a plane", e.no_cloud, e.no_plane);
    let up = measure::median(&mut e.up_deg);
    let height = measure::median(&mut e.height);
    let across = measure::median(&mut e.across);
    let yaw = measure::median(&mut e.yaw_deg);
    assert!(up <= 5.0, "median up-axis error {up}°");
    assert!(height <= 0.15, "median height error {height}");
    assert!(across <= 0.15, "median across-view extent error {across}");
    assert!(e.yaw_deg.len() >= 5 && yaw <= 15.0, "median yaw error {yaw}° over {} elongated objects", e.yaw_deg.len());
}
