//! Load generator for `POST /ground` (a 640×480 JPEG), plus raw ONNX Runtime throughput of the
//! same bundle, in one run so serving overhead reads as a ratio. Starts its own `zsg serve`
//! (release build) on loopback for each max-batch setting, drives concurrency 1, 4 and 16 for a
//! bounded time, and prints requests/s and p50/p99 latency, with the CPU and its flags.
//!
//! `cargo bench --bench http_load` (env: ZSG_BENCH_BUNDLE, ZSG_BENCH_SECONDS, ZSG_BENCH_BATCHES;
//! ZSG_BENCH_PHOTOS=tests/data/real_photos/val sends that set's photographs and phrases instead,
//! ZSG_BENCH_QUERY="the butterfly" one phrase on each of them: a noun only the ImageNet classifier names).
//! With ZSG_BENCH_BASELINE=path/to/another/zsg it also compares that binary with this one: both
//! serve at once, and alternating rounds drive one then the other (medians and their ratio).
//! ZSG_BENCH_ARGS and ZSG_BENCH_BASELINE_ARGS add `serve` flags to either side (the baseline may
//! be this binary: e.g. `--instances 2 --threads 1` against the defaults; ZSG_BENCH_BASELINE_BUNDLE
//! serves it another bundle, its own commit's). ZSG_BENCH_PEER=PYTHON
//! makes the baseline the FastAPI service of `tools/peer/app.py` run by that Python instead (laid out
//! as ZSG_BENCH_PEER_ARGS says, default one single-threaded worker process a core), after a check
//! that its best boxes agree with this binary's; with ZSG_BENCH_PHOTOS the raw ONNX Runtime rounds
//! run the photograph's graphs (the detector, and the classifier in the share of answers that ran it).
#![allow(clippy::unwrap_used, missing_docs)] // a failed unwrap in a benchmark is a failure; criterion generates its entry points

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use zsg_serve::bundle::Bundle;
use zsg_serve::model::classifier::Classifier;
use zsg_serve::model::detector::Detector;
use zsg_serve::model::session::BatchInputs;
use zsg_serve::synth::{generate_scene, SynthConfig};

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() as f64 - 1.0) * p).round() as usize]
}

/// Raw ONNX Runtime on the bundle, sessions loaded once: `sessions` of `threads` intra-op threads
/// each, called side by side (one OS thread per session) at batch 1, as a bound for the server.
/// On rendered scenes each call is the detector and the ZSG network (the graphs a render runs);
/// on photographs (`photo`) the detector alone, or with the classifier on a frame's four crops
/// (what a noun only ImageNet names adds), each session its own.
struct RawOrt {
    bundles: Vec<Bundle>,
    /// Per session: its own detector and classifier (photographs only; the bundle's classifier
    /// is one session shared by its instances, which would serialise the side-by-side calls).
    photo: Vec<(Detector, Option<Classifier>)>,
    image: Vec<f32>,
    query: Vec<f32>,
    detector_image: Vec<f32>,
    crops: Vec<f32>,
}

impl RawOrt {
    fn load(bundle: &std::path::Path, ort: &std::path::Path, sessions: usize, threads: usize, frame: &[u8], photo: bool) -> Self {
        // Photographs need only the bundle's preprocessing here, and sessions of their own below.
        let manifest = zsg_serve::model::read_manifest(bundle).unwrap();
        let p = &zsg_serve::preprocess::Preprocessor::from_bundle(bundle, &manifest).unwrap();
        let composed = manifest.composed.clone().filter(|_| photo);
        let bundles: Vec<Bundle> = (0..if composed.is_some() { 0 } else { sessions }).map(|_| Bundle::load(bundle, ort, threads).expect("bundle loads")).collect();
        let rgb = image::load_from_memory(frame).unwrap().to_rgb8();
        let (w, h) = (rgb.width() as usize, rgb.height() as usize);
        let detector_image = p.detector_image(&rgb, w, h).unwrap_or_default();
        let quarter = |i: usize| [(i % 2) as f32 * w as f32 / 2.0, (i / 2) as f32 * h as f32 / 2.0, (i % 2 + 1) as f32 * w as f32 / 2.0, (i / 2 + 1) as f32 * h as f32 / 2.0];
        let crops = p.classifier_crops(&rgb, w, h, &(0..4).map(quarter).collect::<Vec<_>>()).unwrap_or_default();
        let (image, query) = (vec![0.1f32; 3 * p.width * p.height], p.query("the red coffee mug").unwrap().vectors);
        let env = zsg_serve::model::session::environment(ort).unwrap();
        let photo = composed
            .iter()
            .flat_map(|c| {
                (0..sessions).map(move |_| {
                    let detector = Detector::load(env, &bundle.join(&c.detector), c.detector_size, threads, false).unwrap();
                    let classifier = c.classifier.as_ref().map(|k| Classifier::load(env, &bundle.join(&k.file), k.size, &k.sha256, threads).unwrap());
                    (detector, classifier)
                })
            })
            .collect();
        let mut raw = Self { bundles, photo, image, query, detector_image, crops };
        raw.round(0.2, true);
        raw
    }

