//! Fine-tuning as a job of the service: `python -m zsg_train fewshot` run in the training
//! environment on the capture set and the serving bundle, in a directory of its own. The job
//! holds part of the samples out, scores the serving graph and the fine-tuned one on them, and
//! reports queries gained and lost; the server reads its progress file while it runs, can stop
//! it, and puts the new bundle in service (`crate::models`) only when the report says it is
//! better. One job at a time; its log and reports stay in its directory.

use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::sync::{Arc, Mutex};

use serde::Serialize;
use utoipa::ToSchema;

use crate::models::Models;

/// Where a job's better bundle goes: into service on this server, or on every replica of a fleet.
pub trait Deploy: Send + Sync {
    /// Puts the bundle in `dir` in service; says its version, or why not.
    fn deploy(&self, dir: PathBuf) -> futures::future::BoxFuture<'_, Result<String, String>>;
}

impl Deploy for Models {
    fn deploy(&self, dir: PathBuf) -> futures::future::BoxFuture<'_, Result<String, String>> {
        Box::pin(async move { self.swap_in(dir).await.map(|info| info.version).map_err(|e| e.to_string()) })
    }
}

/// What a job trains on and where its result goes.
pub struct JobInputs {
    /// The dataset directory of the samples it fine-tunes on.
    pub captures: PathBuf,
    /// How many samples that directory holds.
    pub samples: usize,
    /// Where a better bundle is put in service.
    pub deploy: Arc<dyn Deploy>,
    /// Held while the job runs and dropped when it ends (a fleet's job lock).
    pub lease: Option<Box<dyn Send + Sync>>,
}

/// Where and how jobs run.
#[derive(Clone, Debug)]
pub struct FinetuneSettings {
    /// The training environment's Python as set (None: the newest `make finetune-env`
    /// installed, looked up again for each job, so installing one needs no restart).
    pub python: Option<PathBuf>,
    /// The server runs from the serving container image, which has no training environment.
    pub serving_image: bool,
    /// The directory holding the `zsg_train` package.
    pub training_dir: PathBuf,
    /// Where each job gets its directory.
    pub work_dir: PathBuf,
    /// Threads the job's PyTorch and ONNX Runtime may use.
    pub threads: usize,
}

/// What a job is asked to do.
#[derive(Clone, Debug)]
pub struct JobRequest {
    /// Fine-tuning steps.
    pub steps: usize,
    /// Every this-many-th captured sample is held out to check the result.
    pub holdout_every: usize,
    /// Rendered scenes of the trained styles mixed into every batch (0: none).
    pub replay_scenes: usize,
    /// A dataset to check the result on instead of held-out captures (then every capture trains):
    /// a few held-out captures cannot show a gain of a few points.
    pub holdout: Option<PathBuf>,
}

/// Where a job stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum JobState {
    /// Still working (see `progress.stage`).
    Running,
    /// Better on the held-out samples, and in service.
    Deployed,
    /// Not better on the held-out samples: the serving model stays.
    Rejected,
    /// Stopped by an error (see `message`).
    Failed,
    /// Stopped on request.
    Cancelled,
}

/// A job as the API shows it.
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct JobStatus {
    /// The job's number since the server started.
    pub id: u64,
    /// Where it stands.
    pub state: JobState,
    /// What it last reported: `stage` (splitting, scoring_before, training, quantizing,
    /// scoring_after, done, failed), `step`, `steps`, `loss`, `images_per_s`, `eta_s`,
    /// `message`, and at the end `report` (held-out accuracy before and after, queries gained
    /// and lost, the McNemar p-value).
    #[schema(value_type = Object)]
    pub progress: serde_json::Value,
    /// What the job was asked that will limit what it can show (a check set too small to tell
    /// a few points from noise); left out when there is nothing to say.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub warnings: Vec<String>,
    /// What happened, in words.
    pub message: String,
    /// The version put in service, when deployed.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub new_model: Option<String>,
    /// The job's directory (data split, run, new bundle, reports, `log.txt`).
    pub dir: String,
}

/// Why a job was not started or stopped.
#[derive(Debug, thiserror::Error)]
pub enum JobError {
    /// One is running.
    #[error("a fine-tuning job is running (job {0}); wait for it or stop it (DELETE /finetune)")]
    Running(u64),
    /// Another replica of the fleet runs one.
    #[error("a fine-tuning job is running on {0} of this fleet (one job at a time for all replicas); wait for it: its bundle reaches every replica when it passes its gate")]
    RunningElsewhere(String),
    /// The training environment is not installed.
    #[error("the training environment is not installed: run `make finetune-env` (the next job finds it), or point ZSG_TRAIN_PYTHON at its Python ($(make -s train-python)) and restart the server")]
    NoTrainingEnv,
    /// The set training Python does not exist.
    #[error("ZSG_TRAIN_PYTHON (--train-python) is {0}, which does not exist: point it at the training environment's Python ($(make -s train-python) after `make finetune-env`), or unset it to use the newest one installed")]
    NoSuchPython(PathBuf),
    /// The serving image holds no training environment.
    #[error("this container image serves but cannot fine-tune (it holds no training environment): keep capturing here (the samples stay under /var/lib/zsg/captures), fine-tune where the repository's training environment is (`make finetune-env`, then POST /finetune on a server run there, or `python -m zsg_train fewshot --captures DIR`), and put the new bundle in service here with POST /model/reload")]
    ServingImage,
    /// No job has run since the server started.
    #[error("no fine-tuning job has run since the server started; start one with POST /finetune")]
    NoJob,
    /// The job could not be started.
    #[error("the fine-tuning job could not start: {0}")]
    Start(String),
}

