//! `vigil-sensor --source mcap:FILE`: replays a recorded run into a fresh agent. Recorded
//! keyframes are published as frames (exact pose, intrinsics and depth; colour from the
//! JPEG), and the recorded detector answers are published on the `detections` service, so no
//! detector runs.
//!
//! Lockstep, for determinism: after each frame the replay waits (up to [`NOTICE_WAIT`]) for
//! the agent's keyframe notice, and a detection is published only once its keyframe was
//! announced, rewritten to the replayed frame and stream id and to the agent's current
//! query-set version (when its query texts match the recorded ones; otherwise it is skipped
//! and counted). Detections the original agent refused (e.g. expired) are not replayed.
//! `--fps` > 0 additionally spaces the frames.

use std::collections::{HashMap, VecDeque};
use std::path::Path;
use std::time::{Duration, Instant};

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use ipc_types::services::{self, Ipc, KEYFRAMES_SUBSCRIBER_BUFFER};
use ipc_types::{DetectionHeader, FrameLayout, KeyframeNotice, QuerySet, ServiceNames};
use tracing::{debug, info, warn};

use super::{DriverConfig, DriverError, RunSummary, StopReason, new_stream_id, still_running};
use crate::mcap_source::reader::{RecordedKeyframe, Recording, ReplayError, ReplayEvent};
use crate::publish::FramePublisher;
use crate::source::{FrameMeta, FrameSource, Intrinsics, SourceError, WorldFromCamera, check_buffers};

/// Longest wait for the agent to announce a replayed keyframe.
pub const NOTICE_WAIT: Duration = Duration::from_secs(5);
/// Announced frame ids remembered at most (oldest forgotten first).
const ANNOUNCED_MAX: usize = 4096;

/// What a replay did besides publishing frames.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct ReplayCounters {
    /// Detections published.
    pub detections_published: u64,
    /// Recorded detections the original agent refused (not replayed).
    pub detections_refused_originally: u64,
    /// Detections whose keyframe was not replayed or not announced.
    pub detections_without_keyframe: u64,
    /// Detections whose query texts differ from the agent's active set.
    pub detections_query_mismatch: u64,
    /// Keyframes the agent did not announce within [`NOTICE_WAIT`].
    pub keyframes_not_announced: u64,
    /// Detections not sent (loan or send failure).
    pub detection_publish_failures: u64,
    /// Keyframes the reader skipped as incomplete.
    pub incomplete_keyframes: u64,
    /// Where a truncated file stopped, if it did.
    pub truncated: Option<String>,
}

/// A frame source over one recorded keyframe at a time.
struct OneFrame {
    layout: FrameLayout,
    next: Option<Box<RecordedKeyframe>>,
}

impl FrameSource for OneFrame {
    fn layout(&self) -> FrameLayout {
        self.layout
    }

    fn next_into(&mut self, color: &mut [u8], depth: &mut [u8]) -> Result<Option<FrameMeta>, SourceError> {
        check_buffers(&self.layout, color, depth)?;
        let Some(k) = self.next.take() else { return Ok(None) };
        if k.width_px != self.layout.width_px || k.height_px != self.layout.height_px {
            return Err(SourceError::InvalidConfig(format!(
                "recorded keyframe {} is {}×{}, the replay publishes {}×{}",
                k.frame_id, k.width_px, k.height_px, self.layout.width_px, self.layout.height_px
            )));
        }
        depth.copy_from_slice(&k.depth_le);
        match &k.color {
            Some(rgb) => color.copy_from_slice(rgb),
            None => color.fill(128),
        }
        let [fx_px, fy_px, cx_px, cy_px] = k.intrinsics;
        Ok(Some(FrameMeta {
            stamp_ns: k.stamp_ns,
            intrinsics: Intrinsics { fx_px, fy_px, cx_px, cy_px },
            depth_m_per_unit: k.depth_m_per_unit,
            world_from_camera: WorldFromCamera::from_parts(k.translation_m, k.quat_xyzw),
        }))
    }
}

