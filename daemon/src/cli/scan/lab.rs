//! `--backend serial`: a protocol file run on the instruments by the daemon's own job.
//!
//! `shaker scan FILE --backend serial --config CFG` and `shaker front FILE --backend serial
//! --config CFG` do not drive the instruments themselves: they start `shaker daemon` as a child
//! on a private data dir (its config is CFG with that data dir, a private unix socket and no TCP
//! listener or live view), submit the file and follow the run over the socket. The instruments
//! are therefore held by exactly what holds them under `shaker submit`: the daemon's drive-off at
//! start, its guard and watchdog, its trial journal and its MCAP recording (kept in the data
//! dir, `runs/`). A daemon already running on CFG's own data dir is refused (it may drive the
//! same instruments); its lock is held for the run. SIGINT or SIGTERM to the command is passed on to the daemon, which stops the
//! run with the drive at 0 and closes the recording before it exits; the daemon also exits when
//! the command dies (`shaker daemon --exit-with-parent`).

use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicI32, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, channel};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use serde_json::Value;

use crate::service::api_types::{Empty, History, NewItem, Queued, Reply, Request};
use crate::service::config::{BackendConfig, Config};
use crate::service::data_dir::lock_data_dir;
use crate::service::types::{Event, HistoryEntry, RunOutcome};

/// How long the daemon may take to come up (it switches the drive off first).
const START_WAIT: Duration = Duration::from_secs(30);
/// How long a stopping daemon may take (its shutdown waits up to 10 s for the control thread).
const STOP_WAIT: Duration = Duration::from_secs(20);
/// Longest unix socket path (`sun_path` holds 108 bytes with its NUL).
const MAX_SOCKET_PATH: usize = 100;

/// The instrument config of `--config`, read as the daemon reads it: refused unless its backend
/// is the instruments (`[backend] kind = "serial"`).
pub fn serial_config(config: Option<&Path>) -> anyhow::Result<(PathBuf, Config)> {
    let Some(path) = config else {
        bail!(
            "--backend serial needs --config CFG: the daemon's config file with `[backend] kind = \
             \"serial\"` and the instruments' links (see docs/lab-rig.md)"
        );
    };
    let cfg = Config::from_file(path)?;
    if !matches!(cfg.backend, BackendConfig::Serial(_)) {
        bail!(
            "{}: [backend] is the simulated backend; --backend serial needs `[backend] kind = \
             \"serial\"` (or run with --backend sim)",
            path.display()
        );
    }
    Ok((path.to_path_buf(), cfg))
}

/// A fresh data dir for one run under `parent`: `lab-1`, `lab-2`, ... (the first that does not
/// exist), so no earlier run's queue or journal is replayed into it.
pub fn fresh_data_dir(parent: &Path) -> anyhow::Result<PathBuf> {
    std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    let parent = std::fs::canonicalize(parent)?;
    for n in 1.. {
        let d = parent.join(format!("lab-{n}"));
        match std::fs::create_dir(&d) {
            Ok(()) => return Ok(d),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(e).with_context(|| format!("creating {}", d.display())),
        }
    }
    bail!("no free data dir under {}", parent.display())
}

/// CFG's text with the private data dir and socket, without TCP listener and live view.
fn private_config(text: &str, data_dir: &Path, socket: &Path) -> anyhow::Result<String> {
    let mut t: toml::Table = text.parse().context("the config file")?;
    t.insert(
        "data_dir".into(),
        toml::Value::String(data_dir.display().to_string()),
    );
    let socket_table = t
        .entry("socket")
        .or_insert_with(|| toml::Value::Table(toml::Table::new()));
    if let toml::Value::Table(s) = socket_table {
        s.insert(
            "path".into(),
            toml::Value::String(socket.display().to_string()),
        );
        s.remove("tcp");
    }
    if let Some(toml::Value::Table(lv)) = t.get_mut("live_view") {
        lv.remove("listen");
    }
    Ok(toml::to_string(&t)?)
}

/// What a run on the instruments ended with (its `run_ended` event, or its history entry).
pub struct LabRun {
    pub outcome: RunOutcome,
    pub reason: Option<String>,
    /// Trials finished.
    pub trials: usize,
    pub results: Value,
    /// The MCAP file of the run.
    pub recording: Option<String>,
    /// The daemon's data dir (config, journal, `runs/` with the recording and trial journal).
    pub data_dir: PathBuf,
}

impl LabRun {
    fn from_entry(e: HistoryEntry, data_dir: PathBuf) -> Self {
        Self {
            outcome: e.outcome,
            reason: e.reason,
            trials: e.trials,
            results: e.results,
            recording: e.recording,
            data_dir,
        }
    }

