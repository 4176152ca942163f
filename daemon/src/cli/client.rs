//! `shaker submit|status|queue|pause|resume|abort|estop|history|watch`: the daemon's client,
//! over the unix socket or (`--tcp`) the loopback TCP listener with a token (`--token-file`,
//! `$SHAKER_TOKEN`).
//!
//! Each command sends one request over the daemon's socket and prints the reply (a short text for
//! people, or the JSON with `--json`). `status` shows the run's trial, its frequency, threshold and
//! Γ, trials done of the expected total with the ETA, the last trials as a table and the run's
//! safety actions as they happened; `watch` subscribes and prints live Γ, drive, step, the same
//! progress and each trial outcome as a row of that table until the run ends (or Ctrl-C).
//! `submit --resume RUN` queues an aborted scan of the history again from its trial journal.

use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, bail};
use serde::de::DeserializeOwned;
use serde_json::Value;

use crate::service::api_types::{
    Audit, Empty, History, NewItem, Queue, Queued, Reply, Request, Status,
};
use crate::service::types::{Event, RunOutcome, SafetyNote, TrialRow};

/// Where the daemon listens, and the credential for TCP.
#[derive(Debug, Clone, clap::Args)]
pub struct Conn {
    /// The daemon's control socket (default: $SHAKER_SOCKET, else shaker-data/shaker.sock).
    #[arg(long, value_name = "PATH", global = true)]
    pub socket: Option<PathBuf>,
    /// Connect to the daemon's loopback TCP listener instead (`[socket] tcp`), e.g.
    /// 127.0.0.1:7878. Every request then carries a token (--token-file or $SHAKER_TOKEN).
    #[arg(long, value_name = "ADDR", global = true, conflicts_with = "socket")]
    pub tcp: Option<String>,
    /// A file holding the daemon's token (`shaker token show > FILE`; keep it 0600). Without
    /// it, $SHAKER_TOKEN is the token, if set.
    #[arg(long, value_name = "FILE", global = true)]
    pub token_file: Option<PathBuf>,
    /// Print the daemon's JSON reply instead of a summary.
    #[arg(long, global = true)]
    pub json: bool,
}

/// Commands that talk to a running daemon over its control socket.
#[derive(Debug, clap::Subcommand)]
pub enum ClientCommand {
    /// Queue a protocol file (a scan such as examples/hysteresis.toml).
    Submit(SubmitArgs),
    /// Show the daemon state: run, step, Γ target and measured, drive.
    Status(ConnOnly),
    /// Show or edit the queue; start or stop it.
    Queue(QueueArgs),
    /// Pause the run at the next safe point between trials.
    Pause(ConnOnly),
    /// Resume a paused run.
    Resume(ConnOnly),
    /// Abort the run: ramp the drive down and record why.
    Abort(AbortArgs),
    /// Emergency stop: drive to 0 now, abort the run, stop the queue.
    Estop(EstopArgs),
    /// Finished runs; with --audit, who asked the daemon for what.
    History(HistoryArgs),
    /// Follow the daemon live: Γ, drive, step, trial outcomes, progress.
    Watch(WatchArgs),
}

#[derive(Debug, clap::Args)]
pub struct ConnOnly {
    #[command(flatten)]
    pub conn: Conn,
}

#[derive(Debug, clap::Args)]
pub struct SubmitArgs {
    /// The protocol file.
    #[arg(required_unless_present = "resume")]
    pub file: Option<PathBuf>,
    /// Queue an aborted or failed scan of the history again instead (RUN: its uid in `shaker
    /// history`): same protocol and seed, from its trial journal, so its finished trials are
    /// not redone.
    #[arg(long, value_name = "RUN", conflicts_with_all = ["file", "name", "seed"])]
    pub resume: Option<String>,
    /// Name shown in the queue (default: the file name).
    #[arg(long)]
    pub name: Option<String>,
    /// Seed for the run (default 1).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Also start the queue.
    #[arg(long)]
    pub start: bool,
    #[command(flatten)]
    pub conn: Conn,
}

#[derive(Debug, clap::Args)]
pub struct QueueArgs {
    #[command(subcommand)]
    pub action: Option<QueueAction>,
    #[command(flatten)]
    pub conn: Conn,
}

