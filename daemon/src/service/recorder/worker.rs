//! The recorder thread: opens, writes, flushes and closes the run's files as the control thread
//! asks, and reports a failed write to the run's flags.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

use super::clock::unix_now_ns;
use super::error::RecorderError;
use super::recording::Recording;
use super::repair::{end_log_ns, repair};
use crate::service::config::RecorderConfig;
use crate::service::guard::RunFlags;
use crate::service::live_view::LiveView;
use crate::service::sink::RecMsg;

/// The recorder thread's body: records until `Shutdown` (or all senders are gone). A failure to
/// write is reported once to `flags` (the guard then stops the drive); the rest of that
/// recording is dropped. `live`: the live view every written message is also served to.
pub fn run(
    rx: Receiver<RecMsg>,
    cfg: RecorderConfig,
    flags: Arc<RunFlags>,
    live: Option<Arc<LiveView>>,
) {
    let flush_every = Duration::from_millis(cfg.flush_ms.max(1));
    let mut open: Option<Recording> = None;
    let mut last_flush = Instant::now();
    let fail = |open: &mut Option<Recording>, e: RecorderError| {
        tracing::error!("{e}; stopping the run");
        flags.recording_failed(e.to_string());
        // The file keeps what reached it; the daemon repairs it at its next start.
        *open = None;
    };
    loop {
        let msg = match rx.recv_timeout(flush_every) {
            Ok(m) => Some(m),
            Err(RecvTimeoutError::Timeout) => None,
            Err(RecvTimeoutError::Disconnected) => Some(RecMsg::Shutdown),
        };
        match msg {
            Some(RecMsg::Open {
                path,
                provenance,
                previous,
                done,
            }) => {
                if let Some(r) = open.take() {
                    let _ = r.finish(&BTreeMap::from([(
                        "outcome".to_string(),
                        "closed by the next run's recording".to_string(),
                    )]));
                }
                // After the previous attempts of the same run (repaired if torn).
                let floor = previous
                    .iter()
                    .filter_map(|p| {
                        if let Err(e) = repair(p, &cfg) {
                            tracing::warn!("{e}");
                        }
                        end_log_ns(p)
                    })
                    .max()
                    .unwrap_or(0);
                let start = unix_now_ns().max(floor.saturating_add(1_000_000));
                let res = Recording::create(&path, &cfg, &provenance, start);
                let reply = match res {
                    Ok(r) => {
                        open = Some(r.with_live_view(live.clone()));
                        Ok(())
                    }
                    Err(e) => {
                        tracing::error!("{e}");
                        Err(e.to_string())
                    }
                };
                let _ = done.send(reply);
            }
            Some(RecMsg::Item(item)) => {
                if let Some(r) = &mut open
                    && let Err(e) = r.write(&item)
                {
                    fail(&mut open, e);
                }
            }
            Some(RecMsg::Close { end, done }) => {
                let res = match open.take() {
                    Some(r) => r.finish(&end).map(|_| ()).map_err(|e| e.to_string()),
                    None => Ok(()),
                };
                if let Err(e) = &res {
                    tracing::error!("{e}");
                }
                if let Some(d) = done {
                    let _ = d.send(res);
                }
            }
            Some(RecMsg::Shutdown) => {
                if let Some(r) = open.take()
                    && let Err(e) = r.finish(&BTreeMap::from([(
                        "outcome".to_string(),
                        "daemon shutdown".to_string(),
                    )]))
                {
                    tracing::error!("{e}");
                }
                return;
            }
            None => {}
        }
        if last_flush.elapsed() >= flush_every {
            if let Some(r) = &mut open
                && let Err(e) = r.flush()
            {
                fail(&mut open, e);
            }
            last_flush = Instant::now();
        }
    }
}
