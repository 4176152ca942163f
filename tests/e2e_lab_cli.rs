//! `shaker scan FILE --backend serial --config CFG` and `shaker front FILE --backend serial
//! --config CFG`: the files run on the instruments through the daemon's jobs (a `shaker daemon`
//! the command starts on a private data dir), against `shaker sim instruments` (emulated SR830,
//! 33220A, perturber) and Aravis's fake GigE Vision camera (`arv-fake-gv-camera-0.8`, feature
//! `genicam`; each test in a network namespace of its own, as root). The refusals before anything
//! starts need neither.
//!
//! The fake camera shows a test pattern, not beads: these tests show the command's path (checks,
//! the daemon's job on the instruments, the output the simulator's run gives, the recording, the
//! drive off on Ctrl-C), not the thresholds.

mod support;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const BIN: &str = env!("CARGO_BIN_EXE_shaker-e2e");

fn example(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("examples")
        .join(name)
}

fn shaker(args: &[&str]) -> Output {
    Command::new(BIN)
        .args(args)
        .env("RUST_LOG", "warn")
        .output()
        .unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Refusals name what is missing, before any daemon starts or anything moves.
#[test]
fn serial_runs_are_refused_without_a_serial_config_or_a_camera() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let scan = example("hil-scan.toml");
    let scan = scan.to_str().unwrap();
    let out = d.join("out");
    let out_s = out.to_str().unwrap();
    // No --config.
    let o = shaker(&["scan", scan, "--backend", "serial", "--out", out_s]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("--backend serial needs --config CFG"),
        "{}",
        stderr(&o)
    );
    // A simulated-backend config.
    let sim = d.join("sim.toml");
    std::fs::write(&sim, "[backend]\nkind = \"sim\"\n").unwrap();
    let o = shaker(&[
        "scan",
        scan,
        "--backend",
        "serial",
        "--config",
        sim.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("sim.toml") && stderr(&o).contains("kind = \"serial\""),
        "{}",
        stderr(&o)
    );
    // The instruments without [backend.camera]: the phase detector has nothing to judge.
    let text = std::fs::read_to_string(example("hil.toml")).unwrap();
    let no_camera = &text[..text.find("[backend.camera]").unwrap()];
    let cfg = d.join("no-camera.toml");
    std::fs::write(&cfg, no_camera).unwrap();
    let cfg = cfg.to_str().unwrap();
    for args in [
        vec![
            "scan",
            scan,
            "--backend",
            "serial",
            "--config",
            cfg,
            "--out",
            out_s,
        ],
        vec![
            "front",
            example("front-velocity.toml").to_str().unwrap(),
            "--backend",
            "serial",
            "--config",
            cfg,
            "--out",
            out_s,
        ],
    ] {
        let o = shaker(&args);
        assert!(!o.status.success());
        let e = stderr(&o);
        assert!(
            e.contains("no-camera.toml") && e.contains("needs [backend.camera]"),
            "{args:?}: {e}"
        );
    }
    // Ground truth is the simulator's.
    let truth = d.join("truth.toml");
    let scan_text = std::fs::read_to_string(example("hil-scan.toml"))
        .unwrap()
        .replace(
            "observable = \"phase_detector\"",
            "observable = \"ground_truth\"",
        );
    std::fs::write(&truth, scan_text).unwrap();
    let full = d.join("hil.toml");
    std::fs::write(&full, &text).unwrap();
    let o = shaker(&[
        "scan",
        truth.to_str().unwrap(),
        "--backend",
        "serial",
        "--config",
        full.to_str().unwrap(),
        "--out",
        out_s,
    ]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("observable = \"ground_truth\""),
        "{}",
        stderr(&o)
    );
    // Flags of the simulated backends.
    let o = shaker(&[
        "scan",
        scan,
        "--backend",
        "serial",
        "--config",
        cfg,
        "--journal",
        "j.jsonl",
    ]);
    assert!(
        stderr(&o).contains("--journal does not go with --backend serial"),
        "{}",
        stderr(&o)
    );
    let o = shaker(&["scan", scan, "--backend", "synthetic", "--config", cfg]);
    assert!(
        stderr(&o).contains("goes with --backend serial"),
        "{}",
        stderr(&o)
    );
    // Nothing was started: no daemon data dir.
    assert!(!out.exists(), "a data dir was made for a refused run");
}

#[cfg(feature = "genicam")]
mod on_the_instruments {
    use super::*;
    use serde_json::Value;
    use std::process::Stdio;
    use std::time::{Duration, Instant};

    use shaker_drivers::genicam::fake_gv::{FakeGvCamera, Loopback};
    use support::emulators::Emulators;

    /// examples/hil.toml with this test's links and data dir (`camera` lines are added to its
    /// `[backend.camera]`, the last table).
    pub fn config(dir: &Path, emu: &Emulators, camera: &str) -> PathBuf {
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
        std::fs::write(&cfg, format!("{config}{camera}\n")).unwrap();
        cfg
    }

    /// The one MCAP recording under `out` (the daemon's data dir `lab-1`).
    pub fn recording(out: &Path) -> PathBuf {
        let runs = out.join("lab-1").join("runs");
        let mcaps: Vec<PathBuf> = std::fs::read_dir(&runs)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
            .collect();
        assert_eq!(mcaps.len(), 1, "{mcaps:?}");
        mcaps[0].clone()
    }

    fn keys(v: &Value) -> Vec<String> {
        let mut k: Vec<String> = v.as_object().unwrap().keys().cloned().collect();
        k.sort();
        k
    }

    /// A daemon on CFG's own data dir may drive the same instruments: the command refuses.
    #[test]
    fn a_daemon_on_the_configs_data_dir_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let data = d.join("data");
        std::fs::create_dir_all(&data).unwrap();
        let text = std::fs::read_to_string(example("hil.toml"))
            .unwrap()
            .replace("/tmp/shaker-hil/data", data.to_str().unwrap());
        let cfg = d.join("shaker.toml");
        std::fs::write(&cfg, text).unwrap();
        // What a running daemon holds.
        let lock = std::fs::File::create(data.join("daemon.lock")).unwrap();
        lock.try_lock().unwrap();
        let out = d.join("out");
        let o = shaker(&[
            "scan",
            example("hil-scan.toml").to_str().unwrap(),
            "--backend",
            "serial",
            "--config",
            cfg.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(!o.status.success());
        let e = stderr(&o);
        assert!(
            e.contains("another shaker daemon") && e.contains("shaker submit FILE --start"),
            "{e}"
        );
        assert!(!out.exists(), "a data dir was made for a refused run");
    }

    #[test]
    fn the_scan_file_runs_on_the_instruments_with_the_simulators_output() {
        let _lo = Loopback::private().unwrap();
        let _camera = FakeGvCamera::start(&[]).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let mut emu = Emulators::start(d);
        let cfg = config(d, &emu, "");
        let out = d.join("out");
        let scan = example("hil-scan.toml");
        let t0 = Instant::now();
        let o = shaker(&[
            "scan",
            scan.to_str().unwrap(),
            "--backend",
            "serial",
            "--config",
            cfg.to_str().unwrap(),
            "--json",
            "--out",
            out.to_str().unwrap(),
        ]);
        let wall = t0.elapsed().as_secs_f64();
        assert!(o.status.success(), "{}", stderr(&o));
        let v: Value = serde_json::from_slice(&o.stdout).unwrap();
        eprintln!("serial scan: {wall:.0} s wall: {v}");
        // The keys of the simulated backends' output, the same scan.
        let s = shaker(&[
            "scan",
            scan.to_str().unwrap(),
            "--backend",
            "synthetic",
            "--json",
        ]);
        assert!(s.status.success(), "{}", stderr(&s));
        let sv: Value = serde_json::from_slice(&s.stdout).unwrap();
        assert_eq!(keys(&v), keys(&sv));
        let f = &v["results"][0];
        assert_eq!(f["freq_hz"], 80.0, "{v}");
        for k in ["a_l", "a_c"] {
            assert_eq!(keys(&f[k]), keys(&sv["results"][0][k]), "{k}");
            assert!(f[k]["trials"].as_u64().unwrap() >= 2, "{f}");
        }
        // The outputs of --out, and the recording of the run in the daemon's data dir.
        for name in ["scan.json", "scan.csv"] {
            assert!(out.join(name).exists(), "{name}");
        }
        let rec = recording(&out);
        assert!(
            stderr(&o).contains(&rec.display().to_string()),
            "{}",
            stderr(&o)
        );
        let m = support::read_mcap(&rec);
        assert!(m.topics.get("/camera/image").is_some_and(|f| f.len() >= 8));
        // The drive is off on the emulated generator itself, and the daemon is gone.
        assert_eq!(emu.status()["fgen"]["output_on"], false);
        assert!(!out.join("lab-1").join("shaker.sock").exists());
    }

    #[test]
    fn ctrl_c_stops_the_run_with_the_drive_at_0_and_the_recording_closed() {
        let _lo = Loopback::private().unwrap();
        let _camera = FakeGvCamera::start(&[]).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let mut emu = Emulators::start(d);
        let cfg = config(d, &emu, "");
        let out = d.join("out");
        let mut child = Command::new(BIN)
            .args(["scan"])
            .arg(example("hil-scan.toml"))
            .args(["--backend", "serial", "--config"])
            .arg(&cfg)
            .arg("--out")
            .arg(&out)
            .env("RUST_LOG", "warn")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        // Into the first trial: the daemon has switched the generator off (it powers up on, as
        // the last user left it), then the quench drives the plate.
        let end = Instant::now() + Duration::from_secs(60);
        let mut was_off = false;
        loop {
            assert!(Instant::now() < end, "the drive never came on");
            assert!(child.try_wait().unwrap().is_none(), "the scan ended early");
            let on = emu.status()["fgen"]["output_on"] == true;
            if was_off && on {
                break;
            }
            was_off |= !on;
            std::thread::sleep(Duration::from_millis(30));
        }
        let t = Instant::now();
        // SIGINT to the command alone (as `kill -INT`; a terminal's Ctrl-C reaches the daemon too).
        let _ = Command::new("kill")
            .args(["-INT", &child.id().to_string()])
            .status();
        let o = child.wait_with_output().unwrap();
        let took = t.elapsed().as_secs_f64();
        let e = stderr(&o);
        assert!(!o.status.success(), "{e}");
        assert!(
            e.contains("interrupted") || e.contains("ended interrupted"),
            "{e}"
        );
        eprintln!("SIGINT: the command ended {took:.1} s later: {e}");
        assert!(took < 20.0, "{took} s");
        assert_eq!(emu.status()["fgen"]["output_on"], false, "{e}");
        // The recording is closed (summary and footer) and holds the run up to the stop.
        let m = support::read_mcap(&recording(&out));
        assert!(m.topics.get("/accel").is_some_and(|a| !a.is_empty()));
        assert!(!out.join("lab-1").join("shaker.sock").exists());
    }

    #[test]
    fn the_front_velocity_file_runs_on_the_instruments() {
        let _lo = Loopback::private().unwrap();
        let _camera = FakeGvCamera::start(&[]).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let mut emu = Emulators::start(d);
        let cfg = config(d, &emu, "");
        // One point, short quench and film: the fake camera's pattern has no front to fit.
        let text = std::fs::read_to_string(example("front-velocity.toml"))
            .unwrap()
            .replace(
                "points = [\n  { freq_hz = 80.0, accel_g = 0.89 },\n  { freq_hz = 80.0, accel_g = 0.91 },\n]",
                "points = [{ freq_hz = 80.0, accel_g = 0.89 }]",
            )
            .replace("observe_s = 20.0", "observe_s = 3.0")
            .replace("duration_s = 25.0", "duration_s = 2.0")
            .replace("settle_max_s = 30.0", "settle_max_s = 3.0")
            .replace("settle_s = 2.0", "settle_s = 1.0");
        assert!(
            text.contains("observe_s = 3.0") && !text.contains("0.91"),
            "{text}"
        );
        let file = d.join("front.toml");
        std::fs::write(&file, text).unwrap();
        let out = d.join("out");
        let o = shaker(&[
            "front",
            file.to_str().unwrap(),
            "--backend",
            "serial",
            "--config",
            cfg.to_str().unwrap(),
            "--json",
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let v: Value = serde_json::from_slice(&o.stdout).unwrap();
        eprintln!("serial front: {v}");
        assert_eq!(
            keys(&v),
            [
                "name",
                "points",
                "rig_time_s",
                "scene",
                "seed",
                "wall_time_s"
            ]
        );
        let p = &v["points"][0];
        assert_eq!(
            (p["freq_hz"].as_f64(), p["accel_g"].as_f64()),
            (Some(80.0), Some(0.89))
        );
        // Filmed at 2 frames/s for 3 s after the kick: pairs measured or frames skipped.
        let pairs = p["pairs_measured"].as_u64().unwrap() + p["frames_skipped"].as_u64().unwrap();
        assert!(pairs >= 4, "{p}");
        assert!(v["rig_time_s"].as_f64().unwrap() > 5.0, "{v}");
        let m = support::read_mcap(&recording(&out));
        assert!(m.topics.get("/camera/image").is_some_and(|f| f.len() >= 6));
        // The kick reached the emulated perturber; the drive is off on the generator itself.
        let st = emu.status();
        assert_eq!(st["kicks"].as_array().map(|k| k.len()), Some(1), "{st}");
        assert_eq!(st["fgen"]["output_on"], false);
    }
}

/// docs/lab-rig.md (README's "A lab rig"): its config and hold file parse as the daemon parses
/// them, and every `shaker` command it writes parses as the command line does.
#[test]
fn the_lab_rig_steps_are_what_the_code_parses() {
    use clap::Parser;
    let section =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/lab-rig.md"))
            .unwrap();
    let section = section.as_str();
    // The TOML blocks: shaker.toml, then hold.toml.
    let blocks: Vec<String> = section
        .split("```toml\n")
        .skip(1)
        .map(|b| {
            b.split("```")
                .next()
                .unwrap()
                .lines()
                .map(str::trim_start)
                .collect::<Vec<_>>()
                .join("\n")
        })
        .collect();
    assert_eq!(blocks.len(), 2, "{section}");
    let cfg =
        shaker_daemon::service::config::Config::from_toml_str(&blocks[0], Path::new("shaker.toml"))
            .unwrap();
    let shaker_daemon::service::config::BackendConfig::Serial(serial) = &cfg.backend else {
        panic!("not the serial backend")
    };
    assert!(serial.camera.is_some() && serial.perturber.is_some());
    serial.validate().unwrap();
    let hold = shaker_daemon::jobs::parse(&blocks[1], Some("hold.toml")).unwrap();
    assert_eq!(hold.kind(), "hold");
    hold.check_limits(&cfg.safety).unwrap();
    // The scan it ends with passes the daemon's checks against that config.
    let scan = std::fs::read_to_string(example("hysteresis.toml")).unwrap();
    let job = shaker_daemon::jobs::scan::ScanProtocol::parse(&scan, "hysteresis.toml").unwrap();
    job.check(cfg.safety.max_gamma_g).unwrap();
    if cfg!(feature = "genicam") {
        job.check_backend(&cfg.backend).unwrap();
    }
    // Every `shaker …` command, in code spans and indented blocks (spans may wrap lines).
    let flat = section.split_whitespace().collect::<Vec<_>>().join(" ");
    let mut commands: Vec<String> = flat
        .split('`')
        .skip(1)
        .step_by(2)
        .filter(|c| c.starts_with("shaker "))
        .map(String::from)
        .collect();
    commands.extend(
        section
            .lines()
            .map(str::trim)
            .filter(|l| l.starts_with("shaker "))
            .map(String::from),
    );
    assert!(
        commands
            .iter()
            .any(|c| c
                == "shaker scan examples/hysteresis.toml --backend serial --config shaker.toml"),
        "{commands:?}"
    );
    assert!(commands.len() >= 8, "{commands:?}");
    for c in &commands {
        if let Err(e) = shaker_daemon::cli::Cli::try_parse_from(c.split_whitespace()) {
            panic!("docs/lab-rig.md: `{c}` does not parse: {e}");
        }
    }
}
