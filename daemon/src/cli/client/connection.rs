//! The connection to the daemon: the unix socket or the loopback TCP listener, the token a TCP
//! request carries, one JSON line out and one back.
//!
//! `Client::call` sends a request and returns the reply as the daemon sent it; `body` turns a
//! reply into its typed body, or the daemon's refusal into the error.

use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::time::Duration;

use anyhow::{Context, bail};
use serde::de::DeserializeOwned;
use serde_json::Value;

use super::args::Conn;
use crate::service::api_types::{Empty, Reply, Request};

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
pub(super) fn body<T: DeserializeOwned>(reply: &Value) -> anyhow::Result<T> {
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
pub(super) fn simple(conn: &Conn, req: &Request) -> anyhow::Result<()> {
    let reply = Client::connect(conn)?.call(req)?;
    if conn.json {
        crate::cli::output::print_json(&reply)?;
    } else if let Ok(r) = serde_json::from_value::<Reply<Empty>>(reply.clone()) {
        println!("{}", r.msg);
    }
    body::<Empty>(&reply).map(|_| ())
}
