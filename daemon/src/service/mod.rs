//! The tokio service: run queue, control API, recording, journal and watchdog.
//!
//! Threads and tasks: the tokio runtime serves the API ([`api`]), keeps the queue and the live
//! status (the hub and the queue manager below) and handles signals. Runs execute on the control
//! thread ([`runner`]), never on the reactor, because instruments are blocking; everything the
//! control thread hands out (events, records) goes through non-blocking channels, so neither a
//! hammered API nor a busy recorder can delay a control update. The recorder ([`recorder`]) and
//! the watchdog ([`watchdog`]) have their own threads. State that must survive a crash is written
//! to the journal ([`journal`]) before it is acted on.

pub mod api;
pub mod config;
pub mod guard;
pub mod job;
pub mod journal;
pub mod law;
pub mod recorder;
pub mod runner;
pub mod scan_job;
pub mod sim_rig;
pub mod sink;
pub mod types;
pub mod watchdog;

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use serde_json::{Value, json};
use tokio::sync::{Notify, broadcast, mpsc};

use api::{Request, fail};
use config::Config;
use guard::RunFlags;
use journal::{Journal, Record};
use runner::{RunOrder, RunnerCmd};
use sink::RecMsg;
use types::{ControlUpdate, Event, HistoryEntry, QueueItem, RunOutcome, unix_now_s};
use watchdog::Heartbeat;

/// Errors that stop the daemon from starting or running.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    #[error(transparent)]
    Config(#[from] config::ConfigError),
    #[error(transparent)]
    Journal(#[from] journal::JournalError),
    #[error("{what}: {source}")]
    Io {
        what: String,
        source: std::io::Error,
    },
    #[error("{0}")]
    Other(String),
}

fn io(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> ServiceError {
    let what = what.into();
    move |source| ServiceError::Io { what, source }
}

/// The run currently on the control thread.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Running {
    pub uid: String,
    pub name: String,
    pub attempt: u32,
    pub recording: String,
    pub step: Option<String>,
    pub trial: Option<usize>,
    pub trials_done: usize,
    pub trials_total: Option<usize>,
    pub pause_pending: bool,
    pub paused: bool,
    pub abort_pending: bool,
}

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
    config_text: String,
    state: Mutex<State>,
    journal: Arc<Mutex<Journal>>,
    flags: Arc<RunFlags>,
    heartbeat: Arc<Heartbeat>,
    events: broadcast::Sender<Arc<str>>,
    runner: Mutex<std::sync::mpsc::Sender<RunnerCmd>>,
    wake: Notify,
    next_uid: AtomicU64,
    pub control_updates: AtomicU64,
}

impl Shared {
    fn state(&self) -> MutexGuard<'_, State> {
        // A panic while holding the lock cannot leave the plain data half-updated in a way that
        // matters more than stopping would; keep serving.
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn journal(&self, rec: &Record) -> Result<(), String> {
        let mut j = self.journal.lock().unwrap_or_else(|p| p.into_inner());
        j.append(rec).map_err(|e| e.to_string())
    }

    pub fn subscribe(&self) -> broadcast::Receiver<Arc<str>> {
        self.events.subscribe()
    }

    fn broadcast(&self, e: &Event) {
        if let Ok(s) = serde_json::to_string(e) {
            let _ = self.events.send(Arc::from(s.as_str()));
        }
    }

    fn new_uid(&self) -> String {
        let n = self.next_uid.fetch_add(1, Ordering::Relaxed);
        let t = (unix_now_s() * 1000.0) as u64;
        format!("{t:x}-{n}")
    }

