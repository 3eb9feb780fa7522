//! The model bundle: manifest, word vectors, ONNX graph and the anchor decoder that turns raw
//! outputs into scored boxes.

pub mod anchors;
pub mod manifest;
pub mod session;

use std::path::{Path, PathBuf};

use manifest::Manifest;

use crate::preprocess::resize::Normalise;
use crate::preprocess::words::{WordVectors, WordsError};
use crate::preprocess::{ClaheParams, Preprocessor};

/// Why a bundle could not be loaded or run.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// The bundle directory or its manifest is missing.
    #[error("no model bundle at {path}: {problem}")]
    Missing { path: String, problem: String },
    /// The manifest is not valid JSON of the expected shape.
    #[error("{path}: {problem}")]
    ManifestParse { path: String, problem: String },
    /// The manifest asks for something unsupported.
    #[error("{path}: {source}")]
    Manifest { path: String, source: manifest::ManifestError },
    /// Word vectors are missing or inconsistent.
    #[error(transparent)]
    Words(#[from] WordsError),
    /// The manifest's word count disagrees with the files.
    #[error("manifest says {manifest} words but {file} holds {found}")]
    WordCount { manifest: usize, found: usize, file: String },
    /// The ONNX Runtime library could not be loaded.
    #[error("cannot load the ONNX Runtime library {path}: {problem}. Install it with `make ort` (from the pinned onnxruntime wheel) or point ZSG_ORT_LIB at libonnxruntime.so")]
    OrtLibrary { path: String, problem: String },
    /// ONNX Runtime refused the graph.
    #[error("cannot load {path}: {problem}")]
    Onnx { path: String, problem: String },
    /// The graph's inputs or outputs disagree with the manifest.
    #[error("the ONNX graph does not match the manifest: {0}")]
    Signature(String),
    /// Running the graph failed.
    #[error("inference failed: {0}")]
    Inference(String),
}

/// Turns raw model outputs into scored boxes.
pub struct Decoder {
    /// Anchors in output order.
    pub anchors: Vec<anchors::YxBox>,
}

/// A scored box in the original image's pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScoredBox {
    /// (x1, y1, x2, y2) in pixels.
    pub xyxy: [f32; 4],
    /// Sigmoid of the anchor logit.
    pub score: f32,
}

/// IoU above which a lower-scored box is a duplicate of a kept one.
const NMS_IOU: f32 = 0.4;

impl Decoder {
    /// The best `top_k` distinct boxes scoring at least `min_score`, in pixels of a `width`×`height` image.
    pub fn boxes(&self, out: &session::RawOutput, top_k: usize, min_score: f32, width: u32, height: u32) -> Vec<ScoredBox> {
        // Decode only the strongest candidates: NMS never needs more than a few hundred.
        let mut order: Vec<usize> = (0..self.anchors.len()).collect();
        let keep = (top_k * 50).clamp(64, self.anchors.len());
        order.select_nth_unstable_by(keep - 1, |&a, &b| out.logits[b].total_cmp(&out.logits[a]));
        let cands = order[..keep]
            .iter()
            .map(|&i| {
                let t = [out.regression[i * 4], out.regression[i * 4 + 1], out.regression[i * 4 + 2], out.regression[i * 4 + 3]];
                (1.0 / (1.0 + (-out.logits[i]).exp()), anchors::decode(self.anchors[i], t))
            })
            .collect();
        anchors::nms(cands, NMS_IOU, top_k, min_score).into_iter().map(|(score, b)| ScoredBox { xyxy: anchors::to_pixels(b, width, height), score }).collect()
    }
}

/// A loaded bundle, split into the parts each stage owns.
pub struct Bundle {
    /// Where it was loaded from.
    pub dir: PathBuf,
    /// Its manifest.
    pub manifest: Manifest,
    /// Image and query preprocessing.
    pub preprocessor: Preprocessor,
    /// Output decoding.
    pub decoder: Decoder,
    /// The graph.
    pub model: session::OrtModel,
}

/// Reads and validates `DIR/manifest.json`.
pub fn read_manifest(dir: &Path) -> Result<Manifest, ModelError> {
    let mpath = dir.join("manifest.json");
    let text = std::fs::read_to_string(&mpath).map_err(|e| ModelError::Missing { path: dir.display().to_string(), problem: format!("cannot read {}: {e}", mpath.display()) })?;
    let manifest: Manifest = serde_json::from_str(&text).map_err(|e| ModelError::ManifestParse { path: mpath.display().to_string(), problem: e.to_string() })?;
    manifest.validate().map_err(|source| ModelError::Manifest { path: mpath.display().to_string(), source })?;
    Ok(manifest)
}

/// The preprocessing a bundle's manifest asks for, with its word vectors.
pub fn preprocessor(dir: &Path, manifest: &Manifest) -> Result<Preprocessor, ModelError> {
    let w = &manifest.words;
    let words = WordVectors::load(&dir.join(&w.vocab), &dir.join(&w.vectors), w.dim)?;
    if words.len() != w.count {
        return Err(ModelError::WordCount { manifest: w.count, found: words.len(), file: dir.join(&w.vocab).display().to_string() });
    }
    let im = &manifest.image;
    let c = &manifest.clahe;
    Ok(Preprocessor {
        width: im.width,
        height: im.height,
        normalise: Normalise { scale: im.scale, mean: im.mean, std: im.std },
        clahe: c.enabled.then_some(ClaheParams { clip_limit: c.clip_limit, tiles_x: c.tile_grid[0], tiles_y: c.tile_grid[1] }),
        words,
        max_query_len: w.max_query_len,
    })
}

impl Bundle {
    /// Loads and checks a bundle directory.
    pub fn load(dir: &Path, ort_library: &Path, threads: usize) -> Result<Self, ModelError> {
        let manifest = read_manifest(dir)?;
        let preprocessor = preprocessor(dir, &manifest)?;
        let decoder = Decoder { anchors: anchors::generate(&manifest.anchors) };
        let env = session::environment(ort_library)?;
        let model = session::OrtModel::load(env, &dir.join(&manifest.model), &manifest, threads)?;
        Ok(Self { dir: dir.to_path_buf(), manifest, preprocessor, decoder, model })
    }
}
