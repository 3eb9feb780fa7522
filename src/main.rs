//! The `zsg` command line: `serve` (the HTTP server), `ground` (one image, one phrase, no
//! server), `synth` (generate datasets), `openapi` (print the API spec).

use std::path::PathBuf;
use std::time::Instant;

use clap::{Parser, Subcommand};
use zsg_serve::api::ground::{box_out, round};
use zsg_serve::api::schema::{GroundResponse, ImageSize, Timing};
use zsg_serve::config::{ModelArgs, ServeArgs};
use zsg_serve::input::{self, Limits};
use zsg_serve::model::{self, session::BatchInputs, Bundle};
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
    Serve(ServeArgs),
    /// Ground one phrase in one image file and print the same JSON as POST /ground.
    Ground(GroundArgs),
    /// Render a synthetic RGB-D tabletop dataset with referring expressions.
    Synth(SynthArgs),
    /// Print the OpenAPI document.
    Openapi,
    /// Print how a bundle tokenises and looks up phrases (JSON lines), for parity checks.
    #[command(hide = true)]
    Tokenize {
        /// Bundle directory.
        #[arg(long, env = "ZSG_MODEL", default_value = zsg_serve::config::DEFAULT_MODEL)]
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
    /// Number of distinct boxes.
    #[arg(long, default_value = "1")]
    top_k: String,
    /// Minimum score.
    #[arg(long, default_value = "0")]
    min_score: String,
    /// Minimum calibrated confidence (0..=1; default: the model's threshold, under which nothing is found).
    #[arg(long)]
    min_confidence: Option<String>,
    /// Force CLAHE on or off (default: the model's setting).
    #[arg(long)]
    clahe: Option<String>,
    /// Registered depth: 16-bit PNG (millimetres) or 32-bit float TIFF (metres).
    #[arg(long)]
    depth: Option<PathBuf>,
    /// Depth units per metre (default 1000 for PNG, 1 for TIFF).
    #[arg(long)]
    depth_scale: Option<String>,
    /// Depth-frame intrinsics as fx,fy,cx,cy (default: 570.3 scaled from 640×480).
    #[arg(long, value_delimiter = ',', num_args = 4)]
    intrinsics: Option<Vec<String>>,
    /// Write the best box's point cloud here as binary PLY (needs --depth).
    #[arg(long)]
    ply: Option<PathBuf>,
    /// Model and runtime.
    #[command(flatten)]
    model: ModelArgs,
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
        for w in synth::expressions::vocabulary() {
            println!("{w}");
        }
        return Ok(());
    }
    anyhow::ensure!((0.0..=1.0).contains(&a.disambiguation), "--disambiguation must be within 0..=1");
    anyhow::ensure!((1..=10).contains(&a.queries), "--queries must be within 1..=10");
    anyhow::ensure!((0.0..=1.0).contains(&a.closeups), "--closeups must be within 0..=1");
    anyhow::ensure!((0.0..=1.0).contains(&a.absent), "--absent must be within 0..=1");
    if let Some(t) = a.threads {
        rayon::ThreadPoolBuilder::new().num_threads(t).build_global()?;
    }
    let out = a.out.expect("clap requires --out");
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

