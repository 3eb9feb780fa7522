//! A model bundle loaded from its directory and split into the parts each stage owns: the
//! preprocessor (image and words), the ONNX session and the box decoder. Serving, `zsg ground`
//! and the benchmarks load bundles through here.

use std::path::{Path, PathBuf};

use crate::compose::{Composer, PartError};
use crate::model::manifest::Manifest;
use crate::model::{read_manifest, session, Decoder, ModelError};
use crate::preprocess::words::WordsError;
use crate::preprocess::Preprocessor;

/// Why a bundle could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum BundleError {
    /// The manifest or the graph.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// The word vectors.
    #[error(transparent)]
    Words(#[from] WordsError),
    /// The composed route's lexicon or gate.
    #[error(transparent)]
    Composed(#[from] PartError),
}

/// A loaded bundle.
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
    /// The composed route (bundles with `composed`).
    pub composer: Option<Composer>,
}

impl Bundle {
    /// Loads and checks a bundle directory; `threads` is ONNX Runtime's intra-op thread count.
    pub fn load(dir: &Path, ort_library: &Path, threads: usize) -> Result<Self, BundleError> {
        let manifest = read_manifest(dir)?;
        let preprocessor = Preprocessor::from_bundle(dir, &manifest)?;
        let decoder = Decoder::from_manifest(&manifest);
        let env = session::environment(ort_library)?;
        let model = session::OrtModel::load(env, &dir.join(&manifest.model), &manifest, threads, false)?;
        let composer = Self::composer(dir, &manifest, &preprocessor)?;
        Ok(Self { dir: dir.to_path_buf(), manifest, preprocessor, decoder, model, composer })
    }

    /// The composed route of the bundle in `dir`, if its manifest has one (its lexicon read
    /// against the detector's class count, which the lexicon itself states).
    pub fn composer(dir: &Path, manifest: &Manifest, preprocessor: &Preprocessor) -> Result<Option<Composer>, BundleError> {
        let Some(spec) = &manifest.composed else { return Ok(None) };
        Ok(Some(Composer::load(dir, spec, crate::compose::DETECTOR_CLASSES, &preprocessor.words)?))
    }

    /// The preprocessing of the bundle in `dir` alone (no ONNX Runtime needed).
    pub fn preprocessor(dir: &Path) -> Result<(Manifest, Preprocessor), BundleError> {
        let manifest = read_manifest(dir)?;
        let pre = Preprocessor::from_bundle(dir, &manifest)?;
        Ok((manifest, pre))
    }
}
