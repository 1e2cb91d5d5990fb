//! A bounded TF buffer: the transform tree of a bag (`/tf_static` and `/tf`, or a pose topic)
//! and lookups of `fixed_from_camera` at an image's stamp.
//!
//! Like tf2, every edge is `parent_from_child` with one parent per child; a lookup walks both
//! frames up to their common ancestor. Dynamic edges are interpolated at the stamp (linear
//! translation, slerp rotation) between the samples around it and never extrapolated; an
//! interpolation across more than the allowed gap fails (a bag whose TF stream stalls does not
//! invent poses). Static edges hold at every time.
//!
//! # Bounds
//! Each dynamic edge keeps the samples of the last [`TfLimits::cache_ns`] of its own stamps
//! (tf2's cache time, 10 s) and at most [`TfLimits::max_samples_per_edge`], oldest dropped
//! first; at most [`TfLimits::max_frames`] child frames are tracked, transforms of further
//! frames are ignored and counted ([`TfCounters::ignored_frames`]).

use std::collections::{HashMap, VecDeque};

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};

use super::msgs;

/// Bounds and tolerances of a [`TfBuffer`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TfLimits {
    /// History kept per dynamic edge, in its own stamps, nanoseconds.
    pub cache_ns: u64,
    /// Largest gap between two samples that a lookup interpolates across, nanoseconds.
    pub max_gap_ns: u64,
    /// Samples kept per dynamic edge at most.
    pub max_samples_per_edge: usize,
    /// Child frames tracked at most.
    pub max_frames: usize,
}

impl Default for TfLimits {
    fn default() -> Self {
        Self {
            cache_ns: 10_000_000_000,
            max_gap_ns: 1_000_000_000,
            max_samples_per_edge: 20_000,
            max_frames: 1024,
        }
    }
}

/// What the buffer dropped or refused.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct TfCounters {
    /// Transforms with a non-finite value or a zero quaternion.
    pub invalid: u64,
    /// Transforms of child frames past [`TfLimits::max_frames`].
    pub ignored_frames: u64,
    /// Dynamic transforms of a frame that also has a static parent (the static edge wins).
    pub static_conflicts: u64,
    /// Times a child frame changed parent (its history restarts).
    pub reparented: u64,
    /// Samples that arrived older than the edge's cached history.
    pub too_old: u64,
}

/// Why a lookup failed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TfError {
    /// No chain of known transforms joins the two frames.
    #[error(
        "no TF chain from {fixed:?} to {camera:?} (the camera's tree ends at {camera_root:?}, the fixed frame's at {fixed_root:?})"
    )]
    Unconnected {
        /// The fixed frame.
        fixed: String,
        /// The camera frame.
        camera: String,
        /// The top of the camera frame's tree.
        camera_root: String,
        /// The top of the fixed frame's tree.
        fixed_root: String,
    },
    /// The stamp lies after the newest sample of an edge (the transform may still arrive).
    #[error("TF {parent} -> {child} has no sample at or after {stamp_ns} ns yet (newest {newest_ns} ns)")]
    NotYet {
        /// Parent frame.
        parent: String,
        /// Child frame.
        child: String,
        /// The stamp looked up.
        stamp_ns: u64,
        /// The edge's newest sample.
        newest_ns: u64,
    },
    /// The stamp lies before the oldest sample kept of an edge.
    #[error("TF {parent} -> {child} has no sample at or before {stamp_ns} ns (oldest kept {oldest_ns} ns)")]
    TooEarly {
        /// Parent frame.
        parent: String,
        /// Child frame.
        child: String,
        /// The stamp looked up.
        stamp_ns: u64,
        /// The edge's oldest sample kept.
        oldest_ns: u64,
    },
    /// The samples around the stamp are further apart than allowed.
    #[error(
        "TF {parent} -> {child} has a gap of {:.3} s around {stamp_ns} ns (at most {:.3} s is interpolated)",
        *gap_ns as f64 * 1e-9, *max_gap_ns as f64 * 1e-9
    )]
    Gap {
        /// Parent frame.
        parent: String,
        /// Child frame.
        child: String,
        /// The stamp looked up.
        stamp_ns: u64,
        /// The gap, ns.
        gap_ns: u64,
        /// The allowed gap, ns.
        max_gap_ns: u64,
    },
    /// The tree has a loop or is absurdly deep.
    #[error("TF tree above {0:?} is a loop or deeper than {MAX_DEPTH} frames")]
    Loop(String),
}

impl TfError {
    /// Whether waiting for more of the bag may make the lookup succeed.
    pub fn may_resolve_later(&self) -> bool {
        matches!(self, TfError::NotYet { .. } | TfError::Unconnected { .. })
    }
}

/// Deepest tree walked.
pub const MAX_DEPTH: usize = 64;

