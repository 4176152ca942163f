//! The plate as the layer sees it: a harmonic waveform with precomputed bounds on its derivatives
//! (for the guaranteed root searches) and the true peak downward acceleration (for sleeping and for
//! the roughness rate). The rocking mode scales it locally by s(x) = 1 + rocking · x/R.

use std::f64::consts::TAU;

use crate::plate::HarmonicPlate;

#[derive(Debug, Clone)]
pub(crate) struct Drive {
    pub plate: HarmonicPlate,
    /// (amplitude m, angular frequency rad/s, phase rad) per harmonic.
    terms: Vec<(f64, f64, f64)>,
    pub still: bool,
    pub freq_hz: f64,
    pub x_max_m: f64,
    pub v_max: f64,
    pub a_max: f64,
    pub snap_max: f64,
    /// max over t of −z_p''(t) (m/s²), the peak downward acceleration of the mean plate.
    pub max_down_accel: f64,
}

impl Drive {
    pub fn new(plate: HarmonicPlate) -> Self {
        let omega = TAU * plate.freq_hz;
        let terms: Vec<(f64, f64, f64)> = plate
            .harmonics
            .iter()
            .filter(|h| h.amplitude_m != 0.0 && h.order > 0)
            .map(|h| (h.amplitude_m, omega * h.order as f64, h.phase_rad))
            .collect();
        let sum = |p: i32| {
            terms
                .iter()
                .map(|&(a, w, _)| (a * w.powi(p)).abs())
                .sum::<f64>()
        };
        let still = terms.is_empty() || plate.freq_hz.is_nan() || plate.freq_hz <= 0.0;
        let (x_max_m, v_max, a_max, jerk_max, snap_max) = (sum(0), sum(1), sum(2), sum(3), sum(4));
        let mut d = Self {
            still,
            freq_hz: plate.freq_hz,
            x_max_m,
            v_max,
            a_max,
            snap_max,
            max_down_accel: 0.0,
            terms: if still { Vec::new() } else { terms },
            plate,
        };
        if !d.still {
            // Sample a period finely; between samples −a can exceed the sampled value by at most
            // jerk_max·Δt/2, which is added so the value is an upper bound.
            let n = 4096;
            let period = 1.0 / d.freq_hz;
            let dt = period / n as f64;
            let mut m = f64::NEG_INFINITY;
            for k in 0..n {
                m = m.max(-d.accel(k as f64 * dt));
            }
            d.max_down_accel = m + jerk_max * dt * 0.5;
        }
        d
    }

    pub fn still() -> Self {
        Self::new(HarmonicPlate {
            freq_hz: 0.0,
            harmonics: Vec::new(),
        })
    }

    /// (z, v) of the mean plate.
    #[inline]
    pub fn zv(&self, t: f64) -> (f64, f64) {
        let (mut z, mut v) = (0.0, 0.0);
        for &(a, w, ph) in &self.terms {
            let (s, c) = (w * t + ph).sin_cos();
            z += a * c;
            v -= a * w * s;
        }
        (z, v)
    }

    /// (z, v, a) of the mean plate.
    #[inline]
    pub fn zva(&self, t: f64) -> (f64, f64, f64) {
        let (mut z, mut v, mut acc) = (0.0, 0.0, 0.0);
        for &(a, w, ph) in &self.terms {
            let (s, c) = (w * t + ph).sin_cos();
            z += a * c;
            v -= a * w * s;
            acc -= a * w * w * c;
        }
        (z, v, acc)
    }

    #[inline]
    pub fn accel(&self, t: f64) -> f64 {
        self.terms
            .iter()
            .map(|&(a, w, ph)| -a * w * w * (w * t + ph).cos())
            .sum()
    }

    /// (a, jerk) of the mean plate.
    #[inline]
    pub fn accel_jerk(&self, t: f64) -> (f64, f64) {
        let (mut acc, mut j) = (0.0, 0.0);
        for &(a, w, ph) in &self.terms {
            let (s, c) = (w * t + ph).sin_cos();
            acc -= a * w * w * c;
            j += a * w * w * w * s;
        }
        (acc, j)
    }

    pub fn period_s(&self) -> f64 {
        if self.still { 1e-2 } else { 1.0 / self.freq_hz }
    }
}
