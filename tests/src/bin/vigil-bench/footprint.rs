//! `vigil-bench footprint`: what the agent costs the vehicle computer over a patrol — memory,
//! CPU and disk — measured on the real processes.
//!
//! Per environment, a fresh `vigil-agent` (default configuration, its own archive and run-log
//! folders), `vigil-sim-detector` answering four of the paper's queries, and `vigil-sensor`
//! publishing the synthetic world at `--fps` (640×480): a baseline lap, then a patrol lap
//! (`change1`, its default route), then the wait for the change filter's last verdict. A
//! sampler reads the agent's `/proc/<pid>/status` (VmRSS, VmHWM) and `/proc/<pid>/stat`
//! (utime + stime) every `--sample-ms`.
//!
//! Figures per environment (and the worst over them at the top level):
//! - `agent_peak_rss_mb`: the kernel's high-water mark (VmHWM) at the end, MB (10⁶ bytes);
//! - `agent_rss_mb_p50`: the median of the RSS samples;
//! - `agent_cpu_pct_one_core`: agent CPU time over the wall time while frames flow (both
//!   laps), percent of one core; `agent_cpu_pct_one_core_all` includes the verdict phase;
//! - `log_mb_per_min`, `archive_mb_per_min`: bytes the run-log and archive folders grew by,
//!   per minute of the laps' wall time;
//! - `frames_lost`: frames the sensors published that the agent did not take (its
//!   `frames_received`), plus the agent's own gap counter;
//! - `stop_to_last_verdict_s`: from the patrol's `StopRun` until no cluster is a candidate;
//! - `keyframe_notice_ms_p50` / `_max`, `detection_fused_ms_p50` / `_max`: the agent's own
//!   per-stage latency (status counters `latency_*`, its last 256 keyframes / detections at the
//!   end of the patrol lap): frame handled → keyframe notice, detection arrived → fused.
//!
//! `--minutes N` (a soak, office only): after the baseline, patrol laps repeat for N minutes;
//! adds `rss_slope_mb_per_10min` (least squares over the samples after a 10-minute warm-up, or
//! after the first half when the soak is shorter) and writes a PNG plot of RSS and CPU over
//! time to `--plot` (default `footprint.png`).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use agent::client::ControlClient;
use anyhow::{Context, Result, bail};
use clap::Args;
use ipc_types::{AgentStatus, ChangeState, ControlRequest, ControlResponse, RunKind};
use serde::Serialize;
use tests::{Proc, Scratch, sensor_summary, spawn_sensor, start_agent, unique_prefix, wait_for};

use crate::host::Host;

/// The paper's office queries (§5.1), asked in every environment: four queries, as the
/// footprint target is stated for.
const QUERIES: [&str; 4] = ["electronics", "general clutter", "small items", "trash"];

/// Arguments of `vigil-bench footprint`.
#[derive(Debug, Args)]
pub struct FootprintArgs {
    /// Print exactly one JSON object on stdout instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Environments, comma separated.
    #[arg(long, default_value = "home,presentation,office", value_delimiter = ',')]
    pub envs: Vec<String>,
    /// Sensor frame rate.
    #[arg(long, default_value_t = 30.0)]
    pub fps: f64,
    /// Frames per run (0 = one whole lap of the environment).
    #[arg(long, default_value_t = 0)]
    pub frames: u64,
    /// Soak: repeat patrol laps of the office for this many minutes (0 = one baseline and one
    /// patrol per environment).
    #[arg(long, default_value_t = 0.0)]
    pub minutes: f64,
    /// Sampling interval of the agent's /proc entries, milliseconds.
    #[arg(long, default_value_t = 1000)]
    pub sample_ms: u64,
    /// The soak's plot (PNG).
    #[arg(long, default_value = "footprint.png")]
    pub plot: PathBuf,
    /// An agent configuration file (`vigil-agent --config`); default: the built-in defaults.
    #[arg(long)]
    pub agent_config: Option<PathBuf>,
    /// Longest wait for the verdicts after a patrol, seconds.
    #[arg(long, default_value_t = 180)]
    pub verdict_timeout_s: u64,
}

