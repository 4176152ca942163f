//! What the client prints for people: the status, the queue, the history and the audit trail,
//! and the pieces `watch` shares with them (the trial table, progress bar, durations, clock).

use crate::service::api_types::{Audit, History, Queue, Status};
use crate::service::types::{RunOutcome, SafetyNote, TrialRow};

pub(super) fn outcome_name(o: RunOutcome) -> &'static str {
    match o {
        RunOutcome::Completed => "completed",
        RunOutcome::Aborted => "aborted",
        RunOutcome::Failed => "failed",
        RunOutcome::Interrupted => "interrupted",
    }
}

/// A duration for people: `4.2 s`, `42 s`, `3 min 05 s`, `2 h 07 min`.
fn duration(s: f64) -> String {
    if !s.is_finite() || s < 0.0 {
        return "-".into();
    }
    if s < 10.0 {
        return format!("{s:.1} s");
    }
    let t = s.round() as u64;
    match t {
        0..60 => format!("{t} s"),
        60..3600 => format!("{} min {:02} s", t / 60, t % 60),
        _ => format!("{} h {:02} min", t / 3600, (t % 3600) / 60),
    }
}

/// Wall time of day (UTC) of a Unix time, `HH:MM:SS`.
pub(super) fn clock(unix_s: f64) -> String {
    let t = unix_s.max(0.0) as u64 % 86_400;
    format!("{:02}:{:02}:{:02} UTC", t / 3600, (t % 3600) / 60, t % 60)
}

/// One safety action: when, what, why.
fn safety_line(n: &SafetyNote) -> String {
    format!("{} {}: {}", clock(n.when_unix_s), n.kind, n.reason)
}

/// The header of the trial table.
pub(super) const TRIAL_HEADER: &str =
    "  trial   f (Hz)  threshold   Γ (g)   outcome            decided by   time";

/// One row of the trial table.
pub(super) fn trial_line(r: &TrialRow) -> String {
    let opt = |v: Option<f64>, p: usize| v.map_or("-".to_string(), |x| format!("{x:.p$}"));
    let decided = match (&r.decided_by, r.truth_disagrees) {
        (Some(d), true) => format!("{d} (truth disagrees)"),
        (Some(d), false) => d.clone(),
        (None, _) => "-".into(),
    };
    format!(
        "  {:>5}   {:>6}  {:<9}  {:>6}   {:<17}  {:<11}  {}",
        r.trial,
        opt(r.freq_hz, 1),
        r.threshold.as_deref().unwrap_or("-"),
        opt(r.gamma_g, 4),
        r.outcome,
        decided,
        r.duration_s.map_or("-".into(), duration)
    )
}

/// Trials done of the expected total, the mean trial time and the ETA.
pub(super) fn progress_line(
    done: usize,
    total: Option<usize>,
    mean_s: Option<f64>,
    eta_s: Option<f64>,
) -> String {
    let mut t = bar(done, total);
    if let Some(m) = mean_s {
        t.push_str(&format!("  {} per trial", duration(m)));
    }
    if let Some(e) = eta_s {
        t.push_str(&format!("  ETA {}", duration(e)));
    }
    t
}

/// What runs now: frequency, threshold and Γ of the trial.
pub(super) fn now_line(
    trial: Option<usize>,
    freq_hz: Option<f64>,
    threshold: Option<&str>,
    gamma_g: Option<f64>,
) -> Option<String> {
    let f = freq_hz?;
    let mut t = format!(
        "trial {} at {f} Hz: {}",
        trial.map_or("-".to_string(), |t| t.to_string()),
        threshold.unwrap_or("-")
    );
    if let Some(g) = gamma_g {
        t.push_str(&format!(" at Γ = {g:.4} g"));
    }
    Some(t)
}

