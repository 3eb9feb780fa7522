//! The queue and the one inference worker. [`Batcher`] is a cheap handle; the state lives in a
//! single task fed over a bounded channel. The worker takes the first waiting job and every job
//! queued behind it, up to `max_batch` (continuous batching: a batch is what arrived while the
//! previous one ran); a lone job starts at once, and only a batch that already has company waits
//! up to `max_wait` to fill. It drops jobs whose client has gone or whose deadline passed,
//! runs the backend once for the batch off the runtime, and answers each job on its oneshot.
//! A panicking backend answers its batch with an internal error and marks the batcher unhealthy
//! (readiness off) until the backend has recovered; the worker then goes on with the next batch.
//!
//! With several instances (each a session with its share of the cores) there may also be a *solo*
//! backend using every core: a batch of one that finds no other instance running goes to it, so
//! a request alone gets the latency of all cores, and under load each core runs its own batch.

use std::panic::AssertUnwindSafe;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tokio::sync::{mpsc, oneshot};

use crate::metrics::Metrics;
use crate::model::session::{BatchInputs, OrtModel, RawOutput};
use crate::model::ModelError;

/// What the worker runs batches on: the ONNX model, or a stand-in in tests.
pub trait Backend: Send + 'static {
    /// Runs one batch; one output per input, in order.
    fn run(&mut self, batch: &BatchInputs) -> Result<Vec<RawOutput>, ModelError>;

    /// Makes the backend usable again after `run` panicked (default: nothing to repair). An
    /// error leaves the batcher unhealthy for good: the orchestrator should restart the server.
    fn recover(&mut self) -> Result<(), ModelError> {
        Ok(())
    }
}

impl Backend for OrtModel {
    fn run(&mut self, batch: &BatchInputs) -> Result<Vec<RawOutput>, ModelError> {
        OrtModel::run(self, batch)
    }
}

/// Model inputs of one request.
pub struct ModelInput {
    /// Normalised image.
    pub image: Vec<f32>,
    /// Word vectors.
    pub qvec: Vec<f32>,
    /// The detector's image (bundles with the composed route), or none.
    pub detector_image: Option<Vec<f32>>,
    /// The trunk's image (phrases matched against taught examples), or none.
    pub trunk_image: Option<Vec<f32>>,
    /// Crops of the frame for the classifier (phrases whose noun only ImageNet's classes name), or none.
    pub classifier_crops: Option<Vec<f32>>,
}

/// A finished inference.
#[derive(Debug)]
pub struct Done {
    /// Raw model output for this request.
    pub output: RawOutput,
    /// Milliseconds between submit and the batch starting.
    pub queue_ms: f64,
    /// Milliseconds the batch's inference took.
    pub inference_ms: f64,
    /// How many requests shared the batch.
    pub batch_size: usize,
}

/// Why a job produced no result.
#[derive(Debug, thiserror::Error)]
#[allow(missing_docs)] // each variant's message names its fields
pub enum BatchError {
    /// The queue is full.
    #[error("the server is at capacity ({capacity} requests queued); retry after {retry_after_s} s")]
    QueueFull { capacity: usize, retry_after_s: u64 },
    /// The deadline passed.
    #[error("no result within {timeout_ms} ms (ZSG_REQUEST_TIMEOUT_MS)")]
    Timeout { timeout_ms: u64 },
    /// The worker is gone (shutting down).
    #[error("the inference worker has stopped")]
    Closed,
    /// The backend failed.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// The backend panicked on this request's batch (a bug: it is logged).
    #[error("the inference backend crashed on this batch ({0}); the request can be retried")]
    Panicked(String),
}

struct Job {
    input: ModelInput,
    enqueued: Instant,
    deadline: Instant,
    reply: oneshot::Sender<Result<Done, BatchError>>,
}

/// Batching knobs.
#[derive(Clone, Copy, Debug, serde::Serialize, utoipa::ToSchema)]
pub struct BatchConfig {
    /// Most requests per inference call.
    pub max_batch: usize,
    /// Longest a batch that already has company waits to fill, in microseconds.
    pub max_wait_us: u64,
    /// Most requests waiting; beyond it requests get 429.
    pub max_queue: usize,
}

/// Handle to the queue; clone freely.
#[derive(Clone)]
pub struct Batcher {
    /// Submission side of the bounded queue.
    tx: mpsc::Sender<Job>,
    /// Knobs, for Retry-After and messages.
    config: BatchConfig,
    /// Where queue and batch metrics go.
    metrics: Arc<Metrics>,
    /// False while a backend recovers from a panic, and for good once a worker has stopped.
    healthy: Arc<AtomicBool>,
}

