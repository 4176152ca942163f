//! End to end, hardware-in-the-loop against emulated instruments: `shaker sim instruments` serves
//! an SR830, a 33220A-class function generator and a perturber on pseudo-terminals (backed by the
//! simulated shaker); `shaker daemon` is configured with `[backend] kind = "serial"` on those
//! paths, and runs protocols submitted with `shaker submit`. Faults are injected through the
//! emulators' stdin while runs are going; every run must end completed (a bounded retry
//! recovered) or with the drive at 0 — checked on the emulated instrument itself — a recorded
//! reason, and its finished trials kept.

mod support;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;
use support::emulators::Emulators;

const BIN: &str = env!("CARGO_BIN_EXE_shaker-e2e");

fn temp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("shaker-e2e-serial-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

struct Daemon {
    child: Child,
    socket: PathBuf,
    dir: PathBuf,
}

impl Daemon {
    fn start(dir: &Path, emu: &Emulators) -> Self {
        let fgen = format!(
            "path = \"{}\"\ntimeout_ms = 100\nretries = 2\nreconnect_ms = 1000\n",
            emu.path("fgen")
        );
        Self::start_with_fgen_link(dir, emu, &fgen)
    }

    /// As `start`, with the generator's `[backend.fgen.link]` table given.
    fn start_with_fgen_link(dir: &Path, emu: &Emulators, fgen_link: &str) -> Self {
        let link = |p: String| {
            format!("path = \"{p}\"\ntimeout_ms = 100\nretries = 2\nreconnect_ms = 1000\n")
        };
        let config = format!(
            "data_dir = \"{data}\"\n\
             [safety]\nwatchdog_ms = 5000\n\
             [backend]\nkind = \"serial\"\ndrive = \"fgen\"\nupdate_interval_s = 0.1\noff_retry_s = 3.0\n\
             [backend.sr830]\naccel_v_per_g = 0.1\ntime_constant_s = 0.01\nsensitivity_v = 0.2\n\
             [backend.sr830.link]\n{sr830}\
             [backend.fgen.link]\n{fgen}\
             [backend.perturber.link]\n{pert}",
            data = dir.join("data").display(),
            sr830 = link(emu.path("sr830")),
            fgen = fgen_link,
            pert = link(emu.path("perturber")),
        );
        let cfg = dir.join("shaker.toml");
        std::fs::write(&cfg, config).unwrap();
        let child = Command::new(BIN)
            .args(["daemon", "--config"])
            .arg(&cfg)
            .env("RUST_LOG", "warn")
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(dir.join("daemon.log")).unwrap())
            .spawn()
            .unwrap();
        let socket = dir.join("data").join("shaker.sock");
        let end = Instant::now() + Duration::from_secs(10);
        while !socket.exists() {
            assert!(Instant::now() < end, "daemon did not come up: {}", log(dir));
            std::thread::sleep(Duration::from_millis(20));
        }
        Self {
            child,
            socket,
            dir: dir.to_path_buf(),
        }
    }

    fn client(&self, args: &[&str]) -> Value {
        let out = Command::new(BIN)
            .args(args)
            .arg("--socket")
            .arg(&self.socket)
            .arg("--json")
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{args:?}: {}\n{}",
            String::from_utf8_lossy(&out.stderr),
            log(&self.dir)
        );
        serde_json::from_slice(&out.stdout).unwrap()
    }

    fn submit(&self, name: &str, protocol: &str) -> String {
        let f = self.dir.join(format!("{name}.toml"));
        std::fs::write(&f, protocol).unwrap();
        let r = self.client(&["submit", f.to_str().unwrap(), "--start", "--name", name]);
        r["item"]["uid"].as_str().unwrap().to_string()
    }

    /// Waits for the run `uid` to end; returns its history entry.
    fn wait_ended(&self, uid: &str, timeout: Duration) -> Value {
        let end = Instant::now() + timeout;
        loop {
            let h = self.client(&["history"]);
            if let Some(e) = h["items"]
                .as_array()
                .unwrap()
                .iter()
                .find(|e| e["uid"] == uid)
            {
                return e.clone();
            }
            assert!(
                Instant::now() < end,
                "run {uid} did not end: {}",
                log(&self.dir)
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = Command::new("kill")
            .arg(self.child.id().to_string())
            .status();
        let end = Instant::now() + Duration::from_secs(5);
        while Instant::now() < end {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn log(dir: &Path) -> String {
    let d = std::fs::read_to_string(dir.join("daemon.log")).unwrap_or_default();
    let tail: Vec<&str> = d.lines().rev().take(30).collect();
    tail.into_iter().rev().collect::<Vec<_>>().join("\n")
}

const HOLD: &str =
    "[hold]\nfreq_hz = 80.0\ngamma_g = [0.9]\nhold_s = 1.5\nramp_g_per_s = 2.0\nsettle_s = 1.0\n";

fn steps(trials: usize, wait_s: f64) -> String {
    format!(
        "[steps]\ntrials = {trials}\n\
         [[steps.sequence]]\nstep = \"quench\"\nfreq_hz = 80.0\naccel_g = 2.0\nduration_s = 0.8\nsettle_max_s = 0.2\n\
         [[steps.sequence]]\nstep = \"set_accel\"\nfreq_hz = 80.0\naccel_g = 0.9\napproach_rate_g_per_s = 3.0\n\
         [[steps.sequence]]\nstep = \"wait\"\nduration_s = {wait_s}\n\
         [[steps.sequence]]\nstep = \"perturb\"\nx_cm = 1.0\ny_cm = 0.5\nspeed_m_per_s = 0.3\n\
         [[steps.sequence]]\nstep = \"wait\"\nduration_s = 0.3\n\
         [[steps.sequence]]\nstep = \"drive_off\"\n"
    )
}

#[test]
fn daemon_holds_gamma_on_emulated_instruments_and_runs_quench_perturb() {
    let dir = temp_dir("hold");
    let mut emu = Emulators::start(&dir);
    let daemon = Daemon::start(&dir, &emu);
    // The drive was forced off at start.
    assert_eq!(emu.status()["fgen"]["output_on"], false);

    let uid = daemon.submit("hold", HOLD);
    // Ground truth from the emulated plant while the run goes: (t, true fundamental, drive on).
    let mut truth: Vec<(f64, f64, bool)> = Vec::new();
    let t0 = Instant::now();
    let entry = loop {
        let s = emu.status();
        truth.push((
            t0.elapsed().as_secs_f64(),
            s["fundamental_g"].as_f64().unwrap(),
            s["fgen"]["output_on"] == true,
        ));
        let h = daemon.client(&["history"]);
        if let Some(e) = h["items"]
            .as_array()
            .unwrap()
            .iter()
            .find(|e| e["uid"] == uid)
        {
            break e.clone();
        }
        assert!(t0.elapsed() < Duration::from_secs(30), "{}", log(&dir));
        std::thread::sleep(Duration::from_millis(50));
    };
    assert_eq!(entry["outcome"], "completed", "{entry}\n{}", log(&dir));
    let trial = &entry["results"]["trials"][0];
    eprintln!("hold trial: {trial}");
    // What the daemon measured through the SR830 during the hold.
    assert!(
        trial["gamma_rms_error_pct"].as_f64().unwrap() < 0.2,
        "{trial}"
    );
    // What the plate really did: the last 1 s of drive-on (the hold) within 0.2 % of 0.9 g.
    // 0.2 % is the required accuracy; the lock-in noise in its 7.8 Hz bandwidth is ~0.05 %
    // of 0.9 g, and the simulated amplifier drifts 1 %/min.
    let last_on = truth.iter().rposition(|s| s.2).unwrap();
    let t_end = truth[last_on].0;
    let hold: Vec<f64> = truth
        .iter()
        .filter(|s| s.2 && s.0 > t_end - 1.0 && s.0 < t_end - 0.15)
        .map(|s| s.1)
        .collect();
    assert!(hold.len() >= 5, "{truth:?}");
    for a in &hold {
        assert!(
            (a / 0.9 - 1.0).abs() < 2e-3,
            "true Γ {a} g vs 0.9 g: {hold:?}"
        );
    }
    let s = emu.status();
    assert_eq!(s["fgen"]["output_on"], false);

    // A short quench/perturb protocol, two trials, each holding 0.9 g for 3 s before its kick:
    // the set_accel step returns once the loop holds 0.9 g (after the loop check and the
    // approach from below, ~1.2-1.5 s past the ramp's end at one update per ~130 ms: each
    // reading waits for the lock-in), and the quench counts its 0.8 s from when it holds 2 g.
    let uid = daemon.submit("quench-perturb", &steps(2, 3.0));
    let entry = daemon.wait_ended(&uid, Duration::from_secs(40));
    assert_eq!(entry["outcome"], "completed", "{entry}\n{}", log(&dir));
    let trials = entry["results"]["trials"].as_array().unwrap();
    assert_eq!(trials.len(), 2);
    for t in trials {
        eprintln!("steps trial: {t}");
        assert_eq!(t["kicks"], 1);
        // The statistics cover the loop's hold (not its ramp), through the kick and after it.
        assert!(t["hold_updates"].as_u64().unwrap() >= 8, "{t}");
        assert!(t["gamma_max_error_pct"].as_f64().unwrap() < 0.5, "{t}");
        assert!(t["gamma_rms_error_pct"].as_f64().unwrap() < 0.2, "{t}");
    }
    let s = emu.status();
    assert_eq!(s["kicks"].as_array().unwrap().len(), 2);
    assert_eq!(s["fgen"]["output_on"], false);
    // Recorded: an MCAP file per run.
    let rec = entry["recording"].as_str().unwrap();
    assert!(std::fs::metadata(rec).unwrap().len() > 0);
}

/// The same hold with the generator on its LAN socket (`kind = "tcp"`, the 33220A's way in)
/// instead of the pty: Γ held as well, checked on the emulated plate, and the drive off after.
#[test]
fn daemon_holds_gamma_with_the_generator_on_its_tcp_link() {
    let dir = temp_dir("tcp");
    let mut emu = Emulators::start(&dir);
    let addr = emu.path("fgen_tcp");
    assert!(addr.starts_with("127.0.0.1:"), "{addr}");
    let fgen = format!(
        "kind = \"tcp\"\naddress = \"{addr}\"\ntimeout_ms = 100\nretries = 2\nreconnect_ms = 1000\n"
    );
    let daemon = Daemon::start_with_fgen_link(&dir, &emu, &fgen);
    assert_eq!(emu.status()["fgen"]["output_on"], false);
    let uid = daemon.submit("hold-tcp", HOLD);
    let mut truth: Vec<(f64, f64, bool)> = Vec::new();
    let t0 = Instant::now();
    let entry = loop {
        let s = emu.status();
        truth.push((
            t0.elapsed().as_secs_f64(),
            s["fundamental_g"].as_f64().unwrap(),
            s["fgen"]["output_on"] == true,
        ));
        let h = daemon.client(&["history"]);
        if let Some(e) = h["items"]
            .as_array()
            .unwrap()
            .iter()
            .find(|e| e["uid"] == uid)
        {
            break e.clone();
        }
        assert!(t0.elapsed() < Duration::from_secs(30), "{}", log(&dir));
        std::thread::sleep(Duration::from_millis(50));
    };
    assert_eq!(entry["outcome"], "completed", "{entry}\n{}", log(&dir));
    let trial = &entry["results"]["trials"][0];
    eprintln!("hold trial (fgen on tcp): {trial}");
    assert!(
        trial["gamma_rms_error_pct"].as_f64().unwrap() < 0.2,
        "{trial}"
    );
    // The plate itself, over the last second of the hold: within 0.2 % of 0.9 g.
    let last_on = truth.iter().rposition(|s| s.2).unwrap();
    let t_end = truth[last_on].0;
    let hold: Vec<f64> = truth
        .iter()
        .filter(|s| s.2 && s.0 > t_end - 1.0 && s.0 < t_end - 0.15)
        .map(|s| s.1)
        .collect();
    assert!(hold.len() >= 5, "{truth:?}");
    for a in &hold {
        assert!(
            (a / 0.9 - 1.0).abs() < 2e-3,
            "true Γ {a} g vs 0.9 g: {hold:?}"
        );
    }
    assert_drive_off(&mut emu, "after the hold on tcp");
}

/// Waits until the emulated perturber has made `n` kicks.
fn wait_kicks(emu: &mut Emulators, n: usize, timeout: Duration) {
    let end = Instant::now() + timeout;
    while emu.status()["kicks"].as_array().unwrap().len() < n {
        assert!(Instant::now() < end, "no kick {n}");
        std::thread::sleep(Duration::from_millis(30));
    }
}

fn assert_drive_off(emu: &mut Emulators, what: &str) {
    let s = emu.status();
    assert_eq!(
        s["fgen"]["output_on"], false,
        "{what}: output still on: {s}"
    );
    assert_eq!(s["drive_volts"], 0.0, "{what}: drive not 0: {s}");
}

/// Every fault of the table in docs/reliability.md ("Serial instruments"), through the daemon.
#[test]
fn injected_faults_end_with_drive_off_a_reason_and_no_lost_data() {
    let dir = temp_dir("faults");
    let mut emu = Emulators::start(&dir);
    let daemon = Daemon::start(&dir, &emu);

    // 1. Recoverable faults during one hold: garbage, late replies, dropped bytes, a short
    //    unplug. Bounded retries recover; the run completes and Γ is still held.
    // Spaced 900 ms apart, longer than the worst recovery (3 attempts × 100 ms + draining), so
    // each fault is met within its own retry budget; faults closer together than that are a
    // longer fault (case 5 below).
    let uid = daemon.submit("recover", &steps(1, 9.0));
    emu.wait_driven(0.9, Duration::from_secs(10));
    for f in [
        "sr830 garbage 2",
        "sr830 delay 150 2",
        "sr830 drop 2",
        "fgen garbage 2",
        "fgen drop 2",
        "fgen delay 150 1",
        "fgen disconnect 300",
        "sr830 disconnect 300",
    ] {
        assert!(emu.send(f)["ok"].is_string(), "{f}");
        std::thread::sleep(Duration::from_millis(900));
    }
    let e = daemon.wait_ended(&uid, Duration::from_secs(30));
    assert_eq!(e["outcome"], "completed", "{e}\n{}", log(&dir));
    let t = &e["results"]["trials"][0];
    eprintln!("recovered: {t}");
    let links = &t["links"];
    assert!(
        links["sr830"]["invalid_replies"].as_u64().unwrap() >= 1,
        "{links}"
    );
    assert!(links["sr830"]["timeouts"].as_u64().unwrap() >= 1, "{links}");
    assert!(
        links["sr830"]["reconnects"].as_u64().unwrap() >= 1,
        "{links}"
    );
    assert!(
        links["fgen"]["reconnects"].as_u64().unwrap() >= 1,
        "{links}"
    );
    assert!(links["fgen"]["retries"].as_u64().unwrap() >= 1, "{links}");
    assert!(t["hold_updates"].as_u64().unwrap() >= 40, "{t}");
    assert!(t["gamma_rms_error_pct"].as_f64().unwrap() < 0.2, "{t}");
    assert_drive_off(&mut emu, "after the recovered run");

    // 2. The lock-in stuck (no replies for 3 s) in the second trial: the loop cannot measure,
    //    so the drive goes off through the function generator; trial 0 is kept.
    let uid = daemon.submit("sr830-stuck", &steps(2, 2.5));
    wait_kicks(&mut emu, 2, Duration::from_secs(15));
    // Trial 0 ends 0.3 s after its kick (then drive off); trial 1 starts with its quench.
    std::thread::sleep(Duration::from_millis(800));
    emu.wait_driven(0.9, Duration::from_secs(10));
    emu.send("sr830 stuck 3000");
    let e = daemon.wait_ended(&uid, Duration::from_secs(20));
    eprintln!("sr830 stuck: {} {}", e["outcome"], e["reason"]);
    assert_ne!(e["outcome"], "completed");
    let reason = e["reason"].as_str().unwrap();
    assert!(
        reason.contains("SR830") && reason.contains("drive switched off"),
        "{reason}"
    );
    assert_eq!(e["trials"], 1, "the finished trial is kept: {e}");
    assert!(
        std::fs::metadata(e["recording"].as_str().unwrap())
            .unwrap()
            .len()
            > 0
    );
    assert_drive_off(&mut emu, "lock-in stuck");
    std::thread::sleep(Duration::from_millis(2500));

    // 3. The function generator stuck for 1.5 s while the loop sets the amplitude: the set
    //    times out, the off is retried until the generator answers again, then confirmed.
    let uid = daemon.submit("fgen-stuck", &steps(1, 3.5));
    emu.wait_driven(0.9, Duration::from_secs(10));
    emu.send("fgen stuck 1500");
    let e = daemon.wait_ended(&uid, Duration::from_secs(20));
    eprintln!("fgen stuck: {} {}", e["outcome"], e["reason"]);
    assert_ne!(e["outcome"], "completed");
    let reason = e["reason"].as_str().unwrap();
    assert!(
        reason.contains("function generator") && reason.contains("drive switched off"),
        "{reason}"
    );
    assert_drive_off(&mut emu, "function generator stuck");

    // 4. The perturber's interlock opens while Γ is held: the kick is refused, the drive goes
    //    off. (With the interlock already open, opening the instruments fails before anything
    //    moves.)
    let uid = daemon.submit("interlock", &steps(1, 2.5));
    emu.wait_driven(0.9, Duration::from_secs(10));
    emu.send("perturber interlock on");
    let e = daemon.wait_ended(&uid, Duration::from_secs(20));
    eprintln!("interlock: {} {}", e["outcome"], e["reason"]);
    assert_ne!(e["outcome"], "completed");
    assert!(e["reason"].as_str().unwrap().contains("interlock"), "{e}");
    assert_drive_off(&mut emu, "perturber interlock");
    emu.send("perturber interlock off");

    // 5. Garbage on more consecutive replies than the retry budget (3 > 1 + 2 retries): the
    //    reading is refused, not believed, and the drive goes off.
    let uid = daemon.submit("sr830-garbage", &steps(1, 3.5));
    emu.wait_driven(0.9, Duration::from_secs(10));
    emu.send("sr830 garbage 3");
    let e = daemon.wait_ended(&uid, Duration::from_secs(20));
    eprintln!("sr830 garbage: {} {}", e["outcome"], e["reason"]);
    assert_ne!(e["outcome"], "completed");
    let reason = e["reason"].as_str().unwrap();
    assert!(
        reason.contains("invalid reply") && reason.contains("drive switched off"),
        "{reason}"
    );
    assert_drive_off(&mut emu, "lock-in garbage");

    // 6. The lock-in unplugged for longer than the reconnect budget: Disconnected, drive off.
    let uid = daemon.submit("sr830-unplugged", &steps(1, 3.5));
    emu.wait_driven(0.9, Duration::from_secs(10));
    emu.send("sr830 disconnect 4000");
    let e = daemon.wait_ended(&uid, Duration::from_secs(20));
    eprintln!("sr830 unplugged: {} {}", e["outcome"], e["reason"]);
    assert_ne!(e["outcome"], "completed");
    let reason = e["reason"].as_str().unwrap();
    assert!(
        reason.contains("disconnected") && reason.contains("drive switched off"),
        "{reason}"
    );
    assert_drive_off(&mut emu, "lock-in unplugged");
    // Every run above is in the history with its recording.
    let h = daemon.client(&["history"]);
    assert_eq!(h["items"].as_array().unwrap().len(), 6, "{h}");
}

/// A scan file on the instruments without `[backend.camera]`: its trials could not be decided,
/// so the run is refused with the reason before the drive is switched on.
#[test]
fn a_scan_without_a_camera_is_refused_before_anything_moves() {
    let dir = temp_dir("scan-no-camera");
    let mut emu = Emulators::start(&dir);
    let daemon = Daemon::start(&dir, &emu);
    let scan = Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/hil-scan.toml");
    let uid = daemon.submit("scan", &std::fs::read_to_string(scan).unwrap());
    let e = daemon.wait_ended(&uid, Duration::from_secs(20));
    assert_ne!(e["outcome"], "completed", "{e}");
    let reason = e["reason"].as_str().unwrap_or_default();
    assert!(reason.contains("needs [backend.camera]"), "{e}");
    let s = emu.status();
    assert_eq!(s["fgen"]["output_on"], false, "{s}");
    assert!(s["fundamental_g"].as_f64().unwrap() < 0.01, "{s}");
}