    /// Answers one request.
    pub async fn handle(&self, req: Request) -> Value {
        match req {
            Request::Status => self.status(),
            Request::QueueGet => {
                let s = self.state();
                json!({"success": true, "msg": "", "items": s.queue,
                    "running_item_uid": s.running.as_ref().map(|r| r.uid.clone()),
                    "queue_counter": s.queue_counter})
            }
            Request::HistoryGet => {
                let s = self.state();
                json!({"success": true, "msg": "", "items": s.history,
                    "history_counter": s.history_counter})
            }
            Request::QueueItemAdd { item } => self.queue_add(item).await,
            Request::QueueItemRemove { uid } => self.queue_remove(&uid),
            Request::QueueItemMove { uid, pos } => self.queue_move(&uid, pos),
            Request::QueueStart => {
                let mut s = self.state();
                if s.shutting_down {
                    return fail("the daemon is shutting down");
                }
                s.queue_started = true;
                s.status_counter += 1;
                drop(s);
                self.wake.notify_one();
                json!({"success": true, "msg": "queue started"})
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
                json!({"success": true, "msg": msg})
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
                json!({"success": true, "msg": "pausing at the next safe point between trials"})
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
                json!({"success": true, "msg": "resuming"})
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
                json!({"success": true, "msg": format!("aborting: {reason}")})
            }
            Request::Estop => {
                // E-stop also stops the queue: nothing starts again until someone says so.
                self.flags.estop.store(true, Ordering::SeqCst);
                let running = {
                    let mut s = self.state();
                    s.queue_started = false;
                    s.status_counter += 1;
                    s.running.as_ref().map(|r| r.uid.clone())
                };
                let e = Event::Safety {
                    uid: running.clone(),
                    kind: "estop_request".into(),
                    reason: "e-stop requested by a client".into(),
                    update: None,
                };
                self.broadcast(&e);
                json!({"success": true, "msg": if running.is_some() {
                    "e-stop: drive to 0 now; run aborted; queue stopped"
                } else {
                    "e-stop: drive is off; queue stopped"
                }})
            }
            Request::InjectFault { fault } => {
                if !self.config.safety.allow_fault_injection {
                    return fail("fault injection is disabled (safety.allow_fault_injection)");
                }
                if self.state().running.is_none() {
                    return fail("no run to inject a fault into");
                }
                self.flags.inject(fault);
                json!({"success": true, "msg": format!("injected {fault:?}")})
            }
            Request::Subscribe => fail("subscribe is handled by the connection"),
        }
    }

    fn status(&self) -> Value {
        let s = self.state();
        let state = match &s.running {
            None => "idle",
            Some(r) if r.abort_pending => "aborting",
            Some(r) if r.paused => "paused",
            Some(r) if r.pause_pending => "pausing",
            Some(_) => "running",
        };
        let live = s.live;
        json!({
            "success": true, "msg": "",
            "manager_state": state,
            "queue_started": s.queue_started,
            "items_in_queue": s.queue.len(),
            "items_in_history": s.history.len(),
            "running_item_uid": s.running.as_ref().map(|r| r.uid.clone()),
            "run": s.running,
            "gamma_target_g": live.map(|l| l.gamma_target_g),
            "gamma_measured_g": live.map(|l| l.gamma_measured_g),
            "drive_volts": live.map(|l| l.drive_volts).unwrap_or(0.0),
            // The guard's record of the output switch (updated on every switch, not per update).
            "output_on": self.heartbeat.drive_on(),
            "t_s": live.map(|l| l.t_s),
            "control_updates": self.control_updates.load(Ordering::Relaxed),
            "watchdog_trips": self.heartbeat.trips(),
            "last_safety": s.last_safety,
            "queue_counter": s.queue_counter,
            "history_counter": s.history_counter,
            "status_counter": s.status_counter,
            "version": env!("CARGO_PKG_VERSION"),
        })
    }

