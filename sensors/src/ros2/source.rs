//! [`Ros2Source`]: a ROS 2 bag as a [`FrameSource`], streamed: messages are read in file
//! order, colour images wait (bounded) for their depth partner and for the TF after their
//! stamp, and a frame is decoded straight into the caller's buffers when it is complete. The
//! policies (pairing, registration, TF, bounds, damage) are the [module](super)'s.

use std::collections::{HashMap, VecDeque};
use std::path::{Path, PathBuf};

use ipc_types::FrameLayout;
use tracing::{debug, info, warn};

use super::bag::{self, BagMessage, BagReader, Plan, PoseSource};
use super::images::DEPTH_M_PER_UNIT;
use super::msgs::{self, Header};
use super::tf::{TfBuffer, TfLimits};
use super::{Ros2Error, Ros2Options, SIM_IDS_TOPIC};
use crate::classes::ObjectTable;
use crate::source::{FrameMeta, FrameSource, FrameTruth, SourceError, WorldFromCamera, check_buffers};

mod decode;

/// Images queued per stream at most (besides the byte cap).
const MAX_QUEUED_PER_STREAM: usize = 64;
/// Skips of one kind logged individually before only powers of two are.
const LOG_FIRST: u64 = 3;

/// What a bag source skipped, and why it stopped.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct Ros2Counters {
    /// Frames produced.
    pub frames: u64,
    /// Messages read.
    pub messages: u64,
    /// Colour images without a depth image within the slop.
    pub unpaired_color: u64,
    /// Depth images no colour image took.
    pub unpaired_depth: u64,
    /// Images whose stamp is not after the previous one of their topic.
    pub out_of_order: u64,
    /// The first out-of-order image, for the summary.
    pub first_out_of_order: Option<String>,
    /// Frames without a pose at their stamp (TF missing, not yet there at the wait bound, or
    /// across a gap).
    pub missing_tf: u64,
    /// The first missing-TF reason, for the summary.
    pub first_missing_tf: Option<String>,
    /// Images that did not decode (wrong data length, corrupt JPEG/PNG, wrong size).
    pub bad_images: u64,
    /// Messages of a used topic that are not valid CDR of their type.
    pub bad_messages: u64,
    /// Images decided early because the queues reached their bound.
    pub forced_by_bound: u64,
    /// Where a truncated or corrupt bag stopped.
    pub truncated: Option<String>,
}

impl Ros2Counters {
    /// One line for people: frames made, what was skipped and the first reason of each kind.
    pub fn summary(&self) -> String {
        let mut s = format!("{} frames from {} messages", self.frames, self.messages);
        let mut skip = |n: u64, what: &str, first: &Option<String>| {
            if n > 0 {
                s.push_str(&format!("; {n} {what}"));
                if let Some(f) = first {
                    s.push_str(&format!(" (first: {f})"));
                }
            }
        };
        skip(self.unpaired_color, "colour images without depth within the slop", &None);
        skip(self.out_of_order, "out-of-order images skipped", &self.first_out_of_order);
        skip(self.missing_tf, "frames without TF skipped", &self.first_missing_tf);
        skip(self.bad_images, "damaged images skipped", &None);
        skip(self.bad_messages, "undecodable messages skipped", &None);
        if let Some(t) = &self.truncated {
            s.push_str(&format!("; the bag is damaged, read up to it: {t}"));
        }
        s
    }
}