struct Agentside {
    notices: Subscriber<Ipc, KeyframeNotice, ()>,
    queries: Subscriber<Ipc, QuerySet, ()>,
    detections: Publisher<Ipc, [u8], DetectionHeader>,
    query_set: Option<QuerySet>,
    announced: HashMap<u64, u64>,
    order: VecDeque<u64>,
}

impl Agentside {
    fn drain(&mut self, stream_id: u64) {
        while let Ok(Some(s)) = self.queries.receive() {
            self.query_set = Some(*s.payload());
        }
        while let Ok(Some(s)) = self.notices.receive() {
            let n = *s.payload();
            if n.stream_id == stream_id {
                self.announced.insert(n.frame_id, n.run_id);
                self.order.push_back(n.frame_id);
                if self.order.len() > ANNOUNCED_MAX
                    && let Some(old) = self.order.pop_front()
                {
                    self.announced.remove(&old);
                }
            }
        }
    }
}

fn port<E: std::fmt::Debug>(what: &'static str) -> impl FnOnce(E) -> DriverError {
    move |e| DriverError::InvalidConfig(format!("iceoryx2 {what}: {e:?}"))
}

/// Replays `path` under `cfg.prefix` until the log ends, `cfg.frames` keyframes were sent, or
/// SIGINT/SIGTERM.
pub fn run(
    cfg: &DriverConfig,
    node: &Node<Ipc>,
    names: &ServiceNames,
    path: &Path,
) -> Result<(RunSummary, ReplayCounters), DriverError> {
    let src = |e: ReplayError| DriverError::Source(SourceError::Dataset(Box::new(e)));
    let (w, h) = Recording::first_layout(path).map_err(src)?;
    let layout = FrameLayout { width_px: w, height_px: h };
    let stream_id = new_stream_id();
    let mut publisher = FramePublisher::new(node, names, layout, stream_id, cfg.run_id)?;
    let detections = services::detections_service(node, names)
        .map_err(port("detections service"))?
        .publisher_builder()
        .initial_max_slice_len(64 * 1024)
        .allocation_strategy(AllocationStrategy::PowerOfTwo)
        .max_loaned_samples(1)
        .create()
        .map_err(port("detections publisher"))?;
    let notices = services::keyframes_service(node, names)
        .map_err(port("keyframes service"))?
        .subscriber_builder()
        .buffer_size(KEYFRAMES_SUBSCRIBER_BUFFER)
        .create()
        .map_err(port("keyframes subscriber"))?;
    let queries = services::queries_service(node, names)
        .map_err(port("queries service"))?
        .subscriber_builder()
        .create()
        .map_err(port("queries subscriber"))?;
    let mut agent = Agentside {
        notices,
        queries,
        detections,
        query_set: None,
        announced: HashMap::new(),
        order: VecDeque::new(),
    };
    info!(file = %path.display(), width_px = w, height_px = h, stream_id, "replaying a recorded run");
    if !cfg.wait_for_subscriber.is_zero() {
        let deadline = Instant::now() + cfg.wait_for_subscriber;
        while publisher.subscriber_count() == 0 {
            if Instant::now() >= deadline {
                return Err(DriverError::NoSubscriber {
                    service: names.frames()?.to_string(),
                    waited_s: cfg.wait_for_subscriber.as_secs_f64(),
                });
            }
            if !still_running(node, Duration::from_millis(10)) {
                break;
            }
        }
    }

    let mut rec = Recording::open(path).map_err(src)?;
    let mut c = ReplayCounters::default();
    // Recorded (stream, frame) → replayed frame id.
    let mut replayed: HashMap<(u64, u64), u64> = HashMap::new();
    let mut source = OneFrame { layout, next: None };
    let (start, mut published, mut last_frame_id) = (Instant::now(), 0u64, None);
    let period = (cfg.fps > 0.0).then(|| Duration::from_secs_f64(1.0 / cfg.fps));
    let mut next_at = Instant::now();
    let stop = loop {
        if !still_running(node, Duration::ZERO) {
            break StopReason::Signal;
        }
        if cfg.frames != 0 && published >= cfg.frames {
            break StopReason::EndOfSource;
        }
        let event = match rec.next_event() {
            Ok(Some(e)) => e,
            Ok(None) => break StopReason::EndOfSource,
            Err(e) => return Err(src(e)),
        };
        match event {
            ReplayEvent::Keyframe(k) => {
                if let Some(p) = period {
                    let now = Instant::now();
                    if next_at > now && !still_running(node, next_at - now) {
                        break StopReason::Signal;
                    }
                    next_at = Instant::now() + p;
                }
                let key = (k.stream_id, k.frame_id);
                source.next = Some(k);
                let Some(p) = publisher.publish_from(&mut source)? else { continue };
                replayed.insert(key, p.frame_id);
                published += 1;
                last_frame_id = Some(p.frame_id);
                // Lockstep: the agent takes (and announces) this frame before the next one.
                let deadline = Instant::now() + NOTICE_WAIT;
                loop {
                    agent.drain(stream_id);
                    if agent.announced.contains_key(&p.frame_id) {
                        break;
                    }
                    if Instant::now() >= deadline {
                        c.keyframes_not_announced += 1;
                        debug!(frame_id = p.frame_id, "replayed keyframe not announced");
                        break;
                    }
                    if !still_running(node, Duration::from_millis(1)) {
                        break;
                    }
                }
            }
            ReplayEvent::Detection(d) => {
                if !d.fused {
                    c.detections_refused_originally += 1;
                    continue;
                }
                agent.drain(stream_id);
                // A late subscriber gets the agent's query set (history) on its next update.
                let deadline = Instant::now() + NOTICE_WAIT;
                while agent.query_set.is_none()
                    && Instant::now() < deadline
                    && still_running(node, Duration::from_millis(2))
                {
                    agent.drain(stream_id);
                }
                let Some(&frame_id) = replayed.get(&(d.stream_id, d.frame_id)) else {
                    c.detections_without_keyframe += 1;
                    continue;
                };
                let Some(&run_id) = agent.announced.get(&frame_id) else {
                    c.detections_without_keyframe += 1;
                    continue;
                };
                let version = match &agent.query_set {
                    Some(q) if q.to_vec() == d.queries => q.version,
                    _ => {
                        c.detections_query_mismatch += 1;
                        if c.detections_query_mismatch == 1 {
                            warn!(recorded = ?d.queries, active = ?agent.query_set.map(|q| q.to_vec()),
                                "the agent's queries differ from the recorded ones; detections skipped");
                        }
                        continue;
                    }
                };
                let header = DetectionHeader {
                    frame_id,
                    stream_id,
                    run_id,
                    query_set_version: version,
                    stamp_ns: 0,
                    mask_width_px: d.mask_width_px,
                    mask_height_px: d.mask_height_px,
                    mask_count: d.mask_count,
                    mask_format: d.mask_format,
                    ..DetectionHeader::default()
                };
                let sent =
                    agent.detections.loan_slice_uninit(d.masks.len()).map_err(|e| format!("{e:?}")).and_then(
                        |mut s| {
                            *s.user_header_mut() = header;
                            s.write_from_slice(&d.masks).send().map_err(|e| format!("{e:?}"))
                        },
                    );
                match sent {
                    Ok(_) => c.detections_published += 1,
                    Err(e) => {
                        c.detection_publish_failures += 1;
                        warn!(frame_id, "replayed detection not sent: {e}");
                    }
                }
            }
        }
    };
    c.incomplete_keyframes = rec.counters.incomplete_keyframes;
    c.truncated = rec.counters.truncated.clone();
    if let Some(t) = &c.truncated {
        warn!("the recording ends early (crash?): {t}; replayed what was complete");
    }
    let summary = RunSummary {
        frames_published: published,
        last_frame_id,
        stream_id,
        elapsed_s: start.elapsed().as_secs_f64(),
        stop,
    };
    info!(frames = published, counters = ?c, "replay finished");
    Ok((summary, c))
}
