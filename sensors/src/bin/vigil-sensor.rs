//! `vigil-sensor`: publishes RGB-D frames from a source on the `frames` service, or, with
//! `export-tum`, writes a source's frames as a TUM RGB-D sequence directory.
//!
//! Thin by design: parse arguments, set up logging, call [`sensors::driver::run`] or
//! [`sensors::tum::export`], print the one-line JSON summary on stdout (the only thing ever
//! written there; logs go to stderr). Publishing is the default: `vigil-sensor --source ...
//! --fps ...` without a subcommand behaves as it always has.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use clap::{Args, Parser, Subcommand};
use sensors::driver::{self, DriverConfig, SourceSpec};
use tracing_subscriber::EnvFilter;

/// Publish RGB-D frames over iceoryx2 shared memory (the default), or export them.
#[derive(Debug, Parser)]
#[command(name = "vigil-sensor", version, about, args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    run: RunArgs,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Publish frames (what `vigil-sensor` does without a subcommand).
    Run(RunArgs),
    /// Write frames of a source as a TUM RGB-D sequence directory (rgb/, depth/, rgb.txt,
    /// depth.txt, groundtruth.txt, camera.txt).
    ExportTum(ExportArgs),
}

#[derive(Debug, Args)]
struct RunArgs {
    /// Frame source: `simple` (synthetic room) or `tum:DIR` (a TUM RGB-D sequence).
    #[arg(long, default_value = "simple")]
    source: SourceSpec,
    /// Frames per second; 0 = as fast as possible.
    #[arg(long, default_value_t = 30.0)]
    fps: f64,
    /// Frames to publish; 0 = endless.
    #[arg(long, default_value_t = 0)]
    frames: u64,
    /// Image width of synthetic sources, pixels.
    #[arg(long, default_value_t = 640)]
    width: u32,
    /// Image height of synthetic sources, pixels.
    #[arg(long, default_value_t = 480)]
    height: u32,
    /// Service name prefix.
    #[arg(long, default_value = "vigil/default")]
    prefix: String,
    /// Seed of synthetic sources.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Run id stamped on every frame (0 = unknown).
    #[arg(long, default_value_t = 0)]
    run_id: u64,
    /// Seconds to wait for a first subscriber before publishing; 0 = do not wait.
    #[arg(long, default_value = "0", value_parser = parse_seconds)]
    wait_for_subscriber: Duration,
    /// Seconds between INFO status lines; 0 = none.
    #[arg(long, default_value = "5", value_parser = parse_seconds)]
    log_every: Duration,
}

#[derive(Debug, Args)]
struct ExportArgs {
    /// Frame source: `simple` (synthetic room) or `tum:DIR` (a TUM RGB-D sequence).
    #[arg(long)]
    source: SourceSpec,
    /// Frames to write (fewer if the source ends first).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    frames: u64,
    /// Output directory (created if needed; existing files are overwritten).
    #[arg(long)]
    out: PathBuf,
    /// Image width of synthetic sources, pixels.
    #[arg(long, default_value_t = 640)]
    width: u32,
    /// Image height of synthetic sources, pixels.
    #[arg(long, default_value_t = 480)]
    height: u32,
    /// Seed of synthetic sources.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Nominal frame rate of synthetic sources' timestamps, frames per second.
    #[arg(long, default_value_t = 30.0)]
    fps: f64,
}

fn parse_seconds(s: &str) -> Result<Duration, String> {
    let v: f64 = s.parse().map_err(|e| format!("{s:?} is not a number of seconds: {e}"))?;
    Duration::try_from_secs_f64(v).map_err(|e| format!("{s:?} is not a valid duration: {e}"))
}

fn run(args: RunArgs) -> anyhow::Result<String> {
    let summary = driver::run(DriverConfig {
        source: args.source,
        fps: args.fps,
        frames: args.frames,
        width_px: args.width,
        height_px: args.height,
        prefix: args.prefix,
        seed: args.seed,
        run_id: args.run_id,
        wait_for_subscriber: args.wait_for_subscriber,
        log_every: args.log_every,
    })
    .context("vigil-sensor failed")?;
    Ok(summary.to_json())
}

fn export_tum(args: ExportArgs) -> anyhow::Result<String> {
    let mut source =
        driver::open_source(&args.source, args.width, args.height, args.seed, args.frames, args.fps)
            .with_context(|| format!("cannot open source {}", args.source))?;
    let summary = sensors::tum::export(source.as_mut(), &args.out, args.frames)
        .with_context(|| format!("exporting {} to {}", args.source, args.out.display()))?;
    Ok(summary.to_json())
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    tracing_subscriber::fmt()
        .with_env_filter(EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info")))
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .init();

    let summary = match cli.command {
        None => run(cli.run)?,
        Some(Command::Run(args)) => run(args)?,
        Some(Command::ExportTum(args)) => export_tum(args)?,
    };
    println!("{summary}");
    Ok(())
}