#[derive(Debug)]
struct Edge {
    parent: String,
    /// Sorted by stamp, unique stamps.
    samples: VecDeque<(u64, Isometry3<f64>)>,
}

/// The transform tree. See the module documentation.
#[derive(Debug, Default)]
pub struct TfBuffer {
    limits: TfLimits,
    statics: HashMap<String, (String, Isometry3<f64>)>,
    dynamic: HashMap<String, Edge>,
    /// What was dropped.
    pub counters: TfCounters,
}

/// A ROS transform as an isometry; `None` when non-finite or the quaternion is zero.
pub fn isometry(t: &msgs::Transform) -> Option<Isometry3<f64>> {
    let (v, q) = (t.translation, t.rotation);
    let all = [v.x, v.y, v.z, q.x, q.y, q.z, q.w];
    if !all.iter().all(|x| x.is_finite()) {
        return None;
    }
    let q = Quaternion::new(q.w, q.x, q.y, q.z);
    if q.norm() < 1e-9 {
        return None;
    }
    Some(Isometry3::from_parts(Translation3::new(v.x, v.y, v.z), UnitQuaternion::from_quaternion(q)))
}

fn interpolate(a: &Isometry3<f64>, b: &Isometry3<f64>, s: f64) -> Isometry3<f64> {
    let t = a.translation.vector.lerp(&b.translation.vector, s);
    // `slerp` of antipodal quaternions is undefined; `try_slerp` falls back to the nearer end.
    let r =
        a.rotation.try_slerp(&b.rotation, s, 1e-12).unwrap_or(if s < 0.5 { a.rotation } else { b.rotation });
    Isometry3::from_parts(Translation3::from(t), r)
}

impl TfBuffer {
    /// An empty buffer.
    pub fn new(limits: TfLimits) -> Self {
        Self { limits, ..Self::default() }
    }

    fn frames(&self) -> usize {
        self.statics.len() + self.dynamic.len()
    }

    /// Adds a static transform `parent_from_child`.
    pub fn insert_static(&mut self, parent: &str, child: &str, t: &msgs::Transform) {
        let Some(iso) = isometry(t) else {
            self.counters.invalid += 1;
            return;
        };
        if !self.statics.contains_key(child) && self.frames() >= self.limits.max_frames {
            self.counters.ignored_frames += 1;
            return;
        }
        self.statics.insert(child.to_owned(), (parent.to_owned(), iso));
    }

    /// Adds a dynamic sample of `parent_from_child` at `stamp_ns`.
    pub fn insert(&mut self, parent: &str, child: &str, stamp_ns: u64, t: &msgs::Transform) {
        let Some(iso) = isometry(t) else {
            self.counters.invalid += 1;
            return;
        };
        if self.statics.contains_key(child) {
            self.counters.static_conflicts += 1;
            return;
        }
        if !self.dynamic.contains_key(child) && self.frames() >= self.limits.max_frames {
            self.counters.ignored_frames += 1;
            return;
        }
        let edge = self
            .dynamic
            .entry(child.to_owned())
            .or_insert_with(|| Edge { parent: parent.to_owned(), samples: VecDeque::new() });
        if edge.parent != parent {
            self.counters.reparented += 1;
            edge.parent = parent.to_owned();
            edge.samples.clear();
        }
        let newest = edge.samples.back().map_or(0, |s| s.0);
        if stamp_ns.saturating_add(self.limits.cache_ns) < newest {
            self.counters.too_old += 1;
            return;
        }
        match edge.samples.binary_search_by_key(&stamp_ns, |s| s.0) {
            Ok(i) => edge.samples[i].1 = iso,
            Err(i) => edge.samples.insert(i, (stamp_ns, iso)),
        }
        let newest = edge.samples.back().map_or(0, |s| s.0);
        // Keep one sample at or before the cache horizon, so a lookup right at it still works.
        let horizon = newest.saturating_sub(self.limits.cache_ns);
        while edge.samples.len() > 1
            && (edge.samples.len() > self.limits.max_samples_per_edge || edge.samples[1].0 <= horizon)
        {
            edge.samples.pop_front();
        }
    }

    /// Adds every transform of a `tf2_msgs/TFMessage`; `is_static` for `/tf_static`.
    pub fn insert_message(&mut self, msg: &msgs::TfMessage, is_static: bool) {
        for t in &msg.transforms {
            if is_static {
                self.insert_static(&t.header.frame_id, &t.child_frame_id, &t.transform);
            } else {
                match t.header.stamp.to_ns() {
                    Some(ns) => self.insert(&t.header.frame_id, &t.child_frame_id, ns, &t.transform),
                    None => self.counters.invalid += 1,
                }
            }
        }
    }

