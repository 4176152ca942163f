//! The loop's safety behaviour and its settings, each run in virtual time on the simulated
//! shaker (a few simulated seconds each, so the whole set takes well under a second of CPU in
//! the test profile). Its figures of merit as `shaker sim control` measures them (settle time,
//! overshoot, rms error of the true plate acceleration) are tested with that command's
//! measurement, in `daemon/src/cli/sim_control/tests.rs`.

use super::*;
use shaker_drivers::AccelBlock;
use shaker_sim::shaker::{GainStep, ShakerParams, SimShaker};

/// Runs `cfg` on a shaker with `params` to `until_s`; returns the loop, the shaker and the
/// largest true per-cycle amplitude seen.
fn run_on(cfg: ControlConfig, params: ShakerParams, until_s: f64) -> (ControlLoop, SimShaker, f64) {
    let mut sim = SimShaker::new(params, 5).unwrap();
    let mut lp = ControlLoop::new(cfg).unwrap();
    sim.set_block_len(lp.window_len(sim.params().sample_rate_hz));
    sim.set_record_truth(true);
    start(&mut lp, &mut sim, 0.0).unwrap();
    let mut peak: f64 = 0.0;
    run_for(&mut lp, &mut sim, until_s, |_, _, sim| {
        for t in sim.drain_truth() {
            peak = peak.max(t.amplitude_g);
        }
    })
    .unwrap();
    (lp, sim, peak)
}

/// An amplifier 1000× too weak (a dead accelerometer) or 10× too strong fails the loop check: the loop
/// refuses with a reason naming the gain, and never drives above the check level.
#[test]
fn implausible_plant_gain_is_refused_by_the_loop_check() {
    for amp in [0.002, 20.0] {
        let params = ShakerParams {
            amp_gain_amps_per_volt: amp,
            ..ShakerParams::default()
        };
        let (lp, sim, _) = run_on(ControlConfig::new(80.0, 0.93), params, 2.0);
        assert_eq!(lp.state(), LoopState::Aborted);
        let reason = lp.abort_reason().unwrap();
        assert_eq!(reason.code(), "loop_check_failed", "{reason}");
        assert!(reason.to_string().contains("refusing"));
        assert_eq!(sim.effective_drive_volts(), 0.0);
        assert!(!sim.output_on());
        assert_eq!(lp.updates(), 3);
    }
}

/// The ADC clips when the gain jumps +80 % into a 1.5 g channel holding 0.93 g: abort on
/// saturation, drive 0.
#[test]
fn adc_saturation_aborts() {
    let params = ShakerParams {
        adc_full_scale_volts: 1.5,
        gain_step: Some(GainStep {
            pct: 80.0,
            at_s: 3.0,
        }),
        ..ShakerParams::default()
    };
    let (lp, sim, _) = run_on(ControlConfig::new(80.0, 0.93), params, 5.0);
    assert_eq!(lp.abort_reason().map(|r| r.code()), Some("saturation"));
    assert_eq!(sim.effective_drive_volts(), 0.0);
}

/// A target the drive limit cannot reach is refused after the loop check, before ramping.
#[test]
fn unreachable_target_is_refused_at_the_drive_limit() {
    let cfg = ControlConfig {
        max_drive_volts: 1.0,
        ..ControlConfig::new(80.0, 2.5)
    };
    let (lp, sim, peak) = run_on(cfg, ShakerParams::default(), 3.0);
    assert_eq!(lp.abort_reason().map(|r| r.code()), Some("drive_limit"));
    assert_eq!(sim.effective_drive_volts(), 0.0);
    assert!(peak < 0.1, "drove to {peak} g");
}

