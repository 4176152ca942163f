//! End-to-end tests of a scan's progress through the real daemon and the `shaker` client: what
//! `status` and `watch` show during a scan (frequency, threshold, trials done of the expected
//! total, ETA, the trial table), the safety actions scoped to their run, an aborted scan kept in
//! the history with its trial journal, and `shaker submit --resume RUN` continuing it without
//! redoing a finished trial. On the synthetic layer, paced so a scan lasts seconds.

mod support;

use std::path::{Path, PathBuf};
use std::process::{Output, Stdio};
use std::time::Duration;

use serde_json::Value;
use support::*;

const LONG: Duration = Duration::from_secs(90);

/// The synthetic layer at 40× real time: a trial of [`SMALL_SCAN`] takes about a second.
const PACED: &str =
    "[backend]\nkind = \"sim\"\nlayer = \"synthetic\"\nspeed = \"realtime\"\npace_factor = 40.0\n";

/// Runs `shaker ARGS --socket SOCK`.
fn cli(d: &Daemon, args: &[&str]) -> Output {
    shaker()
        .args(args)
        .arg("--socket")
        .arg(d.socket())
        .output()
        .expect("shaker runs")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// The lines of a run's trial journal.
fn journal_lines(path: &Path) -> Vec<String> {
    std::fs::read_to_string(path)
        .unwrap_or_default()
        .lines()
        .map(str::to_owned)
        .collect()
}

/// The daemon journal's trial records of `uid`: their indices, in order.
fn journaled_trials(d: &Daemon, uid: &str) -> Vec<u64> {
    journal(d)
        .iter()
        .filter(|r| r["rec"] == "trial" && r["uid"] == uid)
        .map(|r| r["trial"].as_u64().unwrap())
        .collect()
}

/// Starts [`SMALL_SCAN`] and waits until its third trial (index 2) has begun.
fn scan_in_its_third_trial(d: &Daemon) -> (String, Events) {
    let uid = d.submit(SMALL_SCAN, 4);
    let mut ev = Events::subscribe(d);
    assert_eq!(d.call("queue_start", Value::Null)["success"], true);
    ev.until(LONG, |e| e["event"] == "trial_finished" && e["trial"] == 1);
    // The next trial has begun: its progress names it.
    ev.until(LONG, |e| {
        e["event"] == "progress" && e["trial"] == 2 && e["gamma_g"].is_f64()
    });
    (uid, ev)
}

/// A scan aborted (`shaker abort --reason "lamp check"`) after its second trial.
struct Aborted {
    uid: String,
    ev: Events,
    /// The history entry.
    history: Value,
    /// Trials finished before the abort.
    done: usize,
    journal: PathBuf,
    journal_before: Vec<String>,
}

fn aborted_scan(d: &Daemon) -> Aborted {
    let (uid, ev) = scan_in_its_third_trial(d);
    let out = cli(d, &["abort", "--reason", "lamp check"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let history = d.wait_history(&uid, LONG);
    assert_eq!(history["outcome"], "aborted", "{history}");
    let done = history["trials"].as_u64().unwrap() as usize;
    let journal = PathBuf::from(history["journal"].as_str().expect("journal named"));
    let journal_before = journal_lines(&journal);
    Aborted {
        uid,
        ev,
        history,
        done,
        journal,
        journal_before,
    }
}

#[test]
fn status_during_a_scan_shows_frequency_threshold_progress_and_eta() {
    let d = Daemon::start(PACED);
    let (uid, _ev) = scan_in_its_third_trial(&d);

    let st = d.call("status", Value::Null);
    let run = &st["run"];
    assert_eq!(run["uid"], uid.as_str(), "{st}");
    assert_eq!(run["freq_hz"], 80.0, "{st}");
    let threshold = run["threshold"].as_str().unwrap();
    assert!(["a_l", "a_c"].contains(&threshold), "{st}");
    assert!(
        run["gamma_g"]
            .as_f64()
            .is_some_and(|g| (0.8..=1.0).contains(&g)),
        "{st}"
    );
    assert!(run["trials_done"].as_u64() >= Some(2), "{st}");
    // Two searches of at most 3 trials each (`max_trials = 3`), no first-guess ramps.
    assert_eq!(run["trials_total"], 6, "{st}");
    // The ETA is the mean trial time times the trials left.
    let mean = run["mean_trial_s"].as_f64().unwrap();
    let eta = run["eta_s"].as_f64().unwrap();
    let left = 6 - run["trials_done"].as_u64().unwrap();
    assert!(
        mean > 0.0 && (eta - mean * left as f64).abs() < 1e-6,
        "{st}"
    );
    assert!(run["recent_trials"].as_array().unwrap().len() >= 2, "{st}");

    // The same for people: a table, not JSON.
    let out = cli(&d, &["status"]);
    let text = stdout(&out);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(text.contains("at 80 Hz:"), "{text}");
    assert!(text.contains("/6") && text.contains("ETA"), "{text}");
    assert!(
        text.contains("threshold") && text.contains("decided by") && text.contains("truth"),
        "{text}"
    );
    assert!(!text.contains("{\""), "no raw JSON:\n{text}");
}

#[test]
fn an_aborted_scan_is_kept_with_its_reason_and_journal_and_status_shows_its_safety_actions() {
    let d = Daemon::start(PACED);
    let a = aborted_scan(&d);
    let h = &a.history;
    assert!((2..6).contains(&a.done), "{h}");
    assert_eq!(a.journal_before.len(), a.done, "{}", a.journal.display());
    assert!(
        h["safety"]
            .as_array()
            .unwrap()
            .iter()
            .any(|n| n["kind"] == "abort" && n["reason"].as_str().unwrap().contains("lamp check")),
        "{h}"
    );
    // Status, between runs, shows the last run's safety actions as they happened.
    let st = d.call("status", Value::Null);
    assert!(
        st["last_safety"]["reason"]
            .as_str()
            .unwrap()
            .contains("lamp check"),
        "{st}"
    );
    let kinds: Vec<&str> = st["safety_events"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| n["kind"].as_str().unwrap())
        .collect();
    assert!(kinds.contains(&"abort"), "{st}");
    assert_eq!(st["safety_events"], h["safety"], "{st}");
    let text = stdout(&cli(&d, &["status"]));
    assert!(
        text.contains("safety (last run):") && text.contains("lamp check"),
        "{text}"
    );
    // The history for people says how it ended and how to resume it.
    let text = stdout(&cli(&d, &["history"]));
    assert!(
        text.contains("aborted") && text.contains("lamp check"),
        "{text}"
    );
    assert!(
        text.contains(&format!("submit --resume {}", a.uid)),
        "{text}"
    );
}

#[test]
fn resume_refuses_an_unknown_run_and_a_missing_or_damaged_journal_saying_why() {
    let d = Daemon::start(PACED);
    let a = aborted_scan(&d);
    let out = cli(&d, &["submit", "--resume", "no-such-run"]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("no run no-such-run in the history"),
        "{}",
        stderr(&out)
    );
    let saved = std::fs::read_to_string(&a.journal).unwrap();
    std::fs::remove_file(&a.journal).unwrap();
    let out = cli(&d, &["submit", "--resume", &a.uid]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("cannot resume") && stderr(&out).contains("trials.jsonl"),
        "{}",
        stderr(&out)
    );
    std::fs::write(&a.journal, format!("{{\"freq_hz\": 80\n{saved}")).unwrap();
    let out = cli(&d, &["submit", "--resume", &a.uid]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("bad trial record"),
        "{}",
        stderr(&out)
    );
    assert_eq!(
        d.call("queue_get", Value::Null)["items"],
        serde_json::json!([]),
        "nothing was queued"
    );
}

#[test]
fn a_resumed_scan_runs_only_the_trials_its_journal_lacks_and_watch_follows_it() {
    let d = Daemon::start(PACED);
    let Aborted {
        uid,
        mut ev,
        done,
        journal: jpath,
        journal_before: before,
        ..
    } = aborted_scan(&d);

    // `watch` follows the resumed attempt.
    let watch = shaker()
        .args(["watch", "--until-run-end", "--timeout-s", "80", "--socket"])
        .arg(d.socket())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let out = cli(&d, &["submit", "--resume", &uid, "--start"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        stdout(&out).contains(&format!("resumes after its {done} finished trials")),
        "{}",
        stdout(&out)
    );
    // A healthy new run does not show the previous run's abort.
    ev.until(LONG, |e| e["event"] == "run_started" && e["attempt"] == 2);
    ev.until(LONG, |e| e["event"] == "progress");
    let st = d.call("status", Value::Null);
    assert_eq!(st["last_safety"], Value::Null, "{st}");
    assert_eq!(st["safety_events"], serde_json::json!([]), "{st}");
    assert_eq!(st["run"]["attempt"], 2, "{st}");
    // The ETA is there from the start: the journal's trial times.
    assert!(st["run"]["eta_s"].as_f64().is_some_and(|e| e > 0.0), "{st}");
    // The table starts with the journal's trials.
    let rows = st["run"]["recent_trials"].as_array().unwrap();
    assert!(rows.len() >= done, "{st}");
    assert_eq!(rows[0]["trial"], 0, "{st}");
    let text = stdout(&cli(&d, &["status"]));
    assert!(!text.contains("abort"), "{text}");

    let h2 = d.wait_history_attempt(&uid, 2, LONG);
    assert_eq!(h2["outcome"], "completed", "{h2}");
    assert_eq!(h2["safety"], serde_json::json!([]), "{h2}");
    // The finished trials were not run again: the journal keeps them as they were and adds
    // only the rest, each trial once, in order.
    let after = journal_lines(&jpath);
    assert_eq!(&after[..done], &before[..]);
    assert_eq!(after.len() as u64, h2["trials"].as_u64().unwrap());
    let idx = journaled_trials(&d, &uid);
    assert_eq!(idx, (0..idx.len() as u64).collect::<Vec<_>>());
    assert_eq!(idx.len(), after.len());
    assert!(after.len() > done);
    let m = read_mcap(Path::new(h2["recording"].as_str().unwrap()));
    assert_eq!(m.provenance["resumed_trials"], done.to_string());
    assert_eq!(m.topics["/protocol/trials"].len(), after.len() - done);

    let w = watch.wait_with_output().unwrap();
    let text = stdout(&w);
    assert!(
        text.contains("decided by"),
        "watch prints the trial table:\n{text}"
    );
    assert!(
        text.contains(&format!("{done} trials of earlier attempts:")),
        "{text}"
    );
    assert!(text.contains("now trial") && text.contains("ETA"), "{text}");
    assert!(text.contains("completed after"), "{text}");
    assert!(!text.contains("{\""), "no raw JSON:\n{text}");

    // A completed run has nothing to resume.
    let out = cli(&d, &["submit", "--resume", &uid]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("nothing to resume"),
        "{}",
        stderr(&out)
    );
}

#[test]
fn only_a_scan_resumes_and_a_killed_scan_resumes_from_the_queue() {
    let mut d = Daemon::start(PACED);
    // A hold cannot resume from its trial journal.
    let hold = d.submit(&hold_protocol(2, 30.0), 1);
    let mut ev = Events::subscribe(&d);
    assert_eq!(d.call("queue_start", Value::Null)["success"], true);
    ev.until(LONG, |e| e["event"] == "control" && e["output_on"] == true);
    // Stopped by an e-stop: the request and the stop, as they happened, in the history.
    assert_eq!(d.call("estop", Value::Null)["success"], true);
    let h = d.wait_history(&hold, LONG);
    assert_eq!(h["outcome"], "aborted", "{h}");
    let safety = h["safety"].as_array().unwrap();
    assert!(
        safety[0]["kind"] == "estop_request"
            && safety[0]["reason"].as_str().unwrap().contains("via unix"),
        "{h}"
    );
    assert!(
        safety
            .iter()
            .any(|n| n["kind"] == "estop" && n["estop"]["drive_zero_after_ms"].is_f64()),
        "{h}"
    );
    let out = cli(&d, &["submit", "--resume", &hold]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("only scans resume"),
        "{}",
        stderr(&out)
    );

    // A scan cut off by kill -9 stays queued, interrupted, with its journal named.
    let scan = d.submit(SMALL_SCAN, 2);
    assert_eq!(d.call("queue_start", Value::Null)["success"], true);
    ev.until(LONG, |e| {
        e["event"] == "trial_finished" && e["uid"] == scan.as_str()
    });
    d.kill9();
    d.spawn();
    let h = d.call("history_get", Value::Null);
    let e = h["items"]
        .as_array()
        .unwrap()
        .iter()
        .find(|e| e["uid"] == scan.as_str())
        .unwrap()
        .clone();
    assert_eq!(e["outcome"], "interrupted", "{e}");
    let jpath = PathBuf::from(e["journal"].as_str().unwrap());
    assert_eq!(
        journal_lines(&jpath).len() as u64,
        e["trials"].as_u64().unwrap()
    );
    let out = cli(&d, &["submit", "--resume", &scan]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("still in the queue"),
        "{}",
        stderr(&out)
    );
    assert!(d.terminate());
}