/// The job slot: the current or last job.
pub struct Jobs {
    /// How jobs run.
    settings: FinetuneSettings,
    /// The bundles in service: a job fine-tunes the serving one.
    models: Arc<Models>,
    /// The current or last job.
    job: Mutex<Option<Job>>,
}

/// One job's shared state.
struct Job {
    /// Its status, but for `progress`, read from its file when asked.
    status: JobStatus,
    /// Its progress file.
    progress_file: PathBuf,
    /// Tells the runner to stop the process.
    cancel: Option<tokio::sync::oneshot::Sender<()>>,
    /// What the job holds while it runs (a fleet's job lock), let go when it ends.
    lease: Option<Box<dyn Send + Sync>>,
}

/// A job's progress: its file's report, or, before the job wrote one, that it is starting
/// (always an object, as the API's schema says).
fn read_progress(path: &Path) -> serde_json::Value {
    std::fs::read(path).ok().and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok()).filter(|v| v.is_object()).unwrap_or_else(starting)
}

fn starting() -> serde_json::Value {
    serde_json::json!({ "stage": "starting" })
}

/// Fewer queries than this in a job's check set cannot tell a gain of a few points from noise.
pub const SMALL_CHECK_SET: usize = 20;

/// The warning for a check set of `n` queries, if it is small.
fn check_set_warning(n: usize) -> Option<String> {
    (n < SMALL_CHECK_SET).then(|| {
        format!(
            "the check set holds {n} queries, fewer than {SMALL_CHECK_SET}: it can show only large changes, not a gain of a few points, so a deployed job may be no better and a rejected one no worse; name a larger check set from the same domain with `holdout` (100 queries or more)"
        )
    })
}

impl Jobs {
    /// A job slot running jobs as `settings` says, on the bundle `models` serve.
    pub fn new(settings: FinetuneSettings, models: Arc<Models>) -> Self {
        Self { settings, models, job: Mutex::new(None) }
    }

    /// The directory the next job gets: jobs are numbered within this server's process.
    fn job_dir(&self, id: u64) -> PathBuf {
        // Absolute: the job runs in the training directory.
        let dir = self.settings.work_dir.join(format!("job-{}-{id}", std::process::id()));
        std::path::absolute(&dir).unwrap_or(dir)
    }

    /// Where the next job's copy of a shared capture set goes.
    pub fn next_captures_dir(&self) -> PathBuf {
        let id = self.lock().as_ref().map_or(1, |j| j.status.id + 1);
        self.job_dir(id).join("captures")
    }

