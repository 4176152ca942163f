//! What every task of the service shares: the queue, the history and the live status
//! ([`State`]), the journal, the run flags and the event broadcast ([`Shared`]), and the
//! answer to each API request. Editing and starting the queue is [`super::queue`]'s, applying
//! the control thread's events [`super::hub`]'s.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};

use serde_json::Value;
use tokio::sync::{Notify, broadcast};

use super::api::Handler;
use super::api_types::{
    Empty, History, ManagerState, Queue, Reply, Request, Running, Status, fail,
};
use super::config::Config;
use super::guard::RunFlags;
use super::job::JobCatalog;
use super::journal::{Journal, Record};
use super::runner::RunnerCmd;
use super::types::{ControlUpdate, Event, HistoryEntry, QueueItem, unix_now_s};
use super::watchdog::Heartbeat;

/// Queue, history and live status.
#[derive(Debug, Default)]
pub struct State {
    pub queue: Vec<QueueItem>,
    pub history: Vec<HistoryEntry>,
    pub queue_started: bool,
    pub running: Option<Running>,
    pub live: Option<ControlUpdate>,
    /// Bumped on every change of the queue / the history / the run's status (not per update), so
    /// clients fetch only what changed.
    pub queue_counter: u64,
    pub history_counter: u64,
    pub status_counter: u64,
    pub last_safety: Option<Value>,
    pub shutting_down: bool,
}

/// What every task shares.
pub struct Shared {
    pub config: Config,
    pub(super) config_text: String,
    pub(super) state: Mutex<State>,
    pub(super) journal: Arc<Mutex<Journal>>,
    pub(super) flags: Arc<RunFlags>,
    pub(super) heartbeat: Arc<Heartbeat>,
    pub(super) events: broadcast::Sender<Arc<str>>,
    pub(super) runner: Mutex<std::sync::mpsc::Sender<RunnerCmd>>,
    pub(super) wake: Notify,
    pub(super) next_uid: AtomicU64,
    pub control_updates: AtomicU64,
    /// How protocol files become jobs (parsed and checked when queued).
    pub(super) catalog: JobCatalog,
}

impl Shared {
    pub(super) fn state(&self) -> MutexGuard<'_, State> {
        // A panic while holding the lock cannot leave the plain data half-updated in a way that
        // matters more than stopping would; keep serving.
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    pub(super) fn journal(&self, rec: &Record) -> Result<(), String> {
        let mut j = self.journal.lock().unwrap_or_else(|p| p.into_inner());
        j.append(rec).map_err(|e| e.to_string())
    }

    pub fn subscribe(&self) -> broadcast::Receiver<Arc<str>> {
        self.events.subscribe()
    }

    pub(super) fn broadcast(&self, e: &Event) {
        if let Ok(s) = serde_json::to_string(e) {
            let _ = self.events.send(Arc::from(s.as_str()));
        }
    }

    pub(super) fn new_uid(&self) -> String {
        let n = self.next_uid.fetch_add(1, Ordering::Relaxed);
        let t = (unix_now_s() * 1000.0) as u64;
        format!("{t:x}-{n}")
    }

