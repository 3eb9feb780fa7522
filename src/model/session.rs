//! The ONNX Runtime session: loads the graph through `ort` (ONNX Runtime as a shared library
//! from the pinned `onnxruntime` wheel), checks its inputs and outputs against the manifest, and
//! runs batches.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, OnceLock, Weak};

use ort::environment::Environment;
use ort::session::Session;
use ort::value::{Tensor, ValueType};

use super::classifier::Classifier;
use super::detector::{Detector, DetectorMaps};
use super::manifest::Manifest;
use super::trunk::{PatchTokens, Trunk};
use super::ModelError;

static ENVIRONMENT: OnceLock<Environment> = OnceLock::new();

/// Loads the ONNX Runtime library once per process.
pub fn environment(library: &Path) -> Result<&'static Environment, ModelError> {
    if let Some(env) = ENVIRONMENT.get() {
        return Ok(env);
    }
    if !library.exists() {
        return Err(ModelError::OrtLibrary { path: library.display().to_string(), problem: "no such file".into() });
    }
    let builder = ort::init_from(library).map_err(|e| ModelError::OrtLibrary { path: library.display().to_string(), problem: e.to_string() })?;
    let env = builder.with_name("zsg").build().map_err(|e| ModelError::OrtLibrary { path: library.display().to_string(), problem: e.to_string() })?;
    Ok(ENVIRONMENT.get_or_init(|| env))
}

/// One batch of model inputs, already laid out as the graph wants them.
pub struct BatchInputs<'a> {
    /// Normalised images, one 3×H×W slice per item.
    pub images: Vec<&'a [f32]>,
    /// Word vectors per item, tokens×dim.
    pub queries: Vec<&'a [f32]>,
    /// The detector's image per item (3×S×S, 0..255), for bundles with the composed route; `None`
    /// for an item that does not need it (the same frame's maps are already known).
    pub detector_images: Vec<Option<&'a [f32]>>,
    /// The trunk's image per item (3×S×S, ImageNet-normalised), for items whose phrase is matched
    /// against taught examples; `None` for the rest (the trunk costs more than everything else).
    pub trunk_images: Vec<Option<&'a [f32]>>,
    /// Crops of the item's frame for the classifier (each 3×S×S, 0..255, one after another), for
    /// items whose phrase needs boxes named by ImageNet's classes; `None` for the rest.
    pub classifier_crops: Vec<Option<&'a [f32]>>,
}

/// Raw outputs for one item.
#[derive(Clone, Debug)]
pub struct RawOutput {
    /// Anchor logits, one per anchor.
    pub logits: Vec<f32>,
    /// Regression, 4 per anchor.
    pub regression: Vec<f32>,
    /// Logit that the query refers to several objects, from bundles with a plurality output.
    pub plural_logit: Option<f32>,
    /// The detector's maps of the item's frame, when its detector image was given.
    pub detections: Option<std::sync::Arc<DetectorMaps>>,
    /// The trunk's patch tokens of the item's frame, when its trunk image was given.
    pub tokens: Option<std::sync::Arc<PatchTokens>>,
    /// The classifier's probabilities for each of the item's crops, when it brought crops.
    pub class_probs: Option<Vec<Vec<f32>>>,
    /// How long each part of the batch took (the same for every item of a batch).
    pub parts: PartTimes,
}

/// Milliseconds each part of a batch took.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PartTimes {
    /// The detector (0 when no item needed it).
    pub detector: f64,
    /// The trunk (0 when no item needed it).
    pub trunk: f64,
    /// The classifier (0 when no item needed it).
    pub classifier: f64,
    /// The ZSG network.
    pub network: f64,
}

