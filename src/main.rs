//! The `zsg` command line: `synth` (generate datasets).

use std::path::PathBuf;

use clap::{Parser, Subcommand};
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
    /// Render a synthetic RGB-D tabletop dataset with referring expressions.
    Synth(SynthArgs),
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
    };
    let start = std::time::Instant::now();
    let n = synth::write_dataset(&cfg, &out)?;
    let secs = start.elapsed().as_secs_f64();
    eprintln!("wrote {} scenes, {n} samples to {} in {secs:.1} s ({:.1} scenes/s)", cfg.scenes, out.display(), cfg.scenes as f64 / secs);
    Ok(())
}

fn main() -> anyhow::Result<()> {
    match Cli::parse().command {
        Command::Synth(a) => synth_cmd(a),
    }
}
