//! The control API's messages, one set of types for the server ([`super::api`]) and the client
//! (`crate::cli::client`): each request a [`Request`], each reply a [`Reply`] of the method's
//! body, each streamed event a [`super::types::Event`].
//!
//! On the wire (newline-delimited JSON, as bluesky-queueserver): a request is
//! `{"method": ..., "params": {...}, "id": ..., "token": ...}` (params refused if unknown, `id`
//! echoed back, `token` the credential on TCP, see [`super::auth`]); a
//! reply is `{"success": ..., "msg": ..., <the body's fields>}`. These key names are the API's
//! contract.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::guard::InjectedFault;
use super::types::{HistoryEntry, QueueItem, SafetyNote, TrialRow};

/// Longest accepted request line, bytes (protocol files are sent inline; 1 MiB is plenty).
pub const MAX_LINE: usize = 1 << 20;

/// A new queue item as a client submits it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct NewItem {
    #[serde(default)]
    pub name: Option<String>,
    pub protocol_text: String,
    #[serde(default)]
    pub protocol_path: Option<String>,
    #[serde(default)]
    pub seed: Option<u64>,
    /// Queue an aborted or failed run of the history again instead (its uid): the same protocol
    /// and seed, from its trial journal, so its finished trials are not redone (scans only).
    /// `protocol_text` is then ignored.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub resume: Option<String>,
}

/// One API request.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(
    tag = "method",
    content = "params",
    rename_all = "snake_case",
    deny_unknown_fields
)]
pub enum Request {
    Status,
    QueueGet,
    QueueItemAdd {
        item: NewItem,
    },
    QueueItemRemove {
        uid: String,
    },
    QueueItemMove {
        uid: String,
        pos: usize,
    },
    QueueStart,
    QueueStop,
    RePause,
    ReResume,
    ReAbort {
        #[serde(default)]
        reason: Option<String>,
    },
    Estop,
    HistoryGet,
    /// The audit trail (`shaker history --audit`).
    AuditGet,
    Subscribe,
    InjectFault {
        fault: InjectedFault,
    },
}

/// Every reply: whether the request succeeded, a message for people, and the method's fields.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[schemars(rename = "{T}Reply")]
pub struct Reply<T> {
    pub success: bool,
    pub msg: String,
    #[serde(flatten)]
    pub body: T,
}

impl<T: Serialize> Reply<T> {
    /// A successful reply.
    pub fn ok(msg: impl Into<String>, body: T) -> Self {
        Self {
            success: true,
            msg: msg.into(),
            body,
        }
    }

    /// As JSON (a reply always serializes: its fields are plain data).
    pub fn to_value(&self) -> Value {
        serde_json::to_value(self).unwrap_or(Value::Null)
    }
}

/// The body of a reply that carries only `success` and `msg`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
pub struct Empty {}

/// An error reply.
pub fn fail(msg: impl Into<String>) -> Value {
    Reply {
        success: false,
        msg: msg.into(),
        body: Empty {},
    }
    .to_value()
}

/// Rows of [`Running::recent_trials`].
pub const RECENT_TRIALS: usize = 20;

/// The run currently on the control thread.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Running {
    pub uid: String,
    pub name: String,
    pub attempt: u32,
    pub recording: String,
    pub step: Option<String>,
    pub trial: Option<usize>,
    /// Trials finished, over all attempts.
    pub trials_done: usize,
    /// Trials expected in all (a scan: from its plan, its searches' caps and the searches
    /// finished so far).
    pub trials_total: Option<usize>,
    pub pause_pending: bool,
    pub paused: bool,
    pub abort_pending: bool,
    /// The run's trial journal (what `shaker submit --resume` continues from).
    #[serde(default)]
    pub journal: Option<String>,
    /// The running trial's frequency, Hz (scans).
    #[serde(default)]
    pub freq_hz: Option<f64>,
    /// The threshold the running trial searches: `a_l`, `a_c`, or a first-guess ramp.
    #[serde(default)]
    pub threshold: Option<String>,
    /// Γ of the running trial, g.
    #[serde(default)]
    pub gamma_g: Option<f64>,
    /// Mean wall-clock time of the finished trials (the trial journal's times), s.
    #[serde(default)]
    pub mean_trial_s: Option<f64>,
    /// Time left at that pace for the trials expected, s.
    #[serde(default)]
    pub eta_s: Option<f64>,
    /// The last [`RECENT_TRIALS`] finished trials, oldest first.
    #[serde(default)]
    pub recent_trials: Vec<TrialRow>,
}

