//! `shaker estop --signal`: the e-stop that needs no connection, SIGUSR1 to the daemon whose pid
//! its lock file holds.

use anyhow::{Context, bail};

use super::args::Conn;

/// `shaker estop --signal`: SIGUSR1 to the daemon.
pub(super) fn estop_signal(conn: &Conn, pid: Option<i32>) -> anyhow::Result<()> {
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