    async fn queue_add(&self, new: api::NewItem) -> Value {
        // Parsing and the limit check (for a script: the full dry run, up to seconds) run on
        // the blocking pool, so a slow check never holds a reactor thread that status, abort
        // and e-stop requests need.
        let (text, path, safety) = (
            new.protocol_text.clone(),
            new.protocol_path.clone(),
            self.config.safety.clone(),
        );
        let checked = tokio::task::spawn_blocking(move || {
            let protocol = job::Protocol::parse(&text, path.as_deref())?;
            protocol.check_limits(&safety)?;
            Ok::<_, String>(protocol.kind())
        })
        .await;
        let kind = match checked {
            Ok(Ok(kind)) => kind,
            Ok(Err(e)) => return fail(format!("protocol refused: {e}")),
            Err(e) => return fail(format!("protocol check failed: {e}")),
        };
        let item = QueueItem {
            uid: self.new_uid(),
            name: new.name.unwrap_or_else(|| {
                new.protocol_path
                    .as_deref()
                    .and_then(|p| std::path::Path::new(p).file_stem())
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_else(|| kind.into())
            }),
            protocol_text: new.protocol_text,
            protocol_path: new.protocol_path,
            seed: new.seed.unwrap_or(1),
            submitted_unix_s: unix_now_s(),
            finished_trials: vec![],
            attempts: 0,
            interrupted: None,
        };
        let mut s = self.state();
        if s.shutting_down {
            return fail("the daemon is shutting down");
        }
        if let Err(e) = self.journal(&Record::QueueAdd { item: item.clone() }) {
            return fail(format!("not queued: {e}"));
        }
        s.queue.push(item.clone());
        s.queue_counter += 1;
        let qc = s.queue_counter;
        drop(s);
        self.broadcast(&Event::QueueChanged { queue_counter: qc });
        self.wake.notify_one();
        json!({"success": true, "msg": "queued", "item": item, "qsize": qc})
    }

    fn queue_remove(&self, uid: &str) -> Value {
        let mut s = self.state();
        if s.running.as_ref().is_some_and(|r| r.uid == uid) {
            return fail(format!("item {uid} is running; abort it first"));
        }
        let Some(i) = s.queue.iter().position(|q| q.uid == uid) else {
            return fail(format!("no queued item {uid}"));
        };
        if let Err(e) = self.journal(&Record::QueueRemove { uid: uid.into() }) {
            return fail(format!("not removed: {e}"));
        }
        let item = s.queue.remove(i);
        s.queue_counter += 1;
        let qc = s.queue_counter;
        drop(s);
        self.broadcast(&Event::QueueChanged { queue_counter: qc });
        json!({"success": true, "msg": "removed", "item": item})
    }

    fn queue_move(&self, uid: &str, pos: usize) -> Value {
        let mut s = self.state();
        let running = s.running.as_ref().map(|r| r.uid.clone());
        if running.as_deref() == Some(uid) {
            return fail(format!("item {uid} is running and cannot move"));
        }
        let Some(i) = s.queue.iter().position(|q| q.uid == uid) else {
            return fail(format!("no queued item {uid}"));
        };
        // Nothing moves ahead of the running item (it is at the head).
        let first = usize::from(running.is_some());
        let pos = pos.max(first).min(s.queue.len() - 1);
        if let Err(e) = self.journal(&Record::QueueMove {
            uid: uid.into(),
            pos,
        }) {
            return fail(format!("not moved: {e}"));
        }
        let item = s.queue.remove(i);
        s.queue.insert(pos, item);
        s.queue_counter += 1;
        let qc = s.queue_counter;
        drop(s);
        self.broadcast(&Event::QueueChanged { queue_counter: qc });
        json!({"success": true, "msg": format!("moved to {pos}"), "pos": pos})
    }

