//! Plain data shared by the service's parts: queue items, history entries, live events, roles
//! and audit entries.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use serde_json::Value;

/// One submitted protocol waiting in (or running from) the queue.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, JsonSchema)]
pub struct QueueItem {
    /// Unique id, assigned by the daemon.
    pub uid: String,
    /// A name for people (defaults to the file name).
    pub name: String,
    /// The protocol file's text, exactly as submitted (recorded as provenance).
    pub protocol_text: String,
    /// Where the file came from, if known.
    #[serde(default)]
    pub protocol_path: Option<String>,
    /// Seed for the run's random choices (and the simulator).
    pub seed: u64,
    /// Wall time of submission, seconds since the Unix epoch.
    pub submitted_unix_s: f64,
    /// Trials already finished by earlier attempts (from the journal); a resumed run skips them.
    #[serde(default)]
    pub finished_trials: Vec<Value>,
    /// Number of attempts started so far.
    #[serde(default)]
    pub attempts: u32,
    /// Set when an attempt was cut off (crash, kill, shutdown): why and at which trial.
    #[serde(default)]
    pub interrupted: Option<Interruption>,
}

/// How an attempt ended without finishing.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, JsonSchema)]
pub struct Interruption {
    pub attempt: u32,
    /// Index of the trial that was running (its data is not used on resume).
    pub trial: usize,
    pub reason: String,
}

/// How a run ended.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum RunOutcome {
    Completed,
    Aborted,
    Failed,
    /// Cut off by a shutdown or a crash; the item stays in the queue and resumes.
    Interrupted,
}

/// A finished run (or attempt) in the history.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, JsonSchema)]
pub struct HistoryEntry {
    pub uid: String,
    pub name: String,
    pub attempt: u32,
    pub outcome: RunOutcome,
    pub reason: Option<String>,
    /// Trials finished over all attempts.
    pub trials: usize,
    /// The MCAP file of this attempt.
    pub recording: Option<String>,
    pub results: Value,
    pub ended_unix_s: f64,
    /// The run's trial journal: its finished trials over all attempts, one JSON line each (for a
    /// scan, the format of `shaker scan --journal`); `shaker submit --resume UID` continues
    /// from it.
    #[serde(default)]
    pub journal: Option<String>,
    /// The safety actions of this attempt (e-stop, abort, watchdog, interlock), as they happened.
    #[serde(default)]
    pub safety: Vec<SafetyNote>,
}

/// A safety action as it happened: when, what and why.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, JsonSchema)]
pub struct SafetyNote {
    /// Wall time the service saw it, seconds since the Unix epoch.
    pub when_unix_s: f64,
    pub kind: String,
    pub reason: String,
    /// The control update at which the action was taken.
    #[serde(default)]
    pub update: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub estop: Option<EstopRecord>,
}

/// One finished trial as a row of the table `shaker status` and `shaker watch` print.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, JsonSchema)]
pub struct TrialRow {
    /// The trial's index in the run (over all attempts).
    pub trial: usize,
    pub freq_hz: Option<f64>,
    /// What the trial measures: `a_l`, `a_c`, `up-ramp`, `down-ramp`.
    pub threshold: Option<String>,
    /// Γ of the trial (for a ramp: where the watched event came, if it came), g.
    pub gamma_g: Option<f64>,
    /// `positive` or `negative` (a ramp: `crossed` or `no event`); `, early` when decided
    /// before the end of its window.
    pub outcome: String,
    /// Who decided it: `camera` (the phase detector) or `truth` (the simulator's ground truth).
    pub decided_by: Option<String>,
    /// Whether the ground truth disagreed with the camera's decision (simulator only).
    #[serde(default)]
    pub truth_disagrees: bool,
    /// Wall-clock time the trial took, s.
    pub duration_s: Option<f64>,
}

/// Where a run stands: what runs now, trials done of the expected total and the time left.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq, JsonSchema)]
pub struct Progress {
    /// The frequency of the running trial, Hz.
    pub freq_hz: Option<f64>,
    /// The threshold it searches: `a_l`, `a_c` (or a first-guess ramp).
    pub threshold: Option<String>,
    /// Γ of the running trial, g (none for a ramp, or before it is set).
    pub gamma_g: Option<f64>,
    /// The running trial's index in the run.
    pub trial: Option<usize>,
    /// Trials finished, over all attempts.
    pub trials_done: usize,
    /// Trials expected in all (finished searches as they ended, the others from the plan and
    /// the searches' caps).
    pub trials_total: Option<usize>,
    /// Mean wall-clock time of the finished trials (from the trial journal), s.
    pub mean_trial_s: Option<f64>,
    /// Time left at that pace, s.
    pub eta_s: Option<f64>,
    /// The trials of earlier attempts as table rows (sent once, when a resumed run starts).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub resumed_rows: Vec<TrialRow>,
}

