//! Order statistics of latency samples: nearest-rank percentiles over the sorted samples
//! (no interpolation, so every reported figure is a latency that was actually measured).

use serde::Serialize;

/// The nearest-rank `p`-th percentile (0 < p ≤ 100) of ascending `sorted` samples: the
/// smallest sample such that at least `p` % of the samples are ≤ it. `None` when empty.
pub fn nearest_rank(sorted: &[u64], p: f64) -> Option<u64> {
    if sorted.is_empty() {
        return None;
    }
    let n = sorted.len();
    let rank = ((p / 100.0) * n as f64).ceil() as usize;
    Some(sorted[rank.clamp(1, n) - 1])
}

/// Summary of one series of latencies, nanoseconds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Summary {
    /// Number of samples.
    pub n: usize,
    /// Smallest sample.
    pub min_ns: u64,
    /// Nearest-rank 50th percentile.
    pub median_ns: u64,
    /// Nearest-rank 99th percentile.
    pub p99_ns: u64,
    /// Largest sample.
    pub max_ns: u64,
}

impl Summary {
    /// Summarises `samples` (any order). `None` when empty.
    pub fn of(samples: &[u64]) -> Option<Self> {
        let mut sorted = samples.to_vec();
        sorted.sort_unstable();
        Some(Self {
            n: sorted.len(),
            min_ns: *sorted.first()?,
            median_ns: nearest_rank(&sorted, 50.0)?,
            p99_ns: nearest_rank(&sorted, 99.0)?,
            max_ns: *sorted.last()?,
        })
    }
}

/// Nanoseconds as microseconds (exact to the nanosecond).
pub fn us(ns: u64) -> f64 {
    ns as f64 / 1000.0
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    #[test]
    fn nearest_rank_definition() {
        let s: Vec<u64> = (1..=100).collect();
        assert_eq!(nearest_rank(&s, 50.0), Some(50));
        assert_eq!(nearest_rank(&s, 99.0), Some(99));
        assert_eq!(nearest_rank(&s, 100.0), Some(100));
        assert_eq!(nearest_rank(&[7], 99.0), Some(7));
        assert_eq!(nearest_rank(&[1, 2, 3, 4], 50.0), Some(2));
        assert_eq!(nearest_rank(&[1, 2, 3], 50.0), Some(2));
        assert_eq!(nearest_rank(&[], 50.0), None);
        // p99 of 10 samples is the largest one.
        let ten: Vec<u64> = (0..10).collect();
        assert_eq!(nearest_rank(&ten, 99.0), Some(9));
    }

    #[test]
    fn summary_sorts() {
        let s = Summary::of(&[5, 1, 4, 2, 3]).unwrap();
        assert_eq!((s.n, s.min_ns, s.median_ns, s.p99_ns, s.max_ns), (5, 1, 3, 5, 5));
        assert!(Summary::of(&[]).is_none());
        assert_eq!(us(1500), 1.5);
    }
}