    /// Images/s of all sessions together and the median ms per call, over `secs`; with `crops`,
    /// each photograph's call also classifies the four crops.
    fn round(&mut self, secs: f64, crops: bool) -> (f64, f64) {
        let (image, query, detector_image, crop_values) = (&self.image, &self.query, &self.detector_image, &self.crops);
        let start = Instant::now();
        let timed = |call: &mut dyn FnMut()| {
            let mut lat = Vec::new();
            while start.elapsed().as_secs_f64() < secs {
                let t = Instant::now();
                call();
                lat.push(t.elapsed().as_secs_f64() * 1e3);
            }
            lat
        };
        let mut lat: Vec<f64> = std::thread::scope(|s| {
            let handles: Vec<_> = if self.photo.is_empty() {
                self.bundles
                    .iter_mut()
                    .map(|b| {
                        s.spawn(move || {
                            let inputs = BatchInputs {
                                images: vec![image.as_slice()],
                                queries: vec![query.as_slice()],
                                detector_images: vec![Some(detector_image.as_slice())],
                                trunk_images: Vec::new(),
                                classifier_crops: Vec::new(),
                            };
                            timed(&mut || drop(b.model.run(&inputs).unwrap()))
                        })
                    })
                    .collect()
            } else {
                self.photo
                    .iter_mut()
                    .map(|(d, c)| {
                        s.spawn(move || {
                            let per = crop_values.len() / 4;
                            let chunks: Vec<&[f32]> = crop_values.chunks(per.max(1)).collect();
                            timed(&mut || {
                                d.run(&[detector_image.as_slice()]).unwrap();
                                if let (true, Some(c)) = (crops, c.as_mut()) {
                                    c.run(&chunks).unwrap();
                                }
                            })
                        })
                    })
                    .collect()
            };
            handles.into_iter().flat_map(|h| h.join().unwrap()).collect()
        });
        let rate = lat.len() as f64 / start.elapsed().as_secs_f64();
        lat.sort_by(f64::total_cmp);
        (rate, percentile(&lat, 0.5))
    }
}

/// Batch-`batch` throughput of one session using every core (the per-max-batch table's reference).
fn raw_ort_batch(bundle: &std::path::Path, ort: &std::path::Path, secs: f64, batch: usize) -> f64 {
    let mut b = Bundle::load(bundle, ort, cores()).expect("bundle loads");
    let p = &b.preprocessor;
    let image = vec![0.1f32; 3 * p.width * p.height];
    let q = p.query("the red coffee mug").unwrap().vectors;
    let inputs = BatchInputs { images: vec![&image; batch], queries: vec![&q; batch], detector_images: Vec::new(), trunk_images: Vec::new(), classifier_crops: Vec::new() };
    b.model.run(&inputs).unwrap();
    let (start, mut n) = (Instant::now(), 0);
    while start.elapsed().as_secs_f64() < secs {
        b.model.run(&inputs).unwrap();
        n += batch;
    }
    n as f64 / start.elapsed().as_secs_f64()
}

fn cores() -> usize {
    std::thread::available_parallelism().map_or(2, |n| n.get())
}

/// The CPU, and the instruction-set extensions int8 and fp32 speed depend on, from /proc/cpuinfo.
fn cpu() -> String {
    let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let field = |name: &str| info.lines().find(|l| l.starts_with(name)).and_then(|l| l.split(':').nth(1)).map(str::trim).unwrap_or("").to_string();
    let flags = field("flags");
    let have: Vec<&str> = ["avx2", "fma", "avx512f", "avx512_vnni", "avx_vnni", "amx_int8"].into_iter().filter(|f| flags.split_whitespace().any(|x| x == *f)).collect();
    format!("{} ({})", field("model name"), have.join(" "))
}

