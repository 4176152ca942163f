//! One command/reply link to one instrument, over any [`crate::transport`]: command lines out,
//! reply lines in, with timeouts, bounded retries, reply validation and reconnect.
//!
//! The link is chosen in config by `kind`:
//!
//! ```toml
//! [backend.fgen.link]          # a LAN instrument's SCPI socket
//! kind = "tcp"
//! address = "192.168.1.20:5025"
//!
//! [backend.sr830.link]         # RS-232 (the default kind)
//! kind = "serial"
//! path = "/dev/ttyUSB0"
//! baud_rate = 9600             # default 9600
//! flow_control = "none"        # "none" | "xon_xoff" | "rts_cts" | "dtr_dsr"
//!
//! [backend.fgen.link]          # USB through the Linux usbtmc driver
//! kind = "usbtmc"
//! path = "/dev/usbtmc0"
//!
//! [backend.sr830.link]         # GPIB through a Prologix GPIB-USB (path) or GPIB-ETHERNET (address)
//! kind = "prologix"
//! path = "/dev/ttyUSB0"        # or: address = "192.168.1.30:1234"
//! gpib_address = 8
//! ```
//!
//! Every kind also takes `timeout_ms` (per reply; derived from the line rate and the reply's
//! length when not set), `retries` and `reconnect_ms`.

use std::thread;
use std::time::{Duration, Instant};

use super::error::SerialError;
use super::parse::ParseError;
pub use crate::transport::FlowControl;
use crate::transport::{
    PrologixTransport, SerialTransport, TcpTransport, Transport, TransportError, UsbtmcTransport,
};

/// Which medium reaches the instrument.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LinkKind {
    /// An RS-232 port (`path`, `baud_rate`, `flow_control`).
    #[default]
    Serial,
    /// A TCP socket (`address` = `host:port`).
    Tcp,
    /// A Linux usbtmc character device (`path`).
    Usbtmc,
    /// A Prologix-style GPIB controller on a serial port (`path`) or TCP (`address`), with the
    /// instrument's `gpib_address`.
    Prologix,
}

/// How to reach an instrument and how patient to be with it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LinkConfig {
    pub kind: LinkKind,
    /// Device path: the serial port, the usbtmc device, or a Prologix GPIB-USB's serial port.
    pub path: String,
    /// `host:port` for `tcp` and for a Prologix GPIB-ETHERNET.
    pub address: String,
    /// Serial line rate (8N1); `serial` only (default 9600). Ignored by pseudo-terminals.
    pub baud_rate: Option<u32>,
    /// Serial handshake; `serial` only (default none).
    pub flow_control: Option<FlowControl>,
    /// The instrument's GPIB primary address (0–30); `prologix` only.
    pub gpib_address: Option<u8>,
    /// How long to wait for one reply, in ms; unset: derived from the line rate and the reply
    /// length (the medium's turnaround plus 1.5 × the command's and the reply's time on the wire).
    pub timeout_ms: Option<u64>,
    /// Extra attempts after the first, for a timeout or an invalid reply (0 = no retry).
    pub retries: u32,
    /// How long to keep trying to reopen a link that went away, in ms, before reporting
    /// `Disconnected`.
    pub reconnect_ms: u64,
}

impl Default for LinkConfig {
    fn default() -> Self {
        Self {
            kind: LinkKind::Serial,
            path: String::new(),
            address: String::new(),
            baud_rate: None,
            flow_control: None,
            gpib_address: None,
            timeout_ms: None,
            retries: 2,
            reconnect_ms: 2000,
        }
    }
}

/// Serial line rate when none is configured.
pub const DEFAULT_BAUD: u32 = 9600;

impl LinkConfig {
    /// An RS-232 link at the default rate.
    pub fn serial(path: impl Into<String>) -> Self {
        Self {
            path: path.into(),
            ..Self::default()
        }
    }

