//! A clock that steps: a source wrapper that moves every stamp from frame `at_frame` on by a
//! fixed step (forward or back) — what a sensor computer publishes when NTP or a GPS fix
//! steps its clock mid-run, or a driver restarts on another time base. The pixels, poses and
//! ground truth are untouched. Used by `vigil-sensor --stamp-step FRAME:SECONDS`.

use std::str::FromStr;

use crate::source::{FrameMeta, MetaRewrite, Rewritten};

/// Largest accepted step, seconds (a day either way; beyond it is a broken clock, not a step).
pub const MAX_STEP_S: f64 = 86_400.0;

/// From frame `at_frame` (0-based, counted by the wrapper) on, stamps move by `step_ns`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StampStep {
    /// First frame with the moved stamp.
    pub at_frame: u64,
    /// The step, nanoseconds (negative: the clock went back).
    pub step_ns: i64,
}

/// Why a `--stamp-step` text was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "expected FRAME:SECONDS (a frame index and a finite step of at most {MAX_STEP_S} s either way), got {0:?}"
)]
pub struct ParseStepError(pub String);

impl FromStr for StampStep {
    type Err = ParseStepError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = || ParseStepError(s.into());
        let (frame, secs) = s.split_once(':').ok_or_else(bad)?;
        let at_frame = frame.trim().parse::<u64>().map_err(|_| bad())?;
        let step_s = secs.trim().parse::<f64>().map_err(|_| bad())?;
        if !step_s.is_finite() || step_s.abs() > MAX_STEP_S {
            return Err(bad());
        }
        Ok(Self { at_frame, step_ns: (step_s * 1e9).round() as i64 })
    }
}

impl StampStep {
    /// The stamp frame `i` carries.
    pub fn apply(&self, i: u64, stamp_ns: u64) -> u64 {
        if i < self.at_frame { stamp_ns } else { stamp_ns.saturating_add_signed(self.step_ns) }
    }
}

impl MetaRewrite for StampStep {
    fn rewrite(&mut self, i: u64, meta: &mut FrameMeta) {
        meta.stamp_ns = self.apply(i, meta.stamp_ns);
    }
}

/// Wraps a source; see the module docs.
pub type SteppedClock = Rewritten<StampStep>;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::source::FrameSource;

    #[test]
    fn steps_parse_and_apply_from_their_frame() {
        let s: StampStep = "120:-3600".parse().unwrap();
        assert_eq!(s, StampStep { at_frame: 120, step_ns: -3_600_000_000_000 });
        let t = 10_000_000_000_000;
        assert_eq!(s.apply(119, t), t);
        assert_eq!(s.apply(120, t), t - 3_600_000_000_000);
        // Never below zero.
        assert_eq!(s.apply(500, 5), 0);
        let f: StampStep = "0:0.5".parse().unwrap();
        assert_eq!(f.apply(0, 1), 500_000_001);
        for bad in ["", "120", "x:1", "1:nan", "1:inf", "-1:3", "1:90000", "1:2:3"] {
            assert!(bad.parse::<StampStep>().is_err(), "{bad:?} accepted");
        }
    }

    #[test]
    fn the_wrapped_source_keeps_pixels_and_poses() {
        let spec: crate::driver::SourceSpec = "world:office:change1".parse().unwrap();
        let open = || crate::driver::open_source(&spec, 32, 24, 1, 0, 30.0).unwrap();
        let mut plain = open();
        let mut stepped = SteppedClock::new(open(), StampStep { at_frame: 2, step_ns: -1_000_000_000 });
        let l = plain.layout();
        let (mut c1, mut d1) = (vec![0; l.color_len()], vec![0; l.depth_len()]);
        let (mut c2, mut d2) = (vec![0; l.color_len()], vec![0; l.depth_len()]);
        // The synthetic stamps start at each source's construction: compare offsets from frame 0.
        let mut first = None;
        for i in 0..4 {
            let a = plain.next_into(&mut c1, &mut d1).unwrap().unwrap();
            let b = stepped.next_into(&mut c2, &mut d2).unwrap().unwrap();
            assert_eq!((c1 == c2, d1 == d2), (true, true));
            assert_eq!(a.world_from_camera, b.world_from_camera);
            let (a0, b0) = *first.get_or_insert((a.stamp_ns, b.stamp_ns));
            let want = (a.stamp_ns - a0) as i64 - if i < 2 { 0 } else { 1_000_000_000 };
            assert_eq!(b.stamp_ns as i64 - b0 as i64, want, "frame {i}");
        }
    }
}
