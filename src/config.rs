//! Server configuration: every flag is also a `ZSG_` environment variable, and the defaults
//! work from the repository root after `make run`'s install step.

use std::path::{Path, PathBuf};

/// Where `make ort` puts the ONNX Runtime library from the pinned wheel.
pub fn default_ort_library() -> PathBuf {
    let home = std::env::var_os("HOME").map(PathBuf::from).unwrap_or_else(|| PathBuf::from("."));
    home.join(".cache/zsg-serve/onnxruntime-1.32.0/libonnxruntime.so.1.32.0")
}

/// The bundled default model, relative to the repository root.
pub const DEFAULT_MODEL: &str = "models/zsg-lite-synth";

/// Where the default model is found: under the current directory when run from the repository
/// root, else the repository the binary was built in (`target/release/zsg` → `../../models/...`),
/// else an installed layout (`bin/zsg` → `../share/zsg-serve/models/...`). When none exists,
/// the repository-relative path, so the error names where it was expected.
pub fn default_model() -> PathBuf {
    let here = PathBuf::from(DEFAULT_MODEL);
    if here.join("manifest.json").exists() {
        return here;
    }
    let exe = std::env::current_exe().ok().and_then(|e| e.canonicalize().ok());
    let near: Vec<PathBuf> = exe.iter().filter_map(|e| e.parent()).flat_map(|bin| [bin.join("../..").join(DEFAULT_MODEL), bin.join("../share/zsg-serve").join(DEFAULT_MODEL)]).collect();
    near.into_iter().find(|p| p.join("manifest.json").exists()).unwrap_or(here)
}

/// What a camera's frames are, for the bundles that answer photographs and our renderer's scenes
/// by different parts: `auto` lets the bundle's frame gate decide each frame; `photo` sends every
/// frame to the photograph route (a robot's camera: a plain or dark table can look like a render
/// to the gate); `render` sends every frame to the ZSG network.
#[derive(clap::ValueEnum, Clone, Copy, Debug, Default, PartialEq, Eq, serde::Deserialize, serde::Serialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Frames {
    /// The frame gate decides.
    #[default]
    Auto,
    /// Camera frames: the composed route answers every one.
    Photo,
    /// Our renderer's scenes: the ZSG network answers every one.
    Render,
}

impl std::str::FromStr for Frames {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "auto" => Ok(Self::Auto),
            "photo" => Ok(Self::Photo),
            "render" => Ok(Self::Render),
            other => Err(format!("\"{other}\" is not one of auto, photo, render")),
        }
    }
}

/// Model and runtime options shared by `serve` and `ground`.
#[derive(clap::Args, Clone, Debug)]
pub struct ModelArgs {
    /// Model bundle directory (manifest.json, model.onnx, word vectors).
    #[arg(long, env = "ZSG_MODEL", default_value_os_t = default_model())]
    pub model: PathBuf,
    /// ONNX Runtime shared library (from the pinned onnxruntime wheel; `make ort` installs it).
    #[arg(long, env = "ZSG_ORT_LIB", default_value_os_t = default_ort_library())]
    pub ort_lib: PathBuf,
    /// ONNX Runtime intra-op threads per model instance (default: the cores shared out among the instances).
    #[arg(long, env = "ZSG_THREADS")]
    pub threads: Option<usize>,
    /// Model instances: copies of the model, each running its own batch, all fed from one queue
    /// (default: one per core, as `cargo bench --bench http_load` measured best).
    #[arg(long, env = "ZSG_INSTANCES")]
    pub instances: Option<usize>,
    /// Intra-op threads of one more session that runs a request arriving while every instance is
    /// idle, so a lone request gets all cores (default: every core, where the instances share
    /// them out; 0: none, a lone request runs on an instance).
    #[arg(long, env = "ZSG_SOLO_THREADS")]
    pub solo_threads: Option<usize>,
    /// What the frames are, unless a request says (`frames`): auto (the bundle's gate decides),
    /// photo (every frame a camera's: the composed route) or render (the ZSG network).
    #[arg(long, env = "ZSG_FRAMES", value_enum, default_value_t = Frames::Auto)]
    pub frames: Frames,
}

