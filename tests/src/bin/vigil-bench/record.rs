//! `vigil-bench record`: what recording costs the pipeline, side by side in the same run with
//! the same pipeline not recording.
//!
//! Workload: the synthetic office's change run (`world:office:change1`, 640×480, nominal
//! 30 fps), rendered once per frame here; four of the paper's queries answered by the
//! simulated detector's masks. Every frame goes through the agent's own path — ingest
//! validation, keyframe selection, and for keyframes fusion (join + back-projection + voxel
//! maps) — twice, into two independent pipelines: (a) without a recorder, (b) with the
//! mission's recording hooks (keyframe copy + `try_record`, detection copy + `try_record`,
//! cluster snapshot and one query's map points at the configured intervals of stream time), writing a real
//! run log with the default `[record]` settings.
//!
//! Figures: frame time of (a) and (b); the delay recording adds to a frame (the hooks, timed
//! directly, per frame and per keyframe: `max_frame_delay_ms`); the recorder thread's CPU time
//! (`/proc/self/task/<tid>/stat`, clock ticks) per frame and per keyframe; bytes per minute of
//! stream time per channel (message bytes before compression) and of the finished file
//! (compressed). Expectation: the median delay added to a keyframe ≤ 1 ms (over all frames
//! the median is ~0: most frames are redundant and never reach a hook).

use std::path::PathBuf;
use std::time::{Duration, Instant};

use agent::config::AgentConfig;
use agent::fusion::FusionStage;
use agent::ingest::validate_frame;
use agent::keyframe::{Decision, KeyframeGeometry, KeyframeSelector, SharedKeyframe};
use agent::record::{
    DetectionOutcome, DetectionRecord, KeyframeRecord, MapPointsRecord, RecordConfig, RecordItem, Recorder,
    RunInfo,
};
use anyhow::{Context, Result, bail};
use clap::Args;
use ipc_types::{DetectionHeader, FrameHeader, QuerySet, RunKind, RunStatus};
use sensors::detector::{DetectorConfig, IdImage, MaskGenerator, PaperQuery, QueryProfile};
use sensors::source::FrameIds;
use sensors::world::{Environment, RunSpec, World, WorldConfig};
use serde::Serialize;

use crate::host::Host;
use crate::stats::Summary;

/// Arguments of `vigil-bench record`.
#[derive(Debug, Clone, Args)]
pub struct RecordArgs {
    /// Print exactly one JSON object on stdout instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Frames of the office run (nominal 30 fps); 0 = the whole patrol lap.
    #[arg(long, default_value_t = 450)]
    pub frames: u64,
    /// Folder for the run log (default: a temporary folder, removed afterwards).
    #[arg(long)]
    pub dir: Option<PathBuf>,
}

const QUERIES: [&str; 4] = ["small items", "electronics", "clothing", "general clutter"];
const FPS: f64 = 30.0;

#[derive(Debug, Serialize)]
struct ChannelRate {
    topic: String,
    messages: u64,
    bytes_per_min: f64,
}

#[derive(Debug, Serialize)]
struct Report {
    benchmark: &'static str,
    host: Host,
    frames: u64,
    keyframes: u64,
    detections: u64,
    stream_minutes: f64,
    /// Frame time without recording, ns.
    frame_ns_without_recording: Summary,
    /// Frame time with the recording hooks, ns.
    frame_ns_with_recording: Summary,
    /// Keyframes only (the frames that are fused and copied for the log), ns.
    keyframe_ns_without_recording: Summary,
    /// Keyframes only, with the recording hooks, ns.
    keyframe_ns_with_recording: Summary,
    /// The delay the recording hooks add to each frame, ms (all frames).
    max_frame_delay_ms: DelayMs,
    /// The same over keyframes only (the frames that copy images), ms.
    keyframe_delay_ms: DelayMs,
    /// The hooks on the thread's CPU clock (without time slices lost to other processes), ms.
    max_frame_delay_cpu_ms: DelayMs,
    /// The same over keyframes only, ms.
    keyframe_delay_cpu_ms: DelayMs,
    recorder_cpu_ms_per_frame: f64,
    recorder_cpu_ms_per_keyframe: f64,
    recorder_cpu_share_of_one_core: f64,
    file_bytes: u64,
    file_bytes_per_min: f64,
    message_bytes_per_min: f64,
    channels: Vec<ChannelRate>,
    dropped_queue: u64,
    dropped_budget: u64,
    meets_expectations: bool,
}

