//! End-to-end: the real `shaker sim control` binary, its JSON contract and its argument errors.

use std::process::Command;

fn shaker() -> Command {
    Command::new(env!("CARGO_BIN_EXE_shaker-e2e"))
}

fn run_json(args: &[&str]) -> serde_json::Value {
    let out = shaker().args(args).output().expect("run shaker");
    assert!(
        out.status.success(),
        "shaker {args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("stdout is one JSON object")
}

/// The contracted command: every contracted key is present with the right type, and the figures
/// meet the contracted bounds (this is the default noise, no drift: the tightest bounds apply).
#[test]
fn sim_control_json_has_the_contracted_keys_and_holds_the_target() {
    let v = run_json(&[
        "sim",
        "control",
        "--freq",
        "80",
        "--accel",
        "0.93",
        "--duration",
        "60",
        "--seed",
        "1",
        "--json",
    ]);
    for key in [
        "settle_time_s",
        "overshoot_pct",
        "rms_error_pct",
        "max_error_pct",
        "aborted",
        "abort_reason",
        "final_drive_volts",
        "updates",
        "wall_time_s",
    ] {
        assert!(v.get(key).is_some(), "missing key `{key}` in {v}");
    }
    assert_eq!(v["aborted"], false);
    assert!(v["abort_reason"].is_null());
    let settle = v["settle_time_s"].as_f64().unwrap();
    assert!(settle > 0.0 && settle < 3.0, "settle {settle}");
    assert!(v["overshoot_pct"].as_f64().unwrap() <= 0.2);
    assert!(v["rms_error_pct"].as_f64().unwrap() <= 0.1);
    assert!(v["max_error_pct"].as_f64().unwrap() < 1.0);
    // 60 s at one update per 50 ms
    assert_eq!(v["updates"].as_u64().unwrap(), 1200);
    let drive = v["final_drive_volts"].as_f64().unwrap();
    assert!(drive > 0.1 && drive < 4.0, "drive {drive}");
    assert!(v["wall_time_s"].as_f64().unwrap() > 0.0);
}

/// The same seed gives the same figures (wall time aside).
#[test]
fn sim_control_is_deterministic_for_a_seed() {
    let args = [
        "sim",
        "control",
        "--freq",
        "140",
        "--accel",
        "2.5",
        "--duration",
        "5",
        "--seed",
        "7",
        "--json",
        "--gain-drift-pct-per-min",
        "1",
    ];
    let (a, b) = (run_json(&args), run_json(&args));
    for key in [
        "rms_error_pct",
        "overshoot_pct",
        "final_drive_volts",
        "settle_time_s",
    ] {
        assert_eq!(a[key], b[key], "{key}");
    }
}

#[test]
fn sim_control_dropout_aborts_with_a_reason_and_zero_drive() {
    let v = run_json(&[
        "sim",
        "control",
        "--freq",
        "80",
        "--accel",
        "0.93",
        "--duration",
        "10",
        "--accel-dropout-at",
        "4",
        "--json",
    ]);
    assert_eq!(v["aborted"], true);
    assert_eq!(v["final_drive_volts"].as_f64().unwrap(), 0.0);
    assert!(v["abort_reason"].as_str().unwrap().contains("dropout"));
    assert!(v["updates_after_dropout"].as_u64().unwrap() <= 2);
}

#[test]
fn sim_control_gain_step_takes_a_negative_percentage() {
    let v = run_json(&[
        "sim",
        "control",
        "--freq",
        "80",
        "--accel",
        "0.93",
        "--duration",
        "6",
        "--gain-step",
        "-5@3",
        "--json",
    ]);
    assert_eq!(v["aborted"], false);
    assert!(v["gain_step_recovery_s"].as_f64().unwrap() <= 0.5);
}

fn assert_refused(args: &[&str], needle: &str) {
    let out = shaker().args(args).output().expect("run shaker");
    assert!(!out.status.success(), "{args:?} was accepted");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(needle),
        "stderr for {args:?} lacks `{needle}`:\n{err}"
    );
    assert!(out.stdout.is_empty(), "printed a result for bad input");
}

#[test]
fn bad_arguments_give_a_clear_error_and_nonzero_exit() {
    let base = ["sim", "control", "--freq", "80", "--duration", "10"];
    assert_refused(&[&base[..], &["--accel", "-1"]].concat(), "--accel");
    assert_refused(&[&base[..], &["--accel", "9"]].concat(), "target_g");
    assert_refused(&[&base[..], &["--accel", "abc"]].concat(), "abc");
    assert_refused(
        &[&base[..], &["--accel", "1", "--gain-step", "5"]].concat(),
        "PCT@SECONDS",
    );
    assert_refused(
        &[
            "sim",
            "control",
            "--freq",
            "0",
            "--accel",
            "1",
            "--duration",
            "1",
        ],
        "--freq",
    );
    assert_refused(
        &["sim", "control", "--freq", "80", "--accel", "1"],
        "--duration",
    );
}
