//! `zsg serve`: loads the bundle, starts the batcher, warms the model with one real inference,
//! then serves until a termination signal, after which readiness turns off and in-flight
//! requests get `ZSG_SHUTDOWN_TIMEOUT_S` to finish.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;

use crate::api::access::{Access, Administration};
use crate::api::roots::Roots;
use crate::api::{self, AppState};
use crate::batcher::BatchConfig;
use crate::bundle::BundleError;
use crate::capture::{CaptureLimits, CaptureStore};
use crate::config::ServeArgs;
use crate::finetune::{FinetuneSettings, Jobs};
use crate::fleet::{CaptureSet, Fleet, Store};
use crate::grounding::{Grounder, MemoryBudget, ModelHandle};
use crate::input::Limits;
use crate::listen::ConnectionLimits;
use crate::metrics::Metrics;
use crate::model::ModelError;
use crate::models::{self, LoadError, LoadSettings, Models};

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

/// Keeps what captures teach beside them (`bank.json` in the capture directory), starting from
/// what it holds less the examples of captures deleted since (a crash between a delete and its
/// save). A bank that cannot be read is set aside with a warning: grounding never waits on it.
async fn keep_taught(state: &Arc<AppState>, capture_dir: &std::path::Path) {
    let file = capture_dir.join("bank.json");
    if let Err(e) = state.grounder.taught().keep_in(file.clone()) {
        tracing::warn!(error = %e, "the taught examples could not be read; what captures teach is kept in memory only until the file is removed or mended");
        return;
    }
    let Some(bank) = state.grounder.taught().snapshot() else { return };
    let Ok((samples, _)) = state.captures.list().await else { return };
    let mut sources: Vec<&str> = bank.examples().iter().map(|e| e.source.as_str()).collect();
    sources.dedup();
    for gone in sources.into_iter().filter(|src| !samples.iter().any(|s| s.id == *src)) {
        if let Err(e) = state.grounder.forget(gone) {
            tracing::warn!(error = %e, "a deleted capture's examples could not be forgotten");
        }
    }
}