fn seconds(ns: u64) -> String {
    format!("{}.{:09}", ns / 1_000_000_000, ns % 1_000_000_000)
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Role {
    Color,
    Depth,
    Ids,
    Tf { is_static: bool },
    Pose,
    Ignore,
}

struct Queued {
    stamp_ns: u64,
    data: Vec<u8>,
}

struct Pair {
    stamp_ns: u64,
    color: Vec<u8>,
    depth: Vec<u8>,
    ids: Option<Vec<u8>>,
}

impl Pair {
    fn bytes(&self) -> usize {
        self.color.len() + self.depth.len() + self.ids.as_ref().map_or(0, Vec::len)
    }
}

/// A ROS 2 bag as a frame source. See the [module](super) documentation.
pub struct Ros2Source {
    path: PathBuf,
    opts: Ros2Options,
    plan: Plan,
    layout: FrameLayout,
    reader: BagReader,
    roles: HashMap<u16, Role>,
    tf: TfBuffer,
    colors: VecDeque<Queued>,
    depths: VecDeque<Queued>,
    ids: VecDeque<Queued>,
    waiting: VecDeque<Pair>,
    queued_bytes: usize,
    newest: [Option<u64>; 3],
    eof: bool,
    summary_logged: bool,
    counters: Ros2Counters,
    objects: Option<ObjectTable>,
    depth_mm: Vec<u16>,
    zbuf: Vec<u16>,
    truth_ids: Vec<u16>,
    truth: Option<WorldFromCamera>,
    primed: Option<(Pair, WorldFromCamera)>,
}

impl std::fmt::Debug for Ros2Source {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Ros2Source")
            .field("path", &self.path)
            .field("plan", &self.plan)
            .field("counters", &self.counters)
            .finish_non_exhaustive()
    }
}

fn pose_of(iso: &nalgebra::Isometry3<f64>) -> WorldFromCamera {
    let t = iso.translation.vector;
    let q = iso.rotation.into_inner();
    let s = if q.w < 0.0 { -1.0 } else { 1.0 };
    WorldFromCamera::from_parts([t.x, t.y, t.z], [s * q.i, s * q.j, s * q.k, s * q.w])
}

fn should_log(n: u64) -> bool {
    n <= LOG_FIRST || n.is_power_of_two()
}

impl Ros2Source {
    /// Opens a bag: scans its beginning, picks the topics and frames, and reads on to the
    /// first complete frame, so a bag that cannot give one fails here with the reason.
    pub fn open(path: &Path, opts: Ros2Options) -> Result<Self, Ros2Error> {
        opts.validate()?;
        let catalog = bag::scan(path, &opts)?;
        let plan = bag::plan(path, &catalog, &opts)?;
        let objects = match &catalog.sim_objects {
            Some(json) if plan.sim_ids => match serde_json::from_str::<ObjectTable>(json) {
                Ok(t) => Some(t),
                Err(e) => {
                    warn!(file = %path.display(), "the simulation object table does not parse ({e}); no ground truth");
                    None
                }
            },
            _ => None,
        };
        let (w, h) = plan.color.size_px;
        info!(
            file = %path.display(),
            color = %plan.color.topic,
            depth = %plan.depth.topic,
            camera_info = %plan.info_topic,
            camera_frame = %plan.camera_frame,
            fixed_frame = %plan.fixed_frame,
            poses = ?plan.poses,
            registered = plan.unregistered.is_none(),
            width_px = w,
            height_px = h,
            sim_truth = objects.is_some(),
            "opened ROS 2 bag"
        );
        let tf = TfBuffer::new(TfLimits {
            max_gap_ns: (opts.max_tf_gap_s * 1e9).round() as u64,
            ..TfLimits::default()
        });
        let mut s = Self {
            path: path.to_owned(),
            reader: BagReader::open(path)?,
            layout: FrameLayout { width_px: w, height_px: h },
            opts,
            plan,
            roles: HashMap::new(),
            tf,
            colors: VecDeque::new(),
            depths: VecDeque::new(),
            ids: VecDeque::new(),
            waiting: VecDeque::new(),
            queued_bytes: 0,
            newest: [None; 3],
            eof: false,
            summary_logged: false,
            counters: Ros2Counters::default(),
            objects,
            depth_mm: Vec::new(),
            zbuf: Vec::new(),
            truth_ids: vec![0; w as usize * h as usize],
            truth: None,
            primed: None,
        };
        match s.next_pair()? {
            Some(p) => s.primed = Some(p),
            None => {
                let c = &s.counters;
                return Err(Ros2Error::NoFrames { path: s.path.clone(), detail: c.summary() });
            }
        }
        Ok(s)
    }

    /// The topics and frames in use.
    pub fn plan(&self) -> &Plan {
        &self.plan
    }

    /// What was skipped so far.
    pub fn counters(&self) -> &Ros2Counters {
        &self.counters
    }

