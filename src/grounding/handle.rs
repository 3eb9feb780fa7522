//! The model the grounding core answers with, behind a handle: callers ask for the current one
//! per request, so a new bundle can be put in its place (`swap`) without touching them; requests
//! already running finish on the model they started with.

use std::sync::{Arc, RwLock};

use crate::batcher::Batcher;
use crate::compose::Composer;
use crate::model::Decoder;
use crate::preprocess::Preprocessor;

/// One loaded model with the stages that depend on it.
pub struct LoadedModel {
    /// The bundle's name, reported in every answer.
    pub name: String,
    /// Image and query preprocessing as the bundle asks.
    pub preprocessor: Preprocessor,
    /// The bundle's output decoding.
    pub decoder: Decoder,
    /// The queue in front of the bundle's inference worker.
    pub batcher: Batcher,
    /// The composed route for photographs (bundles with `composed`).
    pub composer: Option<Composer>,
}

/// Shared, swappable access to the current model.
#[derive(Clone)]
pub struct ModelHandle {
    /// The current model; readers clone the `Arc` and let go of the lock at once.
    current: Arc<RwLock<Arc<LoadedModel>>>,
}

impl ModelHandle {
    /// A handle on `model`.
    pub fn new(model: LoadedModel) -> Self {
        Self { current: Arc::new(RwLock::new(Arc::new(model))) }
    }

    /// The model new requests use.
    pub fn current(&self) -> Arc<LoadedModel> {
        // A poisoned lock only means a writer panicked after the swap was stored or before it
        // started; the stored value is whole either way.
        self.current.read().unwrap_or_else(|p| p.into_inner()).clone()
    }

    /// Puts `model` in place for the requests that start from now on; returns the previous one.
    pub fn swap(&self, model: LoadedModel) -> Arc<LoadedModel> {
        let mut guard = self.current.write().unwrap_or_else(|p| p.into_inner());
        std::mem::replace(&mut *guard, Arc::new(model))
    }
}