#[derive(Debug, clap::Subcommand)]
pub enum QueueAction {
    /// List the queue (the default).
    List,
    /// Remove an item.
    Remove { uid: String },
    /// Move an item to a position (0 = head).
    Move {
        uid: String,
        #[arg(long)]
        to: usize,
    },
    /// Start running the queue.
    Start,
    /// Stop after the running item.
    Stop,
}

#[derive(Debug, clap::Args)]
pub struct EstopArgs {
    /// Send SIGUSR1 to the daemon instead of a request: needs no connection, so a flooded or
    /// full socket cannot delay it (the daemon's pid is read from `daemon.lock` beside the
    /// socket, which the live daemon holds locked).
    #[arg(long)]
    pub signal: bool,
    /// With --signal: the daemon's pid (when its socket is not in its data dir).
    #[arg(long, requires = "signal")]
    pub pid: Option<i32>,
    #[command(flatten)]
    pub conn: Conn,
}

#[derive(Debug, clap::Args)]
pub struct HistoryArgs {
    /// The audit trail instead: every state-changing request, accepted or refused, and every
    /// refusal (who, from where, what, when).
    #[arg(long)]
    pub audit: bool,
    #[command(flatten)]
    pub conn: Conn,
}

#[derive(Debug, clap::Args)]
pub struct AbortArgs {
    /// Why (recorded with the run).
    #[arg(long)]
    pub reason: Option<String>,
    #[command(flatten)]
    pub conn: Conn,
}

#[derive(Debug, clap::Args)]
pub struct WatchArgs {
    /// Stop after this many events.
    #[arg(long)]
    pub count: Option<u64>,
    /// Stop when the current (or next) run ends.
    #[arg(long)]
    pub until_run_end: bool,
    /// Stop after this many seconds.
    #[arg(long)]
    pub timeout_s: Option<f64>,
    #[command(flatten)]
    pub conn: Conn,
}

/// The stream to the daemon: its unix socket or its loopback TCP port.
enum Stream {
    Unix(UnixStream),
    Tcp(std::net::TcpStream),
}

impl Stream {
    fn try_clone(&self) -> std::io::Result<Self> {
        Ok(match self {
            Stream::Unix(s) => Stream::Unix(s.try_clone()?),
            Stream::Tcp(s) => Stream::Tcp(s.try_clone()?),
        })
    }
    fn set_read_timeout(&self, d: Option<Duration>) -> std::io::Result<()> {
        match self {
            Stream::Unix(s) => s.set_read_timeout(d),
            Stream::Tcp(s) => s.set_read_timeout(d),
        }
    }
}

impl std::io::Read for Stream {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        match self {
            Stream::Unix(s) => s.read(buf),
            Stream::Tcp(s) => s.read(buf),
        }
    }
}

impl Write for Stream {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        match self {
            Stream::Unix(s) => s.write(buf),
            Stream::Tcp(s) => s.write(buf),
        }
    }
    fn flush(&mut self) -> std::io::Result<()> {
        match self {
            Stream::Unix(s) => s.flush(),
            Stream::Tcp(s) => s.flush(),
        }
    }
}

/// The token to send: the file's first line (--token-file), else $SHAKER_TOKEN.
fn token_of(conn: &Conn) -> anyhow::Result<Option<String>> {
    if let Some(path) = &conn.token_file {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read the token file {}", path.display()))?;
        let token = text.lines().next().unwrap_or("").trim().to_string();
        if token.is_empty() {
            bail!("the token file {} is empty", path.display());
        }
        return Ok(Some(token));
    }
    Ok(std::env::var("SHAKER_TOKEN")
        .ok()
        .map(|t| t.trim().to_string())
        .filter(|t| !t.is_empty()))
}

/// A connection to the daemon.
pub struct Client {
    reader: BufReader<Stream>,
    writer: Stream,
    token: Option<String>,
}

