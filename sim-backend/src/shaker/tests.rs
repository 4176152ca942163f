//! Checks of the simulated shaker against its own analytic steady state and its noise model.

use super::*;

fn shaker(params: ShakerParams, seed: u64) -> SimShaker {
    SimShaker::new(params, seed).unwrap()
}

fn drive(s: &mut SimShaker, freq: f64, volts: f64) {
    s.set_frequency_hz(freq).unwrap();
    s.set_amplitude_volts(volts).unwrap();
    s.set_output(true).unwrap();
}

#[test]
fn same_seed_same_bits_other_seed_other_bits() {
    let run = |seed| {
        let mut s = shaker(ShakerParams::default(), seed);
        drive(&mut s, 80.0, 0.5);
        (0..4)
            .flat_map(|_| s.read_block().unwrap().samples_g)
            .collect::<Vec<f64>>()
    };
    let (a, b, c) = (run(3), run(3), run(4));
    assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()));
    assert!(a != c);
}

/// After the suspension transient has decayed (τ = 1/(ζ ω_s) = 80 ms; 3 s is 37 τ), the
/// per-cycle fit of the simulated plate acceleration equals the exact discrete steady state
/// computed from the transfer function, to 1e-4 (what remains is the leakage of the 2nd and 3rd
/// harmonics into a one-cycle fit whose length is rounded to whole samples).
#[test]
fn true_fundamental_matches_analytic_steady_state() {
    for (f, v) in [(40.0, 0.3), (80.0, 1.0), (140.0, 2.0)] {
        let mut s = shaker(ShakerParams::default(), 1);
        drive(&mut s, f, v);
        s.advance(3.0);
        let sim = s.true_fundamental_g();
        let exact = s.steady_fundamental_g();
        assert!((sim / exact - 1.0).abs() < 1e-4, "{f} Hz: {sim} vs {exact}");
        // The plate motion's fundamental agrees too, and it is the mass line Bl·g/(m1+m2)/G
        // within the resonances' few-% effect.
        let plate = s.true_plate();
        let w = TAU * f;
        let a1 = plate.harmonics[0].amplitude_m * w * w / G;
        assert!((a1 / exact - 1.0).abs() < 1e-12);
        let mass_line = 2.0 * 20.0 / 3.0 * v / G;
        assert!(
            (exact / mass_line - 1.0).abs() < 0.08,
            "{exact} vs {mass_line}"
        );
    }
}

/// Harmonic distortion: at full drive the 2nd and 3rd harmonics of the plate acceleration are
/// hd2 and hd3 of the fundamental, up to the plant's response at 2f, 3f relative to f (in the
/// mass line within 2 % at 80 Hz) and the cubic's 3/4 h3 A³ contribution to the fundamental.
#[test]
fn harmonic_distortion_is_as_configured() {
    let p = ShakerParams::default();
    let mut s = shaker(p.clone(), 1);
    drive(&mut s, 80.0, p.max_drive_volts);
    let plate = s.true_plate();
    let acc = |h: &Harmonic| h.amplitude_m * (TAU * 80.0 * h.order as f64).powi(2);
    let a1 = acc(&plate.harmonics[0]);
    let r2 = acc(&plate.harmonics[1]) / a1;
    let r3 = acc(&plate.harmonics[2]) / a1;
    assert!((r2 / p.hd2_at_full_drive - 1.0).abs() < 0.03, "HD2 {r2}");
    assert!((r3 / p.hd3_at_full_drive - 1.0).abs() < 0.03, "HD3 {r3}");
}

/// With the drive off, the samples are the noise alone: RMS = noise_g within 3 % (20 000
/// samples give the RMS to 0.5 %), mean 0 within 4σ/√N.
#[test]
fn noise_rms_is_as_configured() {
    let mut s = shaker(ShakerParams::default(), 9);
    let mut ys = Vec::new();
    for _ in 0..40 {
        ys.extend(s.read_block().unwrap().samples_g);
    }
    let n = ys.len() as f64;
    let mean = ys.iter().sum::<f64>() / n;
    let rms = (ys.iter().map(|y| y * y).sum::<f64>() / n).sqrt();
    assert!((rms / 0.01 - 1.0).abs() < 0.03, "rms {rms}");
    assert!(mean.abs() < 4.0 * 0.01 / n.sqrt(), "mean {mean}");
}

/// Without noise, samples are whole ADC codes (LSB = 2·5 V/2¹⁶ at 1 V/g) and clip at the full
/// scale.
#[test]
fn samples_are_quantised_and_clip_at_full_scale() {
    let p = ShakerParams {
        noise_g: 0.0,
        adc_full_scale_volts: 1.0,
        ..ShakerParams::default()
    };
    let lsb_g = 2.0 / 65536.0;
    let mut s = shaker(p, 1);
    drive(&mut s, 80.0, 2.0); // ≈ 2.7 g into a 1 g channel
    s.advance(1.0);
    let b = s.read_block().unwrap();
    for y in &b.samples_g {
        let code = y / lsb_g;
        assert!((code - code.round()).abs() < 1e-9);
    }
    let peak = b.samples_g.iter().fold(0.0f64, |m, y| m.max(y.abs()));
    assert!(peak >= 1.0 - lsb_g && peak <= 1.0, "peak {peak}");
    assert_eq!(s.full_scale_g(), 1.0);
}

