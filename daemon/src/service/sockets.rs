//! The daemon's sockets: the unix socket (mode from the config, never stolen from a live daemon,
//! removed when the daemon ends), optional loopback TCP, and the accept loops that hand each
//! connection to the API. Unix-socket peers of another uid are refused before any request unless
//! `[socket] groups` grants one of their groups a role.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use super::api;
use super::api_types::fail;
use super::auth::Peer;
use super::config::Config;
use super::error::{ServiceError, io};
use super::shared::Shared;

/// Binds the unix socket with the configured mode, refusing to steal one a live daemon uses.
pub fn bind_unix(
    path: &std::path::Path,
    mode: u32,
) -> Result<tokio::net::UnixListener, ServiceError> {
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

/// The daemon's socket file, removed when dropped.
pub struct SocketFile(pub std::path::PathBuf);

impl Drop for SocketFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

async fn refuse(mut stream: tokio::net::UnixStream, msg: &str) {
    use tokio::io::AsyncWriteExt;
    let mut line = fail(msg).to_string();
    line.push('\n');
    let _ = stream.write_all(line.as_bytes()).await;
    let _ = stream.shutdown().await;
}

/// What every accept loop shares: at most `[socket] max_connections` connections are served at
/// once, unix and TCP together; more are refused at once with a message.
#[derive(Clone)]
pub struct Admission {
    conns: Arc<tokio::sync::Semaphore>,
    max: usize,
    limits: api::Limits,
}

impl Admission {
    pub fn new(cfg: &super::config::SocketConfig) -> Self {
        let max = cfg.max_connections.max(1);
        Self {
            conns: Arc::new(tokio::sync::Semaphore::new(max)),
            max,
            limits: api::Limits::of(cfg),
        }
    }
}

/// Waiting after a failed accept (e.g. out of file descriptors): 10 ms doubling to 1 s, so the
/// accept loop never spins; logged once per streak.
#[derive(Default)]
struct AcceptBackoff {
    failures: u32,
}

impl AcceptBackoff {
    async fn wait(&mut self, e: &std::io::Error) {
        if self.failures == 0 {
            tracing::error!("accept failed: {e}; backing off");
        }
        let ms = 10u64 << self.failures.min(7);
        self.failures += 1;
        tokio::time::sleep(Duration::from_millis(ms.min(1000))).await;
    }
    fn reset(&mut self) {
        self.failures = 0;
    }
}

/// Accepts unix-socket connections (peers of our uid, or of a granted group) and serves each.
pub fn spawn_unix_accept(
    shared: Arc<Shared>,
    unix: tokio::net::UnixListener,
    adm: Admission,
) -> tokio::task::JoinHandle<()> {
    let own_uid = rustix::process::getuid().as_raw();
    tokio::spawn(async move {
        let mut backoff = AcceptBackoff::default();
        loop {
            let stream = match unix.accept().await {
                Ok((s, _)) => s,
                Err(e) => {
                    backoff.wait(&e).await;
                    continue;
                }
            };
            backoff.reset();
            let Ok(permit) = adm.conns.clone().try_acquire_owned() else {
                tokio::spawn(api::refuse(stream, api::too_many_connections(adm.max)));
                continue;
            };
            let cred = stream.peer_cred().ok().map(|c| (c.uid(), c.gid()));
            let shared = shared.clone();
            let limits = adm.limits;
            tokio::spawn(async move {
                let _permit = permit;
                let peer = match shared.unix_peer(cred, own_uid) {
                    Ok(peer) => peer,
                    Err(msg) => {
                        let msg = shared.refuse_connection(cred.map(|c| c.0), msg).await;
                        refuse(stream, &msg).await;
                        return;
                    }
                };
                api::serve(shared, peer, stream, limits).await;
            });
        }
    })
}

/// Accepts loopback TCP connections (others are dropped) and serves each.
pub fn spawn_tcp_accept(
    shared: Arc<Shared>,
    tcp: tokio::net::TcpListener,
    adm: Admission,
) -> tokio::task::JoinHandle<()> {
    tokio::spawn(async move {
        let mut backoff = AcceptBackoff::default();
        loop {
            let (stream, peer) = match tcp.accept().await {
                Ok(s) => s,
                Err(e) => {
                    backoff.wait(&e).await;
                    continue;
                }
            };
            backoff.reset();
            if !peer.ip().is_loopback() {
                continue;
            }
            let Ok(permit) = adm.conns.clone().try_acquire_owned() else {
                tokio::spawn(api::refuse(stream, api::too_many_connections(adm.max)));
                continue;
            };
            let _ = stream.set_nodelay(true);
            let shared = shared.clone();
            let limits = adm.limits;
            tokio::spawn(async move {
                let _permit = permit;
                api::serve(shared, Peer::Tcp { addr: peer }, stream, limits).await;
            });
        }
    })
}

/// The default socket path a client uses when none is given: `$SHAKER_SOCKET`, else
/// `shaker-data/shaker.sock` (the default config's).
pub fn default_socket_path() -> PathBuf {
    std::env::var_os("SHAKER_SOCKET")
        .map(PathBuf::from)
        .unwrap_or_else(|| Config::default().socket_path())
}
