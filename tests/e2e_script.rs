//! Scripts through the real daemon: a hostile script is refused at `shaker submit` (before
//! anything is queued or driven) naming its line; a good one runs in the queue on the simulated
//! backend, and its text is in the run's MCAP metadata verbatim. The documented examples run
//! end to end on the simulated bead layer (tiny scene, a small search budget); a pause lands at
//! a script's safe point and resume carries on; a slow check does not hold the API.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

struct Daemon(Child);

impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn shaker(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_shaker-e2e"))
        .args(args)
        .output()
        .expect("run shaker")
}

fn json(sock: &str, cmd: &str) -> Value {
    let out = shaker(&[cmd, "--socket", sock, "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("json reply")
}

fn start_daemon(dir: &Path) -> (Daemon, String) {
    start_daemon_with(dir, "")
}

/// The tiny bead scene (~290 beads on a 4 cm plate) as a `[backend]` line.
fn tiny_scene() -> String {
    format!(
        "scene = {:?}\n",
        concat!(env!("CARGO_MANIFEST_DIR"), "/fixtures/tiny.toml")
    )
}

fn start_daemon_with(dir: &Path, extra: &str) -> (Daemon, String) {
    let cfg = dir.join("shaker.toml");
    std::fs::write(
        &cfg,
        format!("data_dir = {:?}\n{extra}\n", dir.join("data")),
    )
    .unwrap();
    let child = Command::new(env!("CARGO_BIN_EXE_shaker-e2e"))
        .args(["daemon", "--config", cfg.to_str().unwrap()])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start daemon");
    let d = Daemon(child);
    let sock = dir.join("data").join("shaker.sock");
    let t0 = Instant::now();
    while !sock.exists() {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "daemon socket never appeared"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    (d, sock.to_string_lossy().into_owned())
}

const HOSTILE: &str = "set_freq_hz(80.0);
for i in 0..100 {
  set_accel_g(0.9);
  wait_s(30);
  if i == 90 {
    set_accel_g(5.0);
  }
}
";

const GOOD: &str = "// A short script: quench, hold, kick, watch.
set_freq_hz(80.0);
quench();
set_accel_g(0.9);
wait_s(2);
perturb_at_cm(0.0, 0.0);
wait_s(5);
let o = observe();
record(\"moving_fraction\", o.moving_fraction);
record(\"accel_g\", o.accel_g);
";

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn scripts_are_checked_at_submit_and_run_in_the_queue() {
    let dir = tempfile::tempdir().unwrap();
    let (_daemon, sock) = start_daemon(dir.path());

    // Hostile: 5 g in the 91st pass of a loop. Refused at submit, naming the line.
    let hostile = write(dir.path(), "hostile.rhai", HOSTILE);
    let out = shaker(&[
        "submit",
        hostile.to_str().unwrap(),
        "--start",
        "--socket",
        &sock,
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("hostile.rhai:6:"), "{err}");
    assert!(err.contains("exceeds"), "{err}");
    let status = json(&sock, "status");
    assert_eq!(status["items_in_queue"], 0, "{status}");
    assert_eq!(status["control_updates"], 0, "nothing was driven: {status}");

    // Good: queued, run to completion on the simulated backend.
    let good = write(dir.path(), "kick.rhai", GOOD);
    let out = shaker(&[
        "submit",
        good.to_str().unwrap(),
        "--start",
        "--socket",
        &sock,
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let t0 = Instant::now();
    let entry = loop {
        let h = json(&sock, "history");
        if let Some(e) = h["items"].as_array().and_then(|a| a.first()) {
            break e.clone();
        }
        assert!(t0.elapsed() < Duration::from_secs(60), "run never finished");
        std::thread::sleep(Duration::from_millis(50));
    };
    assert_eq!(entry["outcome"], "completed", "{entry}");
    let results = &entry["results"];
    assert_eq!(results["kind"], "script", "{results}");
    let records = results["records"].as_array().unwrap();
    assert_eq!(records.len(), 2, "{results}");
    // Γ 0.9 g is held by the service's loop on the simulated shaker (commanded value).
    assert_eq!(records[1]["value"], 0.9, "{results}");
    assert!(json(&sock, "status")["control_updates"].as_u64().unwrap() > 0);

    // The script is in the recording's provenance, verbatim.
    let rec = entry["recording"].as_str().unwrap();
    let bytes = std::fs::read(rec).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let meta = summary
        .metadata_indexes
        .iter()
        .find(|m| m.name == "provenance")
        .unwrap();
    let m = mcap::read::metadata(&bytes, meta).unwrap();
    assert_eq!(m.metadata["protocol"], GOOD);
}

/// Waits until the history has `n` entries; returns them.
fn wait_history(sock: &str, n: usize, timeout: Duration) -> Vec<Value> {
    let t0 = Instant::now();
    loop {
        let h = json(sock, "history");
        if let Some(a) = h["items"].as_array()
            && a.len() >= n
        {
            return a.clone();
        }
        assert!(t0.elapsed() < timeout, "runs did not finish: {h}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn records<'a>(entry: &'a Value, name: &str) -> Vec<&'a Value> {
    entry["results"]["records"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|r| r["name"] == name)
        .map(|r| &r["value"])
        .collect()
}

fn example(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../examples")
        .join(name)
}

/// The search budget of these tests: two trials per search, short windows (the examples'
/// logic runs in full; the thresholds are not measured to the paper's precision).
const SMALL_SEARCHES: &str = "[script]\nmax_trials = 2\na_l_persist_s = 10.0\n\
                              a_c_window_s = 10.0\nsettle_s = 0.5\n";

#[test]
fn the_examples_run_end_to_end_on_the_simulated_bead_layer() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = format!(
        "[backend]\nkind = \"sim\"\n{}[recorder]\nframe_px = 64\n{SMALL_SEARCHES}",
        tiny_scene()
    );
    let (_daemon, sock) = start_daemon_with(dir.path(), &cfg);
    for ex in ["coverage_a_l.rhai", "band_closing.rhai"] {
        let out = shaker(&[
            "submit",
            example(ex).to_str().unwrap(),
            "--start",
            "--socket",
            &sock,
        ]);
        assert!(
            out.status.success(),
            "{ex}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let h = wait_history(&sock, 2, Duration::from_secs(600));
    for e in &h {
        assert_eq!(e["outcome"], "completed", "{e}");
    }
    let by_name = |n: &str| h.iter().find(|e| e["name"] == n).unwrap();

    // coverage_a_l: five a_l searches at each of two coverages (set_coverage rebuilt the
    // layer: the c = 0.25 layer has half the beads, seen in the recorded observations).
    let cov = by_name("coverage_a_l");
    let runs = records(cov, "a_l");
    assert_eq!(runs.len(), 10, "{cov}");
    for r in &runs {
        let est = r["estimate_g"].as_f64().unwrap();
        assert!((0.8..=1.0).contains(&est), "inside the search range: {r}");
        assert_eq!(r["trials"], 2);
    }
    assert_eq!(records(cov, "a_l_summary").len(), 2);
    assert_eq!(cov["results"]["searches"].as_array().unwrap().len(), 10);
    let m = read_phase_beads(cov["recording"].as_str().unwrap());
    assert!(
        m.iter().any(|&n| (130..160).contains(&n)) && m.iter().any(|&n| (270..300).contains(&n)),
        "layers of both coverages observed: {:?}",
        m.iter().collect::<std::collections::BTreeSet<_>>()
    );

    // band_closing: a_c then a_l per frequency, until the band closes or the list ends.
    let band = by_name("band_closing");
    let bands = records(band, "band");
    assert!(!bands.is_empty(), "{band}");
    for b in &bands {
        let (a_l, a_c) = (b["a_l_g"].as_f64().unwrap(), b["a_c_g"].as_f64().unwrap());
        assert!((b["band_g"].as_f64().unwrap() - (a_c - a_l)).abs() < 1e-12);
    }
    let f_t = records(band, "f_t_hz");
    assert_eq!(f_t.len(), 1);
    if let Some(f) = f_t[0].as_f64() {
        // Closed: the last band recorded is the one that closed, below the resolution.
        let last = bands.last().unwrap();
        assert_eq!(last["freq_hz"].as_f64(), Some(f));
        assert!(last["band_g"].as_f64().unwrap() < 0.01);
    } else {
        assert_eq!(bands.len(), 5, "not closed: every frequency scanned");
    }
}

/// Bead counts of the recorded observations (`/camera/phase`).
fn read_phase_beads(path: &str) -> Vec<u64> {
    let bytes = std::fs::read(path).unwrap();
    let mut out = vec![];
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        if m.channel.topic == "/camera/phase" {
            let v: Value = serde_json::from_slice(&m.data).unwrap();
            out.push(v["value"]["beads"].as_u64().unwrap());
        }
    }
    out
}

/// crystal_step_down through the daemon on the synthetic layer, behind the same control loop,
/// guard and recorder (its outcome is known there, so the records can be checked); the bead-layer
/// run is the test below.
#[test]
fn crystal_step_down_runs_end_to_end_through_the_daemon() {
    let dir = tempfile::tempdir().unwrap();
    let (_daemon, sock) = start_daemon_with(
        dir.path(),
        &format!("[backend]\nkind = \"sim\"\nlayer = \"synthetic\"\n{SMALL_SEARCHES}"),
    );
    let out = shaker(&[
        "submit",
        example("crystal_step_down.rhai").to_str().unwrap(),
        "--start",
        "--socket",
        &sock,
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let h = wait_history(&sock, 1, Duration::from_secs(240));
    let e = &h[0];
    assert_eq!(e["outcome"], "completed", "{e}");
    // The synthetic layer (`PsychometricRig::paper_like`) melts at 1.10 g, 80 logistic widths
    // above its a_c of 0.94 g, and a gas stays a gas while Γ ≥ 0.5 g: stepping down never finds
    // part of the layer at rest, so the loop runs its (1.10 − 0.70)/0.005 = 80 steps to the
    // floor, and each kick finds the layer all moving.
    assert_eq!(
        records(e, "moving_fraction_melted"),
        [&Value::from(1.0)],
        "{e}"
    );
    assert_eq!(records(e, "crystal_formed"), [&Value::from(false)], "{e}");
    let at = records(e, "crystal_at_g")[0].as_f64().unwrap();
    assert!((at - 0.70).abs() < 1e-9, "stopped at {at} g, not the floor");
    let kicks = records(e, "moving_fraction_after_kick");
    assert_eq!(kicks, [&Value::from(1.0); 3], "{e}");
}

/// The third example on the bead layer (~100 s in the debug profile; a regression test for the
/// layer engine's contact rules, docs/physics.md "What hard spheres cannot represent").
#[test]
fn crystal_step_down_on_the_bead_layer() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = format!(
        "[backend]\nkind = \"sim\"\n{}[recorder]\nframe_px = 64\n{SMALL_SEARCHES}",
        tiny_scene()
    );
    let (_daemon, sock) = start_daemon_with(dir.path(), &cfg);
    let out = shaker(&[
        "submit",
        example("crystal_step_down.rhai").to_str().unwrap(),
        "--start",
        "--socket",
        &sock,
    ]);
    assert!(out.status.success());
    let h = wait_history(&sock, 1, Duration::from_secs(600));
    assert_eq!(h[0]["outcome"], "completed", "{}", h[0]);
}

/// A raw API client on the unix socket.
fn call(sock: &str, req: &Value) -> Value {
    use std::io::{BufRead, BufReader, Write};
    let mut s = std::os::unix::net::UnixStream::connect(sock).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    let mut line = serde_json::to_vec(req).unwrap();
    line.push(b'\n');
    s.write_all(&line).unwrap();
    let mut reply = String::new();
    BufReader::new(s).read_line(&mut reply).unwrap();
    serde_json::from_str(&reply).unwrap()
}

#[test]
fn a_pause_lands_at_a_safe_point_of_a_running_script_and_resume_carries_on() {
    use std::io::{BufRead, BufReader, Write};
    let dir = tempfile::tempdir().unwrap();
    let cfg = format!(
        "[backend]\nkind = \"sim\"\nspeed = \"realtime\"\npace_factor = 20.0\n{}\
         [recorder]\nframe_px = 64\n",
        tiny_scene()
    );
    let (_daemon, sock) = start_daemon_with(dir.path(), &cfg);
    // Three trials; the safe points are before each quench.
    let script = "set_freq_hz(80.0);\nfor i in 0..3 {\n  quench();\n  set_accel_g(0.9);\n  \
                  wait_s(20);\n  record(\"moving_fraction\", observe().moving_fraction);\n}\n";
    let mut ev = std::os::unix::net::UnixStream::connect(&sock).unwrap();
    ev.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
    ev.write_all(b"{\"method\":\"subscribe\"}\n").unwrap();
    let mut ev = BufReader::new(ev);
    let mut next = || -> Value {
        let mut l = String::new();
        ev.read_line(&mut l).unwrap();
        serde_json::from_str(&l).unwrap()
    };
    assert_eq!(next()["success"], true);
    let r = call(
        &sock,
        &serde_json::json!({"method": "queue_item_add", "params": {"item": {
            "protocol_text": script, "protocol_path": "three.rhai", "seed": 4}}}),
    );
    assert_eq!(r["success"], true, "{r}");
    assert_eq!(
        call(&sock, &serde_json::json!({"method": "queue_start"}))["success"],
        true
    );
    let step = |e: &Value| e["event"] == "step" && e["step"].is_string();
    let step_name = |e: &Value| {
        e["step"]
            .as_str()
            .unwrap_or("")
            .split(' ')
            .next()
            .unwrap_or("")
            .to_string()
    };
    // Ask for the pause during the first trial's wait.
    loop {
        let e = next();
        if step(&e) && step_name(&e) == "wait_s" {
            break;
        }
    }
    assert_eq!(
        call(&sock, &serde_json::json!({"method": "re_pause"}))["success"],
        true
    );
    let mut before_pause = vec![];
    loop {
        let e = next();
        if e["event"] == "paused" {
            break;
        }
        if step(&e) {
            before_pause.push(step_name(&e));
        }
    }
    // The trial finished (observe, record) and the next quench was not started.
    assert_eq!(before_pause, ["observe", "record"], "{before_pause:?}");
    // Paused: drive off, no control updates.
    std::thread::sleep(Duration::from_millis(300));
    let a = call(&sock, &serde_json::json!({"method": "status"}));
    std::thread::sleep(Duration::from_millis(500));
    let b = call(&sock, &serde_json::json!({"method": "status"}));
    assert_eq!(a["manager_state"], "paused", "{a}");
    assert_eq!(a["output_on"], false);
    assert_eq!(a["control_updates"], b["control_updates"]);
    assert_eq!(
        call(&sock, &serde_json::json!({"method": "re_resume"}))["success"],
        true
    );
    let mut after = vec![];
    loop {
        let e = next();
        if e["event"] == "run_ended" {
            assert_eq!(e["outcome"], "completed", "{e}");
            break;
        }
        if step(&e) {
            after.push(step_name(&e));
        }
    }
    assert_eq!(
        after.first().map(String::as_str),
        Some("quench"),
        "{after:?}"
    );
    assert_eq!(after.iter().filter(|s| *s == "record").count(), 2);
    let h = wait_history(&sock, 1, Duration::from_secs(10));
    assert_eq!(records(&h[0], "moving_fraction").len(), 3);
}

#[test]
fn a_slow_script_check_does_not_hold_the_api() {
    let dir = tempfile::tempdir().unwrap();
    let (_daemon, sock) = start_daemon(dir.path());
    // About a second of dry run each (500,000 loop passes under every observation scenario).
    let heavy = "let x = 0;\nfor i in 0..500000 { x += 1; }\nrecord(\"x\", x);\n";
    let submits: Vec<_> = (0..2)
        .map(|k| {
            let sock = sock.clone();
            std::thread::spawn(move || {
                let t0 = Instant::now();
                let r = call(
                    &sock,
                    &serde_json::json!({"method": "queue_item_add", "params": {"item": {
                        "protocol_text": heavy, "protocol_path": format!("heavy{k}.rhai")}}}),
                );
                (r, t0.elapsed())
            })
        })
        .collect();
    // Both checks occupy what were the reactor's two worker threads; status must still answer.
    std::thread::sleep(Duration::from_millis(50));
    let mut worst = Duration::ZERO;
    while submits.iter().any(|h| !h.is_finished()) {
        let t0 = Instant::now();
        let st = call(&sock, &serde_json::json!({"method": "status"}));
        assert_eq!(st["success"], true);
        worst = worst.max(t0.elapsed());
        std::thread::sleep(Duration::from_millis(10));
    }
    let mut quickest = Duration::MAX;
    for h in submits {
        let (r, took) = h.join().unwrap();
        assert_eq!(r["success"], true, "{r}");
        quickest = quickest.min(took);
    }
    assert!(
        quickest > Duration::from_millis(300),
        "the checks were slow: {quickest:?}"
    );
    // Held by a check, status would wait about as long as the check; it must not come close.
    assert!(
        worst < quickest / 3,
        "status took {worst:?} during checks of {quickest:?}"
    );
}