struct Run {
    rps: f64,
    p50: f64,
    p99: f64,
    errors: usize,
    mean_batch: f64,
    /// Medians of the server's own `timing_ms` parts, in `STAGES` order (NaN for the peer).
    stages: [f64; STAGES.len()],
    /// The share of answers whose frame the classifier named (a noun only ImageNet names).
    classified: f64,
    /// Cores the load generator itself kept busy meanwhile.
    client_cores: f64,
}

/// The server's `timing_ms` parts the benchmark reads, in the order of `Run::stages`.
const STAGES: [&str; 10] = ["decode", "preprocess", "queue", "inference", "detector", "trunk", "classifier", "network", "matching", "total"];

/// The median of stage `name` of a run.
fn stage(r: &Run, name: &str) -> f64 {
    r.stages[STAGES.iter().position(|s| *s == name).expect("a stage of STAGES")]
}

/// A `POST /ground` body with the frame and the query, as one buffer: sent with its length in
/// one go, as `hey` or `curl` send theirs (a streamed, chunked multipart body meets Nagle and
/// delayed ACKs on some servers and measures 40 ms stalls instead of the server).
fn ground_body(frame: &[u8], query: &str) -> Vec<u8> {
    let mut body = format!("--{BOUNDARY}\r\nContent-Disposition: form-data; name=\"image\"; filename=\"f.jpg\"\r\nContent-Type: image/jpeg\r\n\r\n").into_bytes();
    body.extend_from_slice(frame);
    body.extend_from_slice(format!("\r\n--{BOUNDARY}\r\nContent-Disposition: form-data; name=\"query\"\r\n\r\n{query}\r\n--{BOUNDARY}--\r\n").as_bytes());
    body
}

const BOUNDARY: &str = "zsg-bench-boundary";

/// `concurrency` clients posting `bodies` in turn (each client from its own place in the list,
/// so that requests at once carry different frames) for `secs` seconds.
async fn load(url: String, bodies: Vec<Vec<u8>>, concurrency: usize, secs: f64) -> Run {
    let client = reqwest::Client::builder().pool_max_idle_per_host(64).tcp_nodelay(true).build().unwrap();
    let until = Instant::now() + Duration::from_secs_f64(secs);
    let (start, cpu_start) = (Instant::now(), cpu_seconds());
    let tasks: Vec<_> = (0..concurrency)
        .map(|k| {
            let (client, url, bodies) = (client.clone(), url.clone(), bodies.clone());
            tokio::spawn(async move {
                let (mut lat, mut errors, mut batches, mut timings) = (Vec::new(), 0usize, Vec::new(), Vec::new());
                let mut next = k * bodies.len() / concurrency.max(1);
                while Instant::now() < until {
                    let t = Instant::now();
                    let body = bodies[next % bodies.len()].clone();
                    next += 1;
                    match client.post(&url).header(reqwest::header::CONTENT_TYPE, format!("multipart/form-data; boundary={BOUNDARY}")).body(body).send().await {
                        Ok(r) if r.status().is_success() => {
                            let v: serde_json::Value = r.json().await.unwrap();
                            lat.push(t.elapsed().as_secs_f64() * 1e3);
                            batches.push(v["batch_size"].as_f64().unwrap_or(1.0));
                            timings.push(STAGES.map(|k| v["timing_ms"][k].as_f64().unwrap_or(f64::NAN)));
                        }
                        _ => errors += 1,
                    }
                }
                (lat, errors, batches, timings)
            })
        })
        .collect();
    let (mut lat, mut errors, mut batches, mut timings) = (Vec::new(), 0, Vec::new(), Vec::new());
    for t in tasks {
        let (l, e, b, tm) = t.await.unwrap();
        lat.extend(l);
        errors += e;
        batches.extend(b);
        timings.extend(tm);
    }
    let elapsed = start.elapsed().as_secs_f64();
    lat.sort_by(f64::total_cmp);
    let classifier = STAGES.iter().position(|s| *s == "classifier").unwrap();
    Run {
        rps: lat.len() as f64 / elapsed,
        p50: percentile(&lat, 0.5),
        p99: percentile(&lat, 0.99),
        errors,
        mean_batch: batches.iter().sum::<f64>() / batches.len().max(1) as f64,
        stages: std::array::from_fn(|k| median(timings.iter().map(|t| t[k]).collect())),
        classified: timings.iter().filter(|t| t[classifier] > 0.0).count() as f64 / timings.len().max(1) as f64,
        client_cores: (cpu_seconds() - cpu_start) / elapsed,
    }
}