/// Sans-I/O faults: NaN samples and a repeated (stale) block each abort at once with drive 0.
#[test]
fn nan_and_stale_blocks_abort() {
    let block = |t0: f64, v: f64| AccelBlock {
        t0_s: t0,
        sample_rate_hz: 10_000.0,
        samples_g: vec![v; 500],
    };
    let mut lp = ControlLoop::new(ControlConfig::new(80.0, 0.93)).unwrap();
    lp.start(0.0).unwrap();
    assert!(lp.update(&block(0.0, 0.0)).abort_reason.is_none());
    let out = lp.update(&block(0.05, f64::NAN));
    assert_eq!(out.abort_reason.map(|r| r.code()), Some("not_a_number"));
    assert_eq!((out.drive_volts, out.output_on), (0.0, false));

    let mut lp = ControlLoop::new(ControlConfig::new(80.0, 0.93)).unwrap();
    lp.start(0.0).unwrap();
    lp.update(&block(0.0, 0.0));
    let out = lp.update(&block(0.0, 0.0));
    assert_eq!(out.abort_reason.map(|r| r.code()), Some("stale_samples"));
    assert_eq!(out.drive_volts, 0.0);

    // a gap of 0.2 s in the stream is missing samples
    let mut lp = ControlLoop::new(ControlConfig::new(80.0, 0.93)).unwrap();
    lp.start(0.0).unwrap();
    lp.update(&block(0.0, 0.0));
    let out = lp.update(&block(0.25, 0.0));
    assert_eq!(out.abort_reason.map(|r| r.code()), Some("missing_samples"));

    // An aborted loop refuses to start until reset; then it starts a fresh stream.
    assert!(lp.start(1.0).is_err());
    assert!(lp.set_target_g(0.5).is_err());
    lp.reset();
    assert_eq!(lp.state(), LoopState::Idle);
    let out = lp.start(1.0).unwrap();
    assert_eq!(out.state, LoopState::LoopCheck);
    assert!(out.abort_reason.is_none());
    assert!(lp.update(&block(1.0, 0.0)).abort_reason.is_none());
}

/// Changing the set point while running: up is approached from below, down from above, and
/// ramping down ends with the output off. Noise-free plant, so "never crosses" is checked to
/// 0.01 %.
#[test]
fn set_target_and_ramp_down_approach_without_crossing() {
    let params = ShakerParams {
        noise_g: 0.0,
        ..ShakerParams::default()
    };
    let mut sim = SimShaker::new(params, 1).unwrap();
    let mut lp = ControlLoop::new(ControlConfig::new(80.0, 0.5)).unwrap();
    sim.set_block_len(lp.window_len(10_000.0));
    sim.set_record_truth(true);
    start(&mut lp, &mut sim, 0.0).unwrap();
    run_for(&mut lp, &mut sim, 3.0, |_, _, _| {}).unwrap();
    assert_eq!(lp.state(), LoopState::Holding);
    sim.drain_truth();

    lp.set_target_g(0.93).unwrap();
    assert_eq!(lp.state(), LoopState::Ramping);
    run_for(&mut lp, &mut sim, 6.0, |_, _, _| {}).unwrap();
    let up = sim.drain_truth();
    let max = up.iter().map(|t| t.amplitude_g).fold(0.0, f64::max);
    assert!(max <= 0.93 * 1.0001, "went up to {max}");
    assert!((sim.true_fundamental_g() / 0.93 - 1.0).abs() < 1e-3);
    assert_eq!(lp.state(), LoopState::Holding);

    lp.set_target_g(0.6).unwrap();
    run_for(&mut lp, &mut sim, 9.0, |_, _, _| {}).unwrap();
    let down = sim.drain_truth();
    let min = down
        .iter()
        .map(|t| t.amplitude_g)
        .fold(f64::INFINITY, f64::min);
    assert!(min >= 0.6 * 0.9999, "went down to {min}");
    assert!((sim.true_fundamental_g() / 0.6 - 1.0).abs() < 1e-3);

    lp.ramp_down();
    assert_eq!(lp.state(), LoopState::RampingDown);
    let out = run_for(&mut lp, &mut sim, 20.0, |_, _, _| {}).unwrap();
    assert_eq!(out.last.state, LoopState::Stopped);
    assert_eq!(lp.state(), LoopState::Stopped);
    assert!(!sim.output_on());
    assert_eq!(sim.effective_drive_volts(), 0.0);
    // the ramp down took about 0.6 g / (1 g/s)
    assert!(out.last.t_s < 9.0 + 0.6 + 0.3, "{}", out.last.t_s);

    // A stopped loop starts again (with a new loop check) after the shaker idled unread.
    sim.advance(2.0);
    lp.set_target_g(0.8).unwrap(); // for the next start
    let t = sim.time_s();
    start(&mut lp, &mut sim, t).unwrap();
    assert_eq!(lp.state(), LoopState::LoopCheck);
    run_for(&mut lp, &mut sim, t + 3.0, |_, _, _| {}).unwrap();
    assert_eq!(lp.state(), LoopState::Holding);
    assert!((sim.true_fundamental_g() / 0.8 - 1.0).abs() < 1e-3);
}

