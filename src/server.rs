//! `zsg serve`: loads the bundle, starts the batcher, warms the model with one real inference,
//! then serves until a termination signal, after which readiness turns off and in-flight
//! requests get `ZSG_SHUTDOWN_TIMEOUT_S` to finish.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;

use crate::api::{self, health::ModelInfo, AppState};
use crate::batcher::{Backend, BatchConfig, Batcher, ModelInput};
use crate::bundle::{Bundle, BundleError};
use crate::capture::{CaptureLimits, CaptureStore};
use crate::config::ServeArgs;
use crate::grounding::{Grounder, LoadedModel, MemoryBudget, ModelHandle};
use crate::input::Limits;
use crate::listen::ConnectionLimits;
use crate::metrics::Metrics;
use crate::model::session::{BatchInputs, OrtModel, RawOutput};
use crate::model::ModelError;

/// A backend that sleeps before each batch (ZSG_TEST_INFERENCE_DELAY_MS).
struct Delayed(OrtModel, Duration);

impl Backend for Delayed {
    fn run(&mut self, batch: &BatchInputs) -> Result<Vec<RawOutput>, ModelError> {
        std::thread::sleep(self.1);
        Backend::run(&mut self.0, batch)
    }
}

/// Explains how to get a model when the bundle is missing.
pub fn missing_model_help(err: &BundleError, dir: &std::path::Path) -> String {
    match err {
        BundleError::Model(ModelError::Missing { .. }) => format!(
            "{err}\n\nThe default bundle lives in the repository at {default}; zsg finds it from the repository root or \
             next to a binary built in the repository (target/release/zsg) or installed beside share/zsg-serve/{default}; \
             else pass --model DIR (or ZSG_MODEL), or train and export one (see training/README.md). \
             For a small test bundle: make fixture (writes target/fixture-bundle).",
            default = crate::config::DEFAULT_MODEL
        ),
        _ => format!("cannot load the model bundle {}: {err}", dir.display()),
    }
}

