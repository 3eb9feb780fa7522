//! The `zsg` command line: `serve` (the HTTP server), `ground` (one image, one phrase, no
//! server), `synth` (generate datasets), `openapi` (print the API spec).

use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use clap::{Parser, Subcommand};
use zsg_serve::api::schema::GroundResponse;
use zsg_serve::batcher::{BatchConfig, Batcher};
use zsg_serve::bundle::Bundle;
use zsg_serve::camera::Intrinsics;
use zsg_serve::config::{ModelArgs, ServeArgs};
use zsg_serve::evaluate::{self, Summary};
use zsg_serve::geometry::ply;
use zsg_serve::grounding::{Grounder, LoadedModel, MemoryBudget, ModelHandle, Options, Request};
use zsg_serve::input::{self, options as check, Limits};
use zsg_serve::metrics::Metrics;
use zsg_serve::progress;
use zsg_serve::synth::{self, scene::Style, SynthConfig};

/// Point at an object with words.
#[derive(Parser)]
#[command(name = "zsg", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Serve the HTTP API (POST /ground, /docs, /metrics, ...).
    Serve(Box<ServeArgs>),
    /// Ground one phrase in one image file and print the same JSON as POST /ground.
    Ground(GroundArgs),
    /// Render a synthetic RGB-D tabletop dataset with referring expressions.
    Synth(SynthArgs),
    /// Fine-tune a running server's model on its captured samples, and follow the job to its end.
    ///
    /// Exits 0 when the new model went into service, 3 when it was not better (the old one
    /// stays), 1 when the job failed or was stopped. Ctrl-C stops the job.
    Finetune(FinetuneArgs),
    /// Measure the model on a labelled dataset (a directory with samples.jsonl) as the server answers.
    Eval(EvalArgs),
    /// Print the OpenAPI document.
    Openapi,
    /// Exit 0 when a server's health route answers 2xx (a container HEALTHCHECK without curl).
    Probe {
        /// The URL asked (default: /healthz on 127.0.0.1 at --port).
        url: Option<String>,
        /// The server's port, read from the same variable the server reads.
        #[arg(long, env = "ZSG_PORT", default_value_t = 8080)]
        port: u16,
        /// Seconds to wait for the answer.
        #[arg(long, default_value_t = 3.0)]
        timeout_s: f64,
    },
    /// Print how a bundle tokenises and looks up phrases (JSON lines), for parity checks.
    #[command(hide = true)]
    Tokenize {
        /// Bundle directory.
        #[arg(long, env = "ZSG_MODEL", default_value_os_t = zsg_serve::config::default_model())]
        model: PathBuf,
        /// Phrases.
        texts: Vec<String>,
    },
}

#[derive(clap::Args)]
struct GroundArgs {
    /// PNG or JPEG image.
    #[arg(long)]
    image: PathBuf,
    /// The phrase.
    #[arg(long)]
    query: String,
    /// Number of distinct boxes (1..=100).
    #[arg(long, default_value_t = 1)]
    top_k: usize,
    /// Minimum score (0..=1).
    #[arg(long, default_value_t = 0.0)]
    min_score: f32,
    /// Minimum calibrated confidence (0..=1; default: the model's threshold, under which nothing is found).
    #[arg(long)]
    min_confidence: Option<f32>,
    /// Force CLAHE on or off (default: the model's setting).
    #[arg(long)]
    clahe: Option<bool>,
    /// Registered depth: 16-bit PNG (millimetres) or 32-bit float TIFF (metres).
    #[arg(long)]
    depth: Option<PathBuf>,
    /// Depth units per metre (default 1000 for PNG, 1 for TIFF).
    #[arg(long)]
    depth_scale: Option<f32>,
    /// The depth frame's pinhole intrinsics in pixels, as fx,fy,cx,cy (e.g. 525,525,319.5,239.5
    /// from a ROS camera_info's K). Default: a Kinect-class camera (fx = fy = 570.3 at 640×480,
    /// scaled to the frame, principal point at its centre).
    #[arg(long, value_name = "FX,FY,CX,CY", value_parser = parse_intrinsics, allow_hyphen_values = true, conflicts_with = "camera_info")]
    intrinsics: Option<Intrinsics>,
    /// Or a ROS CameraInfo as JSON (its `K`; with `width` and `height`, scaled to a depth frame
    /// of another size and the same aspect ratio, as image_proc does for binning).
    #[arg(long, value_name = "FILE")]
    camera_info: Option<PathBuf>,
    /// Write the best box's point cloud here as binary PLY (needs --depth).
    #[arg(long)]
    ply: Option<PathBuf>,
    /// Indent the JSON for reading (default: one line, byte for byte what POST /ground returns).
    #[arg(long)]
    pretty: bool,
    /// Model and runtime.
    #[command(flatten)]
    model: ModelArgs,
}