    /// Answers one request.
    async fn answer(&self, req: Request) -> Value {
        match req {
            Request::Status => self.status(),
            Request::QueueGet => {
                let s = self.state();
                Reply::ok(
                    "",
                    Queue {
                        items: s.queue.clone(),
                        running_item_uid: s.running.as_ref().map(|r| r.uid.clone()),
                        queue_counter: s.queue_counter,
                    },
                )
                .to_value()
            }
            Request::HistoryGet => {
                let s = self.state();
                Reply::ok(
                    "",
                    History {
                        items: s.history.clone(),
                        history_counter: s.history_counter,
                    },
                )
                .to_value()
            }
            Request::QueueItemAdd { item } => self.queue_add(item).await,
            Request::QueueItemRemove { uid } => self.queue_remove(&uid),
            Request::QueueItemMove { uid, pos } => self.queue_move(&uid, pos),
            Request::QueueStart => {
                // No run without its recording: refuse to start what could not be recorded.
                if let Err(e) = super::recorder::check_runs_dir(&self.config.runs_dir()) {
                    return fail(e);
                }
                let mut s = self.state();
                if s.shutting_down {
                    return fail("the daemon is shutting down");
                }
                s.queue_started = true;
                s.status_counter += 1;
                drop(s);
                self.wake.notify_one();
                Reply::ok("queue started", Empty {}).to_value()
            }
            Request::QueueStop => {
                let mut s = self.state();
                s.queue_started = false;
                s.status_counter += 1;
                let msg = if s.running.is_some() {
                    "queue stopped; the running item finishes first"
                } else {
                    "queue stopped"
                };
                Reply::ok(msg, Empty {}).to_value()
            }
            Request::RePause => {
                let mut s = self.state();
                let Some(r) = s.running.as_mut() else {
                    return fail("no run to pause");
                };
                if r.paused {
                    return fail("already paused");
                }
                r.pause_pending = true;
                s.status_counter += 1;
                self.flags.pause.store(true, Ordering::SeqCst);
                Reply::ok("pausing at the next safe point between trials", Empty {}).to_value()
            }
            Request::ReResume => {
                let mut s = self.state();
                let Some(r) = s.running.as_mut() else {
                    return fail("no run to resume");
                };
                if !r.paused && !r.pause_pending {
                    return fail("the run is not paused");
                }
                r.pause_pending = false;
                s.status_counter += 1;
                self.flags.pause.store(false, Ordering::SeqCst);
                Reply::ok("resuming", Empty {}).to_value()
            }
            Request::ReAbort { reason } => {
                let mut s = self.state();
                let Some(r) = s.running.as_mut() else {
                    return fail("no run to abort");
                };
                r.abort_pending = true;
                s.status_counter += 1;
                let reason = reason.unwrap_or_else(|| "requested by a client".into());
                self.flags.request_abort(reason.clone());
                Reply::ok(format!("aborting: {reason}"), Empty {}).to_value()
            }
            Request::Estop => self.estop("a client on the socket"),
            Request::InjectFault { fault } => {
                if !self.config.safety.allow_fault_injection {
                    return fail("fault injection is disabled (safety.allow_fault_injection)");
                }
                if self.state().running.is_none() {
                    return fail("no run to inject a fault into");
                }
                self.flags.inject(fault);
                Reply::ok(format!("injected {fault:?}"), Empty {}).to_value()
            }
            Request::Subscribe => fail("subscribe is handled by the connection"),
        }
    }

    /// E-stop: drive to 0 at the next control update, the run aborted, the queue stopped
    /// (nothing starts again until someone says so). `source` is recorded with it.
    pub fn estop(&self, source: &str) -> Value {
        self.flags.request_estop(source);
        let running = {
            let mut s = self.state();
            s.queue_started = false;
            s.status_counter += 1;
            s.running.as_ref().map(|r| r.uid.clone())
        };
        tracing::warn!("e-stop requested by {source}");
        let e = Event::Safety {
            uid: running.clone(),
            kind: "estop_request".into(),
            reason: format!("e-stop requested by {source}"),
            update: None,
            estop: None,
        };
        self.broadcast(&e);
        let msg = if running.is_some() {
            "e-stop: drive to 0 now; run aborted; queue stopped"
        } else {
            "e-stop: drive is off; queue stopped"
        };
        Reply::ok(msg, Empty {}).to_value()
    }

    fn status(&self) -> Value {
        let s = self.state();
        let manager_state = match &s.running {
            None => ManagerState::Idle,
            Some(r) if r.abort_pending => ManagerState::Aborting,
            Some(r) if r.paused => ManagerState::Paused,
            Some(r) if r.pause_pending => ManagerState::Pausing,
            Some(_) => ManagerState::Running,
        };
        let live = s.live;
        let status = Status {
            manager_state,
            queue_started: s.queue_started,
            items_in_queue: s.queue.len(),
            items_in_history: s.history.len(),
            running_item_uid: s.running.as_ref().map(|r| r.uid.clone()),
            run: s.running.clone(),
            gamma_target_g: live.map(|l| l.gamma_target_g),
            gamma_measured_g: live.map(|l| l.gamma_measured_g),
            drive_volts: live.map(|l| l.drive_volts).unwrap_or(0.0),
            output_on: self.heartbeat.drive_on(),
            t_s: live.map(|l| l.t_s),
            control_updates: self.control_updates.load(Ordering::Relaxed),
            watchdog_trips: self.heartbeat.trips(),
            last_safety: s.last_safety.clone(),
            queue_counter: s.queue_counter,
            history_counter: s.history_counter,
            status_counter: s.status_counter,
            version: env!("CARGO_PKG_VERSION").into(),
        };
        Reply::ok("", status).to_value()
    }
}

impl Handler for Shared {
    fn handle(&self, req: Request) -> impl std::future::Future<Output = Value> + Send {
        self.answer(req)
    }
    fn subscribe(&self) -> broadcast::Receiver<Arc<str>> {
        Shared::subscribe(self)
    }
}