/// What the workers share: the queue, the knobs, and the solo backend with what decides its use.
struct Shared<B> {
    /// The receiving side of the queue; workers take turns at it.
    rx: tokio::sync::Mutex<mpsc::Receiver<Job>>,
    /// Batch size and wait.
    config: BatchConfig,
    /// Where batch metrics go.
    metrics: Arc<Metrics>,
    /// The batcher's readiness (see [`Batcher::healthy`]).
    healthy: Arc<AtomicBool>,
    /// Workers running a batch now: a batch of one that finds none may take the solo backend.
    busy: AtomicUsize,
    /// The every-core backend for lone requests (a mutex only to share it: one user at a time by
    /// construction, as only a worker that found `busy` at zero takes it).
    solo: Option<Mutex<B>>,
}

impl Batcher {
    /// Starts the worker task on the current runtime.
    pub fn spawn<B: Backend>(backend: B, config: BatchConfig, metrics: Arc<Metrics>) -> Self {
        Self::spawn_instances(vec![backend], None, config, metrics)
    }

    /// Starts one worker per backend (model instances), all fed from the one queue: under load
    /// each runs its own batch, so every core works on its own inference. `solo`, if given, runs
    /// the batches of one that arrive while no instance is busy (see the module docs).
    pub fn spawn_instances<B: Backend>(backends: Vec<B>, solo: Option<B>, config: BatchConfig, metrics: Arc<Metrics>) -> Self {
        let (tx, rx) = mpsc::channel(config.max_queue.max(1));
        let healthy = Arc::new(AtomicBool::new(true));
        let shared = Arc::new(Shared { rx: tokio::sync::Mutex::new(rx), config, metrics: metrics.clone(), healthy: healthy.clone(), busy: AtomicUsize::new(0), solo: solo.map(Mutex::new) });
        for backend in backends {
            tokio::spawn(worker(backend, shared.clone()));
        }
        Self { tx, config, metrics, healthy }
    }

    /// Whether the worker can run batches (false after a backend panic until it has recovered).
    pub fn healthy(&self) -> bool {
        self.healthy.load(Ordering::Acquire)
    }

    /// Queues one request and waits for its result until `deadline`.
    pub async fn infer(&self, input: ModelInput, deadline: Instant, timeout_ms: u64) -> Result<Done, BatchError> {
        let (reply, rx) = oneshot::channel();
        let job = Job { input, enqueued: Instant::now(), deadline, reply };
        match self.tx.try_send(job) {
            Ok(()) => self.metrics.queue_depth.inc(),
            Err(mpsc::error::TrySendError::Full(_)) => {
                // A full queue drains in about (queue / batch) inference calls: a second is ample.
                return Err(BatchError::QueueFull { capacity: self.config.max_queue, retry_after_s: 1 });
            }
            Err(mpsc::error::TrySendError::Closed(_)) => return Err(BatchError::Closed),
        }
        match tokio::time::timeout_at(deadline.into(), rx).await {
            Ok(Ok(result)) => result,
            Ok(Err(_)) => Err(BatchError::Closed),
            Err(_) => Err(BatchError::Timeout { timeout_ms }),
        }
    }

    /// The knobs in force.
    pub fn config(&self) -> BatchConfig {
        self.config
    }
}

/// The next batch: the first waiting job and those queued behind it (see the module docs).
/// Workers take turns at the queue; the one holding it gathers, then lets go before running.
async fn next_batch(rx: &tokio::sync::Mutex<mpsc::Receiver<Job>>, config: &BatchConfig) -> Option<Vec<Job>> {
    let mut rx = rx.lock().await;
    let mut jobs = vec![rx.recv().await?];
    while jobs.len() < config.max_batch {
        match rx.try_recv() {
            Ok(j) => jobs.push(j),
            Err(_) => break,
        }
    }
    // Company means load: then a short wait may fill the batch. Alone, nothing waits.
    let max_wait = Duration::from_micros(config.max_wait_us);
    if jobs.len() > 1 && !max_wait.is_zero() {
        let until = tokio::time::Instant::now() + max_wait;
        while jobs.len() < config.max_batch {
            match tokio::time::timeout_at(until, rx.recv()).await {
                Ok(Some(j)) => jobs.push(j),
                _ => break,
            }
        }
    }
    Some(jobs)
}

/// The panic's message, for the log and the error.
fn panic_message(panic: &(dyn std::any::Any + Send)) -> String {
    panic.downcast_ref::<&str>().map(|s| s.to_string()).or_else(|| panic.downcast_ref::<String>().cloned()).unwrap_or_else(|| "no message".into())
}

