//! `shaker estop`: the e-stop request over the socket, and the signal path that needs no
//! connection (SIGUSR1 to the daemon whose pid its lock file holds).
//!
//! Plain `shaker estop` asks over the socket first. When the socket gives no e-stop within
//! [`SOCKET_DEADLINE`] (no connection, a full or flooded socket that refuses it, no reply, or a
//! refusal), it sends SIGUSR1 by itself, so a person pressing e-stop never has to read a message
//! and retype. Either way it says which path stopped the drive. `--signal` goes to the signal
//! path at once.

use std::sync::mpsc;
use std::time::Duration;

use anyhow::{Context, bail};
use serde_json::{Value, json};

use super::args::Conn;
use super::connection::Client;
use crate::service::api_types::Request;

/// How long the socket may take to answer an e-stop before the signal path is taken.
pub(super) const SOCKET_DEADLINE: Duration = Duration::from_millis(200);

/// `shaker estop` without `--signal`: the socket, else SIGUSR1 (see the module doc).
pub(super) fn estop(conn: &Conn, pid: Option<i32>) -> anyhow::Result<()> {
    let why = match estop_over_socket(conn, SOCKET_DEADLINE) {
        Ok(reply) => {
            let msg = reply["msg"].as_str().unwrap_or("e-stop requested");
            if conn.json {
                return crate::cli::output::print_json(&with_path(reply.clone(), "socket"));
            }
            println!("e-stop over the socket: {msg}");
            return Ok(());
        }
        Err(why) => why,
    };
    let pid = match send_sigusr1(conn, pid) {
        Ok(pid) => pid,
        Err(e) => bail!(
            "e-stop failed on both paths: the socket {why}, and the signal path: {e:#}; \
             switch the drive off at the instrument"
        ),
    };
    let msg = format!(
        "the socket {why}, so SIGUSR1 was sent to the daemon (pid {pid}); drive to 0 at its \
         next update"
    );
    if conn.json {
        return crate::cli::output::print_json(&json!({
            "success": true, "path": "signal", "pid": pid, "msg": msg,
        }));
    }
    println!("e-stop by signal: {msg}");
    Ok(())
}

/// `shaker estop --signal`: SIGUSR1 to the daemon.
pub(super) fn estop_signal(conn: &Conn, pid: Option<i32>) -> anyhow::Result<()> {
    let pid = send_sigusr1(conn, pid)?;
    let msg = format!("SIGUSR1 sent to the daemon (pid {pid}); drive to 0 at its next update");
    if conn.json {
        return crate::cli::output::print_json(&json!({
            "success": true, "path": "signal", "pid": pid, "msg": msg,
        }));
    }
    println!("e-stop by signal: {msg}");
    Ok(())
}

fn with_path(mut reply: Value, path: &str) -> Value {
    if let Value::Object(o) = &mut reply {
        o.insert("path".into(), Value::String(path.into()));
    }
    reply
}

/// The e-stop request over the socket, given at most `deadline` from the first connect attempt
/// to the daemon's accepting reply. `Err` says, as a clause after "the socket", why not.
///
/// The attempt runs on a thread of its own: a unix connect to a full backlog blocks, and a
/// daemon that accepted may not answer. A late attempt is left to finish or fail on its own; a
/// second e-stop (by signal) is harmless.
fn estop_over_socket(conn: &Conn, deadline: Duration) -> Result<Value, String> {
    let (tx, rx) = mpsc::channel();
    let conn = conn.clone();
    std::thread::spawn(move || {
        let reply = Client::connect(&conn).and_then(|mut c| c.call(&Request::Estop));
        let _ = tx.send(reply);
    });
    match rx.recv_timeout(deadline) {
        Ok(Ok(reply)) if reply["success"] == true => Ok(reply),
        Ok(Ok(reply)) => Err(format!(
            "refused the e-stop ({})",
            reply["msg"].as_str().unwrap_or("no message")
        )),
        Ok(Err(e)) => Err(format!("gave no connection ({e:#})")),
        Err(_) => Err(format!("gave no e-stop within {} ms", deadline.as_millis())),
    }
}

/// Sends SIGUSR1 to `pid`, or to the daemon that holds the lock beside the socket; the pid.
fn send_sigusr1(conn: &Conn, pid: Option<i32>) -> anyhow::Result<i32> {
    let pid = match pid {
        Some(p) => p,
        None => pid_from_lock(conn)?,
    };
    let p = rustix::process::Pid::from_raw(pid).context("the pid must be > 0")?;
    rustix::process::kill_process(p, rustix::process::Signal::USR1)
        .with_context(|| format!("sending SIGUSR1 to pid {pid}"))?;
    Ok(pid)
}

/// The pid in `daemon.lock` beside the socket, if a live daemon holds that lock.
fn pid_from_lock(conn: &Conn) -> anyhow::Result<i32> {
    use std::io::Read;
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
        .with_context(|| format!("{}: no pid in it", lock.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::process::ExitStatusExt;
    use std::time::Instant;

    fn conn_to(socket: &std::path::Path) -> Conn {
        Conn {
            socket: Some(socket.to_path_buf()),
            tcp: None,
            token_file: None,
            json: false,
        }
    }

    /// A socket that accepts connections into its backlog but never answers: the e-stop takes
    /// the signal path after the deadline, and the signal reaches the process it names.
    #[test]
    fn a_socket_that_never_answers_falls_back_to_the_signal_after_the_deadline() {
        let dir = std::env::temp_dir().join(format!("shaker-estop-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let sock = dir.join("mute.sock");
        let _ = std::fs::remove_file(&sock);
        let _listener = std::os::unix::net::UnixListener::bind(&sock).unwrap();
        // A stand-in for the daemon: SIGUSR1's default action ends it, which the test reads back.
        let mut target = std::process::Command::new("sleep")
            .arg("30")
            .spawn()
            .unwrap();

        let t0 = Instant::now();
        let why = estop_over_socket(&conn_to(&sock), SOCKET_DEADLINE).unwrap_err();
        let waited = t0.elapsed();
        assert_eq!(why, "gave no e-stop within 200 ms");
        assert!(waited >= SOCKET_DEADLINE, "{waited:?}");
        assert!(waited < Duration::from_secs(2), "{waited:?}");

        estop(&conn_to(&sock), Some(target.id() as i32)).unwrap();
        let status = target.wait().unwrap();
        assert_eq!(status.signal(), Some(libc_sigusr1()), "{status:?}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// No socket at all: the reason names the connection failure.
    #[test]
    fn no_socket_is_no_connection() {
        let why = estop_over_socket(
            &conn_to(std::path::Path::new("/nonexistent/x.sock")),
            SOCKET_DEADLINE,
        )
        .unwrap_err();
        assert!(
            why.starts_with("gave no connection (cannot reach the daemon at"),
            "{why}"
        );
    }

    fn libc_sigusr1() -> i32 {
        rustix::process::Signal::USR1.as_raw()
    }
}
