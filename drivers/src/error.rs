//! The error kinds every instrument error maps to.

use std::fmt;

/// What went wrong with an instrument, in terms generic code can act on.
///
/// The control loop, for example, aborts on `Disconnected` or `Interlock` at once, but may retry a
/// single `Timeout` inside its staleness budget.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ErrorKind {
    /// The instrument did not answer in time.
    Timeout,
    /// The link to the instrument is gone (cable, port, process).
    Disconnected,
    /// The instrument answered, but not with something we could parse or accept.
    InvalidReply,
    /// A requested setting is outside what the instrument (or the rig's limits) allows.
    OutOfRange,
    /// A hardware or software interlock refuses the operation.
    Interlock,
    /// Anything else.
    Other,
}

impl fmt::Display for ErrorKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let s = match self {
            ErrorKind::Timeout => "timeout",
            ErrorKind::Disconnected => "disconnected",
            ErrorKind::InvalidReply => "invalid reply",
            ErrorKind::OutOfRange => "out of range",
            ErrorKind::Interlock => "interlock",
            ErrorKind::Other => "other",
        };
        f.write_str(s)
    }
}

/// An instrument error: any error type that can say which [`ErrorKind`] it is.
pub trait Error: std::error::Error + Send + Sync + 'static {
    /// The generic kind of this error.
    fn kind(&self) -> ErrorKind;
}

/// A ready-made error for simple implementations: a kind plus a message.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{kind}: {message}")]
pub struct BasicError {
    pub kind: ErrorKind,
    pub message: String,
}

impl BasicError {
    pub fn new(kind: ErrorKind, message: impl Into<String>) -> Self {
        Self {
            kind,
            message: message.into(),
        }
    }
}

impl Error for BasicError {
    fn kind(&self) -> ErrorKind {
        self.kind
    }
}
