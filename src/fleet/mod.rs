//! Several replicas, one memory: with `ZSG_DATABASE_URL` set, the captures, what they taught the
//! prototype bank, and the registry of bundles (which one serves, and what served before it) live
//! in PostgreSQL, and every replica follows its log of changes (`follow`), so that a correction
//! taught through one replica is known by all of them within a second. Without a database the
//! capture set stays in its directory, exactly as on one machine.
//!
//! Grounding never waits on the database: each replica answers from what it holds. Teaching and
//! administration need it, and answer 503 while it is away; nothing taught is half stored.

mod bundles;
mod follow;
pub mod store;

use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::capture::{CaptureError, CaptureLimits, CaptureStore, NewCapture};
use crate::compose::Example;
use crate::dataset::Sample;
use crate::finetune::{Deploy, JobError, JobInputs, Jobs};
use crate::grounding::Grounder;
use crate::models::{BundleInfo, LoadError, Models};
pub use follow::follow;
pub use store::{JobLease, Store, StoreError};

/// Why a fleet operation failed.
#[derive(Debug, thiserror::Error)]
pub enum FleetError {
    /// The store refused or could not be reached.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// A bundle was not put in service here.
    #[error(transparent)]
    Load(#[from] LoadError),
    /// What was taught could not be changed here.
    #[error(transparent)]
    Taught(#[from] crate::grounding::GroundError),
    /// A fine-tuning job was not started.
    #[error(transparent)]
    Job(#[from] JobError),
}

/// How a replica stands with its fleet's store, as `/readyz` shows it.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
pub struct Following {
    /// `catching_up` (reading what changed since it last looked), `current`, `unreachable`, or
    /// `misconfigured` (the database turns this replica away: `error` says what to fix).
    pub state: FollowState,
    /// The last change of the store's log this replica has applied.
    pub applied: i64,
    /// Whether it has read the store once since it started (until then it takes no traffic).
    pub caught_up: bool,
    /// Why the store is unreachable, or what last failed to apply.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

/// Where a replica stands with the store.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum FollowState {
    /// Reading the changes it has not applied yet.
    CatchingUp,
    /// Everything the log holds is applied.
    Current,
    /// The database does not answer; grounding goes on with what this replica holds.
    Unreachable,
    /// The database turns this replica away (its password, role, database or TLS): the
    /// configuration needs fixing; grounding goes on with what this replica holds.
    Misconfigured,
}

/// A replica of a fleet: the store, and what it changes here when the fleet changes.
pub struct Fleet {
    /// The database.
    store: Store,
    /// This replica's name in the log and in messages.
    replica: String,
    /// What the fleet's capture set may hold (checked in the database, for all replicas).
    limits: CaptureLimits,
    /// Where captures teach and deletions forget.
    grounder: Arc<Grounder>,
    /// The bundles in service here.
    models: Arc<Models>,
    /// Where bundles fetched from the store are written, a directory per version.
    bundle_dir: PathBuf,
    /// How this replica stands with the store.
    following: Mutex<Following>,
    /// Wakes the follower at once (a change made here) rather than at its next look.
    wake: tokio::sync::Notify,
}

impl Fleet {
    /// A replica named `replica` of the fleet whose store is `store`.
    pub fn new(store: Store, replica: String, limits: CaptureLimits, grounder: Arc<Grounder>, models: Arc<Models>, bundle_dir: PathBuf) -> Self {
        let following = Mutex::new(Following { state: FollowState::CatchingUp, applied: 0, caught_up: false, error: None });
        Self { store, replica, limits, grounder, models, bundle_dir, following, wake: tokio::sync::Notify::new() }
    }

    /// How this replica stands with the store.
    pub fn following(&self) -> Following {
        self.following.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }

    fn set_following(&self, f: impl FnOnce(&mut Following)) {
        f(&mut self.following.lock().unwrap_or_else(|p| p.into_inner()));
    }

    /// Puts the bundle in `dir` in service on every replica: here first (loaded, checked,
    /// warmed), then registered and activated in the store, which the others follow. The store
    /// is asked first, so that no replica serves a bundle the fleet never hears of.
    pub async fn activate(&self, dir: PathBuf) -> Result<BundleInfo, FleetError> {
        let history = self.store.activations(1).await?;
        let before = self.models.current();
        if history.is_empty() {
            // The bundle the fleet started on, so that a rollback can go back to it.
            self.publish(&before, false).await?;
        }
        let info = self.models.swap_in(dir).await?;
        if let Err(e) = self.publish(&info, false).await {
            self.undo(before).await;
            return Err(e.into());
        }
        Ok(info)
    }

    /// Puts the bundle the fleet served before the current one back in service on every replica.
    pub async fn roll_back(&self) -> Result<BundleInfo, FleetError> {
        let history = self.store.activations(64).await?;
        let current = history.first().ok_or(LoadError::NoPrevious)?;
        let previous = history.iter().find(|v| *v != current).ok_or(LoadError::NoPrevious)?.clone();
        let before = self.models.current();
        let dir = self.fetch_bundle(&previous).await?;
        let info = self.models.swap_in(dir).await?;
        if let Err(e) = self.store.activate(&previous, true, &self.replica).await {
            self.undo(before).await;
            return Err(e.into());
        }
        Ok(info)
    }

    /// Back to `before` after the store refused to record a swap made here.
    async fn undo(&self, before: BundleInfo) {
        if let Err(e) = self.models.swap_in(before.dir).await {
            tracing::error!(error = %e, "the store refused a swap and the bundle before it did not come back; this replica serves a bundle the fleet does not");
        }
    }

    async fn publish(&self, info: &BundleInfo, rollback: bool) -> Result<(), StoreError> {
        if !self.store.has_bundle(&info.version).await? {
            let files = bundles::files_of(&info.dir).await.map_err(|problem| StoreError::Bundle { version: info.version.clone(), problem })?;
            self.store.register_bundle(&info.version, files, &self.replica).await?;
        }
        self.store.activate(&info.version, rollback, &self.replica).await?;
        self.wake.notify_one();
        Ok(())
    }

    /// A registered bundle's directory here, fetched from the store unless already here.
    async fn fetch_bundle(&self, version: &str) -> Result<PathBuf, StoreError> {
        let (current, previous) = (self.models.current(), self.models.previous());
        if let Some(here) = [Some(&current), previous.as_ref()].into_iter().flatten().find(|b| b.version == version) {
            return Ok(here.dir.clone());
        }
        bundles::fetch(&self.store, version, &self.bundle_dir, &[current.dir, previous.map(|p| p.dir).unwrap_or_default()]).await
    }

    /// The fleet's job lock, or who holds it.
    pub async fn lease_job(&self) -> Result<Result<JobLease, String>, StoreError> {
        self.store.lease_job(&self.replica).await
    }

    /// Writes the fleet's captures into `dir` (a dataset directory) for a job; says how many.
    pub async fn export_captures(&self, dir: &std::path::Path) -> Result<usize, StoreError> {
        self.store.export_captures(dir).await
    }
}

impl Deploy for Fleet {
    fn deploy(&self, dir: PathBuf) -> futures::future::BoxFuture<'_, Result<String, String>> {
        Box::pin(async move { self.activate(dir).await.map(|info| info.version).map_err(|e| e.to_string()) })
    }
}

/// Where captures are kept: a directory on this machine, or the fleet's store.
pub enum CaptureSet {
    /// One machine: the dataset directory.
    Local(Arc<CaptureStore>),
    /// A fleet: the database, followed by every replica.
    Shared(Arc<Fleet>),
}

/// Runs a capture-set operation off the async runtime.
async fn on_disk<T: Send + 'static>(store: &Arc<CaptureStore>, f: impl FnOnce(&CaptureStore) -> Result<T, CaptureError> + Send + 'static) -> Result<T, StoreError> {
    let store = store.clone();
    tokio::task::spawn_blocking(move || f(&store)).await.map_err(|e| CaptureError::Io { dir: String::new(), problem: e.to_string() })?.map_err(StoreError::from)
}

impl CaptureSet {
    /// What the set may hold.
    pub fn limits(&self) -> CaptureLimits {
        match self {
            Self::Local(s) => s.limits(),
            Self::Shared(f) => f.limits,
        }
    }

