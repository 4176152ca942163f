//! Starting and stopping the service, in the order safety asks for: hold the data dir and the
//! sockets (refusing a second daemon), force the drive off, recover the journal, start the
//! recorder, watchdog and control threads, serve; on SIGINT/SIGTERM stop the run (drive to 0),
//! finish its recording and exit.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use tokio::sync::{Notify, broadcast, mpsc};

use super::config::Config;
use super::data_dir::lock_data_dir;
use super::error::{ServiceError, io};
use super::guard::RunFlags;
use super::job::JobCatalog;
use super::journal::{Journal, Record, Replayed};
use super::runner::{self, RunnerCmd};
use super::shared::{Shared, State};
use super::sink::RecMsg;
use super::sockets::{Admission, SocketFile, bind_unix, spawn_tcp_accept, spawn_unix_accept};
use super::types::Event;
use super::watchdog::{self, Heartbeat};

/// How long shutdown waits for the control thread.
const SHUTDOWN_WAIT: Duration = Duration::from_secs(10);

/// Runs the daemon until SIGINT or SIGTERM. `config_text` is recorded as provenance; `catalog`
/// says how protocol files become jobs.
pub fn run_daemon(
    config: Config,
    config_text: String,
    catalog: JobCatalog,
) -> Result<(), ServiceError> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .thread_name("shaker-api")
        .build()
        .map_err(io("starting the tokio runtime"))?;
    let res = rt.block_on(daemon_main(config, config_text, catalog));
    // A control thread that did not stop (see SHUTDOWN_WAIT) must not hold the exit.
    rt.shutdown_timeout(Duration::from_secs(1));
    res
}

async fn daemon_main(
    config: Config,
    config_text: String,
    catalog: JobCatalog,
) -> Result<(), ServiceError> {
    let held = hold_files(&config).await?;
    // A file-size limit (RLIMIT_FSIZE) must reach the recorder as a write error, which stops the
    // run, rather than as SIGXFSZ, which would kill the daemon. A handled signal is not fatal.
    let _xfsz = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::from_raw(
        rustix::process::Signal::XFSZ.as_raw(),
    ))
    .map_err(io("installing the SIGXFSZ handler"))?;

    // Safety first: before anything else moves, the drive is forced off.
    (catalog.drive_off)(&config.backend).map_err(ServiceError::Other)?;

    let (replayed, journal) = recover_journal(&config)?;
    repair_recordings(&config, &replayed);
    let grants = super::auth::resolve_grants(
        &config.socket.groups,
        &std::fs::read_to_string("/etc/group").unwrap_or_default(),
    )
    .map_err(|e| ServiceError::Other(format!("[socket] groups: {e}")))?;
    let live = match &config.live_view.listen {
        Some(addr) => {
            let lv = super::live_view::LiveView::start(addr)
                .await
                .map_err(|e| ServiceError::Other(e.to_string()))?;
            eprintln!("live view on {} (Foxglove WebSocket, read-only)", lv.url());
            Some(Arc::new(lv))
        }
        None => None,
    };
    let threads = start_threads(&config, &journal, catalog, live)?;
    let shared = Arc::new(Shared {
        config: config.clone(),
        config_text,
        state: Mutex::new(State {
            queue: replayed.queue,
            history: replayed.history,
            audit: replayed.audit,
            ended: replayed.ended,
            ..State::default()
        }),
        journal,
        flags: threads.flags.clone(),
        heartbeat: threads.heartbeat.clone(),
        events: broadcast::channel(4096).0,
        runner: Mutex::new(threads.run_tx.clone()),
        wake: Notify::new(),
        next_uid: AtomicU64::new(0),
        control_updates: AtomicU64::new(0),
        catalog,
        recorder: threads.rest.rec_tx.clone(),
        tokens: super::auth::TokenStore::new(super::auth::tokens_path(&config.data_dir)),
        grants,
        throttle: super::auth::Throttle::new(config.socket.refusal_burst),
        estop_rule: super::auth::EstopRule::default(),
    });
    let tasks = Tasks::spawn(&shared, threads.hub_rx, held.unix, held.tcp, held.usr1);

    eprintln!(
        "shaker daemon {} listening on {}",
        env!("CARGO_PKG_VERSION"),
        held.socket_file.0.display()
    );
    wait_for_signal().await?;
    tracing::warn!("signal received: stopping the drive, finishing the recording");
    shut_down(&shared, tasks, threads.rest).await;
    Ok(())
}