impl Client {
    pub fn connect(conn: &Conn) -> anyhow::Result<Self> {
        let token = token_of(conn)?;
        let s = match &conn.tcp {
            Some(addr) => Stream::Tcp(std::net::TcpStream::connect(addr).with_context(|| {
                format!("cannot reach the daemon at tcp {addr} (is `[socket] tcp` set?)")
            })?),
            None => {
                let path = conn
                    .socket
                    .clone()
                    .unwrap_or_else(crate::service::sockets::default_socket_path);
                Stream::Unix(UnixStream::connect(&path).with_context(|| {
                    format!(
                        "cannot reach the daemon at {} (is `shaker daemon` running?)",
                        path.display()
                    )
                })?)
            }
        };
        Ok(Self {
            reader: BufReader::new(s.try_clone()?),
            writer: s,
            token,
        })
    }

    /// Sends one request and returns the reply as the daemon sent it.
    pub fn call(&mut self, req: &Request) -> anyhow::Result<Value> {
        let mut v = serde_json::to_value(req)?;
        if let (Some(t), Value::Object(o)) = (&self.token, &mut v) {
            o.insert("token".into(), Value::String(t.clone()));
        }
        let mut line = serde_json::to_vec(&v)?;
        line.push(b'\n');
        // A daemon that refuses us replies and closes at once: read its reply even if the
        // request could not be written.
        let written = self.writer.write_all(&line);
        match (self.next_line(), written) {
            (Ok(Some(v)), _) => Ok(v),
            (_, Err(e)) => Err(e.into()),
            (Ok(None), Ok(())) => bail!("the daemon closed the connection without replying"),
            (Err(e), Ok(())) => Err(e),
        }
    }

    /// Reads the next JSON line (None at end of stream).
    pub fn next_line(&mut self) -> anyhow::Result<Option<Value>> {
        let mut line = String::new();
        if self.reader.read_line(&mut line)? == 0 {
            return Ok(None);
        }
        Ok(Some(serde_json::from_str(&line).with_context(|| {
            format!("bad reply from the daemon: {line}")
        })?))
    }

    pub fn set_read_timeout(&self, d: Option<Duration>) -> anyhow::Result<()> {
        self.reader.get_ref().set_read_timeout(d)?;
        Ok(())
    }
}

/// The reply's body, or the daemon's refusal as the error.
fn body<T: DeserializeOwned>(reply: &Value) -> anyhow::Result<T> {
    let head: Reply<Empty> = serde_json::from_value(reply.clone())
        .with_context(|| format!("bad reply from the daemon: {reply}"))?;
    if !head.success {
        bail!("{}", head.msg);
    }
    let r: Reply<T> = serde_json::from_value(reply.clone())
        .with_context(|| format!("bad reply from the daemon: {reply}"))?;
    Ok(r.body)
}

/// Sends a request whose reply is only a message; prints it (or the JSON).
fn simple(conn: &Conn, req: &Request) -> anyhow::Result<()> {
    let reply = Client::connect(conn)?.call(req)?;
    if conn.json {
        crate::cli::output::print_json(&reply)?;
    } else if let Ok(r) = serde_json::from_value::<Reply<Empty>>(reply.clone()) {
        println!("{}", r.msg);
    }
    body::<Empty>(&reply).map(|_| ())
}