/// The server's data directory: `$XDG_DATA_HOME/zsg-serve`, or `~/.local/share/zsg-serve`
/// (under the working directory when there is no home).
pub fn data_dir() -> std::path::PathBuf {
    let data = std::env::var_os("XDG_DATA_HOME").map(std::path::PathBuf::from).or_else(|| std::env::var_os("HOME").map(|h| std::path::PathBuf::from(h).join(".local/share")));
    data.unwrap_or_default().join("zsg-serve")
}

/// Where captures go by default.
pub fn default_capture_dir() -> std::path::PathBuf {
    data_dir().join("captures")
}

/// The repository's `training/`, from the working directory or beside the binary built in it.
pub fn default_training_dir() -> PathBuf {
    let here = PathBuf::from("training");
    if here.join("zsg_train").exists() {
        return here;
    }
    let exe = std::env::current_exe().ok().and_then(|e| e.canonicalize().ok());
    exe.as_deref().and_then(Path::parent).map(|bin| bin.join("../../training")).filter(|p| p.join("zsg_train").exists()).unwrap_or(here)
}

/// The newest training environment `make finetune-env` installed, if any.
pub fn default_train_python() -> Option<PathBuf> {
    let cache = PathBuf::from(std::env::var_os("HOME")?).join(".cache/zsg-serve");
    let envs = std::fs::read_dir(cache).ok()?.flatten().filter(|e| e.file_name().to_string_lossy().starts_with("venv-train-"));
    let pythons = envs.map(|e| e.path().join("bin/python")).filter(|p| p.parent().is_some_and(|b| b.parent().is_some_and(|v| v.join(".ok").exists())));
    pythons.max_by_key(|p| std::fs::metadata(p).and_then(|m| m.modified()).ok())
}

/// The cores this process may use.
pub fn cores() -> usize {
    std::thread::available_parallelism().map_or(2, |n| n.get())
}

impl ModelArgs {
    /// Model instances to load.
    pub fn instances(&self) -> usize {
        self.instances.unwrap_or_else(cores).max(1)
    }

    /// Threads to give each instance's ONNX Runtime session.
    pub fn threads(&self) -> usize {
        self.threads.unwrap_or((cores() / self.instances()).max(1)).max(1)
    }

    /// Threads of the solo session; 0 for none (then the instances already use every core).
    pub fn solo_threads(&self) -> usize {
        let spread = self.instances() > 1 || self.threads() < cores();
        self.solo_threads.unwrap_or(if spread { cores() } else { 0 })
    }

    /// The threads one request alone runs on: the solo session's, else an instance's.
    pub fn lone_threads(&self) -> usize {
        match self.solo_threads() {
            0 => self.threads(),
            n => n,
        }
    }
}

/// This machine's name (in a Kubernetes pod, the pod's), for naming a replica.
pub fn host_name() -> String {
    std::env::var("HOSTNAME").ok().or_else(|| std::fs::read_to_string("/etc/hostname").ok()).map(|h| h.trim().to_string()).filter(|h| !h.is_empty()).unwrap_or_else(|| "zsg".into())
}