/// The CPU time this process has used (user and system), in seconds: the load generator's own
/// cost, which the served rounds share the cores with and raw ONNX Runtime's do not.
fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    // After the command's closing parenthesis: state is field 3, utime and stime fields 14 and 15.
    let fields: Vec<&str> = stat.rsplit_once(')').map_or("", |(_, rest)| rest).split_whitespace().collect();
    let ticks = |i: usize| fields.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(f64::NAN);
    // The kernel's clock ticks are 100 a second on Linux.
    (ticks(11) + ticks(12)) / 100.0
}

/// Each of `frames` asked once (a frame the server has not seen) and then again with another
/// phrase (its features known), in turn: client-side latency medians of the first and the second.
async fn second_phrase(url: &str, frames: &[(Vec<u8>, String)]) -> (f64, f64) {
    let client = reqwest::Client::builder().tcp_nodelay(true).build().unwrap();
    let (mut first, mut second) = (Vec::new(), Vec::new());
    for (frame, query) in frames {
        for (phrase, out) in [(query.as_str(), &mut first), ("the cup", &mut second)] {
            let t = Instant::now();
            let r = client.post(url).header(reqwest::header::CONTENT_TYPE, format!("multipart/form-data; boundary={BOUNDARY}")).body(ground_body(frame, phrase)).send().await.unwrap();
            assert!(r.status().is_success());
            r.bytes().await.unwrap();
            out.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    (median(first), median(second))
}

/// Starts `bin serve` on a free port (at `max_batch`, else the server's default) and waits until
/// it is ready; returns it and its /ground URL.
fn serve(bin: &std::path::Path, bundle: &std::path::Path, ort: &std::path::Path, max_batch: Option<usize>, max_queue: usize, extra: &str) -> (std::process::Child, String) {
    let mut cmd = Command::new(bin);
    cmd.args(["serve", "--port", "0", "--max-queue", &max_queue.to_string(), "--model"]).arg(bundle).args(extra.split_whitespace()).env("ZSG_ORT_LIB", ort);
    if let Some(b) = max_batch {
        cmd.args(["--max-batch", &b.to_string()]);
    }
    started(cmd)
}

/// The FastAPI peer on the same bundle, laid out as ZSG_BENCH_PEER_ARGS says (default: one
/// single-threaded worker process a core, its measured best).
fn serve_peer(python: &str, bundle: &std::path::Path) -> (std::process::Child, String) {
    let args = std::env::var("ZSG_BENCH_PEER_ARGS").unwrap_or_else(|_| format!("--workers {} --threads 1", cores()));
    let mut cmd = Command::new(python);
    cmd.arg(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/peer/app.py")).arg("--model").arg(bundle).args(args.split_whitespace());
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

/// This binary against `baseline` (or the peer) and raw ONNX Runtime in alternating rounds, at
/// each one's default max batch: the comparison the README's performance tables come from, with the per-stage
/// medians of this binary's answers (where its time goes) and the servers' peak memory.
#[allow(clippy::too_many_arguments)]
fn compare(rt: &tokio::runtime::Runtime, bin: &std::path::Path, baseline: &std::path::Path, bundle: &std::path::Path, ort: &std::path::Path, frames: &[(Vec<u8>, String)], secs: f64, photo: bool) {
    const ROUNDS: usize = 5;
    let bodies = bodies(frames);
    let (args, baseline_args) = (std::env::var("ZSG_BENCH_ARGS").unwrap_or_default(), std::env::var("ZSG_BENCH_BASELINE_ARGS").unwrap_or_default());
    let (mut new, new_url) = serve(bin, bundle, ort, None, 256, &args);
    let peer = std::env::var("ZSG_BENCH_PEER").ok();
    let (mut old, old_url) = match &peer {
        Some(python) => serve_peer(python, bundle),
        None => {
            // A baseline from another commit may need that commit's bundle (ZSG_BENCH_BASELINE_BUNDLE).
            let theirs = std::env::var("ZSG_BENCH_BASELINE_BUNDLE").map(std::path::PathBuf::from).unwrap_or_else(|_| bundle.to_path_buf());
            serve(baseline, &theirs, ort, None, 256, &baseline_args)
        }
    };
    if peer.is_some() {
        agreement(rt, &new_url, &old_url, frames);
    }
    // Raw ONNX Runtime's two reference points: one session on every core (what a lone request can
    // get), and one single-threaded session per core side by side (the most the cores give).
    let (mut wide, mut per_core) = (RawOrt::load(bundle, ort, 1, cores(), &frames[0].0, photo), RawOrt::load(bundle, ort, cores(), 1, &frames[0].0, photo));
    let against = peer.as_ref().map_or_else(|| format!("{} [{baseline_args}]", baseline.display()), |_| "the FastAPI peer (tools/peer)".to_string());
    println!(
        "\nthis binary [{args}] against {against} and raw ONNX Runtime (default max batch, {ROUNDS} alternating rounds of {:.1} s each, medians):\n\n| concurrency | this req/s | baseline req/s | ratio | this p50 ms | baseline p50 ms | this p99 ms | baseline p99 ms | p99 ratio |\n|---|---|---|---|---|---|---|---|---|",
        secs / 2.0
    );
    let (mut raw, mut stages) = (Vec::new(), Vec::new());
    for c in [1usize, 4, 16] {
        let (mut a, mut b, mut ratios) = (Vec::new(), Vec::new(), Vec::new());
        for _ in 0..ROUNDS {
            let x = rt.block_on(load(new_url.clone(), bodies.clone(), c, secs / 2.0));
            let y = rt.block_on(load(old_url.clone(), bodies.clone(), c, secs / 2.0));
            ratios.push((x.rps / y.rps, x.p99 / y.p99));
            // Raw rounds interleave with the served ones: one session on every core beside
            // concurrency 1, one per core beside the highest concurrency; the frame's graphs
            // without and with the classifier, weighed by the share of answers that ran it.
            let mixed = |r: &mut RawOrt| {
                let (plain, named) = (r.round(secs / 4.0, false), r.round(secs / 4.0, true));
                let f = x.classified;
                (1.0 / ((1.0 - f) / plain.0 + f / named.0), plain.0, named.0, f)
            };
            match c {
                1 => raw.push(("wide", x.rps, mixed(&mut wide))),
                16 => raw.push(("per_core", x.rps, mixed(&mut per_core))),
                _ => {}
            }
            a.push(x);
            b.push(y);
        }
        let m = |runs: &[Run], f: &dyn Fn(&Run) -> f64| median(runs.iter().map(f).collect());
        println!(
            "| {c} | {:.1} | {:.1} | {:.3} | {:.1} | {:.1} | {:.1} | {:.1} | {:.3} |",
            m(&a, &|r| r.rps),
            m(&b, &|r| r.rps),
            median(ratios.iter().map(|r| r.0).collect()),
            m(&a, &|r| r.p50),
            m(&b, &|r| r.p50),
            m(&a, &|r| r.p99),
            m(&b, &|r| r.p99),
            median(ratios.iter().map(|r| r.1).collect()),
        );
        stages.push((c, STAGES.map(|k| m(&a, &|r| stage(r, k))), m(&a, &|r| r.p50), m(&b, &|r| r.p50), m(&a, &|r| r.classified), m(&a, &|r| r.client_cores)));
    }
    println!(
        "\nwhere this binary's time goes (medians of its answers' timing_ms; the client's p50 less the server's total is the HTTP, the multipart parse and the load generator's share):\n\n| concurrency | decode | preprocess | queue | detector | classifier | network | matching | server total | client p50 | HTTP and the rest | peer client p50 | answers the classifier ran for | load generator's cores |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
    );
    for (c, t, p50, peer_p50, classified, client) in stages {
        let at = |k: &str| t[STAGES.iter().position(|s| *s == k).unwrap()];
        println!(
            "| {c} | {:.2} | {:.2} | {:.2} | {:.1} | {:.1} | {:.1} | {:.2} | {:.1} | {p50:.1} | {:.1} | {peer_p50:.1} | {:.0} % | {client:.2} |",
            at("decode"),
            at("preprocess"),
            at("queue"),
            at("detector"),
            at("classifier"),
            at("network"),
            at("matching"),
            at("total"),
            p50 - at("total"),
            100.0 * classified
        );
    }
    let pick = |kind: &str| raw.iter().filter(|r| r.0 == kind).collect::<Vec<_>>();
    let (w, p) = (pick("wide"), pick("per_core"));
    let graphs = if photo { "the detector (and the classifier on four crops for the share of answers that ran it)" } else { "the detector and the ZSG network" };
    for (what, runs) in [(format!("1 session x {} threads", cores()), &w), (format!("{} sessions x 1 thread side by side", cores()), &p)] {
        println!(
            "raw ONNX Runtime, {what}, batch 1, {graphs}: {:.1} images/s ({:.1} without the classifier, {:.1} with it on every frame); this binary at concurrency {}: ratio {:.3}",
            median(runs.iter().map(|r| r.2 .0).collect()),
            median(runs.iter().map(|r| r.2 .1).collect()),
            median(runs.iter().map(|r| r.2 .2).collect()),
            if std::ptr::eq(runs, &w) { 1 } else { 16 },
            median(runs.iter().map(|r| r.1 / r.2 .0).collect()),
        );
    }
    println!(
        "server memory after the rounds (resident now / peak): this binary {:.1} / {:.1} MiB, the baseline {:.1} / {:.1} MiB (with its worker processes)",
        rss_mib(new.id(), "VmRSS"),
        rss_mib(new.id(), "VmHWM"),
        tree_mib(old.id(), "VmRSS"),
        tree_mib(old.id(), "VmHWM")
    );
    for child in [&mut new, &mut old] {
        let _ = child.kill();
        let _ = child.wait();
    }
}

/// How often the two servers' best boxes agree on the frames, each with its phrase (within 3
/// pixels on every side, or both not found): the peer must do the same work to be compared.
fn agreement(rt: &tokio::runtime::Runtime, ours: &str, theirs: &str, frames: &[(Vec<u8>, String)]) {
    let client = reqwest::Client::builder().tcp_nodelay(true).build().unwrap();
    let best = |url: &str, body: Vec<u8>| {
        let (client, url) = (client.clone(), url.to_string());
        async move {
            let r = client.post(&url).header(reqwest::header::CONTENT_TYPE, format!("multipart/form-data; boundary={BOUNDARY}")).body(body).send().await.unwrap();
            let v: serde_json::Value = r.json().await.unwrap();
            let b = &v["boxes"][0];
            (v["route"].as_str().unwrap_or("").to_string(), b.is_object().then(|| ["x1", "y1", "x2", "y2"].map(|k| b[k].as_f64().unwrap_or(f64::NAN))))
        }
    };
    let (mut same, mut routes) = (0, std::collections::BTreeMap::<String, (usize, usize)>::new());
    let n = frames.len().min(72);
    for (frame, query) in &frames[..n] {
        let body = ground_body(frame, query);
        let ((route, a), (_, b)) = rt.block_on(async { (best(ours, body.clone()).await, best(theirs, body).await) });
        let agree = match (a, b) {
            (Some(a), Some(b)) => a.iter().zip(b).all(|(x, y)| (x - y).abs() <= 3.0),
            (None, None) => true,
            _ => false,
        };
        same += agree as usize;
        let e = routes.entry(route).or_default();
        e.0 += agree as usize;
        e.1 += 1;
    }
    let by_route: Vec<String> = routes.iter().map(|(r, (a, t))| format!("{r} {a}/{t}")).collect();
    println!("\nthe peer's best box agrees with this binary's (within 3 px, or both none) on {same} of {n} frames ({})", by_route.join(", "));
}

/// A process's memory line `field` of /proc/PID/status (VmRSS: now, VmHWM: its peak) in MiB
/// (NaN where it cannot be read).
fn rss_mib(pid: u32, field: &str) -> f64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
    status.lines().find(|l| l.starts_with(field)).and_then(|l| l.split_whitespace().nth(1)).and_then(|k| k.parse::<f64>().ok()).map_or(f64::NAN, |k| k / 1024.0)
}

/// The same summed over the process and its children (a server of several worker processes).
fn tree_mib(pid: u32, field: &str) -> f64 {
    let children = std::fs::read_to_string(format!("/proc/{pid}/task/{pid}/children")).unwrap_or_default();
    rss_mib(pid, field) + children.split_whitespace().filter_map(|c| c.parse().ok()).map(|c| tree_mib(c, field)).sum::<f64>()
}

/// One HTTP/1.1 exchange on an open connection, as a minimal client does it (the request written
/// whole, the answer read to its Content-Length): the status. No client library's overhead
/// lands in what the burst measures.
async fn exchange(conn: &mut tokio::net::TcpStream, request: &[u8]) -> u16 {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    conn.write_all(request).await.unwrap();
    let (mut got, mut buf) = (Vec::new(), [0u8; 16384]);
    loop {
        let n = conn.read(&mut buf).await.unwrap();
        assert!(n > 0, "the server closed the connection mid-answer");
        got.extend_from_slice(&buf[..n]);
        let Some(end) = got.windows(4).position(|w| w == b"\r\n\r\n") else { continue };
        let head = String::from_utf8_lossy(&got[..end]).to_ascii_lowercase();
        let length: usize = head.lines().find_map(|l| l.strip_prefix("content-length:")).map_or(0, |v| v.trim().parse().unwrap());
        if got.len() >= end + 4 + length {
            return head[9..12].parse().unwrap();
        }
    }
}

/// A burst of `n` requests sent at once, on connections opened beforehand, to a server started
/// with `--max-queue 4`: how fast the refused ones hear 429, and whether the server then answers
/// normally. Prints the counts by status and the medians.
fn burst(rt: &tokio::runtime::Runtime, bin: &std::path::Path, bundle: &std::path::Path, ort: &std::path::Path, body: &[u8], n: usize) {
    let (mut child, url) = serve(bin, bundle, ort, None, 4, "");
    let addr = url.trim_start_matches("http://").trim_end_matches("/ground").to_string();
    let body = body.to_vec();
    let mut request = format!("POST /ground HTTP/1.1\r\nHost: {addr}\r\nContent-Type: multipart/form-data; boundary={BOUNDARY}\r\nContent-Length: {}\r\n\r\n", body.len()).into_bytes();
    request.extend_from_slice(&body);
    let results: Vec<(u16, f64)> = rt.block_on(async {
        let mut conns = Vec::new();
        for _ in 0..n {
            let c = tokio::net::TcpStream::connect(&addr).await.unwrap();
            c.set_nodelay(true).unwrap();
            conns.push(c);
        }
        let go = std::sync::Arc::new(tokio::sync::Barrier::new(n));
        let tasks: Vec<_> = conns
            .into_iter()
            .map(|mut c| {
                let (request, go) = (request.clone(), go.clone());
                tokio::spawn(async move {
                    go.wait().await;
                    let t = Instant::now();
                    let status = exchange(&mut c, &request).await;
                    (status, t.elapsed().as_secs_f64() * 1e3)
                })
            })
            .collect();
        let mut out = Vec::new();
        for t in tasks {
            out.push(t.await.unwrap());
        }
        out
    });
    let of = |code: u16| results.iter().filter(|r| r.0 == code).map(|r| r.1).collect::<Vec<_>>();
    let (ok, refused) = (of(200), of(429));
    let others = results.len() - ok.len() - refused.len();
    let after = rt.block_on(async {
        let mut c = tokio::net::TcpStream::connect(&addr).await.unwrap();
        let t = Instant::now();
        (exchange(&mut c, &request).await, t.elapsed().as_secs_f64() * 1e3)
    });
    println!(
        "\nburst of {n} requests at once, --max-queue 4: {} answered 200 (median {:.1} ms), {} refused 429 (median {:.1} ms, slowest {:.1} ms), {others} other; the next request: {} in {:.1} ms",
        ok.len(),
        median(ok),
        refused.len(),
        median(refused.clone()),
        refused.iter().copied().fold(f64::NAN, f64::max),
        after.0,
        after.1
    );
    let _ = child.kill();
    let _ = child.wait();
}

/// A camera frame as clients send it: a rendered scene, 640×480 JPEG at quality 90.
fn jpeg_frame(seed: usize) -> Vec<u8> {
    let scene = generate_scene(&SynthConfig::default(), seed);
    let mut out = Vec::new();
    image::RgbImage::from_raw(640, 480, scene.rgb).unwrap().write_with_encoder(image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 90)).unwrap();
    out
}

/// The frames and phrases sent: with ZSG_BENCH_PHOTOS=DIR, the present-object queries of the
/// labelled dataset there, each on its photograph scaled to 640×480 and marked in one corner so
/// that no two of the ZSG_BENCH_FRAMES (default 240) are the same frame: the server keeps the
/// features of its last few frames, and a camera's frames are never the same twice. Else as
/// many rendered scenes and "the red coffee mug" (ZSG_BENCH_FRAMES=1: one scene, the same frame
/// every time, as a still camera sends it).
fn frames() -> Vec<(Vec<u8>, String)> {
    let count: usize = std::env::var("ZSG_BENCH_FRAMES").ok().and_then(|s| s.parse().ok()).unwrap_or(240).max(1);
    let Ok(dir) = std::env::var("ZSG_BENCH_PHOTOS") else { return (1..=count).map(|seed| (jpeg_frame(seed), "the red coffee mug".to_string())).collect() };
    let dir = std::path::Path::new(&dir);
    let query = std::env::var("ZSG_BENCH_QUERY").ok();
    let all: Vec<zsg_serve::dataset::Sample> = zsg_serve::dataset::read_jsonl(&dir.join("samples.jsonl")).unwrap();
    let samples: Vec<zsg_serve::dataset::Sample> = all.into_iter().filter(|s| !s.absent).collect();
    let photos: std::collections::HashMap<String, image::RgbImage> =
        samples.iter().map(|s| (s.image.clone(), image::open(dir.join(&s.image)).unwrap().resize_exact(640, 480, image::imageops::FilterType::Triangle).to_rgb8())).collect();
    (0..count)
        .map(|i| {
            let s = &samples[i % samples.len()];
            let mut im = photos[&s.image].clone();
            for b in 0..16 {
                im.put_pixel(b, 0, image::Rgb(if i >> b & 1 == 1 { [255; 3] } else { [0; 3] }));
            }
            let mut out = Vec::new();
            im.write_with_encoder(image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 90)).unwrap();
            (out, query.clone().unwrap_or_else(|| s.query.clone()))
        })
        .collect()
}

fn bodies(frames: &[(Vec<u8>, String)]) -> Vec<Vec<u8>> {
    frames.iter().map(|(f, q)| ground_body(f, q)).collect()
}

fn main() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let bundle = std::env::var("ZSG_BENCH_BUNDLE").map(std::path::PathBuf::from).unwrap_or_else(|_| root.join(zsg_serve::config::DEFAULT_MODEL));
    let ort = std::env::var("ZSG_ORT_LIB").map(std::path::PathBuf::from).unwrap_or_else(|_| zsg_serve::config::default_ort_library());
    let secs: f64 = std::env::var("ZSG_BENCH_SECONDS").ok().and_then(|s| s.parse().ok()).unwrap_or(8.0);
    let batches: Vec<usize> = std::env::var("ZSG_BENCH_BATCHES").unwrap_or_else(|_| "1,4".into()).split(',').filter_map(|s| s.parse().ok()).collect();
    let bin = root.join("target/release/zsg");
    assert!(bin.exists(), "build the release binary first (cargo build --release)");
    println!("bundle {} · {} s per point · {} cores · {}", bundle.display(), secs, cores(), cpu());
    let frames = frames();
    let bodies = bodies(&frames);
    println!("{} distinct request bodies", bodies.len());
    let rt = tokio::runtime::Runtime::new().unwrap();
    if !batches.is_empty() {
        let (ort1, ort4) = (raw_ort_batch(&bundle, &ort, secs, 1), raw_ort_batch(&bundle, &ort, secs, 4));
        println!("raw ONNX Runtime, 1 session x {} threads: batch 1 {ort1:.1} images/s; batch 4 {ort4:.1} images/s", cores());
        println!("\n| max batch | concurrency | requests/s | p50 ms | p99 ms | mean batch | errors | vs raw ORT b1 | detector ms | trunk ms | classifier ms | network ms | matching ms |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|");
        for &mb in &batches {
            let (mut child, url) = serve(&bin, &bundle, &ort, Some(mb), 256, "");
            for c in [1usize, 4, 16] {
                let r = rt.block_on(load(url.clone(), bodies.clone(), c, secs));
                let p = ["detector", "trunk", "classifier", "network", "matching"].map(|k| stage(&r, k));
                println!(
                    "| {mb} | {c} | {:.1} | {:.1} | {:.1} | {:.2} | {} | {:.2} | {:.1} | {:.1} | {:.1} | {:.1} | {:.2} |",
                    r.rps,
                    r.p50,
                    r.p99,
                    r.mean_batch,
                    r.errors,
                    r.rps / ort1,
                    p[0],
                    p[1],
                    p[2],
                    p[3],
                    p[4]
                );
            }
            println!("\nmax batch {mb}: server peak RSS after the load {:.1} MiB", rss_mib(child.id(), "VmHWM"));
            let (first, second) = rt.block_on(second_phrase(&url, &frames[..frames.len().min(40)]));
            println!("\nmax batch {mb}: a frame's first phrase {first:.1} ms, a second phrase on it {second:.1} ms (client-side medians, one at a time, {} frames)", frames.len().min(40));
            let _ = child.kill();
            let _ = child.wait();
        }
    }
    if let Some(baseline) = std::env::var("ZSG_BENCH_BASELINE").ok().or_else(|| std::env::var("ZSG_BENCH_PEER").ok().map(|_| bin.display().to_string())) {
        compare(&rt, &bin, std::path::Path::new(&baseline), &bundle, &ort, &frames, secs, std::env::var("ZSG_BENCH_PHOTOS").is_ok());
    }
    burst(&rt, &bin, &bundle, &ort, &bodies[0], 64);
}