pub fn run(cmd: ClientCommand) -> anyhow::Result<()> {
    match cmd {
        ClientCommand::Submit(a) => {
            let item = match (&a.resume, &a.file) {
                (Some(run), _) => NewItem {
                    name: None,
                    protocol_text: String::new(),
                    protocol_path: None,
                    seed: None,
                    resume: Some(run.clone()),
                },
                (None, Some(file)) => {
                    let text = std::fs::read_to_string(file)
                        .with_context(|| format!("cannot read {}", file.display()))?;
                    let path = std::fs::canonicalize(file).unwrap_or(file.clone());
                    NewItem {
                        name: a.name,
                        protocol_text: text,
                        protocol_path: Some(path.to_string_lossy().into_owned()),
                        seed: Some(a.seed.unwrap_or(1)),
                        resume: None,
                    }
                }
                (None, None) => bail!("give a protocol file, or --resume RUN"),
            };
            let mut c = Client::connect(&a.conn)?;
            let reply = c.call(&Request::QueueItemAdd { item })?;
            let queued: Queued = body(&reply)?;
            if a.start {
                body::<Empty>(&c.call(&Request::QueueStart)?)?;
            }
            if a.conn.json {
                crate::cli::output::print_json(&reply)?;
            } else if a.resume.is_some() {
                let msg = reply["msg"].as_str().unwrap_or("queued");
                println!("{msg}");
            } else {
                println!("queued {}", queued.item.uid);
            }
            Ok(())
        }
        ClientCommand::Status(a) => {
            let reply = Client::connect(&a.conn)?.call(&Request::Status)?;
            let status: Status = body(&reply)?;
            if a.conn.json {
                return crate::cli::output::print_json(&reply);
            }
            print_status(&status);
            Ok(())
        }
        ClientCommand::Queue(a) => {
            let req = match a.action.unwrap_or(QueueAction::List) {
                QueueAction::List => Request::QueueGet,
                QueueAction::Remove { uid } => Request::QueueItemRemove { uid },
                QueueAction::Move { uid, to } => Request::QueueItemMove { uid, pos: to },
                QueueAction::Start => Request::QueueStart,
                QueueAction::Stop => Request::QueueStop,
            };
            if req != Request::QueueGet {
                return simple(&a.conn, &req);
            }
            let reply = Client::connect(&a.conn)?.call(&req)?;
            let queue: Queue = body(&reply)?;
            if a.conn.json {
                return crate::cli::output::print_json(&reply);
            }
            let running = queue.running_item_uid.as_deref().unwrap_or("");
            for (i, it) in queue.items.iter().enumerate() {
                println!(
                    "{i:>3} {} {:<24} trials done {:>3}{}{}",
                    it.uid,
                    it.name,
                    it.finished_trials.len(),
                    if it.uid == running { "  [running]" } else { "" },
                    if it.interrupted.is_none() {
                        ""
                    } else {
                        "  [interrupted; resumes]"
                    }
                );
            }
            Ok(())
        }
        ClientCommand::Pause(a) => simple(&a.conn, &Request::RePause),
        ClientCommand::Resume(a) => simple(&a.conn, &Request::ReResume),
        ClientCommand::Abort(a) => simple(&a.conn, &Request::ReAbort { reason: a.reason }),
        ClientCommand::Estop(a) if a.signal => estop_signal(&a.conn, a.pid),
        ClientCommand::Estop(a) => simple(&a.conn, &Request::Estop)
            .context("e-stop over the socket failed; `shaker estop --signal` needs no socket"),
        ClientCommand::History(a) if a.audit => print_audit(&a.conn),
        ClientCommand::History(a) => {
            let reply = Client::connect(&a.conn)?.call(&Request::HistoryGet)?;
            let history: History = body(&reply)?;
            if a.conn.json {
                return crate::cli::output::print_json(&reply);
            }
            for h in &history.items {
                println!(
                    "{} {:<24} attempt {} {:<11} trials {:>3} {}",
                    h.uid,
                    h.name,
                    h.attempt,
                    outcome_name(h.outcome),
                    h.trials,
                    h.reason.as_deref().unwrap_or("")
                );
                for n in &h.safety {
                    println!("    {}", safety_line(n));
                }
                if let Some(j) = &h.journal
                    && !matches!(h.outcome, RunOutcome::Completed)
                {
                    println!("    trial journal {j} (shaker submit --resume {})", h.uid);
                }
            }
            Ok(())
        }
        ClientCommand::Watch(a) => watch(a),
    }
}

/// `shaker history --audit`: one line per entry, oldest first.
fn print_audit(conn: &Conn) -> anyhow::Result<()> {
    let reply = Client::connect(conn)?.call(&Request::AuditGet)?;
    let audit: Audit = body(&reply)?;
    if conn.json {
        return crate::cli::output::print_json(&reply);
    }
    for e in &audit.items {
        println!(
            "{:.3} {:<8} {:<24} via {:<6}{} {:<18} {}{}{}",
            e.when_unix_s,
            if e.accepted { "accepted" } else { "REFUSED" },
            e.who,
            e.via.name(),
            e.address
                .as_deref()
                .map(|a| format!(" {a}"))
                .unwrap_or_default(),
            e.what,
            e.detail
                .as_deref()
                .map(|d| format!("[{d}] "))
                .unwrap_or_default(),
            e.msg,
            e.run
                .as_deref()
                .map(|r| format!(" (run {r})"))
                .unwrap_or_default(),
        );
    }
    Ok(())
}

