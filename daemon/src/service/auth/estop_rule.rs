//! Whether a caller may e-stop now: an operator always; a watcher once per
//! `[socket] estop_cooldown_s` (the first one leaves the drive off and the queue stopped, so a
//! second one from the same watcher could only stop the run an operator restarted). The rest of
//! the e-stop is [`super::super::estop`].

use std::collections::HashMap;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use super::caller::Caller;
use crate::service::types::Role;

/// The e-stop rule's memory: when each watcher last e-stopped.
#[derive(Debug, Default)]
pub struct EstopRule {
    last_by_watcher: Mutex<HashMap<String, Instant>>,
}

impl EstopRule {
    /// Whether `caller` may e-stop now (and if so, remembers it). Operators always may; a
    /// watcher once per `cooldown`.
    pub fn allow(&self, caller: &Caller, cooldown: Duration) -> Result<(), String> {
        if caller.role == Role::Operating {
            return Ok(());
        }
        let mut m = self
            .last_by_watcher
            .lock()
            .unwrap_or_else(|p| p.into_inner());
        let now = Instant::now();
        if let Some(t) = m.get(&caller.who) {
            let since = now.duration_since(*t);
            if since < cooldown {
                return Err(crate::service::refusal::estop_rate_limit(
                    cooldown,
                    &caller.who,
                    since,
                ));
            }
        }
        m.insert(caller.who.clone(), now);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::service::types::Via;

    #[test]
    fn a_watcher_may_e_stop_once_per_cooldown_an_operator_always() {
        let rule = EstopRule::default();
        let watcher = Caller {
            who: "token viewer".into(),
            via: Via::Tcp,
            address: None,
            role: Role::Watching,
        };
        let operator = Caller {
            who: "token operator".into(),
            role: Role::Operating,
            ..watcher.clone()
        };
        let cool = Duration::from_secs(600);
        assert!(rule.allow(&watcher, cool).is_ok());
        let e = rule.allow(&watcher, cool).unwrap_err();
        assert!(e.contains("once per 600 s"), "{e}");
        for _ in 0..3 {
            assert!(rule.allow(&operator, cool).is_ok());
        }
        // After the cooldown the watcher may again.
        assert!(rule.allow(&watcher, Duration::ZERO).is_ok());
    }
}
