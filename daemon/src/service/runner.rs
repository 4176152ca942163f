//! The control thread: runs one queue item at a time, off the tokio reactor.
//!
//! For each run it opens the recording, builds the job's context, runs the job (resuming from the
//! journaled trials), classifies how it ended, finalises the recording and reports the end to the
//! hub. An interlock with `interlock_action = "pause"` pauses the run instead of aborting it: the
//! interrupted trial is dropped, and on resume the job restarts from the finished trials.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use serde_json::Value;

use super::config::{Config, InterlockAction};
use super::guard::{RunFlags, Stop};
use super::job::JobCatalog;
use super::journal::Journal;
use super::run_ctx::{JobError, RunCtx};
use super::sink::{RecItem, RecMsg, Sink};
use super::trials_file::TrialsFile;
use super::types::{Event, QueueItem, RunOutcome};
use super::watchdog::Heartbeat;

/// What the queue manager sends to the control thread.
#[derive(Debug)]
pub enum RunnerCmd {
    Run(Box<RunOrder>),
    Exit,
}

/// One attempt at one queue item.
#[derive(Debug)]
pub struct RunOrder {
    pub item: QueueItem,
    pub attempt: u32,
    pub recording: PathBuf,
    /// The run's trial journal ([`super::trials_file`]).
    pub trials_file: PathBuf,
    /// The recordings of the item's earlier attempts (the time base continues after them).
    pub previous_recordings: Vec<PathBuf>,
    pub provenance: BTreeMap<String, String>,
}

/// How long the control thread waits for the recorder to create a run's file.
const OPEN_WAIT: Duration = Duration::from_secs(30);

/// What the control thread holds for its whole life.
pub struct RunnerCtx {
    pub config: Arc<Config>,
    pub flags: Arc<RunFlags>,
    pub heartbeat: Arc<Heartbeat>,
    pub journal: Arc<Mutex<Journal>>,
    pub hub: tokio::sync::mpsc::UnboundedSender<Event>,
    pub rec: std::sync::mpsc::Sender<RecMsg>,
    /// How protocol files become jobs.
    pub catalog: JobCatalog,
}

/// The control thread's body.
pub fn run(rx: std::sync::mpsc::Receiver<RunnerCmd>, ctx: RunnerCtx) {
    while let Ok(cmd) = rx.recv() {
        match cmd {
            RunnerCmd::Run(order) => run_one(&ctx, *order),
            RunnerCmd::Exit => return,
        }
    }
}

/// Creates the attempt's recording (its header written), or says why it could not.
fn open_recording(ctx: &RunnerCtx, order: &RunOrder) -> Result<(), String> {
    let (open_tx, open_rx) = std::sync::mpsc::channel();
    let _ = ctx.rec.send(RecMsg::Open {
        path: order.recording.clone(),
        provenance: order.provenance.clone(),
        previous: order.previous_recordings.clone(),
        done: open_tx,
    });
    match open_rx.recv_timeout(OPEN_WAIT) {
        Ok(r) => r,
        Err(_) => Err(format!(
            "recording {}: the recorder did not answer within {OPEN_WAIT:?}",
            order.recording.display()
        )),
    }
}

fn run_one(ctx: &RunnerCtx, order: RunOrder) {
    let uid = order.item.uid.clone();
    let sink = Sink::new(uid.clone(), ctx.hub.clone(), ctx.rec.clone());
    // No run without its trial journal and its recording: both files are created (the
    // recording's header written) before anything moves; if that fails the run ends here with
    // the drive never on.
    let started = TrialsFile::start(&order.trials_file, &order.item.finished_trials)
        .and_then(|t| open_recording(ctx, &order).map(|()| t));
    let trials = match started {
        Ok(t) => t,
        Err(e) => {
            let reason = format!("{e}; the run did not start (drive stayed 0)");
            sink.publish(Event::Safety {
                uid: Some(uid.clone()),
                kind: "recording_failed".into(),
                reason: reason.clone(),
                update: None,
                estop: None,
            });
            let _ = ctx.hub.send(Event::RunEnded {
                uid,
                attempt: order.attempt,
                outcome: RunOutcome::Failed,
                reason: Some(reason),
                trials: order.item.finished_trials.len(),
                results: Value::Null,
                recorded: false,
            });
            return;
        }
    };
    sink.event(Event::RunStarted {
        uid: uid.clone(),
        attempt: order.attempt,
        recording: order.recording.to_string_lossy().into_owned(),
        resumed_trials: order.item.finished_trials.len(),
    });
    let mut rc = RunCtx::new(
        uid.clone(),
        order.attempt,
        order.item.seed,
        ctx.config.clone(),
        sink.clone(),
        ctx.flags.clone(),
        ctx.heartbeat.clone(),
        ctx.journal.clone(),
        order.item.finished_trials.clone(),
    )
    .with_trials_file(trials);
    let result = match (ctx.catalog.parse)(
        &order.item.protocol_text,
        order.item.protocol_path.as_deref(),
    ) {
        Err(e) => Err(JobError::Failed(e)),
        Ok(p) => loop {
            let r = p.run(&mut rc);
            ctx.heartbeat.disarm();
            match r {
                Err(JobError::Stopped(Stop::Interlock(reason)))
                    if ctx.config.safety.interlock_action == InterlockAction::Pause =>
                {
                    // Wait for a resume (or an abort) and restart from the finished trials.
                    // The safe point publishes the pause and waits there.
                    ctx.flags.pause.store(true, Ordering::SeqCst);
                    tracing::warn!("run {uid} paused by interlock: {reason}");
                    if let Err(e) = rc.safe_point() {
                        break Err(e);
                    }
                }
                other => break other,
            }
        },
    };
    let trials = rc.finished().len();
    let (outcome, reason, results) = match result {
        Ok(v) => (RunOutcome::Completed, None, v),
        Err(JobError::Stopped(Stop::Shutdown)) => (
            RunOutcome::Interrupted,
            Some(format!(
                "daemon shutdown (signal) during trial {trials}; resumes from there"
            )),
            Value::Null,
        ),
        Err(JobError::Stopped(s)) => (RunOutcome::Aborted, Some(s.reason()), Value::Null),
        Err(JobError::Failed(e)) => (RunOutcome::Failed, Some(e), Value::Null),
    };
    if !results.is_null() {
        sink.record(RecItem::ScanResult(results.clone()));
    }
    let mut end = BTreeMap::new();
    end.insert("outcome".into(), format!("{outcome:?}").to_lowercase());
    end.insert("reason".into(), reason.clone().unwrap_or_default());
    end.insert("trials".into(), trials.to_string());
    let (done_tx, done_rx) = std::sync::mpsc::channel();
    let _ = ctx.rec.send(RecMsg::Close {
        end,
        done: Some(done_tx),
    });
    if let Ok(Err(e)) = done_rx.recv_timeout(Duration::from_secs(30)) {
        tracing::error!("recording of {uid} not finalised: {e}");
    }
    let _ = ctx.hub.send(Event::RunEnded {
        uid,
        attempt: order.attempt,
        outcome,
        reason,
        trials,
        results,
        recorded: true,
    });
}