    /// Where it is, in words: the directory, or the database.
    pub fn place(&self) -> String {
        match self {
            Self::Local(s) => s.dir().display().to_string(),
            Self::Shared(f) => format!("postgres://{}", f.store.at()),
        }
    }

    /// Stores a capture with the examples it taught (their source set to its id) and returns
    /// both; on a fleet every replica learns them within a second.
    pub async fn add(&self, capture: NewCapture, mut examples: Vec<Example>, sent_by: &str) -> Result<(Sample, Vec<Example>), StoreError> {
        match self {
            Self::Local(s) => {
                let sample = on_disk(s, move |s| s.add(capture)).await?;
                examples.iter_mut().for_each(|e| e.source = sample.id.clone());
                Ok((sample, examples))
            }
            Self::Shared(f) => {
                let out = f.store.add_capture(capture, examples, f.limits, sent_by, &f.replica).await?;
                f.wake.notify_one();
                Ok(out)
            }
        }
    }

    /// Every sample, oldest first, and the bytes their frames take.
    pub async fn list(&self) -> Result<(Vec<Sample>, u64), StoreError> {
        match self {
            Self::Local(s) => on_disk(s, |s| s.list()).await,
            Self::Shared(f) => f.store.list_captures().await,
        }
    }

    /// One sample.
    pub async fn get(&self, id: String) -> Result<Sample, StoreError> {
        match self {
            Self::Local(s) => on_disk(s, move |s| s.get(&id)).await,
            Self::Shared(f) => f.store.capture(&id).await,
        }
    }