    /// Whether `frame` appears in the tree (as a parent or a child).
    pub fn knows(&self, frame: &str) -> bool {
        self.statics.contains_key(frame)
            || self.dynamic.contains_key(frame)
            || self.statics.values().any(|(p, _)| p == frame)
            || self.dynamic.values().any(|e| e.parent == frame)
    }

    /// `parent_from_child` of `child`'s edge at `stamp_ns`, with the parent; `Ok(None)` at a
    /// root.
    fn edge_at(&self, child: &str, stamp_ns: u64) -> Result<Option<(&str, Isometry3<f64>)>, TfError> {
        if let Some((parent, iso)) = self.statics.get(child) {
            return Ok(Some((parent, *iso)));
        }
        let Some(edge) = self.dynamic.get(child) else { return Ok(None) };
        let s = &edge.samples;
        let (Some(first), Some(last)) = (s.front(), s.back()) else { return Ok(None) };
        let names = || (edge.parent.clone(), child.to_owned());
        if stamp_ns > last.0 {
            let (parent, child) = names();
            return Err(TfError::NotYet { parent, child, stamp_ns, newest_ns: last.0 });
        }
        if stamp_ns < first.0 {
            let (parent, child) = names();
            return Err(TfError::TooEarly { parent, child, stamp_ns, oldest_ns: first.0 });
        }
        let iso = match s.binary_search_by_key(&stamp_ns, |x| x.0) {
            Ok(i) => s[i].1,
            Err(i) => {
                // 0 < i < len: first.0 < stamp < last.0.
                let ((ta, a), (tb, b)) = (s[i - 1], s[i]);
                let gap = tb - ta;
                if gap > self.limits.max_gap_ns {
                    let (parent, child) = names();
                    return Err(TfError::Gap {
                        parent,
                        child,
                        stamp_ns,
                        gap_ns: gap,
                        max_gap_ns: self.limits.max_gap_ns,
                    });
                }
                interpolate(&a, &b, (stamp_ns - ta) as f64 / gap as f64)
            }
        };
        Ok(Some((&edge.parent, iso)))
    }

    /// The ancestors of `frame` at `stamp_ns`, each with `ancestor_from_frame`, starting with
    /// `frame` itself (identity).
    fn ancestors(&self, frame: &str, stamp_ns: u64) -> Result<Vec<(String, Isometry3<f64>)>, TfError> {
        let mut out = vec![(frame.to_owned(), Isometry3::identity())];
        let mut current = frame.to_owned();
        let mut acc = Isometry3::identity();
        while let Some((parent, parent_from_current)) = self.edge_at(&current, stamp_ns)? {
            if out.len() > MAX_DEPTH || out.iter().any(|(f, _)| f == parent) {
                return Err(TfError::Loop(frame.to_owned()));
            }
            acc = parent_from_current * acc;
            current = parent.to_owned();
            out.push((current.clone(), acc));
        }
        Ok(out)
    }

    /// `fixed_from_camera` at `stamp_ns`.
    pub fn lookup(&self, fixed: &str, camera: &str, stamp_ns: u64) -> Result<Isometry3<f64>, TfError> {
        let up_camera = self.ancestors(camera, stamp_ns)?;
        let up_fixed = self.ancestors(fixed, stamp_ns)?;
        for (frame, ancestor_from_fixed) in &up_fixed {
            if let Some((_, ancestor_from_camera)) = up_camera.iter().find(|(f, _)| f == frame) {
                return Ok(ancestor_from_fixed.inverse() * ancestor_from_camera);
            }
        }
        let root = |v: &[(String, Isometry3<f64>)]| v.last().map_or_else(String::new, |(f, _)| f.clone());
        Err(TfError::Unconnected {
            fixed: fixed.to_owned(),
            camera: camera.to_owned(),
            camera_root: root(&up_camera),
            fixed_root: root(&up_fixed),
        })
    }

    /// Dynamic samples held in all (for tests of the bound).
    pub fn samples_held(&self) -> usize {
        self.dynamic.values().map(|e| e.samples.len()).sum()
    }
}