#[derive(clap::Args)]
struct EvalArgs {
    /// The dataset directory (samples.jsonl and the images it names; docs/dataset.md).
    #[arg(long)]
    data: PathBuf,
    /// Write each query's answer here, one JSON object a line (with the features its confidence weighed).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Answer only these sample ids (comma-separated).
    #[arg(long, value_delimiter = ',')]
    ids: Vec<String>,
    /// Teach first, as captures would, every present-object sample of this dataset (each box under its phrase's noun).
    #[arg(long)]
    teach: Option<PathBuf>,
    /// Teach only these sample ids of --teach (comma-separated).
    #[arg(long, value_delimiter = ',')]
    teach_ids: Vec<String>,
    /// Answer each query without what its own image taught (for measuring on the set taught from).
    #[arg(long)]
    leave_image_out: bool,
    /// Model and runtime.
    #[command(flatten)]
    model: ModelArgs,
}

#[derive(clap::Args)]
struct FinetuneArgs {
    /// The server's base URL.
    #[arg(long, env = "ZSG_SERVER", default_value = "http://127.0.0.1:8080")]
    server: String,
    /// The server's administration token (its ZSG_ADMIN_KEY), when it has one: fine-tuning is
    /// administration.
    #[arg(long, env = "ZSG_ADMIN_KEY", hide_env_values = true)]
    admin_key: Option<String>,
    /// Fine-tuning steps (default: the server's).
    #[arg(long)]
    steps: Option<usize>,
    /// Every Nth captured sample is held out to check the result (default: the server's).
    #[arg(long)]
    holdout_every: Option<usize>,
    /// Rendered scenes of the trained styles mixed into every batch (default: the server's).
    #[arg(long)]
    replay_scenes: Option<usize>,
    /// A dataset directory on the server to check the result on instead of held-out captures.
    #[arg(long)]
    holdout: Option<String>,
    /// Start the job, print it and return without following it.
    #[arg(long)]
    detach: bool,
    /// Seconds between progress polls.
    #[arg(long, default_value_t = 1.0)]
    poll_s: f64,
}

