//! Serving models: a bundle directory loaded into everything that answers with it (its sessions,
//! its batcher, one warm-up inference), named by its version (name and content hash), and
//! swapped in for the model serving without a restart. A bundle that fails any step is refused
//! with the reason and the serving model stays; requests in flight finish on the model they
//! started with. The previous bundle is remembered for a one-call rollback.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use sha2::{Digest, Sha256};

use crate::batcher::{Backend, BatchConfig, Batcher, ModelInput};
use crate::bundle::{Bundle, BundleError};
use crate::grounding::{LoadedModel, ModelHandle};
use crate::metrics::Metrics;
use crate::model::manifest::Manifest;
use crate::model::session::{self, BatchInputs, OrtModel, RawOutput};
use crate::model::ModelError;

/// How every bundle is loaded: the runtime library, the sessions and the batching.
#[derive(Clone, Debug)]
pub struct LoadSettings {
    /// The ONNX Runtime library.
    pub ort_lib: PathBuf,
    /// Sessions of the graph fed from the one queue.
    pub instances: usize,
    /// Intra-op threads per session.
    pub threads: usize,
    /// Threads of the session for lone requests (0: none).
    pub solo_threads: usize,
    /// The batcher's limits.
    pub batching: BatchConfig,
    /// Testing aid: a sleep in every inference call.
    pub test_delay: Duration,
}

/// What is known of a loaded bundle besides its stages.
#[derive(Clone, Debug)]
pub struct BundleInfo {
    /// `name@hash`: the manifest's name and the first hex digits of its files' SHA-256.
    pub version: String,
    /// Where it was loaded from.
    pub dir: PathBuf,
    /// Its manifest.
    pub manifest: Manifest,
    /// Word vectors it holds.
    pub vocabulary: usize,
}

