//! What the emulated instruments drive and measure: a plant seen at its fundamental.

use std::f64::consts::PI;

use rand::{RngExt, SeedableRng, rngs::StdRng};

use crate::G;
use crate::plate::{Harmonic, HarmonicPlate};

/// The shaker as the instruments see it: a drive in, the plate's fundamental acceleration out.
///
/// Emulators call [`Plant::advance`] to keep the plant's virtual time in step with the wall clock.
pub trait Plant: Send {
    /// Sets the drive at the amplifier input: frequency in Hz and peak volts (0 = off).
    fn set_drive(&mut self, freq_hz: f64, drive_volts: f64);
    /// Advances virtual time by `dt_s`.
    fn advance(&mut self, dt_s: f64);
    /// The plate acceleration's fundamental: peak amplitude in g and phase against the drive in
    /// radians.
    fn fundamental(&self) -> (f64, f64);
    /// The plate's vertical motion now, on the plant's clock (what a bead layer on the plate
    /// feels; no harmonics = still).
    fn plate(&self) -> HarmonicPlate;
    /// Virtual time in s.
    fn time_s(&self) -> f64;
    /// Scales the plant's gain by `factor` at once (fault injection: an amplifier gain step).
    /// Returns false if this plant cannot do that.
    fn scale_gain(&mut self, factor: f64) -> bool;
}

/// The full simulated shaker (two-mass plant, drift, harmonics) behind the emulated instruments.
/// The lock-in sees its true fundamental; the accelerometer's noise is added by the emulated
/// SR830 in its filter bandwidth.
impl Plant for crate::shaker::SimShaker {
    fn set_drive(&mut self, freq_hz: f64, drive_volts: f64) {
        use shaker_drivers::DriveSource;
        // Setting the frequency restarts the simulator's cycle fit: only on a real change.
        if (self.freq_hz() - freq_hz).abs() > 1e-9 && self.set_frequency_hz(freq_hz).is_err() {
            tracing::warn!(freq_hz, "simulated shaker refused the drive frequency");
        }
        let v = drive_volts.clamp(0.0, self.max_amplitude_volts());
        let _ = self.set_amplitude_volts(v);
        let _ = self.set_output(v > 0.0);
    }
    fn advance(&mut self, dt_s: f64) {
        crate::shaker::SimShaker::advance(self, dt_s);
    }
    fn fundamental(&self) -> (f64, f64) {
        (self.true_fundamental_g(), self.true_phase_rad())
    }
    fn plate(&self) -> HarmonicPlate {
        self.true_plate()
    }
    fn time_s(&self) -> f64 {
        crate::shaker::SimShaker::time_s(self)
    }
    fn scale_gain(&mut self, _factor: f64) -> bool {
        false
    }
}

/// Parameters of [`LinearPlant`].
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LinearPlantConfig {
    /// Amplifier × shaker gain well below the armature resonance, g per peak volt.
    pub gain_g_per_v: f64,
    /// Armature resonance, Hz, and its quality factor.
    pub resonance_hz: f64,
    pub resonance_q: f64,
    /// Time constant of the amplitude response to a drive change, s.
    pub settle_s: f64,
    /// Slow random-walk drift of the gain, % per √min (≈ % per minute over a few minutes).
    pub gain_drift_pct_per_min: f64,
    pub seed: u64,
}

impl Default for LinearPlantConfig {
    fn default() -> Self {
        Self {
            gain_g_per_v: 0.8,
            resonance_hz: 600.0,
            resonance_q: 8.0,
            settle_s: 0.01,
            gain_drift_pct_per_min: 1.0,
            seed: 1,
        }
    }
}

/// A small stand-in for the full simulated shaker: steady-state response of a second-order
/// armature resonance, approached exponentially after a drive change, with slow gain drift.
pub struct LinearPlant {
    cfg: LinearPlantConfig,
    freq_hz: f64,
    drive_volts: f64,
    amplitude_g: f64,
    gain_factor: f64,
    time_s: f64,
    rng: StdRng,
}