#[derive(Debug, Serialize)]
struct DelayMs {
    median: f64,
    p99: f64,
    max: f64,
}

impl DelayMs {
    fn of(s: &Summary) -> Self {
        Self { median: s.median_ns as f64 * 1e-6, p99: s.p99_ns as f64 * 1e-6, max: s.max_ns as f64 * 1e-6 }
    }
}

/// CPU time of the calling thread, ns (leaves out the slices other processes take on a busy
/// machine; 0 if the clock cannot be read).
fn own_cpu_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes one timespec through the valid, exclusive pointer.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    if rc != 0 {
        return 0;
    }
    (ts.tv_sec as u64) * 1_000_000_000 + ts.tv_nsec as u64
}

/// Wall and CPU time of the hooks of one frame, ns.
#[derive(Default)]
struct Hook {
    wall: u64,
    cpu: u64,
}

impl Hook {
    fn time<T>(&mut self, f: impl FnOnce() -> T) -> T {
        let (t, c) = (Instant::now(), own_cpu_ns());
        let r = f();
        self.cpu += own_cpu_ns().saturating_sub(c);
        self.wall += t.elapsed().as_nanos() as u64;
        r
    }
}

/// CPU time of this process's thread named `name`, ns (clock-tick resolution).
fn thread_cpu_ns(name: &str) -> Option<u64> {
    let tick_ns = 1e9 / (unsafe { libc::sysconf(libc::_SC_CLK_TCK) }.max(1) as f64);
    for e in std::fs::read_dir("/proc/self/task").ok()?.flatten() {
        let comm = std::fs::read_to_string(e.path().join("comm")).unwrap_or_default();
        if comm.trim() != name {
            continue;
        }
        let stat = std::fs::read_to_string(e.path().join("stat")).ok()?;
        // Fields after the ")" of the command: state is 3rd; utime 14th, stime 15th overall.
        let rest = stat.rsplit_once(')')?.1;
        let f: Vec<&str> = rest.split_whitespace().collect();
        let ticks = f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?;
        return Some((ticks as f64 * tick_ns) as u64);
    }
    None
}

struct Pipeline {
    cfg: AgentConfig,
    selector: KeyframeSelector,
    fusion: FusionStage,
    queries: QuerySet,
}

impl Pipeline {
    fn new(cfg: &AgentConfig, queries: QuerySet) -> Self {
        let mut fusion = FusionStage::new(cfg.fusion.clone());
        fusion.set_queries(&queries);
        Self { selector: KeyframeSelector::new(cfg.keyframes.clone()), fusion, queries, cfg: cfg.clone() }
    }

    /// The agent's path for one frame; returns (keyframe index, fused?) when it was a keyframe.
    /// `record`: the recording hooks, timed separately into `hook_ns`.
    fn frame(
        &mut self,
        header: &FrameHeader,
        payload: &[u8],
        masks: &mut dyn FnMut() -> (u32, u32, Vec<u8>),
        recorder: Option<&Recorder>,
        hook: &mut Hook,
    ) -> Result<Option<bool>> {
        let now = Instant::now();
        let frame = validate_frame(header, payload, &self.cfg.ingest).map_err(|r| anyhow::anyhow!("{r}"))?;
        let Decision::Keyframe(index) = self.selector.offer(&frame.world_from_camera) else {
            return Ok(None);
        };
        // As the mission does: one copy out of the sample, shared by fusion and the recorder.
        let keyframe = SharedKeyframe::new(KeyframeGeometry::from_frame(&frame, payload, index));
        self.fusion.on_keyframe(frame.stream_id, frame.frame_id, SharedKeyframe::clone(&keyframe), now);
        if let Some(r) = recorder {
            hook.time(|| {
                let kf = KeyframeRecord::new(header, &frame, keyframe);
                r.try_record(RecordItem::Keyframe(Box::new(kf)))
            });
        }
        // The detector's answer (generated outside the timed part by the caller's closure).
        let (mw, mh, m) = masks();
        let dh = DetectionHeader {
            frame_id: frame.frame_id,
            stream_id: frame.stream_id,
            query_set_version: self.queries.version,
            mask_width_px: mw,
            mask_height_px: mh,
            mask_count: self.queries.len() as u32,
            ..DetectionHeader::default()
        };
        let result = self.fusion.on_detection(&dh, &m, &self.queries, Instant::now());
        if let Some(r) = recorder {
            hook.time(|| {
                let outcome = match &result {
                    Ok(p) => DetectionOutcome::Fused { points: *p as u64 },
                    Err(e) => DetectionOutcome::Refused { reason: e.name().to_owned() },
                };
                r.try_record(RecordItem::Detection(Box::new(DetectionRecord {
                    header: dh,
                    masks: m,
                    queries: self.queries.to_vec(),
                    outcome,
                })))
            });
        }
        Ok(Some(result.is_ok()))
    }
}