/// One sample of the agent process.
#[derive(Debug, Clone, Copy, Serialize)]
struct Sample {
    t_s: f64,
    rss_mb: f64,
    cpu_s: f64,
    /// 0 = idle/start-up, 1 = frames flowing, 2 = waiting for verdicts.
    phase: u8,
}

/// Figures of one environment (or the soak).
#[derive(Debug, Clone, Serialize)]
struct EnvFigures {
    env: String,
    frames_published: u64,
    laps: u32,
    agent_peak_rss_mb: f64,
    agent_rss_mb_p50: f64,
    agent_cpu_pct_one_core: f64,
    agent_cpu_pct_one_core_all: f64,
    log_mb_per_min: f64,
    archive_mb_per_min: f64,
    log_mb: f64,
    archive_mb: f64,
    frames_lost: u64,
    stop_to_last_verdict_s: f64,
    keyframe_notice_ms_p50: f64,
    keyframe_notice_ms_max: f64,
    detection_fused_ms_p50: f64,
    detection_fused_ms_max: f64,
    clusters: usize,
    #[serde(skip_serializing_if = "Option::is_none")]
    rss_slope_mb_per_10min: Option<f64>,
    /// After each patrol's verdicts: the agent's RSS and, from its status, the live heap and the
    /// free memory its allocator still holds, MB. RSS that grows while the heap does not is the
    /// allocator's, not the agent's state.
    after_patrol_rss_heap_free_mb: Vec<[f64; 3]>,
    #[serde(skip)]
    samples: Vec<Sample>,
}

#[derive(Debug, Serialize)]
struct Report {
    benchmark: &'static str,
    host: Host,
    fps: f64,
    queries: usize,
    agent_peak_rss_mb: f64,
    agent_rss_mb_p50: f64,
    agent_cpu_pct_one_core: f64,
    log_mb_per_min: f64,
    archive_mb_per_min: f64,
    frames_lost: u64,
    stop_to_last_verdict_s: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    rss_slope_mb_per_10min: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    plot: Option<String>,
    envs: Vec<EnvFigures>,
}

/// Kernel clock ticks per second (utime/stime unit).
fn clock_ticks() -> f64 {
    // SAFETY: sysconf has no preconditions.
    let t = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    if t > 0 { t as f64 } else { 100.0 }
}

/// (VmRSS, VmHWM) of `pid`, bytes.
fn rss_bytes(pid: i32) -> Option<(u64, u64)> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let field = |name: &str| {
        s.lines()
            .find(|l| l.starts_with(name))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|v| v.parse::<u64>().ok())
            .map(|kb| kb * 1024)
    };
    Some((field("VmRSS:")?, field("VmHWM:")?))
}

/// utime + stime of `pid`, seconds.
fn cpu_seconds(pid: i32, ticks: f64) -> Option<f64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name may hold spaces: the fields start after the last ')'.
    let rest = &s[s.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    // Fields 14 and 15 of stat(5); `rest` starts at field 3.
    let ut: f64 = f.get(11)?.parse().ok()?;
    let st: f64 = f.get(12)?.parse().ok()?;
    Some((ut + st) / ticks)
}

/// Bytes of every file under `dir` (0 when missing).
fn dir_bytes(dir: &Path) -> u64 {
    let Ok(rd) = std::fs::read_dir(dir) else { return 0 };
    rd.flatten()
        .map(|e| match e.file_type() {
            Ok(t) if t.is_dir() => dir_bytes(&e.path()),
            Ok(_) => e.metadata().map_or(0, |m| m.len()),
            Err(_) => 0,
        })
        .sum()
}

/// Samples the agent until `stop` is set.
struct Sampler {
    samples: Arc<Mutex<Vec<Sample>>>,
    phase: Arc<AtomicU8>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
    peak: Arc<Mutex<u64>>,
}

