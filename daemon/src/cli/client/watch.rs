//! `shaker watch`: subscribes to the daemon's events and prints each for people (live Γ, drive,
//! step, progress, each trial as a row of the table) or as its JSON line, until the run ends,
//! a count or a timeout.

use std::io::Write;
use std::time::Duration;

use serde_json::Value;

use super::args::WatchArgs;
use super::connection::{Client, body};
use super::print::{TRIAL_HEADER, bar, clock, now_line, outcome_name, progress_line, trial_line};
use crate::service::api_types::{Empty, Request};
use crate::service::types::Event;

/// A trial record without a table row (jobs other than scans): its scalar fields, `key=value`.
fn record_fields(record: &Value) -> String {
    match record.as_object() {
        Some(o) => o
            .iter()
            .filter(|(_, v)| !v.is_array() && !v.is_object())
            .map(|(k, v)| match v.as_f64() {
                Some(x) if v.is_f64() => format!("{k}={x:.4}"),
                _ => format!("{k}={v}"),
            })
            .collect::<Vec<_>>()
            .join(" "),
        None => record.to_string(),
    }
}

/// What `watch` has shown so far (the table's header once, each running trial once).
#[derive(Default)]
struct Shown {
    last_control: Option<std::time::Instant>,
    header: bool,
    now: Option<String>,
}

/// One event for people (None: not shown); live Γ at most 10 times a second, since a terminal
/// cannot show more.
fn describe(ev: &Event, shown: &mut Shown) -> Option<String> {
    let trial = |t: &Option<usize>| t.map_or("-".to_string(), |t| t.to_string());
    match ev {
        Event::Control { update, .. } => {
            if shown
                .last_control
                .is_some_and(|t| t.elapsed() < Duration::from_millis(100))
            {
                return None;
            }
            shown.last_control = Some(std::time::Instant::now());
            Some(format!(
                "t {:>9.2} s  Γ target {:.4} g  measured {:.4} g  drive {:.4} V",
                update.t_s, update.gamma_target_g, update.gamma_measured_g, update.drive_volts
            ))
        }
        Event::Step { step, trial: t, .. } => Some(format!("step {step} (trial {})", trial(t))),
        Event::TrialFinished {
            trial: t,
            total,
            row: Some(row),
            ..
        } => {
            let mut text = String::new();
            if !shown.header {
                shown.header = true;
                text.push_str(TRIAL_HEADER);
                text.push('\n');
            }
            text.push_str(&trial_line(row));
            text.push_str(&format!("   {}", bar(t + 1, *total)));
            Some(text)
        }
        Event::TrialFinished {
            trial: t,
            record,
            total,
            row: None,
            ..
        } => Some(format!(
            "trial {t} done: {}  {}",
            record_fields(record),
            bar(t + 1, *total)
        )),
        Event::Progress { progress: p, .. } => {
            let mut text = Vec::new();
            if !p.resumed_rows.is_empty() {
                text.push(format!(
                    "{} trials of earlier attempts:",
                    p.resumed_rows.len()
                ));
                text.push(TRIAL_HEADER.to_string());
                text.extend(p.resumed_rows.iter().map(trial_line));
                shown.header = false;
            }
            if let Some(now) = now_line(p.trial, p.freq_hz, p.threshold.as_deref(), p.gamma_g)
                && shown.now.as_deref() != Some(now.as_str())
            {
                shown.now = Some(now.clone());
                text.push(format!(
                    "now {now}  {}",
                    progress_line(p.trials_done, p.trials_total, p.mean_trial_s, p.eta_s)
                ));
            }
            (!text.is_empty()).then(|| text.join("\n"))
        }
        Event::RunStarted {
            uid,
            attempt,
            recording,
            resumed_trials,
        } => Some(format!(
            "run {uid} attempt {attempt} started ({resumed_trials} trials already done) → \
             {recording}"
        )),
        Event::RunEnded {
            uid,
            outcome,
            trials,
            reason,
            ..
        } => Some(format!(
            "run {uid} {} after {trials} trials{}",
            outcome_name(*outcome),
            reason
                .as_deref()
                .map(|r| format!(": {r}"))
                .unwrap_or_default()
        )),
        Event::Safety { kind, reason, .. } => Some(format!(
            "SAFETY {} {kind}: {reason}",
            clock(crate::service::types::unix_now_s())
        )),
        Event::Paused { after_trials, .. } => Some(format!("paused after {after_trials} trials")),
        Event::Resumed { .. } => Some("resumed".into()),
        Event::Lagged { missed } => Some(format!("(fell behind: {missed} events missed)")),
        Event::TrialStarted { .. } | Event::QueueChanged { .. } => None,
    }
}

pub(super) fn watch(a: WatchArgs) -> anyhow::Result<()> {
    let mut c = Client::connect(&a.conn)?;
    body::<Empty>(&c.call(&Request::Subscribe)?)?;
    let deadline = a
        .timeout_s
        .map(|s| std::time::Instant::now() + Duration::from_secs_f64(s));
    if deadline.is_some() {
        c.set_read_timeout(Some(Duration::from_millis(200)))?;
    }
    let mut n = 0u64;
    let mut shown = Shown::default();
    loop {
        if deadline.is_some_and(|d| std::time::Instant::now() > d) {
            return Ok(());
        }
        let line = match c.next_line() {
            Ok(Some(v)) => v,
            Ok(None) => return Ok(()),
            Err(e) => {
                let timed_out = e.downcast_ref::<std::io::Error>().is_some_and(|io| {
                    matches!(
                        io.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    )
                });
                if timed_out {
                    continue;
                }
                return Err(e);
            }
        };
        n += 1;
        // An event this client does not know (a newer daemon) is shown raw in JSON mode only.
        let ev: Option<Event> = serde_json::from_value(line.clone()).ok();
        if a.conn.json {
            println!("{line}");
        } else if let Some(text) = ev.as_ref().and_then(|e| describe(e, &mut shown)) {
            println!("{text}");
        }
        let _ = std::io::stdout().flush();
        if a.until_run_end && matches!(ev, Some(Event::RunEnded { .. })) {
            return Ok(());
        }
        if a.count.is_some_and(|c| n >= c) {
            return Ok(());
        }
    }
}