/// The demodulated entry (an SR830's R, θ): a plant of gain 1.7 g/V with 0.05 % reading noise
/// is brought to the target and held; a reading with an old timestamp aborts.
#[test]
fn demodulated_readings_drive_the_loop() {
    use rand::{SeedableRng, rngs::StdRng};
    use rand_distr::{Distribution, StandardNormal};
    let mut rng = StdRng::seed_from_u64(3);
    let mut lp = ControlLoop::new(ControlConfig::new(80.0, 0.93)).unwrap();
    let mut out = lp.start(0.0).unwrap();
    let mut max_true: f64 = 0.0;
    for n in 1..200 {
        let true_g = 1.7 * out.drive_volts;
        max_true = max_true.max(true_g);
        let z: f64 = StandardNormal.sample(&mut rng);
        out = lp.update_demodulated(&DemodReading {
            t_s: n as f64 * 0.1,
            amplitude_g: true_g * (1.0 + 5e-4 * z),
            phase_rad: 0.1,
            thd: None,
            amplitude_sigma_g: None,
        });
    }
    assert_eq!(out.state, LoopState::Holding);
    assert!((1.7 * out.drive_volts / 0.93 - 1.0).abs() < 1e-3);
    assert!(max_true <= 0.93 * 1.002);
    let out = lp.update_demodulated(&DemodReading {
        t_s: 1.0,
        amplitude_g: 0.93,
        phase_rad: 0.1,
        thd: None,
        amplitude_sigma_g: None,
    });
    assert_eq!(out.abort_reason.map(|r| r.code()), Some("stale_samples"));
}

/// Warning and abort bands count only when exceeded for N updates in a row: readings 3 % high
/// raise the warning on the 3rd update; 15 % high abort on the 3rd, with the drive at 0.
#[test]
fn warning_and_abort_bands_are_held_for_n_updates() {
    let mut lp = ControlLoop::new(ControlConfig::new(80.0, 0.93)).unwrap();
    let mut out = lp.start(0.0).unwrap();
    let mut t = 0.0;
    let mut read = |lp: &mut ControlLoop, g: f64| {
        t += 0.05;
        lp.update_demodulated(&DemodReading {
            t_s: t,
            amplitude_g: g,
            phase_rad: 0.0,
            thd: None,
            amplitude_sigma_g: Some(1e-4),
        })
    };
    while out.state != LoopState::Holding {
        let g = 1.5 * out.drive_volts;
        out = read(&mut lp, g);
        assert!(out.updates < 100);
    }
    for n in 1..=3 {
        out = read(&mut lp, 0.93 * 1.03);
        assert_eq!(out.warning, n == 3, "update {n}");
    }
    out = read(&mut lp, 0.93);
    assert!(!out.warning);
    for n in 1..=3 {
        out = read(&mut lp, 0.93 * 1.15);
        assert_eq!(out.state == LoopState::Aborted, n == 3, "update {n}");
    }
    assert_eq!(out.abort_reason.map(|r| r.code()), Some("abort_band"));
    assert_eq!((out.drive_volts, out.output_on), (0.0, false));
}

/// A timeout from the accelerometer counts as a missed update; one aborts by default.
#[test]
fn a_timeout_is_a_missed_update() {
    let mut lp = ControlLoop::new(ControlConfig::new(80.0, 0.93)).unwrap();
    lp.start(0.0).unwrap();
    let out = lp.report_missing("timeout");
    assert_eq!(out.abort_reason.map(|r| r.code()), Some("missing_samples"));
    let cfg = ControlConfig {
        max_missed_updates: 2,
        ..ControlConfig::new(80.0, 0.93)
    };
    let mut lp = ControlLoop::new(cfg).unwrap();
    lp.start(0.0).unwrap();
    assert!(lp.report_missing("timeout").abort_reason.is_none());
    assert!(lp.report_missing("timeout").abort_reason.is_some());
}

#[test]
fn bad_settings_are_refused_by_name() {
    let bad = |cfg: ControlConfig| match ControlLoop::new(cfg) {
        Err(ControlError::InvalidConfig { field, .. }) => field,
        other => panic!("accepted: {other:?}"),
    };
    assert_eq!(bad(ControlConfig::new(80.0, -1.0)), "target_g");
    assert_eq!(bad(ControlConfig::new(80.0, 9.0)), "target_g");
    assert_eq!(bad(ControlConfig::new(f64::NAN, 1.0)), "freq_hz");
    assert_eq!(
        bad(ControlConfig {
            convergence: 1.5,
            ..ControlConfig::new(80.0, 1.0)
        }),
        "convergence"
    );
    let mut lp = ControlLoop::new(ControlConfig::new(80.0, 1.0)).unwrap();
    assert!(lp.set_target_g(f64::INFINITY).is_err());
    assert_eq!(lp.target_g(), 1.0);
}