    /// The run's results, or its outcome and reason as the error (with where its records are).
    pub fn completed(&self) -> anyhow::Result<&Value> {
        if self.outcome == RunOutcome::Completed {
            return Ok(&self.results);
        }
        bail!(
            "the run on the instruments ended {}: {}; {} trial(s) done; recording {}, daemon log {}",
            outcome_name(self.outcome),
            self.reason.as_deref().unwrap_or("no reason given"),
            self.trials,
            self.recording.as_deref().unwrap_or("(none)"),
            self.data_dir.join("daemon.log").display()
        )
    }
}

fn outcome_name(o: RunOutcome) -> &'static str {
    match o {
        RunOutcome::Completed => "completed",
        RunOutcome::Aborted => "aborted",
        RunOutcome::Failed => "failed",
        RunOutcome::Interrupted => "interrupted",
    }
}

/// The child daemon: SIGTERM and a bounded wait when dropped (it finishes its recording).
struct ChildDaemon {
    child: Child,
    log: PathBuf,
}

impl ChildDaemon {
    fn pid(&self) -> rustix::process::Pid {
        // A running child's pid is positive.
        rustix::process::Pid::from_child(&self.child)
    }

    fn signal(&self, sig: rustix::process::Signal) {
        let _ = rustix::process::kill_process(self.pid(), sig);
    }