impl Sampler {
    fn start(pid: i32, every: Duration) -> Self {
        let samples = Arc::new(Mutex::new(Vec::new()));
        let phase = Arc::new(AtomicU8::new(0));
        let stop = Arc::new(AtomicBool::new(false));
        let peak = Arc::new(Mutex::new(0));
        let (s, p, st, pk) = (samples.clone(), phase.clone(), stop.clone(), peak.clone());
        let thread = std::thread::spawn(move || {
            let ticks = clock_ticks();
            let t0 = Instant::now();
            while !st.load(Ordering::Relaxed) {
                if let (Some((rss, hwm)), Some(cpu)) = (rss_bytes(pid), cpu_seconds(pid, ticks)) {
                    *pk.lock().unwrap_or_else(|e| e.into_inner()) = hwm;
                    s.lock().unwrap_or_else(|e| e.into_inner()).push(Sample {
                        t_s: t0.elapsed().as_secs_f64(),
                        rss_mb: rss as f64 / 1e6,
                        cpu_s: cpu,
                        phase: p.load(Ordering::Relaxed),
                    });
                }
                std::thread::sleep(every);
            }
        });
        Self { samples, phase, stop, thread: Some(thread), peak }
    }

    fn set_phase(&self, p: u8) {
        self.phase.store(p, Ordering::Relaxed);
    }

    fn finish(mut self) -> (Vec<Sample>, u64) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        let s = std::mem::take(&mut *self.samples.lock().unwrap_or_else(|e| e.into_inner()));
        let peak = *self.peak.lock().unwrap_or_else(|e| e.into_inner());
        (s, peak)
    }
}

fn ok(client: &ControlClient, r: ControlRequest) -> Result<()> {
    match client.command(&r, Duration::from_secs(10))? {
        ControlResponse::Ok { .. } => Ok(()),
        other => bail!("{r:?} answered {other:?}"),
    }
}

fn status(client: &ControlClient) -> Result<AgentStatus> {
    client.status(Duration::from_secs(5)).context("agent status")
}

/// Publishes one run of `env`/`run` to the end; returns the frames published.
fn lap(prefix: &str, env: &str, run: &str, args: &FootprintArgs) -> Result<u64> {
    let source = format!("world:{env}:{run}");
    let fps = args.fps.to_string();
    let mut sensor = spawn_sensor(prefix, &source, args.frames, &fps, &[]);
    let exit = sensor.wait_exit(Duration::from_secs(3600)).context("the sensor did not finish")?;
    if !exit.success() {
        bail!("vigil-sensor {source} failed: {exit}");
    }
    sensor_summary(&sensor.stdout())["frames_published"].as_u64().context("the sensor's summary")
}

