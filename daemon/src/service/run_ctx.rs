//! What a job sees: the context it runs in (on the control thread) and its error. The context
//! holds the run's identity and configuration,
//! instruments wrapped by the guard ([`GuardMaker`]), the safe point between trials, and
//! `trial_started` / `trial_finished`, which journal each trial (fsync) before the job moves
//! on, so a restarted daemon hands the finished trials back and the job redoes none of them.
//! Each finished trial also goes to the run's trial journal ([`super::trials_file`]), which the
//! history names and `shaker submit --resume` continues from; [`RunCtx::progress`] publishes
//! where the run stands (status and watch show it).

use std::sync::{Arc, Mutex};

use serde_json::Value;
use shaker_drivers::{Accelerometer, DriveSource};

use super::config::Config;
use super::guard::{GuardLimits, GuardedShaker, Pacing, RunFlags, Stop, Target};
use super::journal::{Journal, Record};
use super::safe_point::SafePoint;
use super::sink::{RecItem, Sink};
use super::trials_file::TrialsFile;
use super::types::{Event, Progress, TrialRow};
use super::watchdog::Heartbeat;

/// Why a job did not complete.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum JobError {
    /// The service stopped it (abort, e-stop, shutdown, watchdog, interlock).
    #[error("{}", .0.reason())]
    Stopped(Stop),
    #[error("{0}")]
    Failed(String),
}

/// The context a job runs in.
pub struct RunCtx {
    pub uid: String,
    pub attempt: u32,
    pub seed: u64,
    pub config: Arc<Config>,
    pub sink: Sink,
    pub flags: Arc<RunFlags>,
    pub heartbeat: Arc<Heartbeat>,
    pub journal: Arc<Mutex<Journal>>,
    pub target: Arc<Target>,
    last_stop: Arc<Mutex<Option<Stop>>>,
    finished: Vec<Value>,
    trials_file: Option<TrialsFile>,
}

impl RunCtx {
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        uid: String,
        attempt: u32,
        seed: u64,
        config: Arc<Config>,
        sink: Sink,
        flags: Arc<RunFlags>,
        heartbeat: Arc<Heartbeat>,
        journal: Arc<Mutex<Journal>>,
        finished: Vec<Value>,
    ) -> Self {
        Self {
            uid,
            attempt,
            seed,
            config,
            sink,
            flags,
            heartbeat,
            journal,
            target: Arc::new(Target::default()),
            last_stop: Arc::new(Mutex::new(None)),
            finished,
            trials_file: None,
        }
    }

    /// Appends each finished trial to `file` too (the run's trial journal).
    pub fn with_trials_file(mut self, file: TrialsFile) -> Self {
        self.trials_file = Some(file);
        self
    }

    /// Publishes where the run stands (status and `shaker watch` show it; not recorded).
    pub fn progress(&self, progress: Progress) {
        self.sink.publish(Event::Progress {
            uid: self.uid.clone(),
            progress,
        });
    }

    /// Trials finished so far (earlier attempts first), in order.
    pub fn finished(&self) -> &[Value] {
        &self.finished
    }

    /// Something that wraps this run's instruments in the guard (one per rig).
    pub fn guard_maker(&self) -> GuardMaker {
        GuardMaker {
            config: self.config.clone(),
            flags: self.flags.clone(),
            heartbeat: self.heartbeat.clone(),
            sink: self.sink.clone(),
            target: self.target.clone(),
            last_stop: self.last_stop.clone(),
        }
    }

    /// The safe point's handles (for code that must own them).
    pub fn safe_point_handle(&self) -> SafePoint {
        SafePoint {
            uid: self.uid.clone(),
            flags: self.flags.clone(),
            heartbeat: self.heartbeat.clone(),
            sink: self.sink.clone(),
        }
    }

    /// Publishes the current step.
    pub fn step(&self, step: &str, trial: Option<usize>) {
        self.sink.event(Event::Step {
            uid: self.uid.clone(),
            step: step.into(),
            trial,
        });
    }

    fn journal(&self, rec: &Record) -> Result<(), JobError> {
        self.journal
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .append(rec)
            .map_err(|e| JobError::Failed(e.to_string()))
    }

    /// A safe point between trials: stops here on abort/e-stop/shutdown, waits here while
    /// paused (drive off).
    pub fn safe_point(&mut self) -> Result<(), JobError> {
        self.safe_point_handle()
            .wait(self.finished.len())
            .map_err(JobError::Stopped)
    }

    /// A trial begins (journaled, so a crash names the trial it interrupted).
    pub fn trial_started(&mut self, trial: usize, spec: Value) -> Result<(), JobError> {
        self.journal(&Record::TrialStart {
            uid: self.uid.clone(),
            trial,
        })?;
        self.sink.event(Event::TrialStarted {
            uid: self.uid.clone(),
            trial,
            spec,
        });
        Ok(())
    }

    /// A trial finished: journaled (on disk before this returns), recorded and published.
    pub fn trial_finished(
        &mut self,
        trial: usize,
        record: Value,
        total: Option<usize>,
    ) -> Result<(), JobError> {
        self.trial_finished_as(trial, record, total, None)
    }

    /// [`RunCtx::trial_finished`], with the trial as a table row for people.
    pub fn trial_finished_as(
        &mut self,
        trial: usize,
        record: Value,
        total: Option<usize>,
        row: Option<TrialRow>,
    ) -> Result<(), JobError> {
        if let Some(f) = self.trials_file.as_mut() {
            f.append(&record).map_err(JobError::Failed)?;
        }
        self.journal(&Record::Trial {
            uid: self.uid.clone(),
            trial,
            record: record.clone(),
        })?;
        self.finished.push(record.clone());
        self.sink.record(RecItem::Trial {
            trial,
            record: record.clone(),
        });
        self.sink.event(Event::TrialFinished {
            uid: self.uid.clone(),
            trial,
            record,
            total,
            row,
        });
        Ok(())
    }
}

/// Wraps a run's instruments in the guard, with the watchdog armed on them.
#[derive(Clone)]
pub struct GuardMaker {
    config: Arc<Config>,
    flags: Arc<RunFlags>,
    heartbeat: Arc<Heartbeat>,
    sink: Sink,
    target: Arc<Target>,
    last_stop: Arc<Mutex<Option<Stop>>>,
}

impl GuardMaker {
    pub fn config(&self) -> &Config {
        &self.config
    }

    pub fn sink(&self) -> &Sink {
        &self.sink
    }

    pub fn heartbeat(&self) -> &Arc<Heartbeat> {
        &self.heartbeat
    }

    /// Why a guard made here stopped its drive, if one did.
    pub fn stopped(&self) -> Option<Stop> {
        self.last_stop.lock().ok().and_then(|s| s.clone())
    }

    /// `inner` behind the guard (limits from the config's `[safety]` and `[recorder]`), the
    /// watchdog's kill switch armed on it; `pacing` paces virtual time to the wall clock.
    pub fn guard<S>(&self, inner: S, pacing: Option<Pacing>) -> GuardedShaker<S>
    where
        S: DriveSource + Accelerometer + Send + 'static,
    {
        let g = GuardedShaker::new(
            inner,
            self.flags.clone(),
            self.heartbeat.clone(),
            self.sink.clone(),
            self.target.clone(),
            GuardLimits {
                band_fraction: self.config.safety.gamma_band_fraction,
                band_updates: self.config.safety.gamma_band_updates,
                accel_every: self.config.recorder.accel_every,
            },
            pacing,
        );
        self.heartbeat.arm(Some(g.kill_switch()));
        g.with_stop_note(self.last_stop.clone())
    }
}
