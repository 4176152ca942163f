//! Camera faults on the instrument rig (feature `genicam`): `shaker scan --backend serial` (the
//! daemon's scan job on the serial rig) against `shaker sim instruments` and Aravis's fake GigE
//! Vision camera (`arv-fake-gv-camera-0.8`), each test in a network namespace of its own (root).
//! Faults at open are the camera's config or the camera itself (`arv-tool-0.8`, Debian's
//! aravis-tools-cli, reads its GenICam description); the camera killed after the first trial is
//! the fault mid-scan. Each must end the run with an error that names the camera and the fault,
//! with the drive at 0 on the emulated generator, and with the recording (closed, with the frames
//! taken before the fault) and the trial journal intact.
#![cfg(feature = "genicam")]

mod support;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use shaker_drivers::genicam::fake_gv::{FakeGvCamera, Loopback};
use support::emulators::Emulators;

const BIN: &str = env!("CARGO_BIN_EXE_shaker-e2e");

fn example(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("examples")
        .join(name)
}

/// examples/hil.toml with this test's links and data dir; `camera` lines go into its
/// `[backend.camera]` (the last table), replacing a key already there.
fn config(dir: &Path, emu: &Emulators, camera: &[(&str, &str)]) -> PathBuf {
    let text = std::fs::read_to_string(example("hil.toml")).unwrap();
    let dev = emu.path("sr830");
    let dev_dir = Path::new(&dev).parent().unwrap().display().to_string();
    let mut config = text
        .replace(
            "data_dir = \"/tmp/shaker-hil/data\"",
            &format!("data_dir = \"{}\"", dir.join("data").display()),
        )
        .replace("/tmp/shaker-hil", &dev_dir)
        .replace("127.0.0.1:5025", &emu.path("fgen_tcp"));
    for (k, v) in camera {
        config = config
            .lines()
            .filter(|l| !l.starts_with(&format!("{k} ")))
            .collect::<Vec<_>>()
            .join("\n");
        config.push_str(&format!("\n{k} = {v}"));
    }
    config.push('\n');
    let cfg = dir.join("shaker.toml");
    std::fs::write(&cfg, config).unwrap();
    cfg
}