/// Runs one environment (or the soak when `soak_s` > 0) and measures it.
fn measure(env: &str, args: &FootprintArgs, soak_s: f64) -> Result<EnvFigures> {
    let scratch = Scratch::new("footprint");
    let (data, logs) = (scratch.join("data"), scratch.join("logs"));
    let prefix = unique_prefix("footprint");
    let (data_s, logs_s) = (data.display().to_string(), logs.display().to_string());
    let mut extra = vec!["--data-dir", data_s.as_str(), "--record-dir", logs_s.as_str()];
    let config = args.agent_config.as_ref().map(|p| p.display().to_string());
    if let Some(c) = &config {
        extra.extend(["--config", c.as_str()]);
    }
    let (agent, client) = start_agent(&prefix, &extra);
    let sampler = Sampler::start(agent.pid(), Duration::from_millis(args.sample_ms.max(50)));
    let _detector = Proc::spawn("vigil-sim-detector", &["--prefix", &prefix]);
    ok(&client, ControlRequest::SetQueries { texts: QUERIES.map(String::from).to_vec() })?;

    let mut published = 0;
    let mut laps = 0;
    let mut flowing_s = 0.0;
    let mut stop_to_verdict = 0.0_f64;
    let mut latency = [0.0_f64; 4];
    let mut after_patrol = Vec::new();
    let soak_start = Instant::now();
    let mut runs = vec![(RunKind::Baseline, "baseline")];
    runs.push((RunKind::Patrol, "change1"));
    let mut i = 0;
    while i < runs.len() {
        let (kind, run) = runs[i];
        i += 1;
        ok(
            &client,
            ControlRequest::StartRun { kind, site: env.into(), baseline: None, unregistered: false },
        )?;
        sampler.set_phase(1);
        let t = Instant::now();
        published += lap(&prefix, env, run, args)?;
        flowing_s += t.elapsed().as_secs_f64();
        laps += 1;
        // The last keyframes' detections arrive after the last frame.
        std::thread::sleep(Duration::from_millis(1500));
        if kind == RunKind::Patrol {
            let s = status(&client)?;
            let ms = |name: &str| s.counter(name) as f64 / 1000.0;
            let now = [
                ms("latency_keyframe_notice_us_p50"),
                ms("latency_keyframe_notice_us_max"),
                ms("latency_detection_fused_us_p50"),
                ms("latency_detection_fused_us_max"),
            ];
            for (l, n) in latency.iter_mut().zip(now) {
                *l = l.max(n);
            }
        }
        sampler.set_phase(2);
        ok(&client, ControlRequest::StopRun)?;
        let stopped = Instant::now();
        if kind == RunKind::Patrol {
            let done = wait_for(Duration::from_secs(args.verdict_timeout_s), || {
                let s = client.status(Duration::from_secs(2)).ok()?;
                let idle = s.bounded.iter().any(|b| b.name == "change_queue_batches" && b.len == 0);
                let c = client.clusters(None, Duration::from_secs(2)).ok()?;
                (idle && c.iter().all(|k| k.state != ChangeState::Candidate)).then_some(())
            });
            if done.is_none() {
                bail!("{env}: clusters still without a verdict after {} s", args.verdict_timeout_s);
            }
            stop_to_verdict = stop_to_verdict.max(stopped.elapsed().as_secs_f64());
            // The log is finished (and the heap trimmed) on the mission's next tick.
            std::thread::sleep(Duration::from_millis(500));
            let s = status(&client)?;
            let mb = |name: &str| s.counter(name) as f64 / 1e6;
            let rss = rss_bytes(agent.pid()).map_or(f64::NAN, |(r, _)| r as f64 / 1e6);
            after_patrol.push([rss, mb("heap_in_use_bytes"), mb("heap_free_bytes")]);
            if soak_start.elapsed().as_secs_f64() < soak_s {
                runs.push((RunKind::Patrol, "change1"));
            }
        } else {
            // Let the baseline's vocabulary training finish before the patrol starts.
            std::thread::sleep(Duration::from_secs(2));
        }
        sampler.set_phase(0);
    }
    let st = status(&client)?;
    let clusters = client.clusters(None, Duration::from_secs(5)).map(|c| c.len()).unwrap_or(0);
    let (samples, peak) = sampler.finish();
    drop(agent);

    let lost = published.saturating_sub(st.frames_received) + st.frames_lost;
    let minutes = (flowing_s / 60.0).max(1e-9);
    let (log_b, arch_b) = (dir_bytes(&logs), dir_bytes(&data));
    let cpu_pct = |pred: &dyn Fn(&Sample) -> bool| {
        // Sum CPU and wall over consecutive sample pairs that both satisfy `pred`.
        let (mut cpu, mut wall) = (0.0, 0.0);
        for w in samples.windows(2) {
            if pred(&w[0]) && pred(&w[1]) {
                cpu += w[1].cpu_s - w[0].cpu_s;
                wall += w[1].t_s - w[0].t_s;
            }
        }
        if wall > 0.0 { 100.0 * cpu / wall } else { f64::NAN }
    };
    let mut rss: Vec<f64> = samples.iter().map(|s| s.rss_mb).collect();
    rss.sort_by(f64::total_cmp);
    let slope = (soak_s > 0.0).then(|| rss_slope(&samples)).flatten();
    Ok(EnvFigures {
        env: env.into(),
        frames_published: published,
        laps,
        agent_peak_rss_mb: peak as f64 / 1e6,
        agent_rss_mb_p50: rss.get(rss.len() / 2).copied().unwrap_or(f64::NAN),
        agent_cpu_pct_one_core: cpu_pct(&|s| s.phase == 1),
        agent_cpu_pct_one_core_all: cpu_pct(&|_| true),
        log_mb_per_min: log_b as f64 / 1e6 / minutes,
        archive_mb_per_min: arch_b as f64 / 1e6 / minutes,
        log_mb: log_b as f64 / 1e6,
        archive_mb: arch_b as f64 / 1e6,
        frames_lost: lost,
        stop_to_last_verdict_s: stop_to_verdict,
        keyframe_notice_ms_p50: latency[0],
        keyframe_notice_ms_max: latency[1],
        detection_fused_ms_p50: latency[2],
        detection_fused_ms_max: latency[3],
        clusters,
        rss_slope_mb_per_10min: slope,
        after_patrol_rss_heap_free_mb: after_patrol,
        samples,
    })
}