impl LinearPlant {
    pub fn new(cfg: LinearPlantConfig) -> Self {
        Self {
            rng: StdRng::seed_from_u64(cfg.seed),
            cfg,
            freq_hz: 80.0,
            drive_volts: 0.0,
            amplitude_g: 0.0,
            gain_factor: 1.0,
            time_s: 0.0,
        }
    }

    /// Complex steady-state gain at `f`: |H| in g/V and its phase.
    fn response(&self, f: f64) -> (f64, f64) {
        let r = f / self.cfg.resonance_hz;
        let re = 1.0 - r * r;
        let im = r / self.cfg.resonance_q;
        let mag = self.cfg.gain_g_per_v * self.gain_factor / re.hypot(im);
        (mag, -im.atan2(re))
    }
}

impl Plant for LinearPlant {
    fn set_drive(&mut self, freq_hz: f64, drive_volts: f64) {
        self.freq_hz = freq_hz;
        self.drive_volts = drive_volts.max(0.0);
    }

    fn advance(&mut self, dt_s: f64) {
        if dt_s <= 0.0 {
            return;
        }
        // Random-walk drift: variance grows linearly in time, σ = p % after one minute.
        let sigma = self.cfg.gain_drift_pct_per_min / 100.0 * (dt_s / 60.0).sqrt();
        let u1: f64 = self.rng.random_range(f64::EPSILON..1.0);
        let u2: f64 = self.rng.random::<f64>();
        let normal = (-2.0 * u1.ln()).sqrt() * (2.0 * PI * u2).cos();
        self.gain_factor *= 1.0 + sigma * normal;
        let target = self.response(self.freq_hz).0 * self.drive_volts;
        // Exact for a first-order approach to a target held constant over dt.
        let k = (-dt_s / self.cfg.settle_s.max(1e-6)).exp();
        self.amplitude_g = target + (self.amplitude_g - target) * k;
        self.time_s += dt_s;
    }

    fn fundamental(&self) -> (f64, f64) {
        (self.amplitude_g, self.response(self.freq_hz).1)
    }

    fn plate(&self) -> HarmonicPlate {
        // Acceleration ∝ cos(ωt + φ), so the position is cos(ωt + φ + π) over ω².
        let w = 2.0 * PI * self.freq_hz;
        let harmonics = if self.amplitude_g > 0.0 && w > 0.0 {
            vec![Harmonic {
                order: 1,
                amplitude_m: self.amplitude_g * G / (w * w),
                phase_rad: (self.response(self.freq_hz).1 + PI).rem_euclid(2.0 * PI),
            }]
        } else {
            Vec::new()
        };
        HarmonicPlate {
            freq_hz: self.freq_hz,
            harmonics,
        }
    }

    fn time_s(&self) -> f64 {
        self.time_s
    }

    fn scale_gain(&mut self, factor: f64) -> bool {
        if factor.is_finite() && factor > 0.0 {
            self.gain_factor *= factor;
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settles_to_gain_times_drive_below_resonance() {
        let mut p = LinearPlant::new(LinearPlantConfig {
            gain_drift_pct_per_min: 0.0,
            ..Default::default()
        });
        p.set_drive(80.0, 1.25);
        for _ in 0..1000 {
            p.advance(1e-3);
        }
        let (a, phase) = p.fundamental();
        // |H(80 Hz)| = 0.8 / |1 - (80/600)^2 + i (80/600)/8| = 0.8 / 0.98236… (1 s = 100 τ: settled).
        let r: f64 = 80.0 / 600.0;
        let expect = 0.8 * 1.25 / (1.0 - r * r).hypot(r / 8.0);
        assert!((a - expect).abs() < 1e-9 * expect, "{a} vs {expect}");
        assert!(phase < 0.0 && phase > -0.1);
    }
}