    /// Starts the head of the queue if the queue is started and nothing runs.
    fn try_start(&self) {
        let mut s = self.state();
        if !s.queue_started || s.running.is_some() || s.shutting_down {
            return;
        }
        let Some(item) = s.queue.first().cloned() else {
            return;
        };
        let attempt = item.attempts + 1;
        let recording = self
            .config
            .runs_dir()
            .join(format!("{}-a{attempt}.mcap", item.uid));
        let rec_str = recording.to_string_lossy().into_owned();
        if let Err(e) = self.journal(&Record::RunStart {
            uid: item.uid.clone(),
            attempt,
            recording: rec_str.clone(),
        }) {
            tracing::error!("cannot start {}: {e}", item.uid);
            s.queue_started = false;
            return;
        }
        s.queue[0].attempts = attempt;
        s.running = Some(Running {
            uid: item.uid.clone(),
            name: item.name.clone(),
            attempt,
            recording: rec_str,
            step: None,
            trial: None,
            trials_done: item.finished_trials.len(),
            trials_total: None,
            pause_pending: false,
            paused: false,
            abort_pending: false,
        });
        s.status_counter += 1;
        self.flags.reset();
        let mut provenance = BTreeMap::new();
        provenance.insert("config".into(), self.config_text.clone());
        provenance.insert("protocol".into(), item.protocol_text.clone());
        provenance.insert(
            "protocol_path".into(),
            item.protocol_path.clone().unwrap_or_default(),
        );
        provenance.insert("seed".into(), item.seed.to_string());
        provenance.insert("shaker_version".into(), env!("CARGO_PKG_VERSION").into());
        provenance.insert("run_uid".into(), item.uid.clone());
        provenance.insert("attempt".into(), attempt.to_string());
        provenance.insert(
            "resumed_trials".into(),
            item.finished_trials.len().to_string(),
        );
        if let Some(int) = &item.interrupted {
            provenance.insert(
                "resumes_after".into(),
                format!(
                    "attempt {} interrupted at trial {}: {}",
                    int.attempt, int.trial, int.reason
                ),
            );
        }
        let order = RunOrder {
            item,
            attempt,
            recording,
            provenance,
        };
        let tx = self.runner.lock().unwrap_or_else(|p| p.into_inner());
        if tx.send(RunnerCmd::Run(Box::new(order))).is_err() {
            tracing::error!("control thread is gone; queue stopped");
            s.running = None;
            s.queue_started = false;
        }
    }

    /// Applies one event from the control thread to the state, then publishes it.
    fn apply(&self, e: &Event) {
        let mut s = self.state();
        match e {
            Event::Control { update, .. } => {
                s.live = Some(*update);
                self.control_updates.fetch_add(1, Ordering::Relaxed);
            }
            Event::Step { step, trial, .. } => {
                if let Some(r) = s.running.as_mut() {
                    r.step = Some(step.clone());
                    r.trial = *trial;
                }
                s.status_counter += 1;
            }
            Event::TrialStarted { trial, .. } => {
                if let Some(r) = s.running.as_mut() {
                    r.trial = Some(*trial);
                }
                s.status_counter += 1;
            }
            Event::TrialFinished {
                uid, record, total, ..
            } => {
                if let Some(q) = s.queue.iter_mut().find(|q| &q.uid == uid) {
                    q.finished_trials.push(record.clone());
                }
                if let Some(r) = s.running.as_mut() {
                    r.trials_done += 1;
                    r.trials_total = *total;
                }
                s.status_counter += 1;
            }
            Event::Paused { .. } => {
                if let Some(r) = s.running.as_mut() {
                    r.paused = true;
                    r.pause_pending = false;
                }
                s.status_counter += 1;
            }
            Event::Resumed { .. } => {
                if let Some(r) = s.running.as_mut() {
                    r.paused = false;
                }
                s.status_counter += 1;
            }
            Event::Safety { .. } => {
                s.last_safety = serde_json::to_value(e).ok();
                s.status_counter += 1;
            }
            Event::RunEnded {
                uid,
                attempt,
                outcome,
                reason,
                trials,
                results,
            } => {
                let entry = HistoryEntry {
                    uid: uid.clone(),
                    name: s
                        .running
                        .as_ref()
                        .map(|r| r.name.clone())
                        .unwrap_or_default(),
                    attempt: *attempt,
                    outcome: *outcome,
                    reason: reason.clone(),
                    trials: *trials,
                    recording: s.running.as_ref().map(|r| r.recording.clone()),
                    results: results.clone(),
                    ended_unix_s: unix_now_s(),
                };
                if let Err(err) = self.journal(&Record::RunEnd {
                    entry: entry.clone(),
                }) {
                    tracing::error!("journal: {err}");
                }
                match outcome {
                    RunOutcome::Interrupted => {
                        if let Some(q) = s.queue.iter_mut().find(|q| &q.uid == uid) {
                            q.interrupted = Some(types::Interruption {
                                attempt: *attempt,
                                trial: *trials,
                                reason: reason.clone().unwrap_or_default(),
                            });
                        }
                    }
                    _ => s.queue.retain(|q| &q.uid != uid),
                }
                // After anything but a clean finish the queue stops: nothing starts unattended
                // after a fault.
                if *outcome != RunOutcome::Completed {
                    s.queue_started = false;
                }
                s.history.push(entry);
                s.running = None;
                s.live = None;
                s.queue_counter += 1;
                s.history_counter += 1;
                s.status_counter += 1;
            }
            Event::RunStarted { .. } | Event::QueueChanged { .. } | Event::Lagged { .. } => {}
        }
        drop(s);
        if matches!(e, Event::RunEnded { .. }) {
            self.wake.notify_one();
        }
        self.broadcast(e);
    }
}

