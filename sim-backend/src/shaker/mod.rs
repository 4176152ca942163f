//! The simulated shaker: signal generator → power amplifier → electrodynamic shaker → plate →
//! accelerometer → ADC, in virtual time.
//!
//! [`SimShaker`] implements [`DriveSource`] and [`Accelerometer`]: each
//! [`read_block`](Accelerometer::read_block) advances virtual time by one block of samples at
//! the ADC rate, playing the current drive through the plant. The plant is a linear two-mass
//! model (armature on its suspension, payload coupled through the armature's stiffness), so it
//! has a low suspension resonance and a kHz armature resonance; it is discretised exactly
//! (zero-order hold, matrix exponential computed once per sample rate in [`plant`]). Around it:
//! amplifier gain with slow drift and an injectable step, 2nd/3rd-harmonic distortion in the
//! amplifier, accelerometer sensitivity, white noise, ADC quantisation and clipping, and an
//! injectable accelerometer dropout. The *true* plate acceleration is exposed: its fundamental,
//! fitted over each drive cycle of the noise-free signal ([`SimShaker::true_fundamental_g`]),
//! and the steady-state plate motion as a [`HarmonicPlate`] ([`SimShaker::true_plate`]).
//! Everything random comes from one seeded PCG generator: the same seed gives the same bits.

pub mod error;
pub mod expm;
pub mod plant;

pub use error::ShakerParamError;

use std::f64::consts::TAU;

use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use rand_pcg::Pcg64Mcg;
use shaker_drivers::accel::solve3;
use shaker_drivers::error::BasicError;
use shaker_drivers::{AccelBlock, Accelerometer, DriveSource, ErrorKind};

use crate::G;
use crate::plate::{Harmonic, HarmonicPlate};
use plant::{Plant, PlantParams};

/// A step change of the amplifier gain: `pct` percent at virtual time `at_s`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GainStep {
    pub pct: f64,
    pub at_s: f64,
}

/// Everything that defines a simulated shaker. [`Default`] is a VTS500-sized shaker carrying the
/// paper's 32 cm aluminium container, read by a 1 V/g accelerometer into a ±5 V 16-bit ADC at
/// 10 kS/s.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct ShakerParams {
    /// ADC (and drive update) rate, samples per second.
    pub sample_rate_hz: f64,
    /// Samples per accelerometer block.
    pub block_len: usize,
    /// The largest peak amplitude the signal generator produces, in volts.
    pub max_drive_volts: f64,
    /// Power amplifier transconductance at t = 0, in A/V (current-mode amplifier).
    pub amp_gain_amps_per_volt: f64,
    /// Linear drift of the amplifier gain, percent of the initial gain per minute.
    pub gain_drift_pct_per_min: f64,
    /// An optional step change of the amplifier gain.
    pub gain_step: Option<GainStep>,
    /// 2nd-harmonic distortion of the amplifier at full drive (fraction of the fundamental);
    /// it scales linearly with the drive amplitude.
    pub hd2_at_full_drive: f64,
    /// 3rd-harmonic distortion at full drive (fraction); it scales with the amplitude squared.
    pub hd3_at_full_drive: f64,
    /// The electrodynamic shaker and payload.
    pub plant: PlantParams,
    /// Conditioning-amplifier output per g as calibrated (V/g); samples are reported with it.
    pub accel_sensitivity_v_per_g: f64,
    /// Relative error of the true sensitivity against the calibrated one (0 = exact).
    pub accel_sensitivity_error: f64,
    /// White accelerometer noise, g RMS per sample.
    pub noise_g: f64,
    /// ADC input range ±this, volts; samples beyond it clip.
    pub adc_full_scale_volts: f64,
    /// ADC resolution in bits.
    pub adc_bits: u32,
    /// From this virtual time on, the accelerometer delivers no samples (reads time out).
    pub dropout_at_s: Option<f64>,
}

impl Default for ShakerParams {
    fn default() -> Self {
        Self {
            sample_rate_hz: 10_000.0,
            block_len: 500,
            max_drive_volts: 5.0,
            amp_gain_amps_per_volt: 2.0,
            gain_drift_pct_per_min: 0.0,
            gain_step: None,
            hd2_at_full_drive: 0.01,
            hd3_at_full_drive: 0.005,
            plant: PlantParams::default(),
            accel_sensitivity_v_per_g: 1.0,
            accel_sensitivity_error: 0.0,
            noise_g: 0.01,
            adc_full_scale_volts: 5.0,
            adc_bits: 16,
            dropout_at_s: None,
        }
    }
}