/// What the queue manager is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ManagerState {
    Idle,
    Running,
    Pausing,
    Paused,
    Aborting,
}

impl ManagerState {
    pub fn name(self) -> &'static str {
        match self {
            ManagerState::Idle => "idle",
            ManagerState::Running => "running",
            ManagerState::Pausing => "pausing",
            ManagerState::Paused => "paused",
            ManagerState::Aborting => "aborting",
        }
    }
}

/// `status`: the queue, the run, and the live Γ and drive.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Status {
    pub manager_state: ManagerState,
    pub queue_started: bool,
    pub items_in_queue: usize,
    pub items_in_history: usize,
    pub running_item_uid: Option<String>,
    pub run: Option<Running>,
    pub gamma_target_g: Option<f64>,
    pub gamma_measured_g: Option<f64>,
    pub drive_volts: f64,
    /// The guard's record of the output switch (updated on every switch, not per update).
    pub output_on: bool,
    pub t_s: Option<f64>,
    pub control_updates: u64,
    pub watchdog_trips: u64,
    /// The last safety event of the current (or, between runs, the last) run, as published;
    /// cleared when a run starts.
    pub last_safety: Option<Value>,
    /// Every safety action of the current (or the last) run, as it happened; each run's are
    /// kept in its history entry.
    #[serde(default)]
    pub safety_events: Vec<SafetyNote>,
    pub queue_counter: u64,
    pub history_counter: u64,
    pub status_counter: u64,
    pub version: String,
}

/// `queue_get`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Queue {
    pub items: Vec<QueueItem>,
    pub running_item_uid: Option<String>,
    pub queue_counter: u64,
}

/// `history_get`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct History {
    pub items: Vec<HistoryEntry>,
    pub history_counter: u64,
}

/// `audit_get`: the audit trail, oldest first (the last [`super::types::AUDIT_KEPT`] entries).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Audit {
    pub items: Vec<super::types::AuditEntry>,
}

/// `queue_item_add`: the item as queued.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Queued {
    pub item: QueueItem,
    /// The queue counter after the addition.
    pub qsize: u64,
}

/// `queue_item_remove`: the item removed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Removed {
    pub item: QueueItem,
}

/// `queue_item_move`: where the item went.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct Moved {
    pub pos: usize,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The client's requests are what the server parses: every method round-trips, and a unit
    /// method goes without `params`.
    #[test]
    fn requests_round_trip_through_json() {
        let all = [
            Request::Status,
            Request::QueueGet,
            Request::QueueItemAdd {
                item: NewItem {
                    name: Some("n".into()),
                    protocol_text: "[hold]".into(),
                    protocol_path: None,
                    seed: Some(3),
                    resume: None,
                },
            },
            Request::QueueItemAdd {
                item: NewItem {
                    name: None,
                    protocol_text: String::new(),
                    protocol_path: None,
                    seed: None,
                    resume: Some("a".into()),
                },
            },
            Request::QueueItemRemove { uid: "a".into() },
            Request::QueueItemMove {
                uid: "a".into(),
                pos: 2,
            },
            Request::QueueStart,
            Request::ReAbort { reason: None },
            Request::AuditGet,
            Request::Subscribe,
            Request::InjectFault {
                fault: InjectedFault::AccelGain { factor: 1.5 },
            },
        ];
        for r in all {
            let text = serde_json::to_string(&r).unwrap();
            let back: Request = serde_json::from_str(&text).unwrap();
            assert_eq!(back, r, "{text}");
        }
        assert_eq!(
            serde_json::to_value(Request::Status).unwrap(),
            serde_json::json!({"method": "status"})
        );
    }

    #[test]
    fn replies_keep_their_keys_flat() {
        let v = Reply::ok("moved to 1", Moved { pos: 1 }).to_value();
        assert_eq!(
            v,
            serde_json::json!({"success": true, "msg": "moved to 1", "pos": 1})
        );
        let f = fail("no");
        assert_eq!(f, serde_json::json!({"success": false, "msg": "no"}));
        let back: Reply<Empty> = serde_json::from_value(f).unwrap();
        assert!(!back.success);
    }
}
