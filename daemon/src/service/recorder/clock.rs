//! The run's one time base: log times in ns since the Unix epoch, continued across instrument
//! clocks and attempts.

use serde_json::{Value, json};

use crate::service::types::unix_now_s;

/// A Foxglove `time` from nanoseconds since the epoch.
pub(super) fn stamp(ns: u64) -> Value {
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

/// The run's time base: log time = `base_ns` + `offset_ns` + the rig's clock.
#[derive(Debug, Clone, Copy)]
pub struct Clock {
    base_ns: u64,
    offset_ns: u64,
    last_ns: u64,
}

impl Clock {
    /// An attempt's clock, starting at `start_ns`.
    pub fn new(start_ns: u64) -> Self {
        Self {
            base_ns: start_ns,
            offset_ns: 0,
            last_ns: start_ns,
        }
    }
    /// A new rig clock starts (at 0): it continues from the last time logged.
    pub fn new_epoch(&mut self) {
        self.offset_ns = self.last_ns.saturating_sub(self.base_ns);
    }
    /// The log time of something at `t_s` on the rig's clock (None: now, as last logged). Never
    /// earlier than anything logged before.
    pub fn at(&mut self, t_s: Option<f64>) -> u64 {
        if let Some(t) = t_s.filter(|t| t.is_finite() && *t >= 0.0) {
            let ns = self
                .base_ns
                .saturating_add(self.offset_ns)
                .saturating_add((t * 1e9) as u64);
            self.last_ns = self.last_ns.max(ns);
        }
        self.last_ns
    }
    pub fn last_ns(&self) -> u64 {
        self.last_ns
    }
}

/// Nanoseconds since the Unix epoch, now.
pub fn unix_now_ns() -> u64 {
    (unix_now_s() * 1e9) as u64
}
