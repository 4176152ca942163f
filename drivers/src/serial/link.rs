//! One serial line to one instrument: command/reply lines with timeouts, bounded retries, reply
//! validation and reconnect.

use std::io::{ErrorKind as IoKind, Read, Write};
use std::thread;
use std::time::{Duration, Instant};

use serialport::{ClearBuffer, SerialPort, TTYPort};

use super::SerialError;
use super::parse::ParseError;

/// How to reach an instrument and how patient to be with it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LinkConfig {
    /// Device path, e.g. `/dev/ttyUSB0` or the path `shaker sim instruments` prints.
    pub path: String,
    /// Baud rate (8N1, no flow control). Ignored by pseudo-terminals.
    pub baud_rate: u32,
    /// How long to wait for one reply line, in ms.
    pub timeout_ms: u64,
    /// Extra attempts after the first, for a timeout or an invalid reply (0 = no retry).
    pub retries: u32,
    /// How long to keep trying to reopen a port that went away, in ms, before reporting
    /// `Disconnected`.
    pub reconnect_ms: u64,
}

impl Default for LinkConfig {
    fn default() -> Self {
        Self {
            path: String::new(),
            baud_rate: 9600,
            timeout_ms: 500,
            retries: 2,
            reconnect_ms: 2000,
        }
    }
}

/// Counters of what the link had to do; the rig records them with each run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct LinkStats {
    pub commands: u64,
    pub timeouts: u64,
    pub invalid_replies: u64,
    pub retries: u64,
    pub reconnects: u64,
}

/// A command/reply line to one instrument.
pub struct SerialLink {
    device: String,
    cfg: LinkConfig,
    port: Option<TTYPort>,
    rx: Vec<u8>,
    stats: LinkStats,
}

enum Attempt {
    Timeout,
    Disconnected(String),
}

impl SerialLink {
    /// Opens the port. `device` names the instrument in errors ("SR830").
    pub fn open(device: &str, cfg: LinkConfig) -> Result<Self, SerialError> {
        let mut link = Self {
            device: device.to_string(),
            cfg,
            port: None,
            rx: Vec::new(),
            stats: LinkStats::default(),
        };
        link.connect()?;
        Ok(link)
    }

    pub fn device(&self) -> &str {
        &self.device
    }
    pub fn config(&self) -> &LinkConfig {
        &self.cfg
    }
    pub fn stats(&self) -> LinkStats {
        self.stats
    }
    pub fn is_connected(&self) -> bool {
        self.port.is_some()
    }

    fn timeout(&self) -> Duration {
        Duration::from_millis(self.cfg.timeout_ms.max(1))
    }

    fn disconnected(&self, detail: impl Into<String>) -> SerialError {
        SerialError::Disconnected {
            device: self.device.clone(),
            detail: detail.into(),
        }
    }

    /// Opens the port once.
    fn open_port(&self) -> Result<TTYPort, String> {
        let mut port = serialport::new(self.cfg.path.as_str(), self.cfg.baud_rate)
            .timeout(self.timeout())
            .open_native()
            .map_err(|e| format!("cannot open {}: {e}", self.cfg.path))?;
        // Throw away anything left over from before we opened (line noise, a half reply).
        let _ = port.clear(ClearBuffer::All);
        port.set_timeout(self.timeout())
            .map_err(|e| format!("cannot set timeout on {}: {e}", self.cfg.path))?;
        Ok(port)
    }

    /// (Re)opens the port, trying for up to `reconnect_ms`.
    fn connect(&mut self) -> Result<(), SerialError> {
        let deadline = Instant::now() + Duration::from_millis(self.cfg.reconnect_ms);
        loop {
            match self.open_port() {
                Ok(p) => {
                    self.port = Some(p);
                    self.rx.clear();
                    return Ok(());
                }
                Err(e) if Instant::now() >= deadline => return Err(self.disconnected(e)),
                Err(_) => thread::sleep(Duration::from_millis(20)),
            }
        }
    }

    /// Drops the port; the next command reopens it.
    pub fn disconnect(&mut self) {
        self.port = None;
        self.rx.clear();
    }

    /// Throws away pending input, so a late reply to an earlier command cannot be taken for the
    /// reply to the next one.
    fn discard_input(&mut self) {
        self.rx.clear();
        if let Some(p) = self.port.as_mut() {
            let _ = p.clear(ClearBuffer::Input);
        }
    }

    fn write_line(&mut self, command: &str) -> Result<(), Attempt> {
        let Some(port) = self.port.as_mut() else {
            return Err(Attempt::Disconnected("port not open".into()));
        };
        let mut line = Vec::with_capacity(command.len() + 1);
        line.extend_from_slice(command.as_bytes());
        line.push(b'\n');
        match port.write_all(&line) {
            Ok(()) => Ok(()),
            Err(e) if e.kind() == IoKind::TimedOut => Err(Attempt::Timeout),
            Err(e) => Err(Attempt::Disconnected(format!("write failed: {e}"))),
        }
    }

