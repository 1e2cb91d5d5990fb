//! Rate-limited logging for bad input: the first occurrence of a kind is logged at once,
//! then at most one line per interval carrying how many were suppressed in between.
//! A flood of malformed frames therefore costs a counter increment, not a log storm.

use std::collections::HashMap;
use std::hash::Hash;
use std::time::{Duration, Instant};

/// Per-key limiter. The key set is small and fixed (e.g. rejection reasons), so the map is
/// bounded by the number of kinds.
#[derive(Debug)]
pub struct RateLimiter<K> {
    interval: Duration,
    state: HashMap<K, (Instant, u64)>,
}

impl<K: Eq + Hash + Copy> RateLimiter<K> {
    /// One line per `interval` per key.
    pub fn new(interval: Duration) -> Self {
        Self { interval, state: HashMap::new() }
    }

    /// Returns `Some(suppressed)` when a line should be logged now (with the number of
    /// occurrences suppressed since the last line), `None` to stay quiet.
    pub fn check(&mut self, key: K, now: Instant) -> Option<u64> {
        match self.state.get_mut(&key) {
            None => {
                self.state.insert(key, (now, 0));
                Some(0)
            }
            Some((last, suppressed)) => {
                if now.duration_since(*last) >= self.interval {
                    let n = *suppressed;
                    *last = now;
                    *suppressed = 0;
                    Some(n)
                } else {
                    *suppressed += 1;
                    None
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_then_suppressed_then_summary() {
        let mut r = RateLimiter::new(Duration::from_secs(5));
        let t0 = Instant::now();
        assert_eq!(r.check("a", t0), Some(0));
        assert_eq!(r.check("a", t0 + Duration::from_secs(1)), None);
        assert_eq!(r.check("a", t0 + Duration::from_secs(2)), None);
        assert_eq!(r.check("b", t0 + Duration::from_secs(2)), Some(0));
        assert_eq!(r.check("a", t0 + Duration::from_secs(6)), Some(2));
    }
}
