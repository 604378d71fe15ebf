//! Who controls the rig and when they last proved they are alive ([`Control`]), read by
//! the sessions and by the streaming thread at every step; and the poison-tolerant [`lock`].

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

/// Locks a mutex, recovering it if a thread panicked while holding it: every value guarded
/// in the bridge (rig state, plan stores) stays consistent after a panic, and the rig must
/// keep venting rather than the bridge dying of a poisoned lock.
pub fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

/// The controlling client and its heartbeats, read by the streaming thread at every step
/// (so a run stops within one 20 ms step of its controller leaving or going silent, not at
/// the next poll of a watchdog).
#[derive(Debug)]
pub struct Control {
    /// Session id of the controller; 0 when nobody controls.
    owner: AtomicU64,
    /// The last heartbeat, microseconds after `epoch`.
    beat_us: AtomicU64,
    /// The last pong (the client's socket answering the session's pings), likewise.
    pong_us: AtomicU64,
    epoch: Instant,
}

impl Default for Control {
    fn default() -> Self {
        Self::new()
    }
}

impl Control {
    /// Nobody in control.
    pub fn new() -> Self {
        Self {
            owner: AtomicU64::new(0),
            beat_us: AtomicU64::new(0),
            pong_us: AtomicU64::new(0),
            epoch: Instant::now(),
        }
    }

    /// Makes session `id` (never 0) the controller if nobody is; returns whether it is now.
    pub fn claim(&self, id: u64) -> bool {
        let won = self
            .owner
            .compare_exchange(0, id, Ordering::SeqCst, Ordering::SeqCst)
            .is_ok();
        if won {
            self.beat();
            self.pong();
        }
        won
    }

    /// Gives up control if `id` holds it; returns whether it did.
    pub fn release(&self, id: u64) -> bool {
        self.owner
            .compare_exchange(id, 0, Ordering::SeqCst, Ordering::SeqCst)
            .is_ok()
    }

    /// Whether session `id` controls the rig now.
    pub fn is(&self, id: u64) -> bool {
        id != 0 && self.owner.load(Ordering::SeqCst) == id
    }

    /// Records a heartbeat of the controller.
    pub fn beat(&self) {
        let us = self.epoch.elapsed().as_micros() as u64;
        self.beat_us.store(us, Ordering::SeqCst);
    }

    /// Time since the last heartbeat (or claim, or execute).
    pub fn since_beat(&self) -> Duration {
        self.since(&self.beat_us)
    }

    /// Records a pong from the controller's socket: it reads what the bridge sends.
    pub fn pong(&self) {
        let us = self.epoch.elapsed().as_micros() as u64;
        self.pong_us.store(us, Ordering::SeqCst);
    }

    /// Time since the last pong (or claim, or execute).
    pub fn since_pong(&self) -> Duration {
        self.since(&self.pong_us)
    }

    fn since(&self, at: &AtomicU64) -> Duration {
        let now = self.epoch.elapsed().as_micros() as u64;
        Duration::from_micros(now.saturating_sub(at.load(Ordering::SeqCst)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_controller_at_a_time_and_only_it_releases() {
        let c = Control::new();
        assert!(c.claim(3));
        assert!(!c.claim(4), "a second client observes");
        assert!(!c.release(4), "only the controller gives up control");
        assert!(c.is(3) && !c.is(4) && !c.is(0));
        assert!(c.release(3));
        assert!(!c.is(3));
        assert!(c.claim(4));
        std::thread::sleep(Duration::from_millis(30));
        assert!(c.since_beat() >= Duration::from_millis(30));
        c.beat();
        assert!(c.since_beat() < Duration::from_millis(30));
    }
}
