//! The client's command line: the commands, their flags, and where the daemon listens (`Conn`).
//!
//! Only clap types live here; what each command does is in the parent module's `run`.

use std::path::PathBuf;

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
    /// Send SIGUSR1 to the daemon at once instead of asking over the socket first. Without
    /// it, the e-stop takes this path by itself when the socket gives no e-stop within 200 ms.
    /// It needs no connection, so a flooded or full socket cannot delay it (the daemon's pid is
    /// read from `daemon.lock` beside the socket, which the live daemon holds locked).
    #[arg(long)]
    pub signal: bool,
    /// The daemon's pid for the signal path (when its socket is not in its data dir).
    #[arg(long)]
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