    /// The simulation object table, when the bag carries Vigil's ground truth.
    pub fn objects(&self) -> Option<&ObjectTable> {
        self.objects.as_ref()
    }

    fn role(&mut self, m: &BagMessage) -> Role {
        if let Some(r) = self.roles.get(&m.channel) {
            return *r;
        }
        let p = &self.plan;
        let role = if m.encoding != "cdr" {
            Role::Ignore
        } else if m.topic == p.color.topic {
            Role::Color
        } else if m.topic == p.depth.topic {
            Role::Depth
        } else if p.sim_ids && m.topic == SIM_IDS_TOPIC && m.schema == msgs::IMAGE {
            Role::Ids
        } else if let PoseSource::Topic { topic, .. } = &p.poses
            && *topic == m.topic
        {
            Role::Pose
        } else {
            match bag::tf_topic(&m.topic, &m.schema) {
                Some(true) => Role::Tf { is_static: true },
                Some(false) if p.poses == PoseSource::Tf => Role::Tf { is_static: false },
                _ => Role::Ignore,
            }
        };
        self.roles.insert(m.channel, role);
        role
    }

    fn bad_message(&mut self, topic: &str, e: &msgs::CdrError) {
        self.counters.bad_messages += 1;
        if should_log(self.counters.bad_messages) {
            warn!(topic, count = self.counters.bad_messages, "message skipped: {e}");
        }
    }

    /// Reads one message into the queues / TF buffer; `false` at the end of the bag.
    fn read_one(&mut self) -> Result<bool, Ros2Error> {
        let Some(m) = self.reader.next_message()? else {
            self.eof = true;
            self.counters.truncated = self.reader.damage.clone();
            return Ok(false);
        };
        self.counters.messages += 1;
        let role = self.role(&m);
        match role {
            Role::Ignore => {}
            Role::Color | Role::Depth | Role::Ids => {
                let header = match msgs::decode::<Header>(&m.data) {
                    Ok(h) => h,
                    Err(e) => {
                        self.bad_message(&m.topic, &e);
                        return Ok(true);
                    }
                };
                let Some(stamp_ns) = header.stamp.to_ns() else {
                    self.counters.bad_messages += 1;
                    return Ok(true);
                };
                let k = match role {
                    Role::Color => 0,
                    Role::Depth => 1,
                    _ => 2,
                };
                if let Some(previous) = self.newest[k].filter(|&n| stamp_ns <= n) {
                    self.counters.out_of_order += 1;
                    self.counters.first_out_of_order.get_or_insert_with(|| {
                        format!(
                            "{}: stamp {} s is not after the previous image's {} s",
                            m.topic,
                            seconds(stamp_ns),
                            seconds(previous)
                        )
                    });
                    if should_log(self.counters.out_of_order) {
                        warn!(
                            topic = %m.topic,
                            stamp_ns,
                            previous_ns = previous,
                            count = self.counters.out_of_order,
                            "image stamp not after the previous one of its topic (out of order): skipped"
                        );
                    }
                    return Ok(true);
                }
                self.newest[k] = Some(stamp_ns);
                self.queued_bytes += m.data.len();
                let q = Queued { stamp_ns, data: m.data };
                match role {
                    Role::Color => self.colors.push_back(q),
                    Role::Depth => self.depths.push_back(q),
                    _ => self.ids.push_back(q),
                }
            }
            Role::Tf { is_static } => match msgs::decode::<msgs::TfMessage>(&m.data) {
                Ok(tf) => self.tf.insert_message(&tf, is_static),
                Err(e) => self.bad_message(&m.topic, &e),
            },
            Role::Pose => {
                let PoseSource::Topic { odometry, child_frame, .. } = &self.plan.poses else {
                    return Ok(true);
                };
                let decoded = if *odometry {
                    msgs::decode::<msgs::OdometryPose>(&m.data).map(|o| (o.header, o.child_frame_id, o.pose))
                } else {
                    msgs::decode::<msgs::PoseStamped>(&m.data)
                        .map(|p| (p.header, child_frame.clone(), p.pose))
                };
                match decoded {
                    Ok((h, child, pose)) => match h.stamp.to_ns() {
                        Some(ns) => self.tf.insert(&h.frame_id, &child, ns, &pose),
                        None => self.counters.bad_messages += 1,
                    },
                    Err(e) => self.bad_message(&m.topic, &e),
                }
            }
        }
        Ok(true)
    }

