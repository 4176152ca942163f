//! The loop's figures of merit on the simulated shaker, measured on the true plate acceleration
//! as `shaker sim control` reports them: the loop's acceptance bounds (rms error, overshoot,
//! settling, gain-step recovery, dropout abort).

use shaker_control::driver::{run_for, start};
use shaker_control::{ControlConfig, ControlLoop, LoopState};
use shaker_sim::shaker::{GainStep, ShakerParams, SimShaker};

use super::run::{SimControlSpec, metrics, run_sim_control};

fn spec(freq: f64, accel: f64, duration: f64, seed: u64) -> SimControlSpec {
    let mut s = SimControlSpec::new(freq, accel, duration, seed);
    s.shaker.gain_drift_pct_per_min = 1.0;
    s
}

/// Must show: default noise (0.01 g RMS at 10 kS/s) and 1 %/min gain drift, at 40/80/140 Hz ×
/// 0.5/0.93/2.5 g: rms error ≤ 0.1 %, overshoot ≤ 0.2 %, settled within 1 s of the ramp's end.
/// 12 s runs: the ramp takes ≤ 2.6 s and then ~9 s (≈ 180 updates) of holding are measured.
#[test]
fn holds_target_at_all_frequencies_and_amplitudes_with_drift() {
    for (i, f) in [40.0, 80.0, 140.0].into_iter().enumerate() {
        for (j, a) in [0.5, 0.93, 2.5].into_iter().enumerate() {
            let r = run_sim_control(&spec(f, a, 12.0, 10 + (3 * i + j) as u64)).unwrap();
            let ctx = format!("{f} Hz {a} g: {r:?}");
            assert!(!r.aborted, "{ctx}");
            assert!(r.rms_error_pct.unwrap() <= 0.1, "{ctx}");
            assert!(r.overshoot_pct <= 0.2, "{ctx}");
            assert!(r.settle_after_ramp_s.unwrap() <= 1.0, "{ctx}");
            assert!((r.final_true_g / a - 1.0).abs() < 0.005, "{ctx}");
        }
    }
}

/// Must show: a ±5 % amplifier gain step is recovered to within 0.1 % in ≤ 0.5 s; after the
/// −5 % step the recovery overshoots by ≤ 0.2 %.
#[test]
fn gain_steps_are_recovered_quickly_without_overshoot() {
    for f in [40.0, 80.0, 140.0] {
        for pct in [-5.0, 5.0] {
            let mut s = spec(f, 0.93, 8.0, 3);
            s.shaker.gain_step = Some(GainStep { pct, at_s: 4.0 });
            let r = run_sim_control(&s).unwrap();
            let ctx = format!("{f} Hz step {pct} %: {r:?}");
            assert!(!r.aborted, "{ctx}");
            assert!(r.gain_step_recovery_s.unwrap() <= 0.5, "{ctx}");
            if pct < 0.0 {
                assert!(r.gain_step_overshoot_pct.unwrap() <= 0.2, "{ctx}");
            }
        }
    }
}

/// Must show: accelerometer dropout aborts within 2 control updates, with the drive at 0 V and
/// a clear reason.
#[test]
fn dropout_aborts_within_two_updates_with_drive_at_zero() {
    let mut s = spec(80.0, 0.93, 10.0, 1);
    s.shaker.dropout_at_s = Some(5.0);
    let r = run_sim_control(&s).unwrap();
    assert!(r.aborted);
    assert!(r.updates_after_dropout.unwrap() <= 2, "{r:?}");
    assert_eq!(r.final_drive_volts, 0.0);
    assert_eq!(r.abort_code.as_deref(), Some("missing_samples"));
    assert!(r.abort_reason.unwrap().contains("dropout"));
    assert!(r.abort_time_s.unwrap() <= 5.0 + 2.0 * 0.05 + 1e-9);
}

/// Blocks that do not match the update window (137 samples against 500, and 1200 against 500 so
/// that one block completes two windows): the loop still holds 0.93 g at 80 Hz within its bounds
/// (rms error ≤ 0.1 %, overshoot ≤ 0.2 %); windows that straddle a drive change are discarded,
/// not mixed.
#[test]
fn holds_with_blocks_of_any_length() {
    for block_len in [137, 1200] {
        let mut sim = SimShaker::new(
            ShakerParams {
                block_len,
                gain_drift_pct_per_min: 1.0,
                ..ShakerParams::default()
            },
            4,
        )
        .unwrap();
        let mut lp = ControlLoop::new(ControlConfig::new(80.0, 0.93)).unwrap();
        sim.set_record_truth(true);
        start(&mut lp, &mut sim, 0.0).unwrap();
        run_for(&mut lp, &mut sim, 12.0, |_, _, _| {}).unwrap();
        let truth = sim.drain_truth();
        let m = metrics(&truth, 0.93, None);
        let ctx = format!("block {block_len}: {m:?}");
        println!("{ctx} updates {}", lp.updates());
        assert_eq!(lp.state(), LoopState::Holding, "{ctx}");
        assert!(m.rms_error_pct.unwrap() <= 0.1, "{ctx}");
        assert!(m.overshoot_pct <= 0.2, "{ctx}");
    }
}