    /// Reads up to the next CR or LF (empty lines are skipped) within the timeout.
    fn read_line(&mut self) -> Result<Vec<u8>, Attempt> {
        let deadline = Instant::now() + self.timeout();
        loop {
            while let Some(i) = self.rx.iter().position(|&b| b == b'\r' || b == b'\n') {
                let line: Vec<u8> = self.rx.drain(..=i).take(i).collect();
                if !line.is_empty() {
                    return Ok(line);
                }
            }
            let now = Instant::now();
            if now >= deadline {
                return Err(Attempt::Timeout);
            }
            let Some(port) = self.port.as_mut() else {
                return Err(Attempt::Disconnected("port not open".into()));
            };
            let _ = port.set_timeout(deadline - now);
            let mut buf = [0u8; 256];
            match port.read(&mut buf) {
                Ok(0) => return Err(Attempt::Disconnected("end of file".into())),
                Ok(n) => {
                    self.rx.extend_from_slice(&buf[..n]);
                    // A runaway stream without terminators is garbage, not a reply.
                    if self.rx.len() > 4096 {
                        self.rx.clear();
                    }
                }
                Err(e) if e.kind() == IoKind::TimedOut || e.kind() == IoKind::Interrupted => {}
                Err(e) => return Err(Attempt::Disconnected(format!("read failed: {e}"))),
            }
        }
    }

    /// Sends a command that has no reply.
    pub fn send(&mut self, command: &str) -> Result<(), SerialError> {
        self.stats.commands += 1;
        for attempt in 0..=self.cfg.retries {
            if self.port.is_none() {
                self.stats.reconnects += 1;
                self.connect()?;
            }
            match self.write_line(command) {
                Ok(()) => return Ok(()),
                Err(Attempt::Timeout) => self.stats.timeouts += 1,
                Err(Attempt::Disconnected(d)) => {
                    tracing::warn!(device = %self.device, %d, "disconnected; reconnecting");
                    self.disconnect();
                }
            }
            if attempt < self.cfg.retries {
                self.stats.retries += 1;
            }
        }
        Err(SerialError::Timeout {
            device: self.device.clone(),
            command: command.to_string(),
            timeout_ms: self.cfg.timeout_ms,
            attempts: self.cfg.retries + 1,
        })
    }

    /// Sends `command` once, reads one reply line and parses it with `parse`: no retry. For
    /// commands that must not be repeated blindly (a perturber kick).
    pub fn query_once<T>(
        &mut self,
        command: &str,
        parse: impl Fn(&[u8]) -> Result<T, ParseError>,
    ) -> Result<T, SerialError> {
        self.stats.commands += 1;
        self.attempt(command, &parse)
    }

    fn attempt<T>(
        &mut self,
        command: &str,
        parse: &impl Fn(&[u8]) -> Result<T, ParseError>,
    ) -> Result<T, SerialError> {
        if self.port.is_none() {
            self.stats.reconnects += 1;
            self.connect()?;
        }
        self.discard_input();
        let result = self.write_line(command).and_then(|()| self.read_line());
        match result {
            Ok(line) => parse(&line).map_err(|e| {
                self.stats.invalid_replies += 1;
                let reply = String::from_utf8_lossy(&line).into_owned();
                tracing::warn!(device = %self.device, command, ?reply, error = %e, "invalid reply");
                // The rest of a garbled reply may still be on its way.
                thread::sleep(Duration::from_millis(self.cfg.timeout_ms.min(50)));
                SerialError::InvalidReply {
                    device: self.device.clone(),
                    command: command.to_string(),
                    reply,
                    detail: e.to_string(),
                }
            }),
            Err(Attempt::Timeout) => {
                self.stats.timeouts += 1;
                tracing::warn!(device = %self.device, command, "timeout");
                Err(SerialError::Timeout {
                    device: self.device.clone(),
                    command: command.to_string(),
                    timeout_ms: self.cfg.timeout_ms,
                    attempts: 1,
                })
            }
            Err(Attempt::Disconnected(d)) => {
                tracing::warn!(device = %self.device, command, %d, "disconnected; will reconnect");
                self.disconnect();
                Err(self.disconnected(d))
            }
        }
    }

    /// Sends `command`, reads one reply line and parses it with `parse`; a timeout, a disconnect
    /// (the port is reopened) or a reply `parse` rejects is retried up to `retries` times. The
    /// error of the last attempt is returned.
    ///
    /// Only use this for commands that are safe to repeat (queries, absolute settings).
    pub fn query<T>(
        &mut self,
        command: &str,
        parse: impl Fn(&[u8]) -> Result<T, ParseError>,
    ) -> Result<T, SerialError> {
        self.stats.commands += 1;
        let mut attempt = 0;
        loop {
            match self.attempt(command, &parse) {
                Ok(v) => return Ok(v),
                Err(e) if attempt >= self.cfg.retries => {
                    return Err(match e {
                        SerialError::Timeout {
                            device,
                            command,
                            timeout_ms,
                            ..
                        } => SerialError::Timeout {
                            device,
                            command,
                            timeout_ms,
                            attempts: attempt + 1,
                        },
                        e => e,
                    });
                }
                Err(_) => {
                    attempt += 1;
                    self.stats.retries += 1;
                }
            }
        }
    }
}