    /// Colour images waiting for depth must be decided now. At the byte bound the images
    /// waiting for TF (older) are decided first.
    fn pairing_at_bound(&self) -> bool {
        (self.queued_bytes > self.opts.max_buffer_bytes && self.waiting.is_empty())
            || self.colors.len() > MAX_QUEUED_PER_STREAM
    }

    /// Pairs waiting for TF must be decided now.
    fn posing_at_bound(&self) -> bool {
        self.queued_bytes > self.opts.max_buffer_bytes || self.waiting.len() > MAX_QUEUED_PER_STREAM
    }

    fn pop_depth(&mut self) {
        if let Some(d) = self.depths.pop_front() {
            self.queued_bytes = self.queued_bytes.saturating_sub(d.data.len());
            self.counters.unpaired_depth += 1;
        }
    }

    /// Pairs the colour images that can be decided (see the module documentation).
    fn pair(&mut self) {
        let slop = (self.opts.slop_s * 1e9).round() as u64;
        // Depth no future colour image can take.
        let floor = self.colors.front().map(|c| c.stamp_ns).or(self.newest[0].map(|n| n + 1));
        if let Some(floor) = floor {
            while self.depths.front().is_some_and(|d| d.stamp_ns.saturating_add(slop) < floor) {
                self.pop_depth();
            }
        }
        while self.depths.len() > MAX_QUEUED_PER_STREAM {
            self.pop_depth();
        }
        while self.ids.len() > MAX_QUEUED_PER_STREAM {
            if let Some(i) = self.ids.pop_front() {
                self.queued_bytes = self.queued_bytes.saturating_sub(i.data.len());
            }
        }
        while let Some(c) = self.colors.front() {
            let c_stamp = c.stamp_ns;
            while self.depths.front().is_some_and(|d| d.stamp_ns.saturating_add(slop) < c_stamp) {
                self.pop_depth();
            }
            let forced = self.pairing_at_bound();
            let decidable =
                self.eof || forced || self.newest[1].is_some_and(|d| d >= c_stamp.saturating_add(slop));
            if !decidable {
                break;
            }
            if forced && !self.eof {
                self.counters.forced_by_bound += 1;
            }
            let Some(c) = self.colors.pop_front() else { break };
            self.queued_bytes = self.queued_bytes.saturating_sub(c.data.len());
            let best = self
                .depths
                .iter()
                .enumerate()
                .map(|(i, d)| (i, d.stamp_ns.abs_diff(c.stamp_ns)))
                .filter(|&(_, dt)| dt <= slop)
                .min_by_key(|&(_, dt)| dt)
                .map(|(i, _)| i);
            let Some(i) = best else {
                self.counters.unpaired_color += 1;
                debug!(stamp_ns = c.stamp_ns, "colour image without depth within the slop: skipped");
                continue;
            };
            for _ in 0..i {
                self.pop_depth();
            }
            let Some(d) = self.depths.pop_front() else { break };
            self.queued_bytes = self.queued_bytes.saturating_sub(d.data.len());
            while self.ids.front().is_some_and(|x| x.stamp_ns < c.stamp_ns) {
                if let Some(x) = self.ids.pop_front() {
                    self.queued_bytes = self.queued_bytes.saturating_sub(x.data.len());
                }
            }
            let ids = if self.ids.front().is_some_and(|x| x.stamp_ns == c.stamp_ns) {
                self.ids.pop_front().map(|x| {
                    self.queued_bytes = self.queued_bytes.saturating_sub(x.data.len());
                    x.data
                })
            } else {
                None
            };
            let pair = Pair { stamp_ns: c.stamp_ns, color: c.data, depth: d.data, ids };
            self.queued_bytes += pair.bytes();
            self.waiting.push_back(pair);
        }
    }

