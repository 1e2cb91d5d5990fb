//! `vigil-bench render`: how fast the synthetic world renders a frame (colour + depth + ids)
//! per environment, side by side with the simple source's ray-cast room in the same run.
//!
//! Frames are spread evenly over each baseline's patrol lap (views of walls, furniture,
//! clutter, the crowded poster walls), each rendered into its own buffers and timed with the
//! monotonic clock; the first `--warmup` renders are not timed. Expectation (what
//! `vigil-sensor` relies on to publish at 30 Hz): the median frame time of every environment
//! at 640 × 480 allows at least 30 frames per second.

use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;
use sensors::world::{Environment, World, WorldConfig};
use sensors::{SimpleConfig, SimpleSource};
use serde_json::{Map, Value, json};

use crate::host::Host;
use crate::stats::nearest_rank;

/// The frame rate every environment must reach.
const FPS_MIN: f64 = 30.0;

/// Arguments of `vigil-bench render`.
#[derive(Debug, Clone, Args)]
pub struct RenderArgs {
    /// Print exactly one JSON object on stdout instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Timed frames per environment.
    #[arg(long, default_value_t = 120, value_parser = clap::value_parser!(u32).range(1..))]
    pub frames: u32,
    /// Untimed frames rendered first (caches, page faults).
    #[arg(long, default_value_t = 5)]
    pub warmup: u32,
    /// Image width, pixels.
    #[arg(long, default_value_t = 640)]
    pub width: u32,
    /// Image height, pixels.
    #[arg(long, default_value_t = 480)]
    pub height: u32,
    /// Render threads per frame [default: the machine's parallelism, at most 4].
    #[arg(long)]
    pub threads: Option<usize>,
    /// World seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

/// Frame times of one series.
struct Series {
    ms_median: f64,
    ms_p90: f64,
    ms_min: f64,
    ms_max: f64,
}

impl Series {
    fn of(mut ns: Vec<u64>) -> Result<Self> {
        ns.sort_unstable();
        let ms = |v: Option<u64>| -> Result<f64> { Ok(v.context("no timed frames")? as f64 / 1e6) };
        Ok(Self {
            ms_median: ms(nearest_rank(&ns, 50.0))?,
            ms_p90: ms(nearest_rank(&ns, 90.0))?,
            ms_min: ms(ns.first().copied())?,
            ms_max: ms(ns.last().copied())?,
        })
    }

    fn fps(&self) -> f64 {
        if self.ms_median > 0.0 { 1000.0 / self.ms_median } else { f64::INFINITY }
    }
}

/// Times `render(i)` over `frames` frame indices spread over `lap` frames.
fn time_frames(
    lap: u64,
    frames: u32,
    warmup: u32,
    mut render: impl FnMut(u64) -> Result<()>,
) -> Result<Series> {
    let index = |k: u64| k * lap.max(1) / u64::from(frames);
    for k in 0..u64::from(warmup) {
        render(index(k % u64::from(frames)))?;
    }
    let mut ns = Vec::with_capacity(frames as usize);
    for k in 0..u64::from(frames) {
        let t0 = Instant::now();
        render(index(k))?;
        ns.push(u64::try_from(t0.elapsed().as_nanos()).unwrap_or(u64::MAX));
    }
    Series::of(ns)
}

/// Runs `vigil-bench render`.
pub fn run(args: &RenderArgs) -> Result<()> {
    let host = Host::detect();
    let res = format!("{}x{}", args.width, args.height);
    let mut envs = Map::new();
    let mut rows = Vec::new();
    let mut meets = true;
    let mut threads_used = 0;
    for env in Environment::ALL {
        let cfg = WorldConfig {
            env,
            width_px: args.width,
            height_px: args.height,
            seed: args.seed,
            ..WorldConfig::default()
        };
        let built = Instant::now();
        let mut world = World::new(&cfg).with_context(|| format!("building {env}"))?;
        let build_ms = built.elapsed().as_secs_f64() * 1e3;
        if let Some(t) = args.threads {
            world.set_threads(t);
        }
        threads_used = world.render_threads();
        let l = world.layout();
        let (mut color, mut depth, mut ids) =
            (vec![0u8; l.color_len()], vec![0u8; l.depth_len()], vec![0u16; cfg.pixels()]);
        let s = time_frames(world.lap_len(), args.frames, args.warmup, |i| {
            world.render(i, &mut color, &mut depth, &mut ids).map(|_| ()).context("rendering")
        })?;
        eprintln!(
            "render: {env:<12} {res}: median {:.2} ms ({:.1} fps), p90 {:.2} ms, {} objects",
            s.ms_median,
            s.fps(),
            s.ms_p90,
            world.objects().objects.len()
        );
        meets &= s.fps() >= FPS_MIN;
        envs.insert(
            env.name().into(),
            json!({
                format!("fps_{res}"): round(s.fps(), 1),
                "ms_median": round(s.ms_median, 3),
                "ms_p90": round(s.ms_p90, 3),
                "ms_min": round(s.ms_min, 3),
                "ms_max": round(s.ms_max, 3),
                "objects": world.objects().objects.len(),
                "lap_frames": world.lap_len(),
                "build_ms": round(build_ms, 1),
            }),
        );
        rows.push((env.name().to_owned(), s));
    }

    // Reference: the simple source's four-box room, same resolution, same number of frames.
    let simple_cfg = SimpleConfig { width_px: args.width, height_px: args.height, ..SimpleConfig::default() };
    let simple = SimpleSource::new(simple_cfg).context("building the simple source")?;
    let l = simple_cfg.layout();
    let (mut color, mut depth) = (vec![0u8; l.color_len()], vec![0u8; l.depth_len()]);
    let reference = time_frames(simple.trajectory_len(), args.frames, args.warmup, |i| {
        simple.render(i, &mut color, &mut depth).map(|_| ()).context("rendering the simple source")
    })?;

    let report = json!({
        "bench": "render",
        "host": host,
        "config": {
            "frames": args.frames,
            "warmup": args.warmup,
            "width_px": args.width,
            "height_px": args.height,
            "threads": threads_used,
            "seed": args.seed,
            "run": "baseline",
            "path": "robot",
            "output": "color RGB8 + depth u16 (noisy) + object ids u16",
            "frame_choice": "evenly spread over one patrol lap",
        },
        "envs": envs,
        "reference": {
            "simple": {
                format!("fps_{res}"): round(reference.fps(), 1),
                "ms_median": round(reference.ms_median, 3),
                "ms_p90": round(reference.ms_p90, 3),
                "output": "color + depth, one thread, four boxes",
            }
        },
        "expected": { "fps_min": FPS_MIN },
        "meets_expectations": meets,
    });
    if args.json {
        println!("{}", serde_json::to_string(&report).context("encoding the report")?);
    } else {
        println!("render benchmark, {res}, {} frames per environment, {threads_used} threads", args.frames);
        println!("{:<14} {:>10} {:>10} {:>10}", "environment", "fps", "median ms", "p90 ms");
        for (name, s) in &rows {
            println!("{name:<14} {:>10.1} {:>10.2} {:>10.2}", s.fps(), s.ms_median, s.ms_p90);
        }
        println!(
            "{:<14} {:>10.1} {:>10.2} {:>10.2}",
            "simple (ref)",
            reference.fps(),
            reference.ms_median,
            reference.ms_p90
        );
        println!("expected: every environment >= {FPS_MIN} fps -> {}", if meets { "met" } else { "NOT met" });
    }
    Ok(())
}

fn round(v: f64, digits: i32) -> Value {
    let k = 10f64.powi(digits);
    json!((v * k).round() / k)
}
