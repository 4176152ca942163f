//! End-to-end checks of `shaker sim bead` and `shaker sim energy-curve`: the contracted flags
//! and JSON keys, and bad parameters as a clear error with a non-zero exit.

use std::process::Command;

fn shaker() -> Command {
    Command::new(env!("CARGO_BIN_EXE_shaker-e2e"))
}

fn json(args: &[&str]) -> serde_json::Value {
    let out = shaker().args(args).output().expect("run shaker");
    assert!(
        out.status.success(),
        "shaker {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("stdout is JSON")
}

#[test]
fn sim_bead_json_has_the_issue_keys() {
    // The contracted command line, shortened to 2 s of simulated time.
    let v = json(&[
        "sim",
        "bead",
        "--freq",
        "80",
        "--accel",
        "0.9",
        "--alpha-plate",
        "0.9",
        "--alpha-bead",
        "0.9",
        "--perturb-rate",
        "100",
        "--perturb-dist",
        "gauss",
        "--transient",
        "0.5",
        "--duration",
        "1.5",
        "--seed",
        "1",
        "--method",
        "exact",
        "--json",
    ]);
    for k in [
        "mean_energy",
        "e0",
        "e1",
        "impacts",
        "perturbations",
        "locked_fraction",
        "first_lock_time_s",
        "wall_time_s",
    ] {
        assert!(v.get(k).is_some(), "missing key {k}: {v}");
    }
    assert!(
        v.get("impact_times").is_none(),
        "impact_times only when asked"
    );
    // E0 = a²/(16π²f²) for a = 0.9 g, f = 80 Hz.
    let e0 = (0.9f64 * 9.80665).powi(2) / (16.0 * std::f64::consts::PI.powi(2) * 6400.0);
    assert!((v["e0"].as_f64().unwrap() - e0).abs() < 1e-15);
}

#[test]
fn fixed_step_drop_with_recorded_impacts() {
    let v = json(&[
        "sim",
        "bead",
        "--method",
        "fixed-step",
        "--dt",
        "5e-5",
        "--drop-height",
        "0.001",
        "--record-impacts",
        "5",
        "--perturb-rate",
        "0",
        "--transient",
        "0",
        "--duration",
        "0.5",
        "--json",
    ]);
    let t = v["impact_times"].as_array().unwrap();
    let s = v["impact_speeds"].as_array().unwrap();
    assert_eq!((t.len(), s.len()), (5, 5));
    // First impact near the free-fall time √(2h/g) ≈ 14.3 ms (the plate moves by ≤ 35 µm).
    let t0 = t[0].as_f64().unwrap();
    assert!(t0 > 0.010 && t0 < 0.019, "{t0}");
}

#[test]
fn energy_curve_json_rows_and_csv() {
    let v = json(&[
        "sim",
        "energy-curve",
        "--freq",
        "80",
        "--accels",
        "0.66,1.1",
        "--perturb-rates",
        "1:100:3",
        "--transient",
        "0",
        "--duration",
        "2",
        "--json",
    ]);
    let rows = v["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 6);
    for r in rows {
        for k in ["accel", "perturb_rate", "mean_energy", "e0", "e1"] {
            assert!(r.get(k).is_some(), "row lacks {k}: {r}");
        }
    }
    let out = shaker()
        .args([
            "sim",
            "energy-curve",
            "--accels",
            "0.9",
            "--perturb-rates",
            "10,20",
        ])
        .args(["--transient", "0", "--duration", "1", "--csv"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert_eq!(
        text.lines().next(),
        Some("accel,perturb_rate,mean_energy,e0,e1")
    );
    assert_eq!(text.lines().count(), 3);
}

#[test]
fn energy_curve_writes_an_svg_plot() {
    let path = std::env::temp_dir().join(format!("shaker-e2e-curve-{}.svg", std::process::id()));
    let out = shaker()
        .args([
            "sim",
            "energy-curve",
            "--accels",
            "0.9",
            "--perturb-rates",
            "1:100:3",
        ])
        .args(["--transient", "0", "--duration", "1", "--plot"])
        .arg(&path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let svg = std::fs::read_to_string(&path).unwrap();
    let _ = std::fs::remove_file(&path);
    assert!(svg.starts_with("<svg"));
    assert!(svg.contains("E1 = g²/(8f²)"));
}

#[test]
fn bad_parameters_are_a_clear_error() {
    for (args, name) in [
        (vec!["sim", "bead", "--alpha-plate", "1.5"], "alpha_plate"),
        (vec!["sim", "bead", "--freq=-80"], "freq_hz"),
        (
            vec!["sim", "bead", "--method", "fixed-step", "--dt", "0.1"],
            "dt_s",
        ),
        (
            vec!["sim", "energy-curve", "--perturb-rates", "0:10:3"],
            "perturb-rates",
        ),
    ] {
        let out = shaker().args(&args).output().unwrap();
        assert!(!out.status.success(), "{args:?} succeeded");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains(name),
            "{args:?}: stderr does not name {name}:\n{err}"
        );
    }
}
