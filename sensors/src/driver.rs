//! The `vigil-sensor` main loop: pick a source, publish its frames at a steady rate, stop
//! cleanly on SIGINT/SIGTERM or at the end of the source, and report what was done.
//!
//! Pacing uses absolute deadlines (`start + k / fps`), so the rate does not drift however long
//! the run; when the loop falls more than [`REANCHOR_AFTER`] behind (the process was stopped,
//! the machine stalled) it re-anchors instead of bursting to catch up. Every sleep goes through
//! [`Node::wait`], which returns early on a termination request, so shutdown takes at most one
//! frame's render time plus [`IDLE_WAKE`].

use std::fmt;
use std::path::PathBuf;
use std::str::FromStr;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use iceoryx2::node::{NodeCreationFailure, NodeWaitFailure};
use iceoryx2::prelude::*;
use ipc_types::services::{IDLE_WAKE, Ipc};
use ipc_types::{ServiceNameError, ServiceNames};
use tracing::{debug, info, trace, warn};

use crate::classes::ObjectTable;
use crate::publish::{FramePublisher, PublishError};
use crate::rng::mix64;
use crate::ros2::{Ros2Options, Ros2Source};
use crate::simple::{SimpleConfig, SimpleSource};
use crate::source::{FrameSource, SourceError};
use crate::truth_channel::{TruthError, TruthPublisher};
use crate::tum::TumSource;
use crate::world::{
    DepthSensor, Environment, LightModel, PathKind, Route, RunSpec, WorldConfig, WorldSource,
};

/// Name of the iceoryx2 node, as listed by `iox2 node list`.
pub const NODE_NAME: &str = "vigil-sensor";
/// Nominal rate stamped on frames when pacing is off (`fps = 0`).
pub const NOMINAL_FPS_UNPACED: f64 = 30.0;
/// Lateness after which pacing re-anchors on the current time instead of catching up.
pub const REANCHOR_AFTER: Duration = Duration::from_secs(1);

/// Where frames come from. Parsed from `simple`, `tum:DIR`,
/// `world:ENV:RUN[:robot|:handheld][:route=ROUTE][:depth=kinect|stereo][:pose-noise]`,
/// `mcap:FILE` or `ros2:BAG.mcap`. `ROUTE` is one of `baseline`, `offset[:METRES]`,
/// `reversed`, `brisk`, `handheld` ([`crate::world::route`]); left out, change runs take
/// another route than their baseline.
#[derive(Debug, Clone, PartialEq, Eq)]
#[non_exhaustive]
pub enum SourceSpec {
    /// The ray-cast room of [`crate::simple`].
    Simple,
    /// A TUM RGB-D sequence directory, read by [`crate::tum::TumSource`].
    Tum(PathBuf),
    /// A run of the synthetic world ([`crate::world`]), e.g. `world:office:change2`.
    World {
        /// The site.
        env: Environment,
        /// The run of the site.
        run: RunSpec,
        /// Robot (default) or handheld camera.
        path: PathKind,
        /// Which way round (`:route=offset`); `None` = the run's default.
        route: Option<Route>,
        /// Depth sensor model (`:depth=stereo`); Kinect-like by default.
        depth: DepthSensor,
        /// Simulated odometry error on the header poses (`:pose-noise`).
        pose_noise: bool,
        /// Light and colour camera model (`:light=field`); flat by default.
        light: LightModel,
        /// A change run in which nothing moved (`:lighting-only`).
        lighting_only: bool,
    },
    /// A run log recorded by the agent, replayed with its detections
    /// ([`crate::mcap_source`]).
    Mcap(PathBuf),
    /// A ROS 2 bag (MCAP with CDR messages), read by [`crate::ros2::Ros2Source`] with
    /// [`DriverConfig::ros2`].
    Ros2(PathBuf),
}

