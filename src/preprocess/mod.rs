//! Preprocessing, as the paper's action server does it: CLAHE on the Y channel in YUV, resize
//! to the model's input size, normalisation; and the query: tokens → word vectors.
//! Pure CPU work, run off the async runtime by the caller.

pub mod clahe;
pub mod colour;
pub mod phrase;
pub mod resize;
pub mod words;

use std::path::Path;
use std::time::Instant;

pub use clahe::ClaheParams;
use resize::Normalise;
use words::{VectorStorage, WordVectors, WordsError};

use crate::model::manifest::{ClaheAt, Manifest};

/// Why a request could not be preprocessed.
#[derive(Debug, thiserror::Error)]
#[allow(missing_docs)] // each variant's message names its fields
pub enum PreprocessError {
    /// More tokens than the model's maximum query length.
    #[error("the query has {tokens} words; this model reads at most {max}. Shorten the phrase")]
    QueryTooLong { tokens: usize, max: usize },
    /// Nothing left after tokenising.
    #[error("the query has no words: it holds only symbols, punctuation, emoji or whitespace; name the object in words (\"the red mug\")")]
    NoWords,
}

/// Everything needed to turn an image and a phrase into model inputs.
pub struct Preprocessor {
    /// Model input width.
    pub width: usize,
    /// Model input height.
    pub height: usize,
    /// Normalisation after resize.
    pub normalise: Normalise,
    /// CLAHE default from the manifest (None = off).
    pub clahe: Option<ClaheParams>,
    /// Where CLAHE runs, as the model was trained or measured.
    pub clahe_at: ClaheAt,
    /// Word vectors.
    pub words: WordVectors,
    /// Maximum number of tokens.
    pub max_query_len: usize,
    /// The composed route's detector input side (bundles with `composed`).
    pub detector_size: Option<usize>,
    /// The composed route's trunk input side (bundles whose `composed` names a trunk).
    pub trunk_size: Option<usize>,
    /// The side of the ImageNet classifier's crops (bundles whose `composed` names a classifier).
    pub classifier_size: Option<usize>,
}

/// What each side of a box grows by, as a share of its size, before it is cut for the
/// classifier: ImageNet's photographs show their object with some of its surroundings.
const CROP_MARGIN: f32 = 0.1;
/// Pixel values as they are (the classifier's graph normalises them itself).
const RAW: Normalise = Normalise { scale: 1.0, mean: [0.0; 3], std: [1.0; 3] };

/// The trunk's normalisation (DINOv2's: ImageNet's channel statistics).
const TRUNK_NORMALISE: Normalise = Normalise { scale: 255.0, mean: [0.485, 0.456, 0.406], std: [0.229, 0.224, 0.225] };

impl Preprocessor {
    /// The preprocessing a bundle's manifest asks for, with the bundle's word vectors from `dir`.
    pub fn from_bundle(dir: &Path, manifest: &Manifest) -> Result<Self, WordsError> {
        let w = &manifest.words;
        // The manifest's validation has refused unknown storages already.
        let storage = VectorStorage::parse(&w.dtype).unwrap_or(VectorStorage::F16);
        let words = WordVectors::load(&dir.join(&w.vocab), &dir.join(&w.vectors), w.dim, storage)?;
        if words.len() != w.count {
            return Err(WordsError::CountMismatch { manifest: w.count, found: words.len(), file: dir.join(&w.vocab).display().to_string() });
        }
        let im = &manifest.image;
        let c = &manifest.clahe;
        Ok(Self {
            width: im.width,
            height: im.height,
            normalise: Normalise { scale: im.scale, mean: im.mean, std: im.std },
            clahe: c.enabled.then_some(ClaheParams { clip_limit: c.clip_limit, tiles_x: c.tile_grid[0], tiles_y: c.tile_grid[1] }),
            clahe_at: c.at,
            words,
            max_query_len: w.max_query_len,
            detector_size: manifest.composed.as_ref().map(|c| c.detector_size),
            trunk_size: manifest.composed.as_ref().and_then(|c| c.trunk.as_ref()).map(|t| t.size),
            classifier_size: manifest.composed.as_ref().and_then(|c| c.classifier.as_ref()).map(|c| c.size),
        })
    }
}

/// CLAHE on the luma of interleaved RGB8, in place: R, G and B each shift by Y's change.
fn equalise(rgb: &mut [u8], width: usize, height: usize, p: ClaheParams) {
    let y = colour::luma(rgb);
    let mut y2 = y.clone();
    clahe::apply(&mut y2, width, height, p);
    colour::shift_luma(rgb, &y, &y2);
}