pub(super) fn print_status(s: &Status) {
    let f = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.4}"));
    println!(
        "state {}  queue {} item(s) ({})",
        s.manager_state.name(),
        s.items_in_queue,
        if s.queue_started {
            "started"
        } else {
            "stopped"
        }
    );
    if let Some(r) = &s.run {
        println!(
            "run {} ({}) attempt {}  step {}  trial {}  done {}",
            r.uid,
            r.name,
            r.attempt,
            r.step.as_deref().unwrap_or("-"),
            r.trial.map_or("-".to_string(), |t| t.to_string()),
            r.trials_done
        );
        if let Some(now) = now_line(r.trial, r.freq_hz, r.threshold.as_deref(), r.gamma_g) {
            println!("now {now}");
        }
        println!(
            "progress {}",
            progress_line(r.trials_done, r.trials_total, r.mean_trial_s, r.eta_s)
        );
        if !r.recent_trials.is_empty() {
            println!("{TRIAL_HEADER}");
            for t in &r.recent_trials {
                println!("{}", trial_line(t));
            }
        }
    }
    println!(
        "Γ target {} g  measured {} g  drive {} V  output {}",
        f(s.gamma_target_g),
        f(s.gamma_measured_g),
        f(Some(s.drive_volts)),
        if s.output_on { "on" } else { "off" }
    );
    if !s.safety_events.is_empty() {
        println!(
            "safety ({} run):",
            if s.run.is_some() { "this" } else { "last" }
        );
        for n in &s.safety_events {
            println!("  {}", safety_line(n));
        }
    } else if let Some(safety) = &s.last_safety {
        println!(
            "last safety action: {}",
            safety["reason"].as_str().unwrap_or("?")
        );
    }
}

pub(super) fn bar(done: usize, total: Option<usize>) -> String {
    match total {
        Some(t) if t > 0 => {
            let w = 20;
            let k = (done.min(t) * w) / t;
            format!("[{}{}] {done}/{t}", "#".repeat(k), ".".repeat(w - k))
        }
        _ => format!("[{done} done]"),
    }
}

/// `shaker queue`: one line per item, with its place, uid, name and trials done.
pub(super) fn print_queue(queue: &Queue) {
    let running = queue.running_item_uid.as_deref().unwrap_or("");
    for (i, it) in queue.items.iter().enumerate() {
        println!(
            "{i:>3} {} {:<24} trials done {:>3}{}{}",
            it.uid,
            it.name,
            it.finished_trials.len(),
            if it.uid == running { "  [running]" } else { "" },
            if it.interrupted.is_none() {
                ""
            } else {
                "  [interrupted; resumes]"
            }
        );
    }
}

/// `shaker history`: one line per finished run, its safety actions and (unless it completed) the
/// trial journal it resumes from.
pub(super) fn print_history(history: &History) {
    for h in &history.items {
        println!(
            "{} {:<24} attempt {} {:<11} trials {:>3} {}",
            h.uid,
            h.name,
            h.attempt,
            outcome_name(h.outcome),
            h.trials,
            h.reason.as_deref().unwrap_or("")
        );
        for n in &h.safety {
            println!("    {}", safety_line(n));
        }
        if let Some(j) = &h.journal
            && !matches!(h.outcome, RunOutcome::Completed)
        {
            println!("    trial journal {j} (shaker submit --resume {})", h.uid);
        }
    }
}

/// `shaker history --audit`: one line per entry, oldest first.
pub(super) fn print_audit(audit: &Audit) {
    for e in &audit.items {
        println!(
            "{:.3} {:<8} {:<24} via {:<6}{} {:<18} {}{}{}",
            e.when_unix_s,
            if e.accepted { "accepted" } else { "REFUSED" },
            e.who,
            e.via.name(),
            e.address
                .as_deref()
                .map(|a| format!(" {a}"))
                .unwrap_or_default(),
            e.what,
            e.detail
                .as_deref()
                .map(|d| format!("[{d}] "))
                .unwrap_or_default(),
            e.msg,
            e.run
                .as_deref()
                .map(|r| format!(" (run {r})"))
                .unwrap_or_default(),
        );
    }
}