fn ground_cmd(a: GroundArgs) -> anyhow::Result<()> {
    let start = Instant::now();
    let limits = Limits::default();
    let mut bundle = Bundle::load(&a.model.model, &a.model.ort_lib, a.model.threads()).map_err(|e| anyhow::anyhow!(zsg_serve::server::missing_model_help(&e, &a.model.model)))?;
    let bytes = std::fs::read(&a.image).map_err(|e| anyhow::anyhow!("cannot read {}: {e}", a.image.display()))?;
    input::form::validate_query(&a.query, &limits)?;
    let (top_k, min_score, clahe) = input::form::options(Some(&a.top_k), Some(&a.min_score), a.clahe.as_deref(), &limits)?;
    let frame = input::image::decode_rgb(&bytes, limits.image_pixels)?;
    let k = a.intrinsics.as_ref().map(|v| [Some(v[0].as_str()), Some(v[1].as_str()), Some(v[2].as_str()), Some(v[3].as_str())]).unwrap_or([None; 4]);
    let (depth_scale, given) = input::form::depth_options(a.depth.is_some(), a.depth_scale.as_deref(), k, None)?;
    anyhow::ensure!(a.ply.is_none() || a.depth.is_some(), "--ply needs --depth");
    let depth = match &a.depth {
        Some(p) => {
            let d = input::depth::decode(&std::fs::read(p).map_err(|e| anyhow::anyhow!("cannot read {}: {e}", p.display()))?, depth_scale, limits.image_pixels)?;
            let k = input::depth::resolve(&d, frame.width, frame.height, given)?;
            Some((d, k))
        }
        None => None,
    };
    let prepared = bundle.preprocessor.prepare(&frame.pixels, frame.width as usize, frame.height as usize, &a.query, clahe)?;
    let t = Instant::now();
    let out = bundle.model.run(&BatchInputs { images: vec![&prepared.image], queries: vec![&prepared.query.vectors] })?;
    let inference = t.elapsed().as_secs_f64() * 1e3;
    let boxes = bundle.decoder.boxes(&out[0], top_k, min_score, frame.width, frame.height);
    let answer = bundle.decoder.threshold(boxes, input::form::min_confidence(a.min_confidence.as_deref())?)?;
    let boxes = answer.boxes;
    let clouds = depth.map(|(d, k)| zsg_serve::geometry::clouds(&d, &k, &frame.pixels, frame.width, frame.height, boxes.iter().map(|b| b.parts())));
    if let Some(path) = &a.ply {
        match clouds.as_ref().and_then(|c| c.first()) {
            Some(Ok(cloud)) => std::fs::write(path, zsg_serve::geometry::ply::write(cloud, zsg_serve::geometry::ply::PlyFormat::Binary))?,
            Some(Err(why)) => anyhow::bail!("no point cloud for the best box: {why}"),
            None => anyhow::bail!("no box found, so no point cloud"),
        }
    }
    let resp = GroundResponse {
        query: a.query,
        tokens: prepared.query.tokens,
        unknown_words: prepared.query.unknown,
        image: ImageSize { width: frame.width, height: frame.height },
        boxes: boxes.iter().enumerate().map(|(i, b)| box_out(b, clouds.as_ref().map(|c| &c[i]))).collect(),
        found: answer.found,
        best_confidence: answer.best_confidence,
        model: bundle.manifest.name.clone(),
        batch_size: 1,
        timing_ms: Timing { preprocess: round(prepared.millis), queue: 0.0, inference: round(inference), total: round(start.elapsed().as_secs_f64() * 1e3) },
    };
    println!("{}", serde_json::to_string_pretty(&resp)?);
    Ok(())
}

fn tokenize_cmd(dir: PathBuf, texts: Vec<String>) -> anyhow::Result<()> {
    let manifest = model::read_manifest(&dir)?;
    let pre = model::preprocessor(&dir, &manifest)?;
    for text in texts {
        let tokens = zsg_serve::preprocess::words::tokenize(&text);
        let indices: Vec<Option<usize>> = tokens.iter().map(|t| pre.words.lookup(t)).collect();
        println!("{}", serde_json::json!({ "text": text, "tokens": tokens, "indices": indices }));
    }
    Ok(())
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt().with_env_filter(tracing_subscriber::EnvFilter::try_from_env("ZSG_LOG").unwrap_or_else(|_| "warn".into())).with_writer(std::io::stderr).init();
    match Cli::parse().command {
        Command::Serve(a) => tokio::runtime::Runtime::new()?.block_on(zsg_serve::server::run(a)),
        Command::Ground(a) => ground_cmd(a),
        Command::Synth(a) => synth_cmd(a),
        Command::Openapi => {
            print!("{}", zsg_serve::api::openapi::json());
            Ok(())
        }
        Command::Tokenize { model, texts } => tokenize_cmd(model, texts),
    }
}