    /// One sample's frame as sent, and its record.
    pub async fn image(&self, id: String) -> Result<(Vec<u8>, Sample), StoreError> {
        match self {
            Self::Local(s) => {
                on_disk(s, move |s| {
                    let sample = s.get(&id)?;
                    let bytes = std::fs::read(s.dir().join(&sample.image)).map_err(|e| CaptureError::Io { dir: s.dir().display().to_string(), problem: e.to_string() })?;
                    Ok((bytes, sample))
                })
                .await
            }
            Self::Shared(f) => f.store.capture_image(&id).await,
        }
    }

    /// What a fine-tuning job started now trains on: the capture directory here; on a fleet,
    /// the job lock (refused while any replica runs a job) and a copy of the fleet's captures,
    /// its better bundle then going to every replica.
    pub async fn job_inputs(&self, jobs: &Jobs, models: &Arc<Models>) -> Result<JobInputs, FleetError> {
        match self {
            Self::Local(s) => {
                let samples = self.list().await.map_or(0, |(samples, _)| samples.len());
                Ok(JobInputs { captures: s.dir().to_path_buf(), samples, deploy: models.clone(), lease: None })
            }
            Self::Shared(f) => {
                if let Some(id) = jobs.running() {
                    return Err(JobError::Running(id).into());
                }
                let lease = f.lease_job().await?.map_err(JobError::RunningElsewhere)?;
                let captures = jobs.next_captures_dir();
                let samples = f.export_captures(&captures).await?;
                Ok(JobInputs { captures, samples, deploy: f.clone(), lease: Some(Box::new(lease)) })
            }
        }
    }

    /// Deletes a sample; what it taught is forgotten here at once, and on a fleet everywhere.
    pub async fn delete(&self, id: String) -> Result<(), StoreError> {
        match self {
            Self::Local(s) => on_disk(s, move |s| s.delete(&id)).await,
            Self::Shared(f) => {
                f.store.delete_capture(&id, &f.replica).await?;
                f.wake.notify_one();
                Ok(())
            }
        }
    }
}
