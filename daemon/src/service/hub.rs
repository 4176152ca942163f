//! The hub: applies each event of the control thread to the shared state (live status, trial
//! counts, the history when a run ends; the queue stops after anything but a clean finish), then
//! publishes it to subscribers.

use std::sync::atomic::Ordering;

use super::api_types::RECENT_TRIALS;
use super::journal::Record;
use super::shared::Shared;
use super::types::{Event, HistoryEntry, Interruption, RunOutcome, SafetyNote, unix_now_s};

impl Shared {
    /// Applies one event from the control thread to the state, then publishes it.
    pub(super) fn apply(&self, e: &Event) {
        let mut s = self.state();
        match e {
            Event::Control { update, .. } => {
                s.live = Some(*update);
                self.control_updates.fetch_add(1, Ordering::Relaxed);
            }
            Event::Step { step, trial, .. } => {
                if let Some(r) = s.running.as_mut() {
                    r.step = Some(step.clone());
                    r.trial = *trial;
                }
                s.status_counter += 1;
            }
            Event::TrialStarted { trial, .. } => {
                if let Some(r) = s.running.as_mut() {
                    r.trial = Some(*trial);
                }
                s.status_counter += 1;
            }
            Event::TrialFinished {
                uid,
                record,
                total,
                row,
                ..
            } => {
                if let Some(q) = s.queue.iter_mut().find(|q| &q.uid == uid) {
                    q.finished_trials.push(record.clone());
                }
                if let Some(r) = s.running.as_mut() {
                    r.trials_done += 1;
                    r.trials_total = *total;
                    if let Some(row) = row {
                        r.recent_trials.push(row.clone());
                        let extra = r.recent_trials.len().saturating_sub(RECENT_TRIALS);
                        r.recent_trials.drain(..extra);
                    }
                }
                s.status_counter += 1;
            }
            Event::Progress { progress: p, .. } => {
                if let Some(r) = s.running.as_mut() {
                    r.freq_hz = p.freq_hz;
                    r.threshold = p.threshold.clone();
                    r.gamma_g = p.gamma_g;
                    if p.trial.is_some() {
                        r.trial = p.trial;
                    }
                    r.trials_total = p.trials_total.or(r.trials_total);
                    r.mean_trial_s = p.mean_trial_s;
                    r.eta_s = p.eta_s;
                    if !p.resumed_rows.is_empty() {
                        let from = p.resumed_rows.len().saturating_sub(RECENT_TRIALS);
                        r.recent_trials = p.resumed_rows[from..].to_vec();
                    }
                }
                s.status_counter += 1;
            }
            Event::Paused { .. } => {
                if let Some(r) = s.running.as_mut() {
                    r.paused = true;
                    r.pause_pending = false;
                }
                s.status_counter += 1;
            }
            Event::Resumed { .. } => {
                if let Some(r) = s.running.as_mut() {
                    r.paused = false;
                }
                s.status_counter += 1;
            }
            Event::Safety {
                kind,
                reason,
                update,
                estop,
                ..
            } => {
                s.last_safety = serde_json::to_value(e).ok();
                s.safety_events.push(SafetyNote {
                    when_unix_s: unix_now_s(),
                    kind: kind.clone(),
                    reason: reason.clone(),
                    update: *update,
                    estop: estop.clone(),
                });
                s.status_counter += 1;
            }
            Event::RunEnded {
                uid,
                attempt,
                outcome,
                reason,
                trials,
                results,
                recorded,
            } => {
                let entry = HistoryEntry {
                    uid: uid.clone(),
                    name: s
                        .running
                        .as_ref()
                        .map(|r| r.name.clone())
                        .unwrap_or_default(),
                    attempt: *attempt,
                    outcome: *outcome,
                    reason: reason.clone(),
                    trials: *trials,
                    // A recording that could not be created is not named.
                    recording: s
                        .running
                        .as_ref()
                        .filter(|_| *recorded)
                        .map(|r| r.recording.clone()),
                    results: results.clone(),
                    ended_unix_s: unix_now_s(),
                    journal: s.running.as_ref().and_then(|r| r.journal.clone()),
                    safety: s.safety_events.clone(),
                };
                if let Err(err) = self.journal(&Record::RunEnd {
                    entry: entry.clone(),
                }) {
                    tracing::error!("journal: {err}");
                }
                match outcome {
                    RunOutcome::Interrupted => {
                        if let Some(q) = s.queue.iter_mut().find(|q| &q.uid == uid) {
                            q.interrupted = Some(Interruption {
                                attempt: *attempt,
                                trial: *trials,
                                reason: reason.clone().unwrap_or_default(),
                            });
                        }
                    }
                    _ => {
                        if let Some(i) = s.queue.iter().position(|q| &q.uid == uid) {
                            let item = s.queue.remove(i);
                            s.ended.insert(uid.clone(), item);
                        }
                    }
                }
                // After anything but a clean finish the queue stops: nothing starts unattended
                // after a fault.
                if *outcome != RunOutcome::Completed {
                    s.queue_started = false;
                }
                s.history.push(entry);
                s.running = None;
                s.live = None;
                s.queue_counter += 1;
                s.history_counter += 1;
                s.status_counter += 1;
            }
            Event::RunStarted { .. } => {
                s.status_counter += 1;
            }
            Event::QueueChanged { .. } | Event::Lagged { .. } => {}
        }
        drop(s);
        if matches!(e, Event::RunEnded { .. }) {
            self.wake.notify_one();
        }
        self.broadcast(e);
    }
}
