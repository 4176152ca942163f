//! End-to-end tests of the recordings: no run without its recording, a write failure mid-run
//! stops the drive, and a killed daemon's file is repaired at restart so that standard readers
//! (the Python `mcap` package's `make_reader`) open it, every message valid against its schema
//! (Foxglove's published ones for `foxglove.*`).

mod support;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;
use support::*;

const LONG: Duration = Duration::from_secs(90);

/// Control events of `uid` from the events seen.
fn controls(ev: &Events) -> Vec<&Value> {
    ev.seen.iter().filter(|e| e["event"] == "control").collect()
}

#[test]
fn with_runs_unwritable_nothing_drives_and_the_error_is_clear() {
    let d = Daemon::start("[backend]\nkind = \"sim\"\nlayer = \"synthetic\"\n");
    let uid = d.submit(&hold_protocol(2, 1.0), 1);
    // `runs/` is no directory any more (as root, file modes would not stop the daemon).
    let runs = d.data().join("runs");
    std::fs::remove_dir_all(&runs).unwrap();
    std::fs::write(&runs, b"not a directory").unwrap();
    let mut ev = Events::subscribe(&d);
    let r = d.call("queue_start", Value::Null);
    assert_eq!(r["success"], false, "{r}");
    let msg = r["msg"].as_str().unwrap();
    assert!(
        msg.contains("cannot record") && msg.contains("runs") && msg.contains("not writable"),
        "{msg}"
    );
    // The client says so too, and fails.
    let out = shaker()
        .args(["queue", "start", "--socket"])
        .arg(d.socket())
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stdout).contains("cannot record"));
    let st = d.call("status", Value::Null);
    assert_eq!(st["manager_state"], "idle");
    assert_eq!(st["queue_started"], false);
    ev.drain(Duration::from_millis(500));
    assert!(controls(&ev).is_empty(), "nothing drove");
    assert!(
        d.call("history_get", Value::Null)["items"]
            .as_array()
            .unwrap()
            .is_empty()
    );

    // The file of the attempt cannot be created (its name is taken by a directory): the run
    // fails before anything moves, and status, history and the events say why.
    std::fs::remove_file(&runs).unwrap();
    std::fs::create_dir_all(runs.join(format!("{uid}-a1.mcap"))).unwrap();
    assert_eq!(d.call("queue_start", Value::Null)["success"], true);
    let h = d.wait_history(&uid, LONG);
    assert_eq!(h["outcome"], "failed", "{h}");
    let reason = h["reason"].as_str().unwrap();
    assert!(
        reason.contains("recording") && reason.contains("did not start"),
        "{reason}"
    );
    assert!(h["recording"].is_null(), "no file is named: {h}");
    assert_eq!(h["trials"], 0);
    let st = d.call("status", Value::Null);
    assert_eq!(st["last_safety"]["kind"], "recording_failed", "{st}");
    assert!(
        st["last_safety"]["reason"]
            .as_str()
            .unwrap()
            .contains("did not start")
    );
    ev.drain(Duration::from_millis(300));
    assert!(
        controls(&ev).is_empty(),
        "no control update: the drive never came on"
    );
    // The item is out of the queue; nothing else starts.
    assert_eq!(st["queue_started"], false);
}

/// Starts a daemon whose files may not grow beyond `limit_bytes` (RLIMIT_FSIZE): a full disk
/// for the recording, while the journal (small) still fits.
fn start_with_file_size_limit(extra: &str, limit_bytes: u64) -> Daemon {
    use std::os::unix::process::CommandExt;
    let dir = tempfile::tempdir().unwrap();
    let d = Daemon {
        dir,
        child: None,
        extra: extra.to_string(),
    };
    std::fs::write(
        d.config_path(),
        format!("data_dir = \"data\"\n{}\n", d.extra),
    )
    .unwrap();
    let log = std::fs::File::create(d.dir.path().join("daemon.log")).unwrap();
    let mut cmd = shaker();
    cmd.arg("daemon")
        .arg("--config")
        .arg(d.config_path())
        .stdout(Stdio::null())
        .stderr(log);
    // SAFETY: setrlimit is async-signal-safe; nothing else runs between fork and exec.
    unsafe {
        cmd.pre_exec(move || {
            let lim = rustix::process::Rlimit {
                current: Some(limit_bytes),
                maximum: Some(limit_bytes),
            };
            rustix::process::setrlimit(rustix::process::Resource::Fsize, lim)
                .map_err(std::io::Error::from)
        });
    }
    let mut d = d;
    d.child = Some(cmd.spawn().unwrap());
    let t0 = Instant::now();
    while std::os::unix::net::UnixStream::connect(d.socket()).is_err() {
        assert!(t0.elapsed() < Duration::from_secs(20), "{}", d.log());
        std::thread::sleep(Duration::from_millis(20));
    }
    d
}