/// A loaded graph.
pub struct OrtModel {
    /// The ONNX Runtime session (needs `&mut` to run).
    session: Session,
    /// Names, sizes and counts from the manifest.
    manifest: Manifest,
    /// The composed route's detector (bundles with `composed`).
    detector: Option<Detector>,
    /// The composed route's patch-feature trunk (bundles whose `composed` names one), one
    /// session shared by every instance of the bundle: it runs only for taught nouns, and each
    /// session of it holds tens of megabytes.
    trunk: Option<Arc<Mutex<Trunk>>>,
    /// The composed route's ImageNet classifier (bundles whose `composed` names one), a session
    /// of its own on this instance's threads like the detector: one session of every core shared
    /// by the instances ran beside their single-threaded detectors, more threads than cores, and
    /// answered photographs markedly slower under load (the README's performance section); with
    /// one crop a run a session of its own costs little memory.
    classifier: Option<Classifier>,
}

/// Images of `side`×`side` (3 planes each) laid out as one batch tensor, refusing one of
/// another size (`what` names them in the error).
pub(super) fn square_batch(images: &[&[f32]], side: usize, what: &str) -> Result<Tensor<f32>, ModelError> {
    let mut x = Vec::with_capacity(images.len() * 3 * side * side);
    for im in images {
        if im.len() != 3 * side * side {
            return Err(ModelError::Inference(format!("{what} holds {} values; it must hold 3×{side}×{side}", im.len())));
        }
        x.extend_from_slice(im);
    }
    Tensor::from_array((vec![images.len() as i64, 3, side as i64, side as i64], x)).map_err(|e| ModelError::Inference(e.to_string()))
}

/// Sessions loaded once and shared by every instance of a bundle, by file.
type Registry<T> = Mutex<Vec<(PathBuf, Weak<Mutex<T>>)>>;

/// The trunk sessions loaded.
static TRUNKS: Registry<Trunk> = Mutex::new(Vec::new());

/// The session of the file at `path` in `registry`, shared with every other instance that
/// loaded it and still holds it; `load` makes it where none does.
fn shared<T>(registry: &Registry<T>, path: &Path, load: impl FnOnce() -> Result<T, ModelError>) -> Result<Arc<Mutex<T>>, ModelError> {
    let mut loaded = registry.lock().unwrap_or_else(|e| e.into_inner());
    loaded.retain(|(_, w)| w.strong_count() > 0);
    if let Some(t) = loaded.iter().find(|(p, _)| p == path).and_then(|(_, w)| w.upgrade()) {
        return Ok(t);
    }
    let t = Arc::new(Mutex::new(load()?));
    loaded.push((path.to_path_buf(), Arc::downgrade(&t)));
    Ok(t)
}

/// An ONNX Runtime session on the graph at `path`, `threads` intra-op threads, spinning or not.
pub(super) fn open(env: &Environment, path: &Path, threads: usize, spin: bool) -> Result<Session, ModelError> {
    let ort_err = |e: ort::Error| ModelError::Onnx { path: path.display().to_string(), problem: e.to_string() };
    Session::builder(env)
        .map_err(ort_err)?
        .with_intra_threads(threads.max(1))
        .map_err(|e| ort_err(e.into()))?
        .with_intra_op_spinning(spin && threads > 1)
        .map_err(|e| ort_err(e.into()))?
        .with_inter_op_spinning(false)
        .map_err(|e| ort_err(e.into()))?
        // Denormal activations made a trained bundle run at less than half speed (19.0 vs 40.2
        // images/s in one run of `tools/bench_ort.py --denormals both`).
        .with_flush_to_zero()
        .map_err(|e| ort_err(e.into()))?
        // Without memory-pattern planning each run's tensors come from the arena as they are
        // needed: under load on photographs the same speed and a lower peak across the sessions
        // (measured with `cargo bench --bench http_load`; the README's performance section).
        .with_memory_pattern(false)
        .map_err(|e| ort_err(e.into()))?
        .commit_from_file(path)
        .map_err(ort_err)
}