#[derive(clap::Args)]
struct SynthArgs {
    /// Output directory (created).
    #[arg(long, env = "ZSG_SYNTH_OUT", required_unless_present = "print_vocab")]
    out: Option<PathBuf>,
    /// Number of scenes.
    #[arg(long, env = "ZSG_SYNTH_SCENES", default_value_t = 100)]
    scenes: usize,
    /// Master seed: the same seed gives a byte-identical dataset.
    #[arg(long, env = "ZSG_SYNTH_SEED", default_value_t = 0)]
    seed: u64,
    /// Scene styles to draw from (comma-separated).
    #[arg(long, env = "ZSG_SYNTH_STYLES", value_delimiter = ',', default_values_t = Style::ALL.to_vec(), value_enum)]
    styles: Vec<Style>,
    /// Image size as WIDTHxHEIGHT; intrinsics scale with it.
    #[arg(long, env = "ZSG_SYNTH_SIZE", default_value = "640x480", value_parser = parse_size)]
    size: (u32, u32),
    /// Share of disambiguation queries (target shares its category with another object).
    #[arg(long, env = "ZSG_SYNTH_DISAMBIGUATION", default_value_t = 0.2)]
    disambiguation: f32,
    /// Queries per scene.
    #[arg(long, env = "ZSG_SYNTH_QUERIES", default_value_t = 3)]
    queries: usize,
    /// Split name written into the records; "train" never uses held-out synonyms.
    #[arg(long, env = "ZSG_SYNTH_SPLIT", default_value = "train")]
    split: String,
    /// On non-train splits: probability that a query also gets a held-out-synonym twin.
    #[arg(long, env = "ZSG_SYNTH_SYNONYM_TWINS", default_value_t = 0.0)]
    synonym_twins: f32,
    /// Exact depth and sharp RGB, without the sensor model.
    #[arg(long, env = "ZSG_SYNTH_NO_NOISE")]
    no_noise: bool,
    /// Share of close-up scenes: the camera 0.2–0.6 m from at most four objects that fill much of the frame.
    #[arg(long, env = "ZSG_SYNTH_CLOSEUPS", default_value_t = 0.0)]
    closeups: f32,
    /// Share of scenes that also get a query naming a category absent from them ("not found" is right).
    #[arg(long, env = "ZSG_SYNTH_ABSENT", default_value_t = 0.0)]
    absent: f32,
    /// Worker threads (default: all cores).
    #[arg(long, env = "ZSG_SYNTH_THREADS")]
    threads: Option<usize>,
    /// Print every word queries can use, one per line, and exit.
    #[arg(long)]
    print_vocab: bool,
    /// Clear --out first when it is not empty (without it, a non-empty --out is refused: new
    /// frames would mix with old ones whose records are gone).
    #[arg(long, env = "ZSG_SYNTH_FORCE")]
    force: bool,
}

/// Writes a line to stdout; a reader that has gone (`zsg ground ... | head`) is no error.
fn print_out(text: &str) -> anyhow::Result<()> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    match writeln!(out, "{text}").and_then(|()| out.flush()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(e.into()),
        _ => Ok(()),
    }
}

/// The form's field names in an input error, as the command line spells them.
fn for_cli(e: input::InputError) -> anyhow::Error {
    let mut msg = e.to_string();
    for (field, flag) in [
        ("the `query` field", "--query"),
        ("the `image` field", "--image"),
        ("the `depth` field", "--depth"),
        ("`query`", "--query"),
        ("`image`", "--image"),
        ("`depth_scale`", "--depth-scale"),
        ("`depth`", "--depth"),
        ("`top_k`", "--top-k"),
        ("`min_score`", "--min-score"),
        ("`min_confidence`", "--min-confidence"),
        ("`intrinsics`", "--intrinsics"),
        ("`camera_info`", "--camera-info"),
        ("`fx`", "--intrinsics"),
        ("(with curl, -F depth=@depth.png)", "(--depth depth.png)"),
    ] {
        msg = msg.replace(field, flag);
    }
    anyhow::anyhow!(msg)
}

fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s.split_once(['x', 'X']).ok_or("expected WIDTHxHEIGHT, e.g. 640x480")?;
    let p = |v: &str| v.trim().parse::<u32>().map_err(|e| format!("{v:?}: {e}"));
    let (w, h) = (p(w)?, p(h)?);
    if !(32..=4096).contains(&w) || !(32..=4096).contains(&h) {
        return Err("width and height must be within 32..=4096".into());
    }
    Ok((w, h))
}

