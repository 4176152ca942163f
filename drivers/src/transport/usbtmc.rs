//! A USB instrument through the Linux `usbtmc` kernel driver (`/dev/usbtmc0`): each `write()`
//! is one USBTMC message (end of message set), each `read()` asks the instrument for its reply.
//!
//! The kernel driver blocks a `read()` until the reply comes or its own timeout
//! (`USBTMC_IOCTL_SET_TIMEOUT`, 5 s by default) expires, so that timeout is set to the link's
//! for every read. A file that is not a usbtmc device (the ioctl fails with `ENOTTY`: a FIFO or
//! a pseudo-terminal standing in for one) is read after `poll()` instead.

use std::fs::{File, OpenOptions};
use std::io::{ErrorKind as IoKind, Read, Write};
use std::os::fd::AsRawFd;
use std::time::Duration;

use super::interface::{Transport, TransportError, io_disconnected};

/// `_IOW(USBTMC_IOC_NR = 91, 10, __u32)` from `<linux/usb/tmc.h>`.
const USBTMC_IOCTL_SET_TIMEOUT: libc::c_ulong = (1 << 30) | (4 << 16) | (91 << 8) | 10;

pub struct UsbtmcTransport {
    file: File,
    path: String,
    /// The kernel driver accepted the timeout ioctl (a real usbtmc device).
    kernel_timeout: bool,
    timeout_ms: u32,
}

impl UsbtmcTransport {
    pub fn open(path: &str, timeout: Duration) -> Result<Self, String> {
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .open(path)
            .map_err(|e| format!("cannot open {path}: {e}"))?;
        let mut me = Self {
            file,
            path: path.to_string(),
            kernel_timeout: false,
            timeout_ms: 0,
        };
        me.kernel_timeout = me.set_kernel_timeout(timeout);
        Ok(me)
    }

    /// Sets the kernel driver's read timeout; false if this is not a usbtmc device.
    fn set_kernel_timeout(&mut self, timeout: Duration) -> bool {
        let ms = u32::try_from(timeout.as_millis().max(1)).unwrap_or(u32::MAX);
        if ms == self.timeout_ms {
            return true;
        }
        // SAFETY: the ioctl reads one u32 from the pointer, which outlives the call.
        let rc = unsafe {
            libc::ioctl(
                self.file.as_raw_fd(),
                USBTMC_IOCTL_SET_TIMEOUT as _,
                &ms as *const u32,
            )
        };
        if rc == 0 {
            self.timeout_ms = ms;
        }
        rc == 0
    }

    /// Waits until the file is readable, at most `timeout`.
    fn poll_readable(&self, timeout: Duration) -> Result<(), TransportError> {
        let mut fds = libc::pollfd {
            fd: self.file.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        };
        let ms = libc::c_int::try_from(timeout.as_millis().max(1)).unwrap_or(libc::c_int::MAX);
        // SAFETY: one valid pollfd, for the duration of the call.
        let rc = unsafe { libc::poll(&mut fds, 1, ms) };
        match rc {
            0 => Err(TransportError::Timeout),
            r if r > 0 && fds.revents & (libc::POLLHUP | libc::POLLERR) != 0 => Err(
                TransportError::Disconnected(format!("{}: hang-up", self.path)),
            ),
            r if r > 0 => Ok(()),
            _ => {
                let e = std::io::Error::last_os_error();
                if e.kind() == IoKind::Interrupted {
                    Err(TransportError::Timeout)
                } else {
                    Err(io_disconnected("poll failed", &e))
                }
            }
        }
    }
}

impl Transport for UsbtmcTransport {
    fn send_line(&mut self, line: &str, _reply_expected: bool) -> Result<(), TransportError> {
        let mut bytes = Vec::with_capacity(line.len() + 1);
        bytes.extend_from_slice(line.as_bytes());
        bytes.push(b'\n');
        // One write = one USBTMC message.
        match self.file.write(&bytes) {
            Ok(n) if n == bytes.len() => Ok(()),
            Ok(n) => Err(TransportError::Disconnected(format!(
                "{}: short write ({n} of {} bytes)",
                self.path,
                bytes.len()
            ))),
            Err(e) if e.raw_os_error() == Some(libc::ETIMEDOUT) => Err(TransportError::Timeout),
            Err(e) => Err(io_disconnected("write failed", &e)),
        }
    }

    fn read_some(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, TransportError> {
        if self.kernel_timeout {
            self.set_kernel_timeout(timeout);
        } else {
            self.poll_readable(timeout)?;
        }
        match self.file.read(buf) {
            Ok(0) if self.kernel_timeout => Err(TransportError::Timeout),
            Ok(0) => Err(TransportError::Disconnected("end of file".into())),
            Ok(n) => Ok(n),
            Err(e) if e.raw_os_error() == Some(libc::ETIMEDOUT) => Err(TransportError::Timeout),
            Err(e) if matches!(e.kind(), IoKind::WouldBlock | IoKind::Interrupted) => {
                Err(TransportError::Timeout)
            }
            Err(e) => Err(io_disconnected("read failed", &e)),
        }
    }

    fn clear_input(&mut self) {
        // A usbtmc device holds no unread reply once a read returned it; a stand-in file might.
        if !self.kernel_timeout {
            let mut buf = [0u8; 256];
            while self.poll_readable(Duration::from_millis(1)).is_ok() {
                if !matches!(self.file.read(&mut buf), Ok(n) if n > 0) {
                    break;
                }
            }
        }
    }

    fn byte_time(&self) -> Duration {
        Duration::ZERO
    }

    fn turnaround(&self) -> Duration {
        Duration::from_millis(100)
    }

    fn describe(&self) -> String {
        format!("usbtmc {}", self.path)
    }
}
