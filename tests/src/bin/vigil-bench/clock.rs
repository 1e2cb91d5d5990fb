//! The one clock every benchmark process stamps with: `CLOCK_MONOTONIC`, which is system-wide
//! on Linux, so a stamp taken in one process can be subtracted from one taken in another.
//! (`std::time::Instant` reads the same clock but does not expose its value.)

/// Nanoseconds of `CLOCK_MONOTONIC` (since an unspecified, system-wide origin).
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `clock_gettime` only writes one `timespec` through the valid, exclusive pointer
    // it is given; CLOCK_MONOTONIC is always available on Linux, so it cannot fail.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    debug_assert_eq!(rc, 0, "clock_gettime(CLOCK_MONOTONIC) failed");
    (ts.tv_sec as u64) * 1_000_000_000 + ts.tv_nsec as u64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn is_monotonic_and_tracks_instant() {
        let a = monotonic_ns();
        let t = std::time::Instant::now();
        std::thread::sleep(std::time::Duration::from_millis(5));
        let b = monotonic_ns();
        assert!(b >= a);
        let elapsed = t.elapsed().as_nanos() as u64;
        assert!(b - a + 1_000_000 >= elapsed, "{} vs {elapsed}", b - a);
    }
}