fn synth_cmd(a: SynthArgs) -> anyhow::Result<()> {
    if a.print_vocab {
        return print_out(&synth::expressions::vocabulary().join("\n"));
    }
    anyhow::ensure!((0.0..=1.0).contains(&a.disambiguation), "--disambiguation must be within 0..=1");
    anyhow::ensure!((1..=10).contains(&a.queries), "--queries must be within 1..=10");
    anyhow::ensure!((0.0..=1.0).contains(&a.closeups), "--closeups must be within 0..=1");
    anyhow::ensure!((0.0..=1.0).contains(&a.absent), "--absent must be within 0..=1");
    if let Some(t) = a.threads {
        rayon::ThreadPoolBuilder::new().num_threads(t).build_global()?;
    }
    let out = a.out.expect("clap requires --out");
    if std::fs::read_dir(&out).is_ok_and(|mut d| d.next().is_some()) {
        anyhow::ensure!(a.force, "{} is not empty: its frames would mix with the new ones; choose an empty directory, or pass --force to clear it first", out.display());
        std::fs::remove_dir_all(&out)?;
    }
    let cfg = SynthConfig {
        scenes: a.scenes,
        seed: a.seed,
        styles: a.styles,
        width: a.size.0,
        height: a.size.1,
        disambiguation: a.disambiguation,
        queries_per_scene: a.queries,
        split: a.split,
        synonym_twins: a.synonym_twins,
        noise: !a.no_noise,
        closeups: a.closeups,
        absent: a.absent,
    };
    let start = std::time::Instant::now();
    let done = std::sync::atomic::AtomicUsize::new(0);
    let n = progress::while_counting(&done, cfg.scenes, "scenes", || synth::write_dataset_counted(&cfg, &out, &done))?;
    let secs = start.elapsed().as_secs_f64();
    eprintln!("wrote {} scenes, {n} samples to {} in {secs:.1} s ({:.1} scenes/s)", cfg.scenes, out.display(), cfg.scenes as f64 / secs);
    Ok(())
}

/// `--intrinsics 525,525,319.5,239.5` (spaces after the commas allowed).
fn parse_intrinsics(s: &str) -> Result<Intrinsics, String> {
    let v: Vec<f32> = s.split(',').map(|x| x.trim().parse::<f32>().map_err(|_| format!("{x:?} is not a number"))).collect::<Result<_, _>>()?;
    match v[..] {
        [fx, fy, cx, cy] => Ok(Intrinsics { fx, fy, cx, cy }),
        _ => Err(format!("give four numbers fx,fy,cx,cy (got {}), e.g. --intrinsics 525,525,319.5,239.5", v.len())),
    }
}

fn read(path: &std::path::Path) -> anyhow::Result<Vec<u8>> {
    std::fs::read(path).map_err(|e| anyhow::anyhow!("cannot read {}: {e}", path.display()))
}

/// Runs `f` with the same core as the server on a batcher of one, answering with the same version name.
fn with_grounder<T>(m: &ModelArgs, f: impl AsyncFnOnce(&Grounder) -> T) -> anyhow::Result<T> {
    let bundle = Bundle::load(&m.model, &m.ort_lib, m.lone_threads()).map_err(|e| anyhow::anyhow!(zsg_serve::server::missing_model_help(&e, &m.model)))?;
    let version = zsg_serve::models::version(&bundle.dir, &bundle.manifest)?;
    let runtime = tokio::runtime::Builder::new_current_thread().enable_time().build()?;
    Ok(runtime.block_on(async {
        let metrics = Arc::new(Metrics::new());
        let batcher = Batcher::spawn(bundle.model, BatchConfig { max_batch: 1, max_wait_us: 0, max_queue: 1 }, metrics.clone());
        let model = LoadedModel { name: version, preprocessor: bundle.preprocessor, decoder: bundle.decoder, batcher, composer: bundle.composer };
        let grounder = Grounder::new(ModelHandle::new(model), metrics, Duration::from_secs(3600), 1, MemoryBudget::new(u64::MAX, "none")).with_frames(m.frames);
        f(&grounder).await
    }))
}

