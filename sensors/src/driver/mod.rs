//! The `vigil-sensor` main loop: pick a source, publish its frames at a steady rate, stop
//! cleanly on SIGINT/SIGTERM or at the end of the source, and report what was done.
//!
//! Pacing uses absolute deadlines (`start + k / fps`), so the rate does not drift however long
//! the run; when the loop falls more than [`REANCHOR_AFTER`] behind (the process was stopped,
//! the machine stalled) it re-anchors instead of bursting to catch up. Every sleep goes through
//! [`Node::wait`], which returns early on a termination request, so shutdown takes at most one
//! frame's render time plus [`IDLE_WAKE`].

use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use iceoryx2::node::{NodeCreationFailure, NodeWaitFailure};
use iceoryx2::prelude::*;
use ipc_types::services::{IDLE_WAKE, Ipc};
use ipc_types::{ServiceNameError, ServiceNames};
use tracing::{debug, info, trace, warn};

pub mod replay;
mod spec;

pub use spec::SourceSpec;

use crate::classes::ObjectTable;
use crate::publish::{FramePublisher, PublishError};
use crate::rng::mix64;
use crate::ros2::{Ros2Options, Ros2Source};
use crate::simple::{SimpleConfig, SimpleSource};
use crate::source::{FrameSource, SourceError};
use crate::truth_channel::{TruthError, TruthPublisher};
use crate::tum::TumSource;
use crate::world::{WorldConfig, WorldSource};

/// Name of the iceoryx2 node, as listed by `iox2 node list`.
pub const NODE_NAME: &str = "vigil-sensor";
/// Nominal rate stamped on frames when pacing is off (`fps = 0`).
pub const NOMINAL_FPS_UNPACED: f64 = 30.0;
/// Lateness after which pacing re-anchors on the current time instead of catching up.
pub const REANCHOR_AFTER: Duration = Duration::from_secs(1);

/// Everything `vigil-sensor` is told on its command line.
#[derive(Debug, Clone, PartialEq)]
pub struct DriverConfig {
    /// Frame source.
    pub source: SourceSpec,
    /// Publishing rate, frames per second; 0 = as fast as possible.
    pub fps: f64,
    /// Frames to publish; 0 = until the source ends or a signal arrives.
    pub frames: u64,
    /// Image width of synthetic sources, pixels.
    pub width_px: u32,
    /// Image height of synthetic sources, pixels.
    pub height_px: u32,
    /// Service prefix, e.g. `vigil/truck7`.
    pub prefix: String,
    /// Seed of synthetic sources.
    pub seed: u64,
    /// Run id stamped on every frame (0 = unknown).
    pub run_id: u64,
    /// Wait this long for a first subscriber before publishing; zero = do not wait.
    pub wait_for_subscriber: Duration,
    /// Interval of INFO status lines; zero = none.
    pub log_every: Duration,
    /// Publish the header poses in another frame (synthetic and TUM sources; the truth
    /// channel keeps the true poses).
    pub pose_offset: Option<crate::offset::PoseOffset>,
    /// Step the frame stamps from a frame on (a clock step; not for `mcap:` replays).
    pub stamp_step: Option<crate::clock::StampStep>,
    /// How a `ros2:` source reads its bag (topics, frames, pairing slop).
    pub ros2: Ros2Options,
}

impl Default for DriverConfig {
    fn default() -> Self {
        Self {
            source: SourceSpec::Simple,
            fps: 30.0,
            frames: 0,
            width_px: 640,
            height_px: 480,
            prefix: "vigil/default".into(),
            seed: 1,
            run_id: 0,
            wait_for_subscriber: Duration::ZERO,
            log_every: Duration::from_secs(5),
            pose_offset: None,
            stamp_step: None,
            ros2: Ros2Options::default(),
        }
    }
}

/// Why the driver stopped publishing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// The source ended or the requested frame count was reached.
    EndOfSource,
    /// SIGINT or SIGTERM.
    Signal,
}

impl StopReason {
    /// Stable machine name.
    pub fn as_str(&self) -> &'static str {
        match self {
            StopReason::EndOfSource => "end_of_source",
            StopReason::Signal => "signal",
        }
    }
}

/// What one run of the driver did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunSummary {
    /// Frames sent.
    pub frames_published: u64,
    /// Id of the last frame sent, if any.
    pub last_frame_id: Option<u64>,
    /// This process's stream id.
    pub stream_id: u64,
    /// Seconds from the first frame to the stop (0 without frames).
    pub elapsed_s: f64,
    /// Why it stopped.
    pub stop: StopReason,
}

impl RunSummary {
    /// Mean publishing rate, frames per second.
    pub fn rate_hz(&self) -> f64 {
        if self.elapsed_s > 0.0 { self.frames_published as f64 / self.elapsed_s } else { 0.0 }
    }

