//! Hardware in the loop with a camera (feature `genicam`): `shaker daemon` on `[backend] kind =
//! "serial"` with `[backend.camera] kind = "genicam"` (examples/hil.toml), pointed at `shaker sim
//! instruments` (emulated SR830 on a pty, 33220A on its LAN socket, perturber) and at a GigE
//! Vision camera on 127.0.0.1, runs `examples/hil-scan.toml` — the same scan file the simulated
//! backend runs. Each test gets a network namespace of its own (root, as in CI), so its camera
//! owns the GigE Vision port; the emulators and the daemon are started from the test thread and
//! live in it too.
//!
//! The scan test films physics: `shaker sim instruments --layer SCENE --camera 127.0.0.1` puts
//! the scan file's bead layer on the emulated plate, shaken by the plant the emulated generator
//! drives and kicked by the emulated perturber, and serves it through libaravis's fake-camera API
//! with the rendered layer in the fill callback. The daemon's phase detector decides every trial
//! on those GigE Vision frames, and the test asks for the band: a_l < a_c at 80 Hz. The fault test
//! uses Aravis's own fake camera program (`arv-fake-gv-camera-0.8`, Debian's aravis-tools), a test
//! pattern from a device no one here wrote, and kills it mid-trial.
#![cfg(feature = "genicam")]

mod support;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;
use shaker_drivers::genicam::fake_gv::{FakeGvCamera, Loopback};
use support::emulators::Emulators;

const BIN: &str = env!("CARGO_BIN_EXE_shaker-e2e");

fn temp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("shaker-e2e-hil-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn example(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("examples")
        .join(name)
}

/// The daemon on the instruments and the camera: examples/hil.toml with this test's paths.
struct Daemon {
    child: Child,
    socket: PathBuf,
    dir: PathBuf,
}

