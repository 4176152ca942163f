//! Real instruments over serial ports: the SR830 lock-in amplifier, a SCPI function generator
//! (Agilent/Keysight 33220A class) and a serial bead perturber.
//!
//! Each driver sits on a [`link::SerialLink`], which writes one command line, reads one reply line
//! within a timeout, retries a bounded number of times, validates the reply with a pure parser
//! from [`parse`] (so garbage or a line that lost bytes is rejected rather than believed), and
//! reopens the port after a disconnect. Settings are verified by reading them back. All failures
//! are [`SerialError`]s, which map to the shared [`ErrorKind`](crate::ErrorKind) so the control
//! loop can react to the kind. The lock-in reading interface the loop uses is [`lockin`].

pub mod fgen;
pub mod link;
pub mod lockin;
pub mod parse;
pub mod perturber;
pub mod sr830;

pub use fgen::{FunctionGenerator, FunctionGeneratorConfig};
pub use link::{FlowControl, Link, LinkConfig, LinkKind, LinkStats, SerialLink};
pub use lockin::{LockIn, LockInReading};
pub use perturber::{SerialPerturber, SerialPerturberConfig};
pub use sr830::{Sr830, Sr830Config};

use crate::error::{Error, ErrorKind};

/// What went wrong talking to a serial instrument. Every variant names the instrument (and the
/// command, where there is one) so a recorded abort reason says exactly what failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SerialError {
    #[error("{device}: no reply to `{command}` within {timeout_ms} ms after {attempts} attempts")]
    Timeout {
        device: String,
        command: String,
        timeout_ms: u64,
        attempts: u32,
    },
    #[error("{device}: disconnected ({detail})")]
    Disconnected { device: String, detail: String },
    #[error("{device}: invalid reply to `{command}`: {reply:?} ({detail})")]
    InvalidReply {
        device: String,
        command: String,
        reply: String,
        detail: String,
    },
    #[error("{device}: {what} = {value} is outside [{min}, {max}]")]
    OutOfRange {
        device: String,
        what: String,
        value: f64,
        min: f64,
        max: f64,
    },
    #[error("{device}: interlock: {detail}")]
    Interlock { device: String, detail: String },
    #[error("{device}: {detail}")]
    Other { device: String, detail: String },
}

impl Error for SerialError {
    fn kind(&self) -> ErrorKind {
        match self {
            SerialError::Timeout { .. } => ErrorKind::Timeout,
            SerialError::Disconnected { .. } => ErrorKind::Disconnected,
            SerialError::InvalidReply { .. } => ErrorKind::InvalidReply,
            SerialError::OutOfRange { .. } => ErrorKind::OutOfRange,
            SerialError::Interlock { .. } => ErrorKind::Interlock,
            SerialError::Other { .. } => ErrorKind::Other,
        }
    }
}

/// Checks `value` against `[min, max]` before anything is sent to an instrument.
pub(crate) fn check_range(
    device: &str,
    what: &str,
    value: f64,
    min: f64,
    max: f64,
) -> Result<(), SerialError> {
    if value.is_finite() && value >= min && value <= max {
        Ok(())
    } else {
        Err(SerialError::OutOfRange {
            device: device.to_string(),
            what: what.to_string(),
            value,
            min,
            max,
        })
    }
}

/// True if `a` and `b` agree to a relative tolerance `rel` (or an absolute `abs` near zero).
pub(crate) fn close(a: f64, b: f64, rel: f64, abs: f64) -> bool {
    (a - b).abs() <= rel * a.abs().max(b.abs()) + abs
}