fn check(
    ok: bool,
    field: &'static str,
    message: impl Into<String>,
) -> Result<(), ShakerParamError> {
    if ok {
        Ok(())
    } else {
        Err(ShakerParamError {
            field,
            message: message.into(),
        })
    }
}

impl ShakerParams {
    /// Checks every field; the error names the first bad one.
    pub fn validate(&self) -> Result<(), ShakerParamError> {
        let pos = |x: f64| x.is_finite() && x > 0.0;
        check(
            pos(self.sample_rate_hz),
            "sample_rate_hz",
            "must be a positive number",
        )?;
        check(self.block_len > 0, "block_len", "must be at least 1")?;
        check(
            pos(self.max_drive_volts),
            "max_drive_volts",
            "must be positive",
        )?;
        check(
            pos(self.amp_gain_amps_per_volt),
            "amp_gain_amps_per_volt",
            "must be positive",
        )?;
        check(
            self.gain_drift_pct_per_min.is_finite(),
            "gain_drift_pct_per_min",
            "must be a finite number",
        )?;
        if let Some(s) = self.gain_step {
            check(
                s.pct.is_finite() && s.pct > -100.0,
                "gain_step",
                format!("step {} % must be finite and above -100 %", s.pct),
            )?;
            check(
                s.at_s.is_finite() && s.at_s >= 0.0,
                "gain_step",
                "time must be ≥ 0 s",
            )?;
        }
        check(
            (0.0..0.5).contains(&self.hd2_at_full_drive),
            "hd2_at_full_drive",
            "must be in [0, 0.5)",
        )?;
        check(
            (0.0..0.5).contains(&self.hd3_at_full_drive),
            "hd3_at_full_drive",
            "must be in [0, 0.5)",
        )?;
        self.plant.validate(self.sample_rate_hz)?;
        check(
            pos(self.accel_sensitivity_v_per_g),
            "accel_sensitivity_v_per_g",
            "must be positive",
        )?;
        check(
            self.accel_sensitivity_error.is_finite() && self.accel_sensitivity_error > -1.0,
            "accel_sensitivity_error",
            "must be finite and above -1",
        )?;
        check(
            self.noise_g.is_finite() && self.noise_g >= 0.0,
            "noise_g",
            "must be a finite number ≥ 0",
        )?;
        check(
            pos(self.adc_full_scale_volts),
            "adc_full_scale_volts",
            "must be positive",
        )?;
        check(
            (2..=31).contains(&self.adc_bits),
            "adc_bits",
            "must be between 2 and 31",
        )?;
        if let Some(t) = self.dropout_at_s {
            check(t.is_finite() && t >= 0.0, "dropout_at_s", "must be ≥ 0 s")?;
        }
        Ok(())
    }

    /// The clipping level of the accelerometer channel, in g.
    pub fn full_scale_g(&self) -> f64 {
        self.adc_full_scale_volts / self.accel_sensitivity_v_per_g
    }
}

/// One drive cycle's fit of the true (noise-free) plate acceleration.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct TruthSample {
    /// Virtual time at the end of the cycle, s.
    pub t_s: f64,
    /// Fundamental amplitude of the true plate acceleration, g.
    pub amplitude_g: f64,
}

/// Least-squares fit of `y ≈ a0 + a cos θ + b sin θ` over one window: exact for a sinusoid at
/// the reference frequency plus an offset, whatever the window's length in cycles.
#[derive(Debug, Clone, Copy, Default)]
struct CycleFit {
    n: f64,
    sc: f64,
    ss: f64,
    scc: f64,
    sss: f64,
    scs: f64,
    sy: f64,
    syc: f64,
    sys: f64,
}

impl CycleFit {
    #[inline(always)]
    fn add(&mut self, y: f64, c: f64, s: f64) {
        self.n += 1.0;
        self.sc += c;
        self.ss += s;
        self.scc += c * c;
        self.sss += s * s;
        self.scs += c * s;
        self.sy += y;
        self.syc += y * c;
        self.sys += y * s;
    }