impl OrtModel {
    /// Loads `model.onnx` and checks it against the manifest. With `spin`, the intra-op threads
    /// wait busily between the graph's parallel sections instead of sleeping: the session for
    /// lone requests spins (`tools/bench_ort.py`-style runs with gaps between calls: 10.1 vs 12.8
    /// ms a call for the int8 default on 2 threads); the others would only burn cores others need.
    pub fn load(env: &Environment, path: &Path, manifest: &Manifest, threads: usize, spin: bool) -> Result<Self, ModelError> {
        let session = open(env, path, threads, spin)?;
        // The detector sits beside the graph in the bundle; it shares this session's threads, and
        // never spins: two pools busy-waiting in turn on two cores took twice the time of one
        // (a lone photograph's inference: about 140 ms spinning, 75 ms not, in one run).
        let detector = match &manifest.composed {
            Some(c) => Some(Detector::load(env, &path.with_file_name(&c.detector), c.detector_size, threads, false)?),
            None => None,
        };
        let trunk = match manifest.composed.as_ref().and_then(|c| c.trunk.as_ref()) {
            Some(t) => {
                let file = path.with_file_name(&t.file);
                Some(shared(&TRUNKS, &file, || Trunk::load(env, &file, t.size, &t.sha256, threads))?)
            }
            None => None,
        };
        let classifier = match manifest.composed.as_ref().and_then(|c| c.classifier.as_ref()) {
            Some(c) => Some(Classifier::load(env, &path.with_file_name(&c.file), c.size, &c.sha256, threads)?),
            None => None,
        };
        let model = Self { session, manifest: manifest.clone(), detector, trunk, classifier };
        model.check_signature()?;
        Ok(model)
    }

    fn check_signature(&self) -> Result<(), ModelError> {
        let m = &self.manifest;
        let mismatch = |what: String| ModelError::Signature(what);
        let find_in = |name: &str| self.session.inputs().iter().find(|o| o.name() == name).map(|o| o.dtype().clone());
        let find_out = |name: &str| self.session.outputs().iter().find(|o| o.name() == name).map(|o| o.dtype().clone());
        let mut want = vec![
            (m.inputs.image.as_str(), "f32", vec![-1, 3, m.image.height as i64, m.image.width as i64], true),
            (m.inputs.qvec.as_str(), "f32", vec![-1, -1, m.words.dim as i64], true),
            (m.inputs.qlens.as_str(), "i64", vec![-1], true),
            (m.outputs.scores.as_str(), "f32", vec![-1, m.anchor_count() as i64, 1], false),
            (m.outputs.regression.as_str(), "f32", vec![-1, m.anchor_count() as i64, 4], false),
        ];
        if let Some(plural) = &m.outputs.plural {
            want.push((plural.as_str(), "f32", vec![-1], false));
        }
        for (name, ty, dims, is_input) in want {
            let kind = if is_input { "input" } else { "output" };
            let t = if is_input { find_in(name) } else { find_out(name) };
            let names: Vec<&str> = if is_input { self.session.inputs().iter().map(|o| o.name()).collect() } else { self.session.outputs().iter().map(|o| o.name()).collect() };
            let Some(t) = t else { return Err(mismatch(format!("the manifest names {kind} `{name}` but the graph's {kind}s are {names:?}"))) };
            let (elem, shape) = match &t {
                ValueType::Tensor { ty, shape, .. } => (format!("{ty:?}"), shape.to_vec()),
                other => return Err(mismatch(format!("{kind} `{name}` is {}, not a tensor", other))),
            };
            let elem_ok = match ty {
                "f32" => elem == "Float32",
                _ => elem == "Int64",
            };
            if !elem_ok {
                return Err(mismatch(format!("{kind} `{name}` has element type {elem}; expected {ty}")));
            }
            if shape.len() != dims.len() {
                return Err(mismatch(format!("{kind} `{name}` has rank {} (shape {shape:?}); expected shape {dims:?}", shape.len())));
            }
            for (k, (got, want)) in shape.iter().zip(&dims).enumerate() {
                // -1 on either side means dynamic; only fixed sizes on both sides must agree.
                if *got >= 0 && *want >= 0 && got != want {
                    return Err(mismatch(format!("{kind} `{name}` has size {got} on axis {k} (shape {shape:?}); the manifest implies {want}")));
                }
            }
        }
        Ok(())
    }