    /// A TCP link to `host:port`.
    pub fn tcp(address: impl Into<String>) -> Self {
        Self {
            kind: LinkKind::Tcp,
            address: address.into(),
            ..Self::default()
        }
    }

    /// A Prologix GPIB-USB adapter on `path`, instrument at `gpib_address`.
    pub fn prologix_serial(path: impl Into<String>, gpib_address: u8) -> Self {
        Self {
            kind: LinkKind::Prologix,
            path: path.into(),
            gpib_address: Some(gpib_address),
            ..Self::default()
        }
    }

    /// A usbtmc device.
    pub fn usbtmc(path: impl Into<String>) -> Self {
        Self {
            kind: LinkKind::Usbtmc,
            path: path.into(),
            ..Self::default()
        }
    }

    pub fn with_timeout_ms(mut self, ms: u64) -> Self {
        self.timeout_ms = Some(ms);
        self
    }

    pub fn baud(&self) -> u32 {
        self.baud_rate.unwrap_or(DEFAULT_BAUD)
    }

    /// True if the link reaches the instrument over RS-232 (not through an adapter).
    pub fn is_rs232(&self) -> bool {
        self.kind == LinkKind::Serial
    }

    /// True if the link reaches the instrument over GPIB.
    pub fn is_gpib(&self) -> bool {
        self.kind == LinkKind::Prologix
    }

    /// Checks that the fields given fit the kind; errors name `field` (`backend.fgen.link`)
    /// and the offending key.
    pub fn validate(&self, field: &str) -> Result<(), String> {
        let kind = match self.kind {
            LinkKind::Serial => "serial",
            LinkKind::Tcp => "tcp",
            LinkKind::Usbtmc => "usbtmc",
            LinkKind::Prologix => "prologix",
        };
        let not_for = |key: &str| format!("{field}.{key} does not apply to kind = \"{kind}\"");
        let serial_only = self.kind == LinkKind::Serial;
        if !serial_only && self.baud_rate.is_some() {
            return Err(not_for("baud_rate"));
        }
        if !serial_only && self.flow_control.is_some() {
            return Err(not_for("flow_control"));
        }
        if self.kind != LinkKind::Prologix && self.gpib_address.is_some() {
            return Err(not_for("gpib_address"));
        }
        match self.kind {
            LinkKind::Serial | LinkKind::Usbtmc => {
                if self.path.is_empty() {
                    return Err(format!("{field}.path is empty (kind = \"{kind}\")"));
                }
                if !self.address.is_empty() {
                    return Err(not_for("address"));
                }
            }
            LinkKind::Tcp => {
                if self.address.is_empty() {
                    return Err(format!(
                        "{field}.address is empty (kind = \"tcp\" needs host:port)"
                    ));
                }
                if !self.path.is_empty() {
                    return Err(not_for("path"));
                }
            }
            LinkKind::Prologix => {
                if self.path.is_empty() == self.address.is_empty() {
                    return Err(format!(
                        "{field}: kind = \"prologix\" needs exactly one of path (GPIB-USB) or address (GPIB-ETHERNET)"
                    ));
                }
                match self.gpib_address {
                    Some(a) if a <= 30 => {}
                    Some(a) => return Err(format!("{field}.gpib_address = {a}: must be 0–30")),
                    None => return Err(format!("{field}.gpib_address is missing")),
                }
            }
        }
        if !(self.address.is_empty() || self.address.contains(':')) {
            return Err(format!(
                "{field}.address = {:?}: expected host:port",
                self.address
            ));
        }
        if self.baud_rate == Some(0) {
            return Err(format!("{field}.baud_rate = 0"));
        }
        if self.timeout_ms == Some(0) {
            return Err(format!("{field}.timeout_ms = 0"));
        }
        Ok(())
    }