    /// (a, b) of the fit, or None for a degenerate window.
    fn solve(&self) -> Option<(f64, f64)> {
        let m = [
            [self.n, self.sc, self.ss],
            [self.sc, self.scc, self.scs],
            [self.ss, self.scs, self.sss],
        ];
        let r = [self.sy, self.syc, self.sys];
        let x = solve3(m, r)?;
        Some((x[1], x[2]))
    }
}

/// The simulated shaker. See the module documentation.
pub struct SimShaker {
    params: ShakerParams,
    plant: Plant,
    rng: Pcg64Mcg,
    /// Samples generated so far; virtual time is `sample_index / sample_rate_hz`.
    sample_index: u64,
    freq_hz: f64,
    /// Drive phase at t = 0 that keeps the phase continuous across frequency changes.
    phase_offset_rad: f64,
    drive_volts: f64,
    output_on: bool,
    // Truth: a fit of the noise-free plate acceleration over each drive cycle.
    cycle_len: usize,
    cycle_count: usize,
    cycle_fit: CycleFit,
    true_fundamental_g: f64,
    true_phase_rad: f64,
    record_truth: bool,
    truth: Vec<TruthSample>,
    lsb_volts: f64,
    code_min: f64,
    code_max: f64,
}

impl std::fmt::Debug for SimShaker {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimShaker")
            .field("time_s", &self.time_s())
            .field("freq_hz", &self.freq_hz)
            .field("drive_volts", &self.drive_volts)
            .field("output_on", &self.output_on)
            .field("true_fundamental_g", &self.true_fundamental_g)
            .finish_non_exhaustive()
    }
}

impl SimShaker {
    /// A shaker at rest at t = 0 (drive off, 80 Hz until told otherwise), with its noise seeded.
    pub fn new(params: ShakerParams, seed: u64) -> Result<Self, ShakerParamError> {
        params.validate()?;
        let plant = Plant::new(&params.plant, params.sample_rate_hz);
        let lsb_volts = 2.0 * params.adc_full_scale_volts / 2f64.powi(params.adc_bits as i32);
        let half = 2f64.powi(params.adc_bits as i32 - 1);
        let mut s = Self {
            params,
            plant,
            rng: Pcg64Mcg::seed_from_u64(seed),
            sample_index: 0,
            freq_hz: 80.0,
            phase_offset_rad: 0.0,
            drive_volts: 0.0,
            output_on: false,
            cycle_len: 1,
            cycle_count: 0,
            cycle_fit: CycleFit::default(),
            true_fundamental_g: 0.0,
            true_phase_rad: 0.0,
            record_truth: false,
            truth: Vec::new(),
            lsb_volts,
            code_min: -half,
            code_max: half - 1.0,
        };
        s.reset_cycle_fit();
        Ok(s)
    }

    /// The parameters the shaker was built with.
    pub fn params(&self) -> &ShakerParams {
        &self.params
    }

    /// Virtual time of the next sample, s.
    pub fn time_s(&self) -> f64 {
        self.sample_index as f64 / self.params.sample_rate_hz
    }

    /// The drive frequency, Hz.
    pub fn freq_hz(&self) -> f64 {
        self.freq_hz
    }

    /// The drive amplitude set on the generator, V (whether or not the output is on).
    pub fn drive_volts(&self) -> f64 {
        self.drive_volts
    }

    /// Whether the generator output is on.
    pub fn output_on(&self) -> bool {
        self.output_on
    }

    /// The drive amplitude actually reaching the amplifier, V.
    pub fn effective_drive_volts(&self) -> f64 {
        if self.output_on {
            self.drive_volts
        } else {
            0.0
        }
    }

    /// Samples per accelerometer block.
    pub fn block_len(&self) -> usize {
        self.params.block_len
    }

    /// Changes the block length (the control driver matches it to its update window).
    pub fn set_block_len(&mut self, block_len: usize) {
        self.params.block_len = block_len.max(1);
    }

    /// The accelerometer channel's clipping level, g.
    pub fn full_scale_g(&self) -> f64 {
        self.params.full_scale_g()
    }