    fn exited(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(Some(_)))
    }

    /// The last lines of its log (its errors say why it stopped or did not start).
    fn log_tail(&self) -> String {
        let text = std::fs::read_to_string(&self.log).unwrap_or_default();
        let lines: Vec<&str> = text.lines().rev().take(12).collect();
        lines.into_iter().rev().collect::<Vec<_>>().join("\n")
    }

    fn stop(&mut self) {
        if self.exited() {
            return;
        }
        self.signal(rustix::process::Signal::TERM);
        let end = Instant::now() + STOP_WAIT;
        while Instant::now() < end {
            if self.exited() {
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        tracing::error!("the daemon did not stop within {STOP_WAIT:?}; killing it");
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for ChildDaemon {
    fn drop(&mut self) {
        self.stop();
    }
}

/// One request on a fresh connection; the daemon's refusal is the error.
fn call(socket: &Path, req: &Request) -> anyhow::Result<Value> {
    let mut s = UnixStream::connect(socket)
        .with_context(|| format!("connecting to the daemon at {}", socket.display()))?;
    let mut line = serde_json::to_vec(req)?;
    line.push(b'\n');
    s.write_all(&line)?;
    let mut reply = String::new();
    BufReader::new(s).read_line(&mut reply)?;
    let v: Value = serde_json::from_str(&reply)
        .with_context(|| format!("bad reply from the daemon: {reply}"))?;
    let head: Reply<Empty> = serde_json::from_value(v.clone())
        .with_context(|| format!("bad reply from the daemon: {v}"))?;
    if !head.success {
        bail!("{}", head.msg);
    }
    Ok(v)
}

/// The daemon's event stream, read on a thread of its own (None: the stream ended).
fn subscribe(socket: &Path) -> anyhow::Result<Receiver<Option<Event>>> {
    let mut s = UnixStream::connect(socket)
        .with_context(|| format!("connecting to the daemon at {}", socket.display()))?;
    let mut line = serde_json::to_vec(&Request::Subscribe)?;
    line.push(b'\n');
    s.write_all(&line)?;
    let mut r = BufReader::new(s);
    let mut first = String::new();
    r.read_line(&mut first)?;
    let head: Reply<Empty> = serde_json::from_str(&first)
        .with_context(|| format!("bad reply from the daemon: {first}"))?;
    if !head.success {
        bail!("subscribing to the daemon's events: {}", head.msg);
    }
    let (tx, rx) = channel();
    std::thread::spawn(move || {
        for l in r.lines() {
            let Ok(l) = l else { break };
            // Events this client does not know are skipped.
            if let Ok(e) = serde_json::from_str::<Event>(&l)
                && tx.send(Some(e)).is_err()
            {
                return;
            }
        }
        let _ = tx.send(None);
    });
    Ok(rx)
}

/// The run's history entry, once it has ended.
fn ended_entry(socket: &Path, uid: &str) -> anyhow::Result<Option<HistoryEntry>> {
    let reply = call(socket, &Request::HistoryGet)?;
    let h: Reply<History> = serde_json::from_value(reply)?;
    Ok(h.body.items.into_iter().rev().find(|e| e.uid == uid))
}

/// SIGINT and SIGTERM to this command: the signal's number, once one came (0: none). The
/// handlers stay for the command's life, so a second Ctrl-C does not kill it while the daemon
/// stops the run.
fn watch_signals() -> anyhow::Result<Arc<AtomicI32>> {
    use tokio::signal::unix::{SignalKind, signal};
    let got = Arc::new(AtomicI32::new(0));
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let (mut int, mut term) = rt.block_on(async {
        Ok::<_, std::io::Error>((
            signal(SignalKind::interrupt())?,
            signal(SignalKind::terminate())?,
        ))
    })?;
    let flag = got.clone();
    std::thread::spawn(move || {
        rt.block_on(async move {
            loop {
                let n = tokio::select! {
                    _ = int.recv() => rustix::process::Signal::INT.as_raw(),
                    _ = term.recv() => rustix::process::Signal::TERM.as_raw(),
                };
                flag.store(n, Ordering::SeqCst);
            }
        })
    });
    Ok(got)
}

/// Runs `protocol` on the instruments of `config` through a daemon on a fresh data dir under
/// `parent`; `on_event` sees the run's events (trials) as they come. Returns when the run has
/// ended and the daemon has stopped.
pub fn run_on_instruments(
    config: &Path,
    protocol: &Path,
    seed: u64,
    parent: &Path,
    mut on_event: impl FnMut(&Event),
) -> anyhow::Result<LabRun> {
    let text = std::fs::read_to_string(config)
        .with_context(|| format!("cannot read {}", config.display()))?;
    let protocol_text = std::fs::read_to_string(protocol)
        .with_context(|| format!("cannot read {}", protocol.display()))?;
    let protocol_path = std::fs::canonicalize(protocol)?;
    // A daemon running on CFG's own data dir may drive the same instruments: refused. Its lock
    // is held until the run is over, so none starts there meanwhile.
    let own = Config::from_file(config)?.data_dir;
    let _held = if own.exists() {
        Some(lock_data_dir(&own).map_err(|e| {
            anyhow::anyhow!(
                "{e}: it may drive these instruments; submit the file to it (`shaker submit FILE \
                 --start`) or stop it first"
            )
        })?)
    } else {
        None
    };
    let data_dir = fresh_data_dir(parent)?;
    let mut socket = data_dir.join("shaker.sock");
    if socket.as_os_str().len() > MAX_SOCKET_PATH {
        socket = std::env::temp_dir().join(format!("shaker-lab-{}.sock", std::process::id()));
    }
    let cfg_path = data_dir.join("shaker.toml");
    std::fs::write(&cfg_path, private_config(&text, &data_dir, &socket)?)
        .with_context(|| format!("writing {}", cfg_path.display()))?;
    // The derived config must read as CFG does.
    Config::from_file(&cfg_path)?;
    let signals = watch_signals()?;
    let log = data_dir.join("daemon.log");
    let child = Command::new(std::env::current_exe()?)
        .arg("daemon")
        .arg("--config")
        .arg(&cfg_path)
        .arg("--exit-with-parent")
        .arg(std::process::id().to_string())
        .env(
            "RUST_LOG",
            std::env::var("RUST_LOG").unwrap_or_else(|_| "warn".into()),
        )
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).with_context(|| format!("creating {}", log.display()))?)
        .spawn()
        .context("starting `shaker daemon`")?;
    let mut daemon = ChildDaemon { child, log };
    eprintln!(
        "shaker: the daemon runs {} on the instruments (data dir {})",
        protocol.display(),
        data_dir.display()
    );
    // Up: its socket answers (the drive was switched off before it listened).
    let up = Instant::now();
    loop {
        if daemon.exited() {
            bail!(
                "the daemon did not start on {}:\n{}",
                config.display(),
                daemon.log_tail()
            );
        }
        if signals.load(Ordering::SeqCst) != 0 {
            bail!("interrupted before the run started (nothing was driven)");
        }
        if call(&socket, &Request::Status).is_ok() {
            break;
        }
        if up.elapsed() > START_WAIT {
            bail!(
                "the daemon did not answer within {START_WAIT:?}:\n{}",
                daemon.log_tail()
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let events = subscribe(&socket)?;
    let item = NewItem {
        name: None,
        protocol_text,
        protocol_path: Some(protocol_path.display().to_string()),
        seed: Some(seed),
        resume: None,
    };
    let reply = call(&socket, &Request::QueueItemAdd { item })?;
    let queued: Reply<Queued> = serde_json::from_value(reply)?;
    let uid = queued.body.item.uid;
    call(&socket, &Request::QueueStart)?;
    let mut forwarded = false;
    let mut stream_open = true;
    let mut checked = Instant::now();
    let mut started_recording = None;
    let ended = loop {
        let sig = signals.load(Ordering::SeqCst);
        if sig != 0 && !forwarded {
            // The daemon stops the run (drive to 0), closes the recording, and exits.
            tracing::warn!("signal {sig}: stopping the run on the instruments");
            daemon.signal(rustix::process::Signal::TERM);
            forwarded = true;
        }
        if !stream_open || daemon.exited() {
            break None;
        }
        match events.recv_timeout(Duration::from_millis(200)) {
            Ok(Some(e)) => {
                on_event(&e);
                match e {
                    Event::RunStarted {
                        uid: u, recording, ..
                    } if u == uid => started_recording = Some(recording),
                    // The history entry, if the daemon still answers (it may be stopping);
                    // else the event itself.
                    Event::RunEnded {
                        uid: u,
                        outcome,
                        reason,
                        trials,
                        results,
                        ..
                    } if u == uid => match ended_entry(&socket, &uid) {
                        Ok(Some(entry)) => break Some(LabRun::from_entry(entry, data_dir.clone())),
                        _ => {
                            break Some(LabRun {
                                outcome,
                                reason,
                                trials,
                                results,
                                recording: started_recording.take(),
                                data_dir: data_dir.clone(),
                            });
                        }
                    },
                    // Missed events may have held the run's end: ask the history.
                    Event::Lagged { .. } => {
                        if let Ok(Some(entry)) = ended_entry(&socket, &uid) {
                            break Some(LabRun::from_entry(entry, data_dir.clone()));
                        }
                    }
                    _ => {}
                }
            }
            Ok(None) | Err(RecvTimeoutError::Disconnected) => stream_open = false,
            Err(RecvTimeoutError::Timeout) => {}
        }
        if checked.elapsed() > Duration::from_secs(5) {
            checked = Instant::now();
            if let Ok(Some(entry)) = ended_entry(&socket, &uid) {
                break Some(LabRun::from_entry(entry, data_dir.clone()));
            }
        }
    };
    daemon.stop();
    let _ = std::fs::remove_file(&socket);
    match ended {
        Some(run) => Ok(run),
        None if forwarded => bail!(
            "interrupted: the daemon stopped the run with the drive at 0 and closed its recording \
             in {}",
            data_dir.join("runs").display()
        ),
        None => bail!(
            "the daemon ended before the run did (recording in {}):\n{}",
            data_dir.join("runs").display(),
            daemon.log_tail()
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_private_config_has_its_own_data_dir_and_socket_and_no_listeners() {
        let text = "data_dir = \"/var/lib/shaker\"\n[socket]\npath = \"/run/shaker.sock\"\n\
                    tcp = \"127.0.0.1:7878\"\n[live_view]\nlisten = \"127.0.0.1:8765\"\n\
                    [backend]\nkind = \"serial\"\n[backend.sr830.link]\npath = \"/dev/ttyS0\"\n\
                    [backend.fgen.link]\nkind = \"tcp\"\naddress = \"192.168.1.20:5025\"\n";
        let out =
            private_config(text, Path::new("/d/lab-1"), Path::new("/d/lab-1/s.sock")).unwrap();
        let cfg = Config::from_toml_str(&out, Path::new("x.toml")).unwrap();
        assert_eq!(cfg.data_dir, Path::new("/d/lab-1"));
        assert_eq!(cfg.socket_path(), Path::new("/d/lab-1/s.sock"));
        assert!(
            cfg.socket.tcp.is_none() && cfg.live_view.listen.is_none(),
            "{out}"
        );
        assert!(matches!(cfg.backend, BackendConfig::Serial(_)));
    }

    #[test]
    fn serial_runs_need_a_serial_config() {
        let e = serial_config(None).unwrap_err().to_string();
        assert!(e.contains("--config"), "{e}");
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("sim.toml");
        std::fs::write(&p, "[backend]\nkind = \"sim\"\n").unwrap();
        let e = serial_config(Some(&p)).unwrap_err().to_string();
        assert!(
            e.contains("kind = \"serial\"") && e.contains("sim.toml"),
            "{e}"
        );
        let a = fresh_data_dir(dir.path()).unwrap();
        let b = fresh_data_dir(dir.path()).unwrap();
        assert!(a.ends_with("lab-1") && b.ends_with("lab-2"), "{a:?} {b:?}");
    }
}