impl SourceSpec {
    fn parse_world(rest: &str) -> Result<Self, String> {
        let usage = "expected world:ENV:RUN[:robot|:handheld][:route=ROUTE][:depth=kinect|stereo]\
                     [:light=flat|field][:pose-noise][:lighting-only], e.g. \
                     world:office:change2:route=offset:0.6";
        let mut parts = rest.split(':').peekable();
        let env = parts.next().filter(|p| !p.is_empty()).ok_or_else(|| usage.to_owned())?.parse()?;
        let run = parts.next().map_or(Ok(RunSpec::Baseline), str::parse)?;
        let (mut path, mut pose_noise, mut route, mut depth) =
            (PathKind::Robot, false, None, DepthSensor::Kinect);
        let (mut light, mut lighting_only) = (LightModel::Flat, false);
        while let Some(p) = parts.next() {
            if let Some(r) = p.strip_prefix("route=") {
                // `route=offset:0.6`: the distance is the next field when it starts like a number.
                let distance = parts
                    .next_if(|v| r == "offset" && v.starts_with(|c: char| c.is_ascii_digit() || c == '.'));
                let spelled = distance.map_or_else(|| r.to_owned(), |v| format!("{r}:{v}"));
                route = Some(spelled.parse::<Route>().map_err(|e| format!("{e}; {usage}"))?);
            } else if let Some(d) = p.strip_prefix("depth=") {
                depth = d.parse().map_err(|e| format!("{e}; {usage}"))?;
            } else if let Some(l) = p.strip_prefix("light=") {
                light = l.parse().map_err(|e| format!("{e}; {usage}"))?;
            } else if p == "pose-noise" {
                pose_noise = true;
            } else if p == "lighting-only" {
                if run == RunSpec::Baseline {
                    return Err(format!("lighting-only is a change run in which nothing moved; {usage}"));
                }
                lighting_only = true;
            } else {
                path = p.parse().map_err(|e| format!("{e}; {usage}"))?;
            }
        }
        Ok(SourceSpec::World { env, run, path, route, depth, pose_noise, light, lighting_only })
    }
}

impl fmt::Display for SourceSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SourceSpec::Simple => f.write_str("simple"),
            SourceSpec::Tum(dir) => write!(f, "tum:{}", dir.display()),
            SourceSpec::Mcap(file) => write!(f, "mcap:{}", file.display()),
            SourceSpec::Ros2(file) => write!(f, "ros2:{}", file.display()),
            SourceSpec::World { env, run, path, route, depth, pose_noise, light, lighting_only } => {
                write!(f, "world:{env}:{run}")?;
                if *path != PathKind::Robot {
                    write!(f, ":{path}")?;
                }
                if let Some(route) = route {
                    write!(f, ":route={route}")?;
                }
                if *depth != DepthSensor::Kinect {
                    write!(f, ":depth={depth}")?;
                }
                if *light != LightModel::Flat {
                    write!(f, ":light={light}")?;
                }
                if *pose_noise {
                    f.write_str(":pose-noise")?;
                }
                if *lighting_only {
                    f.write_str(":lighting-only")?;
                }
                Ok(())
            }
        }
    }
}

impl FromStr for SourceSpec {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "simple" => Ok(SourceSpec::Simple),
            _ if s.starts_with("tum:") => match &s["tum:".len()..] {
                "" => Err("source \"tum:\" needs a directory: tum:DIR".into()),
                dir => Ok(SourceSpec::Tum(PathBuf::from(dir))),
            },
            _ if s.starts_with("world:") => SourceSpec::parse_world(&s["world:".len()..]),
            _ if s.starts_with("mcap:") => match &s["mcap:".len()..] {
                "" => Err("source \"mcap:\" needs a file: mcap:FILE".into()),
                file => Ok(SourceSpec::Mcap(PathBuf::from(file))),
            },
            _ if s.starts_with("ros2:") => match &s["ros2:".len()..] {
                "" => Err("source \"ros2:\" needs a bag: ros2:BAG.mcap".into()),
                file => Ok(SourceSpec::Ros2(PathBuf::from(file))),
            },
            _ => Err(format!(
                "unknown source {s:?}; available: simple, tum:DIR, world:ENV:RUN, mcap:FILE, ros2:BAG.mcap"
            )),
        }
    }
}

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
    let cleanup = node.try_cleanup_dead_nodes();
    info!(cleaned = cleanup.cleanups, failed = cleanup.failed_cleanups, "cleaned up dead iceoryx2 nodes");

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
        let (s, _) = crate::mcap_source::replay::run(&cfg, &node, &names, file)?;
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
mod tests {
    use super::*;

