//! The grounding core: from decoded frames, a phrase and options to the answer — preprocess (off
//! the async runtime) → batcher → box decoding → geometry — with the request's deadline and
//! metrics. It knows nothing of HTTP: `POST /ground`, the WebSocket stream and `zsg ground` all
//! call [`Grounder::ground`] and turn its [`Grounding`] into their wire form.

mod budget;
mod handle;
mod pool;
mod route;
mod taught;

use std::sync::Arc;
use std::time::{Duration, Instant};

pub use budget::{BudgetError, MemoryBudget, Reservation};
pub use handle::{LoadedModel, ModelHandle};
pub use pool::{CpuPool, PoolError};
pub use taught::Taught;

use crate::batcher::{BatchError, ModelInput};
use crate::camera::Intrinsics;
use crate::compose::{CandidateFeatures, Route};
use crate::frame::{DepthFrame, RgbFrame};
use crate::geometry::{self, Cloud, NoCloud};
use crate::metrics::Metrics;
use crate::model::ScoredBox;
use crate::preprocess::{phrase, PreprocessError};

/// What to ask besides the phrase.
#[derive(Clone, Copy, Debug)]
pub struct Options {
    /// Distinct boxes wanted.
    pub top_k: usize,
    /// Minimum score.
    pub min_score: f32,
    /// Minimum calibrated confidence (None: the model's threshold).
    pub min_confidence: Option<f32>,
    /// CLAHE override (None: the model's default).
    pub clahe: Option<bool>,
}

/// One grounding to do.
pub struct Request {
    /// The RGB frame.
    pub frame: RgbFrame,
    /// The registered depth frame and the intrinsics to read it with, when clouds are wanted.
    pub depth: Option<(DepthFrame, Intrinsics)>,
    /// The phrase.
    pub query: String,
    /// How to answer.
    pub options: Options,
    /// When the request arrived: its deadline and total time count from here.
    pub start: Instant,
}

/// Milliseconds spent in each stage.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StageTimes {
    /// Image and query preprocessing.
    pub preprocess: f64,
    /// Waiting in the batcher's queue.
    pub queue: f64,
    /// The batch's inference.
    pub inference: f64,
    /// From arrival to the answer.
    pub total: f64,
}

/// The answer to a [`Request`].
pub struct Grounding {
    /// The phrase as asked.
    pub query: String,
    /// Its tokens as the model read them.
    pub tokens: Vec<String>,
    /// Tokens the model has no word vector for.
    pub unknown_words: Vec<String>,
    /// The RGB frame's width and height (upright: after its EXIF orientation).
    pub image: (u32, u32),
    /// The EXIF orientation (1-8) applied to the frame on decode (1: none).
    pub orientation: u8,
    /// Boxes that passed the thresholds, best first.
    pub boxes: Vec<ScoredBox>,
    /// With depth: each box's cloud, or why it has none.
    pub clouds: Option<Vec<Result<Cloud, NoCloud>>>,
    /// With depth in implausible units (a median outside the depths cameras see): what the
    /// mistake likely is. The clouds are still made, from the depths as read.
    pub depth_warning: Option<String>,
    /// Whether any box passed the confidence threshold.
    pub found: bool,
    /// The best box's confidence before the threshold (calibrated bundles only).
    pub best_confidence: Option<f32>,
    /// The model that answered.
    pub model: String,
    /// Which part of it answered.
    pub route: Route,
    /// For the composed route: the noun as its lexicon knew it and the detector classes searched.
    pub noun: Option<(String, Vec<String>)>,
    /// For the composed route: every candidate's box and the features its confidence weighed, best first.
    pub candidates: Vec<CandidateFeatures>,
    /// The best candidate's box, found or not.
    pub best_box: Option<[f32; 4]>,
    /// Why the phrase could not be searched for, when so (a noun no part of the model knows).
    pub phrase_warning: Option<String>,
    /// How many requests shared the inference batch.
    pub batch_size: usize,
    /// Where the time went.
    pub timing: StageTimes,
}

