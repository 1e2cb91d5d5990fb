//! The mission's clock, injected: every time the mission reads (when a run started, when the
//! sensor last spoke, when the periodic assessment is due, the wall-clock stamps of run ids,
//! archive manifests and registration records) comes from one [`Clock`] it is given.
//!
//! The agent runs on [`Clock::system`]. The in-process mission tests run on a
//! [`Clock::manual`] one and move it with [`Clock::advance`], so "the sensor went silent for
//! five seconds" or "a run stopped ten seconds after it started" is a fixed fact of the test,
//! not a sleep and not a race with the machine's load.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// A monotonic clock and the wall clock beside it (cheap to clone; clones share the time).
#[derive(Debug, Clone, Default)]
pub struct Clock(Option<Arc<Manual>>);

/// A clock that moves only when told to.
#[derive(Debug)]
struct Manual {
    /// The monotonic instant it started at.
    start: Instant,
    /// The wall clock at `start`, ns since the Unix epoch.
    wall_start_ns: u64,
    /// How far it has been moved, ns.
    advanced_ns: AtomicU64,
}

impl Clock {
    /// The machine's clocks: [`Instant::now`] and [`SystemTime::now`].
    pub fn system() -> Self {
        Self(None)
    }

    /// A clock that stands still at wall time `wall_ns` (ns since the Unix epoch) until
    /// [`Self::advance`] moves it.
    pub fn manual(wall_ns: u64) -> Self {
        Self(Some(Arc::new(Manual { start: Instant::now(), wall_start_ns: wall_ns, advanced_ns: 0.into() })))
    }

    /// Moves a manual clock (both its monotonic and its wall time) forward by `by`; a system
    /// clock cannot be moved and ignores it.
    pub fn advance(&self, by: Duration) {
        if let Some(m) = &self.0 {
            let ns = u64::try_from(by.as_nanos()).unwrap_or(u64::MAX);
            m.advanced_ns.fetch_add(ns, Ordering::Relaxed);
        }
    }

    /// The monotonic time now.
    pub fn now(&self) -> Instant {
        match &self.0 {
            None => Instant::now(),
            Some(m) => m.start + Duration::from_nanos(m.advanced_ns.load(Ordering::Relaxed)),
        }
    }

    /// The wall time now, ns since the Unix epoch (0 for a clock set before 1970).
    pub fn wall_ns(&self) -> u64 {
        match &self.0 {
            None => SystemTime::now()
                .duration_since(UNIX_EPOCH)
                .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)),
            Some(m) => m.wall_start_ns.saturating_add(m.advanced_ns.load(Ordering::Relaxed)),
        }
    }

    /// The wall time now, ms since the Unix epoch.
    pub fn wall_ms(&self) -> u64 {
        self.wall_ns() / 1_000_000
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_manual_clock_moves_only_when_told_and_its_clones_move_with_it() {
        let clock = Clock::manual(1_700_000_000_000_000_000);
        let seen = clock.clone();
        let t0 = clock.now();
        assert_eq!(seen.now(), t0);
        assert_eq!(seen.wall_ms(), 1_700_000_000_000);
        clock.advance(Duration::from_millis(1500));
        assert_eq!(seen.now().duration_since(t0), Duration::from_millis(1500));
        assert_eq!(seen.wall_ms(), 1_700_000_001_500);
    }

    #[test]
    fn the_system_clock_follows_the_machine() {
        let clock = Clock::system();
        let before = SystemTime::now().duration_since(UNIX_EPOCH).unwrap().as_millis() as u64;
        let t0 = clock.now();
        clock.advance(Duration::from_secs(3600));
        assert!(clock.now().duration_since(t0) < Duration::from_secs(60));
        let wall = clock.wall_ms();
        assert!(wall >= before && wall < before + 60_000, "{wall} vs {before}");
    }
}
