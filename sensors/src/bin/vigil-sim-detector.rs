//! `vigil-sim-detector`: the simulated open-vocabulary detector for the synthetic world.
//!
//! Thin by design: parse arguments, load the optional TOML file, apply command-line
//! overrides, set up logging, call [`sensors::detector::process::run`], print the one-line
//! JSON summary on stdout (the only thing ever written there; logs go to stderr).

use std::io::IsTerminal;
use std::path::PathBuf;

use anyhow::Context;
use clap::Parser;
use sensors::detector::ProcessConfig;
use sensors::detector::process;
use tracing_subscriber::EnvFilter;

/// Answer keyframe notices with OVOD-like likelihood masks computed from the simulation's
/// ground truth (`<prefix>/sim/truth`), over iceoryx2 shared memory.
#[derive(Debug, Parser)]
#[command(name = "vigil-sim-detector", version, about)]
struct Args {
    /// TOML configuration file (every key optional; see sensors/src/detector/default.toml).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Print the built-in default configuration (documented TOML) and exit.
    #[arg(long)]
    print_default_config: bool,
    /// Service name prefix (overrides `service_prefix`).
    #[arg(long)]
    prefix: Option<String>,
    /// Seed of the detector's random choices (overrides `masks.seed`).
    #[arg(long)]
    seed: Option<u64>,
    /// Mask downscale factor, 1 = full resolution (overrides `masks.downscale`).
    #[arg(long)]
    downscale: Option<u32>,
    /// Largest bleed of a detection, frame pixels (overrides `masks.bleed_px`).
    #[arg(long)]
    bleed_px: Option<u32>,
    /// Largest edge error of a detection's mask, frame pixels: grown or shrunk by 0..=N per
    /// frame (overrides `masks.mask_edge_px`).
    #[arg(long)]
    mask_edge_px: Option<u32>,
    /// Probability that an edge error shrinks rather than grows (overrides
    /// `masks.mask_edge_shrink_prob`).
    #[arg(long)]
    mask_edge_shrink_prob: Option<f64>,
    /// Probability that a detection spills onto an adjacent object (overrides
    /// `masks.merge_prob`).
    #[arg(long)]
    merge_prob: Option<f64>,
    /// Masks made at 1/N of the mask resolution and upsampled (overrides
    /// `masks.segment_downscale`).
    #[arg(long)]
    segment_downscale: Option<u32>,
    /// Mean number of noise blobs per mask (overrides `masks.noise_blobs`).
    #[arg(long)]
    noise_blobs: Option<f64>,
    /// Probability that a matching poster fires per frame (overrides `masks.poster_rate`).
    #[arg(long)]
    poster_rate: Option<f64>,
    /// Probability that a static look-alike fires per frame (overrides `masks.lookalike_rate`).
    #[arg(long)]
    lookalike_rate: Option<f64>,
    /// Truths kept to answer notices (overrides `truth_ring_frames`).
    #[arg(long)]
    truth_ring_frames: Option<usize>,
    /// Milliseconds a notice waits for its truth (overrides `keyframe_wait_ms`).
    #[arg(long)]
    keyframe_wait_ms: Option<u64>,
    /// Seconds between INFO status lines, 0 = none (overrides `status_interval_s`).
    #[arg(long)]
    log_every: Option<f64>,
}

fn load(args: &Args) -> anyhow::Result<ProcessConfig> {
    let mut cfg = match &args.config {
        Some(path) => {
            let text =
                std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
            ProcessConfig::from_toml_str(&text).with_context(|| format!("in {}", path.display()))?
        }
        None => ProcessConfig::default(),
    };
    if let Some(v) = &args.prefix {
        cfg.service_prefix.clone_from(v);
    }
    let m = &mut cfg.masks;
    m.seed = args.seed.unwrap_or(m.seed);
    m.downscale = args.downscale.unwrap_or(m.downscale);
    m.bleed_px = args.bleed_px.unwrap_or(m.bleed_px);
    m.noise_blobs = args.noise_blobs.unwrap_or(m.noise_blobs);
    m.mask_edge_px = args.mask_edge_px.unwrap_or(m.mask_edge_px);
    m.mask_edge_shrink_prob = args.mask_edge_shrink_prob.unwrap_or(m.mask_edge_shrink_prob);
    m.merge_prob = args.merge_prob.unwrap_or(m.merge_prob);
    m.segment_downscale = args.segment_downscale.unwrap_or(m.segment_downscale);
    m.poster_rate = args.poster_rate.unwrap_or(m.poster_rate);
    m.lookalike_rate = args.lookalike_rate.unwrap_or(m.lookalike_rate);
    cfg.truth_ring_frames = args.truth_ring_frames.unwrap_or(cfg.truth_ring_frames);
    cfg.keyframe_wait_ms = args.keyframe_wait_ms.unwrap_or(cfg.keyframe_wait_ms);
    cfg.status_interval_s = args.log_every.unwrap_or(cfg.status_interval_s);
    cfg.validate().context("invalid configuration")?;
    Ok(cfg)
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    if args.print_default_config {
        print!("{}", sensors::detector::config::DEFAULT_TOML);
        return Ok(());
    }
    tracing_subscriber::fmt()
        .with_env_filter(EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info")))
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .init();
    let cfg = load(&args)?;
    let summary = process::run(cfg).context("vigil-sim-detector failed")?;
    println!("{}", summary.to_json());
    Ok(())
}