    #[test]
    fn source_spec_parsing() {
        assert_eq!("simple".parse::<SourceSpec>(), Ok(SourceSpec::Simple));
        let tum = "tum:/data/fr1".parse::<SourceSpec>().unwrap();
        assert_eq!(tum, SourceSpec::Tum(PathBuf::from("/data/fr1")));
        assert_eq!(tum.to_string(), "tum:/data/fr1");
        assert!("tum:".parse::<SourceSpec>().is_err());
        let m = "mcap:/logs/run.mcap".parse::<SourceSpec>().unwrap();
        assert_eq!(m, SourceSpec::Mcap(PathBuf::from("/logs/run.mcap")));
        assert_eq!(m.to_string(), "mcap:/logs/run.mcap");
        assert!("mcap:".parse::<SourceSpec>().is_err());
        let r = "ros2:/bags/robot.mcap".parse::<SourceSpec>().unwrap();
        assert_eq!(r, SourceSpec::Ros2(PathBuf::from("/bags/robot.mcap")));
        assert_eq!(r.to_string(), "ros2:/bags/robot.mcap");
        assert!("ros2:".parse::<SourceSpec>().is_err());
        assert!("camera".parse::<SourceSpec>().is_err());
        assert_eq!(SourceSpec::Simple.to_string(), "simple");
    }

    #[test]
    fn world_spec_parsing() {
        let w = "world:office:change2".parse::<SourceSpec>().unwrap();
        assert_eq!(
            w,
            SourceSpec::World {
                env: Environment::Office,
                run: RunSpec::Change(2),
                path: PathKind::Robot,
                route: None,
                depth: DepthSensor::Kinect,
                pose_noise: false,
                light: LightModel::Flat,
                lighting_only: false,
            }
        );
        assert_eq!(w.to_string(), "world:office:change2");
        for s in [
            "world:office:change1:route=offset",
            "world:office:change1:route=offset:0.6",
            "world:home:baseline:handheld:route=reversed:depth=stereo:pose-noise",
            "world:presentation:change3:route=brisk",
            "world:presentation:change2:route=handheld",
            "world:office:change1:route=baseline:depth=stereo",
            "world:office:change1:light=field",
            "world:home:change2:route=offset:0.6:depth=stereo:light=field:pose-noise:lighting-only",
        ] {
            let spec = s.parse::<SourceSpec>().unwrap();
            assert_eq!(spec.to_string(), s);
            assert_eq!(spec.to_string().parse::<SourceSpec>(), Ok(spec));
        }
        let o = "world:office:change1:depth=stereo:route=offset:0.45".parse::<SourceSpec>().unwrap();
        assert!(matches!(
            o,
            SourceSpec::World { route: Some(Route::Offset { mm: 450 }), depth: DepthSensor::Stereo, .. }
        ));
        for bad in [
            "world:office:change1:route=offset:5",
            "world:office:change1:route=offset:0.1",
            "world:office:change1:route=sideways",
            "world:office:change1:route=",
            "world:office:change1:depth=lidar",
            "world:office:change1:route=reversed:0.5",
            "world:office:change1:light=studio",
            "world:office:baseline:lighting-only",
        ] {
            let e = bad.parse::<SourceSpec>().unwrap_err();
            assert!(e.contains("expected world:"), "{bad}: {e}");
        }
        let h = "world:home:baseline:handheld:pose-noise".parse::<SourceSpec>().unwrap();
        assert_eq!(h.to_string(), "world:home:baseline:handheld:pose-noise");
        assert_eq!(h.to_string().parse::<SourceSpec>(), Ok(h));
        assert_eq!(
            "world:presentation".parse::<SourceSpec>().map(|s| s.to_string()),
            Ok("world:presentation:baseline".to_owned())
        );
        for bad in ["world:", "world:kitchen:baseline", "world:home:change0", "world:home:baseline:drone"] {
            assert!(bad.parse::<SourceSpec>().is_err(), "{bad}");
        }
    }