/// Binds the unix socket with the configured mode, refusing to steal one a live daemon uses.
fn bind_unix(path: &std::path::Path, mode: u32) -> Result<tokio::net::UnixListener, ServiceError> {
    use std::os::unix::fs::{FileTypeExt, PermissionsExt};
    if let Ok(meta) = std::fs::symlink_metadata(path) {
        if !meta.file_type().is_socket() {
            return Err(ServiceError::Other(format!(
                "{} exists and is not a socket; refusing to replace it",
                path.display()
            )));
        }
        if std::os::unix::net::UnixStream::connect(path).is_ok() {
            return Err(ServiceError::Other(format!(
                "another shaker daemon is listening on {}; refusing to start (its socket is left \
                 alone)",
                path.display()
            )));
        }
        std::fs::remove_file(path).map_err(io(format!("removing stale {}", path.display())))?;
    }
    let l =
        tokio::net::UnixListener::bind(path).map_err(io(format!("binding {}", path.display())))?;
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode))
        .map_err(io(format!("chmod {}", path.display())))?;
    Ok(l)
}

/// Runs the daemon until SIGINT or SIGTERM. `config_text` is recorded as provenance.
pub fn run_daemon(config: Config, config_text: String) -> Result<(), ServiceError> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .thread_name("shaker-api")
        .build()
        .map_err(io("starting the tokio runtime"))?;
    let res = rt.block_on(daemon_main(config, config_text));
    // A control thread that did not stop (see SHUTDOWN_WAIT) must not hold the exit.
    rt.shutdown_timeout(Duration::from_secs(1));
    res
}

