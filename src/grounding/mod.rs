//! The grounding core: from decoded frames, a phrase and options to the answer — preprocess (off
//! the async runtime) → batcher → box decoding → geometry — with the request's deadline and
//! metrics. It knows nothing of HTTP: `POST /ground`, the WebSocket stream and `zsg ground` all
//! call [`Grounder::ground`] and turn its [`Grounding`] into their wire form.

mod budget;
mod features;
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
use crate::compose::{Bank, CandidateFeatures, Example, Route};
use crate::config::Frames;
use crate::frame::{DepthFrame, RgbFrame};
use crate::geometry::mask::{self, Rle};
use crate::geometry::{self, Cloud, NoCloud};
use crate::metrics::Metrics;
use crate::model::classifier::ClassifiedBoxes;
use crate::model::session::RawOutput;
use crate::model::ScoredBox;
use crate::preprocess::{phrase, PreprocessError};
use features::{FeatureCache, Features, FrameKey};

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
    /// What the frame is (None: the server's setting).
    pub frames: Option<Frames>,
    /// Whether each box with a cloud also gets its mask in the image (COCO run-length).
    pub mask: bool,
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
    /// Decoding the frames (set by callers that decode them: the core is given decoded frames).
    pub decode: f64,
    /// Image and query preprocessing.
    pub preprocess: f64,
    /// Waiting in the batcher's queue.
    pub queue: f64,
    /// The batch's inference (0 when the frame's features were known and none was needed).
    pub inference: f64,
    /// Of the inference: the detector (0 when its maps of the frame were known).
    pub detector: f64,
    /// Of the inference: the trunk (0 when not needed or known).
    pub trunk: f64,
    /// Of the inference: the classifier (0 when not needed or known).
    pub classifier: f64,
    /// Of the inference: the ZSG network.
    pub network: f64,
    /// Choosing among the candidates (the composed route) or decoding the network's boxes.
    pub matching: f64,
    /// Cutting the clouds from the depth frame.
    pub cloud: f64,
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
    /// When asked for (`Options::mask`), with depth: each box's mask in the image pixels its
    /// cloud covers (None for a box without a cloud).
    pub masks: Option<Vec<Option<Rle>>>,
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
    /// Why the phrase could not be searched for, when so (a noun no part of the model knows),
    /// or that the frame gate sent the frame to the ZSG network.
    pub phrase_warning: Option<String>,
    /// The frame gate's probability that the frame is one of our renderer's scenes (bundles
    /// with a gate), whichever part answered.
    pub render_probability: Option<f32>,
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
    /// The detector's maps and the trunk's tokens of the last few frames.
    features: Arc<FeatureCache>,
    /// What frames are unless a request says (the server's `--frames`).
    default_frames: Frames,
}

/// The time and batches one phrase's answer took, over its inferences.
#[derive(Default)]
struct Spent {
    /// Preprocessing, milliseconds.
    preprocess: f64,
    /// Waiting in the queue, milliseconds.
    queue: f64,
    /// Inference, milliseconds.
    inference: f64,
    /// Of the inference, by part.
    parts: crate::model::session::PartTimes,
    /// The largest batch it shared (0: no inference was needed).
    batch_size: usize,
}

impl Spent {
    fn add(&mut self, preprocess: f64, done: &crate::batcher::Done) {
        self.preprocess += preprocess;
        self.queue += done.queue_ms;
        self.inference += done.inference_ms;
        let p = done.output.parts;
        self.parts.detector += p.detector;
        self.parts.trunk += p.trunk;
        self.parts.classifier += p.classifier;
        self.parts.network += p.network;
        self.batch_size = self.batch_size.max(done.batch_size);
    }
}

/// What is left to do for a phrase on a frame.
enum Work {
    /// The frame's features are known: only the phrase to read (and the milliseconds it took).
    Known(crate::preprocess::PreparedQuery, f64),
    /// An inference to run, with the trunk's image where the trunk must run.
    Infer(crate::preprocess::Prepared, Option<Vec<f32>>),
}