/// A tokenised, embedded query.
#[derive(Clone, Debug)]
pub struct PreparedQuery {
    /// Tokens as the model reads them.
    pub tokens: Vec<String>,
    /// Tokens without a word vector.
    pub unknown: Vec<String>,
    /// Word vectors, tokens × dim.
    pub vectors: Vec<f32>,
}

/// Model-ready inputs for one request.
#[derive(Clone, Debug)]
pub struct Prepared {
    /// Normalised image, 3×height×width.
    pub image: Vec<f32>,
    /// The query.
    pub query: PreparedQuery,
    /// The detector's input (3×S×S RGB in 0..255, the frame squeezed to a square as the detector
    /// was trained), for bundles with the composed route.
    pub detector_image: Option<Vec<f32>>,
    /// Milliseconds spent preprocessing.
    pub millis: f64,
}

impl Preprocessor {
    /// Tokenises and embeds a query, enforcing the maximum length.
    pub fn query(&self, text: &str) -> Result<PreparedQuery, PreprocessError> {
        let tokens = words::tokenize(text);
        if tokens.is_empty() {
            return Err(PreprocessError::NoWords);
        }
        if tokens.len() > self.max_query_len {
            return Err(PreprocessError::QueryTooLong { tokens: tokens.len(), max: self.max_query_len });
        }
        let (vectors, unknown) = self.words.embed(&tokens);
        Ok(PreparedQuery { tokens, unknown, vectors })
    }

    /// CLAHE (if enabled, where the manifest puts it), resize and normalise an RGB8 image.
    pub fn image(&self, rgb: &[u8], width: usize, height: usize, clahe: Option<ClaheParams>) -> Vec<f32> {
        match (clahe, self.clahe_at) {
            (None, _) => resize::resize_normalise(rgb, width, height, self.width, self.height, self.normalise),
            (Some(p), ClaheAt::Frame) => {
                let mut out = rgb.to_vec();
                equalise(&mut out, width, height, p);
                resize::resize_normalise(&out, width, height, self.width, self.height, self.normalise)
            }
            (Some(p), ClaheAt::ModelInput) => {
                let mut small = resize::resize_rgb8(rgb, width, height, self.width, self.height);
                equalise(&mut small, self.width, self.height, p);
                resize::normalise(&small, self.normalise)
            }
        }
    }

    /// Both halves for one request; `clahe_on` overrides the manifest's default.
    pub fn prepare(&self, rgb: &[u8], width: usize, height: usize, text: &str, clahe_on: Option<bool>) -> Result<Prepared, PreprocessError> {
        let start = Instant::now();
        let query = self.query(text)?;
        let clahe = match clahe_on {
            Some(false) => None,
            Some(true) => Some(self.clahe.unwrap_or(ClaheParams { clip_limit: 2.0, tiles_x: 8, tiles_y: 8 })),
            None => self.clahe,
        };
        let image = self.image(rgb, width, height, clahe);
        let detector_image = self.detector_image(rgb, width, height);
        Ok(Prepared { image, query, detector_image, millis: start.elapsed().as_secs_f64() * 1e3 })
    }

    /// The detector's input for an RGB8 frame (squeezed to its square), for bundles with the composed route.
    pub fn detector_image(&self, rgb: &[u8], width: usize, height: usize) -> Option<Vec<f32>> {
        self.detector_size.map(|s| resize::resize_normalise(rgb, width, height, s, s, Normalise { scale: 1.0, mean: [0.0; 3], std: [1.0; 3] }))
    }

    /// The classifier's inputs for boxes (x1, y1, x2, y2 in pixels) of an RGB8 frame: each box,
    /// grown by its margin and clipped to the frame, resized to the classifier's square (RGB in
    /// 0..255), one after another; for bundles with a classifier.
    pub fn classifier_crops(&self, rgb: &[u8], width: usize, height: usize, boxes: &[[f32; 4]]) -> Option<Vec<f32>> {
        let s = self.classifier_size?;
        Some(boxes.iter().flat_map(|&b| resize::crop_resize_normalise(rgb, width, height, b, CROP_MARGIN, s, RAW)).collect())
    }

    /// The trunk's input for an RGB8 frame (squeezed to its square), for bundles with a trunk.
    pub fn trunk_image(&self, rgb: &[u8], width: usize, height: usize) -> Option<Vec<f32>> {
        self.trunk_size.map(|s| resize::resize_normalise(rgb, width, height, s, s, TRUNK_NORMALISE))
    }
}