    /// Whether a job runs on this server, and its number.
    pub fn running(&self) -> Option<u64> {
        self.lock().as_ref().filter(|j| j.status.state == JobState::Running).map(|j| j.status.id)
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Option<Job>> {
        self.job.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The current or last job.
    pub fn status(&self) -> Result<JobStatus, JobError> {
        let guard = self.lock();
        let job = guard.as_ref().ok_or(JobError::NoJob)?;
        Ok(JobStatus { progress: read_progress(&job.progress_file), ..job.status.clone() })
    }

    /// Starts a job on the serving bundle and the samples of `inputs`.
    pub fn start(self: &Arc<Self>, req: JobRequest, inputs: JobInputs) -> Result<JobStatus, JobError> {
        let python = match &self.settings.python {
            Some(p) if p.exists() => p.clone(),
            Some(p) => return Err(JobError::NoSuchPython(p.clone())),
            None if self.settings.serving_image => return Err(JobError::ServingImage),
            None => crate::config::default_train_python().ok_or(JobError::NoTrainingEnv)?,
        };
        let mut guard = self.lock();
        if let Some(j) = guard.as_ref().filter(|j| j.status.state == JobState::Running) {
            return Err(JobError::Running(j.status.id));
        }
        let id = guard.as_ref().map_or(1, |j| j.status.id + 1);
        let abs = |p: &Path| std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf());
        let dir = self.job_dir(id);
        std::fs::create_dir_all(&dir).map_err(|e| JobError::Start(format!("cannot create {}: {e}", dir.display())))?;
        let log = std::fs::File::create(dir.join("log.txt")).map_err(|e| JobError::Start(e.to_string()))?;
        let err = log.try_clone().map_err(|e| JobError::Start(e.to_string()))?;
        let progress_file = dir.join("progress.json");
        let bundle = abs(&self.models.current().dir);
        let mut cmd = tokio::process::Command::new(&python);
        cmd.args(["-m", "zsg_train", "fewshot", "--bundle"])
            .arg(&bundle)
            .arg("--captures")
            .arg(abs(&inputs.captures))
            .arg("--work")
            .arg(&dir)
            .args(["--steps", &req.steps.to_string(), "--holdout-every", &req.holdout_every.to_string(), "--replay-scenes", &req.replay_scenes.to_string()])
            .args(["--threads", &self.settings.threads.to_string()])
            .args(req.holdout.iter().flat_map(|h| [std::ffi::OsString::from("--holdout"), abs(h).into_os_string()]))
            .current_dir(&self.settings.training_dir)
            .stdin(Stdio::null())
            .stdout(log)
            .stderr(err)
            .kill_on_drop(true)
            // Its own process group, so that stopping it stops whatever it started too.
            .process_group(0);
        // The trainer dies with this server, however it dies (a SIGKILL included): a job whose
        // replica is gone would only hold the machine and write where nobody reads. The signal
        // comes when the spawning thread ends, a runtime worker that lives as long as the server.
        // SAFETY: between fork and exec only async-signal-safe calls (prctl, getppid, _exit).
        let server = std::process::id() as libc::pid_t;
        unsafe {
            cmd.pre_exec(move || {
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                // The server died between fork and prctl: nobody would ever be told.
                if libc::getppid() != server {
                    libc::_exit(1);
                }
                Ok(())
            });
        }
        // The job renders its replay scenes with this binary.
        if let Ok(exe) = std::env::current_exe() {
            cmd.env("ZSG_BIN", exe);
        }
        // The server's allocator setting is for the server; training keeps glibc's defaults.
        if std::env::var_os("ZSG_MALLOC_SET").is_some() {
            cmd.env_remove("MALLOC_ARENA_MAX");
        }
        let child = cmd.spawn().map_err(|e| JobError::Start(format!("{}: {e}", python.display())))?;
        let (tx, rx) = tokio::sync::oneshot::channel();
        let checked = match &req.holdout {
            Some(h) => std::fs::read_to_string(h.join("samples.jsonl")).map_or(0, |t| t.lines().filter(|l| !l.trim().is_empty()).count()),
            None => inputs.samples / req.holdout_every,
        };
        let warnings = check_set_warning(checked).into_iter().collect();
        let status = JobStatus { id, state: JobState::Running, progress: starting(), warnings, message: "started".into(), new_model: None, dir: dir.display().to_string() };
        *guard = Some(Job { status: status.clone(), progress_file: progress_file.clone(), cancel: Some(tx), lease: inputs.lease });
        drop(guard);
        let (jobs, deploy) = (self.clone(), inputs.deploy);
        tokio::spawn(async move { jobs.run(child, rx, progress_file, deploy).await });
        Ok(status)
    }

    /// Stops the running job.
    pub fn cancel(&self) -> Result<JobStatus, JobError> {
        let mut guard = self.lock();
        let job = guard.as_mut().ok_or(JobError::NoJob)?;
        if let Some(tx) = job.cancel.take() {
            let _ = tx.send(());
        }
        drop(guard);
        self.status()
    }

    fn finish(&self, state: JobState, message: String, new_model: Option<String>) {
        if let Some(job) = self.lock().as_mut() {
            job.status.state = state;
            job.status.message = message;
            job.status.new_model = new_model;
            job.cancel = None;
            job.lease = None;
        }
    }

    /// Waits for the process (or a cancel), then acts on its report.
    async fn run(&self, mut child: tokio::process::Child, cancel: tokio::sync::oneshot::Receiver<()>, progress_file: PathBuf, deploy: Arc<dyn Deploy>) {
        let exit = tokio::select! {
            status = child.wait() => status,
            _ = cancel => {
                if let Some(pid) = child.id().and_then(|p| libc::pid_t::try_from(p).ok()) {
                    // The job's whole process group (it was started as its leader): the trainer
                    // and whatever it started. A plain FFI call with no memory involved.
                    let _ = unsafe { libc::killpg(pid, libc::SIGKILL) };
                }
                let _ = child.kill().await;
                self.finish(JobState::Cancelled, "stopped on request".into(), None);
                return;
            }
        };
        let progress = read_progress(&progress_file);
        let said = progress["message"].as_str().unwrap_or_default().to_string();
        match exit {
            Ok(s) if s.success() => {}
            Ok(s) => return self.finish(JobState::Failed, format!("the job ended with {s}: {said} (see log.txt in its directory)"), None),
            Err(e) => return self.finish(JobState::Failed, format!("the job could not be waited for: {e}"), None),
        }
        let report = &progress["report"];
        if !report["better"].as_bool().unwrap_or(false) {
            return self.finish(JobState::Rejected, said, None);
        }
        let Some(bundle) = report["bundle"].as_str() else { return self.finish(JobState::Failed, "the job's report names no bundle".into(), None) };
        match deploy.deploy(PathBuf::from(bundle)).await {
            Ok(version) => self.finish(JobState::Deployed, format!("{said}; {version} is in service"), Some(version)),
            Err(e) => self.finish(JobState::Failed, format!("{said}, but the new bundle was not put in service: {e}"), None),
        }
    }
}