/// `zsg serve` options.
#[derive(clap::Args, Clone, Debug)]
pub struct ServeArgs {
    /// Address to bind.
    #[arg(long, env = "ZSG_HOST", default_value = "127.0.0.1")]
    pub host: String,
    /// Port to bind (0 picks a free one; the chosen address is printed).
    #[arg(long, env = "ZSG_PORT", default_value_t = 8080)]
    pub port: u16,
    /// Model and runtime.
    #[command(flatten)]
    pub model: ModelArgs,
    /// Most requests per inference batch (default 1: on a CPU a batch of frames through a
    /// convolutional network runs no faster than the frames one by one, holds all their
    /// activations at once, and every frame in it waits for the whole batch; each instance
    /// already runs its own request beside the others).
    #[arg(long, env = "ZSG_MAX_BATCH", default_value_t = 1)]
    pub max_batch: usize,
    /// Longest a batch that already has company waits to fill, in microseconds (a lone request
    /// starts at once; under load batches form from what arrived while the previous one ran).
    #[arg(long, env = "ZSG_MAX_WAIT_US", default_value_t = 2000)]
    pub max_wait_us: u64,
    /// Most requests waiting for inference; more get 429 with Retry-After.
    #[arg(long, env = "ZSG_MAX_QUEUE", default_value_t = 64)]
    pub max_queue: usize,
    /// Deadline per request in milliseconds (504 when exceeded).
    #[arg(long, env = "ZSG_REQUEST_TIMEOUT_MS", default_value_t = 10_000)]
    pub request_timeout_ms: u64,
    /// Largest request body in bytes (413 beyond).
    #[arg(long, env = "ZSG_BODY_LIMIT", default_value_t = 32 * 1024 * 1024)]
    pub body_limit: usize,
    /// Largest decoded image in pixels (413 beyond).
    #[arg(long, env = "ZSG_MAX_PIXELS", default_value_t = 4096 * 4096)]
    pub max_pixels: u64,
    /// MiB that request bodies may hold at once while they are read and until their frames are
    /// decoded; a request whose announced body does not fit gets 429 before any of it is read.
    #[arg(long, env = "ZSG_UPLOAD_BUDGET_MIB", default_value_t = 256)]
    pub upload_budget_mib: u64,
    /// MiB that decoded frames (and their decoding) may hold at once, over HTTP and streams; a
    /// request waits for room until its deadline.
    #[arg(long, env = "ZSG_FRAME_BUDGET_MIB", default_value_t = 384)]
    pub frame_budget_mib: u64,
    /// Directory of the capture set (fine-tuning samples recorded through `/captures`), in the
    /// dataset format; made when the first sample is recorded.
    #[arg(long, env = "ZSG_CAPTURE_DIR", default_value_os_t = default_capture_dir())]
    pub capture_dir: std::path::PathBuf,
    /// PostgreSQL URL of the store a fleet of replicas shares (`postgres://user:password@host:port/db`):
    /// captures, what they taught and the bundle registry live there and reach every replica
    /// within a second. Unset: one machine, the capture set in ZSG_CAPTURE_DIR.
    #[arg(long, env = "ZSG_DATABASE_URL", hide_env_values = true)]
    pub database_url: Option<String>,
    /// This replica's name in the shared store's records (default: the host name and port).
    #[arg(long, env = "ZSG_REPLICA_NAME")]
    pub replica_name: Option<String>,
    /// Most samples the capture set holds; beyond, 409.
    #[arg(long, env = "ZSG_CAPTURE_MAX_SAMPLES", default_value_t = 1000)]
    pub capture_max_samples: usize,
    /// Most MiB of frames the capture set holds; beyond, 409.
    #[arg(long, env = "ZSG_CAPTURE_MAX_MIB", default_value_t = 1024)]
    pub capture_max_mib: u64,
    /// The training environment's Python, for fine-tuning jobs (default: the newest
    /// `~/.cache/zsg-serve/venv-train-*`, which `make finetune-env` installs).
    #[arg(long, env = "ZSG_TRAIN_PYTHON")]
    pub train_python: Option<std::path::PathBuf>,
    /// This server runs from the container image, which serves but holds no training
    /// environment (the Dockerfile sets it): fine-tuning requests are told how to fine-tune elsewhere.
    #[arg(long, env = "ZSG_SERVING_IMAGE")]
    pub serving_image: bool,
    /// The directory holding the `zsg_train` package (default: the repository's `training/`).
    #[arg(long, env = "ZSG_TRAINING_DIR", default_value_os_t = default_training_dir())]
    pub training_dir: std::path::PathBuf,
    /// Where fine-tuning jobs keep their data, runs, bundles and reports.
    #[arg(long, env = "ZSG_FINETUNE_DIR", default_value_os_t = data_dir().join("finetune"))]
    pub finetune_dir: std::path::PathBuf,
    /// Origins allowed by CORS, comma-separated (`*` for any); empty keeps CORS closed.
    #[arg(long, env = "ZSG_CORS_ORIGINS", value_delimiter = ',', default_value = "")]
    pub cors_origins: Vec<String>,
    /// Bearer token of grounding: `/ground`, `/ws`, reading `/captures` (unset: open).
    #[arg(long, env = "ZSG_API_KEY", hide_env_values = true)]
    pub api_key: Option<String>,
    /// Bearer token of administration: writing and deleting captures, `/finetune`,
    /// `/model/reload`, `/model/rollback` (it opens grounding too). Unset on a server that listens
    /// beyond loopback: administration is off (403); on loopback it is as open as grounding.
    #[arg(long, env = "ZSG_ADMIN_KEY", hide_env_values = true)]
    pub admin_key: Option<String>,
    /// Directories whose bundles `/model/reload` may load, `:`-separated (default: the serving
    /// bundle's parent and ZSG_FINETUNE_DIR).
    #[arg(long, env = "ZSG_BUNDLE_ROOTS", value_delimiter = ':')]
    pub bundle_roots: Vec<std::path::PathBuf>,
    /// Directories whose datasets `/finetune` may name as its `holdout`, `:`-separated
    /// (default: ZSG_CAPTURE_DIR).
    #[arg(long, env = "ZSG_DATASET_ROOTS", value_delimiter = ':')]
    pub dataset_roots: Vec<std::path::PathBuf>,
    /// Seconds in-flight requests get to finish after SIGTERM/SIGINT.
    #[arg(long, env = "ZSG_SHUTDOWN_TIMEOUT_S", default_value_t = 10)]
    pub shutdown_timeout_s: u64,
    /// Most HTTP connections open at once; one more is closed as soon as it is accepted.
    #[arg(long, env = "ZSG_MAX_CONNECTIONS", default_value_t = 1024)]
    pub max_connections: usize,
    /// Seconds a client gets to send a request's headers (from connecting, or from its previous
    /// answer on a kept-alive connection); beyond, the connection is closed.
    #[arg(long, env = "ZSG_HEADER_TIMEOUT_S", default_value_t = 10)]
    pub header_timeout_s: u64,
    /// Most concurrent WebSocket streams.
    #[arg(long, env = "ZSG_MAX_WS", default_value_t = 16)]
    pub max_ws: usize,
    /// Largest WebSocket message in bytes (beyond: close 1009).
    #[arg(long, env = "ZSG_WS_MAX_MESSAGE", default_value_t = 16 * 1024 * 1024)]
    pub ws_max_message: usize,
    /// Seconds without client messages before a stream is closed.
    #[arg(long, env = "ZSG_WS_IDLE_S", default_value_t = 60)]
    pub ws_idle_s: u64,
    /// Seconds between server pings on streams.
    #[arg(long, env = "ZSG_WS_PING_S", default_value_t = 15)]
    pub ws_ping_s: u64,
    /// Seconds a result may wait to be written to a stream whose client does not read; beyond,
    /// the stream is ended (its close abandoned after as long again) and its slot freed.
    #[arg(long, env = "ZSG_WS_WRITE_TIMEOUT_S", default_value_t = 10)]
    pub ws_write_timeout_s: u64,
    /// Testing aid: sleep this long in every inference call, to exercise backpressure,
    /// deadlines, readiness and draining against a fast fixture model.
    #[arg(long, env = "ZSG_TEST_INFERENCE_DELAY_MS", hide = true, default_value_t = 0)]
    pub test_inference_delay_ms: u64,
}