/// Runs the server to completion.
pub async fn run(args: ServeArgs) -> anyhow::Result<()> {
    let dir = args.model.model.clone();
    let threads = args.model.threads();
    let (lib, d) = (args.model.ort_lib.clone(), dir.clone());
    let bundle = tokio::task::spawn_blocking(move || Bundle::load(&d, &lib, threads)).await?.map_err(|e| anyhow::anyhow!(missing_model_help(&e, &dir)))?;
    let Bundle { manifest, preprocessor, decoder, model, dir: model_dir } = bundle;
    let metrics = Arc::new(Metrics::new());
    let batching = BatchConfig { max_batch: args.max_batch.max(1), max_wait_us: args.max_wait_us, max_queue: args.max_queue.max(1) };
    // Instances beyond the first: more sessions of the same graph, each with its own threads; and
    // the solo session. Made on a lowered thread, so that ONNX Runtime's own threads inherit the
    // compute priority (`crate::priority`).
    let (path, m, lib) = (model_dir.join(&manifest.model), manifest.clone(), args.model.ort_lib.clone());
    let (instances, solo_threads) = (args.model.instances(), args.model.solo_threads());
    let (models, solo) = tokio::task::spawn_blocking(move || -> anyhow::Result<(Vec<OrtModel>, Option<OrtModel>)> {
        crate::priority::lower_this_thread();
        let session = |threads: usize, spin: bool| -> anyhow::Result<OrtModel> { Ok(OrtModel::load(crate::model::session::environment(&lib)?, &path, &m, threads, spin)?) };
        let mut models = vec![model];
        for _ in 1..instances {
            models.push(session(threads, false)?);
        }
        let solo = match solo_threads {
            0 => None,
            n => Some(session(n, true)?),
        };
        Ok((models, solo))
    })
    .await??;
    tracing::info!(instances = models.len(), threads, solo_threads, "model sessions loaded");
    let batcher = match args.test_inference_delay_ms {
        0 => Batcher::spawn_instances(models, solo, batching, metrics.clone()),
        ms => {
            let slow = |m| Delayed(m, Duration::from_millis(ms));
            Batcher::spawn_instances(models.into_iter().map(slow).collect(), solo.map(slow), batching, metrics.clone())
        }
    };
    let ready = Arc::new(AtomicBool::new(false));
    let state = Arc::new(AppState {
        ready: ready.clone(),
        info: ModelInfo {
            model: manifest.name.clone(),
            model_dir: model_dir.display().to_string(),
            input_size: [manifest.image.width, manifest.image.height],
            clahe: manifest.clahe.enabled,
            vocabulary: preprocessor.words.len(),
            max_query_tokens: manifest.words.max_query_len,
            anchors: manifest.anchor_count(),
            precision: manifest.precision().to_string(),
            provenance: manifest.provenance.clone(),
        },
        // Requests in decode, preprocessing and the queue, plus the batch running.
        grounder: Grounder::new(
            ModelHandle::new(LoadedModel { name: manifest.name.clone(), preprocessor, decoder, batcher }),
            metrics.clone(),
            Duration::from_millis(args.request_timeout_ms),
            batching.max_queue + batching.max_batch,
            MemoryBudget::new(args.frame_budget_mib << 20, "ZSG_FRAME_BUDGET_MIB"),
        ),
        metrics,
        captures: Arc::new(CaptureStore::new(args.capture_dir.clone(), CaptureLimits { max_samples: args.capture_max_samples, max_bytes: args.capture_max_mib << 20 })),
        uploads: MemoryBudget::new(args.upload_budget_mib << 20, "ZSG_UPLOAD_BUDGET_MIB"),
        limits: Limits { body_bytes: args.body_limit, image_pixels: args.max_pixels, ..Limits::default() },
        api_key: args.api_key.clone().filter(|k| !k.is_empty()),
        ws: crate::api::ws::WsConfig {
            max_connections: args.max_ws.max(1),
            max_message_bytes: args.ws_max_message,
            idle_timeout_s: args.ws_idle_s,
            ping_interval_s: args.ws_ping_s,
            write_timeout_s: args.ws_write_timeout_s,
        },
        ws_slots: Arc::new(tokio::sync::Semaphore::new(args.max_ws.max(1))),
        shutdown: tokio::sync::broadcast::channel(1).0,
    });
    let listener = tokio::net::TcpListener::bind((args.host.as_str(), args.port)).await.with_context(|| format!("cannot bind {}:{}", args.host, args.port))?;
    let addr = listener.local_addr()?;
    println!("zsg serving {} on http://{addr} (docs at http://{addr}/docs)", manifest.name);

    // Warm-up: one real inference through the batcher before reporting ready.
    let warm = state.clone();
    tokio::spawn(async move {
        let model = warm.grounder.model().current();
        let p = &model.preprocessor;
        let image = vec![0f32; 3 * p.width * p.height];
        let qvec = vec![0f32; p.words.dim];
        let started = Instant::now();
        match model.batcher.infer(ModelInput { image, qvec }, started + Duration::from_secs(120), 120_000).await {
            Ok(_) => {
                warm.ready.store(true, Ordering::Release);
                tracing::info!(ms = started.elapsed().as_millis() as u64, "model warmed up; ready");
                println!("ready");
            }
            Err(e) => tracing::error!(error = %e, "warm-up inference failed; staying not ready"),
        }
    });

    let app = api::router(state.clone(), &args.cors_origins);
    let (flag, streams) = (ready.clone(), state.shutdown.clone());
    let stop = async move {
        crate::shutdown::signal().await;
        flag.store(false, Ordering::Release);
        println!("shutting down: readiness off, draining in-flight requests and streams");
        // Streams finish their grounding in flight, send it, and close with 1001.
        let _ = streams.send(());
    };
    let limits = ConnectionLimits { max_connections: args.max_connections, header_timeout: Duration::from_secs(args.header_timeout_s.max(1)) };
    let draining = crate::listen::serve(listener, app, limits, stop).await?;
    let grace = Duration::from_secs(args.shutdown_timeout_s);
    if tokio::time::timeout(grace, draining.wait()).await.is_err() {
        // Requests were dropped unanswered: say so in the exit status, not only in the log.
        anyhow::bail!("in-flight requests did not finish within {} s (ZSG_SHUTDOWN_TIMEOUT_S); exiting with them unanswered", args.shutdown_timeout_s);
    }
    // Upgraded streams outlive their HTTP connections: wait until each has given back its slot.
    let all = u32::try_from(state.ws.max_connections).unwrap_or(u32::MAX);
    if tokio::time::timeout(grace, state.ws_slots.acquire_many(all)).await.is_err() {
        anyhow::bail!("streams did not close within {} s (ZSG_SHUTDOWN_TIMEOUT_S); exiting with them open", args.shutdown_timeout_s);
    }
    Ok(())
}
