//! A TCP socket: the SCPI raw socket of a LAN instrument (Keysight 33220A: port 5025) or a
//! Prologix GPIB-ETHERNET adapter (port 1234). Lines end in LF.

use std::io::{ErrorKind as IoKind, Read, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::time::Duration;

use super::interface::{Transport, TransportError, io_disconnected};

pub struct TcpTransport {
    stream: TcpStream,
    address: String,
}

impl TcpTransport {
    /// Connects to `address` (`host:port`), giving up after `timeout`.
    pub fn open(address: &str, timeout: Duration) -> Result<Self, String> {
        let addrs: Vec<SocketAddr> = address
            .to_socket_addrs()
            .map_err(|e| format!("cannot resolve `{address}`: {e}"))?
            .collect();
        let mut last = format!("`{address}` resolves to no address");
        for a in addrs {
            match TcpStream::connect_timeout(&a, timeout.max(Duration::from_millis(1))) {
                Ok(stream) => {
                    // Commands are short and each waits for its reply: send them at once.
                    let _ = stream.set_nodelay(true);
                    stream
                        .set_write_timeout(Some(timeout.max(Duration::from_millis(1))))
                        .map_err(|e| format!("{address}: {e}"))?;
                    return Ok(Self {
                        stream,
                        address: address.to_string(),
                    });
                }
                Err(e) => last = format!("cannot connect to {a}: {e}"),
            }
        }
        Err(last)
    }
}

impl Transport for TcpTransport {
    fn send_line(&mut self, line: &str, _reply_expected: bool) -> Result<(), TransportError> {
        let mut bytes = Vec::with_capacity(line.len() + 1);
        bytes.extend_from_slice(line.as_bytes());
        bytes.push(b'\n');
        match self.stream.write_all(&bytes) {
            Ok(()) => Ok(()),
            Err(e) if matches!(e.kind(), IoKind::TimedOut | IoKind::WouldBlock) => {
                Err(TransportError::Timeout)
            }
            Err(e) => Err(io_disconnected("write failed", &e)),
        }
    }

    fn read_some(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, TransportError> {
        let _ = self
            .stream
            .set_read_timeout(Some(timeout.max(Duration::from_millis(1))));
        match self.stream.read(buf) {
            Ok(0) => Err(TransportError::Disconnected(
                "connection closed by the instrument".into(),
            )),
            Ok(n) => Ok(n),
            Err(e)
                if matches!(
                    e.kind(),
                    IoKind::TimedOut | IoKind::WouldBlock | IoKind::Interrupted
                ) =>
            {
                Err(TransportError::Timeout)
            }
            Err(e) => Err(io_disconnected("read failed", &e)),
        }
    }

    fn clear_input(&mut self) {
        if self.stream.set_nonblocking(true).is_ok() {
            let mut buf = [0u8; 512];
            while matches!(self.stream.read(&mut buf), Ok(n) if n > 0) {}
            let _ = self.stream.set_nonblocking(false);
        }
    }

    fn byte_time(&self) -> Duration {
        Duration::ZERO
    }

    fn turnaround(&self) -> Duration {
        // A LAN round trip plus the instrument's parser: tens of ms on a busy network.
        Duration::from_millis(100)
    }

    fn describe(&self) -> String {
        format!("tcp {}", self.address)
    }
}