    /// Amplifier gain relative to its initial value at virtual time `t_s` (drift and step).
    pub fn gain_factor(&self, t_s: f64) -> f64 {
        let mut g = 1.0 + self.params.gain_drift_pct_per_min / 100.0 * t_s / 60.0;
        if let Some(step) = self.params.gain_step
            && t_s >= step.at_s
        {
            g *= 1.0 + step.pct / 100.0;
        }
        g.max(0.0)
    }

    /// Fundamental amplitude of the true plate acceleration over the last complete drive cycle,
    /// in g (transients included; no noise, no sensor error).
    pub fn true_fundamental_g(&self) -> f64 {
        self.true_fundamental_g
    }

    /// Phase of that fundamental against the drive, rad (acceleration ∝ cos(θ_drive + phase)).
    pub fn true_phase_rad(&self) -> f64 {
        self.true_phase_rad
    }

    /// Keeps a [`TruthSample`] per drive cycle, to be collected with [`Self::drain_truth`].
    pub fn set_record_truth(&mut self, on: bool) {
        self.record_truth = on;
        if !on {
            self.truth.clear();
        }
    }

    /// The per-cycle truth recorded since the last call.
    pub fn drain_truth(&mut self) -> Vec<TruthSample> {
        std::mem::take(&mut self.truth)
    }

    /// Complex steady-state plate acceleration per unit amplifier current at `freq_hz`, in
    /// (m/s²)/A, as (re, im) of a phasor on the current's sine.
    fn accel_per_amp(&self, freq_hz: f64) -> (f64, f64) {
        self.plant.accel_response(TAU * freq_hz)
    }

    /// The amplifier current's harmonics for drive amplitude `a` volts (peak), per unit gain:
    /// (order, amplitude, phase) with the current ∝ Σ amplitude · sin(order θ + phase).
    fn current_harmonics(&self, a: f64) -> [(u32, f64, f64); 3] {
        let v = self.params.max_drive_volts;
        let h2 = 2.0 * self.params.hd2_at_full_drive / v;
        let h3 = 4.0 * self.params.hd3_at_full_drive / (v * v);
        // u = a sin θ; u² = a²/2 (1 − cos 2θ) = a²/2 (1 + sin(2θ − π/2));
        // u³ = a³ (3 sin θ − sin 3θ)/4.
        [
            (1, a + 0.75 * h3 * a * a * a, 0.0),
            (2, 0.5 * h2 * a * a, -std::f64::consts::FRAC_PI_2),
            (3, 0.25 * h3 * a * a * a, std::f64::consts::PI),
        ]
    }

    /// The steady-state plate motion for the current drive and gain (what the plate settles to),
    /// as harmonics of the plate *position*. The phase is referred to the drive: the plate
    /// acceleration's fundamental is ∝ cos(2π f t + φ0 + phase), φ0 the drive's phase offset.
    pub fn true_plate(&self) -> HarmonicPlate {
        let a = self.effective_drive_volts();
        let gain = self.params.amp_gain_amps_per_volt * self.gain_factor(self.time_s());
        let omega = TAU * self.freq_hz;
        let harmonics = self
            .current_harmonics(a)
            .iter()
            .map(|&(order, amp, ph)| {
                let (re, im) = self.accel_per_amp(self.freq_hz * order as f64);
                let mag = (re * re + im * im).sqrt() * amp * gain;
                // Current ∝ sin(kθ + ph) = cos(kθ + ph − π/2); acceleration adds arg H; position
                // is −acceleration/(kω)², i.e. a further π.
                let phase = ph - std::f64::consts::FRAC_PI_2
                    + im.atan2(re)
                    + std::f64::consts::PI
                    + order as f64 * self.phase_offset_rad;
                let w = omega * order as f64;
                Harmonic {
                    order,
                    amplitude_m: mag / (w * w),
                    phase_rad: phase.rem_euclid(TAU),
                }
            })
            .collect();
        HarmonicPlate {
            freq_hz: self.freq_hz,
            harmonics,
        }
    }

    /// The steady-state fundamental of the true plate acceleration for the current drive, g.
    pub fn steady_fundamental_g(&self) -> f64 {
        let p = self.true_plate();
        let w = TAU * p.freq_hz;
        p.harmonics
            .first()
            .map(|h| h.amplitude_m * w * w / G)
            .unwrap_or(0.0)
    }

