//! The safe point between trials: where pauses land (drive off, wait) and where an abort, an
//! e-stop or a shutdown stops the run. Jobs reach it through
//! [`RunCtx::safe_point`](super::run_ctx::RunCtx::safe_point); a script's backend, which must
//! own its handles, holds a [`SafePoint`] of its own.

use std::sync::Arc;
use std::sync::atomic::Ordering;

use super::guard::{RunFlags, Stop};
use super::sink::Sink;
use super::types::Event;
use super::watchdog::Heartbeat;

/// The stop the service asks for now (shutdown before e-stop before a recording failure before
/// abort), if any.
pub fn requested_stop(flags: &RunFlags) -> Option<Stop> {
    if flags.shutdown.load(Ordering::SeqCst) {
        Some(Stop::Shutdown)
    } else if flags.estop.is_set() {
        Some(Stop::Estop)
    } else if let Some(r) = flags.recording_fault() {
        Some(Stop::Recording(r))
    } else {
        flags.abort_reason().map(Stop::Abort)
    }
}

/// The handles a safe point needs.
#[derive(Clone)]
pub struct SafePoint {
    pub uid: String,
    pub flags: Arc<RunFlags>,
    pub heartbeat: Arc<Heartbeat>,
    pub sink: Sink,
}

impl SafePoint {
    /// Stops here on abort, e-stop or shutdown; while paused, switches the drive off, publishes
    /// the pause (after `after_trials` finished trials) and waits.
    pub fn wait(&self, after_trials: usize) -> Result<(), Stop> {
        if let Some(s) = requested_stop(&self.flags) {
            self.report_recording_failure(&s);
            self.report_stop(&s);
            return Err(s);
        }
        if self.flags.pause.load(Ordering::SeqCst) {
            self.heartbeat.kill_now();
            self.sink.event(Event::Paused {
                uid: self.uid.clone(),
                after_trials,
            });
            while self.flags.pause.load(Ordering::SeqCst) {
                if let Some(s) = requested_stop(&self.flags) {
                    self.report_recording_failure(&s);
                    return Err(s);
                }
                std::thread::sleep(std::time::Duration::from_millis(5));
            }
            self.sink.event(Event::Resumed {
                uid: self.uid.clone(),
            });
        }
        Ok(())
    }

    /// An abort or e-stop that lands here, between trials (the drive already off), is
    /// published on `/safety` as the guard does during a trial (`update` is then absent).
    fn report_stop(&self, stop: &Stop) {
        let kind = match stop {
            Stop::Abort(_) => "abort",
            Stop::Estop => "estop",
            _ => return,
        };
        self.heartbeat.kill_now();
        self.sink.event(Event::Safety {
            uid: Some(self.uid.clone()),
            kind: kind.into(),
            reason: format!("{} (between trials)", stop.reason()),
            update: None,
            estop: None,
        });
    }

    /// A recording that failed between two control updates (the recorder flushes on its own
    /// clock) is caught here: the drive goes to 0 out of band and the failure is published on
    /// `/safety`, as the guard does when it catches it during a hold (`update` is then absent).
    fn report_recording_failure(&self, stop: &Stop) {
        if let Stop::Recording(_) = stop
            && self.flags.take_recording_report()
        {
            self.heartbeat.kill_now();
            self.sink.event(Event::Safety {
                uid: Some(self.uid.clone()),
                kind: "recording_failed".into(),
                reason: stop.reason(),
                update: None,
                estop: None,
            });
        }
    }
}
