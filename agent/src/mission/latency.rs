//! Per-stage latency of the mission thread, on the monotonic clock (real time, whatever the
//! mission's injected clock says): a frame that becomes a keyframe, from the start of its
//! handling to the notice handed to the ports layer (validation, selection, the one copy of
//! its pixels, the CRC, the hand-offs to fusion, archive, recorder and registration); a
//! detection, from its arrival to fused or refused (join, back-projection, voxel maps,
//! clustering).
//!
//! Bound: the last [`WINDOW`] samples of each stage (a ring; the oldest is overwritten).
//! Status reports their median and maximum in microseconds (`latency_*_us_p50` / `_max`).

use std::time::Duration;

use ipc_types::CounterEntry;

/// Samples kept per stage.
pub const WINDOW: usize = 256;

/// The last [`WINDOW`] latencies of one stage, microseconds.
#[derive(Debug, Clone)]
pub struct LatencyWindow {
    ring: Vec<u32>,
    next: usize,
}

impl Default for LatencyWindow {
    fn default() -> Self {
        Self { ring: Vec::with_capacity(WINDOW), next: 0 }
    }
}

impl LatencyWindow {
    /// Adds one sample (saturating at u32::MAX µs, about 71 minutes).
    pub fn push(&mut self, d: Duration) {
        let us = u32::try_from(d.as_micros()).unwrap_or(u32::MAX);
        if self.ring.len() < WINDOW {
            self.ring.push(us);
        } else {
            self.ring[self.next] = us;
        }
        self.next = (self.next + 1) % WINDOW;
    }

    /// (median, maximum) of the window, µs; (0, 0) when empty.
    pub fn p50_max(&self) -> (u64, u64) {
        if self.ring.is_empty() {
            return (0, 0);
        }
        let mut s = self.ring.clone();
        s.sort_unstable();
        (u64::from(s[(s.len() - 1) / 2]), u64::from(s[s.len() - 1]))
    }

    /// Status counters `latency_<stage>_us_p50` and `latency_<stage>_us_max`.
    pub fn entries(&self, stage: &str) -> [CounterEntry; 2] {
        let (p50, max) = self.p50_max();
        [
            CounterEntry { name: format!("latency_{stage}_us_p50"), count: p50 },
            CounterEntry { name: format!("latency_{stage}_us_max"), count: max },
        ]
    }
}

/// The mission's stages.
#[derive(Debug, Clone, Default)]
pub struct StageLatency {
    /// Frame handled → keyframe notice (keyframes only).
    pub keyframe_notice: LatencyWindow,
    /// Detection arrived → fused or refused.
    pub detection_fused: LatencyWindow,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_window_keeps_the_last_samples_and_reports_median_and_max() {
        let mut w = LatencyWindow::default();
        assert_eq!(w.p50_max(), (0, 0));
        for us in [5, 1, 3] {
            w.push(Duration::from_micros(us));
        }
        assert_eq!(w.p50_max(), (3, 5));
        // A long first sample leaves the window once WINDOW newer ones came.
        let mut w = LatencyWindow::default();
        w.push(Duration::from_secs(1));
        for _ in 0..WINDOW {
            w.push(Duration::from_micros(10));
        }
        assert_eq!(w.p50_max(), (10, 10));
        assert_eq!(w.entries("x")[0].name, "latency_x_us_p50");
    }
}