    fn reset_cycle_fit(&mut self) {
        let n = (self.params.sample_rate_hz / self.freq_hz).round();
        self.cycle_len = (n as usize).max(4);
        self.cycle_count = 0;
        self.cycle_fit = CycleFit::default();
    }

    /// Plays `n` samples through the plant; returns the samples the ADC reports (in g) if `out`
    /// is given.
    #[allow(clippy::needless_range_loop)] // the 4×4 product reads like the algebra
    fn simulate(&mut self, n: usize, mut out: Option<&mut Vec<f64>>) {
        let fs = self.params.sample_rate_hz;
        let omega = TAU * self.freq_hz;
        let t0 = self.time_s();
        let (mut s, mut c) = (omega * t0 + self.phase_offset_rad).sin_cos();
        let (ds, dc) = (omega / fs).sin_cos();
        let a = self.effective_drive_volts();
        let v = self.params.max_drive_volts;
        let h2 = 2.0 * self.params.hd2_at_full_drive / v;
        let h3 = 4.0 * self.params.hd3_at_full_drive / (v * v);
        // The gain drifts slowly: it is evaluated at the block's midpoint, and the step is
        // applied at its exact sample.
        let step_index = self
            .params
            .gain_step
            .map(|st| (st.at_s * fs).ceil() as u64)
            .unwrap_or(u64::MAX);
        let t_mid = t0 + 0.5 * n as f64 / fs;
        let drift = 1.0 + self.params.gain_drift_pct_per_min / 100.0 * t_mid / 60.0;
        let step_factor = self
            .params
            .gain_step
            .map(|st| 1.0 + st.pct / 100.0)
            .unwrap_or(1.0);
        let base_gain = (self.params.amp_gain_amps_per_volt * drift).max(0.0);
        let sens_true =
            self.params.accel_sensitivity_v_per_g * (1.0 + self.params.accel_sensitivity_error);
        let inv_g = 1.0 / G;
        let noise_v = self.params.noise_g * self.params.accel_sensitivity_v_per_g;
        let lsb = self.lsb_volts;
        let inv_lsb = 1.0 / lsb;
        let to_g = lsb / self.params.accel_sensitivity_v_per_g;
        let (code_min, code_max) = (self.code_min, self.code_max);
        // The hot loop works on locals (plant state and matrices, the truth fit) so that they
        // stay in registers; they are written back at the end.
        let (phi, gamma, cvec) = self.plant.matrices_and_output();
        let (phi, gamma, cvec) = (*phi, *gamma, *cvec);
        let mut x = self.plant.state();
        let mut fit = self.cycle_fit;
        let mut count = self.cycle_count;
        let cycle_len = self.cycle_len;
        let mut index = self.sample_index;
        // Adding and subtracting 1.5·2^52 rounds to the nearest integer (ties to even) for
        // |v| < 2^51, without a libm call.
        const ROUND: f64 = 6_755_399_441_055_744.0;
        for _ in 0..n {
            let u = a * s;
            let gain = if index >= step_index {
                base_gain * step_factor
            } else {
                base_gain
            };
            let current = gain * (u + h2 * u * u + h3 * u * u * u);
            let mut nx = [0.0; 4];
            for i in 0..4 {
                nx[i] = phi[i][0] * x[0]
                    + phi[i][1] * x[1]
                    + phi[i][2] * x[2]
                    + phi[i][3] * x[3]
                    + gamma[i] * current;
            }
            x = nx;
            let accel_g =
                (cvec[0] * x[0] + cvec[1] * x[1] + cvec[2] * x[2] + cvec[3] * x[3]) * inv_g;

            // Truth: fit over the drive cycle, on the drive's own phase.
            fit.add(accel_g, c, s);
            count += 1;
            if count == cycle_len {
                if let Some((ac, bs)) = fit.solve() {
                    self.true_fundamental_g = (ac * ac + bs * bs).sqrt();
                    self.true_phase_rad = (-bs).atan2(ac);
                }
                if self.record_truth {
                    self.truth.push(TruthSample {
                        t_s: (index + 1) as f64 / fs,
                        amplitude_g: self.true_fundamental_g,
                    });
                }
                count = 0;
                fit = CycleFit::default();
            }

            if let Some(out) = out.as_deref_mut() {
                let mut volts = accel_g * sens_true;
                if noise_v > 0.0 {
                    let z: f64 = StandardNormal.sample(&mut self.rng);
                    volts += noise_v * z;
                }
                let code = ((volts * inv_lsb).clamp(code_min, code_max) + ROUND) - ROUND;
                out.push(code * to_g);
            }

            // Advance the drive oscillator by one sample (rotation; re-seeded every block).
            let s_next = s * dc + c * ds;
            c = c * dc - s * ds;
            s = s_next;
            index += 1;
        }
        self.plant.set_state(x);
        self.cycle_fit = fit;
        self.cycle_count = count;
        self.sample_index = index;
    }