#[test]
fn a_full_disk_mid_run_stops_the_drive_and_the_journal_keeps_the_trials() {
    // 600 kB per file: a few trials of raw blocks (~130 kB each) fit, all twelve do not.
    let mut d = start_with_file_size_limit(
        "[backend]\nkind = \"sim\"\nlayer = \"synthetic\"\n[recorder]\nflush_ms = 20\n",
        600_000,
    );
    let uid = d.submit(&hold_protocol(12, 10.0), 1);
    let mut ev = Events::subscribe(&d);
    assert_eq!(d.call("queue_start", Value::Null)["success"], true);
    let stop = ev.until(LONG, |e| {
        e["event"] == "safety" && e["kind"] == "recording_failed"
    });
    let reason = stop["reason"].as_str().unwrap().to_string();
    assert!(
        reason.contains("recording failed") && reason.contains(".mcap"),
        "{reason}"
    );
    // Caught during a hold, the guard names the update that stopped the drive and publishes it
    // right after the safety event; caught at the safe point between two trials (the recorder
    // flushes on its own clock), the drive is switched off there and no update follows.
    let at = stop["update"].as_u64();
    if let Some(at) = at {
        ev.until(LONG, |e| e["event"] == "control" && e["update"] == at);
    }
    let safety_seen = ev.seen.len();
    let h = d.wait_history(&uid, LONG);
    assert_eq!(h["outcome"], "aborted", "{h}");
    assert!(h["reason"].as_str().unwrap().contains("recording"), "{h}");
    // The drive was on when the write failed, and is 0 from the stopping update on.
    let cs: Vec<&Value> = controls(&ev);
    assert!(
        cs.iter()
            .any(|c| at.is_none_or(|at| c["update"].as_u64() < Some(at))
                && c["drive_volts"].as_f64() > Some(0.0)),
        "the drive was on before"
    );
    match at {
        Some(at) => {
            let after: Vec<&&Value> = cs
                .iter()
                .filter(|c| c["update"].as_u64() >= Some(at))
                .collect();
            assert!(!after.is_empty());
            for c in after {
                assert_eq!(c["drive_volts"], 0.0, "{c}");
                assert_eq!(c["output_on"], false, "{c}");
            }
        }
        None => {
            // No control update with the drive on after the failure was published.
            ev.drain(Duration::from_millis(300));
            for c in ev.seen[safety_seen..]
                .iter()
                .filter(|e| e["event"] == "control")
            {
                assert_eq!(c["drive_volts"], 0.0, "{c}");
            }
        }
    }
    // Every finished trial is in the journal, in order, and in the history.
    let trials: Vec<u64> = journal(&d)
        .iter()
        .filter(|r| r["rec"] == "trial" && r["uid"] == uid.as_str())
        .map(|r| r["trial"].as_u64().unwrap())
        .collect();
    assert!(trials.len() >= 2, "{trials:?}");
    assert!(trials.len() < 12, "the run stopped early: {trials:?}");
    assert_eq!(trials, (0..trials.len() as u64).collect::<Vec<_>>());
    assert_eq!(h["trials"], trials.len());
    assert!(d.terminate());

    // Restarted without the limit, the daemon repairs the cut-off file: it opens with its
    // summary and holds the trials recorded before the failure.
    d.extra = "[backend]\nkind = \"sim\"\nlayer = \"synthetic\"\n".into();
    d.spawn();
    // Served once everything before the accept loop (the repair) is done.
    assert_eq!(d.call("status", Value::Null)["success"], true);
    let path = PathBuf::from(h["recording"].as_str().expect("the file exists"));
    let m = read_mcap(&path);
    assert!(!m.topics["/protocol/trials"].is_empty());
    assert!(d.terminate());
}