fn scan_command(cfg: &Path, out: &Path) -> Command {
    let mut c = Command::new(BIN);
    c.arg("scan")
        .arg(example("hil-scan.toml"))
        .args(["--backend", "serial", "--config"])
        .arg(cfg)
        .arg("--out")
        .arg(out)
        .env("RUST_LOG", "warn");
    c
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// The files of the daemon's data dir `lab-1` under `out` with this extension.
fn run_files(out: &Path, ext: &str) -> Vec<PathBuf> {
    let runs = out.join("lab-1").join("runs");
    let mut v: Vec<PathBuf> = std::fs::read_dir(&runs)
        .map(|d| d.map(|e| e.unwrap().path()).collect())
        .unwrap_or_default();
    v.retain(|p| p.to_string_lossy().ends_with(ext));
    v
}

/// The run's recording: closed (summary and footer) and holding what came before the fault.
fn recording(out: &Path) -> support::Mcap {
    let mcaps = run_files(out, ".mcap");
    assert_eq!(mcaps.len(), 1, "{mcaps:?}");
    support::read_mcap(&mcaps[0])
}

/// Runs the scan against a camera with `camera` settings (and the fake camera started with
/// `fake_args`); returns its stderr after checking it failed with the drive never on and its
/// recording readable.
fn fault_at_open(fake_args: &[&str], camera: &[(&str, &str)]) -> String {
    let _camera = FakeGvCamera::start(fake_args).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let mut emu = Emulators::start(d);
    let cfg = config(d, &emu, camera);
    let out = d.join("out");
    let o = scan_command(&cfg, &out).output().unwrap();
    let e = stderr(&o);
    assert!(!o.status.success(), "{e}");
    let st = emu.status();
    assert_eq!(st["fgen"]["output_on"], false, "{e}");
    // The plate never moved.
    assert!(st["fundamental_g"].as_f64().unwrap() < 0.01, "{st}");
    if out.join("lab-1").exists() {
        // The daemon ran: its attempt's recording is closed and readable.
        let _ = recording(&out);
    }
    e
}

#[test]
fn camera_faults_at_open_stop_the_run_before_the_drive_comes_on() {
    let _lo = Loopback::private().unwrap();
    let t = Instant::now();
    // A scale that puts the plate off the image (cm for mm: 10× too large).
    let e = fault_at_open(&[], &[("mm_per_px", "6.5")]);
    assert!(
        e.contains("opening the camera") && e.contains("[backend.camera] mm_per_px = 6.5"),
        "{e}"
    );
    // Saturated frames (the fake camera at gain 10).
    let e = fault_at_open(&[], &[("gain", "10.0")]);
    assert!(
        e.contains("camera check before the drive comes on") && e.contains("saturated"),
        "{e}"
    );
    // Black frames (lights off from the start).
    let e = fault_at_open(&[], &[("exposure_us", "10.0")]);
    assert!(
        e.contains("camera check before the drive comes on") && e.contains("is dark"),
        "{e}"
    );
    // No frames at all (every stream packet lost).
    let e = fault_at_open(&["-r", "1000"], &[]);
    assert!(
        e.contains("camera check before the drive comes on") && e.contains("no frame within"),
        "{e}"
    );
    // A pixel format other than Mono8 in the config: refused before the daemon starts.
    let e = fault_at_open(&[], &[("pixel_format", "\"RGB8\"")]);
    assert!(e.contains("pixel_format") && e.contains("Mono8"), "{e}");
    // A camera that does not offer Mono8: its own GenICam description without the Mono8 entry.
    let xml = {
        let _c = FakeGvCamera::start(&[]).unwrap();
        let o = Command::new("arv-tool-0.8")
            .args(["-a", "127.0.0.1", "genicam"])
            .output()
            .expect("arv-tool-0.8");
        String::from_utf8(o.stdout).unwrap()
    };
    let start = xml.find("<EnumEntry Name=\"Mono8\"").expect("Mono8 entry");
    let end = start + xml[start..].find("</EnumEntry>").unwrap() + "</EnumEntry>".len();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("no-mono8.xml");
    std::fs::write(&path, format!("{}{}", &xml[..start], &xml[end..])).unwrap();
    let e = fault_at_open(&["-g", path.to_str().unwrap()], &[]);
    assert!(
        e.contains("opening the camera") && e.contains("does not offer Mono8"),
        "{e}"
    );
    eprintln!("six faults at open: {:.0} s", t.elapsed().as_secs_f64());
}

#[test]
fn a_camera_killed_after_the_first_trial_keeps_that_trial_and_stops_the_drive() {
    let _lo = Loopback::private().unwrap();
    let mut camera = FakeGvCamera::start(&[]).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let mut emu = Emulators::start(d);
    let cfg = config(d, &emu, &[]);
    let out = d.join("out");
    let mut scan = scan_command(&cfg, &out)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The first trial is in the run's trial journal (on disk before the next trial starts).
    let end = Instant::now() + Duration::from_secs(120);
    let journal = loop {
        assert!(Instant::now() < end, "no trial finished");
        assert!(scan.try_wait().unwrap().is_none(), "the scan ended early");
        let j = run_files(&out, ".trials.jsonl");
        if let Some(p) = j.first()
            && std::fs::read_to_string(p).is_ok_and(|t| t.lines().count() >= 1)
        {
            break p.clone();
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    camera.kill();
    let t = Instant::now();
    let o = wait_output(scan);
    let e = stderr(&o);
    eprintln!(
        "camera killed after trial 0: the scan ended {:.1} s later: {e}",
        t.elapsed().as_secs_f64()
    );
    assert!(!o.status.success(), "{e}");
    assert!(
        e.contains("camera lost mid-trial") && e.contains("camera 127.0.0.1"),
        "{e}"
    );
    assert!(e.contains("drive switched off"), "{e}");
    assert_eq!(emu.status()["fgen"]["output_on"], false, "{e}");
    // Nothing recorded is lost: the finished trial stays in the journal, and the closed
    // recording holds it and the frames up to the fault.
    let trials: Vec<serde_json::Value> = std::fs::read_to_string(&journal)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert!(
        !trials.is_empty() && trials[0]["freq_hz"] == 80.0,
        "{trials:?}"
    );
    let m = recording(&out);
    let frames = m.topics.get("/camera/image").map_or(0, |f| f.len());
    assert!(frames >= 4, "{frames} frames recorded");
    let recorded_trials = m.topics.get("/protocol/trials").map_or(0, |t| t.len());
    assert!(
        recorded_trials >= trials.len(),
        "{recorded_trials} trials in the recording"
    );
    assert!(
        e.contains(&format!("{} trial(s) done", trials.len())),
        "{e}"
    );
}

/// The command's output once it has ended (at most 60 s).
fn wait_output(mut c: Child) -> Output {
    let end = Instant::now() + Duration::from_secs(60);
    while c.try_wait().unwrap().is_none() {
        if Instant::now() > end {
            let _ = c.kill();
            panic!("the scan did not end within 60 s of the fault");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    c.wait_with_output().unwrap()
}