/// What the daemon holds on the file system while it runs.
struct Held {
    /// The data dir's lock (held until the process ends).
    _lock: std::fs::File,
    unix: tokio::net::UnixListener,
    /// Ours from here: removed when the daemon ends, however it ends.
    socket_file: SocketFile,
    tcp: Option<tokio::net::TcpListener>,
    /// SIGUSR1, the e-stop (`shaker estop --signal`).
    usr1: tokio::signal::unix::Signal,
}

/// Recordings left without summary and footer (a killed daemon, a full disk) are repaired before
/// anything else runs, so every file of the history opens in any MCAP reader.
fn repair_recordings(config: &Config, replayed: &Replayed) {
    for h in &replayed.history {
        let Some(p) = h.recording.as_deref().map(std::path::Path::new) else {
            continue;
        };
        if !p.exists() {
            continue;
        }
        match super::recorder::repair(p, &config.recorder) {
            Ok(Some(r)) => tracing::warn!(
                "repaired {} ({} messages kept; {} -> {} bytes)",
                p.display(),
                r.messages,
                r.bytes_before,
                r.bytes_after
            ),
            Ok(None) => {}
            Err(e) => tracing::error!("{e}"),
        }
    }
}

/// One daemon per data dir (the journal has one writer) and per socket: a second one is refused
/// before it touches the journal, the instruments or the first one's socket.
async fn hold_files(config: &Config) -> Result<Held, ServiceError> {
    std::fs::create_dir_all(config.runs_dir())
        .map_err(io(format!("creating {}", config.runs_dir().display())))?;
    // SIGUSR1 is the e-stop (`shaker estop --signal`): handled from before the pid is written,
    // so it never kills the daemon with its default action.
    let usr1 = super::estop::install_signal()?;
    let lock = lock_data_dir(&config.data_dir)?;
    // The TCP credentials exist from the first start on (`shaker token show`); a tokens file
    // others may read is refused here, before anything listens.
    super::auth::ensure_tokens(&config.data_dir).map_err(|e| ServiceError::Other(e.to_string()))?;
    let mode = config
        .socket_mode()
        .map_err(|m| ServiceError::Other(format!("socket.mode: {m}")))?;
    let socket_path: PathBuf = config.socket_path();
    if let Some(dir) = socket_path.parent() {
        std::fs::create_dir_all(dir).map_err(io(format!("creating {}", dir.display())))?;
    }
    let unix = bind_unix(&socket_path, mode)?;
    let socket_file = SocketFile(socket_path);
    let tcp = match &config.socket.tcp {
        Some(addr) => Some(
            tokio::net::TcpListener::bind(addr)
                .await
                .map_err(io(format!("binding {addr}")))?,
        ),
        None => None,
    };
    Ok(Held {
        _lock: lock,
        unix,
        socket_file,
        tcp,
        usr1,
    })
}

/// Replays the journal and opens it for appending; closes the attempts a crash interrupted, so
/// the history shows them once (they resume when the queue starts).
fn recover_journal(config: &Config) -> Result<(Replayed, Arc<Mutex<Journal>>), ServiceError> {
    let replayed = Journal::replay(&config.journal_path())?;
    for uid in &replayed.interrupted {
        tracing::warn!("run {uid} was interrupted by a crash; it resumes when the queue starts");
    }
    let journal = Arc::new(Mutex::new(Journal::open(&config.journal_path())?));
    for uid in &replayed.interrupted {
        if let Some(h) = replayed.history.iter().rev().find(|h| &h.uid == uid) {
            journal
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .append(&Record::RunEnd { entry: h.clone() })?;
        }
    }
    Ok((replayed, journal))
}

/// The service's threads and the channels to them.
struct Threads {
    flags: Arc<RunFlags>,
    heartbeat: Arc<Heartbeat>,
    run_tx: std::sync::mpsc::Sender<RunnerCmd>,
    hub_rx: mpsc::UnboundedReceiver<Event>,
    rest: ThreadHandles,
}

/// What shutdown needs of the threads.
struct ThreadHandles {
    flags: Arc<RunFlags>,
    heartbeat: Arc<Heartbeat>,
    run_tx: std::sync::mpsc::Sender<RunnerCmd>,
    rec_tx: std::sync::mpsc::Sender<RecMsg>,
    recorder: JoinHandle<()>,
    runner: JoinHandle<()>,
    wd_stop: Arc<AtomicBool>,
    wd: JoinHandle<()>,
}

