//! What went wrong talking to a serial instrument, and the checks that say so before and after
//! a command: a setting outside its range, a read-back that disagrees with what was set.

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
