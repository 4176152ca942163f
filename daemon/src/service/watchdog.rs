//! The watchdog: if the control task misses its deadline while the drive is on, the drive goes to 0.
//!
//! The control task beats the [`Heartbeat`] at every control update. A separate thread (not the
//! tokio reactor, not the control thread) checks it every few milliseconds; when the drive is on
//! and the last beat is older than the deadline it trips: it records why, calls the backend's kill
//! switch (which sets the drive to 0 on the instrument without waiting for the control task) and
//! leaves the tripped flag set so the guard refuses to drive again until the run ends.
//!
//! On the simulated backend the bead layer is computed on the control thread between control
//! updates while the shaker's virtual clock stands still: that time is the simulated world's,
//! not the control task's, so [`Heartbeat::world_begin`] / [`Heartbeat::world_end`] leave it out
//! of the deadline. A world that does not catch up within [`WORLD_DEADLINE`] (a simulation that
//! no longer advances) trips the watchdog all the same, naming the layer.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The longest the simulated world may take for one control update's worth of virtual time.
pub const WORLD_DEADLINE: Duration = Duration::from_secs(20);

/// A kill switch: drive to 0 out of band. Returns whether it reached the instrument.
pub type KillSwitch = Box<dyn Fn() -> bool + Send>;

/// What the control task and the watchdog share.
pub struct Heartbeat {
    epoch: Instant,
    last_beat_ns: AtomicU64,
    drive_on: AtomicBool,
    tripped: AtomicBool,
    /// The simulated world is being computed (virtual time stands still).
    world: AtomicBool,
    deadline_ns: AtomicU64,
    trips: AtomicU64,
    reason: Mutex<String>,
    kill: Mutex<Option<KillSwitch>>,
}

impl std::fmt::Debug for Heartbeat {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Heartbeat")
            .field("drive_on", &self.drive_on.load(Ordering::Relaxed))
            .field("tripped", &self.tripped.load(Ordering::Relaxed))
            .finish()
    }
}

impl Heartbeat {
    pub fn new(deadline: Duration) -> Self {
        Self {
            epoch: Instant::now(),
            last_beat_ns: AtomicU64::new(0),
            drive_on: AtomicBool::new(false),
            tripped: AtomicBool::new(false),
            world: AtomicBool::new(false),
            deadline_ns: AtomicU64::new(deadline.as_nanos() as u64),
            trips: AtomicU64::new(0),
            reason: Mutex::new(String::new()),
            kill: Mutex::new(None),
        }
    }

    fn now_ns(&self) -> u64 {
        self.epoch.elapsed().as_nanos() as u64
    }

    /// Called by the control task at every update.
    pub fn beat(&self) {
        self.last_beat_ns.store(self.now_ns(), Ordering::Release);
    }

    /// The simulated world (the bead layer) is computed from now on: no deadline meanwhile.
    pub fn world_begin(&self) {
        self.world.store(true, Ordering::Release);
    }

    /// The world caught up: the deadline runs again from now.
    pub fn world_end(&self) {
        self.beat();
        self.world.store(false, Ordering::Release);
    }

    pub fn set_drive_on(&self, on: bool) {
        if on {
            // Turning on counts as a beat, so a long idle before it is not a missed deadline.
            self.beat();
        }
        self.drive_on.store(on, Ordering::Release);
    }

    /// Is the drive output on (as last switched through the guard)?
    pub fn drive_on(&self) -> bool {
        self.drive_on.load(Ordering::Acquire)
    }

    pub fn tripped(&self) -> bool {
        self.tripped.load(Ordering::Acquire)
    }

    pub fn trips(&self) -> u64 {
        self.trips.load(Ordering::Relaxed)
    }

    pub fn trip_reason(&self) -> String {
        self.reason.lock().map(|r| r.clone()).unwrap_or_default()
    }

    /// Installs the backend's kill switch for the coming run and clears an earlier trip.
    pub fn arm(&self, kill: Option<KillSwitch>) {
        if let Ok(mut k) = self.kill.lock() {
            *k = kill;
        }
        self.tripped.store(false, Ordering::Release);
        self.drive_on.store(false, Ordering::Release);
        self.world.store(false, Ordering::Release);
        self.beat();
    }