/// Why a bundle was not put in service.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// Its files do not make a bundle.
    #[error("{0}")]
    Bundle(#[from] BundleError),
    /// Its graph did not load into a session.
    #[error("its graph does not load: {0}")]
    Session(#[from] ModelError),
    /// The warm-up inference failed (a graph that does not match its manifest).
    #[error("its warm-up inference failed: {0}")]
    WarmUp(String),
    /// Another swap is under way.
    #[error("another model is being loaded; retry when it is done")]
    Busy,
    /// No previous bundle to go back to.
    #[error("no previous model to roll back to (none was replaced since the server started)")]
    NoPrevious,
    /// The previous bundle's files changed since it served.
    #[error("the previous bundle in {dir} has changed since it served (now {now}, was {was}); reload it by name instead")]
    PreviousChanged {
        /// Its directory.
        dir: String,
        /// Its version now.
        now: String,
        /// Its version when it served.
        was: String,
    },
}

/// A backend that sleeps before each batch (the testing aid).
struct Delayed(OrtModel, Duration);

impl Backend for Delayed {
    fn run(&mut self, batch: &BatchInputs) -> Result<Vec<RawOutput>, ModelError> {
        std::thread::sleep(self.1);
        Backend::run(&mut self.0, batch)
    }
}

/// The bundle's version: its manifest's name and a hash of its files (manifest, graph, words,
/// and the composed route's detector, lexicon, gate and bank; its trunk and classifier are named
/// by their checksums in the manifest). Two bundles that can answer differently never share one:
/// the frame cache and the fleet tell bundles apart by it.
pub fn version(dir: &Path, manifest: &Manifest) -> std::io::Result<String> {
    let mut h = Sha256::new();
    let composed = manifest.composed.iter().flat_map(|c| [Some(c.detector.as_str()), Some(c.lexicon.as_str()), c.gate.as_deref(), c.bank.as_deref()].into_iter().flatten());
    for file in ["manifest.json", manifest.model.as_str(), manifest.words.vocab.as_str(), manifest.words.vectors.as_str()].into_iter().chain(composed) {
        h.update(file.as_bytes());
        h.update(std::fs::read(dir.join(file))?);
    }
    let hex: String = h.finalize().iter().take(6).map(|b| format!("{b:02x}")).collect();
    Ok(format!("{}@{hex}", manifest.name))
}

/// Loads `dir` into a model ready to serve (sessions, batcher), without warming it. Blocking.
pub fn load(dir: &Path, s: &LoadSettings, metrics: Arc<Metrics>) -> Result<(LoadedModel, BundleInfo), LoadError> {
    let Bundle { manifest, preprocessor, decoder, model, dir, composer } = Bundle::load(dir, &s.ort_lib, s.threads)?;
    let version = version(&dir, &manifest).map_err(|e| BundleError::Model(ModelError::Missing { path: dir.display().to_string(), problem: e.to_string() }))?;
    // More sessions of the same graph, and the solo session, made on a lowered thread so that
    // ONNX Runtime's own threads inherit the compute priority (`crate::priority`).
    crate::priority::lower_this_thread();
    let path = dir.join(&manifest.model);
    let session = |threads: usize, spin: bool| -> Result<OrtModel, ModelError> { OrtModel::load(session::environment(&s.ort_lib)?, &path, &manifest, threads, spin) };
    let mut models = vec![model];
    for _ in 1..s.instances {
        models.push(session(s.threads, false)?);
    }
    let solo = match s.solo_threads {
        0 => None,
        n => Some(session(n, true)?),
    };
    tracing::info!(version, instances = models.len(), threads = s.threads, solo_threads = s.solo_threads, "model sessions loaded");
    let batcher = if s.test_delay.is_zero() {
        Batcher::spawn_instances(models, solo, s.batching, metrics)
    } else {
        let slow = |m| Delayed(m, s.test_delay);
        Batcher::spawn_instances(models.into_iter().map(slow).collect(), solo.map(slow), s.batching, metrics)
    };
    let info = BundleInfo { version: version.clone(), dir, vocabulary: preprocessor.words.len(), manifest };
    Ok((LoadedModel { name: version, preprocessor, decoder, batcher, composer }, info))
}

/// One real inference through the model's batcher: a graph whose inputs or outputs do not
/// match its manifest fails here, before it serves anyone.
pub async fn warm_up(model: &LoadedModel) -> Result<Duration, LoadError> {
    let p = &model.preprocessor;
    let input = ModelInput {
        image: vec![0f32; 3 * p.width * p.height],
        qvec: vec![0f32; p.words.dim],
        detector_image: p.detector_size.map(|s| vec![0f32; 3 * s * s]),
        trunk_image: p.trunk_size.map(|s| vec![0f32; 3 * s * s]),
        classifier_crops: p.classifier_size.map(|s| vec![0f32; 3 * s * s]),
    };
    let started = Instant::now();
    model.batcher.infer(input, started + Duration::from_secs(120), 120_000).await.map_err(|e| LoadError::WarmUp(e.to_string()))?;
    Ok(started.elapsed())
}

/// The models in service: the one serving (behind the grounding core's handle) and what is
/// known of it and of the one it replaced.
pub struct Models {
    /// The grounding core's handle, where the serving model is swapped.
    handle: ModelHandle,
    /// How bundles are loaded.
    settings: LoadSettings,
    /// Where batchers report.
    metrics: Arc<Metrics>,
    /// The serving bundle and the one before it.
    state: Mutex<Versions>,
    /// Held while a bundle is loaded, so that swaps happen one at a time.
    loading: tokio::sync::Mutex<()>,
}

/// The serving bundle and the one it replaced.
struct Versions {
    /// The bundle serving now.
    current: BundleInfo,
    /// The bundle it replaced, for rollback.
    previous: Option<BundleInfo>,
}

impl Models {
    /// The models behind `handle`, serving the bundle `current`.
    pub fn new(handle: ModelHandle, current: BundleInfo, settings: LoadSettings, metrics: Arc<Metrics>) -> Self {
        Self { handle, settings, metrics, state: Mutex::new(Versions { current, previous: None }), loading: tokio::sync::Mutex::new(()) }
    }

    /// The bundle serving now.
    pub fn current(&self) -> BundleInfo {
        self.state.lock().unwrap_or_else(|p| p.into_inner()).current.clone()
    }

    /// The bundle it replaced, if any.
    pub fn previous(&self) -> Option<BundleInfo> {
        self.state.lock().unwrap_or_else(|p| p.into_inner()).previous.clone()
    }

    /// Loads `dir`, warms it, and puts it in service; the serving bundle becomes the previous.
    /// On any failure nothing changes and the reason is returned.
    pub async fn swap_in(&self, dir: PathBuf) -> Result<BundleInfo, LoadError> {
        let _one = self.loading.try_lock().map_err(|_| LoadError::Busy)?;
        let (settings, metrics) = (self.settings.clone(), self.metrics.clone());
        let (model, info) = tokio::task::spawn_blocking(move || load(&dir, &settings, metrics)).await.map_err(|e| LoadError::WarmUp(e.to_string()))??;
        let took = warm_up(&model).await?;
        tracing::info!(version = info.version, ms = took.as_millis() as u64, "new model warmed up; swapping it in");
        self.handle.swap(model);
        let mut st = self.state.lock().unwrap_or_else(|p| p.into_inner());
        let old = std::mem::replace(&mut st.current, info.clone());
        st.previous = Some(old);
        Ok(info)
    }

    /// Puts the previous bundle back in service, if its files are as they were.
    pub async fn roll_back(&self) -> Result<BundleInfo, LoadError> {
        let previous = self.previous().ok_or(LoadError::NoPrevious)?;
        let now = version(&previous.dir, &previous.manifest).unwrap_or_else(|e| format!("unreadable ({e})"));
        if now != previous.version {
            return Err(LoadError::PreviousChanged { dir: previous.dir.display().to_string(), now, was: previous.version });
        }
        self.swap_in(previous.dir).await
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bundle_whose_gate_or_bank_changed_has_another_version() {
        let bundle = Path::new(env!("CARGO_MANIFEST_DIR")).join(crate::config::DEFAULT_MODEL);
        let dir = tempfile::tempdir().unwrap();
        for p in std::fs::read_dir(&bundle).unwrap().map(|e| e.unwrap().path()).filter(|p| p.is_file()) {
            std::fs::copy(&p, dir.path().join(p.file_name().unwrap())).unwrap();
        }
        let manifest: Manifest = serde_json::from_slice(&std::fs::read(dir.path().join("manifest.json")).unwrap()).unwrap();
        let composed = manifest.composed.as_ref().expect("the default bundle has the composed route");
        let first = version(dir.path(), &manifest).unwrap();
        assert_eq!(version(&bundle, &manifest).unwrap(), first, "a copy is the same bundle");
        let mut seen = vec![first];
        for file in [composed.gate.as_deref().unwrap(), composed.bank.as_deref().unwrap()] {
            let path = dir.path().join(file);
            let mut bytes = std::fs::read(&path).unwrap();
            bytes.push(b'\n');
            std::fs::write(&path, bytes).unwrap();
            let now = version(dir.path(), &manifest).unwrap();
            assert!(!seen.contains(&now), "{file} changed and the version did not");
            seen.push(now);
        }
    }
}