/// Least-squares slope of RSS over time after the warm-up (10 minutes, or the first half of a
/// shorter soak), MB per 10 minutes.
fn rss_slope(samples: &[Sample]) -> Option<f64> {
    let end = samples.last()?.t_s;
    let warm = if end > 1200.0 { 600.0 } else { end / 2.0 };
    let pts: Vec<(f64, f64)> = samples.iter().filter(|s| s.t_s >= warm).map(|s| (s.t_s, s.rss_mb)).collect();
    if pts.len() < 3 {
        return None;
    }
    let n = pts.len() as f64;
    let (mx, my) = (pts.iter().map(|p| p.0).sum::<f64>() / n, pts.iter().map(|p| p.1).sum::<f64>() / n);
    let sxx: f64 = pts.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let sxy: f64 = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    (sxx > 0.0).then(|| sxy / sxx * 600.0)
}

/// RSS (blue, left scale 0..max) and CPU percent of one core (red, 0..100) over time, as a PNG.
fn plot(samples: &[Sample], path: &Path) -> Result<()> {
    const W: usize = 960;
    const H: usize = 360;
    let mut px = vec![255u8; W * H * 3];
    let t_max = samples.last().map_or(1.0, |s| s.t_s).max(1.0);
    let rss_max = samples.iter().map(|s| s.rss_mb).fold(1.0_f64, f64::max) * 1.1;
    let mut put = |x: usize, y: usize, c: [u8; 3]| {
        if x < W && y < H {
            px[(y * W + x) * 3..(y * W + x) * 3 + 3].copy_from_slice(&c);
        }
    };
    // Grid: a line every 10 % of each axis.
    for k in 0..=10 {
        let y = (H - 1) * k / 10;
        for x in 0..W {
            put(x, y, [225, 225, 225]);
        }
        let x = (W - 1) * k / 10;
        for y in 0..H {
            put(x, y, [225, 225, 225]);
        }
    }
    let to_xy = |t: f64, v: f64, vmax: f64| {
        let x = (t / t_max * (W - 1) as f64).round() as usize;
        let y = ((1.0 - (v / vmax).clamp(0.0, 1.0)) * (H - 1) as f64).round() as usize;
        (x, y)
    };
    let mut line = |a: (usize, usize), b: (usize, usize), c: [u8; 3]| {
        let n = a.0.abs_diff(b.0).max(a.1.abs_diff(b.1)).max(1);
        for i in 0..=n {
            let f = i as f64 / n as f64;
            let x = a.0 as f64 + (b.0 as f64 - a.0 as f64) * f;
            let y = a.1 as f64 + (b.1 as f64 - a.1 as f64) * f;
            put(x.round() as usize, y.round() as usize, c);
        }
    };
    // CPU over each sampling interval, drawn at the interval's end.
    let cpu: Vec<(f64, f64)> = samples
        .windows(2)
        .map(|w| (w[1].t_s, 100.0 * (w[1].cpu_s - w[0].cpu_s) / (w[1].t_s - w[0].t_s).max(1e-6)))
        .collect();
    for w in samples.windows(2) {
        line(to_xy(w[0].t_s, w[0].rss_mb, rss_max), to_xy(w[1].t_s, w[1].rss_mb, rss_max), [30, 80, 220]);
    }
    for w in cpu.windows(2) {
        line(to_xy(w[0].0, w[0].1, 100.0), to_xy(w[1].0, w[1].1, 100.0), [220, 50, 40]);
    }
    let file = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), W as u32, H as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    enc.write_header()?.write_image_data(&px)?;
    Ok(())
}