mod properties {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig {
            cases: 64,
            rng_seed: proptest::test_runner::RngSeed::Fixed(2),
            failure_persistence: None,
            ..ProptestConfig::default()
        })]

        /// Over random plants (resonances, masses, amplifier gain over 4 decades, noise, drift),
        /// frequencies and targets, the loop either holds the target (within 1 % at the end and
        /// never more than 1 % above it) or stops cleanly (aborted with a reason, drive 0,
        /// output off) — it never runs away, never commands NaN, more than its limit or a
        /// step beyond the slew limit.
        #[test]
        fn holds_or_stops_cleanly(
            suspension_hz in 3.0f64..30.0,
            suspension_zeta in 0.05f64..0.6,
            armature_hz in 1000.0f64..4500.0,
            armature_zeta in 0.01f64..0.1,
            payload_kg in 0.5f64..8.0,
            log_amp in -2.5f64..1.5,
            noise_g in 0.0f64..0.05,
            drift in -3.0f64..3.0,
            freq in 40.0f64..140.0,
            target in 0.3f64..3.0,
            seed in 0u64..1000,
        ) {
            let mut params = ShakerParams {
                amp_gain_amps_per_volt: 10f64.powf(log_amp),
                noise_g,
                gain_drift_pct_per_min: drift,
                ..ShakerParams::default()
            };
            params.plant.suspension_hz = suspension_hz;
            params.plant.suspension_damping_ratio = suspension_zeta;
            params.plant.armature_hz = armature_hz;
            params.plant.armature_damping_ratio = armature_zeta;
            params.plant.payload_mass_kg = payload_kg;
            let mut sim = SimShaker::new(params, seed).unwrap();
            let mut lp = ControlLoop::new(ControlConfig::new(freq, target)).unwrap();
            sim.set_block_len(lp.window_len(10_000.0));
            sim.set_record_truth(true);
            start(&mut lp, &mut sim, 0.0).unwrap();
            let max_drive = lp.config().max_drive_volts;
            let max_step = lp.config().max_slew_volts_per_s * 0.05 * 1.25; // windows ≤ 62.5 ms
            let mut peak: f64 = 0.0;
            let mut bad_drive = None;
            let mut prev = 0.0;
            run_for(&mut lp, &mut sim, 6.0, |out, _, sim| {
                let slewed = out.output_on && (out.drive_volts - prev).abs() > max_step;
                if !(out.drive_volts.is_finite() && out.drive_volts <= max_drive) || slewed {
                    bad_drive = Some(out.drive_volts);
                }
                prev = out.drive_volts;
                for t in sim.drain_truth() {
                    peak = peak.max(t.amplitude_g);
                }
            }).unwrap();
            prop_assert!(bad_drive.is_none(), "drive {:?}", bad_drive);
            prop_assert!(peak.is_finite());
            if lp.state() == LoopState::Aborted {
                prop_assert!(lp.abort_reason().is_some());
                prop_assert_eq!(sim.effective_drive_volts(), 0.0);
                prop_assert!(!sim.output_on());
            } else {
                prop_assert_eq!(lp.state(), LoopState::Holding);
                // Tolerance: 1 % plus 4 standard deviations of one window's amplitude estimate
                // (noise σ√(2/N)), since at high noise and low targets the noise itself moves
                // the held amplitude by that much.
                let n = lp.window_len(10_000.0) as f64;
                let tol = 0.01 + 4.0 * noise_g * (2.0 / n).sqrt() / target;
                let final_err = sim.true_fundamental_g() / target - 1.0;
                prop_assert!(final_err.abs() < tol, "final error {} (tol {})", final_err, tol);
                prop_assert!(peak <= target * (1.0 + tol), "peak {} for target {}", peak, target);
            }
        }
    }
}

/// A function generator with a floor, as a 33220A at high impedance (10 mV peak): an amplitude
/// below it leaves the output off. Its plant gain is 1.36 g/V; the lock-in reads the
/// accelerometer noise (0.8 mg in its bandwidth) with it.
struct FloorGenerator {
    volts: f64,
    on: bool,
}