/// Locks the solo backend; a panic inside it is recovered from separately, so poison is ignored.
fn lock<B>(solo: &Mutex<B>) -> std::sync::MutexGuard<'_, B> {
    solo.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

async fn worker<B: Backend>(mut backend: B, shared: Arc<Shared<B>>) {
    let (config, metrics) = (shared.config, shared.metrics.clone());
    while let Some(mut jobs) = next_batch(&shared.rx, &config).await {
        metrics.queue_depth.sub(jobs.len() as i64);
        let now = Instant::now();
        jobs.retain_mut(|j| {
            if j.reply.is_closed() {
                metrics.skipped.with_label_values(&["client_gone"]).inc();
                return false;
            }
            if j.deadline <= now {
                metrics.skipped.with_label_values(&["deadline"]).inc();
                // The waiting side has timed out already; nothing to send.
                return false;
            }
            true
        });
        if jobs.is_empty() {
            continue;
        }
        // Alone: no other worker is running a batch, and nobody shares this one.
        let solo = shared.busy.fetch_add(1, Ordering::AcqRel) == 0 && jobs.len() == 1 && shared.solo.is_some();
        let started = Instant::now();
        let sh = shared.clone();
        let ran = tokio::task::spawn_blocking(move || {
            crate::priority::lower_this_thread();
            let batch = BatchInputs {
                images: jobs.iter().map(|j| j.input.image.as_slice()).collect(),
                queries: jobs.iter().map(|j| j.input.qvec.as_slice()).collect(),
                detector_images: jobs.iter().map(|j| j.input.detector_image.as_deref()).collect(),
                trunk_images: jobs.iter().map(|j| j.input.trunk_image.as_deref()).collect(),
                classifier_crops: jobs.iter().map(|j| j.input.classifier_crops.as_deref()).collect(),
            };
            let result = match sh.solo.as_ref().filter(|_| solo) {
                Some(s) => std::panic::catch_unwind(AssertUnwindSafe(|| lock(s).run(&batch))),
                None => std::panic::catch_unwind(AssertUnwindSafe(|| backend.run(&batch))),
            };
            (backend, result, jobs)
        })
        .await;
        shared.busy.fetch_sub(1, Ordering::AcqRel);
        let Ok((back, result, jobs)) = ran else {
            // Only a panic outside the backend lands here; the backend went with it.
            tracing::error!("the inference worker failed; stopping it (restart the server)");
            shared.healthy.store(false, Ordering::Release);
            return;
        };
        backend = back;
        let result = match result {
            Ok(r) => r,
            Err(panic) => {
                let why = panic_message(panic.as_ref());
                tracing::error!(panic = %why, batch = jobs.len(), solo, "inference backend panicked; answering its batch with an error and recovering");
                shared.healthy.store(false, Ordering::Release);
                for j in jobs {
                    let _ = j.reply.send(Err(BatchError::Panicked(why.clone())));
                }
                let sh = shared.clone();
                let Ok((back, recovered)) = tokio::task::spawn_blocking(move || {
                    let r = match sh.solo.as_ref().filter(|_| solo) {
                        Some(s) => lock(s).recover(),
                        None => backend.recover(),
                    };
                    (backend, r)
                })
                .await
                else {
                    tracing::error!("the inference backend panicked while recovering; stopping the worker (restart the server)");
                    return;
                };
                backend = back;
                match recovered {
                    Ok(()) => shared.healthy.store(true, Ordering::Release),
                    Err(e) => tracing::error!(error = %e, "inference backend did not recover; staying not ready (restart the server)"),
                }
                continue;
            }
        };
        let inference_ms = started.elapsed().as_secs_f64() * 1e3;
        metrics.batch_size.observe(jobs.len() as f64);
        metrics.inference_seconds.observe(inference_ms / 1e3);
        let n = jobs.len();
        match result {
            Ok(outputs) if outputs.len() == n => {
                for (j, output) in jobs.into_iter().zip(outputs) {
                    let queue_ms = (started - j.enqueued).as_secs_f64() * 1e3;
                    metrics.queue_seconds.observe(queue_ms / 1e3);
                    let _ = j.reply.send(Ok(Done { output, queue_ms, inference_ms, batch_size: n }));
                }
            }
            Ok(outputs) => {
                for j in jobs {
                    let _ = j.reply.send(Err(BatchError::Model(ModelError::Inference(format!("backend returned {} outputs for {n} inputs", outputs.len())))));
                }
            }
            Err(e) => {
                let msg = e.to_string();
                for j in jobs {
                    let _ = j.reply.send(Err(BatchError::Model(ModelError::Inference(msg.clone()))));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests;
