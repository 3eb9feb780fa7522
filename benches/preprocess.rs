//! Preprocessing cost per request at 640×480: PNG and JPEG (quality 90) decode, CLAHE on Y, YUV round trip + resize +
//! normalise to 300×300, and the query's tokens → word vectors.
#![allow(clippy::unwrap_used, missing_docs)] // a failed unwrap in a benchmark is a failure; criterion generates its entry points

use criterion::{criterion_group, criterion_main, Criterion};
use zsg_serve::input::image::decode_rgb;
use zsg_serve::preprocess::clahe::{apply, ClaheParams};
use zsg_serve::synth::{generate_scene, png_rgb, SynthConfig};

fn bench(c: &mut Criterion) {
    let scene = generate_scene(&SynthConfig::default(), 3);
    let png = png_rgb(&scene.rgb, 640, 480);
    let p = ClaheParams { clip_limit: 2.0, tiles_x: 8, tiles_y: 8 };
    let mut g = c.benchmark_group("preprocess_640x480");
    g.bench_function("png_decode", |b| b.iter(|| decode_rgb(&png, 40_000_000).unwrap().pixels.len()));
    let mut jpeg = Vec::new();
    image::RgbImage::from_raw(640, 480, scene.rgb.clone()).unwrap().write_with_encoder(image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 90)).unwrap();
    g.bench_function("jpeg_decode", |b| b.iter(|| decode_rgb(&jpeg, 40_000_000).unwrap().pixels.len()));
    let y = zsg_serve::preprocess::colour::luma(&scene.rgb);
    g.bench_function("clahe_y_plane", |b| {
        b.iter(|| {
            let mut plane = y.clone();
            apply(&mut plane, 640, 480, p);
            plane[0]
        })
    });
    let bundle = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("target/fixture-bundle");
    if let Ok((_, pre)) = zsg_serve::bundle::Bundle::preprocessor(&bundle) {
        g.bench_function("image_clahe_resize_normalise", |b| b.iter(|| pre.image(&scene.rgb, 640, 480, Some(p)).len()));
        let mut at_input = pre;
        at_input.clahe_at = zsg_serve::model::manifest::ClaheAt::ModelInput;
        g.bench_function("image_resize_then_clahe_at_model_input_normalise", |b| b.iter(|| at_input.image(&scene.rgb, 640, 480, Some(p)).len()));
        let pre = at_input;
        g.bench_function("image_resize_normalise_only", |b| b.iter(|| pre.image(&scene.rgb, 640, 480, None).len()));
        g.bench_function("query_tokens_to_vectors", |b| b.iter(|| pre.query("grab the red coffee mug next to the cereal box please").unwrap().vectors.len()));
    } else {
        eprintln!("target/fixture-bundle missing (make fixture): skipping the word-vector benchmarks");
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