    #[test]
    fn world_source_publishes_ground_truth_next_to_each_frame() {
        use crate::truth_channel::TruthSubscriber;
        let prefix = format!("vigil/test-sensors-driver-world-{}", std::process::id());
        let node =
            NodeBuilder::new().signal_handling_mode(SignalHandlingMode::Disabled).create::<Ipc>().unwrap();
        let names = ServiceNames::new(&prefix).unwrap();
        let sub = TruthSubscriber::new(&node, &names).unwrap();
        let cfg = DriverConfig {
            source: "world:office:change1".parse().unwrap(),
            fps: 20.0,
            frames: 3,
            width_px: 32,
            height_px: 24,
            prefix,
            log_every: Duration::ZERO,
            ..DriverConfig::default()
        };
        // Receive while the sensor runs: its ports (and their samples) go when it ends.
        let sensor = std::thread::spawn(move || run(cfg));
        let (mut table, mut truths) = (None, Vec::new());
        let deadline = Instant::now() + Duration::from_secs(20);
        while (table.is_none() || truths.len() < 3) && Instant::now() < deadline {
            if let Some(t) = sub.receive_objects().unwrap() {
                table = Some(t);
            }
            while let Some(t) = sub.receive().unwrap() {
                truths.push(t);
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        let s = sensor.join().unwrap().unwrap();
        assert_eq!((s.frames_published, s.stop), (3, StopReason::EndOfSource));
        let (version, table) = table.unwrap();
        assert_eq!(version, 1);
        assert!(table.objects.iter().any(|o| o.change == crate::classes::ChangeKind::Added));
        assert_eq!(truths.len(), 3);
        for (frame_id, t) in truths.iter().enumerate() {
            assert_eq!((t.header.frame_id, t.header.stream_id), (frame_id as u64, s.stream_id));
            assert_eq!(t.object_ids.len(), 32 * 24);
            assert!(t.object_ids.iter().all(|&id| table.get(id).is_some()));
        }
    }

    #[test]
    fn summary_json() {
        let s = RunSummary {
            frames_published: 3,
            last_frame_id: Some(2),
            stream_id: 77,
            elapsed_s: 0.5,
            stop: StopReason::EndOfSource,
        };
        assert_eq!(
            s.to_json(),
            r#"{"frames_published":3,"last_frame_id":2,"stream_id":77,"rate_hz":6.000,"stop_reason":"end_of_source"}"#
        );
        let none = RunSummary { frames_published: 0, last_frame_id: None, elapsed_s: 0.0, ..s };
        assert!(none.to_json().contains(r#""last_frame_id":null"#));
        assert!(none.to_json().contains(r#""rate_hz":0.000"#));
    }

    #[test]
    fn stream_ids_differ_and_are_nonzero() {
        let a = new_stream_id();
        std::thread::sleep(Duration::from_millis(1));
        assert_ne!(a, new_stream_id());
        assert_ne!(a, 0);
    }

    #[test]
    fn runs_a_finite_unpaced_source() {
        let prefix = format!("vigil/test-sensors-driver-{}", std::process::id());
        let cfg = DriverConfig {
            fps: 0.0,
            frames: 5,
            width_px: 32,
            height_px: 24,
            prefix,
            ..DriverConfig::default()
        };
        let s = run(cfg).unwrap();
        assert_eq!((s.frames_published, s.last_frame_id, s.stop), (5, Some(4), StopReason::EndOfSource));
    }

    #[test]
    fn gives_up_waiting_for_a_subscriber() {
        let prefix = format!("vigil/test-sensors-driver-wait-{}", std::process::id());
        let cfg = DriverConfig {
            frames: 1,
            width_px: 32,
            height_px: 24,
            prefix,
            wait_for_subscriber: Duration::from_millis(50),
            ..DriverConfig::default()
        };
        assert!(matches!(run(cfg), Err(DriverError::NoSubscriber { .. })));
    }

    #[test]
    fn rejects_bad_settings() {
        assert!(matches!(
            run(DriverConfig { fps: -1.0, ..DriverConfig::default() }),
            Err(DriverError::InvalidConfig(_))
        ));
        assert!(matches!(
            run(DriverConfig { prefix: "a b".into(), ..DriverConfig::default() }),
            Err(DriverError::Names(_))
        ));
        assert!(matches!(
            run(DriverConfig { width_px: 0, ..DriverConfig::default() }),
            Err(DriverError::Source(SourceError::InvalidConfig(_)))
        ));
    }
}
