//! A run's trial journal: its finished trials over all attempts, one JSON line each, as the
//! protocol records them (for a scan the [`TrialRecord`](shaker_protocols::scan::TrialRecord)s of
//! `shaker scan --journal`), in `runs/<uid>.trials.jsonl`.
//!
//! Each attempt rewrites the file (atomically) with the trials finished before it, then appends
//! every trial as it finishes (synced before the run moves on). The history names the file, and
//! `shaker submit --resume UID` queues the run again from it, so an aborted scan redoes none of
//! its finished trials. The daemon's own journal ([`super::journal`]) stays the record a crashed
//! daemon recovers from.

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;
use serde_json::Value;

/// Why a trial journal could not be read.
#[derive(Debug, thiserror::Error)]
pub enum TrialsFileError {
    #[error("trial journal {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("trial journal {path}:{line}: bad trial record: {message}")]
    Damaged {
        path: PathBuf,
        line: usize,
        message: String,
    },
}

/// The trial journal of run `uid` in `runs_dir`.
pub fn path_for(runs_dir: &Path, uid: &str) -> PathBuf {
    runs_dir.join(format!("{uid}.trials.jsonl"))
}

/// Reads a trial journal, one record per line. A torn last line (the writer died mid-line) is
/// dropped; a bad line anywhere else is an error naming it, since dropping a trial silently
/// would make a resumed run redo or lose it.
pub fn read<T: DeserializeOwned>(path: &Path) -> Result<Vec<T>, TrialsFileError> {
    let text = std::fs::read_to_string(path).map_err(|source| TrialsFileError::Io {
        path: path.to_owned(),
        source,
    })?;
    let lines: Vec<&str> = text.lines().collect();
    let mut out = Vec::with_capacity(lines.len());
    for (i, line) in lines.iter().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        match serde_json::from_str(line) {
            Ok(t) => out.push(t),
            Err(_) if i + 1 == lines.len() && !text.ends_with('\n') => break,
            Err(e) => {
                return Err(TrialsFileError::Damaged {
                    path: path.to_owned(),
                    line: i + 1,
                    message: e.to_string(),
                });
            }
        }
    }
    Ok(out)
}

/// The append side of a run's trial journal.
#[derive(Debug)]
pub struct TrialsFile {
    path: PathBuf,
    file: File,
}

impl TrialsFile {
    /// Starts an attempt: the file holds exactly `finished` (written to a temporary file and
    /// renamed over it), then is opened for appending.
    pub fn start(path: &Path, finished: &[Value]) -> Result<Self, String> {
        let err = |what: &str, e: &dyn std::fmt::Display| {
            format!("trial journal {}: {what}: {e}", path.display())
        };
        let mut text = Vec::new();
        for v in finished {
            serde_json::to_writer(&mut text, v).map_err(|e| err("encoding", &e))?;
            text.push(b'\n');
        }
        let tmp = path.with_extension("jsonl.tmp");
        let mut f = File::create(&tmp).map_err(|e| err("creating", &e))?;
        f.write_all(&text)
            .and_then(|()| f.sync_data())
            .map_err(|e| err("writing", &e))?;
        std::fs::rename(&tmp, path).map_err(|e| err("renaming", &e))?;
        let file = OpenOptions::new()
            .append(true)
            .open(path)
            .map_err(|e| err("opening", &e))?;
        Ok(Self {
            path: path.to_owned(),
            file,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Appends one trial and waits until it is on disk.
    pub fn append(&mut self, record: &Value) -> Result<(), String> {
        let mut line = serde_json::to_vec(record).map_err(|e| e.to_string())?;
        line.push(b'\n');
        // One write per record, so a crash tears at most the last line.
        self.file
            .write_all(&line)
            .and_then(|()| self.file.sync_data())
            .map_err(|e| format!("trial journal {}: {e}", self.path.display()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn an_attempt_rewrites_the_file_then_appends_and_a_torn_last_line_is_dropped() {
        let dir = tempfile::tempdir().unwrap();
        let p = path_for(dir.path(), "u1");
        std::fs::write(&p, "stale\n").unwrap();
        let mut f = TrialsFile::start(&p, &[json!({"i": 0})]).unwrap();
        f.append(&json!({"i": 1})).unwrap();
        let back: Vec<Value> = read(&p).unwrap();
        assert_eq!(back, [json!({"i": 0}), json!({"i": 1})]);
        // A crash mid-line: dropped. The same damage before the last line: an error naming it.
        std::fs::OpenOptions::new()
            .append(true)
            .open(&p)
            .unwrap()
            .write_all(b"{\"i\": 2")
            .unwrap();
        assert_eq!(read::<Value>(&p).unwrap().len(), 2);
        std::fs::write(&p, "{\"i\": 0}\n{\"i\": \n{\"i\": 2}\n").unwrap();
        let e = read::<Value>(&p).unwrap_err().to_string();
        assert!(e.contains(":2:") && e.contains("bad trial record"), "{e}");
        // A last line that is whole (it ends in a newline) but bad is damage too.
        std::fs::write(&p, "{\"i\": 0}\nnot json\n").unwrap();
        assert!(read::<Value>(&p).is_err());
        let missing = read::<Value>(&dir.path().join("none.jsonl")).unwrap_err();
        assert!(missing.to_string().contains("none.jsonl"), "{missing}");
    }
}