    /// Advances virtual time by `dt_s` without reading the accelerometer (the plant still runs).
    pub fn advance(&mut self, dt_s: f64) {
        let mut n = (dt_s * self.params.sample_rate_hz).round().max(0.0) as usize;
        // In blocks, so the drift is evaluated as finely as when reading.
        while n > 0 {
            let k = n.min(self.params.block_len);
            self.simulate(k, None);
            n -= k;
        }
    }

    fn dropped_out(&self) -> bool {
        self.params.dropout_at_s.is_some_and(|t| self.time_s() >= t)
    }
}

impl DriveSource for SimShaker {
    type Error = BasicError;

    fn set_frequency_hz(&mut self, freq_hz: f64) -> Result<(), Self::Error> {
        let nyquist = 0.5 * self.params.sample_rate_hz;
        if !(freq_hz.is_finite() && freq_hz > 0.0 && freq_hz < 0.25 * self.params.sample_rate_hz) {
            return Err(BasicError::new(
                ErrorKind::OutOfRange,
                format!(
                    "drive frequency {freq_hz} Hz is outside (0, {} Hz) (a quarter of the \
                     {nyquist:.0} Hz Nyquist-limited band, so the 3rd harmonic is sampled)",
                    0.25 * self.params.sample_rate_hz
                ),
            ));
        }
        // Keep the phase continuous: θ(t) = ω t + φ must not jump at the current time.
        let t = self.time_s();
        let theta = TAU * self.freq_hz * t + self.phase_offset_rad;
        self.phase_offset_rad = (theta - TAU * freq_hz * t).rem_euclid(TAU);
        self.freq_hz = freq_hz;
        self.reset_cycle_fit();
        Ok(())
    }

    fn set_amplitude_volts(&mut self, drive_volts: f64) -> Result<(), Self::Error> {
        if !(drive_volts.is_finite() && (0.0..=self.params.max_drive_volts).contains(&drive_volts))
        {
            return Err(BasicError::new(
                ErrorKind::OutOfRange,
                format!(
                    "drive amplitude {drive_volts} V is outside [0, {} V]",
                    self.params.max_drive_volts
                ),
            ));
        }
        self.drive_volts = drive_volts;
        Ok(())
    }

    fn set_output(&mut self, on: bool) -> Result<(), Self::Error> {
        self.output_on = on;
        Ok(())
    }

    fn max_amplitude_volts(&self) -> f64 {
        self.params.max_drive_volts
    }
}

impl Accelerometer for SimShaker {
    type Error = BasicError;

    fn read_block(&mut self) -> Result<AccelBlock, Self::Error> {
        let n = self.params.block_len;
        let t0_s = self.time_s();
        if self.dropped_out() {
            // The plant keeps moving while the read waits for samples that never come.
            self.simulate(n, None);
            return Err(BasicError::new(
                ErrorKind::Timeout,
                format!("no accelerometer samples since t = {t0_s:.3} s (dropout)"),
            ));
        }
        let mut samples_g = Vec::with_capacity(n);
        self.simulate(n, Some(&mut samples_g));
        Ok(AccelBlock {
            t0_s,
            sample_rate_hz: self.params.sample_rate_hz,
            samples_g,
        })
    }

    fn sample_rate_hz(&self) -> f64 {
        self.params.sample_rate_hz
    }

    fn full_scale_g(&self) -> Option<f64> {
        Some(self.params.full_scale_g())
    }
}

#[cfg(test)]
mod tests;
