//! Why a recording failed: the file and what went wrong.

use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum RecorderError {
    #[error("recording {path}: {message}")]
    File { path: PathBuf, message: String },
}

pub(super) fn file_err(path: &Path, e: &dyn std::fmt::Display) -> RecorderError {
    RecorderError::File {
        path: path.to_owned(),
        message: e.to_string(),
    }
}