/// A request's place in the core, held until it is answered.
pub type Admission = tokio::sync::OwnedSemaphorePermit;

impl Grounder {
    /// A core answering with `model`, each request within `timeout`, at most `capacity` at once
    /// (those in the batcher's queue and batch included), their decoded frames within `frames`.
    pub fn new(model: ModelHandle, metrics: Arc<Metrics>, timeout: Duration, capacity: usize, frames: MemoryBudget) -> Self {
        Self {
            model,
            metrics,
            timeout,
            admission: Arc::new(tokio::sync::Semaphore::new(capacity.max(1))),
            cpu: CpuPool::new(crate::config::cores()),
            frames,
            taught: Taught::default(),
            features: Arc::default(),
            default_frames: Frames::Auto,
        }
    }

    /// The same core, taking frames as `frames` says unless a request says otherwise.
    pub fn with_frames(mut self, frames: Frames) -> Self {
        self.default_frames = frames;
        self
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
        let mut examples = self.examples(frame, phrase, &[xyxy]).await?;
        examples.iter_mut().for_each(|e| e.source = source.to_string());
        let noun = examples.first().map(|e| e.noun.clone());
        self.remember(examples)?;
        Ok(noun)
    }

    /// The examples the objects in `boxes` (frame pixels) of `frame` make under the noun of
    /// `phrase`, their source left empty for the caller to name; none where the bundle has no
    /// trunk or the phrase names no kind of object. Changes nothing.
    pub async fn examples(&self, frame: &RgbFrame, phrase: &str, boxes: &[[f32; 4]]) -> Result<Vec<Example>, GroundError> {
        let model = self.model.current();
        let (Some(composer), Some(_)) = (model.composer.as_ref(), model.preprocessor.trunk_size) else { return Ok(Vec::new()) };
        let Some(bank) = composer.bank() else { return Ok(Vec::new()) };
        let parsed = phrase::parse(phrase);
        if parsed.noun.is_empty() || boxes.is_empty() {
            return Ok(Vec::new());
        }
        let noun = parsed.noun.join(" ");
        let start = Instant::now();
        let deadline = start + self.timeout;
        let timeout_ms = self.timeout.as_millis() as u64;
        let (m, pixels, (w, h)) = (model.clone(), frame.pixels.clone(), (frame.width as usize, frame.height as usize));
        let trunk_image = self.cpu.run_by(deadline, move || m.preprocessor.trunk_image(&pixels, w, h)).await?.ok_or(BatchError::Timeout { timeout_ms })?;
        // No network image: the batch runs the trunk alone for this item.
        let input = ModelInput { image: Vec::new(), qvec: Vec::new(), detector_image: None, trunk_image, classifier_crops: None };
        let done = model.batcher.infer(input, deadline, timeout_ms).await?;
        let Some(tokens) = done.output.tokens.as_deref() else { return Ok(Vec::new()) };
        let patches = bank.frame(tokens);
        Ok(boxes.iter().map(|b| Bank::example(&patches, [b[0] / w as f32, b[1] / h as f32, b[2] / w as f32, b[3] / h as f32], &noun, "")).collect())
    }

    /// Adds examples to what this server was taught (saved where it keeps them).
    pub fn remember(&self, examples: Vec<Example>) -> Result<(), GroundError> {
        if examples.is_empty() {
            return Ok(());
        }
        let base = self.model.current().composer.as_ref().and_then(|c| c.bank().map(Bank::empty_like));
        let Some(base) = base else { return Ok(()) };
        self.taught.change(|| base, |b| examples.into_iter().for_each(|e| b.push(e))).map_err(|e| GroundError::Taught(e.to_string()))
    }

