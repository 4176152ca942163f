//! The queue: items added (parsed and checked against the limits first), removed, moved, and
//! the head started on the control thread when the queue runs and nothing else does.

use std::collections::BTreeMap;

use serde_json::Value;

use super::api_types::{Moved, NewItem, Queued, Removed, Reply, Running, fail};
use super::journal::Record;
use super::runner::{RunOrder, RunnerCmd};
use super::shared::Shared;
use super::types::{Event, Interruption, QueueItem, RunOutcome, unix_now_s};

fn outcome_word(o: RunOutcome) -> &'static str {
    match o {
        RunOutcome::Completed => "completed",
        RunOutcome::Aborted => "aborted",
        RunOutcome::Failed => "failed",
        RunOutcome::Interrupted => "interrupted",
    }
}

impl Shared {
    pub(super) async fn queue_add(&self, new: NewItem) -> Value {
        if let Some(uid) = &new.resume {
            return self.queue_resume(uid).await;
        }
        // Parsing and the limit check (for a script: the full dry run, up to seconds) run on
        // the blocking pool, so a slow check never holds a reactor thread that status, abort
        // and e-stop requests need.
        let (text, path, safety, parse) = (
            new.protocol_text.clone(),
            new.protocol_path.clone(),
            self.config.safety.clone(),
            self.catalog.parse,
        );
        let checked = tokio::task::spawn_blocking(move || {
            let job = parse(&text, path.as_deref())?;
            job.check_limits(&safety)?;
            Ok::<_, String>(job.kind())
        })
        .await;
        let kind = match checked {
            Ok(Ok(kind)) => kind,
            Ok(Err(e)) => return fail(format!("protocol refused: {e}")),
            Err(e) => return fail(format!("protocol check failed: {e}")),
        };
        let item = QueueItem {
            uid: self.new_uid(),
            name: new.name.unwrap_or_else(|| {
                new.protocol_path
                    .as_deref()
                    .and_then(|p| std::path::Path::new(p).file_stem())
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_else(|| kind.into())
            }),
            protocol_text: new.protocol_text,
            protocol_path: new.protocol_path,
            seed: new.seed.unwrap_or(1),
            submitted_unix_s: unix_now_s(),
            finished_trials: vec![],
            attempts: 0,
            interrupted: None,
        };
        self.enqueue(item, "queued".into())
    }

    /// Journals `item`, appends it to the queue and replies `msg`.
    fn enqueue(&self, item: QueueItem, msg: String) -> Value {
        let mut s = self.state();
        if s.shutting_down {
            return fail("the daemon is shutting down");
        }
        if let Err(e) = self.journal(&Record::QueueAdd { item: item.clone() }) {
            return fail(format!("not queued: {e}"));
        }
        s.ended.remove(&item.uid);
        s.queue.push(item.clone());
        s.queue_counter += 1;
        let qc = s.queue_counter;
        drop(s);
        self.broadcast(&Event::QueueChanged { queue_counter: qc });
        self.wake.notify_one();
        Reply::ok(msg, Queued { item, qsize: qc }).to_value()
    }

    /// `shaker submit --resume UID`: the run `uid` of the history (aborted or failed) queued
    /// again under its uid, with its protocol, its seed and the trials of its trial journal, so
    /// none of them is redone. Refused, saying why, when the run is unknown, queued, completed,
    /// not a scan, or its trial journal is missing, damaged or disagrees with the history.
    async fn queue_resume(&self, uid: &str) -> Value {
        let (mut item, last) = {
            let s = self.state();
            if s.queue.iter().any(|q| q.uid == uid) {
                return fail(format!(
                    "run {uid} is still in the queue: it resumes from its finished trials when                      the queue starts (shaker queue start)"
                ));
            }
            let Some(last) = s.history.iter().rev().find(|h| h.uid == uid).cloned() else {
                return fail(format!(
                    "no run {uid} in the history (shaker history lists the runs)"
                ));
            };
            let Some(item) = s.ended.get(uid).cloned() else {
                return fail(format!("run {uid}: its protocol is not in the journal"));
            };
            (item, last)
        };
        if last.outcome == RunOutcome::Completed {
            return fail(format!("run {uid} completed: nothing to resume"));
        }
        let Some(journal) = last.journal.clone() else {
            return fail(format!("run {uid} has no trial journal to resume from"));
        };
        let (text, path, safety, parse) = (
            item.protocol_text.clone(),
            item.protocol_path.clone(),
            self.config.safety.clone(),
            self.catalog.parse,
        );
        let expected = last.trials;
        let file = journal.clone();
        let checked = tokio::task::spawn_blocking(move || {
            let job = parse(&text, path.as_deref())?;
            if !job.resumable() {
                return Err(format!(
                    "it is a {} run; only scans resume from their trial journal",
                    job.kind()
                ));
            }
            job.check_limits(&safety)?;
            let finished: Vec<Value> = super::trials_file::read(std::path::Path::new(&file))
                .map_err(|e| e.to_string())?;
            if finished.len() != expected {
                return Err(format!(
                    "trial journal {file} holds {} trials, the history {expected}: it was                      changed or cut short since the run",
                    finished.len()
                ));
            }
            job.check_resume(&finished)?;
            Ok::<_, String>(finished)
        })
        .await;
        let finished = match checked {
            Ok(Ok(f)) => f,
            Ok(Err(e)) => return fail(format!("run {uid} cannot resume: {e}")),
            Err(e) => return fail(format!("run {uid}: resume check failed: {e}")),
        };
        let n = finished.len();
        item.finished_trials = finished;
        item.interrupted = Some(Interruption {
            attempt: last.attempt,
            trial: n,
            reason: format!(
                "{} ({}); resumed from {journal}",
                outcome_word(last.outcome),
                last.reason.as_deref().unwrap_or("no reason recorded")
            ),
        });
        self.enqueue(
            item,
            format!("queued {uid} again: resumes after its {n} finished trials"),
        )
    }