    /// The one-line JSON summary `vigil-sensor` prints on stdout at exit.
    pub fn to_json(&self) -> String {
        let last = self.last_frame_id.map_or_else(|| "null".to_owned(), |v| v.to_string());
        format!(
            "{{\"frames_published\":{},\"last_frame_id\":{last},\"stream_id\":{},\"rate_hz\":{:.3},\"stop_reason\":\"{}\"}}",
            self.frames_published,
            self.stream_id,
            self.rate_hz(),
            self.stop.as_str()
        )
    }
}

/// Why the driver could not run.
#[derive(thiserror::Error, Debug)]
pub enum DriverError {
    /// A setting is out of range.
    #[error("invalid driver configuration: {0}")]
    InvalidConfig(String),
    /// The service prefix is not a valid name.
    #[error(transparent)]
    Names(#[from] ServiceNameError),
    /// The iceoryx2 node could not be created.
    #[error("cannot create iceoryx2 node {NODE_NAME:?}: {0}")]
    Node(#[source] NodeCreationFailure),
    /// The source could not be created.
    #[error(transparent)]
    Source(#[from] SourceError),
    /// Publishing failed.
    #[error(transparent)]
    Publish(#[from] PublishError),
    /// Publishing the simulation ground truth (ids, true poses, object table) failed.
    #[error(transparent)]
    Truth(#[from] TruthError),
    /// Nobody subscribed to the frames within the allowed time.
    #[error("no subscriber on {service} after waiting {waited_s:.1} s")]
    NoSubscriber {
        /// The frames service name.
        service: String,
        /// Seconds waited.
        waited_s: f64,
    },
}

/// A stream id that differs between process starts: wall-clock nanoseconds and the process
/// id, mixed. Never 0, which receivers may treat as "unknown".
pub fn new_stream_id() -> u64 {
    let now_ns = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64);
    let id = mix64(now_ns ^ mix64(u64::from(std::process::id())));
    id.max(1)
}

/// Builds the source a spec names (a `ros2:` bag with [`Ros2Options::default`]; see
/// [`open_source_with_objects`]); shared by the publishing loop and `vigil-sensor
/// export-tum`. Synthetic sources use the size, the seed, `frames` (0 = endless for
/// `simple`, one patrol lap for `world`) and `fps` (the nominal rate of their stamps; 0 =
/// [`NOMINAL_FPS_UNPACED`]); recorded sources have their own size and stamps and ignore them
/// (the caller stops after `frames`).
pub fn open_source(
    spec: &SourceSpec,
    width_px: u32,
    height_px: u32,
    seed: u64,
    frames: u64,
    fps: f64,
) -> Result<Box<dyn FrameSource>, SourceError> {
    open_source_with_objects(spec, width_px, height_px, seed, frames, fps, &Ros2Options::default())
        .map(|(source, _)| source)
}

/// A source and, for simulated ones, its object table.
pub type OpenedSource = (Box<dyn FrameSource>, Option<ObjectTable>);

/// [`open_source`] with the options of a `ros2:` bag, plus the object table of simulated
/// sources (the synthetic world, or a bag exported from it with its ground truth), which the
/// driver publishes on the simulation side channel next to each frame's ground truth.
pub fn open_source_with_objects(
    spec: &SourceSpec,
    width_px: u32,
    height_px: u32,
    seed: u64,
    frames: u64,
    fps: f64,
    ros2: &Ros2Options,
) -> Result<OpenedSource, SourceError> {
    let nominal = if fps > 0.0 { fps } else { NOMINAL_FPS_UNPACED };
    match spec {
        SourceSpec::Simple => {
            let simple = SimpleConfig { width_px, height_px, frames, seed, fps: nominal };
            Ok((Box::new(SimpleSource::new(simple)?), None))
        }
        SourceSpec::Tum(dir) => Ok((Box::new(TumSource::open(dir)?), None)),
        SourceSpec::Ros2(file) => {
            let source = Ros2Source::open(file, ros2.clone())?;
            let objects = source.objects().cloned();
            Ok((Box::new(source), objects))
        }
        SourceSpec::Mcap(file) => Err(SourceError::InvalidConfig(format!(
            "{} is a recorded run: it is replayed by `vigil-sensor --source mcap:FILE` (with its \
             detections), not opened as a plain frame source",
            file.display()
        ))),
        SourceSpec::World { env, run, path, route, depth, pose_noise, light, lighting_only } => {
            let cfg = WorldConfig {
                env: *env,
                run: *run,
                width_px,
                height_px,
                seed,
                path: *path,
                route: *route,
                depth: *depth,
                frames,
                fps: nominal,
                pose_noise: *pose_noise,
                light: *light,
                lighting_only: *lighting_only,
                intrinsics: None,
            };
            let source = WorldSource::new(cfg)?;
            let objects = source.world().objects().clone();
            Ok((Box::new(source), Some(objects)))
        }
    }
}

/// Sleeps for `d`; `false` when SIGINT/SIGTERM arrived. iceoryx2 reports any signal that
/// interrupts the sleep (SIGCONT after SIGSTOP, SIGWINCH, ...) as `Interrupt`; a second,
/// zero-length wait tells a termination request from a harmless signal.
pub(crate) fn still_running(node: &Node<Ipc>, d: Duration) -> bool {
    match node.wait(d) {
        Ok(()) => true,
        Err(NodeWaitFailure::Interrupt) => {
            !matches!(node.wait(Duration::ZERO), Err(NodeWaitFailure::TerminationRequest))
        }
        Err(_) => false,
    }
}

/// Sleeps until `deadline`; `false` when a termination request arrived instead.
fn sleep_until(node: &Node<Ipc>, deadline: Instant) -> bool {
    loop {
        let now = Instant::now();
        if now >= deadline {
            // Running late is no excuse to miss a signal that arrived while rendering.
            return still_running(node, Duration::ZERO);
        }
        if !still_running(node, (deadline - now).min(IDLE_WAKE)) {
            return false;
        }
    }
}

/// Polls for a first subscriber; `Ok(false)` when a termination request arrived first.
fn wait_for_subscriber(
    node: &Node<Ipc>,
    publisher: &FramePublisher,
    names: &ServiceNames,
    timeout: Duration,
) -> Result<bool, DriverError> {
    let service = names.frames()?.to_string();
    info!(%service, timeout_s = timeout.as_secs_f64(), "waiting for a subscriber");
    let start = Instant::now();
    loop {
        if publisher.subscriber_count() > 0 {
            info!(subscribers = publisher.subscriber_count(), "subscriber connected");
            return Ok(true);
        }
        let waited = start.elapsed();
        if waited >= timeout {
            return Err(DriverError::NoSubscriber { service, waited_s: waited.as_secs_f64() });
        }
        if !still_running(node, (timeout - waited).min(Duration::from_millis(10))) {
            return Ok(false);
        }
    }
}

/// Runs the sensor until the source ends, `frames` are published, or SIGINT/SIGTERM.
pub fn run(cfg: DriverConfig) -> Result<RunSummary, DriverError> {
    if !(cfg.fps.is_finite() && cfg.fps >= 0.0) {
        return Err(DriverError::InvalidConfig(format!("fps {} must be >= 0", cfg.fps)));
    }
    let names = ServiceNames::new(&cfg.prefix)?;

    // An invalid constant name would be a programming error; fall back to an anonymous node.
    let mut builder = NodeBuilder::new().signal_handling_mode(SignalHandlingMode::HandleTerminationRequests);
    if let Ok(name) = NodeName::new(NODE_NAME) {
        builder = builder.name(&name);
    }
    let node = builder.create::<Ipc>().map_err(DriverError::Node)?;
    // iceoryx2 installs its SIGINT/SIGTERM capture lazily, on the first termination check:
    // do one now so a signal during start-up is captured rather than killing us mid-setup.
    // (Nothing can be pending yet, but a consumed request must not be ignored.)
    let stop_early = !still_running(&node, Duration::ZERO);
    // Node creation already removed what dead nodes left behind; a second pass is cheap and
    // tells the operator whether a previous sensor was killed.
    let (cleaned, failed) = ipc_types::services::cleanup_dead_nodes(&node);
    info!(cleaned, failed, "cleaned up dead iceoryx2 nodes");

    if let SourceSpec::Mcap(file) = &cfg.source {
        if stop_early {
            return Ok(RunSummary {
                frames_published: 0,
                last_frame_id: None,
                stream_id: 0,
                elapsed_s: 0.0,
                stop: StopReason::Signal,
            });
        }
        let (s, _) = replay::run(&cfg, &node, &names, file)?;
        log_summary(&s);
        return Ok(s);
    }
    // After the node: generating a synthetic world takes a moment, and a signal meanwhile
    // should be captured, not kill the process.
    let (mut source, objects) = open_source_with_objects(
        &cfg.source,
        cfg.width_px,
        cfg.height_px,
        cfg.seed,
        cfg.frames,
        cfg.fps,
        &cfg.ros2,
    )?;
    if let Some(o) = cfg.pose_offset {
        info!(offset = ?o, "header poses published in an offset frame");
        source = Box::new(crate::offset::OffsetSource::new(source, o));
    }
    if let Some(step) = cfg.stamp_step {
        info!(at_frame = step.at_frame, step_ns = step.step_ns, "frame stamps step (a clock step)");
        source = Box::new(crate::clock::SteppedClock::new(source, step));
    }
    let layout = source.layout();
    let stream_id = new_stream_id();
    let mut publisher = FramePublisher::new(&node, &names, layout, stream_id, cfg.run_id)?;
    // Simulated sources also publish what each pixel shows, for the simulated detector; the
    // object table once (history 1: a late detector still gets it).
    let mut truth = match objects {
        Some(table) => {
            let mut t = TruthPublisher::new(&node, &names, layout)?;
            let version = t.publish_objects(&table)?;
            info!(objects = table.objects.len(), version, "published the object table");
            Some(t)
        }
        None => None,
    };
    info!(
        source = %cfg.source,
        service = %names.frames()?,
        width_px = layout.width_px,
        height_px = layout.height_px,
        fps = cfg.fps,
        frames = cfg.frames,
        stream_id,
        run_id = cfg.run_id,
        "sensor started"
    );

    let summary = |frames_published: u64, last_frame_id: Option<u64>, elapsed_s: f64, stop: StopReason| {
        RunSummary { frames_published, last_frame_id, stream_id, elapsed_s, stop }
    };

    if stop_early
        || (!cfg.wait_for_subscriber.is_zero()
            && !wait_for_subscriber(&node, &publisher, &names, cfg.wait_for_subscriber)?)
    {
        let s = summary(0, None, 0.0, StopReason::Signal);
        log_summary(&s);
        return Ok(s);
    }

    let period_s = if cfg.fps > 0.0 { Some(1.0 / cfg.fps) } else { None };
    let start = Instant::now();
    let mut anchor = (start, 0u64);
    let mut published = 0u64;
    let mut last_frame_id = None;
    let mut last_log = (start, 0u64);
    // Times pacing gave up on its schedule; a source slower than the rate does it every second.
    let mut reanchors = 0u64;
    let stop = loop {
        if cfg.frames != 0 && published >= cfg.frames {
            break StopReason::EndOfSource;
        }
        let awake = match period_s {
            Some(p) => {
                let deadline = anchor.0 + Duration::from_secs_f64((published - anchor.1) as f64 * p);
                let now = Instant::now();
                if now > deadline + REANCHOR_AFTER {
                    let late_s = (now - deadline).as_secs_f64();
                    if reanchors == 0 {
                        warn!(
                            late_s,
                            "fell behind schedule (source slower than --fps?); re-anchoring pacing"
                        );
                    } else {
                        debug!(late_s, reanchors, "re-anchoring pacing");
                    }
                    reanchors += 1;
                    anchor = (now, published);
                    still_running(&node, Duration::ZERO)
                } else {
                    sleep_until(&node, deadline)
                }
            }
            // Unpaced: still look for a termination request once per frame.
            None => still_running(&node, Duration::ZERO),
        };
        if !awake {
            break StopReason::Signal;
        }
        match publisher.publish_from(source.as_mut())? {
            Some(p) => {
                // Right after the frame, under the same frame and stream id.
                if let (Some(t), Some(frame_truth)) = (truth.as_mut(), source.truth()) {
                    t.publish(p.frame_id, publisher.stream_id(), &frame_truth)?;
                }
                published += 1;
                last_frame_id = Some(p.frame_id);
                trace!(
                    frame_id = p.frame_id,
                    crc = p.payload_crc32,
                    stamp_ns = p.stamp_ns,
                    "published frame"
                );
            }
            None => break StopReason::EndOfSource,
        }
        if !cfg.log_every.is_zero() {
            let now = Instant::now();
            let dt = now - last_log.0;
            if dt >= cfg.log_every {
                info!(
                    frames = published,
                    rate_hz = (published - last_log.1) as f64 / dt.as_secs_f64(),
                    subscribers = publisher.subscriber_count(),
                    last_frame_id = ?last_frame_id,
                    reanchors,
                    "publishing"
                );
                last_log = (now, published);
            }
        }
    };
    debug!(reason = stop.as_str(), "publishing loop ended");
    let elapsed_s = if published > 0 { start.elapsed().as_secs_f64() } else { 0.0 };
    let s = summary(published, last_frame_id, elapsed_s, stop);
    log_summary(&s);
    Ok(s)
}

fn log_summary(s: &RunSummary) {
    info!(
        frames_published = s.frames_published,
        rate_hz = s.rate_hz(),
        last_frame_id = ?s.last_frame_id,
        stream_id = s.stream_id,
        reason = s.stop.as_str(),
        "sensor stopped"
    );
}

#[cfg(test)]
mod tests;
