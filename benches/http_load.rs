//! Load generator for `POST /ground`, plus raw ONNX Runtime throughput of the same bundle, in one
//! run so serving overhead reads as a ratio. Starts its own `zsg serve` (release build) on
//! loopback for each max-batch setting, drives concurrency 1, 4 and 16 for a bounded time, and
//! prints requests/s and p50/p99 latency.
//!
//! `cargo bench --bench http_load` (env: ZSG_BENCH_BUNDLE, ZSG_BENCH_SECONDS, ZSG_BENCH_BATCHES).
//! With ZSG_BENCH_BASELINE=path/to/another/zsg it also compares that binary with this one: both
//! serve at once, and alternating rounds drive one then the other (medians and their ratio).
//! ZSG_BENCH_ARGS and ZSG_BENCH_BASELINE_ARGS add `serve` flags to either side (the baseline may
//! be this binary: e.g. `--instances 2 --threads 1` against the defaults). ZSG_BENCH_PEER=PYTHON
//! makes the baseline the FastAPI service of `tools/peer/app.py` run by that Python instead.
#![allow(clippy::unwrap_used, missing_docs)] // a failed unwrap in a benchmark is a failure; criterion generates its entry points

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use zsg_serve::bundle::Bundle;
use zsg_serve::model::session::BatchInputs;
use zsg_serve::synth::{generate_scene, png_rgb, SynthConfig};

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() as f64 - 1.0) * p).round() as usize]
}

fn raw_ort(bundle: &std::path::Path, ort: &std::path::Path, secs: f64, batch: usize) -> (f64, f64) {
    raw_ort_threads(bundle, ort, secs, batch, std::thread::available_parallelism().map_or(2, |n| n.get()))
}

/// One session with `threads` intra-op threads, batch `batch`, for `secs`: images/s and p50 ms.
fn raw_ort_threads(bundle: &std::path::Path, ort: &std::path::Path, secs: f64, batch: usize, threads: usize) -> (f64, f64) {
    let mut b = Bundle::load(bundle, ort, threads).expect("bundle loads");
    let p = &b.preprocessor;
    let image = vec![0.1f32; 3 * p.width * p.height];
    let q = p.query("the red coffee mug").unwrap().vectors;
    let inputs = BatchInputs { images: vec![&image; batch], queries: vec![&q; batch] };
    b.model.run(&inputs).unwrap();
    let (start, mut lat) = (Instant::now(), Vec::new());
    while start.elapsed().as_secs_f64() < secs {
        let t = Instant::now();
        b.model.run(&inputs).unwrap();
        lat.push(t.elapsed().as_secs_f64() * 1e3);
    }
    lat.sort_by(f64::total_cmp);
    ((lat.len() * batch) as f64 / start.elapsed().as_secs_f64(), percentile(&lat, 0.5))
}

struct Run {
    rps: f64,
    p50: f64,
    p99: f64,
    errors: usize,
    mean_batch: f64,
}

async fn load(url: String, png: Vec<u8>, concurrency: usize, secs: f64) -> Run {
    let client = reqwest::Client::builder().pool_max_idle_per_host(64).build().unwrap();
    let until = Instant::now() + Duration::from_secs_f64(secs);
    let start = Instant::now();
    let tasks: Vec<_> = (0..concurrency)
        .map(|_| {
            let (client, url, png) = (client.clone(), url.clone(), png.clone());
            tokio::spawn(async move {
                let (mut lat, mut errors, mut batches) = (Vec::new(), 0usize, Vec::new());
                while Instant::now() < until {
                    let form = reqwest::multipart::Form::new().part("image", reqwest::multipart::Part::bytes(png.clone()).file_name("f.png")).text("query", "the red coffee mug");
                    let t = Instant::now();
                    match client.post(&url).multipart(form).send().await {
                        Ok(r) if r.status().is_success() => {
                            let v: serde_json::Value = r.json().await.unwrap();
                            lat.push(t.elapsed().as_secs_f64() * 1e3);
                            batches.push(v["batch_size"].as_f64().unwrap_or(1.0));
                        }
                        _ => errors += 1,
                    }
                }
                (lat, errors, batches)
            })
        })
        .collect();
    let (mut lat, mut errors, mut batches) = (Vec::new(), 0, Vec::new());
    for t in tasks {
        let (l, e, b) = t.await.unwrap();
        lat.extend(l);
        errors += e;
        batches.extend(b);
    }
    let elapsed = start.elapsed().as_secs_f64();
    lat.sort_by(f64::total_cmp);
    Run { rps: lat.len() as f64 / elapsed, p50: percentile(&lat, 0.5), p99: percentile(&lat, 0.99), errors, mean_batch: batches.iter().sum::<f64>() / batches.len().max(1) as f64 }
}

/// Starts `bin serve` on a free port and waits until it is ready; returns it and its /ground URL.
fn serve(bin: &std::path::Path, bundle: &std::path::Path, ort: &std::path::Path, max_batch: usize, extra: &str) -> (std::process::Child, String) {
    let mut cmd = Command::new(bin);
    cmd.args(["serve", "--port", "0", "--max-batch", &max_batch.to_string(), "--max-queue", "256", "--model"]).arg(bundle).args(extra.split_whitespace()).env("ZSG_ORT_LIB", ort);
    started(cmd)
}

