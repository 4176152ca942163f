//! What every task of the service shares: the queue, the history and the live status
//! ([`State`]), the journal, the run flags and the event broadcast ([`Shared`]), and the
//! answer to each API request. Editing and starting the queue is [`super::queue`]'s, applying
//! the control thread's events [`super::hub`]'s.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};

use serde_json::Value;
use tokio::sync::{Notify, broadcast};

use super::api::Handler;
use super::api_types::{
    Audit, Empty, History, ManagerState, Queue, Reply, Request, Running, Status, fail,
};
use super::auth::{self, Caller, EstopRule, GroupGrant, Peer, Role, Throttle, TokenStore, Via};
use super::config::{BackendConfig, Config};
use super::guard::RunFlags;
use super::job::JobCatalog;
use super::journal::{Journal, Record};
use super::runner::RunnerCmd;
use super::sink::RecMsg;
use super::types::AuditEntry;
use super::types::{ControlUpdate, Event, HistoryEntry, QueueItem, SafetyNote, unix_now_s};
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
    /// The last safety event of the current (or the last) run; cleared when a run starts.
    pub last_safety: Option<Value>,
    /// The safety actions of the current (or the last) run, as they happened.
    pub safety_events: Vec<SafetyNote>,
    /// Items whose run ended and left the queue (aborted, failed, completed), by uid: what
    /// `shaker submit --resume` queues again.
    pub ended: BTreeMap<String, QueueItem>,
    pub shutting_down: bool,
    /// The audit trail's last [`super::types::AUDIT_KEPT`] entries.
    pub audit: Vec<AuditEntry>,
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
    /// The recorder thread (audit entries of a running run go into its recording).
    pub(super) recorder: std::sync::mpsc::Sender<RecMsg>,
    /// The TCP credentials.
    pub(super) tokens: TokenStore,
    /// `[socket] groups`, resolved at start.
    pub(super) grants: Vec<GroupGrant>,
    pub(super) throttle: Throttle,
    pub(super) estop_rule: EstopRule,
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

    /// Answers one request of an authorised caller.
    async fn answer(&self, req: Request, caller: &Caller) -> Value {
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
            Request::AuditGet => {
                let s = self.state();
                Reply::ok(
                    "",
                    Audit {
                        items: s.audit.clone(),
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
            Request::Estop => self.estop(&format!("{} via {}", caller.who, caller.via.name())),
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
        self.flags.estop.request(source);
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
        // In the status's safety actions as it happened (the guard adds the time to zero drive
        // when it acts on it).
        self.apply(&e);
        let msg = if running.is_some() {
            "e-stop: drive to 0 now; run aborted; queue stopped"
        } else {
            "e-stop: drive is off; queue stopped"
        };
        Reply::ok(msg, Empty {}).to_value()
    }

    /// The e-stop by SIGUSR1: never limited (only the daemon's user, or root, can send it).
    pub fn estop_by_signal(&self) {
        let reply = self.estop("signal SIGUSR1");
        let msg = reply["msg"].as_str().unwrap_or("").to_owned();
        self.audit(AuditEntry {
            when_unix_s: unix_now_s(),
            who: "signal SIGUSR1".into(),
            via: Via::Signal,
            address: None,
            role: None,
            what: "estop".into(),
            detail: None,
            accepted: true,
            msg,
            run: None,
        });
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
            safety_events: s.safety_events.clone(),
            queue_counter: s.queue_counter,
            history_counter: s.history_counter,
            status_counter: s.status_counter,
            version: env!("CARGO_PKG_VERSION").into(),
        };
        Reply::ok("", status).to_value()
    }
}

impl Shared {
    /// The caller a request of `peer` comes from, or (who, why refused).
    fn authenticate(&self, peer: &Peer, token: Option<&str>) -> Result<Caller, (String, String)> {
        match peer {
            // On the unix socket the kernel says who it is; a token adds nothing.
            Peer::Unix { uid, role, .. } => Ok(Caller {
                who: auth::uid_name(*uid, &read_etc("passwd")),
                via: Via::Unix,
                address: None,
                role: *role,
            }),
            Peer::Tcp { addr } => self.tokens.caller(token, addr.to_string()),
        }
    }

    /// The caller of `req`, checked for the role it needs and the request's own rules.
    fn authorise(
        &self,
        peer: &Peer,
        token: Option<&str>,
        req: &Request,
    ) -> Result<Caller, (String, Option<Role>, String)> {
        let what = auth::method_name(req);
        let caller = self
            .authenticate(peer, token)
            .map_err(|(who, msg)| (who, None, msg))?;
        let refuse = |msg: String| (caller.who.clone(), Some(caller.role), msg);
        let need = auth::needed_role(req);
        if caller.role < need {
            return Err(refuse(super::refusal::needs_role(
                &what,
                need.name(),
                &caller.who,
                caller.via.name(),
                caller.role.name(),
            )));
        }
        if matches!(req, Request::InjectFault { .. })
            && !matches!(self.config.backend, BackendConfig::Sim(_))
        {
            return Err(refuse(super::refusal::fault_injection_sim_only()));
        }
        if matches!(req, Request::Estop) {
            let cooldown = std::time::Duration::from_secs(self.config.socket.estop_cooldown_s);
            self.estop_rule.allow(&caller, cooldown).map_err(refuse)?;
        }
        Ok(caller)
    }

    /// Audits a refusal, waits as the throttle says, and returns the reply.
    async fn refuse(
        &self,
        peer: &Peer,
        who: String,
        role: Option<Role>,
        what: String,
        detail: Option<String>,
        msg: String,
    ) -> Value {
        let mut e = AuditEntry::refused(peer.via(), peer.address(), who, what, msg.clone());
        e.role = role;
        e.detail = detail;
        self.audit(e);
        let wait = self.throttle.refused(&peer.source_key());
        if !wait.is_zero() {
            tokio::time::sleep(wait).await;
        }
        fail(msg)
    }

    /// One request: credential, role, the request's rules; the answer; the audit.
    async fn handle_request(&self, peer: &Peer, token: Option<String>, req: Request) -> Value {
        let what = auth::method_name(&req);
        let detail = request_detail(&req);
        let caller = match self.authorise(peer, token.as_deref(), &req) {
            Ok(c) => c,
            Err((who, role, msg)) => return self.refuse(peer, who, role, what, detail, msg).await,
        };
        let audited = auth::changes_state(&req);
        let reply = self.answer(req, &caller).await;
        if audited {
            // Accepted: the caller was allowed to ask; the message says what came of it.
            let msg = reply["msg"].as_str().unwrap_or("").to_owned();
            let mut e = caller.audit_entry(what, true, msg);
            e.detail = detail;
            self.audit(e);
        }
        reply
    }

    /// The role of a unix-socket peer (uid, gid), or why it is refused.
    pub(super) fn unix_peer(&self, cred: Option<(u32, u32)>, own_uid: u32) -> Result<Peer, String> {
        // Only a stranger needs the group and user files.
        let stranger = cred.is_some_and(|(uid, _)| uid != own_uid);
        let (group, passwd) = if stranger {
            (read_etc("group"), read_etc("passwd"))
        } else {
            (String::new(), String::new())
        };
        let (role, why) = auth::unix_peer_role(cred, own_uid, &self.grants, &group, &passwd)?;
        let (uid, gid) = cred.unwrap_or_default();
        Ok(Peer::Unix {
            uid,
            gid,
            role,
            why,
        })
    }

    /// Audits a unix-socket connection refused before any request; returns the message to send.
    pub(super) async fn refuse_connection(&self, uid: Option<u32>, msg: String) -> String {
        let who = uid.map_or("unknown".into(), |u| auth::uid_name(u, &read_etc("passwd")));
        self.audit(AuditEntry::refused(
            Via::Unix,
            None,
            who.clone(),
            "connect".into(),
            msg.clone(),
        ));
        let key = uid.map_or("uid unknown".into(), |u| format!("uid {u}"));
        let wait = self.throttle.refused(&key);
        if !wait.is_zero() {
            tokio::time::sleep(wait).await;
        }
        msg
    }
}

/// What a request is about, for the audit.
fn request_detail(req: &Request) -> Option<String> {
    match req {
        Request::QueueItemAdd { item } if item.resume.is_some() => {
            item.resume.as_ref().map(|uid| format!("resume {uid}"))
        }
        Request::QueueItemAdd { item } => Some(
            item.name
                .clone()
                .or_else(|| item.protocol_path.clone())
                .unwrap_or_else(|| format!("{} bytes of protocol", item.protocol_text.len())),
        ),
        Request::QueueItemRemove { uid } => Some(uid.clone()),
        Request::QueueItemMove { uid, pos } => Some(format!("{uid} to {pos}")),
        Request::ReAbort { reason } => reason.clone(),
        Request::InjectFault { fault } => Some(format!("{fault:?}")),
        _ => None,
    }
}

/// A file of /etc (`group`, `passwd`), empty if unreadable (then no group grants apply).
fn read_etc(name: &str) -> String {
    std::fs::read_to_string(std::path::Path::new("/etc").join(name)).unwrap_or_default()
}

impl Handler for Shared {
    fn handle(
        &self,
        peer: &Peer,
        token: Option<String>,
        req: Request,
    ) -> impl std::future::Future<Output = Value> + Send {
        self.handle_request(peer, token, req)
    }
    async fn subscribe(
        &self,
        peer: &Peer,
        token: Option<String>,
    ) -> Result<broadcast::Receiver<Arc<str>>, Value> {
        match self.authorise(peer, token.as_deref(), &Request::Subscribe) {
            Ok(_) => Ok(Shared::subscribe(self)),
            Err((who, role, msg)) => Err(self
                .refuse(peer, who, role, "subscribe".into(), None, msg)
                .await),
        }
    }
    async fn refuse_http(&self, peer: &Peer, line: &str) -> Value {
        let mut first: String = line.chars().take(80).collect();
        first.retain(|c| !c.is_control());
        self.refuse(
            peer,
            "unknown".into(),
            None,
            "http".into(),
            Some(first),
            super::refusal::http(),
        )
        .await
    }
}
