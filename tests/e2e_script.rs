//! Scripts through the real daemon: a hostile script is refused at `shaker submit` (before
//! anything is queued or driven) naming its line; a good one runs in the queue on the simulated
//! backend, and its text is in the run's MCAP metadata verbatim.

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
    Command::new(env!("CARGO_BIN_EXE_shaker"))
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
    let cfg = dir.join("shaker.toml");
    std::fs::write(&cfg, format!("data_dir = {:?}\n", dir.join("data"))).unwrap();
    let child = Command::new(env!("CARGO_BIN_EXE_shaker"))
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