    /// Runs one batch: the detector and the trunk for the items that brought their images, the
    /// network for those that brought a frame.
    pub fn run(&mut self, batch: &BatchInputs) -> Result<Vec<RawOutput>, ModelError> {
        let ms = |t: std::time::Instant| t.elapsed().as_secs_f64() * 1e3;
        // A part's time is 0 where no item of the batch needed it (its outputs are then none).
        let timed = |ran: bool, started: std::time::Instant| if ran { ms(started) } else { 0.0 };
        let started = std::time::Instant::now();
        let detections = self.detect(batch)?;
        let detector_ms = timed(!detections.is_empty(), started);
        let started = std::time::Instant::now();
        let tokens = self.patch_tokens(batch)?;
        let trunk_ms = timed(!tokens.is_empty(), started);
        let started = std::time::Instant::now();
        let classes = self.classify(batch)?;
        let classifier_ms = timed(!classes.is_empty(), started);
        let (mut detections, mut tokens, mut classes) = (detections.into_iter(), tokens.into_iter(), classes.into_iter());
        let network_start = std::time::Instant::now();
        // Items with an empty image want only the detector or the trunk (a photograph: the
        // gate decides on the detector's maps whether the network runs at all).
        let wanted: Vec<usize> = (0..batch.images.len()).filter(|&i| !batch.images[i].is_empty()).collect();
        let mut network = if wanted.is_empty() { Vec::new() } else { self.network(batch, &wanted)? }.into_iter();
        let parts = PartTimes { detector: detector_ms, trunk: trunk_ms, classifier: classifier_ms, network: if wanted.is_empty() { 0.0 } else { ms(network_start) } };
        Ok((0..batch.images.len())
            .map(|i| {
                let (logits, regression, plural_logit) = if wanted.contains(&i) { network.next().unwrap_or_default() } else { Default::default() };
                RawOutput { logits, regression, plural_logit, detections: detections.next().flatten(), tokens: tokens.next().flatten(), class_probs: classes.next().flatten(), parts }
            })
            .collect())
    }