/// `shaker estop --signal`: SIGUSR1 to the daemon.
fn estop_signal(conn: &Conn, pid: Option<i32>) -> anyhow::Result<()> {
    use std::io::Read;
    let pid = match pid {
        Some(p) => p,
        None => {
            let sock = conn
                .socket
                .clone()
                .unwrap_or_else(crate::service::sockets::default_socket_path);
            let lock = sock
                .parent()
                .unwrap_or(std::path::Path::new("."))
                .join("daemon.lock");
            let mut f = std::fs::File::open(&lock).with_context(|| {
                format!(
                    "cannot read {} (is the daemon running? else give --pid)",
                    lock.display()
                )
            })?;
            // The live daemon holds the lock; a stale file must not make us signal a stranger.
            match f.try_lock_shared() {
                Ok(()) => bail!(
                    "no daemon holds {}: it is not running (nothing to stop)",
                    lock.display()
                ),
                Err(std::fs::TryLockError::WouldBlock) => {}
                Err(std::fs::TryLockError::Error(e)) => {
                    return Err(e).with_context(|| format!("checking {}", lock.display()));
                }
            }
            let mut s = String::new();
            f.read_to_string(&mut s)?;
            s.trim()
                .parse()
                .with_context(|| format!("{}: no pid in it", lock.display()))?
        }
    };
    let p = rustix::process::Pid::from_raw(pid).context("the pid must be > 0")?;
    rustix::process::kill_process(p, rustix::process::Signal::USR1)
        .with_context(|| format!("sending SIGUSR1 to pid {pid}"))?;
    println!("e-stop: SIGUSR1 sent to the daemon (pid {pid}); drive to 0 at its next update");
    Ok(())
}

fn outcome_name(o: RunOutcome) -> &'static str {
    match o {
        RunOutcome::Completed => "completed",
        RunOutcome::Aborted => "aborted",
        RunOutcome::Failed => "failed",
        RunOutcome::Interrupted => "interrupted",
    }
}

/// A duration for people: `4.2 s`, `42 s`, `3 min 05 s`, `2 h 07 min`.
fn duration(s: f64) -> String {
    if !s.is_finite() || s < 0.0 {
        return "-".into();
    }
    if s < 10.0 {
        return format!("{s:.1} s");
    }
    let t = s.round() as u64;
    match t {
        0..60 => format!("{t} s"),
        60..3600 => format!("{} min {:02} s", t / 60, t % 60),
        _ => format!("{} h {:02} min", t / 3600, (t % 3600) / 60),
    }
}

/// Wall time of day (UTC) of a Unix time, `HH:MM:SS`.
fn clock(unix_s: f64) -> String {
    let t = unix_s.max(0.0) as u64 % 86_400;
    format!("{:02}:{:02}:{:02} UTC", t / 3600, (t % 3600) / 60, t % 60)
}

/// One safety action: when, what, why.
fn safety_line(n: &SafetyNote) -> String {
    format!("{} {}: {}", clock(n.when_unix_s), n.kind, n.reason)
}

/// The header of the trial table.
const TRIAL_HEADER: &str =
    "  trial   f (Hz)  threshold   Γ (g)   outcome            decided by   time";

/// One row of the trial table.
fn trial_line(r: &TrialRow) -> String {
    let opt = |v: Option<f64>, p: usize| v.map_or("-".to_string(), |x| format!("{x:.p$}"));
    let decided = match (&r.decided_by, r.truth_disagrees) {
        (Some(d), true) => format!("{d} (truth disagrees)"),
        (Some(d), false) => d.clone(),
        (None, _) => "-".into(),
    };
    format!(
        "  {:>5}   {:>6}  {:<9}  {:>6}   {:<17}  {:<11}  {}",
        r.trial,
        opt(r.freq_hz, 1),
        r.threshold.as_deref().unwrap_or("-"),
        opt(r.gamma_g, 4),
        r.outcome,
        decided,
        r.duration_s.map_or("-".into(), duration)
    )
}

/// Trials done of the expected total, the mean trial time and the ETA.
fn progress_line(
    done: usize,
    total: Option<usize>,
    mean_s: Option<f64>,
    eta_s: Option<f64>,
) -> String {
    let mut t = bar(done, total);
    if let Some(m) = mean_s {
        t.push_str(&format!("  {} per trial", duration(m)));
    }
    if let Some(e) = eta_s {
        t.push_str(&format!("  ETA {}", duration(e)));
    }
    t
}