/// A pose as an isometry (the inverse of [`isometry`]'s input), for writing bags.
pub fn to_transform(iso: &Isometry3<f64>) -> msgs::Transform {
    let t: Vector3<f64> = iso.translation.vector;
    let q = iso.rotation.into_inner();
    msgs::Transform {
        translation: msgs::Vector3 { x: t.x, y: t.y, z: t.z },
        rotation: msgs::Quaternion { x: q.i, y: q.j, z: q.k, w: q.w },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tr(x: f64, y: f64, z: f64, yaw: f64) -> msgs::Transform {
        to_transform(&Isometry3::new(Vector3::new(x, y, z), Vector3::new(0.0, 0.0, yaw)))
    }

    fn close(a: &Isometry3<f64>, b: &Isometry3<f64>) -> bool {
        (a.translation.vector - b.translation.vector).norm() < 1e-9 && a.rotation.angle_to(&b.rotation) < 1e-9
    }

    #[test]
    fn chain_with_interpolation_and_common_ancestor() {
        let mut tf = TfBuffer::new(TfLimits::default());
        tf.insert_static("base_link", "camera_link", &tr(0.1, 0.0, 0.5, 0.0));
        tf.insert("map", "odom", 0, &tr(1.0, 0.0, 0.0, 0.0));
        tf.insert("odom", "base_link", 0, &tr(0.0, 0.0, 0.0, 0.0));
        tf.insert("odom", "base_link", 1_000_000, &tr(2.0, 0.0, 0.0, 1.0));
        tf.insert("map", "odom", 2_000_000, &tr(1.0, 0.0, 0.0, 0.0));
        let got = tf.lookup("map", "camera_link", 500_000).unwrap();
        let base = Isometry3::new(Vector3::new(1.0, 0.0, 0.0), Vector3::new(0.0, 0.0, 0.5));
        let want = Isometry3::translation(1.0, 0.0, 0.0) * base * Isometry3::translation(0.1, 0.0, 0.5);
        assert!(close(&got, &want), "{got} vs {want}");
        // Looking up between two siblings goes through their common ancestor.
        let odom_from_cam = tf.lookup("odom", "camera_link", 500_000).unwrap();
        assert!(close(&odom_from_cam, &(base * Isometry3::translation(0.1, 0.0, 0.5))));
        assert!(tf.knows("map") && tf.knows("camera_link") && !tf.knows("earth"));
    }

    #[test]
    fn refuses_to_extrapolate_or_bridge_gaps() {
        let limits = TfLimits { max_gap_ns: 100, ..TfLimits::default() };
        let mut tf = TfBuffer::new(limits);
        tf.insert("odom", "cam", 1000, &tr(0.0, 0.0, 0.0, 0.0));
        tf.insert("odom", "cam", 1050, &tr(0.0, 0.0, 0.0, 0.0));
        tf.insert("odom", "cam", 2000, &tr(0.0, 0.0, 0.0, 0.0));
        assert!(tf.lookup("odom", "cam", 1025).is_ok());
        let e = tf.lookup("odom", "cam", 3000).unwrap_err();
        assert!(e.may_resolve_later() && e.to_string().contains("no sample at or after"), "{e}");
        let e = tf.lookup("odom", "cam", 10).unwrap_err();
        assert!(!e.may_resolve_later() && e.to_string().contains("at or before"), "{e}");
        let e = tf.lookup("odom", "cam", 1500).unwrap_err();
        assert_eq!(
            e.to_string(),
            "TF odom -> cam has a gap of 0.000 s around 1500 ns (at most 0.000 s is interpolated)"
        );
        let e = tf.lookup("map", "cam", 1025).unwrap_err();
        assert!(e.may_resolve_later());
        assert!(e.to_string().contains("ends at \"odom\""), "{e}");
    }

    #[test]
    fn out_of_order_samples_are_sorted_and_history_is_bounded() {
        let limits = TfLimits { cache_ns: 1000, max_samples_per_edge: 50, ..TfLimits::default() };
        let mut tf = TfBuffer::new(limits);
        for t in (0..200u64).rev().chain(200..400) {
            tf.insert("odom", "cam", t * 10, &tr(t as f64, 0.0, 0.0, 0.0));
        }
        assert!(tf.samples_held() <= 50, "{}", tf.samples_held());
        let p = tf.lookup("odom", "cam", 3985).unwrap();
        assert!((p.translation.x - 398.5).abs() < 1e-9);
        assert!(tf.counters.too_old > 0);
        // Bad values are counted, not stored.
        let mut bad = tr(0.0, 0.0, 0.0, 0.0);
        bad.rotation = msgs::Quaternion::default();
        tf.insert("odom", "cam", 5000, &bad);
        bad.translation.x = f64::NAN;
        tf.insert_static("a", "b", &bad);
        assert_eq!(tf.counters.invalid, 2);
    }

    #[test]
    fn frame_count_is_bounded_and_loops_are_errors() {
        let mut tf = TfBuffer::new(TfLimits { max_frames: 3, ..TfLimits::default() });
        for i in 0..5 {
            tf.insert_static("root", &format!("f{i}"), &tr(0.0, 0.0, 0.0, 0.0));
        }
        assert_eq!(tf.counters.ignored_frames, 2);
        let mut tf = TfBuffer::new(TfLimits::default());
        tf.insert_static("a", "b", &tr(0.0, 0.0, 0.0, 0.0));
        tf.insert_static("b", "a", &tr(0.0, 0.0, 0.0, 0.0));
        assert!(matches!(tf.lookup("x", "a", 0), Err(TfError::Loop(_))));
    }
}
