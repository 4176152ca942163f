//! What the queue runs: the [`Job`] trait, its errors, and the [`JobCatalog`] the service is
//! started with.
//!
//! The service knows jobs only through this trait: it parses a submitted protocol file with the
//! catalog's parser (which concrete jobs exist, and how a file names its kind, is the business
//! of `crate::jobs`), checks it against the shaker's limits before anything moves, and runs it
//! on the control thread with a [`RunCtx`](super::run_ctx::RunCtx).

use serde_json::Value;

use super::config::{BackendConfig, SafetyConfig};
use super::run_ctx::{JobError, RunCtx};

/// A parsed protocol file, ready to run.
pub trait Job: std::fmt::Debug {
    /// The protocol kind (`hold`, `steps`, `scan`, `front`, `script`).
    fn kind(&self) -> &'static str;
    /// Checks the protocol against the shaker's limits before anything moves.
    fn check_limits(&self, safety: &SafetyConfig) -> Result<(), String>;
    /// Number of trials, if known in advance.
    fn total_trials(&self) -> Option<usize> {
        None
    }
    /// Whether an aborted run of this job can resume from its trial journal (`shaker submit
    /// --resume`): the job rebuilds its state from the finished trials alone.
    fn resumable(&self) -> bool {
        false
    }
    /// Checks the trials of the trial journal a resumed run would start from.
    fn check_resume(&self, finished: &[Value]) -> Result<(), String> {
        let _ = finished;
        Ok(())
    }
    /// Runs (or resumes, from `ctx.finished()`) the job; returns its results.
    fn run(&self, ctx: &mut RunCtx) -> Result<Value, JobError>;
}

/// Parses a protocol file's text (`path` names it in errors and tells its type).
pub type ParseJob = fn(text: &str, path: Option<&str>) -> Result<Box<dyn Job>, String>;

/// Switches the backend's drive off (at daemon start, before anything else moves).
pub type DriveOff = fn(backend: &BackendConfig) -> Result<(), String>;

/// What the service needs from the jobs and rigs it does not know: how to parse a protocol
/// file, and how to switch a backend's drive off.
#[derive(Debug, Clone, Copy)]
pub struct JobCatalog {
    pub parse: ParseJob,
    pub drive_off: DriveOff,
}