impl Daemon {
    fn start(dir: &Path, emu: &Emulators) -> Self {
        let text = std::fs::read_to_string(example("hil.toml")).unwrap();
        let dev = emu.path("sr830");
        let dev_dir = Path::new(&dev).parent().unwrap().display().to_string();
        let config = text
            .replace(
                "data_dir = \"/tmp/shaker-hil/data\"",
                &format!("data_dir = \"{}\"", dir.join("data").display()),
            )
            .replace("/tmp/shaker-hil", &dev_dir)
            .replace("127.0.0.1:5025", &emu.path("fgen_tcp"));
        assert!(config.contains(&emu.path("fgen_tcp")) && config.contains(&dev));
        let cfg = dir.join("shaker.toml");
        std::fs::write(&cfg, config).unwrap();
        let child = Command::new(BIN)
            .args(["daemon", "--config"])
            .arg(&cfg)
            // The instrument rig's info lines: the camera opened, how long each approach waited
            // for the loop to hold Γ.
            .env("RUST_LOG", "warn,shaker_daemon::rig::serial=info")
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

    fn submit(&self, file: &Path, name: &str) -> String {
        let r = self.client(&["submit", file.to_str().unwrap(), "--start", "--name", name]);
        r["item"]["uid"].as_str().unwrap().to_string()
    }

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
            std::thread::sleep(Duration::from_millis(200));
        }
    }

    fn recording(&self, uid: &str) -> support::Mcap {
        support::read_mcap(
            &self
                .dir
                .join("data")
                .join("runs")
                .join(format!("{uid}-a1.mcap")),
        )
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

/// Times (s) of a topic's messages, from their log times.
fn times_s(m: &support::Mcap, topic: &str) -> Vec<f64> {
    m.topics
        .get(topic)
        .map(|v| v.iter().map(|(t, _)| *t as f64 * 1e-9).collect())
        .unwrap_or_default()
}

/// The scene examples/hil-scan.toml names (its `[sim] scene`), for the emulated layer.
fn hil_scene() -> PathBuf {
    let text = std::fs::read_to_string(example("hil-scan.toml")).unwrap();
    let v: toml::Value = toml::from_str(&text).unwrap();
    let rel = v["sim"]["scene"].as_str().unwrap();
    example(rel)
}

fn estimate(f: &Value, which: &str) -> (f64, [f64; 2], u64) {
    let t = &f[which];
    let ci = t["ci95"].as_array().unwrap();
    (
        t["estimate"].as_f64().unwrap(),
        [ci[0].as_f64().unwrap(), ci[1].as_f64().unwrap()],
        t["trials"].as_u64().unwrap_or(0),
    )
}

/// The emulators with examples/hil-scan.toml's scene on their plate and the camera filming it on
/// 127.0.0.1 (the caller holds a private loopback), and the daemon pointed at them.
fn layer_bench(dir: &Path) -> (Emulators, Daemon) {
    let scene = hil_scene();
    let emu = Emulators::start_with(
        dir,
        &["--layer", scene.to_str().unwrap(), "--camera", "127.0.0.1"],
    );
    assert_eq!(emu.path("camera"), "127.0.0.1");
    let d = Daemon::start(dir, &emu);
    (emu, d)
}

#[test]
fn the_hil_scan_finds_a_l_below_a_c_from_gige_vision_frames_of_the_emulated_layer() {
    let _lo = Loopback::private().unwrap();
    let dir = temp_dir("layer");
    let (mut emu, d) = layer_bench(&dir);
    let t0 = Instant::now();
    let uid = d.submit(&example("hil-scan.toml"), "hil-scan");
    let h = d.wait_ended(&uid, Duration::from_secs(300));
    let wall_s = t0.elapsed().as_secs_f64();
    assert_eq!(h["outcome"], "completed", "{h}\n{}", log(&dir));
    let st = emu.status();
    let layer = &st["layer"];
    eprintln!(
        "hil scan on the emulated layer: {wall_s:.0} s wall; layer {layer}; results {}",
        h["results"]
    );
    assert!(wall_s <= 300.0, "{wall_s} s");
    // Both thresholds at 80 Hz, decided by the phase detector on the camera's frames: the
    // band a_l < a_c, the intervals apart.
    let f = &h["results"]["results"][0];
    assert_eq!(f["freq_hz"], 80.0, "{h}");
    let (a_l, ci_l, n_l) = estimate(f, "a_l");
    let (a_c, ci_c, n_c) = estimate(f, "a_c");
    assert!(n_l >= 2 && n_c >= 2, "{f}");
    assert!(
        a_l < a_c && ci_l[1] <= ci_c[0],
        "a_l = {a_l} {ci_l:?}, a_c = {a_c} {ci_c:?}: no band"
    );
    // The drive is off on the emulated generator; every a_l trial's kick reached the layer, and
    // the plate's motion did (the generator's drive through the plant).
    assert_eq!(st["fgen"]["output_on"], false);
    assert_eq!(layer["kicks"].as_u64(), Some(n_l), "{layer}");
    assert_eq!(st["kicks"].as_array().map(|k| k.len() as u64), Some(n_l));
    assert!(
        layer["plate_changes"].as_u64().unwrap() >= 2 * (n_l + n_c),
        "{layer}"
    );
    assert!(layer["fault"].is_null(), "{layer}");
    // The frames are the layer's, over GigE Vision, in the run's recording with the phase
    // measurements made from them, on the instruments' clock (the accelerometer blocks').
    let m = d.recording(&uid);
    let frames = times_s(&m, "/camera/image");
    let phases = times_s(&m, "/camera/phase");
    assert!(
        frames.len() >= 2 * phases.len() && phases.len() >= 8,
        "{} frames, {} phase looks",
        frames.len(),
        phases.len()
    );
    assert!(
        layer["frames"].as_u64().unwrap() >= frames.len() as u64,
        "{layer}"
    );
    let (_, img) = &m.topics["/camera/image"][0];
    assert_eq!(
        (img["width"].as_u64(), img["height"].as_u64()),
        (Some(512), Some(512))
    );
    assert_eq!(img["encoding"], "mono8");
    let accel = times_s(&m, "/accel");
    let (a0, a1) = (accel[0], accel[accel.len() - 1]);
    assert!(
        frames.iter().all(|t| *t >= a0 - 1.0 && *t <= a1 + 1.0),
        "frames outside the accelerometer's span [{a0}, {a1}]: {:?}",
        &frames[..frames.len().min(5)]
    );
}

/// Puts every thread of the emulators ahead of the daemon and of anything else on the machine
/// (real-time round-robin scheduling, `chrt -r -p 1`; the tests run as root): they stand for the
/// physical rig, which does not wait for a CPU. A melt of scenes/small.toml near 1 g costs the
/// layer engine up to ~1 CPU-second per second of layer time (docs/benchmarks.md), so on a loaded
/// machine the layer would otherwise fall behind the clock and the daemon refuse its frames.
/// Threads the emulators start later inherit the policy.
fn emulators_first(emu: &Emulators) {
    let tasks = std::fs::read_dir(format!("/proc/{}/task", emu.pid())).unwrap();
    for t in tasks.flatten() {
        let tid = t.file_name().to_string_lossy().into_owned();
        let ok = Command::new("chrt")
            .args(["-r", "-p", "1", &tid])
            .stdout(Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        assert!(ok, "chrt -r -p 1 {tid}");
    }
}

/// The longer run of docs/benchmarks.md ("Hardware in the loop"): examples/hil-scan-long.toml
/// on the emulated layer until each 95 % interval is at most 0.02 g. The benchmark compares it
/// with `shaker scan examples/hil-scan-long.toml --backend sim --seed 3` (the emulators' seed).
/// It runs longer than nextest's slow-test limit (10 min): `cargo test -p shaker-e2e
/// --features genicam --test e2e_hil -- --ignored --exact
/// the_long_hil_scan_narrows_both_intervals_to_0_02_g --nocapture`, as root.
#[test]
#[ignore = "tens of minutes of real time, the emulators at real-time priority (docs/benchmarks.md)"]
fn the_long_hil_scan_narrows_both_intervals_to_0_02_g() {
    let _lo = Loopback::private().unwrap();
    let dir = temp_dir("long");
    let (mut emu, d) = layer_bench(&dir);
    emulators_first(&emu);
    let t0 = Instant::now();
    let uid = d.submit(&example("hil-scan-long.toml"), "hil-scan-long");
    let h = d.wait_ended(&uid, Duration::from_secs(3600));
    let wall_s = t0.elapsed().as_secs_f64();
    assert_eq!(h["outcome"], "completed", "{h}\n{}", log(&dir));
    let st = emu.status();
    let f = &h["results"]["results"][0];
    for which in ["a_l", "a_c"] {
        let (a, ci, n) = estimate(f, which);
        eprintln!(
            "long hil scan: {which} = {a:.4} g [{:.4}, {:.4}] in {n} trials, converged {}; trials {}",
            ci[0], ci[1], f[which]["converged"], f[which]["trial_log"]
        );
        assert!(ci[1] - ci[0] <= 0.02 + 1e-9, "{which}: {ci:?}");
    }
    eprintln!("long hil scan: {wall_s:.0} s wall; layer {}", st["layer"]);
}

#[test]
fn a_camera_killed_mid_trial_stops_the_drive_and_says_so() {
    let _lo = Loopback::private().unwrap();
    let mut camera = FakeGvCamera::start(&[]).unwrap();
    let dir = temp_dir("kill");
    let mut emu = Emulators::start(&dir);
    let d = Daemon::start(&dir, &emu);
    let uid = d.submit(&example("hil-scan.toml"), "hil-kill");
    // Into the first trial: the quench drives the plate.
    let end = Instant::now() + Duration::from_secs(30);
    while emu.status()["fgen"]["output_on"] != true {
        assert!(
            Instant::now() < end,
            "the drive never came on: {}",
            log(&dir)
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    camera.kill();
    let t = Instant::now();
    let h = d.wait_ended(&uid, Duration::from_secs(120));
    let reason = h["reason"].as_str().unwrap_or_default().to_string();
    assert_ne!(h["outcome"], "completed", "{h}");
    assert!(
        reason.contains("camera lost mid-trial") && reason.contains("127.0.0.1"),
        "{h}"
    );
    assert!(reason.contains("drive switched off"), "{reason}");
    assert_eq!(emu.status()["fgen"]["output_on"], false, "{h}");
    eprintln!(
        "camera killed: run ended {:.1} s later: {reason}",
        t.elapsed().as_secs_f64()
    );
}
