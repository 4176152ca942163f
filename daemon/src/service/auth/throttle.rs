//! The refusal throttle: past a free burst, each further refusal of a source waits longer, so
//! guessing tokens and flooding the socket are slow.

use std::collections::HashMap;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// (doubling from 100 ms to 5 s), so guessing and flooding are slow. A source with no refusal
/// for `WINDOW` starts afresh.
#[derive(Debug)]
pub struct Throttle {
    by_source: Mutex<HashMap<String, (Instant, u32)>>,
    /// Refusals answered at once (`[socket] refusal_burst`).
    free: u32,
}

impl Default for Throttle {
    fn default() -> Self {
        Self::new(Self::FREE)
    }
}

impl Throttle {
    /// Refusals answered at once, by default.
    pub const FREE: u32 = 5;
    pub const WINDOW: Duration = Duration::from_secs(60);
    pub const MAX_DELAY: Duration = Duration::from_secs(5);

    pub fn new(free: u32) -> Self {
        Self {
            by_source: Mutex::new(HashMap::new()),
            free,
        }
    }

    /// Counts a refusal of `source`; returns how long its reply waits.
    pub fn refused(&self, source: &str) -> Duration {
        let mut m = self.by_source.lock().unwrap_or_else(|p| p.into_inner());
        let now = Instant::now();
        m.retain(|_, (t, _)| now.duration_since(*t) < Self::WINDOW);
        let e = m.entry(source.to_owned()).or_insert((now, 0));
        e.0 = now;
        e.1 += 1;
        delay_after(e.1, self.free)
    }
}

/// The wait before the reply to the `n`-th refusal in a row, the first `free` being at once.
pub fn delay_after(n: u32, free: u32) -> Duration {
    if n <= free {
        return Duration::ZERO;
    }
    let ms = 100u64 << (n - free - 1).min(6);
    Duration::from_millis(ms).min(Throttle::MAX_DELAY)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refusals_past_the_burst_wait_longer_up_to_the_cap() {
        let d: Vec<u64> = (1..=14)
            .map(|n| delay_after(n, Throttle::FREE).as_millis() as u64)
            .collect();
        assert_eq!(
            d,
            [
                0, 0, 0, 0, 0, 100, 200, 400, 800, 1600, 3200, 5000, 5000, 5000
            ]
        );
        let t = Throttle::default();
        for _ in 0..Throttle::FREE {
            assert_eq!(t.refused("tcp 127.0.0.1"), Duration::ZERO);
        }
        assert!(t.refused("tcp 127.0.0.1") > Duration::ZERO);
        // Another source has its own count.
        assert_eq!(t.refused("uid 1001"), Duration::ZERO);
    }
}