    /// The ZSG network's logits, regression and plurality logit for the items `wanted`; queries
    /// are zero-padded to the longest.
    #[allow(clippy::type_complexity)]
    fn network(&mut self, batch: &BatchInputs, wanted: &[usize]) -> Result<Vec<(Vec<f32>, Vec<f32>, Option<f32>)>, ModelError> {
        let m = &self.manifest;
        let b = wanted.len();
        let (h, w, d) = (m.image.height, m.image.width, m.words.dim);
        let t = wanted.iter().map(|&i| batch.queries[i].len() / d).max().unwrap_or(1).max(1);
        let mut image = Vec::with_capacity(b * 3 * h * w);
        for &i in wanted {
            image.extend_from_slice(batch.images[i]);
        }
        let mut qvec = vec![0f32; b * t * d];
        let mut qlens = Vec::with_capacity(b);
        for (k, &i) in wanted.iter().enumerate() {
            let q = batch.queries[i];
            qvec[k * t * d..][..q.len()].copy_from_slice(q);
            qlens.push((q.len() / d).max(1) as i64);
        }
        let run_err = |e: ort::Error| ModelError::Inference(e.to_string());
        let inputs = ort::inputs![
            m.inputs.image.as_str() => Tensor::from_array((vec![b as i64, 3, h as i64, w as i64], image)).map_err(run_err)?,
            m.inputs.qvec.as_str() => Tensor::from_array((vec![b as i64, t as i64, d as i64], qvec)).map_err(run_err)?,
            m.inputs.qlens.as_str() => Tensor::from_array((vec![b as i64], qlens)).map_err(run_err)?,
        ];
        let (scores_name, reg_name, anchors) = (m.outputs.scores.clone(), m.outputs.regression.clone(), m.anchor_count());
        let outputs = self.session.run(inputs).map_err(run_err)?;
        let (s_shape, scores) = outputs[scores_name.as_str()].try_extract_tensor::<f32>().map_err(run_err)?;
        let (r_shape, reg) = outputs[reg_name.as_str()].try_extract_tensor::<f32>().map_err(run_err)?;
        if s_shape.to_vec() != vec![b as i64, anchors as i64, 1] || r_shape.to_vec() != vec![b as i64, anchors as i64, 4] {
            return Err(ModelError::Signature(format!("outputs have shapes {s_shape:?} and {r_shape:?}; the manifest implies [{b}, {anchors}, 1] and [{b}, {anchors}, 4]")));
        }
        let plural = match &m.outputs.plural {
            Some(name) => {
                let (p_shape, p) = outputs[name.as_str()].try_extract_tensor::<f32>().map_err(run_err)?;
                if p_shape.to_vec() != vec![b as i64] {
                    return Err(ModelError::Signature(format!("output `{name}` has shape {p_shape:?}; expected [{b}]")));
                }
                Some(p.to_vec())
            }
            None => None,
        };
        Ok((0..b).map(|k| (scores[k * anchors..][..anchors].to_vec(), reg[k * anchors * 4..][..anchors * 4].to_vec(), plural.as_ref().map(|p| p[k]))).collect())
    }

    /// The detector's maps for the items that brought a detector image (none without a detector).
    fn detect(&mut self, batch: &BatchInputs) -> Result<Vec<Option<std::sync::Arc<DetectorMaps>>>, ModelError> {
        let (Some(detector), true) = (self.detector.as_mut(), batch.detector_images.iter().any(Option::is_some)) else {
            return Ok(Vec::new());
        };
        let images: Vec<&[f32]> = batch.detector_images.iter().flatten().copied().collect();
        let mut maps = detector.run(&images)?.into_iter();
        Ok(batch.detector_images.iter().map(|im| im.and_then(|_| maps.next().map(std::sync::Arc::new))).collect())
    }

    /// The classifier's probabilities for the crops of the items that brought crops, in one run
    /// (none without a classifier).
    fn classify(&mut self, batch: &BatchInputs) -> Result<Vec<Option<Vec<Vec<f32>>>>, ModelError> {
        let (Some(classifier), true) = (self.classifier.as_mut(), batch.classifier_crops.iter().any(Option::is_some)) else {
            return Ok(Vec::new());
        };
        let per = 3 * classifier.size * classifier.size;
        let crops: Vec<&[f32]> = batch.classifier_crops.iter().flatten().flat_map(|c| c.chunks(per)).collect();
        let mut probs = classifier.run(&crops)?.into_iter();
        Ok(batch.classifier_crops.iter().map(|c| c.map(|c| probs.by_ref().take(c.len() / per).collect())).collect())
    }

    /// The trunk's tokens for the items that brought a trunk image (none without a trunk).
    fn patch_tokens(&mut self, batch: &BatchInputs) -> Result<Vec<Option<std::sync::Arc<PatchTokens>>>, ModelError> {
        let (Some(trunk), true) = (self.trunk.as_ref(), batch.trunk_images.iter().any(Option::is_some)) else {
            return Ok(Vec::new());
        };
        let images: Vec<&[f32]> = batch.trunk_images.iter().flatten().copied().collect();
        let mut out = trunk.lock().unwrap_or_else(|e| e.into_inner()).run(&images)?.into_iter();
        Ok(batch.trunk_images.iter().map(|im| im.and_then(|_| out.next().map(std::sync::Arc::new))).collect())
    }
}