/// Entry point of `vigil-bench footprint`.
pub fn run(args: &FootprintArgs) -> Result<()> {
    if std::env::var_os("RUST_LOG").is_none() {
        // SAFETY: no other thread runs yet. The processes' info lines would bury the figures.
        unsafe { std::env::set_var("RUST_LOG", "warn") };
    }
    let host = Host::detect();
    let mut envs = Vec::new();
    let mut plot_path = None;
    if args.minutes > 0.0 {
        let f = measure("office", args, args.minutes * 60.0)?;
        plot(&f.samples, &args.plot)?;
        plot_path = Some(args.plot.display().to_string());
        envs.push(f);
    } else {
        for env in &args.envs {
            if !args.json {
                eprintln!("footprint: {env} (baseline + patrol at {} fps)…", args.fps);
            }
            envs.push(measure(env, args, 0.0)?);
        }
    }
    let worst = |f: fn(&EnvFigures) -> f64| envs.iter().map(f).fold(f64::NAN, f64::max);
    let report = Report {
        benchmark: "footprint",
        host,
        fps: args.fps,
        queries: QUERIES.len(),
        agent_peak_rss_mb: worst(|e| e.agent_peak_rss_mb),
        agent_rss_mb_p50: worst(|e| e.agent_rss_mb_p50),
        agent_cpu_pct_one_core: worst(|e| e.agent_cpu_pct_one_core),
        log_mb_per_min: worst(|e| e.log_mb_per_min),
        archive_mb_per_min: worst(|e| e.archive_mb_per_min),
        frames_lost: envs.iter().map(|e| e.frames_lost).sum(),
        stop_to_last_verdict_s: worst(|e| e.stop_to_last_verdict_s),
        rss_slope_mb_per_10min: envs.iter().find_map(|e| e.rss_slope_mb_per_10min),
        plot: plot_path,
        envs,
    };
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
        return Ok(());
    }
    println!(
        "{:<13} {:>7} {:>9} {:>8} {:>7} {:>8} {:>9} {:>6} {:>9} {:>9} {:>9}",
        "env",
        "frames",
        "peak MB",
        "p50 MB",
        "CPU %",
        "log/min",
        "arch/min",
        "lost",
        "verdict s",
        "kf ms",
        "det ms"
    );
    for e in &report.envs {
        println!(
            "{:<13} {:>7} {:>9.1} {:>8.1} {:>7.1} {:>8.1} {:>9.1} {:>6} {:>9.1} {:>9.2} {:>9.2}",
            e.env,
            e.frames_published,
            e.agent_peak_rss_mb,
            e.agent_rss_mb_p50,
            e.agent_cpu_pct_one_core,
            e.log_mb_per_min,
            e.archive_mb_per_min,
            e.frames_lost,
            e.stop_to_last_verdict_s,
            e.keyframe_notice_ms_p50,
            e.detection_fused_ms_p50
        );
    }
    if let Some(s) = report.rss_slope_mb_per_10min {
        println!("RSS slope after warm-up: {s:.2} MB per 10 min; plot {}", args.plot.display());
    }
    Ok(())
}
