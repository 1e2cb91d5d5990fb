//! A doorbell the stage workers ring when they hand the mission something (a change
//! assessment, a VLM answer, a registration result, a trained vocabulary), so that whoever
//! collects their outcomes can wait for them instead of polling on a timer.
//!
//! The mission's loop still collects on its iceoryx2 tick; the in-process mission tests wait
//! on the bell ([`Doorbell::wait_past`]), so they neither sleep nor spin. A ring carries no
//! data: the outcomes stay in each worker's own bounded queue, and a ring nobody waits for
//! costs one counter increment.

use std::sync::{Arc, Condvar, Mutex, PoisonError};
use std::time::Instant;

/// A shared ring counter and the condition variable that announces it (cheap to clone).
#[derive(Debug, Clone, Default)]
pub struct Doorbell(Arc<(Mutex<u64>, Condvar)>);

impl Doorbell {
    /// Rings: wakes every waiter.
    pub fn ring(&self) {
        let (count, cv) = &*self.0;
        let mut n = count.lock().unwrap_or_else(PoisonError::into_inner);
        *n = n.wrapping_add(1);
        cv.notify_all();
    }

    /// How many times it has rung (read before collecting, then [`Self::wait_past`] it).
    pub fn rings(&self) -> u64 {
        *self.0.0.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Waits until it has rung since `seen` was read, or until `deadline`; returns the count
    /// then. A ring between reading `seen` and this call is not missed.
    pub fn wait_past(&self, seen: u64, deadline: Instant) -> u64 {
        let (count, cv) = &*self.0;
        let mut n = count.lock().unwrap_or_else(PoisonError::into_inner);
        while *n == seen {
            let Some(left) = deadline.checked_duration_since(Instant::now()).filter(|d| !d.is_zero()) else {
                break;
            };
            n = cv.wait_timeout(n, left).unwrap_or_else(PoisonError::into_inner).0;
        }
        *n
    }
}

/// Rings its doorbell when dropped, on a panic's unwinding too ([`Doorbell::ring_on_drop`]).
#[derive(Debug)]
pub struct RingOnDrop(Doorbell);

impl Drop for RingOnDrop {
    fn drop(&mut self) {
        self.0.ring();
    }
}

impl Doorbell {
    /// A guard that rings when dropped: a worker thread takes it first, so that whatever it
    /// hands over (or its panic) is visible before the ring.
    pub fn ring_on_drop(&self) -> RingOnDrop {
        RingOnDrop(self.clone())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn a_ring_from_another_thread_ends_the_wait_and_none_is_missed() {
        let bell = Doorbell::default();
        let seen = bell.rings();
        // Rung before the wait starts: the wait returns at once.
        bell.ring();
        let far = Instant::now() + Duration::from_secs(60);
        assert_eq!(bell.wait_past(seen, far), seen + 1);
        let seen = bell.rings();
        let ringer = bell.clone();
        let t = std::thread::spawn(move || ringer.ring());
        assert_eq!(bell.wait_past(seen, far), seen + 1);
        t.join().unwrap();
        // Nobody rings: the deadline ends the wait with the count unchanged.
        assert_eq!(bell.wait_past(seen + 1, Instant::now() + Duration::from_millis(10)), seen + 1);
    }
}