fn eval_cmd(a: EvalArgs) -> anyhow::Result<()> {
    let mut samples: Vec<zsg_serve::dataset::Sample> = zsg_serve::dataset::read_jsonl(&a.data.join("samples.jsonl")).map_err(|e| anyhow::anyhow!("{e}"))?;
    if !a.ids.is_empty() {
        let missing: Vec<&String> = a.ids.iter().filter(|id| !samples.iter().any(|s| &s.id == *id)).collect();
        anyhow::ensure!(missing.is_empty(), "--ids names samples {missing:?} that {} lacks", a.data.display());
        samples.retain(|s| a.ids.contains(&s.id));
    }
    let teaching = match &a.teach {
        Some(dir) => {
            let mut taught: Vec<zsg_serve::dataset::Sample> = zsg_serve::dataset::read_jsonl(&dir.join("samples.jsonl")).map_err(|e| anyhow::anyhow!("{e}"))?;
            if !a.teach_ids.is_empty() {
                let missing: Vec<&String> = a.teach_ids.iter().filter(|id| !taught.iter().any(|s| &s.id == *id)).collect();
                anyhow::ensure!(missing.is_empty(), "--teach-ids names samples {missing:?} that {} lacks", dir.display());
                taught.retain(|s| a.teach_ids.contains(&s.id));
            }
            Some(evaluate::Teaching { dir: dir.clone(), samples: taught, leave_image_out: a.leave_image_out })
        }
        None => None,
    };
    let rows = with_grounder(&a.model, async |g| evaluate::run(g, &a.data, &samples, teaching.as_ref()).await)??;
    if let Some(out) = &a.out {
        let lines: Vec<String> = rows.iter().map(serde_json::to_string).collect::<Result<_, _>>()?;
        std::fs::write(out, lines.join("\n") + "\n").map_err(|e| anyhow::anyhow!("cannot write {}: {e}", out.display()))?;
    }
    let mut routes: Vec<&str> = rows.iter().map(|r| r.route).collect();
    routes.sort();
    routes.dedup();
    println!("{}: {}", a.data.display(), Summary::of(&rows).line());
    for route in routes {
        println!("  {route}: {}", Summary::of(rows.iter().filter(|r| r.route == route)).line());
    }
    Ok(())
}

fn ground_cmd(a: GroundArgs) -> anyhow::Result<()> {
    let start = Instant::now();
    let limits = Limits::default();
    check::query(&a.query, &limits).map_err(for_cli)?;
    let options = Options {
        top_k: check::top_k(a.top_k, &limits).map_err(for_cli)?,
        min_score: check::unit_interval("min_score", a.min_score).map_err(for_cli)?,
        min_confidence: a.min_confidence.map(|v| check::unit_interval("min_confidence", v)).transpose().map_err(for_cli)?,
        clahe: a.clahe,
        frames: None,
        mask: false,
    };
    let depth_scale = a.depth_scale.map(check::depth_scale).transpose().map_err(for_cli)?;
    let intrinsics = match (&a.intrinsics, &a.camera_info) {
        (Some(k), _) => Some(input::depth::check(*k, "intrinsics").map_err(for_cli)?.into()),
        (None, Some(path)) => {
            let text = std::fs::read_to_string(path).map_err(|e| anyhow::anyhow!("cannot read --camera-info {}: {e}", path.display()))?;
            Some(input::depth::from_camera_info(&text).map_err(for_cli)?)
        }
        (None, None) => None,
    };
    anyhow::ensure!(a.depth.is_some() || (a.ply.is_none() && depth_scale.is_none() && intrinsics.is_none()), "--ply, --depth-scale, --intrinsics and --camera-info need --depth");
    let (image, depth) = (read(&a.image)?, a.depth.as_deref().map(read).transpose()?);
    let decoding = Instant::now();
    let (frame, depth) = input::frames(&image, depth.as_deref(), depth_scale, intrinsics, &limits).map_err(for_cli)?;
    let decode_ms = decoding.elapsed().as_secs_f64() * 1e3;
    let mut warnings: Vec<String> = input::image::colour_warning(&image).into_iter().collect();
    warnings.extend(input::decoded_warnings(&frame, depth.is_some() && intrinsics.is_none()));
    let mut grounding = with_grounder(&a.model, async |g| g.ground(Request { frame, depth, query: a.query, options, start }).await)??;
    grounding.timing.decode = decode_ms;
    if let Some(path) = &a.ply {
        match grounding.clouds.as_ref().and_then(|c| c.first()) {
            Some(Ok(cloud)) => std::fs::write(path, ply::write(cloud, ply::PlyFormat::Binary))?,
            Some(Err(why)) => anyhow::bail!("no point cloud for the best box: {why}"),
            None => anyhow::bail!("no box found, so no point cloud"),
        }
    }
    let response = GroundResponse::from_grounding(&grounding).with_warnings(warnings);
    print_out(&if a.pretty { serde_json::to_string_pretty(&response)? } else { serde_json::to_string(&response)? })?;
    Ok(())
}

