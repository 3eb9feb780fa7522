//! Cost of the geometry step at 640×480: plane removal, clustering and colouring inside one box,
//! and what the grasp geometry (oriented box, supporting plane) adds to it.
#![allow(clippy::unwrap_used, missing_docs)] // a failed unwrap in a benchmark is a failure; criterion generates its entry points

use criterion::{criterion_group, criterion_main, Criterion};
use zsg_serve::frame::DepthFrame;
use zsg_serve::geometry::{extract, pose, with_grasp};
use zsg_serve::synth::{generate_scene, SynthConfig};

fn bench(c: &mut Criterion) {
    let cfg = SynthConfig::default();
    let s = generate_scene(&cfg, 5);
    let depth = DepthFrame { width: 640, height: 480, metres: s.depth.iter().map(|&mm| if mm == 0 { f32::NAN } else { mm as f32 / 1000.0 }).collect() };
    // The largest target of the scene: the worst case among its boxes.
    let obj = s.record.objects.iter().max_by_key(|o| o.pixels).unwrap();
    println!("box {:?} ({} visible pixels)", obj.bbox, obj.pixels);
    let mut g = c.benchmark_group("geometry_640x480");
    g.bench_function("extract_largest_object", |b| b.iter(|| extract(&depth, &s.record.intrinsics, &s.rgb, 640, 480, obj.bbox).map(|c| c.points.len())));
    g.bench_function("extract_largest_object_with_grasp", |b| b.iter(|| extract(&depth, &s.record.intrinsics, &s.rgb, 640, 480, obj.bbox).map(|c| with_grasp(c).grasp)));
    let cloud = extract(&depth, &s.record.intrinsics, &s.rgb, 640, 480, obj.bbox).unwrap();
    println!("largest object's cloud: {} points", cloud.points.len());
    g.bench_function("grasp_of_largest_object", |b| b.iter(|| pose::grasp(&cloud.points, cloud.support.as_ref())));
    let quarter = [160.0, 120.0, 480.0, 360.0];
    g.bench_function("extract_quarter_frame_box", |b| b.iter(|| extract(&depth, &s.record.intrinsics, &s.rgb, 640, 480, quarter).map(|c| c.points.len())));
    let big = extract(&depth, &s.record.intrinsics, &s.rgb, 640, 480, quarter).unwrap();
    println!("quarter frame's cloud: {} points", big.points.len());
    g.bench_function("grasp_of_quarter_frame_box", |b| b.iter(|| pose::grasp(&big.points, big.support.as_ref())));
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