/// The FastAPI peer on the same bundle.
fn serve_peer(python: &str, bundle: &std::path::Path) -> (std::process::Child, String) {
    let mut cmd = Command::new(python);
    cmd.arg(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/peer/app.py")).arg("--model").arg(bundle);
    started(cmd)
}

/// Spawns a server that prints its address and then `ready`, as `zsg serve` does; waits for both.
fn started(mut cmd: Command) -> (std::process::Child, String) {
    let mut child = cmd.stdout(Stdio::piped()).spawn().unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let first = lines.next().unwrap().unwrap();
    let addr = first.split("http://").nth(1).unwrap().split_whitespace().next().unwrap().to_string();
    while lines.next().unwrap().unwrap() != "ready" {}
    (child, format!("http://{addr}/ground"))
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    percentile(&v, 0.5)
}

/// This binary against `baseline` in alternating rounds, at max batch 4.
fn compare(rt: &tokio::runtime::Runtime, bin: &std::path::Path, baseline: &std::path::Path, bundle: &std::path::Path, ort: &std::path::Path, png: &[u8], secs: f64) {
    let (args, baseline_args) = (std::env::var("ZSG_BENCH_ARGS").unwrap_or_default(), std::env::var("ZSG_BENCH_BASELINE_ARGS").unwrap_or_default());
    let (mut new, new_url) = serve(bin, bundle, ort, 4, &args);
    let peer = std::env::var("ZSG_BENCH_PEER").ok();
    let (mut old, old_url) = match &peer {
        Some(python) => serve_peer(python, bundle),
        None => serve(baseline, bundle, ort, 4, &baseline_args),
    };
    let against = peer.as_ref().map_or_else(|| format!("{} [{baseline_args}]", baseline.display()), |_| "the FastAPI peer (tools/peer)".to_string());
    println!("\nthis binary [{args}] against {against} (max batch 4, 5 alternating rounds of {:.1} s each):\n\n| concurrency | this req/s | baseline req/s | ratio | this p50 ms | baseline p50 ms | this p99 ms | baseline p99 ms |\n|---|---|---|---|---|---|---|---|", secs / 2.0);
    for c in [1usize, 4, 16] {
        let (mut a, mut b, mut pa, mut pb, mut qa, mut qb) = (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for _ in 0..5 {
            let r = rt.block_on(load(new_url.clone(), png.to_vec(), c, secs / 2.0));
            a.push(r.rps);
            pa.push(r.p50);
            qa.push(r.p99);
            let r = rt.block_on(load(old_url.clone(), png.to_vec(), c, secs / 2.0));
            b.push(r.rps);
            pb.push(r.p50);
            qb.push(r.p99);
        }
        let ratios: Vec<f64> = a.iter().zip(&b).map(|(x, y)| x / y).collect();
        println!("| {c} | {:.1} | {:.1} | {:.3} | {:.1} | {:.1} | {:.1} | {:.1} |", median(a), median(b), median(ratios), median(pa), median(pb), median(qa), median(qb));
    }
    for child in [&mut new, &mut old] {
        let _ = child.kill();
        let _ = child.wait();
    }
}

fn main() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let bundle = std::env::var("ZSG_BENCH_BUNDLE").map(std::path::PathBuf::from).unwrap_or_else(|_| root.join(zsg_serve::config::DEFAULT_MODEL));
    let ort = std::env::var("ZSG_ORT_LIB").map(std::path::PathBuf::from).unwrap_or_else(|_| zsg_serve::config::default_ort_library());
    let secs: f64 = std::env::var("ZSG_BENCH_SECONDS").ok().and_then(|s| s.parse().ok()).unwrap_or(8.0);
    let batches: Vec<usize> = std::env::var("ZSG_BENCH_BATCHES").unwrap_or_else(|_| "1,4".into()).split(',').filter_map(|s| s.parse().ok()).collect();
    let bin = root.join("target/release/zsg");
    assert!(bin.exists(), "build the release binary first (cargo build --release)");
    println!("bundle {} · {} s per point · {} cores", bundle.display(), secs, std::thread::available_parallelism().map_or(0, |n| n.get()));
    let (ort1, ort1_p50) = raw_ort(&bundle, &ort, secs, 1);
    let (ort4, _) = raw_ort(&bundle, &ort, secs, 4);
    println!("raw ONNX Runtime: batch 1 {ort1:.1} images/s (p50 {ort1_p50:.1} ms); batch 4 {ort4:.1} images/s");
    // The best use of the cores by raw ONNX Runtime: one single-threaded session per core, side by side.
    let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
    let parallel: f64 = std::thread::scope(|s| (0..cores).map(|_| s.spawn(|| raw_ort_threads(&bundle, &ort, secs, 1, 1).0)).collect::<Vec<_>>().into_iter().map(|h| h.join().unwrap()).sum());
    println!("raw ONNX Runtime, {cores} sessions x 1 thread in parallel, batch 1: {parallel:.1} images/s in all");
    let scene = generate_scene(&SynthConfig::default(), 1);
    let png = png_rgb(&scene.rgb, 640, 480);
    println!("\n| max batch | concurrency | requests/s | p50 ms | p99 ms | mean batch | errors | vs raw ORT b1 |\n|---|---|---|---|---|---|---|---|");
    let rt = tokio::runtime::Runtime::new().unwrap();
    for &mb in &batches {
        let (mut child, url) = serve(&bin, &bundle, &ort, mb, "");
        for c in [1usize, 4, 16] {
            let r = rt.block_on(load(url.clone(), png.clone(), c, secs));
            println!("| {mb} | {c} | {:.1} | {:.1} | {:.1} | {:.2} | {} | {:.2} |", r.rps, r.p50, r.p99, r.mean_batch, r.errors, r.rps / ort1);
        }
        let _ = child.kill();
        let _ = child.wait();
    }
    if let Some(baseline) = std::env::var("ZSG_BENCH_BASELINE").ok().or_else(|| std::env::var("ZSG_BENCH_PEER").ok().map(|_| bin.display().to_string())) {
        compare(&rt, &bin, std::path::Path::new(&baseline), &bundle, &ort, &png, secs);
    }
}
