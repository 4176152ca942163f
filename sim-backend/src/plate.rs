//! The vertical motion of the plate, as the bead physics sees it.
//!
//! Every motion carries a known bound on its acceleration: the exact impact finder uses it to
//! guarantee that the *first* root of the bead–plate gap is found (no missed impact, grazing
//! included).

use std::f64::consts::TAU;

/// Plate position, velocity and acceleration at one instant (m, m/s, m/s²).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlateState {
    pub z_m: f64,
    pub v_m_per_s: f64,
    pub a_m_per_s2: f64,
}

/// A prescribed vertical plate motion z_p(t) about the plate's mean position.
pub trait PlateMotion {
    /// Position, velocity and acceleration at time `t_s`.
    fn state(&self, t_s: f64) -> PlateState;
    /// An upper bound on |z_p''(t)| over all t, in m/s².
    fn accel_bound_m_per_s2(&self) -> f64;
    /// The drive (fundamental) frequency in Hz.
    fn freq_hz(&self) -> f64;

    fn position_m(&self, t_s: f64) -> f64 {
        self.state(t_s).z_m
    }
    fn velocity_m_per_s(&self, t_s: f64) -> f64 {
        self.state(t_s).v_m_per_s
    }
    fn accel_m_per_s2(&self, t_s: f64) -> f64 {
        self.state(t_s).a_m_per_s2
    }
}

/// The paper's plate: z_p = X cos(2π f t), peak acceleration a = X (2π f)².
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CosinePlate {
    pub amplitude_m: f64,
    pub freq_hz: f64,
}

impl CosinePlate {
    /// A plate at frequency `freq_hz` with peak acceleration `accel_g` (in g).
    pub fn from_accel_g(freq_hz: f64, accel_g: f64) -> Self {
        let omega = TAU * freq_hz;
        Self {
            amplitude_m: accel_g * crate::G / (omega * omega),
            freq_hz,
        }
    }
    /// Peak acceleration in m/s².
    pub fn peak_accel_m_per_s2(&self) -> f64 {
        let omega = TAU * self.freq_hz;
        self.amplitude_m * omega * omega
    }
}

impl PlateMotion for CosinePlate {
    #[inline]
    fn state(&self, t_s: f64) -> PlateState {
        let omega = TAU * self.freq_hz;
        let (s, c) = (omega * t_s).sin_cos();
        PlateState {
            z_m: self.amplitude_m * c,
            v_m_per_s: -self.amplitude_m * omega * s,
            a_m_per_s2: -self.amplitude_m * omega * omega * c,
        }
    }
    fn accel_bound_m_per_s2(&self) -> f64 {
        self.peak_accel_m_per_s2().abs()
    }
    fn freq_hz(&self) -> f64 {
        self.freq_hz
    }
}

/// One harmonic of a periodic plate motion: `amplitude_m * cos(order * 2π f t + phase_rad)`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Harmonic {
    pub order: u32,
    pub amplitude_m: f64,
    pub phase_rad: f64,
}

/// A periodic plate motion given by its harmonics (the fundamental is `order = 1`), as the
/// simulated shaker's true waveform is.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct HarmonicPlate {
    pub freq_hz: f64,
    pub harmonics: Vec<Harmonic>,
}

impl PlateMotion for HarmonicPlate {
    fn state(&self, t_s: f64) -> PlateState {
        let omega = TAU * self.freq_hz;
        let mut st = PlateState {
            z_m: 0.0,
            v_m_per_s: 0.0,
            a_m_per_s2: 0.0,
        };
        for h in &self.harmonics {
            let w = omega * h.order as f64;
            let (s, c) = (w * t_s + h.phase_rad).sin_cos();
            st.z_m += h.amplitude_m * c;
            st.v_m_per_s -= h.amplitude_m * w * s;
            st.a_m_per_s2 -= h.amplitude_m * w * w * c;
        }
        st
    }
    fn accel_bound_m_per_s2(&self) -> f64 {
        let omega = TAU * self.freq_hz;
        self.harmonics
            .iter()
            .map(|h| (h.amplitude_m * (omega * h.order as f64).powi(2)).abs())
            .sum()
    }
    fn freq_hz(&self) -> f64 {
        self.freq_hz
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cosine_plate_peak_acceleration_matches_request() {
        let p = CosinePlate::from_accel_g(80.0, 0.93);
        let a0 = p.state(0.0).a_m_per_s2;
        assert!((a0 + 0.93 * crate::G).abs() < 1e-12);
        assert!((p.accel_bound_m_per_s2() - 0.93 * crate::G).abs() < 1e-12);
    }

    #[test]
    fn harmonic_plate_with_one_term_equals_cosine_plate() {
        let c = CosinePlate::from_accel_g(60.0, 1.3);
        let h = HarmonicPlate {
            freq_hz: 60.0,
            harmonics: vec![Harmonic {
                order: 1,
                amplitude_m: c.amplitude_m,
                phase_rad: 0.0,
            }],
        };
        for i in 0..100 {
            let t = i as f64 * 1.7e-4;
            let (a, b) = (c.state(t), h.state(t));
            assert!((a.z_m - b.z_m).abs() < 1e-15);
            assert!((a.v_m_per_s - b.v_m_per_s).abs() < 1e-12);
            assert!((a.a_m_per_s2 - b.a_m_per_s2).abs() < 1e-9);
        }
    }
}