/// Starts the recorder, the watchdog and the control thread (runs execute there, never on the
/// reactor).
fn start_threads(
    config: &Config,
    journal: &Arc<Mutex<Journal>>,
    catalog: JobCatalog,
    live: Option<Arc<super::live_view::LiveView>>,
) -> Result<Threads, ServiceError> {
    let heartbeat = Arc::new(Heartbeat::new(Duration::from_millis(
        config.safety.watchdog_ms,
    )));
    let flags = Arc::new(RunFlags::default());
    let (hub_tx, hub_rx) = mpsc::unbounded_channel::<Event>();
    let (rec_tx, rec_rx) = std::sync::mpsc::channel::<RecMsg>();
    let (run_tx, run_rx) = std::sync::mpsc::channel::<RunnerCmd>();

    let rec_cfg = config.recorder.clone();
    let recorder = std::thread::Builder::new()
        .name("shaker-recorder".into())
        .spawn({
            let flags = flags.clone();
            move || super::recorder::run(rec_rx, rec_cfg, flags, live)
        })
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
        catalog,
    };
    let runner = std::thread::Builder::new()
        .name("shaker-control".into())
        .spawn(move || runner::run(run_rx, runner_ctx))
        .map_err(io("starting the control thread"))?;
    Ok(Threads {
        flags: flags.clone(),
        heartbeat: heartbeat.clone(),
        run_tx: run_tx.clone(),
        hub_rx,
        rest: ThreadHandles {
            flags,
            heartbeat,
            run_tx,
            rec_tx,
            recorder,
            runner,
            wd_stop,
            wd,
        },
    })
}

/// The service's tokio tasks: the hub, the queue manager and the accept loops.
struct Tasks {
    hub: tokio::task::JoinHandle<()>,
    manager: tokio::task::JoinHandle<()>,
    accept_unix: tokio::task::JoinHandle<()>,
    accept_tcp: Option<tokio::task::JoinHandle<()>>,
    estop_signal: tokio::task::JoinHandle<()>,
}

impl Tasks {
    fn spawn(
        shared: &Arc<Shared>,
        mut hub_rx: mpsc::UnboundedReceiver<Event>,
        unix: tokio::net::UnixListener,
        tcp: Option<tokio::net::TcpListener>,
        usr1: tokio::signal::unix::Signal,
    ) -> Self {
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
        let adm = Admission::new(&shared.config.socket);
        Self {
            hub,
            manager,
            accept_unix: spawn_unix_accept(shared.clone(), unix, adm.clone()),
            accept_tcp: tcp.map(|tcp| spawn_tcp_accept(shared.clone(), tcp, adm)),
            estop_signal: {
                let shared = shared.clone();
                super::estop::spawn_signal_handler(usr1, move || shared.estop_by_signal())
            },
        }
    }
}

/// Shutdown: no new runs; the running one stops (drive to 0) and stays queued for resume.
async fn shut_down(shared: &Shared, tasks: Tasks, threads: ThreadHandles) {
    shared.state().shutting_down = true;
    threads.flags.shutdown.store(true, Ordering::SeqCst);
    tasks.accept_unix.abort();
    tasks.estop_signal.abort();
    if let Some(t) = tasks.accept_tcp {
        t.abort();
    }
    tasks.manager.abort();
    let _ = threads.run_tx.send(RunnerCmd::Exit);
    drop(threads.run_tx);
    *shared.runner.lock().unwrap_or_else(|p| p.into_inner()) = std::sync::mpsc::channel().0;
    // The control thread stops at its next control update. One stuck in the simulated world
    // never gets there: after SHUTDOWN_WAIT the drive is set to 0 out of band and the daemon
    // exits without it (its run stays open in the journal and resumes as after a crash).
    let runner = threads.runner;
    let joined = tokio::time::timeout(
        SHUTDOWN_WAIT,
        tokio::task::spawn_blocking(move || runner.join()),
    )
    .await;
    if joined.is_ok() {
        // The control thread is gone, so the hub's channel closes once it has applied the last
        // events (the run's end is journaled there).
        let _ = tasks.hub.await;
    } else {
        let reached = threads.heartbeat.kill_now();
        tracing::error!(
            reached,
            "the control thread did not stop within {SHUTDOWN_WAIT:?}; drive set to 0 out of \
             band, exiting without it"
        );
        tasks.hub.abort();
    }
    let _ = threads.rec_tx.send(RecMsg::Shutdown);
    let recorder = threads.recorder;
    let _ = tokio::task::spawn_blocking(move || recorder.join()).await;
    threads.wd_stop.store(true, Ordering::SeqCst);
    let _ = threads.wd.join();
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