    /// Forgets what `source` taught; says whether it had taught anything.
    pub fn forget(&self, source: &str) -> Result<bool, GroundError> {
        let mut had = false;
        if self.taught.snapshot().is_some_and(|b| b.examples().iter().any(|e| e.source == source)) {
            self.taught.change(|| unreachable!("a bank that holds the source exists"), |b| had = b.forget(source)).map_err(|e| GroundError::Taught(e.to_string()))?;
        }
        Ok(had)
    }

    /// Replaces everything taught with `examples` (a replica catching up with its fleet's store);
    /// a bundle without a prototype bank keeps none.
    pub fn replace_taught(&self, examples: Vec<Example>) {
        let base = self.model.current().composer.as_ref().and_then(|c| c.bank().map(Bank::empty_like));
        self.taught.set(base.map(|mut b| {
            examples.into_iter().for_each(|e| b.push(e));
            Arc::new(b)
        }));
    }

    /// Grounds the request's phrase in its frame.
    pub async fn ground(&self, req: Request) -> Result<Grounding, GroundError> {
        let Request { frame, depth, query, options, start } = req;
        let mut answers = self.ground_all(frame, depth, vec![query], options, start).await?;
        Ok(answers.remove(0))
    }

    /// Grounds each of `queries` in one frame, answers in their order: the frame's features are
    /// computed for the first and reused by the others.
    pub async fn ground_all(&self, frame: RgbFrame, depth: Option<(DepthFrame, Intrinsics)>, queries: Vec<String>, options: Options, start: Instant) -> Result<Vec<Grounding>, GroundError> {
        let (frame, depth) = (Arc::new(frame), depth.map(Arc::new));
        let Some((first, rest)) = queries.split_first() else { return Ok(Vec::new()) };
        let first = self.one(&frame, &depth, first, options, start).await?;
        let rest = futures::future::try_join_all(rest.iter().map(|q| self.one(&frame, &depth, q, options, start))).await?;
        Ok(std::iter::once(first).chain(rest).collect())
    }

    /// What is known of a frame after an inference: its new features added to the old, and kept.
    fn learn(&self, key: FrameKey, known: Features, out: &RawOutput) -> Features {
        let now = Features { maps: out.detections.clone().or(known.maps), tokens: out.tokens.clone().or(known.tokens), classes: known.classes };
        if now.maps.is_some() || now.tokens.is_some() {
            self.features.put(key, now.clone());
        }
        now
    }

    /// The frame's strongest boxes (on the detector's maps in `known`) as the classifier names them.
    async fn classify(&self, model: &Arc<LoadedModel>, frame: &Arc<RgbFrame>, known: &Features, deadline: Instant, spent: &mut Spent) -> Result<Arc<ClassifiedBoxes>, GroundError> {
        let timeout_ms = self.timeout.as_millis() as u64;
        let (Some(composer), Some(maps)) = (model.composer.as_ref(), known.maps.as_ref()) else {
            return Ok(Arc::new(ClassifiedBoxes { boxes: Vec::new(), objectness: Vec::new(), probs: Vec::new() }));
        };
        let (boxes, objectness): (Vec<[f32; 4]>, Vec<f32>) = composer.classifier_boxes(maps, frame.width, frame.height).into_iter().unzip();
        if boxes.is_empty() {
            return Ok(Arc::new(ClassifiedBoxes { boxes, objectness, probs: Vec::new() }));
        }
        let (m, f, b) = (model.clone(), frame.clone(), boxes.clone());
        let (crops, millis) = self
            .cpu
            .run_by(deadline, move || {
                let began = Instant::now();
                (m.preprocessor.classifier_crops(&f.pixels, f.width as usize, f.height as usize, &b), began.elapsed().as_secs_f64() * 1e3)
            })
            .await?
            .ok_or(BatchError::Timeout { timeout_ms })?;
        let done = model.batcher.infer(ModelInput { image: Vec::new(), qvec: Vec::new(), detector_image: None, trunk_image: None, classifier_crops: crops }, deadline, timeout_ms).await?;
        spent.add(millis, &done);
        let probs = done.output.class_probs.unwrap_or_default();
        if probs.len() != boxes.len() {
            return Err(GroundError::Batch(BatchError::Model(crate::model::ModelError::Inference(format!("the classifier named {} of {} boxes", probs.len(), boxes.len())))));
        }
        Ok(Arc::new(ClassifiedBoxes { boxes, objectness, probs }))
    }