impl FloorGenerator {
    const FLOOR_V: f64 = 0.01;
    const GAIN: f64 = 1.36;
    fn made_volts(&self) -> f64 {
        if self.on && self.volts >= Self::FLOOR_V {
            self.volts
        } else {
            0.0
        }
    }
    fn reading(&self, t_s: f64) -> DemodReading {
        DemodReading {
            t_s,
            amplitude_g: (Self::GAIN * self.made_volts()).hypot(8e-4),
            phase_rad: 0.1,
            thd: None,
            amplitude_sigma_g: None,
        }
    }
}

impl shaker_drivers::DriveSource for FloorGenerator {
    type Error = shaker_drivers::error::BasicError;
    fn set_frequency_hz(&mut self, _: f64) -> Result<(), Self::Error> {
        Ok(())
    }
    fn set_amplitude_volts(&mut self, v: f64) -> Result<(), Self::Error> {
        self.volts = v;
        Ok(())
    }
    fn set_output(&mut self, on: bool) -> Result<(), Self::Error> {
        self.on = on;
        Ok(())
    }
    fn max_amplitude_volts(&self) -> f64 {
        10.0
    }
    fn min_amplitude_volts(&self) -> f64 {
        Self::FLOOR_V
    }
}

impl shaker_drivers::Accelerometer for FloorGenerator {
    type Error = shaker_drivers::error::BasicError;
    fn read_block(&mut self) -> Result<AccelBlock, Self::Error> {
        Err(shaker_drivers::error::BasicError::new(
            shaker_drivers::ErrorKind::Other,
            "a lock-in: demodulated readings only",
        ))
    }
    fn sample_rate_hz(&self) -> f64 {
        10_000.0
    }
}

/// A protocol's approach from rest at 1 g/s in 0.1 s steps (the first target 0.094 g) on a
/// generator whose floor is above the safe check drive for that target (0.0047 V): the loop
/// waits with the drive off until the target allows a check drive the generator makes, then
/// checks the plant (1.36 g/V, not the noise) and holds 0.85 g, never above it. A target that
/// stays too small is refused with the reason, the drive off.
#[test]
fn the_loop_check_waits_for_a_drive_the_source_can_make() {
    let cfg = ControlConfig {
        ramp_rate_g_per_s: 3.0,
        ..ControlConfig::new(80.0, 0.85 / 9.0)
    };
    let mut lp = ControlLoop::new(cfg.clone()).unwrap();
    let mut generator = FloorGenerator {
        volts: 0.0,
        on: false,
    };
    let mut out = start(&mut lp, &mut generator, 0.0).unwrap();
    let mut max_true: f64 = 0.0;
    for n in 1..=100 {
        if n < 9 {
            lp.set_target_g(0.85 * f64::from(n + 1) / 9.0).unwrap();
        }
        let r = generator.reading(n as f64 * 0.1);
        max_true = max_true.max(FloorGenerator::GAIN * generator.made_volts());
        out = step_demodulated(
            &mut lp,
            &mut generator,
            Ok::<_, shaker_drivers::error::BasicError>(r),
        )
        .unwrap();
        assert!(out.abort_reason.is_none(), "update {n}: {out:?}");
        assert!(
            !out.output_on || out.drive_volts >= FloorGenerator::FLOOR_V,
            "update {n}: {out:?}"
        );
    }
    assert_eq!(out.state, LoopState::Holding, "{out:?}");
    let k = lp.gain_g_per_volt().unwrap();
    assert!((k / FloorGenerator::GAIN - 1.0).abs() < 0.01, "gain {k}");
    assert!(max_true <= 0.85 * 1.002, "{max_true}");

    // A hold at 0.05 g: a safe check drive (0.0025 V) is below the floor for good.
    let mut lp = ControlLoop::new(ControlConfig::new(80.0, 0.05)).unwrap();
    let mut generator = FloorGenerator {
        volts: 0.0,
        on: false,
    };
    let mut out = start(&mut lp, &mut generator, 0.0).unwrap();
    for n in 1..=3 {
        let r = generator.reading(n as f64 * 0.1);
        out = step_demodulated(
            &mut lp,
            &mut generator,
            Ok::<_, shaker_drivers::error::BasicError>(r),
        )
        .unwrap();
        assert_eq!(generator.made_volts(), 0.0);
    }
    let reason = out.abort_reason.expect("refused");
    assert_eq!(reason.code(), "loop_check_below_drive_floor");
    assert!(
        reason.to_string().contains("smallest amplitude"),
        "{reason}"
    );
    // One sentence for the operator: no run of spaces from a broken line continuation.
    assert!(!reason.to_string().contains("  "), "{reason}");
    assert_eq!((out.drive_volts, out.output_on), (0.0, false));
}
