//! Scenes per second of the synthetic renderer at 640×480 (render + sensor model + PNG
//! encoding of RGB, depth and mask), one scene at a time and as a parallel batch.
#![allow(clippy::unwrap_used, missing_docs)] // a failed unwrap in a benchmark is a failure; criterion generates its entry points

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use rayon::prelude::*;
use zsg_serve::synth::{generate_scene, png16, png_rgb, SynthConfig};

fn encode(cfg: &SynthConfig, i: usize) -> usize {
    let s = generate_scene(cfg, i);
    png_rgb(&s.rgb, cfg.width, cfg.height).len() + png16(&s.depth, cfg.width, cfg.height).len() + png16(&s.mask, cfg.width, cfg.height).len()
}

fn bench(c: &mut Criterion) {
    let cfg = SynthConfig::default();
    let mut g = c.benchmark_group("synth_640x480");
    g.sample_size(10);
    let mut i = 0;
    g.throughput(Throughput::Elements(1));
    g.bench_function("one_scene", |b| {
        b.iter(|| {
            i += 1;
            encode(&cfg, i)
        })
    });
    g.throughput(Throughput::Elements(16));
    g.bench_function("16_scenes_parallel", |b| {
        b.iter(|| {
            i += 16;
            (i..i + 16).into_par_iter().map(|k| encode(&cfg, k)).sum::<usize>()
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
