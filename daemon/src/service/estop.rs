//! The e-stop: every way in, and the one path they all take to the drive.
//!
//! Ways in:
//! - **The `estop` request** over the unix socket or loopback TCP (`shaker estop`, or any
//!   client): the API authorises it (anyone with a role; a watcher once per
//!   `[socket] estop_cooldown_s`, by [`EstopRule`](super::auth::EstopRule)) and calls
//!   [`Shared::estop`](super::shared::Shared::estop).
//! - **SIGUSR1** (`shaker estop --signal`, and plain `shaker estop` by itself when the socket
//!   gives no e-stop within 200 ms, `cli/client/estop.rs`): [`spawn_signal_handler`] calls
//!   [`Shared::estop_by_signal`](super::shared::Shared::estop_by_signal). It needs no connection, so no flood can delay it, and no rule
//!   limits it (only the daemon's user, or root, can send it). The handler is installed
//!   ([`install_signal`]) before the daemon writes its pid, so the signal never kills it.
//!
//! The path: `Shared::estop` marks the run's [`EstopRequest`] (the first request's source and
//! time are kept), stops the queue and publishes `estop_request`. At its next control update the
//! guard (`GuardedShaker::check_requests` in [`super::guard`]) sees the mark, sets the drive to 0
//! and the output off on the instrument itself, and publishes `/safety` `estop` with
//! [`EstopRequest::record`] (source, request time, time to zero drive); the safe point then ends
//! the run as aborted.

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use super::error::{ServiceError, io};
use super::types::{EstopRecord, unix_now_s};

/// A run's e-stop mark: set by a request, read by the guard at every control update.
#[derive(Debug, Default)]
pub struct EstopRequest {
    set: AtomicBool,
    /// The first request since the run began: (source, Unix time, instant).
    first: Mutex<Option<(String, f64, Instant)>>,
}

impl EstopRequest {
    /// Marks the e-stop: the drive goes to 0 at the next control update. `source` says who
    /// asked (the first one is kept).
    pub fn request(&self, source: &str) {
        if let Ok(mut r) = self.first.lock() {
            r.get_or_insert((source.to_string(), unix_now_s(), Instant::now()));
        }
        self.set.store(true, Ordering::SeqCst);
    }

    pub fn is_set(&self) -> bool {
        self.set.load(Ordering::SeqCst)
    }

    /// What the `/safety` `estop` event carries, taken now: who asked, when, and how long the
    /// drive took to reach 0 since.
    pub fn record(&self) -> Option<EstopRecord> {
        let first = self.first.lock().ok().and_then(|r| r.clone());
        first.map(|(source, unix_s, at)| EstopRecord {
            source,
            requested_unix_s: unix_s,
            drive_zero_after_ms: Some(at.elapsed().as_secs_f64() * 1e3),
        })
    }

    /// Clears the mark (at the start of each run).
    pub fn clear(&self) {
        self.set.store(false, Ordering::SeqCst);
        if let Ok(mut r) = self.first.lock() {
            *r = None;
        }
    }
}

/// Installs the SIGUSR1 handler (before the pid is written, so that the signal never kills the
/// daemon with its default action).
pub fn install_signal() -> Result<tokio::signal::unix::Signal, ServiceError> {
    tokio::signal::unix::signal(tokio::signal::unix::SignalKind::user_defined1())
        .map_err(io("installing the SIGUSR1 (e-stop) handler"))
}

/// The e-stop path no client can block: each SIGUSR1 calls `estop` (the daemon gives
/// [`Shared::estop_by_signal`](super::shared::Shared::estop_by_signal)).
pub fn spawn_signal_handler(
    mut usr1: tokio::signal::unix::Signal,
    estop: impl Fn() + Send + 'static,
) -> tokio::task::JoinHandle<()> {
    tokio::spawn(async move {
        while usr1.recv().await.is_some() {
            estop();
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_first_request_is_kept_and_a_run_start_clears_it() {
        let r = EstopRequest::default();
        assert!(!r.is_set() && r.record().is_none());
        r.request("token operator via tcp");
        r.request("signal SIGUSR1");
        assert!(r.is_set());
        let rec = r.record().unwrap();
        assert_eq!(rec.source, "token operator via tcp");
        assert!(rec.drive_zero_after_ms.is_some_and(|ms| ms >= 0.0));
        r.clear();
        assert!(!r.is_set() && r.record().is_none());
    }
}