pub fn run(args: &RecordArgs) -> Result<()> {
    let host = Host::detect();
    let world_cfg = WorldConfig {
        env: Environment::Office,
        run: RunSpec::Change(1),
        width_px: 640,
        height_px: 480,
        ..WorldConfig::default()
    };
    let world = World::new(&world_cfg).context("building the office")?;
    let frames = if args.frames == 0 { world.frames() } else { args.frames.min(world.frames()) };
    let l = world.layout();
    let (tmp, dir) = match &args.dir {
        Some(d) => (false, d.clone()),
        None => (true, std::env::temp_dir().join(format!("vigil-bench-record-{}", std::process::id()))),
    };
    let _ = std::fs::remove_dir_all(&dir);
    let cfg = AgentConfig {
        record: RecordConfig { dir: dir.display().to_string(), ..RecordConfig::default() },
        ..AgentConfig::default()
    };
    let queries = QuerySet::new(1, &QUERIES)?;
    let profiles: Vec<QueryProfile> =
        QUERIES.iter().filter_map(|q| PaperQuery::parse(q)).map(QueryProfile::paper).collect();
    let mut generator = MaskGenerator::new(DetectorConfig::default())?;
    let mut plain = Pipeline::new(&cfg, queries);
    let mut recorded = Pipeline::new(&cfg, queries);
    let mut recorder = Recorder::spawn(cfg.record.clone())?;
    recorder.start_run(RunInfo {
        run: RunStatus {
            run_id: 1,
            name: "office-change1-bench".into(),
            site: "office".into(),
            kind: RunKind::Patrol,
            baseline: None,
            active: true,
            keyframes: 0,
        },
        version: agent::VERSION.into(),
        config: format!("{cfg:#?}"),
        service_prefix: "bench".into(),
    });
    let cpu0 = thread_cpu_ns("vigil-recorder").unwrap_or(0);

    let mut payload = vec![0u8; l.payload_len()];
    let mut ids = vec![0u16; (l.width_px * l.height_px) as usize];
    let (mut t_plain, mut t_rec, mut delay, mut kf_delay) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut kf_plain, mut kf_rec) = (Vec::new(), Vec::new());
    let (mut delay_cpu, mut kf_delay_cpu) = (Vec::new(), Vec::new());
    let (mut keyframes, mut detections) = (0u64, 0u64);
    let (mut last_status, mut last_points) = (0u64, 0u64);
    for i in 0..frames {
        let (color, depth) = payload.split_at_mut(l.color_len());
        let meta = world.render(i, color, depth, &mut ids)?;
        let header = meta.header(&l, FrameIds { frame_id: i, stream_id: 7, run_id: 1, payload_crc32: 0 });
        // Masks are computed once per keyframe, outside both timings.
        let mut cached: Option<(u32, u32, Vec<u8>)> = None;
        let mut masks = || {
            cached
                .get_or_insert_with(|| {
                    let image = IdImage { ids: &ids, width_px: l.width_px, height_px: l.height_px };
                    match generator.generate(image, world.objects(), &profiles, i) {
                        Ok((s, m)) => (s.width_px, s.height_px, m),
                        Err(_) => (0, 0, Vec::new()),
                    }
                })
                .clone()
        };
        let mut masks_a: Option<(u32, u32, Vec<u8>)> = None;
        let mut sink = Hook::default();
        let t = Instant::now();
        let mut gen_time = Duration::ZERO;
        let a = plain.frame(
            &header,
            &payload,
            &mut || {
                let g = Instant::now();
                let m = masks();
                gen_time += g.elapsed();
                masks_a = Some(m.clone());
                m
            },
            None,
            &mut sink,
        )?;
        t_plain.push((t.elapsed() - gen_time).as_nanos() as u64);
        let mut hook = Hook::default();
        let t = Instant::now();
        let mut gen_time = Duration::ZERO;
        let b = recorded.frame(
            &header,
            &payload,
            &mut || {
                let g = Instant::now();
                let m = masks_a.clone().unwrap_or_default();
                gen_time += g.elapsed();
                m
            },
            Some(&recorder),
            &mut hook,
        )?;
        // The periodic hooks on stream time, as the mission's tick does them.
        let stream_s = i as f64 / FPS;
        let status_every = cfg.record.status_interval_s;
        if status_every > 0.0 && (stream_s / status_every) as u64 > last_status {
            last_status = (stream_s / status_every) as u64;
            hook.time(|| {
                let (clusters, _) = recorded.fusion.cluster_status(1);
                recorder.try_record(RecordItem::Clusters(clusters))
            });
        }
        let every = cfg.record.map_points_interval_s;
        if every > 0.0 && (stream_s / every) as u64 > last_points {
            last_points = (stream_s / every) as u64;
            // As the mission does: one query per interval, in turn.
            let q = QUERIES[last_points as usize % QUERIES.len()];
            hook.time(|| {
                if let Some(m) = recorded.fusion.map(q) {
                    let points = m
                        .clustered_points()
                        .into_iter()
                        .map(|(p, c)| ([p[0] as f32, p[1] as f32, p[2] as f32], c))
                        .collect();
                    recorder.try_record(RecordItem::MapPoints(Box::new(MapPointsRecord {
                        query: q.into(),
                        points,
                        truncated: 0,
                    })));
                }
            });
        }
        t_rec.push((t.elapsed() - gen_time).as_nanos() as u64);
        delay.push(hook.wall);
        delay_cpu.push(hook.cpu);
        if a != b {
            bail!("frame {i}: the two pipelines disagree ({a:?} vs {b:?})");
        }
        if let Some(fused) = a {
            keyframes += 1;
            detections += u64::from(fused);
            kf_delay.push(hook.wall);
            kf_delay_cpu.push(hook.cpu);
            kf_plain.push(*t_plain.last().unwrap_or(&0));
            kf_rec.push(*t_rec.last().unwrap_or(&0));
        }
    }
    recorder.stop_run();
    // No change filter or VLM runs here: finish the file at once, as the agent does once they
    // are done with the run (otherwise it stays open for `post_run_grace_s`).
    recorder.finish_run();
    // The thread's CPU once it has written everything and finished the file (it exits on
    // shutdown, and its /proc entry with it).
    let deadline = Instant::now() + Duration::from_secs(120);
    while recorder.stats().current_file.is_some() || recorder.stats().queue_len > 0 {
        if Instant::now() > deadline {
            bail!("the recorder did not finish its file");
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let cpu = thread_cpu_ns("vigil-recorder").map_or(0, |c| c.saturating_sub(cpu0));
    recorder.shutdown();
    let st = recorder.stats();
    let file = std::fs::read_dir(&dir)?
        .flatten()
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|x| x == "mcap"))
        .context("no run log written")?;
    let file_bytes = std::fs::metadata(&file)?.len();
    let check = agent::record::logs::check(&file)?;
    if !check.ok() {
        bail!("the run log does not check: {:?}", check.problem);
    }
    let minutes = frames as f64 / FPS / 60.0;
    let channels: Vec<ChannelRate> = st
        .channels
        .iter()
        .map(|(t, c)| ChannelRate {
            topic: t.clone(),
            messages: c.messages,
            bytes_per_min: c.bytes as f64 / minutes,
        })
        .collect();
    let message_bytes: u64 = st.channels.values().map(|c| c.bytes).sum();
    let summary = |v: &[u64]| Summary::of(v).context("no samples");
    let delay_s = summary(&delay)?;
    let report = Report {
        benchmark: "record",
        host,
        frames,
        keyframes,
        detections,
        stream_minutes: minutes,
        frame_ns_without_recording: summary(&t_plain)?,
        frame_ns_with_recording: summary(&t_rec)?,
        keyframe_ns_without_recording: summary(&kf_plain)?,
        keyframe_ns_with_recording: summary(&kf_rec)?,
        max_frame_delay_ms: DelayMs::of(&delay_s),
        keyframe_delay_ms: DelayMs::of(&summary(&kf_delay)?),
        max_frame_delay_cpu_ms: DelayMs::of(&summary(&delay_cpu)?),
        keyframe_delay_cpu_ms: DelayMs::of(&summary(&kf_delay_cpu)?),
        recorder_cpu_ms_per_frame: cpu as f64 * 1e-6 / frames as f64,
        recorder_cpu_ms_per_keyframe: cpu as f64 * 1e-6 / keyframes.max(1) as f64,
        recorder_cpu_share_of_one_core: cpu as f64 * 1e-9 / (frames as f64 / FPS),
        file_bytes,
        file_bytes_per_min: file_bytes as f64 / minutes,
        message_bytes_per_min: message_bytes as f64 / minutes,
        channels,
        dropped_queue: st.kinds.values().map(|k| k.dropped_queue).sum(),
        dropped_budget: st.channels.values().map(|c| c.dropped_budget).sum(),
        // The median over keyframes: over all frames it is ~0, most frames are redundant.
        meets_expectations: summary(&kf_delay)?.median_ns <= 1_000_000,
    };
    if tmp {
        let _ = std::fs::remove_dir_all(&dir);
    }
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        println!(
            "vigil-bench record: office change1, {} frames ({} keyframes), {:.2} min of stream",
            frames, keyframes, minutes
        );
        println!(
            "  frame time median: without recording {:.3} ms, with {:.3} ms",
            report.frame_ns_without_recording.median_ns as f64 * 1e-6,
            report.frame_ns_with_recording.median_ns as f64 * 1e-6
        );
        println!(
            "  keyframe time median: without recording {:.3} ms, with {:.3} ms",
            report.keyframe_ns_without_recording.median_ns as f64 * 1e-6,
            report.keyframe_ns_with_recording.median_ns as f64 * 1e-6
        );
        let d = &report.max_frame_delay_ms;
        println!(
            "  delay added per frame: median {:.4} ms, p99 {:.3} ms, max {:.3} ms",
            d.median, d.p99, d.max
        );
        let k = &report.keyframe_delay_ms;
        println!(
            "  delay added per keyframe: median {:.3} ms, p99 {:.3} ms, max {:.3} ms",
            k.median, k.p99, k.max
        );
        let k = &report.keyframe_delay_cpu_ms;
        println!(
            "    on the thread CPU clock: median {:.3} ms, p99 {:.3} ms, max {:.3} ms",
            k.median, k.p99, k.max
        );
        println!(
            "  recorder CPU: {:.2} ms per frame, {:.2} ms per keyframe ({:.0}% of one core)",
            report.recorder_cpu_ms_per_frame,
            report.recorder_cpu_ms_per_keyframe,
            100.0 * report.recorder_cpu_share_of_one_core
        );
        println!(
            "  file {:.1} MB/min (compressed), messages {:.1} MB/min",
            report.file_bytes_per_min / 1e6,
            report.message_bytes_per_min / 1e6
        );
        for c in &report.channels {
            println!("    {:<36} {:>6} msgs {:>10.1} kB/min", c.topic, c.messages, c.bytes_per_min / 1e3);
        }
        println!(
            "  meets expectations (median delay added to a keyframe <= 1 ms): {}",
            report.meets_expectations
        );
    }
    Ok(())
}
