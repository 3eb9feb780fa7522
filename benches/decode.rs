//! Cost of box decoding on the default bundle's 17,370 anchors: top-k selection, NMS, box voting
//! on or off, and a plural answer's union (the ratios matter: decoding must stay small beside
//! inference).
#![allow(clippy::unwrap_used, missing_docs)] // a failed unwrap in a benchmark is a failure; criterion generates its entry points

use std::path::Path;

use criterion::{criterion_group, criterion_main, Criterion};
use zsg_serve::model::{anchors, read_manifest, session::RawOutput, Decoder};

fn bench(c: &mut Criterion) {
    let manifest = read_manifest(Path::new(env!("CARGO_MANIFEST_DIR")).join("models/zsg-lite-synth").as_path()).unwrap();
    let anchors = anchors::generate(&manifest.anchors);
    // Deterministic pseudo-random outputs: logits in [-8, 0), small regressions.
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 40) as f32 / (1u64 << 24) as f32
    };
    let out = RawOutput {
        logits: (0..anchors.len()).map(|_| -8.0 * next()).collect(),
        regression: (0..anchors.len() * 4).map(|_| 0.2 * next() - 0.1).collect(),
        plural_logit: None,
        detections: None,
        tokens: None,
        class_probs: None,
        parts: Default::default(),
    };
    let plain = Decoder { anchors: anchors.clone(), voting: None, plural: None, confidence: None };
    let voted = Decoder { anchors: anchors.clone(), voting: manifest.boxes.voting, plural: None, confidence: None };
    assert!(voted.voting.is_some(), "the default bundle asks for box voting");
    // A plural answer: up to 10 objects from 500 candidates, each voted, then their union.
    let plural = Decoder { anchors, voting: manifest.boxes.voting, plural: manifest.boxes.plural, confidence: None };
    assert!(plural.plural.is_some(), "the default bundle answers plural queries object by object");
    let plural_out = RawOutput { plural_logit: Some(1.0), ..out.clone() };
    let mut g = c.benchmark_group("decode_17370_anchors");
    for top_k in [1, 100] {
        g.bench_function(format!("top_{top_k}_plain"), |b| b.iter(|| plain.boxes(&out, top_k, 0.0, 640, 480).len()));
        g.bench_function(format!("top_{top_k}_voting"), |b| b.iter(|| voted.boxes(&out, top_k, 0.0, 640, 480).len()));
    }
    g.bench_function("top_1_plural_union", |b| b.iter(|| plural.boxes(&plural_out, 1, 0.0, 640, 480).len()));
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
