//! The journal: an append-only file of JSON lines, one fsync per record.
//!
//! Everything that must survive a crash goes here: queue changes, the start and end of every
//! attempt, and every finished trial. On start the daemon replays it to rebuild the queue and the
//! history; an attempt that started but never ended was cut off (crash, kill -9), so its item is
//! marked interrupted and keeps its finished trials, and a resumed run redoes none of them. A torn
//! last line (the process died mid-write) is ignored; damage anywhere else is an error, because
//! silently dropping a record could make a run redo or lose trials.

use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::types::AuditEntry;
use super::types::{HistoryEntry, Interruption, QueueItem, RunOutcome, unix_now_s};

#[derive(Debug, thiserror::Error)]
pub enum JournalError {
    #[error("journal {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("journal {path}:{line}: damaged record: {message}")]
    Damaged {
        path: PathBuf,
        line: usize,
        message: String,
    },
}

/// One journal record.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(tag = "rec", rename_all = "snake_case")]
pub enum Record {
    QueueAdd {
        item: QueueItem,
    },
    QueueRemove {
        uid: String,
    },
    QueueMove {
        uid: String,
        pos: usize,
    },
    RunStart {
        uid: String,
        attempt: u32,
        recording: String,
    },
    /// A trial began (so a crash can name the one it interrupted).
    TrialStart {
        uid: String,
        trial: usize,
    },
    /// A trial finished; `record` is the protocol's own trial record, given back on resume.
    Trial {
        uid: String,
        trial: usize,
        record: Value,
    },
    RunEnd {
        entry: HistoryEntry,
    },
    /// A request accepted or refused (who, from where, what, when).
    Audit {
        entry: AuditEntry,
    },
}

/// The append side of the journal.
#[derive(Debug)]
pub struct Journal {
    path: PathBuf,
    file: File,
}

/// What replaying the journal rebuilt.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct Replayed {
    pub queue: Vec<QueueItem>,
    pub history: Vec<HistoryEntry>,
    /// Attempts that were cut off by a crash (already marked in `queue` and `history`).
    pub interrupted: Vec<String>,
    /// The audit trail's last [`super::types::AUDIT_KEPT`] entries.
    pub audit: Vec<AuditEntry>,
    /// Items whose run ended and left the queue, by uid (`shaker submit --resume` queues them
    /// again).
    pub ended: std::collections::BTreeMap<String, QueueItem>,
}

impl Journal {
    /// Opens (creating) the journal for appending.
    pub fn open(path: &Path) -> Result<Self, JournalError> {
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(|source| JournalError::Io {
                path: path.to_owned(),
                source,
            })?;
        Ok(Self {
            path: path.to_owned(),
            file,
        })
    }

    /// Appends one record and waits until it is on disk.
    pub fn append(&mut self, rec: &Record) -> Result<(), JournalError> {
        let io = |source| JournalError::Io {
            path: self.path.clone(),
            source,
        };
        let mut line = serde_json::to_vec(rec).map_err(|e| io(std::io::Error::other(e)))?;
        line.push(b'\n');
        // One write call per record, so a crash tears at most the last line.
        self.file.write_all(&line).map_err(io)?;
        self.file.sync_data().map_err(io)?;
        Ok(())
    }

    /// Reads the journal and rebuilds queue and history. A missing file is an empty journal.
    pub fn replay(path: &Path) -> Result<Replayed, JournalError> {
        let file = match File::open(path) {
            Ok(f) => f,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Replayed::default()),
            Err(source) => {
                return Err(JournalError::Io {
                    path: path.to_owned(),
                    source,
                });
            }
        };
        let lines: Vec<String> = BufReader::new(file)
            .lines()
            .collect::<Result<_, _>>()
            .map_err(|source| JournalError::Io {
                path: path.to_owned(),
                source,
            })?;
        let mut records = Vec::with_capacity(lines.len());
        for (i, line) in lines.iter().enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            match serde_json::from_str::<Record>(line) {
                Ok(r) => records.push(r),
                // A torn final line: the daemon died while writing it, so it was never acted on.
                Err(_) if i + 1 == lines.len() => {
                    tracing::warn!("journal {}: ignoring torn last line", path.display());
                }
                Err(e) => {
                    return Err(JournalError::Damaged {
                        path: path.to_owned(),
                        line: i + 1,
                        message: e.to_string(),
                    });
                }
            }
        }
        Ok(replay_records(records))
    }
}

