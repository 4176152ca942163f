//! What every transport provides: the [`Transport`] trait (command lines out, reply bytes in,
//! the medium's timing), its error, the RS-232 handshake setting, and line reading shared by the
//! byte-stream transports.

use std::time::{Duration, Instant};

/// RS-232 handshake.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FlowControl {
    #[default]
    None,
    /// Software handshake (XON/XOFF characters).
    XonXoff,
    /// Hardware handshake on RTS/CTS.
    RtsCts,
    /// Hardware handshake on DTR/DSR (the 33250A's factory setting).
    DtrDsr,
}

/// Why a transport operation did not complete.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum TransportError {
    /// Nothing arrived (or could be sent) within the time given.
    Timeout,
    /// The medium is gone (port closed, connection reset, device unplugged).
    Disconnected(String),
}

/// One open byte pipe to one instrument.
pub trait Transport: Send {
    /// Sends one command line; the transport appends the terminator its medium needs.
    /// `reply_expected` tells a GPIB adapter to address the instrument to talk afterwards.
    fn send_line(&mut self, line: &str, reply_expected: bool) -> Result<(), TransportError>;
    /// Reads what has arrived into `buf`, waiting at most `timeout`; `Err(Timeout)` if nothing
    /// came. Never returns `Ok(0)`.
    fn read_some(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, TransportError>;
    /// Throws away input that arrived but was not read.
    fn clear_input(&mut self);
    /// Time one byte takes on the wire (zero where the line rate is not the bottleneck).
    fn byte_time(&self) -> Duration;
    /// Fixed allowance for the medium and the instrument to turn a command into a reply.
    fn turnaround(&self) -> Duration;
    /// True if the instrument is reached over GPIB (its replies go to its GPIB interface).
    fn is_gpib(&self) -> bool {
        false
    }
    /// What this transport is, for messages (`serial /dev/ttyUSB0 @ 9600`).
    fn describe(&self) -> String;
}

/// Reads one CR/LF-terminated line (empty lines skipped) straight from a transport, for the
/// handshakes transports do on open (a GPIB adapter's `++addr` reply).
pub(crate) fn read_line_raw(
    t: &mut dyn Transport,
    timeout: Duration,
) -> Result<String, TransportError> {
    let deadline = Instant::now() + timeout;
    let mut line = Vec::new();
    loop {
        let now = Instant::now();
        if now >= deadline {
            return Err(TransportError::Timeout);
        }
        let mut buf = [0u8; 64];
        let n = t.read_some(&mut buf, deadline - now)?;
        for &b in &buf[..n] {
            if b == b'\r' || b == b'\n' {
                if !line.is_empty() {
                    return Ok(String::from_utf8_lossy(&line).into_owned());
                }
            } else {
                line.push(b);
            }
        }
        if line.len() > 1024 {
            return Err(TransportError::Disconnected(
                "runaway reply without a terminator".into(),
            ));
        }
    }
}

pub(crate) fn io_disconnected(what: &str, e: &std::io::Error) -> TransportError {
    TransportError::Disconnected(format!("{what}: {e}"))
}
