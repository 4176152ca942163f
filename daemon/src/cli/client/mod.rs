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
//!
//! The files: `args` (the command line), `connection` (socket, token, one request and its
//! reply), `print` (status, queue, history, audit for people), `watch` (the live event stream),
//! `estop` (the request over the socket, and the signal path it falls back to by itself).

mod args;
mod connection;
mod estop;
mod print;
mod watch;

use anyhow::{Context, bail};

use crate::service::api_types::{Audit, Empty, History, NewItem, Queue, Queued, Request, Status};
pub use args::ClientCommand;
use args::{Conn, QueueAction};
use connection::{Client, body, simple};
use print::{print_audit, print_history, print_queue, print_status};

/// Runs one client command: its request(s) to the daemon, then the reply printed.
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
            print_queue(&queue);
            Ok(())
        }
        ClientCommand::Pause(a) => simple(&a.conn, &Request::RePause),
        ClientCommand::Resume(a) => simple(&a.conn, &Request::ReResume),
        ClientCommand::Abort(a) => simple(&a.conn, &Request::ReAbort { reason: a.reason }),
        ClientCommand::Estop(a) if a.signal => estop::estop_signal(&a.conn, a.pid),
        ClientCommand::Estop(a) => estop::estop(&a.conn, a.pid),
        ClientCommand::History(a) if a.audit => audit(&a.conn),
        ClientCommand::History(a) => {
            let reply = Client::connect(&a.conn)?.call(&Request::HistoryGet)?;
            let history: History = body(&reply)?;
            if a.conn.json {
                return crate::cli::output::print_json(&reply);
            }
            print_history(&history);
            Ok(())
        }
        ClientCommand::Watch(a) => watch::watch(a),
    }
}

/// `shaker history --audit`: one line per entry, oldest first.
fn audit(conn: &Conn) -> anyhow::Result<()> {
    let reply = Client::connect(conn)?.call(&Request::AuditGet)?;
    let audit: Audit = body(&reply)?;
    if conn.json {
        return crate::cli::output::print_json(&reply);
    }
    print_audit(&audit);
    Ok(())
}