    /// The oldest waiting pair with its pose, once its TF is decided; skips (and counts) the
    /// pairs without one.
    fn resolve(&mut self) -> Option<(Pair, WorldFromCamera)> {
        let wait = (self.opts.tf_wait_s * 1e9).round() as u64;
        while let Some(p) = self.waiting.front() {
            let stamp = p.stamp_ns;
            let looked = self.tf.lookup(&self.plan.fixed_frame, &self.plan.camera_frame, stamp);
            let waited_enough = self.newest[0].is_some_and(|n| n > stamp.saturating_add(wait));
            let forced = self.posing_at_bound();
            match looked {
                Err(e) if e.may_resolve_later() && !self.eof && !waited_enough && !forced => return None,
                result => {
                    if forced && !self.eof && result.is_err() {
                        self.counters.forced_by_bound += 1;
                    }
                    let p = self.waiting.pop_front()?;
                    self.queued_bytes = self.queued_bytes.saturating_sub(p.bytes());
                    match result {
                        Ok(iso) => return Some((p, pose_of(&iso))),
                        Err(e) => {
                            self.counters.missing_tf += 1;
                            let reason = e.to_string();
                            if should_log(self.counters.missing_tf) {
                                warn!(
                                    stamp_ns = stamp,
                                    count = self.counters.missing_tf,
                                    "no pose at the image's stamp: frame skipped: {reason}"
                                );
                            }
                            self.counters.first_missing_tf.get_or_insert(reason);
                        }
                    }
                }
            }
        }
        None
    }

    /// Reads on until the next frame is complete; `None` at the end of the bag.
    fn next_pair(&mut self) -> Result<Option<(Pair, WorldFromCamera)>, Ros2Error> {
        if let Some(p) = self.primed.take() {
            return Ok(Some(p));
        }
        loop {
            self.pair();
            if let Some(p) = self.resolve() {
                return Ok(Some(p));
            }
            if self.eof {
                self.pair();
                return Ok(self.resolve());
            }
            self.read_one()?;
        }
    }

    fn log_summary(&mut self) {
        if self.summary_logged {
            return;
        }
        self.summary_logged = true;
        let c = &self.counters;
        info!(
            file = %self.path.display(),
            summary = %c.summary(),
            frames = c.frames,
            messages = c.messages,
            unpaired_color = c.unpaired_color,
            unpaired_depth = c.unpaired_depth,
            out_of_order = c.out_of_order,
            missing_tf = c.missing_tf,
            bad_images = c.bad_images,
            bad_messages = c.bad_messages,
            forced_by_bound = c.forced_by_bound,
            tf = ?self.tf.counters,
            "ROS 2 bag finished"
        );
        if let Some(t) = &c.truncated {
            warn!(file = %self.path.display(), "the bag is damaged: read up to the damage {t}");
        }
    }
}

impl FrameSource for Ros2Source {
    fn layout(&self) -> FrameLayout {
        self.layout
    }

    /// The next complete frame. An image that does not decode is skipped and counted; an
    /// encoding that cannot be converted is an error.
    fn next_into(&mut self, color: &mut [u8], depth: &mut [u8]) -> Result<Option<FrameMeta>, SourceError> {
        check_buffers(&self.layout, color, depth)?;
        loop {
            let Some((pair, pose)) = self.next_pair()? else {
                self.truth = None;
                self.log_summary();
                return Ok(None);
            };
            if !self.decode(&pair, color, depth)? {
                continue;
            }
            self.counters.frames += 1;
            self.truth = Some(pose);
            debug!(stamp_ns = pair.stamp_ns, "read ROS 2 frame");
            return Ok(Some(FrameMeta {
                stamp_ns: pair.stamp_ns,
                intrinsics: self.plan.intrinsics,
                depth_m_per_unit: DEPTH_M_PER_UNIT,
                world_from_camera: pose,
            }));
        }
    }

    /// With Vigil's simulation topics in the bag: the frame's object ids and its pose (a bag
    /// holds one pose per frame, so the truth pose is the header pose).
    fn truth(&self) -> Option<FrameTruth<'_>> {
        self.objects.as_ref()?;
        Some(FrameTruth { object_ids: &self.truth_ids, world_from_camera: self.truth? })
    }
}