    /// One phrase on a frame: its features from the cache where the frame was seen, the rest
    /// from the batcher.
    async fn one(&self, frame: &Arc<RgbFrame>, depth: &Option<Arc<(DepthFrame, Intrinsics)>>, query: &str, options: Options, start: Instant) -> Result<Grounding, GroundError> {
        let model = self.model.current();
        let deadline = start + self.timeout;
        let timeout_ms = self.timeout.as_millis() as u64;
        let phrase = phrase::parse(query);
        let options = Options { frames: Some(options.frames.unwrap_or(self.default_frames)), ..options };
        let taught = self.taught.snapshot();
        let detect = route::needs_detector(&model, &phrase);
        let tokens = route::needs_tokens(&model, &phrase, taught.as_deref());
        let (m, f) = (model.clone(), frame.clone());
        let key = self.cpu.run_by(deadline, move || FrameKey::of(&m.name, &f)).await?.ok_or(BatchError::Timeout { timeout_ms })?;
        let mut known = self.features.get(&key);
        let mut spent = Spent::default();
        let composer = model.composer.as_ref();
        // Known in advance (so the network need not run) where the frames are said to be
        // photographs or renders, or the bundle's gate decides; the route answers the same way.
        let frames = options.frames.unwrap_or_default();
        let is_photo = |k: &Features| k.maps.as_ref().is_some_and(|maps| composer.is_some_and(|c| (frames != Frames::Auto || c.gates()) && route::is_photo(c, maps, frames)));
        // Where a gate decides, the detector (and the trunk, for a taught noun) run first, on
        // their own: on a photograph the network's answer would go unread.
        if composer.is_some_and(|c| c.gates()) && (known.maps.is_none() || (tokens && known.tokens.is_none() && is_photo(&known))) {
            let (m, f, want_maps, want_tokens) = (model.clone(), frame.clone(), known.maps.is_none(), tokens && known.tokens.is_none());
            let (detector_image, trunk_image, millis) = self
                .cpu
                .run_by(deadline, move || {
                    let began = Instant::now();
                    let (w, h) = (f.width as usize, f.height as usize);
                    let d = if want_maps { m.preprocessor.detector_image(&f.pixels, w, h) } else { None };
                    let t = if want_tokens { m.preprocessor.trunk_image(&f.pixels, w, h) } else { None };
                    (d, t, began.elapsed().as_secs_f64() * 1e3)
                })
                .await?
                .ok_or(BatchError::Timeout { timeout_ms })?;
            let done = model.batcher.infer(ModelInput { image: Vec::new(), qvec: Vec::new(), detector_image, trunk_image, classifier_crops: None }, deadline, timeout_ms).await?;
            spent.add(millis, &done);
            known = self.learn(key.clone(), known, &done.output);
        }
        // On a photograph, a noun only ImageNet's classes name: the classifier names the frame's
        // strongest boxes, once a frame.
        if known.classes.is_none() && is_photo(&known) && route::needs_classes(&model, &phrase, taught.as_deref()) {
            let classes = self.classify(&model, frame, &known, deadline, &mut spent).await?;
            known.classes = Some(classes);
            self.features.put(key.clone(), known.clone());
        }
        let (m, f, q, photo) = (model.clone(), frame.clone(), query.to_string(), is_photo(&known));
        let (wanted_maps, wanted_tokens) = (detect && known.maps.is_none(), tokens && known.tokens.is_none());
        let work = self
            .cpu
            .run_by(deadline, move || {
                let began = Instant::now();
                if photo {
                    return m.preprocessor.query(&q).map(|p| Work::Known(p, began.elapsed().as_secs_f64() * 1e3));
                }
                m.preprocessor.prepare(&f.pixels, f.width as usize, f.height as usize, &q, options.clahe).map(|mut p| {
                    let (w, h) = (f.width as usize, f.height as usize);
                    p.detector_image = p.detector_image.filter(|_| wanted_maps);
                    let trunk = if wanted_tokens { m.preprocessor.trunk_image(&f.pixels, w, h) } else { None };
                    Work::Infer(p, trunk)
                })
            })
            .await?
            .ok_or(BatchError::Timeout { timeout_ms })?;
        let classified = known.classes.take();
        let (prepared_query, out) = match work? {
            Work::Known(q, ms) => {
                spent.preprocess += ms;
                (q, RawOutput { logits: Vec::new(), regression: Vec::new(), plural_logit: None, detections: known.maps, tokens: known.tokens, class_probs: None, parts: Default::default() })
            }
            Work::Infer(p, trunk_image) => {
                self.metrics.preprocess_seconds.observe(p.millis / 1e3);
                let input = ModelInput { image: p.image, qvec: p.query.vectors.clone(), detector_image: p.detector_image, trunk_image, classifier_crops: None };
                let done = model.batcher.infer(input, deadline, timeout_ms).await?;
                spent.add(p.millis, &done);
                let learned = self.learn(key, known, &done.output);
                (p.query, RawOutput { detections: learned.maps, tokens: learned.tokens, ..done.output })
            }
        };
        let matching = Instant::now();
        let route::Routed { answer, route, noun, candidates, best_box, warning, render_probability } =
            route::answer(&model, &phrase, &prepared_query, &out, classified.as_deref(), frame, taught.as_deref(), options)?;
        let matching_ms = matching.elapsed().as_secs_f64() * 1e3;
        let (image, orientation) = ((frame.width, frame.height), frame.orientation);
        let cloud = Instant::now();
        let (boxes, clouds, masks, depth_warning) = match depth.clone() {
            Some(dk) => {
                let boxes = answer.boxes;
                let f = frame.clone();
                let want_masks = options.mask;
                self.cpu
                    .run(move || {
                        let (d, k) = &*dk;
                        let clouds = geometry::clouds(d, k, &f.pixels, f.width, f.height, boxes.iter().map(|b| b.parts()));
                        let of = |c: &Cloud| mask::encode(&mask::pixels(c, (d.width, d.height), (f.width, f.height)), f.width, f.height);
                        let masks = want_masks.then(|| clouds.iter().map(|c| c.as_ref().ok().map(of)).collect());
                        (boxes, Some(clouds), masks, geometry::implausible_units(d))
                    })
                    .await?
            }
            None => (answer.boxes, None, None, None),
        };
        let cloud_ms = if depth.is_some() { cloud.elapsed().as_secs_f64() * 1e3 } else { 0.0 };
        Ok(Grounding {
            query: query.to_string(),
            tokens: prepared_query.tokens,
            unknown_words: prepared_query.unknown,
            image,
            orientation,
            boxes,
            clouds,
            masks,
            depth_warning,
            found: answer.found,
            best_confidence: answer.best_confidence,
            model: model.name.clone(),
            route,
            noun,
            candidates,
            best_box,
            phrase_warning: warning,
            render_probability,
            batch_size: spent.batch_size,
            timing: StageTimes {
                decode: 0.0,
                preprocess: spent.preprocess,
                queue: spent.queue,
                inference: spent.inference,
                detector: spent.parts.detector,
                trunk: spent.parts.trunk,
                classifier: spent.parts.classifier,
                network: spent.parts.network,
                matching: matching_ms,
                cloud: cloud_ms,
                total: start.elapsed().as_secs_f64() * 1e3,
            },
        })
    }
}