/// One control update as seen by the service (not the loop's internals).
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, JsonSchema)]
pub struct ControlUpdate {
    /// Update number within the attempt.
    pub update: u64,
    /// Time on the rig's clock (virtual for the simulator), s.
    pub t_s: f64,
    pub freq_hz: f64,
    pub gamma_target_g: f64,
    /// Fundamental amplitude of the accelerometer block, demodulated by the service itself
    /// (independently of the loop), in g.
    pub gamma_measured_g: f64,
    /// Drive amplitude at the end of the update.
    pub drive_volts: f64,
    pub output_on: bool,
    /// Wall time the control task spent between handing out the previous block and asking for
    /// this one (the loop's own work for one update), µs.
    pub latency_us: f64,
    /// Paced mode: how far behind its wall-clock schedule this block was delivered, µs (0 when
    /// on time or unpaced). A block later than one block period is a missed deadline.
    pub late_us: f64,
}

/// Live events published to subscribers (and, most of them, recorded).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, JsonSchema)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum Event {
    RunStarted {
        uid: String,
        attempt: u32,
        recording: String,
        resumed_trials: usize,
    },
    Control {
        uid: String,
        #[serde(flatten)]
        update: ControlUpdate,
    },
    Step {
        uid: String,
        step: String,
        trial: Option<usize>,
    },
    TrialStarted {
        uid: String,
        trial: usize,
        spec: Value,
    },
    TrialFinished {
        uid: String,
        trial: usize,
        record: Value,
        total: Option<usize>,
        /// The trial as a table row (jobs that know how to show their trials).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        row: Option<TrialRow>,
    },
    /// Where the run stands (published, not recorded: the trials are).
    Progress {
        uid: String,
        #[serde(flatten)]
        progress: Progress,
    },
    Paused {
        uid: String,
        /// Trials finished when the pause landed.
        after_trials: usize,
    },
    Resumed {
        uid: String,
    },
    /// A safety action: watchdog, interlock, abort, e-stop.
    Safety {
        uid: Option<String>,
        kind: String,
        reason: String,
        /// The control update at which the action was taken.
        update: Option<u64>,
        /// For an e-stop: who asked, when, and how long the drive took to reach 0.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        estop: Option<EstopRecord>,
    },
    RunEnded {
        uid: String,
        attempt: u32,
        outcome: RunOutcome,
        reason: Option<String>,
        trials: usize,
        results: Value,
        /// Whether the attempt had its recording (false: it could not be created, the run
        /// never started).
        #[serde(default = "yes")]
        recorded: bool,
    },
    QueueChanged {
        queue_counter: u64,
    },
    /// The subscriber fell behind and missed this many events.
    Lagged {
        missed: u64,
    },
}

/// An e-stop as it happened.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, JsonSchema)]
pub struct EstopRecord {
    /// Where the request came from: `signal SIGUSR1`, `unix socket`, `tcp`.
    pub source: String,
    /// Wall time of the request, seconds since the Unix epoch.
    pub requested_unix_s: f64,
    /// From the request to the drive set to 0 on the instrument, ms.
    pub drive_zero_after_ms: Option<f64>,
}

fn yes() -> bool {
    true
}

/// Seconds since the Unix epoch, now.
pub fn unix_now_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

/// What a caller may do.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// Status, queue, history, watch, audit; e-stop within the watcher's rate.
    Watching,
    /// Everything a watcher may, and submit, start, stop, pause, resume, abort, remove, move.
    Operating,
}

impl Role {
    pub fn name(self) -> &'static str {
        match self {
            Role::Watching => "watching",
            Role::Operating => "operating",
        }
    }
}

/// Which way a request came in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Via {
    Unix,
    Tcp,
    /// SIGUSR1 (`shaker estop --signal`).
    Signal,
}

impl Via {
    pub fn name(self) -> &'static str {
        match self {
            Via::Unix => "unix",
            Via::Tcp => "tcp",
            Via::Signal => "signal",
        }
    }
}

/// Entries kept in memory for `audit_get` (the journal keeps them all).
pub const AUDIT_KEPT: usize = 10_000;

/// One audited request.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct AuditEntry {
    /// Wall time, seconds since the Unix epoch.
    pub when_unix_s: f64,
    /// `uid 1000 (alice)` on the unix socket, `token operator` on TCP, `unknown` for a TCP
    /// caller without a valid token, `signal SIGUSR1` for the signal e-stop.
    pub who: String,
    /// `unix`, `tcp` or `signal`.
    pub via: Via,
    /// The TCP peer's address (none on the unix socket).
    pub address: Option<String>,
    /// The caller's role, once established.
    pub role: Option<Role>,
    /// The method (`queue_start`, `estop`, ...), or `connect` for a refused connection.
    pub what: String,
    /// What it was about: the item uid of a remove/move, the name of a submitted item, the fault.
    pub detail: Option<String>,
    /// Whether the caller was allowed to make the request (its credential, role and the
    /// request's rules); `false` is a refusal. What came of an accepted one is in `msg`.
    pub accepted: bool,
    /// The reply's message (for a refusal: why).
    pub msg: String,
    /// The run going on at the time, if any.
    pub run: Option<String>,
}

impl AuditEntry {
    /// A refusal before any credential was accepted.
    pub fn refused(
        via: Via,
        address: Option<String>,
        who: String,
        what: String,
        msg: String,
    ) -> Self {
        Self {
            when_unix_s: unix_now_s(),
            who,
            via,
            address,
            role: None,
            what,
            detail: None,
            accepted: false,
            msg,
            run: None,
        }
    }
}