    /// Where the link goes, for messages.
    pub fn target(&self) -> String {
        match self.kind {
            LinkKind::Serial => format!("serial {} @ {} baud", self.path, self.baud()),
            LinkKind::Tcp => format!("tcp {}", self.address),
            LinkKind::Usbtmc => format!("usbtmc {}", self.path),
            LinkKind::Prologix => format!(
                "GPIB {} via Prologix on {}",
                self.gpib_address.unwrap_or(0),
                if self.path.is_empty() {
                    &self.address
                } else {
                    &self.path
                }
            ),
        }
    }

    /// Opens the transport once, with `timeout` for the open itself and the adapter handshake.
    fn open_transport(&self, timeout: Duration) -> Result<Box<dyn Transport>, String> {
        let serial = |path: &str, baud: u32, flow: FlowControl| {
            SerialTransport::open(path, baud, flow, timeout)
                .map(|t| Box::new(t) as Box<dyn Transport>)
        };
        match self.kind {
            LinkKind::Serial => serial(
                &self.path,
                self.baud(),
                self.flow_control.unwrap_or_default(),
            ),
            LinkKind::Tcp => TcpTransport::open(&self.address, timeout)
                .map(|t| Box::new(t) as Box<dyn Transport>),
            LinkKind::Usbtmc => UsbtmcTransport::open(&self.path, timeout)
                .map(|t| Box::new(t) as Box<dyn Transport>),
            LinkKind::Prologix => {
                let inner = if self.path.is_empty() {
                    TcpTransport::open(&self.address, timeout)
                        .map(|t| Box::new(t) as Box<dyn Transport>)?
                } else {
                    // A GPIB-USB is a virtual COM port: the rate is not used on the wire.
                    serial(&self.path, 115_200, FlowControl::None)?
                };
                PrologixTransport::open(inner, self.gpib_address.unwrap_or(0), timeout)
                    .map(|t| Box::new(t) as Box<dyn Transport>)
            }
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

/// A command/reply link to one instrument.
pub struct Link {
    device: String,
    cfg: LinkConfig,
    transport: Option<Box<dyn Transport>>,
    /// What the last opened transport said it was (for messages after it is gone).
    described: String,
    rx: Vec<u8>,
    stats: LinkStats,
}

/// The name the drivers used when every link was a serial port.
pub type SerialLink = Link;

/// Reply length assumed for a query that does not say (most replies are one short number).
const DEFAULT_REPLY_BYTES: usize = 32;

impl Link {
    /// Opens the link. `device` names the instrument in errors ("SR830").
    pub fn open(device: &str, cfg: LinkConfig) -> Result<Self, SerialError> {
        cfg.validate("link").map_err(|e| SerialError::Other {
            device: device.to_string(),
            detail: e,
        })?;
        let mut link = Self {
            device: device.to_string(),
            described: cfg.target(),
            cfg,
            transport: None,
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
        self.transport.is_some()
    }
    /// The transport's own description (`tcp 127.0.0.1:5025`).
    pub fn describe(&self) -> &str {
        &self.described
    }

    /// The reply timeout for `command` with a reply of up to `reply_bytes`: the configured one,
    /// or the transport's turnaround plus 1.5 × both lines' time on the wire.
    pub fn timeout_for(&self, command: &str, reply_bytes: usize) -> Duration {
        if let Some(ms) = self.cfg.timeout_ms {
            return Duration::from_millis(ms.max(1));
        }
        match self.transport.as_ref() {
            Some(t) => {
                let wire = t
                    .byte_time()
                    .mul_f64(1.5 * (command.len() + reply_bytes + 2) as f64);
                t.turnaround() + wire
            }
            None => derived_timeout(&self.cfg, command.len(), reply_bytes),
        }
    }

    fn open_timeout(&self) -> Duration {
        self.cfg
            .timeout_ms
            .map(Duration::from_millis)
            .unwrap_or(Duration::from_millis(500))
    }

    fn disconnected(&self, detail: impl Into<String>) -> SerialError {
        SerialError::Disconnected {
            device: self.device.clone(),
            detail: detail.into(),
        }
    }

    /// (Re)opens the transport, trying for up to `reconnect_ms`.
    fn connect(&mut self) -> Result<(), SerialError> {
        let deadline = Instant::now() + Duration::from_millis(self.cfg.reconnect_ms);
        loop {
            match self.cfg.open_transport(self.open_timeout()) {
                Ok(t) => {
                    self.described = t.describe();
                    self.transport = Some(t);
                    self.rx.clear();
                    return Ok(());
                }
                Err(e) if Instant::now() >= deadline => return Err(self.disconnected(e)),
                Err(_) => thread::sleep(Duration::from_millis(20)),
            }
        }
    }

    /// Drops the transport; the next command reopens it.
    pub fn disconnect(&mut self) {
        self.transport = None;
        self.rx.clear();
    }

    /// Throws away pending input, so a late reply to an earlier command cannot be taken for the
    /// reply to the next one.
    fn discard_input(&mut self) {
        self.rx.clear();
        if let Some(t) = self.transport.as_mut() {
            t.clear_input();
        }
    }

    /// Reads and discards until nothing has arrived for `quiet` (at most three of them).
    fn drain_until_quiet(&mut self, quiet: Duration) {
        let give_up = Instant::now() + 3 * quiet;
        let mut last_byte = Instant::now();
        while let Some(t) = self.transport.as_mut() {
            let now = Instant::now();
            if now >= give_up || now - last_byte >= quiet {
                break;
            }
            let mut buf = [0u8; 256];
            match t.read_some(&mut buf, quiet - (now - last_byte)) {
                Ok(_) => last_byte = Instant::now(),
                Err(TransportError::Timeout) => {}
                Err(TransportError::Disconnected(_)) => break,
            }
        }
        self.rx.clear();
    }

    fn write_line(&mut self, command: &str, reply_expected: bool) -> Result<(), TransportError> {
        match self.transport.as_mut() {
            Some(t) => t.send_line(command, reply_expected),
            None => Err(TransportError::Disconnected("link not open".into())),
        }
    }

    /// Reads up to the next CR or LF (empty lines are skipped) within `timeout`.
    fn read_line(&mut self, timeout: Duration) -> Result<Vec<u8>, TransportError> {
        let deadline = Instant::now() + timeout;
        loop {
            while let Some(i) = self.rx.iter().position(|&b| b == b'\r' || b == b'\n') {
                let line: Vec<u8> = self.rx.drain(..=i).take(i).collect();
                if !line.is_empty() {
                    return Ok(line);
                }
            }
            let now = Instant::now();
            if now >= deadline {
                return Err(TransportError::Timeout);
            }
            let Some(t) = self.transport.as_mut() else {
                return Err(TransportError::Disconnected("link not open".into()));
            };
            let mut buf = [0u8; 256];
            match t.read_some(&mut buf, deadline - now) {
                Ok(n) => {
                    self.rx.extend_from_slice(&buf[..n]);
                    // A runaway stream without terminators is garbage, not a reply.
                    if self.rx.len() > 4096 {
                        self.rx.clear();
                    }
                }
                Err(TransportError::Timeout) => {}
                Err(e) => return Err(e),
            }
        }
    }

    fn timeout_error(&self, command: &str, timeout: Duration, attempts: u32) -> SerialError {
        SerialError::Timeout {
            device: self.device.clone(),
            command: command.to_string(),
            timeout_ms: timeout.as_millis() as u64,
            attempts,
        }
    }

    /// Sends a command that has no reply.
    pub fn send(&mut self, command: &str) -> Result<(), SerialError> {
        self.stats.commands += 1;
        for attempt in 0..=self.cfg.retries {
            if self.transport.is_none() {
                self.stats.reconnects += 1;
                self.connect()?;
            }
            match self.write_line(command, false) {
                Ok(()) => return Ok(()),
                Err(TransportError::Timeout) => self.stats.timeouts += 1,
                Err(TransportError::Disconnected(d)) => {
                    tracing::warn!(device = %self.device, %d, "disconnected; reconnecting");
                    self.disconnect();
                }
            }
            if attempt < self.cfg.retries {
                self.stats.retries += 1;
            }
        }
        Err(self.timeout_error(command, self.timeout_for(command, 0), self.cfg.retries + 1))
    }

    /// Sends `command` once, reads one reply line and parses it with `parse`: no retry. For
    /// commands that must not be repeated blindly (a perturber kick).
    pub fn query_once<T>(
        &mut self,
        command: &str,
        parse: impl Fn(&[u8]) -> Result<T, ParseError>,
    ) -> Result<T, SerialError> {
        self.stats.commands += 1;
        self.attempt(command, DEFAULT_REPLY_BYTES, &parse)
    }

    fn attempt<T>(
        &mut self,
        command: &str,
        reply_bytes: usize,
        parse: &impl Fn(&[u8]) -> Result<T, ParseError>,
    ) -> Result<T, SerialError> {
        if self.transport.is_none() {
            self.stats.reconnects += 1;
            self.connect()?;
        }
        self.discard_input();
        let timeout = self.timeout_for(command, reply_bytes);
        let result = self
            .write_line(command, true)
            .and_then(|()| self.read_line(timeout));
        match result {
            Ok(line) => parse(&line).map_err(|e| {
                self.stats.invalid_replies += 1;
                let reply = String::from_utf8_lossy(&line).into_owned();
                tracing::warn!(device = %self.device, command, ?reply, error = %e, "invalid reply");
                // The rest of a garbled reply may still be on its way.
                thread::sleep(timeout.min(Duration::from_millis(50)));
                SerialError::InvalidReply {
                    device: self.device.clone(),
                    command: command.to_string(),
                    reply,
                    detail: e.to_string(),
                }
            }),
            Err(TransportError::Timeout) => {
                self.stats.timeouts += 1;
                tracing::warn!(device = %self.device, command, "timeout");
                // A late reply may still be on its way: wait for the line to go quiet and throw
                // away what came, so a retry cannot take the old reply for its own.
                self.drain_until_quiet(timeout);
                Err(self.timeout_error(command, timeout, 1))
            }
            Err(TransportError::Disconnected(d)) => {
                tracing::warn!(device = %self.device, command, %d, "disconnected; will reconnect");
                self.disconnect();
                Err(self.disconnected(d))
            }
        }
    }

    /// Sends `command`, reads one reply line and parses it with `parse`; a timeout, a disconnect
    /// (the link is reopened) or a reply `parse` rejects is retried up to `retries` times. The
    /// error of the last attempt is returned.
    ///
    /// Only use this for commands that are safe to repeat (queries, absolute settings).
    pub fn query<T>(
        &mut self,
        command: &str,
        parse: impl Fn(&[u8]) -> Result<T, ParseError>,
    ) -> Result<T, SerialError> {
        self.query_sized(command, DEFAULT_REPLY_BYTES, parse)
    }

    /// As [`Link::query`], for a reply of up to `reply_bytes` (sets the derived timeout).
    pub fn query_sized<T>(
        &mut self,
        command: &str,
        reply_bytes: usize,
        parse: impl Fn(&[u8]) -> Result<T, ParseError>,
    ) -> Result<T, SerialError> {
        self.stats.commands += 1;
        let mut attempt = 0;
        loop {
            match self.attempt(command, reply_bytes, &parse) {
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

/// The timeout [`Link::timeout_for`] derives, from the config alone (before anything is open):
/// 100 ms turnaround (150 ms through a GPIB adapter) plus 1.5 × the bytes' time on the wire.
pub fn derived_timeout(cfg: &LinkConfig, command_bytes: usize, reply_bytes: usize) -> Duration {
    if let Some(ms) = cfg.timeout_ms {
        return Duration::from_millis(ms.max(1));
    }
    let byte_s = match cfg.kind {
        LinkKind::Serial => 10.0 / f64::from(cfg.baud().max(1)),
        _ => 0.0,
    };
    let turnaround = match cfg.kind {
        LinkKind::Prologix => 0.15,
        _ => 0.1,
    };
    Duration::from_secs_f64(turnaround + 1.5 * byte_s * (command_bytes + reply_bytes + 2) as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn link_kinds_parse_and_validate() {
        let tcp: LinkConfig =
            toml::from_str("kind = \"tcp\"\naddress = \"192.168.1.20:5025\"").unwrap();
        assert_eq!(tcp.kind, LinkKind::Tcp);
        assert!(tcp.validate("backend.fgen.link").is_ok());
        let old: LinkConfig = toml::from_str("path = \"/dev/ttyUSB0\"\ntimeout_ms = 300").unwrap();
        assert_eq!(old.kind, LinkKind::Serial);
        assert_eq!(old.timeout_ms, Some(300));
        assert!(old.validate("x").is_ok());
        let s: LinkConfig = toml::from_str(
            "kind = \"serial\"\npath = \"/dev/ttyS0\"\nbaud_rate = 57600\nflow_control = \"dtr_dsr\"",
        )
        .unwrap();
        assert_eq!(s.flow_control, Some(FlowControl::DtrDsr));
        assert!(s.validate("x").is_ok());
        let p: LinkConfig =
            toml::from_str("kind = \"prologix\"\naddress = \"10.0.0.5:1234\"\ngpib_address = 8")
                .unwrap();
        assert!(p.validate("x").is_ok());
        let u: LinkConfig = toml::from_str("kind = \"usbtmc\"\npath = \"/dev/usbtmc0\"").unwrap();
        assert!(u.validate("x").is_ok());
        // What does not fit the kind is refused, naming the key.
        let bad: LinkConfig =
            toml::from_str("kind = \"tcp\"\naddress = \"h:1\"\nbaud_rate = 9600").unwrap();
        assert!(
            bad.validate("backend.fgen.link")
                .unwrap_err()
                .contains("backend.fgen.link.baud_rate")
        );
        let bad: LinkConfig = toml::from_str("kind = \"tcp\"").unwrap();
        assert!(bad.validate("f").unwrap_err().contains("address"));
        let bad: LinkConfig = toml::from_str("kind = \"prologix\"\npath = \"/dev/x\"").unwrap();
        assert!(bad.validate("f").unwrap_err().contains("gpib_address"));
        let bad: LinkConfig =
            toml::from_str("kind = \"prologix\"\npath = \"/dev/x\"\ngpib_address = 31").unwrap();
        assert!(bad.validate("f").is_err());
        assert!(toml::from_str::<LinkConfig>("kind = \"gpib\"").is_err());
        assert!(toml::from_str::<LinkConfig>("pth = \"/dev/x\"").is_err());
    }

    #[test]
    fn derived_timeouts_follow_the_line_rate_and_reply_length() {
        // SNAP? 1,2,3,4,9 at 9600 baud: 16 + 70 + 2 bytes × 1.04 ms × 1.5 ≈ 137 ms on the wire.
        let cfg = LinkConfig::serial("/dev/ttyUSB0");
        let t = derived_timeout(&cfg, 16, 70).as_secs_f64();
        assert!((t - (0.1 + 1.5 * 88.0 * 10.0 / 9600.0)).abs() < 1e-9, "{t}");
        assert!(t > 0.2, "the wire time alone is > 100 ms: {t}");
        // At 57600 baud the same reply needs a sixth of the wire time.
        let fast = LinkConfig {
            baud_rate: Some(57_600),
            ..cfg.clone()
        };
        assert!(derived_timeout(&fast, 16, 70) < derived_timeout(&cfg, 16, 70));
        // A set timeout wins.
        assert_eq!(
            derived_timeout(&cfg.with_timeout_ms(80), 16, 70),
            Duration::from_millis(80)
        );
        assert_eq!(
            derived_timeout(&LinkConfig::tcp("h:1"), 16, 70),
            Duration::from_millis(100)
        );
    }
}