async fn daemon_main(config: Config, config_text: String) -> Result<(), ServiceError> {
    std::fs::create_dir_all(config.runs_dir())
        .map_err(io(format!("creating {}", config.runs_dir().display())))?;

    // One daemon per data dir (the journal has one writer) and per socket: a second one is
    // refused before it touches the journal, the instruments or the first one's socket.
    let _lock = lock_data_dir(&config.data_dir)?;
    let mode = config
        .socket_mode()
        .map_err(|m| ServiceError::Other(format!("socket.mode: {m}")))?;
    let socket_path = config.socket_path();
    if let Some(dir) = socket_path.parent() {
        std::fs::create_dir_all(dir).map_err(io(format!("creating {}", dir.display())))?;
    }
    let unix = bind_unix(&socket_path, mode)?;
    // Ours from here: removed when the daemon ends, however it ends.
    let _socket_file = SocketFile(socket_path.clone());
    let tcp = match &config.socket.tcp {
        Some(addr) => Some(
            tokio::net::TcpListener::bind(addr)
                .await
                .map_err(io(format!("binding {addr}")))?,
        ),
        None => None,
    };

    // Safety first: before anything else moves, the drive is forced off.
    runner::force_drive_off(&config).map_err(ServiceError::Other)?;

    let replayed = Journal::replay(&config.journal_path())?;
    for uid in &replayed.interrupted {
        tracing::warn!("run {uid} was interrupted by a crash; it resumes when the queue starts");
    }
    let journal = Arc::new(Mutex::new(Journal::open(&config.journal_path())?));
    // Close the interrupted attempts in the journal, so the history shows them once.
    for uid in &replayed.interrupted {
        if let Some(h) = replayed.history.iter().rev().find(|h| &h.uid == uid) {
            journal
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .append(&Record::RunEnd { entry: h.clone() })?;
        }
    }

    let heartbeat = Arc::new(Heartbeat::new(Duration::from_millis(
        config.safety.watchdog_ms,
    )));
    let flags = Arc::new(RunFlags::default());
    let (hub_tx, mut hub_rx) = mpsc::unbounded_channel::<Event>();
    let (rec_tx, rec_rx) = std::sync::mpsc::channel::<RecMsg>();
    let (run_tx, run_rx) = std::sync::mpsc::channel::<RunnerCmd>();
    let (events, _) = broadcast::channel(4096);

    let rec_cfg = config.recorder.clone();
    let recorder = std::thread::Builder::new()
        .name("shaker-recorder".into())
        .spawn(move || recorder::run(rec_rx, rec_cfg))
        .map_err(io("starting the recorder thread"))?;
    let wd_stop = Arc::new(AtomicBool::new(false));
    let wd = watchdog::spawn(heartbeat.clone(), wd_stop.clone())
        .map_err(io("starting the watchdog thread"))?;
    let runner_ctx = runner::RunnerCtx {
        config: Arc::new(config.clone()),
        flags: flags.clone(),
        heartbeat: heartbeat.clone(),
        journal: journal.clone(),
        hub: hub_tx,
        rec: rec_tx.clone(),
    };
    let runner = std::thread::Builder::new()
        .name("shaker-control".into())
        .spawn(move || runner::run(run_rx, runner_ctx))
        .map_err(io("starting the control thread"))?;

    let shared = Arc::new(Shared {
        config: config.clone(),
        config_text,
        state: Mutex::new(State {
            queue: replayed.queue,
            history: replayed.history,
            ..State::default()
        }),
        journal,
        flags: flags.clone(),
        heartbeat: heartbeat.clone(),
        events,
        runner: Mutex::new(run_tx.clone()),
        wake: Notify::new(),
        next_uid: AtomicU64::new(0),
        control_updates: AtomicU64::new(0),
    });

    let hub = {
        let shared = shared.clone();
        tokio::spawn(async move {
            while let Some(e) = hub_rx.recv().await {
                shared.apply(&e);
            }
        })
    };
    let manager = {
        let shared = shared.clone();
        tokio::spawn(async move {
            loop {
                shared.wake.notified().await;
                shared.try_start();
            }
        })
    };
    let accept_unix = {
        let shared = shared.clone();
        let own_uid = rustix::process::getuid().as_raw();
        tokio::spawn(async move {
            loop {
                let Ok((stream, _)) = unix.accept().await else {
                    tokio::time::sleep(Duration::from_millis(10)).await;
                    continue;
                };
                let peer = stream.peer_cred().ok().map(|c| c.uid());
                let shared = shared.clone();
                tokio::spawn(async move {
                    if let Err(msg) = api::check_peer(peer, own_uid) {
                        tracing::warn!("{msg}");
                        refuse(stream, &msg).await;
                        return;
                    }
                    api::serve(shared, stream).await;
                });
            }
        })
    };
    let accept_tcp = tcp.map(|tcp| {
        let shared = shared.clone();
        tokio::spawn(async move {
            loop {
                let Ok((stream, peer)) = tcp.accept().await else {
                    tokio::time::sleep(Duration::from_millis(10)).await;
                    continue;
                };
                if !peer.ip().is_loopback() {
                    continue;
                }
                let _ = stream.set_nodelay(true);
                tokio::spawn(api::serve(shared.clone(), stream));
            }
        })
    });

    eprintln!(
        "shaker daemon {} listening on {}",
        env!("CARGO_PKG_VERSION"),
        socket_path.display()
    );

    wait_for_signal().await?;
    tracing::warn!("signal received: stopping the drive, finishing the recording");

    // Shutdown: no new runs; the running one stops (drive to 0) and stays queued for resume.
    shared.state().shutting_down = true;
    flags.shutdown.store(true, Ordering::SeqCst);
    accept_unix.abort();
    if let Some(t) = accept_tcp {
        t.abort();
    }
    manager.abort();
    let _ = run_tx.send(RunnerCmd::Exit);
    drop(run_tx);
    *shared.runner.lock().unwrap_or_else(|p| p.into_inner()) = std::sync::mpsc::channel().0;
    // The control thread stops at its next control update. One stuck in the simulated world
    // never gets there: after SHUTDOWN_WAIT the drive is set to 0 out of band and the daemon
    // exits without it (its run stays open in the journal and resumes as after a crash).
    let joined = tokio::time::timeout(
        SHUTDOWN_WAIT,
        tokio::task::spawn_blocking(move || runner.join()),
    )
    .await;
    if joined.is_ok() {
        // The control thread is gone, so the hub's channel closes once it has applied the last
        // events (the run's end is journaled there).
        let _ = hub.await;
    } else {
        let reached = heartbeat.kill_now();
        tracing::error!(
            reached,
            "the control thread did not stop within {SHUTDOWN_WAIT:?}; drive set to 0 out of \
             band, exiting without it"
        );
        hub.abort();
    }
    let _ = rec_tx.send(RecMsg::Shutdown);
    let _ = tokio::task::spawn_blocking(move || recorder.join()).await;
    wd_stop.store(true, Ordering::SeqCst);
    let _ = wd.join();
    Ok(())
}