/// What runs now: frequency, threshold and Γ of the trial.
fn now_line(
    trial: Option<usize>,
    freq_hz: Option<f64>,
    threshold: Option<&str>,
    gamma_g: Option<f64>,
) -> Option<String> {
    let f = freq_hz?;
    let mut t = format!(
        "trial {} at {f} Hz: {}",
        trial.map_or("-".to_string(), |t| t.to_string()),
        threshold.unwrap_or("-")
    );
    if let Some(g) = gamma_g {
        t.push_str(&format!(" at Γ = {g:.4} g"));
    }
    Some(t)
}

fn print_status(s: &Status) {
    let f = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.4}"));
    println!(
        "state {}  queue {} item(s) ({})",
        s.manager_state.name(),
        s.items_in_queue,
        if s.queue_started {
            "started"
        } else {
            "stopped"
        }
    );
    if let Some(r) = &s.run {
        println!(
            "run {} ({}) attempt {}  step {}  trial {}  done {}",
            r.uid,
            r.name,
            r.attempt,
            r.step.as_deref().unwrap_or("-"),
            r.trial.map_or("-".to_string(), |t| t.to_string()),
            r.trials_done
        );
        if let Some(now) = now_line(r.trial, r.freq_hz, r.threshold.as_deref(), r.gamma_g) {
            println!("now {now}");
        }
        println!(
            "progress {}",
            progress_line(r.trials_done, r.trials_total, r.mean_trial_s, r.eta_s)
        );
        if !r.recent_trials.is_empty() {
            println!("{TRIAL_HEADER}");
            for t in &r.recent_trials {
                println!("{}", trial_line(t));
            }
        }
    }
    println!(
        "Γ target {} g  measured {} g  drive {} V  output {}",
        f(s.gamma_target_g),
        f(s.gamma_measured_g),
        f(Some(s.drive_volts)),
        if s.output_on { "on" } else { "off" }
    );
    if !s.safety_events.is_empty() {
        println!(
            "safety ({} run):",
            if s.run.is_some() { "this" } else { "last" }
        );
        for n in &s.safety_events {
            println!("  {}", safety_line(n));
        }
    } else if let Some(safety) = &s.last_safety {
        println!(
            "last safety action: {}",
            safety["reason"].as_str().unwrap_or("?")
        );
    }
}

fn bar(done: usize, total: Option<usize>) -> String {
    match total {
        Some(t) if t > 0 => {
            let w = 20;
            let k = (done.min(t) * w) / t;
            format!("[{}{}] {done}/{t}", "#".repeat(k), ".".repeat(w - k))
        }
        _ => format!("[{done} done]"),
    }
}

/// A trial record without a table row (jobs other than scans): its scalar fields, `key=value`.
fn record_fields(record: &Value) -> String {
    match record.as_object() {
        Some(o) => o
            .iter()
            .filter(|(_, v)| !v.is_array() && !v.is_object())
            .map(|(k, v)| match v.as_f64() {
                Some(x) if v.is_f64() => format!("{k}={x:.4}"),
                _ => format!("{k}={v}"),
            })
            .collect::<Vec<_>>()
            .join(" "),
        None => record.to_string(),
    }
}

/// What `watch` has shown so far (the table's header once, each running trial once).
#[derive(Default)]
struct Shown {
    last_control: Option<std::time::Instant>,
    header: bool,
    now: Option<String>,
}