fn finetune_cmd(a: FinetuneArgs) -> anyhow::Result<()> {
    use zsg_serve::remote::{self, JobOptions, Outcome, Remote};
    anyhow::ensure!(a.poll_s.is_finite() && a.poll_s > 0.0, "--poll-s must be a positive number of seconds");
    let remote = Remote::new(&a.server, a.admin_key)?;
    let opts = JobOptions { steps: a.steps, holdout_every: a.holdout_every, replay_scenes: a.replay_scenes, holdout: a.holdout };
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    match runtime.block_on(remote::finetune(&remote, &opts, a.detach, Duration::from_secs_f64(a.poll_s)))? {
        Outcome::Started | Outcome::Deployed => Ok(()),
        Outcome::Rejected => std::process::exit(3),
        Outcome::Stopped => std::process::exit(1),
    }
}

fn tokenize_cmd(dir: PathBuf, texts: Vec<String>) -> anyhow::Result<()> {
    let (_, pre) = Bundle::preprocessor(&dir)?;
    for text in texts {
        let tokens = zsg_serve::preprocess::words::tokenize(&text);
        let indices: Vec<Option<usize>> = tokens.iter().map(|t| pre.words.lookup(t)).collect();
        print_out(&serde_json::json!({ "text": text, "tokens": tokens, "indices": indices }).to_string())?;
    }
    Ok(())
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt().with_env_filter(tracing_subscriber::EnvFilter::try_from_env("ZSG_LOG").unwrap_or_else(|_| "warn".into())).with_writer(std::io::stderr).init();
    match Cli::parse().command {
        Command::Serve(a) => {
            zsg_serve::allocator::tune_and_reexec();
            tokio::runtime::Runtime::new()?.block_on(zsg_serve::server::run(*a))
        }
        Command::Ground(a) => ground_cmd(a),
        Command::Eval(a) => eval_cmd(a),
        Command::Synth(a) => synth_cmd(a),
        Command::Finetune(a) => finetune_cmd(a),
        Command::Probe { url, port, timeout_s } => {
            anyhow::ensure!(timeout_s.is_finite() && timeout_s > 0.0, "--timeout-s must be a positive number of seconds");
            let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
            let url = url.unwrap_or_else(|| format!("http://127.0.0.1:{port}/healthz"));
            runtime.block_on(zsg_serve::remote::probe(&url, Duration::from_secs_f64(timeout_s)))
        }
        Command::Openapi => {
            print_out(zsg_serve::api::openapi::json().trim_end())?;
            Ok(())
        }
        Command::Tokenize { model, texts } => tokenize_cmd(model, texts),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn intrinsics_parse_as_the_help_says() {
        assert_eq!(parse_intrinsics("525,526,319.5,239.5").unwrap(), Intrinsics { fx: 525.0, fy: 526.0, cx: 319.5, cy: 239.5 });
        assert_eq!(parse_intrinsics("525, 526, 319.5, 239.5").unwrap().fy, 526.0);
        assert!(parse_intrinsics("525,526,319.5").unwrap_err().contains("four numbers"));
        assert!(parse_intrinsics("525,x,319.5,239.5").unwrap_err().contains("\"x\""));
        let cli = Cli::try_parse_from(["zsg", "ground", "--image", "a.png", "--query", "q", "--intrinsics", "570.3,570.3,320,240"]).unwrap();
        assert!(matches!(cli.command, Command::Ground(GroundArgs { intrinsics: Some(Intrinsics { cx: 320.0, .. }), .. })));
    }

    #[test]
    fn style_names_are_accepted_as_the_records_spell_them_too() {
        for name in ["meeting-room", "meeting_room"] {
            let cli = Cli::try_parse_from(["zsg", "synth", "--out", "x", "--styles", name]).unwrap();
            assert!(matches!(cli.command, Command::Synth(SynthArgs { ref styles, .. }) if styles == &[Style::MeetingRoom]), "{name}");
        }
    }
}
