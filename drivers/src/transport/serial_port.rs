//! An RS-232 port (or a USB-serial adapter, or a pseudo-terminal): 8 data bits, no parity,
//! 1 stop bit, with the handshake the instrument's setup menu selects.
//!
//! DTR/DSR handshake (the 33250A's factory setting): the host asserts DTR while it can take
//! data, and sends only while the instrument asserts DSR. `serialport` has no DTR/DSR flow
//! control of its own, so the line is checked before each command (commands are far shorter
//! than the instrument's input buffer); a port without modem lines (a pseudo-terminal) cannot
//! use this handshake and is refused with a clear error.

use std::io::{ErrorKind as IoKind, Read, Write};
use std::thread;
use std::time::{Duration, Instant};

use serialport::{ClearBuffer, SerialPort, TTYPort};

use super::interface::{FlowControl, Transport, TransportError, io_disconnected};

/// Bits per character on the wire: start + 8 data + stop.
const BITS_PER_CHAR: f64 = 10.0;

pub struct SerialTransport {
    port: TTYPort,
    path: String,
    baud_rate: u32,
    flow: FlowControl,
    /// How long to wait for DSR before a command counts as not sent.
    dsr_wait: Duration,
}

impl SerialTransport {
    pub fn open(
        path: &str,
        baud_rate: u32,
        flow: FlowControl,
        timeout: Duration,
    ) -> Result<Self, String> {
        let fc = match flow {
            FlowControl::None | FlowControl::DtrDsr => serialport::FlowControl::None,
            FlowControl::XonXoff => serialport::FlowControl::Software,
            FlowControl::RtsCts => serialport::FlowControl::Hardware,
        };
        let mut port = serialport::new(path, baud_rate)
            .flow_control(fc)
            .timeout(timeout)
            .open_native()
            .map_err(|e| format!("cannot open {path}: {e}"))?;
        // Throw away anything left over from before we opened (line noise, a half reply).
        let _ = port.clear(ClearBuffer::All);
        if flow == FlowControl::DtrDsr {
            port.write_data_terminal_ready(true).map_err(|e| {
                format!(
                    "{path}: cannot assert DTR for the DTR/DSR handshake (no modem lines?): {e}"
                )
            })?;
            port.read_data_set_ready().map_err(|e| {
                format!("{path}: cannot read DSR for the DTR/DSR handshake (no modem lines?): {e}")
            })?;
        }
        Ok(Self {
            port,
            path: path.to_string(),
            baud_rate,
            flow,
            dsr_wait: timeout,
        })
    }

    fn wait_for_dsr(&mut self) -> Result<(), TransportError> {
        let deadline = Instant::now() + self.dsr_wait;
        loop {
            match self.port.read_data_set_ready() {
                Ok(true) => return Ok(()),
                Ok(false) if Instant::now() >= deadline => return Err(TransportError::Timeout),
                Ok(false) => thread::sleep(Duration::from_millis(1)),
                Err(e) => {
                    return Err(TransportError::Disconnected(format!(
                        "{}: cannot read DSR: {e}",
                        self.path
                    )));
                }
            }
        }
    }
}

impl Transport for SerialTransport {
    fn send_line(&mut self, line: &str, _reply_expected: bool) -> Result<(), TransportError> {
        if self.flow == FlowControl::DtrDsr {
            self.wait_for_dsr()?;
        }
        let mut bytes = Vec::with_capacity(line.len() + 1);
        bytes.extend_from_slice(line.as_bytes());
        bytes.push(b'\n');
        match self.port.write_all(&bytes) {
            Ok(()) => Ok(()),
            Err(e) if e.kind() == IoKind::TimedOut => Err(TransportError::Timeout),
            Err(e) => Err(io_disconnected("write failed", &e)),
        }
    }

    fn read_some(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, TransportError> {
        let _ = self.port.set_timeout(timeout.max(Duration::from_millis(1)));
        match self.port.read(buf) {
            Ok(0) => Err(TransportError::Disconnected("end of file".into())),
            Ok(n) => Ok(n),
            Err(e) if e.kind() == IoKind::TimedOut || e.kind() == IoKind::Interrupted => {
                Err(TransportError::Timeout)
            }
            Err(e) => Err(io_disconnected("read failed", &e)),
        }
    }

    fn clear_input(&mut self) {
        let _ = self.port.clear(ClearBuffer::Input);
    }

    fn byte_time(&self) -> Duration {
        Duration::from_secs_f64(BITS_PER_CHAR / f64::from(self.baud_rate.max(1)))
    }

    fn turnaround(&self) -> Duration {
        Duration::from_millis(100)
    }

    fn describe(&self) -> String {
        format!("serial {} @ {} baud", self.path, self.baud_rate)
    }
}