/// One event for people (None: not shown); live Γ at most 10 times a second, since a terminal
/// cannot show more.
fn describe(ev: &Event, shown: &mut Shown) -> Option<String> {
    let trial = |t: &Option<usize>| t.map_or("-".to_string(), |t| t.to_string());
    match ev {
        Event::Control { update, .. } => {
            if shown
                .last_control
                .is_some_and(|t| t.elapsed() < Duration::from_millis(100))
            {
                return None;
            }
            shown.last_control = Some(std::time::Instant::now());
            Some(format!(
                "t {:>9.2} s  Γ target {:.4} g  measured {:.4} g  drive {:.4} V",
                update.t_s, update.gamma_target_g, update.gamma_measured_g, update.drive_volts
            ))
        }
        Event::Step { step, trial: t, .. } => Some(format!("step {step} (trial {})", trial(t))),
        Event::TrialFinished {
            trial: t,
            total,
            row: Some(row),
            ..
        } => {
            let mut text = String::new();
            if !shown.header {
                shown.header = true;
                text.push_str(TRIAL_HEADER);
                text.push('\n');
            }
            text.push_str(&trial_line(row));
            text.push_str(&format!("   {}", bar(t + 1, *total)));
            Some(text)
        }
        Event::TrialFinished {
            trial: t,
            record,
            total,
            row: None,
            ..
        } => Some(format!(
            "trial {t} done: {}  {}",
            record_fields(record),
            bar(t + 1, *total)
        )),
        Event::Progress { progress: p, .. } => {
            let mut text = Vec::new();
            if !p.resumed_rows.is_empty() {
                text.push(format!(
                    "{} trials of earlier attempts:",
                    p.resumed_rows.len()
                ));
                text.push(TRIAL_HEADER.to_string());
                text.extend(p.resumed_rows.iter().map(trial_line));
                shown.header = false;
            }
            if let Some(now) = now_line(p.trial, p.freq_hz, p.threshold.as_deref(), p.gamma_g)
                && shown.now.as_deref() != Some(now.as_str())
            {
                shown.now = Some(now.clone());
                text.push(format!(
                    "now {now}  {}",
                    progress_line(p.trials_done, p.trials_total, p.mean_trial_s, p.eta_s)
                ));
            }
            (!text.is_empty()).then(|| text.join("\n"))
        }
        Event::RunStarted {
            uid,
            attempt,
            recording,
            resumed_trials,
        } => Some(format!(
            "run {uid} attempt {attempt} started ({resumed_trials} trials already done) → \
             {recording}"
        )),
        Event::RunEnded {
            uid,
            outcome,
            trials,
            reason,
            ..
        } => Some(format!(
            "run {uid} {} after {trials} trials{}",
            outcome_name(*outcome),
            reason
                .as_deref()
                .map(|r| format!(": {r}"))
                .unwrap_or_default()
        )),
        Event::Safety { kind, reason, .. } => Some(format!(
            "SAFETY {} {kind}: {reason}",
            clock(crate::service::types::unix_now_s())
        )),
        Event::Paused { after_trials, .. } => Some(format!("paused after {after_trials} trials")),
        Event::Resumed { .. } => Some("resumed".into()),
        Event::Lagged { missed } => Some(format!("(fell behind: {missed} events missed)")),
        Event::TrialStarted { .. } | Event::QueueChanged { .. } => None,
    }
}

fn watch(a: WatchArgs) -> anyhow::Result<()> {
    let mut c = Client::connect(&a.conn)?;
    body::<Empty>(&c.call(&Request::Subscribe)?)?;
    let deadline = a
        .timeout_s
        .map(|s| std::time::Instant::now() + Duration::from_secs_f64(s));
    if deadline.is_some() {
        c.set_read_timeout(Some(Duration::from_millis(200)))?;
    }
    let mut n = 0u64;
    let mut shown = Shown::default();
    loop {
        if deadline.is_some_and(|d| std::time::Instant::now() > d) {
            return Ok(());
        }
        let line = match c.next_line() {
            Ok(Some(v)) => v,
            Ok(None) => return Ok(()),
            Err(e) => {
                let timed_out = e.downcast_ref::<std::io::Error>().is_some_and(|io| {
                    matches!(
                        io.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    )
                });
                if timed_out {
                    continue;
                }
                return Err(e);
            }
        };
        n += 1;
        // An event this client does not know (a newer daemon) is shown raw in JSON mode only.
        let ev: Option<Event> = serde_json::from_value(line.clone()).ok();
        if a.conn.json {
            println!("{line}");
        } else if let Some(text) = ev.as_ref().and_then(|e| describe(e, &mut shown)) {
            println!("{text}");
        }
        let _ = std::io::stdout().flush();
        if a.until_run_end && matches!(ev, Some(Event::RunEnded { .. })) {
            return Ok(());
        }
        if a.count.is_some_and(|c| n >= c) {
            return Ok(());
        }
    }
}