/// Where `.ci/run` installs the npm packages of the checks (`$SHAKER_NODE_MODULES` overrides).
fn node_modules() -> PathBuf {
    std::env::var_os("SHAKER_NODE_MODULES")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../.ci/npm/node_modules"))
}

/// Runs tools/check_mcap.py on `files` (attempts in order); returns its per-file reports.
fn check_with_python(files: &[PathBuf], expect: &[&str]) -> Option<Vec<Value>> {
    let tools = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools");
    let nm = node_modules();
    if !external_checks_available(&nm, "@foxglove/schemas") {
        return None;
    }
    let dir = tempfile::tempdir().unwrap();
    let schemas = dir.path().join("foxglove-schemas.json");
    let out = Command::new("node")
        .arg(tools.join("foxglove_schemas.js"))
        .arg(&schemas)
        .env("NODE_PATH", &nm)
        .output()
        .expect("node runs (see .ci/run)");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut cmd = Command::new("python3");
    cmd.arg(tools.join("check_mcap.py"))
        .arg("--foxglove-schemas")
        .arg(&schemas);
    for t in expect {
        cmd.args(["--expect", t]);
    }
    let out = cmd.args(files).output().expect("python3 runs");
    assert!(
        out.status.success(),
        "check_mcap.py failed (pip packages of .ci/run installed?):\n{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    Some(
        String::from_utf8_lossy(&out.stdout)
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect(),
    )
}

#[test]
fn a_scan_killed_mid_run_is_repaired_at_restart_and_opens_in_the_python_reader() {
    // The bead layer on the tiny scene, paced so the kill lands mid-scan; frames and scenes on.
    let cfg = format!(
        "[backend]\nkind = \"sim\"\nspeed = \"realtime\"\npace_factor = 40.0\n{}\
         [recorder]\nchunk_bytes = 8192\nflush_ms = 50\nframe_px = 64\n",
        tiny_scene()
    );
    let mut d = Daemon::start(&cfg);
    let uid = d.submit(SMALL_SCAN, 5);
    let mut ev = Events::subscribe(&d);
    assert_eq!(d.call("queue_start", Value::Null)["success"], true);
    ev.until(LONG, |e| e["event"] == "trial_finished" && e["trial"] == 1);
    std::thread::sleep(Duration::from_millis(300));
    d.kill9();
    let first = d.data().join("runs").join(format!("{uid}-a1.mcap"));
    let torn = std::fs::read(&first).unwrap();
    assert!(!torn.ends_with(mcap::MAGIC), "killed: no footer yet");

    // Restart: the torn attempt is repaired before anything runs, then the scan resumes.
    d.extra = format!(
        "[backend]\nkind = \"sim\"\n{}[recorder]\nchunk_bytes = 8192\nframe_px = 64\n",
        tiny_scene()
    );
    d.spawn();
    // Served once everything before the accept loop (the repair) is done.
    assert_eq!(d.call("status", Value::Null)["success"], true);
    assert!(d.log().contains("repaired"), "{}", d.log());
    let repaired = std::fs::read(&first).unwrap();
    assert!(repaired.ends_with(mcap::MAGIC));
    assert_eq!(d.call("queue_start", Value::Null)["success"], true);
    let e = d.wait_history_attempt(&uid, 2, LONG);
    assert_eq!(e["outcome"], "completed", "{e}");
    let second = PathBuf::from(e["recording"].as_str().unwrap());
    assert!(d.terminate());

    // Both attempts open in the Python reader with their summaries; every message validates; log
    // times never go back, across the scan and from the first attempt to the second.
    let Some(reports) = check_with_python(
        &[first.clone(), second],
        &["/control", "/accel", "/protocol/trials", "/protocol/events"],
    ) else {
        return;
    };
    assert_eq!(reports.len(), 2);
    assert!(
        reports[0]["metadata"]
            .as_array()
            .unwrap()
            .iter()
            .any(|m| m == "recovered")
    );
    assert!(reports[0]["topics"]["/protocol/trials"].as_u64() >= Some(2));
    assert!(reports[1]["topics"]["/camera/image"].as_u64() > Some(0));
    assert!(reports[1]["topics"]["/layer/scene"].as_u64() > Some(0));
    assert!(
        reports[1]["first_log_time"].as_u64() > reports[0]["last_log_time"].as_u64(),
        "{reports:?}"
    );
}