/// 1 %/min linear drift: after 60 s the steady amplitude is 1.01 × (to the 1e-4 of the
/// steady-state comparison); a −5 % step at 2 s scales it by 0.95.
#[test]
fn gain_drift_and_step_scale_the_amplitude() {
    let base = {
        let mut s = shaker(ShakerParams::default(), 1);
        drive(&mut s, 80.0, 0.7);
        s.advance(60.0);
        s.true_fundamental_g()
    };
    let mut s = shaker(
        ShakerParams {
            gain_drift_pct_per_min: 1.0,
            ..ShakerParams::default()
        },
        1,
    );
    drive(&mut s, 80.0, 0.7);
    s.advance(60.0);
    // The drift is evaluated at the middle of each 50 ms block: the last cycle sees the gain of
    // 25 ms before 60 s, 4e-6 below 1.01.
    let ratio = s.true_fundamental_g() / base;
    assert!((ratio - 1.01).abs() < 1e-4, "ratio {ratio}");
    let mut s = shaker(
        ShakerParams {
            gain_step: Some(GainStep {
                pct: -5.0,
                at_s: 2.0,
            }),
            ..ShakerParams::default()
        },
        1,
    );
    drive(&mut s, 80.0, 0.7);
    s.advance(1.9);
    let before = s.true_fundamental_g();
    s.advance(2.0);
    let after = s.true_fundamental_g();
    assert!((after / before - 0.95).abs() < 2e-4, "{after} / {before}");
    assert!((s.gain_factor(3.0) - 0.95).abs() < 1e-12);
}

#[test]
fn dropout_times_out_and_time_still_advances() {
    let mut s = shaker(
        ShakerParams {
            dropout_at_s: Some(0.1),
            ..ShakerParams::default()
        },
        1,
    );
    drive(&mut s, 80.0, 0.5);
    assert!(s.read_block().is_ok());
    assert!(s.read_block().is_ok());
    let t = s.time_s();
    let e = s.read_block().unwrap_err();
    assert_eq!(shaker_drivers::Error::kind(&e), ErrorKind::Timeout);
    assert!(s.time_s() > t);
}

#[test]
fn bad_parameters_and_settings_are_refused_by_name() {
    let e = SimShaker::new(
        ShakerParams {
            noise_g: -1.0,
            ..ShakerParams::default()
        },
        1,
    )
    .unwrap_err();
    assert_eq!(e.field, "noise_g");
    let mut p = ShakerParams::default();
    p.plant.armature_hz = 6000.0;
    assert_eq!(SimShaker::new(p, 1).unwrap_err().field, "plant.armature_hz");
    let mut s = shaker(ShakerParams::default(), 1);
    assert!(s.set_amplitude_volts(5.1).is_err());
    assert!(s.set_amplitude_volts(f64::NAN).is_err());
    assert!(s.set_frequency_hz(-3.0).is_err());
}

/// Block timestamps are contiguous on the drive's clock.
#[test]
fn blocks_are_contiguous() {
    let mut s = shaker(ShakerParams::default(), 1);
    let a = s.read_block().unwrap();
    let b = s.read_block().unwrap();
    assert!((b.t0_s - (a.t0_s + a.duration_s())).abs() < 1e-12);
}

/// `true_plate()` is the waveform the simulation actually plays: at steady state, the noise-free
/// ADC samples (31-bit, LSB 9 nV) equal the HarmonicPlate's acceleration at the sample times, to
/// 1e-6 g (the discrete steady state is exact; what remains is the 3 s-old transient, e^-37).
/// This pins the plate's phase on the shaker's clock for the bead physics.
#[test]
fn true_plate_reproduces_the_simulated_waveform_in_time() {
    use crate::plate::PlateMotion;
    let p = ShakerParams {
        noise_g: 0.0,
        adc_bits: 31,
        adc_full_scale_volts: 10.0, // 6 g must not clip
        ..ShakerParams::default()
    };
    let mut s = shaker(p, 1);
    s.set_frequency_hz(55.0).unwrap();
    s.advance(0.0123); // so the drive does not start at t = 0
    s.set_frequency_hz(73.0).unwrap(); // exercise the phase offset
    s.set_amplitude_volts(4.5).unwrap(); // large drive: visible 2nd/3rd harmonics
    s.set_output(true).unwrap();
    s.advance(3.0);
    let plate = s.true_plate();
    let b = s.read_block().unwrap();
    let mut worst: f64 = 0.0;
    for (i, y) in b.samples_g.iter().enumerate() {
        let a = plate.state(b.time_of(i)).a_m_per_s2 / G;
        worst = worst.max((a - y).abs());
    }
    assert!(worst < 1e-6, "worst deviation {worst} g");
    assert!(plate.accel_bound_m_per_s2() / G > 6.0);
}
