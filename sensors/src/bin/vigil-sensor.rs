//! `vigil-sensor`: publishes RGB-D frames from a source on the `frames` service.
//!
//! Thin by design: parse arguments, set up logging, call [`sensors::driver::run`], print the
//! one-line JSON summary on stdout (the only thing ever written there; logs go to stderr).

use std::io::IsTerminal;
use std::time::Duration;

use anyhow::Context;
use clap::Parser;
use sensors::driver::{self, DriverConfig, SourceSpec};
use tracing_subscriber::EnvFilter;

/// Publish RGB-D frames over iceoryx2 shared memory.
#[derive(Debug, Parser)]
#[command(name = "vigil-sensor", version, about)]
struct Args {
    /// Frame source: `simple` (synthetic room).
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

fn parse_seconds(s: &str) -> Result<Duration, String> {
    let v: f64 = s.parse().map_err(|e| format!("{s:?} is not a number of seconds: {e}"))?;
    Duration::try_from_secs_f64(v).map_err(|e| format!("{s:?} is not a valid duration: {e}"))
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    tracing_subscriber::fmt()
        .with_env_filter(EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info")))
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .init();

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
    println!("{}", summary.to_json());
    Ok(())
}