/// Why a grounding produced no answer.
#[derive(Debug, thiserror::Error)]
pub enum GroundError {
    /// The phrase could not be prepared.
    #[error(transparent)]
    Preprocess(#[from] PreprocessError),
    /// Queue full, deadline passed, worker gone or inference failed.
    #[error(transparent)]
    Batch(#[from] BatchError),
    /// An option this model cannot honour.
    #[error("invalid `{field}`: {problem}")]
    Option {
        /// The option's name.
        field: &'static str,
        /// What is wrong with it.
        problem: String,
    },
    /// A stage's task failed unexpectedly.
    #[error(transparent)]
    Internal(#[from] PoolError),
    /// The frames would need more memory than the frame budget holds.
    #[error("the frames are too large to decode: {0}")]
    Memory(BudgetError),
    /// The taught examples could not be saved.
    #[error("the taught examples could not be saved: {0}")]
    Taught(String),
}

/// The grounding core.
pub struct Grounder {
    /// The current model and its stages.
    model: ModelHandle,
    /// Where stage timings go.
    metrics: Arc<Metrics>,
    /// How long a request may take, from its arrival.
    timeout: Duration,
    /// One permit per request between its arrival and its answer (decode, preprocessing, queue,
    /// inference): a request that finds none is refused before any work is spent on it.
    admission: Arc<tokio::sync::Semaphore>,
    /// Where the CPU work of requests runs, callers' decoding included.
    cpu: CpuPool,
    /// The memory decoded frames may take at once, reserved before they are decoded.
    frames: MemoryBudget,
    /// What this server was taught (its captures' prototype bank), whichever bundle serves.
    taught: Taught,
}

/// A request's place in the core, held until it is answered.
pub type Admission = tokio::sync::OwnedSemaphorePermit;

impl Grounder {
    /// A core answering with `model`, each request within `timeout`, at most `capacity` at once
    /// (those in the batcher's queue and batch included), their decoded frames within `frames`.
    pub fn new(model: ModelHandle, metrics: Arc<Metrics>, timeout: Duration, capacity: usize, frames: MemoryBudget) -> Self {
        Self { model, metrics, timeout, admission: Arc::new(tokio::sync::Semaphore::new(capacity.max(1))), cpu: CpuPool::new(crate::config::cores()), frames, taught: Taught::default() }
    }

    /// Reserves `bytes` of the frame budget for decoding a request's frames, waiting for them
    /// until `deadline` (504 beyond); callers shrink it to what the decoded frames keep and hold
    /// it until the request is answered.
    pub async fn reserve_frames(&self, bytes: u64, deadline: Instant) -> Result<Reservation, GroundError> {
        self.frames.reserve_by(bytes, deadline).await.map_err(|e| match e {
            BudgetError::Deadline => GroundError::Batch(BatchError::Timeout { timeout_ms: self.timeout.as_millis() as u64 }),
            other => GroundError::Memory(other),
        })
    }

    /// The pool the core runs its CPU work on; callers decode their frames on it too.
    pub fn cpu(&self) -> &CpuPool {
        &self.cpu
    }

    /// A place for one more request, or `QueueFull` at once when every place is taken: callers
    /// ask before reading or decoding anything, so overload costs almost nothing.
    pub fn admit(&self) -> Result<Admission, GroundError> {
        self.admission.clone().try_acquire_owned().map_err(|_| {
            let capacity = self.model.current().batcher.config().max_queue;
            GroundError::Batch(BatchError::QueueFull { capacity, retry_after_s: 1 })
        })
    }

    /// The handle on the model, to read its settings or swap it.
    pub fn model(&self) -> &ModelHandle {
        &self.model
    }

    /// How long a request may take, from its arrival.
    pub fn timeout(&self) -> Duration {
        self.timeout
    }

    /// What this server was taught.
    pub fn taught(&self) -> &Taught {
        &self.taught
    }

    /// Teaches the object in box `xyxy` (frame pixels) of `frame` under the noun of `phrase`, as
    /// coming from `source` (a capture's id). Says the noun taught, or None where the bundle has
    /// no trunk or the phrase names no kind of object.
    pub async fn teach(&self, frame: &RgbFrame, phrase: &str, xyxy: [f32; 4], source: &str) -> Result<Option<String>, GroundError> {
        let model = self.model.current();
        let (Some(composer), Some(_)) = (model.composer.as_ref(), model.preprocessor.trunk_size) else { return Ok(None) };
        let Some(bank) = composer.bank() else { return Ok(None) };
        let parsed = phrase::parse(phrase);
        if parsed.noun.is_empty() {
            return Ok(None);
        }
        let noun = parsed.noun.join(" ");
        let start = Instant::now();
        let deadline = start + self.timeout;
        let timeout_ms = self.timeout.as_millis() as u64;
        let (m, pixels, (w, h)) = (model.clone(), frame.pixels.clone(), (frame.width as usize, frame.height as usize));
        let trunk_image = self.cpu.run_by(deadline, move || m.preprocessor.trunk_image(&pixels, w, h)).await?.ok_or(BatchError::Timeout { timeout_ms })?;
        let p = &model.preprocessor;
        // The network runs beside the trunk in every batch: it is given a blank frame and word.
        let input = ModelInput { image: vec![0f32; 3 * p.width * p.height], qvec: vec![0f32; p.words.dim], detector_image: None, trunk_image };
        let done = model.batcher.infer(input, deadline, timeout_ms).await?;
        let Some(tokens) = done.output.tokens.as_deref() else { return Ok(None) };
        let fractions = [xyxy[0] / w as f32, xyxy[1] / h as f32, xyxy[2] / w as f32, xyxy[3] / h as f32];
        let patches = bank.frame(tokens);
        self.taught.change(|| bank.empty_like(), |b| b.add(&patches, fractions, &noun, source)).map_err(|e| GroundError::Taught(e.to_string()))?;
        Ok(Some(noun))
    }

    /// Forgets what `source` taught; says whether it had taught anything.
    pub fn forget(&self, source: &str) -> Result<bool, GroundError> {
        let mut had = false;
        if self.taught.snapshot().is_some_and(|b| b.examples().iter().any(|e| e.source == source)) {
            self.taught.change(|| unreachable!("a bank that holds the source exists"), |b| had = b.forget(source)).map_err(|e| GroundError::Taught(e.to_string()))?;
        }
        Ok(had)
    }

    /// Grounds the request's phrase in its frame.
    pub async fn ground(&self, req: Request) -> Result<Grounding, GroundError> {
        let Request { frame, depth, query, options, start } = req;
        let model = self.model.current();
        let deadline = start + self.timeout;
        let m = model.clone();
        let timeout_ms = self.timeout.as_millis() as u64;
        let phrase = phrase::parse(&query);
        let taught = self.taught.snapshot();
        let detect = route::needs_detector(&model, &phrase);
        let tokens = route::needs_tokens(&model, &phrase, taught.as_deref());
        let (frame, prepared, trunk_image, query) = self
            .cpu
            .run_by(deadline, move || {
                let p = m.preprocessor.prepare(&frame.pixels, frame.width as usize, frame.height as usize, &query, options.clahe);
                let trunk = if tokens { m.preprocessor.trunk_image(&frame.pixels, frame.width as usize, frame.height as usize) } else { None };
                (frame, p, trunk, query)
            })
            .await?
            .ok_or(BatchError::Timeout { timeout_ms })?;
        let prepared = prepared?;
        self.metrics.preprocess_seconds.observe(prepared.millis / 1e3);
        let input = ModelInput { image: prepared.image, qvec: prepared.query.vectors, detector_image: prepared.detector_image.filter(|_| detect), trunk_image };
        let done = model.batcher.infer(input, deadline, timeout_ms).await?;
        let route::Routed { answer, route, noun, candidates, best_box, warning } = route::answer(&model, &phrase, &done.output, &frame, taught.as_deref(), options)?;
        let (image, orientation) = ((frame.width, frame.height), frame.orientation);
        let (boxes, clouds, depth_warning) = match depth {
            Some((d, k)) => {
                let boxes = answer.boxes;
                self.cpu
                    .run(move || {
                        let clouds = geometry::clouds(&d, &k, &frame.pixels, frame.width, frame.height, boxes.iter().map(|b| b.parts()));
                        (boxes, Some(clouds), geometry::implausible_units(&d))
                    })
                    .await?
            }
            None => (answer.boxes, None, None),
        };
        Ok(Grounding {
            query,
            tokens: prepared.query.tokens,
            unknown_words: prepared.query.unknown,
            image,
            orientation,
            boxes,
            clouds,
            depth_warning,
            found: answer.found,
            best_confidence: answer.best_confidence,
            model: model.name.clone(),
            route,
            noun,
            candidates,
            best_box,
            phrase_warning: warning,
            batch_size: done.batch_size,
            timing: StageTimes { preprocess: prepared.millis, queue: done.queue_ms, inference: done.inference_ms, total: start.elapsed().as_secs_f64() * 1e3 },
        })
    }
}