    /// Removes the kill switch (the run's instruments are gone).
    pub fn disarm(&self) {
        self.drive_on.store(false, Ordering::Release);
        if let Ok(mut k) = self.kill.lock() {
            *k = None;
        }
    }

    /// Calls the kill switch now (drive 0 out of band), e.g. when a pause lands.
    pub fn kill_now(&self) -> bool {
        self.drive_on.store(false, Ordering::Release);
        self.kill
            .lock()
            .ok()
            .and_then(|k| k.as_ref().map(|f| f()))
            .unwrap_or(false)
    }

    /// One watchdog check; returns true if it tripped now.
    pub fn check(&self) -> bool {
        if !self.drive_on.load(Ordering::Acquire) || self.tripped() {
            return false;
        }
        let now = self.now_ns();
        let last = self.last_beat_ns.load(Ordering::Acquire);
        let world = self.world.load(Ordering::Acquire);
        let deadline = if world {
            WORLD_DEADLINE.as_nanos() as u64
        } else {
            self.deadline_ns.load(Ordering::Relaxed)
        };
        let late = now.saturating_sub(last);
        if late <= deadline {
            return false;
        }
        if let Ok(mut r) = self.reason.lock() {
            *r = if world {
                format!(
                    "the simulated bead layer did not catch up with the shaker within {:.0} s \
                     (a stuck simulation)",
                    late as f64 / 1e9
                )
            } else {
                format!(
                    "control task missed its deadline: no update for {:.0} ms (deadline {:.0} ms)",
                    late as f64 / 1e6,
                    deadline as f64 / 1e6
                )
            };
        }
        self.tripped.store(true, Ordering::Release);
        self.trips.fetch_add(1, Ordering::Relaxed);
        let reached = self
            .kill
            .lock()
            .ok()
            .and_then(|k| k.as_ref().map(|f| f()))
            .unwrap_or(false);
        tracing::error!(
            reached,
            "watchdog tripped: {}; drive set to 0",
            self.trip_reason()
        );
        self.drive_on.store(false, Ordering::Release);
        true
    }
}

/// Starts the watchdog thread; it stops when `stop` is set.
pub fn spawn(
    heartbeat: Arc<Heartbeat>,
    stop: Arc<AtomicBool>,
) -> std::io::Result<std::thread::JoinHandle<()>> {
    std::thread::Builder::new()
        .name("shaker-watchdog".into())
        .spawn(move || {
            while !stop.load(Ordering::Acquire) {
                heartbeat.check();
                std::thread::sleep(Duration::from_millis(5));
            }
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trips_only_when_the_drive_is_on_and_beats_stop() {
        let hb = Heartbeat::new(Duration::from_millis(20));
        let killed = Arc::new(AtomicBool::new(false));
        let k = killed.clone();
        hb.arm(Some(Box::new(move || {
            k.store(true, Ordering::SeqCst);
            true
        })));
        std::thread::sleep(Duration::from_millis(40));
        assert!(!hb.check(), "drive off: no trip however long the silence");
        hb.set_drive_on(true);
        for _ in 0..5 {
            std::thread::sleep(Duration::from_millis(5));
            hb.beat();
            assert!(!hb.check());
        }
        std::thread::sleep(Duration::from_millis(40));
        assert!(hb.check());
        assert!(killed.load(Ordering::SeqCst));
        assert!(hb.tripped());
        assert!(hb.trip_reason().contains("deadline"));
        assert!(!hb.check(), "trips once");
    }

    #[test]
    fn time_spent_computing_the_simulated_world_is_not_a_missed_deadline() {
        let hb = Heartbeat::new(Duration::from_millis(20));
        hb.arm(None);
        hb.set_drive_on(true);
        hb.world_begin();
        std::thread::sleep(Duration::from_millis(40));
        assert!(!hb.check(), "world time is excluded");
        hb.world_end();
        assert!(!hb.check(), "the deadline restarts at world_end");
        std::thread::sleep(Duration::from_millis(40));
        assert!(hb.check(), "a stall after the world caught up still trips");
    }
}