/// How long shutdown waits for the control thread.
const SHUTDOWN_WAIT: Duration = Duration::from_secs(10);

/// The daemon's socket file, removed when dropped.
struct SocketFile(std::path::PathBuf);

impl Drop for SocketFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// Takes the data dir's lock (`daemon.lock`, held until the process ends: the kernel releases
/// it even after kill -9) and writes our pid into it.
fn lock_data_dir(dir: &std::path::Path) -> Result<std::fs::File, ServiceError> {
    use std::io::{Read, Seek, Write};
    let path = dir.join("daemon.lock");
    let mut f = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .map_err(io(format!("opening {}", path.display())))?;
    match f.try_lock() {
        Ok(()) => {}
        Err(std::fs::TryLockError::WouldBlock) => {
            let mut pid = String::new();
            let _ = f.read_to_string(&mut pid);
            return Err(ServiceError::Other(format!(
                "another shaker daemon (pid {}) is running on the data dir {}; refusing to start",
                pid.trim(),
                dir.display()
            )));
        }
        Err(std::fs::TryLockError::Error(e)) => {
            return Err(io(format!("locking {}", path.display()))(e));
        }
    }
    let write = f
        .set_len(0)
        .and_then(|()| f.rewind())
        .and_then(|()| writeln!(f, "{}", std::process::id()))
        .and_then(|()| f.flush());
    write.map_err(io(format!("writing {}", path.display())))?;
    Ok(f)
}

async fn refuse(mut stream: tokio::net::UnixStream, msg: &str) {
    use tokio::io::AsyncWriteExt;
    let mut line = fail(msg).to_string();
    line.push('\n');
    let _ = stream.write_all(line.as_bytes()).await;
    let _ = stream.shutdown().await;
}

async fn wait_for_signal() -> Result<(), ServiceError> {
    use tokio::signal::unix::{SignalKind, signal};
    let mut term = signal(SignalKind::terminate()).map_err(io("installing SIGTERM handler"))?;
    let mut int = signal(SignalKind::interrupt()).map_err(io("installing SIGINT handler"))?;
    tokio::select! {
        _ = term.recv() => {},
        _ = int.recv() => {},
    }
    Ok(())
}

/// The default socket path a client uses when none is given: `$SHAKER_SOCKET`, else
/// `shaker-data/shaker.sock` (the default config's).
pub fn default_socket_path() -> PathBuf {
    std::env::var_os("SHAKER_SOCKET")
        .map(PathBuf::from)
        .unwrap_or_else(|| Config::default().socket_path())
}