/// Rebuilds state from records (pure, for tests).
pub fn replay_records(records: Vec<Record>) -> Replayed {
    let mut out = Replayed::default();
    // Per uid: the attempt running (attempt number, recording, current trial).
    let mut running: Vec<(String, u32, String, usize)> = Vec::new();
    for rec in records {
        match rec {
            Record::QueueAdd { item } => {
                // A resumed run (`shaker submit --resume`) is queued again under its uid.
                out.ended.remove(&item.uid);
                out.queue.push(item);
            }
            Record::QueueRemove { uid } => out.queue.retain(|q| q.uid != uid),
            Record::QueueMove { uid, pos } => {
                if let Some(i) = out.queue.iter().position(|q| q.uid == uid) {
                    let item = out.queue.remove(i);
                    let pos = pos.min(out.queue.len());
                    out.queue.insert(pos, item);
                }
            }
            Record::RunStart {
                uid,
                attempt,
                recording,
            } => {
                if let Some(q) = out.queue.iter_mut().find(|q| q.uid == uid) {
                    q.attempts = attempt;
                }
                let trial = out
                    .queue
                    .iter()
                    .find(|q| q.uid == uid)
                    .map(|q| q.finished_trials.len())
                    .unwrap_or(0);
                running.retain(|r| r.0 != uid);
                running.push((uid, attempt, recording, trial));
            }
            Record::TrialStart { uid, trial } => {
                if let Some(r) = running.iter_mut().find(|r| r.0 == uid) {
                    r.3 = trial;
                }
            }
            Record::Trial { uid, trial, record } => {
                if let Some(q) = out.queue.iter_mut().find(|q| q.uid == uid) {
                    // Trials are journaled in order; a duplicate index is never appended twice.
                    if q.finished_trials.len() == trial {
                        q.finished_trials.push(record);
                    }
                }
                if let Some(r) = running.iter_mut().find(|r| r.0 == uid) {
                    r.3 = trial + 1;
                }
            }
            Record::RunEnd { entry } => {
                running.retain(|r| r.0 != entry.uid);
                if entry.outcome == RunOutcome::Interrupted {
                    if let Some(q) = out.queue.iter_mut().find(|q| q.uid == entry.uid) {
                        q.interrupted = Some(Interruption {
                            attempt: entry.attempt,
                            trial: entry.trials,
                            reason: entry.reason.clone().unwrap_or_default(),
                        });
                    }
                } else if let Some(i) = out.queue.iter().position(|q| q.uid == entry.uid) {
                    let item = out.queue.remove(i);
                    out.ended.insert(entry.uid.clone(), item);
                }
                out.history.push(entry);
            }
            Record::Audit { entry } => {
                out.audit.push(entry);
                if out.audit.len() >= 2 * super::types::AUDIT_KEPT {
                    out.audit.drain(..super::types::AUDIT_KEPT);
                }
            }
        }
    }
    let extra = out.audit.len().saturating_sub(super::types::AUDIT_KEPT);
    out.audit.drain(..extra);
    // Attempts with no end: the daemon died during them.
    for (uid, attempt, recording, trial) in running {
        if let Some(q) = out.queue.iter_mut().find(|q| q.uid == uid) {
            let reason = format!("daemon stopped (crash or kill) during trial {trial}");
            q.interrupted = Some(Interruption {
                attempt,
                trial,
                reason: reason.clone(),
            });
            out.history.push(HistoryEntry {
                uid: uid.clone(),
                name: q.name.clone(),
                attempt,
                outcome: RunOutcome::Interrupted,
                reason: Some(reason),
                trials: q.finished_trials.len(),
                journal: std::path::Path::new(&recording).parent().map(|runs| {
                    super::trials_file::path_for(runs, &uid)
                        .to_string_lossy()
                        .into_owned()
                }),
                recording: Some(recording),
                results: Value::Null,
                ended_unix_s: unix_now_s(),
                safety: vec![],
            });
            out.interrupted.push(uid);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn item(uid: &str) -> QueueItem {
        QueueItem {
            uid: uid.into(),
            name: uid.into(),
            protocol_text: String::new(),
            protocol_path: None,
            seed: 1,
            submitted_unix_s: 0.0,
            finished_trials: vec![],
            attempts: 0,
            interrupted: None,
        }
    }

    #[test]
    fn crash_mid_run_keeps_finished_trials_and_marks_the_interrupted_one() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("j.jsonl");
        let mut j = Journal::open(&path).unwrap();
        for r in [
            Record::QueueAdd { item: item("a") },
            Record::QueueAdd { item: item("b") },
            Record::QueueMove {
                uid: "b".into(),
                pos: 0,
            },
            Record::RunStart {
                uid: "b".into(),
                attempt: 1,
                recording: "r.mcap".into(),
            },
            Record::TrialStart {
                uid: "b".into(),
                trial: 0,
            },
            Record::Trial {
                uid: "b".into(),
                trial: 0,
                record: serde_json::json!({"g": 0.5}),
            },
            Record::TrialStart {
                uid: "b".into(),
                trial: 1,
            },
        ] {
            j.append(&r).unwrap();
        }
        // A torn last line, as after kill -9 during a write.
        std::fs::OpenOptions::new()
            .append(true)
            .open(&path)
            .unwrap()
            .write_all(b"{\"rec\":\"tri")
            .unwrap();
        let r = Journal::replay(&path).unwrap();
        assert_eq!(
            r.queue.iter().map(|q| q.uid.as_str()).collect::<Vec<_>>(),
            ["b", "a"]
        );
        assert_eq!(r.queue[0].finished_trials.len(), 1);
        let int = r.queue[0].interrupted.as_ref().unwrap();
        assert_eq!((int.attempt, int.trial), (1, 1));
        assert_eq!(r.history.len(), 1);
        assert_eq!(r.history[0].outcome, RunOutcome::Interrupted);
        assert_eq!(r.interrupted, ["b"]);
    }

    #[test]
    fn damage_before_the_last_line_is_an_error_naming_the_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("j.jsonl");
        let mut j = Journal::open(&path).unwrap();
        j.append(&Record::QueueAdd { item: item("a") }).unwrap();
        drop(j);
        let mut f = std::fs::OpenOptions::new()
            .append(true)
            .open(&path)
            .unwrap();
        f.write_all(b"garbage\n").unwrap();
        drop(f);
        let mut j = Journal::open(&path).unwrap();
        j.append(&Record::QueueRemove { uid: "a".into() }).unwrap();
        let e = Journal::replay(&path).unwrap_err().to_string();
        assert!(e.contains(":2:"), "{e}");
    }

    #[test]
    fn completed_runs_leave_the_queue() {
        let mut entry = HistoryEntry {
            uid: "a".into(),
            name: "a".into(),
            attempt: 1,
            outcome: RunOutcome::Completed,
            reason: None,
            trials: 0,
            recording: None,
            results: Value::Null,
            ended_unix_s: 0.0,
            journal: None,
            safety: vec![],
        };
        let r = replay_records(vec![
            Record::QueueAdd { item: item("a") },
            Record::RunEnd {
                entry: entry.clone(),
            },
        ]);
        assert!(r.queue.is_empty());
        assert!(r.ended.contains_key("a"), "kept for a resume");
        entry.outcome = RunOutcome::Interrupted;
        let r = replay_records(vec![
            Record::QueueAdd { item: item("a") },
            Record::RunEnd { entry },
        ]);
        assert_eq!(r.queue.len(), 1);
        assert!(r.queue[0].interrupted.is_some());
    }
}