    pub(super) fn queue_remove(&self, uid: &str) -> Value {
        let mut s = self.state();
        if s.running.as_ref().is_some_and(|r| r.uid == uid) {
            return fail(format!("item {uid} is running; abort it first"));
        }
        let Some(i) = s.queue.iter().position(|q| q.uid == uid) else {
            return fail(format!("no queued item {uid}"));
        };
        if let Err(e) = self.journal(&Record::QueueRemove { uid: uid.into() }) {
            return fail(format!("not removed: {e}"));
        }
        let item = s.queue.remove(i);
        s.queue_counter += 1;
        let qc = s.queue_counter;
        drop(s);
        self.broadcast(&Event::QueueChanged { queue_counter: qc });
        Reply::ok("removed", Removed { item }).to_value()
    }

    pub(super) fn queue_move(&self, uid: &str, pos: usize) -> Value {
        let mut s = self.state();
        let running = s.running.as_ref().map(|r| r.uid.clone());
        if running.as_deref() == Some(uid) {
            return fail(format!("item {uid} is running and cannot move"));
        }
        let Some(i) = s.queue.iter().position(|q| q.uid == uid) else {
            return fail(format!("no queued item {uid}"));
        };
        // Nothing moves ahead of the running item (it is at the head).
        let first = usize::from(running.is_some());
        let pos = pos.max(first).min(s.queue.len() - 1);
        if let Err(e) = self.journal(&Record::QueueMove {
            uid: uid.into(),
            pos,
        }) {
            return fail(format!("not moved: {e}"));
        }
        let item = s.queue.remove(i);
        s.queue.insert(pos, item);
        s.queue_counter += 1;
        let qc = s.queue_counter;
        drop(s);
        self.broadcast(&Event::QueueChanged { queue_counter: qc });
        Reply::ok(format!("moved to {pos}"), Moved { pos }).to_value()
    }

    /// Starts the head of the queue if the queue is started and nothing runs.
    pub(super) fn try_start(&self) {
        let mut s = self.state();
        if !s.queue_started || s.running.is_some() || s.shutting_down {
            return;
        }
        let Some(item) = s.queue.first().cloned() else {
            return;
        };
        let attempt = item.attempts + 1;
        let recording = self
            .config
            .runs_dir()
            .join(format!("{}-a{attempt}.mcap", item.uid));
        let rec_str = recording.to_string_lossy().into_owned();
        let trials_file = super::trials_file::path_for(&self.config.runs_dir(), &item.uid);
        if let Err(e) = self.journal(&Record::RunStart {
            uid: item.uid.clone(),
            attempt,
            recording: rec_str.clone(),
        }) {
            tracing::error!("cannot start {}: {e}", item.uid);
            s.queue_started = false;
            return;
        }
        s.queue[0].attempts = attempt;
        s.running = Some(Running {
            uid: item.uid.clone(),
            name: item.name.clone(),
            attempt,
            recording: rec_str,
            step: None,
            trial: None,
            trials_done: item.finished_trials.len(),
            trials_total: None,
            pause_pending: false,
            paused: false,
            abort_pending: false,
            journal: Some(trials_file.to_string_lossy().into_owned()),
            freq_hz: None,
            threshold: None,
            gamma_g: None,
            mean_trial_s: None,
            eta_s: None,
            recent_trials: vec![],
        });
        // A new run starts with a clean slate: the previous run's safety actions are in its
        // history entry and its recording.
        s.last_safety = None;
        s.safety_events.clear();
        s.status_counter += 1;
        self.flags.reset();
        let mut provenance = BTreeMap::new();
        provenance.insert("config".into(), self.config_text.clone());
        provenance.insert("protocol".into(), item.protocol_text.clone());
        provenance.insert(
            "protocol_path".into(),
            item.protocol_path.clone().unwrap_or_default(),
        );
        provenance.insert("seed".into(), item.seed.to_string());
        provenance.insert("shaker_version".into(), env!("CARGO_PKG_VERSION").into());
        provenance.insert("run_uid".into(), item.uid.clone());
        provenance.insert("attempt".into(), attempt.to_string());
        provenance.insert(
            "resumed_trials".into(),
            item.finished_trials.len().to_string(),
        );
        if let Some(int) = &item.interrupted {
            provenance.insert(
                "resumes_after".into(),
                format!(
                    "attempt {} interrupted at trial {}: {}",
                    int.attempt, int.trial, int.reason
                ),
            );
        }
        let previous_recordings = s
            .history
            .iter()
            .filter(|h| h.uid == item.uid)
            .filter_map(|h| h.recording.as_ref().map(std::path::PathBuf::from))
            .collect();
        let order = RunOrder {
            item,
            attempt,
            recording,
            trials_file,
            previous_recordings,
            provenance,
        };
        let tx = self.runner.lock().unwrap_or_else(|p| p.into_inner());
        if tx.send(RunnerCmd::Run(Box::new(order))).is_err() {
            tracing::error!("control thread is gone; queue stopped");
            s.running = None;
            s.queue_started = false;
        }
    }
}