/// Runs the server to completion.
pub async fn run(args: ServeArgs) -> anyhow::Result<()> {
    let dir = args.model.model.clone();
    let metrics = Arc::new(Metrics::new());
    let batching = BatchConfig { max_batch: args.max_batch.max(1), max_wait_us: args.max_wait_us, max_queue: args.max_queue.max(1) };
    let settings = LoadSettings {
        ort_lib: args.model.ort_lib.clone(),
        instances: args.model.instances(),
        threads: args.model.threads(),
        solo_threads: args.model.solo_threads(),
        batching,
        test_delay: Duration::from_millis(args.test_inference_delay_ms),
    };
    let (s, m, d) = (settings.clone(), metrics.clone(), dir.clone());
    let (model, bundle) = tokio::task::spawn_blocking(move || models::load(&d, &s, m)).await?.map_err(|e| match e {
        LoadError::Bundle(b) => anyhow::anyhow!(missing_model_help(&b, &dir)),
        other => anyhow::anyhow!("cannot serve the model bundle {}: {other}", dir.display()),
    })?;
    let handle = ModelHandle::new(model);
    let models = Arc::new(Models::new(handle.clone(), bundle.clone(), settings, metrics.clone()));
    let limits = CaptureLimits { max_samples: args.capture_max_samples, max_bytes: args.capture_max_mib << 20 };
    let store = args.database_url.as_deref().map(Store::new).transpose().map_err(anyhow::Error::msg)?;
    let (ready, draining) = (Arc::new(AtomicBool::new(false)), Arc::new(AtomicBool::new(false)));
    let listener = tokio::net::TcpListener::bind((args.host.as_str(), args.port)).await.with_context(|| format!("cannot bind {}:{}", args.host, args.port))?;
    let addr = listener.local_addr()?;
    let access = Access::new(args.api_key.clone(), args.admin_key.clone(), !addr.ip().is_loopback());
    if access.administration() == Administration::Off {
        tracing::warn!(
            "administration is off: the server listens on {addr}, beyond loopback, and ZSG_ADMIN_KEY is not set; captures cannot be written or deleted, nor models fine-tuned, reloaded or rolled back (set ZSG_ADMIN_KEY to allow them to its holder)"
        );
    }
    let non_empty = |dirs: &[std::path::PathBuf], default: Vec<std::path::PathBuf>| if dirs.iter().all(|d| d.as_os_str().is_empty()) { default } else { dirs.to_vec() };
    let bundle_roots = non_empty(&args.bundle_roots, vec![bundle.dir.parent().map(std::path::Path::to_path_buf).unwrap_or_default(), args.finetune_dir.clone()]);
    let dataset_roots = non_empty(&args.dataset_roots, vec![args.capture_dir.clone()]);
    // Requests in decode, preprocessing and the queue, plus the batch running.
    let grounder = Arc::new(
        Grounder::new(
            handle,
            metrics.clone(),
            Duration::from_millis(args.request_timeout_ms),
            batching.max_queue + batching.max_batch,
            MemoryBudget::new(args.frame_budget_mib << 20, "ZSG_FRAME_BUDGET_MIB"),
        )
        .with_frames(args.model.frames),
    );
    let fleet = store.map(|store| {
        let replica = args.replica_name.clone().unwrap_or_else(|| format!("{}:{}", crate::config::host_name(), addr.port()));
        tracing::info!(replica, store = store.at(), "a replica of a fleet: captures, what they teach and the bundle in service are shared");
        Arc::new(Fleet::new(store, replica, limits, grounder.clone(), models.clone(), args.finetune_dir.join("fleet-bundles")))
    });
    let captures = match &fleet {
        Some(f) => CaptureSet::Shared(f.clone()),
        None => CaptureSet::Local(Arc::new(CaptureStore::new(args.capture_dir.clone(), limits))),
    };
    let state = Arc::new(AppState {
        ready: ready.clone(),
        draining: draining.clone(),
        models: models.clone(),
        jobs: Arc::new(Jobs::new(
            FinetuneSettings {
                python: args.train_python.clone(),
                serving_image: args.serving_image,
                training_dir: args.training_dir.clone(),
                work_dir: args.finetune_dir.clone(),
                threads: crate::config::cores(),
            },
            models,
        )),
        grounder,
        metrics,
        captures,
        fleet: fleet.clone(),
        uploads: MemoryBudget::new(args.upload_budget_mib << 20, "ZSG_UPLOAD_BUDGET_MIB"),
        limits: Limits { body_bytes: args.body_limit, image_pixels: args.max_pixels, ..Limits::default() },
        access,
        bundle_roots: Roots::new(&bundle_roots, "ZSG_BUNDLE_ROOTS"),
        dataset_roots: Roots::new(&dataset_roots, "ZSG_DATASET_ROOTS"),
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
    match &state.fleet {
        Some(fleet) => {
            tokio::spawn(crate::fleet::follow(fleet.clone(), state.shutdown.subscribe()));
        }
        None => keep_taught(&state, &args.capture_dir).await,
    }
    println!("zsg serving {} on http://{addr} (docs at http://{addr}/docs)", bundle.version);

    // Warm-up: one real inference through the batcher before reporting ready.
    let warm = state.clone();
    tokio::spawn(async move {
        match models::warm_up(&warm.grounder.model().current()).await {
            Ok(took) => {
                warm.ready.store(true, Ordering::Release);
                tracing::info!(ms = took.as_millis() as u64, "model warmed up; ready");
                println!("ready");
            }
            Err(e) => tracing::error!(error = %e, "warm-up inference failed; staying not ready"),
        }
    });

    let app = api::router(state.clone(), &args.cors_origins);
    let (flag, streams) = (draining.clone(), state.shutdown.clone());
    let stop = async move {
        crate::shutdown::signal().await;
        flag.store(true, Ordering::Release);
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
