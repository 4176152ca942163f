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
    /// An upper bound on |z_p(t)| over all t, in m: below this height nothing can touch the
    /// plate, above it nothing can.
    fn position_bound_m(&self) -> f64;
    /// The jerk z_p'''(t) in m/s³ (the exact bead needs it to find take-off, where the plate's
    /// acceleration crosses −g).
    fn jerk_m_per_s3(&self, t_s: f64) -> f64;
    /// An upper bound on |z_p'''(t)| over all t, in m/s³.
    fn jerk_bound_m_per_s3(&self) -> f64;
    /// An upper bound on |z_p''''(t)| over all t, in m/s⁴.
    fn snap_bound_m_per_s4(&self) -> f64;
    /// ∫ (½ z_p'² + g z_p) dt over [t1_s, t2_s]: the time integral of the specific mechanical
    /// energy of a bead riding the plate (m²/s), in closed form.
    fn riding_energy_integral(&self, t1_s: f64, t2_s: f64, g: f64) -> f64;

    fn position_m(&self, t_s: f64) -> f64 {
        self.state(t_s).z_m
    }
    fn velocity_m_per_s(&self, t_s: f64) -> f64 {
        self.state(t_s).v_m_per_s
    }
    fn accel_m_per_s2(&self, t_s: f64) -> f64 {
        self.state(t_s).a_m_per_s2
    }
    /// Acceleration and jerk together (one evaluation for plates that share the work).
    fn accel_jerk(&self, t_s: f64) -> (f64, f64) {
        (self.accel_m_per_s2(t_s), self.jerk_m_per_s3(t_s))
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
    fn position_bound_m(&self) -> f64 {
        self.amplitude_m.abs()
    }
    #[inline]
    fn jerk_m_per_s3(&self, t_s: f64) -> f64 {
        let omega = TAU * self.freq_hz;
        self.amplitude_m * omega.powi(3) * (omega * t_s).sin()
    }
    fn jerk_bound_m_per_s3(&self) -> f64 {
        (self.amplitude_m * (TAU * self.freq_hz).powi(3)).abs()
    }
    #[inline]
    fn accel_jerk(&self, t_s: f64) -> (f64, f64) {
        let omega = TAU * self.freq_hz;
        let (s, c) = (omega * t_s).sin_cos();
        let x = self.amplitude_m * omega * omega;
        (-x * c, x * omega * s)
    }
    fn snap_bound_m_per_s4(&self) -> f64 {
        (self.amplitude_m * (TAU * self.freq_hz).powi(4)).abs()
    }
    fn riding_energy_integral(&self, t1_s: f64, t2_s: f64, g: f64) -> f64 {
        harmonic_riding_integral(
            self.freq_hz,
            &[Harmonic {
                order: 1,
                amplitude_m: self.amplitude_m,
                phase_rad: 0.0,
            }],
            t1_s,
            t2_s,
            g,
        )
    }
}

/// ∫ (½ v_p² + g z_p) dt for z_p = Σ A_i cos(w_i t + φ_i), term by term:
/// v_p² = ½ Σ_ij A_i A_j w_i w_j [cos(θ_i − θ_j) − cos(θ_i + θ_j)].
fn harmonic_riding_integral(freq_hz: f64, hs: &[Harmonic], t1: f64, t2: f64, g: f64) -> f64 {
    let omega = TAU * freq_hz;
    let dt = t2 - t1;
    // ∫ cos(w t + φ) dt over [t1, t2], exact for w = 0. The difference of sines is written as a
    // product so that short intervals keep their relative precision.
    let int_cos = |w: f64, phi: f64| -> f64 {
        if w == 0.0 {
            phi.cos() * dt
        } else {
            let mid = w * 0.5 * (t1 + t2) + phi;
            2.0 * mid.cos() * (0.5 * w * dt).sin() / w
        }
    };
    let mut kinetic = 0.0;
    let mut potential = 0.0;
    for (i, a) in hs.iter().enumerate() {
        let wa = omega * a.order as f64;
        potential += a.amplitude_m * int_cos(wa, a.phase_rad);
        for b in &hs[i..] {
            let wb = omega * b.order as f64;
            let k = a.amplitude_m * b.amplitude_m * wa * wb;
            let sym = if std::ptr::eq(a, b) { 1.0 } else { 2.0 };
            kinetic += sym
                * 0.5
                * k
                * (int_cos(wa - wb, a.phase_rad - b.phase_rad)
                    - int_cos(wa + wb, a.phase_rad + b.phase_rad));
        }
    }
    0.5 * kinetic + g * potential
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
        self.derivative_bound(2)
    }
    fn freq_hz(&self) -> f64 {
        self.freq_hz
    }
    fn jerk_m_per_s3(&self, t_s: f64) -> f64 {
        let omega = TAU * self.freq_hz;
        self.harmonics
            .iter()
            .map(|h| {
                let w = omega * h.order as f64;
                h.amplitude_m * w.powi(3) * (w * t_s + h.phase_rad).sin()
            })
            .sum()
    }
    fn jerk_bound_m_per_s3(&self) -> f64 {
        self.derivative_bound(3)
    }
    fn position_bound_m(&self) -> f64 {
        self.derivative_bound(0)
    }
    fn snap_bound_m_per_s4(&self) -> f64 {
        self.derivative_bound(4)
    }
    fn riding_energy_integral(&self, t1_s: f64, t2_s: f64, g: f64) -> f64 {
        harmonic_riding_integral(self.freq_hz, &self.harmonics, t1_s, t2_s, g)
    }
}

impl HarmonicPlate {
    /// Σ |A_i| w_i^n: a bound on |z_p⁽ⁿ⁾|.
    fn derivative_bound(&self, n: i32) -> f64 {
        let omega = TAU * self.freq_hz;
        self.harmonics
            .iter()
            .map(|h| (h.amplitude_m * (omega * h.order as f64).powi(n)).abs())
            .sum()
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
    fn riding_energy_over_whole_periods_is_e0() {
        // ⟨½ v_p² + g z_p⟩ over whole periods is X²ω²/4 = a²/(16π² f²) (the paper's E0).
        let (f, a_g) = (80.0, 0.9);
        let p = CosinePlate::from_accel_g(f, a_g);
        let a = a_g * crate::G;
        let e0 = a * a / (16.0 * std::f64::consts::PI.powi(2) * f * f);
        let t1 = 0.123;
        let t2 = t1 + 7.0 / f;
        let e = p.riding_energy_integral(t1, t2, crate::G) / (t2 - t1);
        assert!((e - e0).abs() < 1e-12 * e0, "{e} vs {e0}");
    }

    #[test]
    fn riding_energy_integral_matches_quadrature() {
        // A two-harmonic plate over a fraction of a period, against Simpson's rule on 20 000
        // panels (error ~ (h⁴/180)·max|f''''| ≈ 1e-17 relative here, far below the 1e-10 asked).
        let p = HarmonicPlate {
            freq_hz: 60.0,
            harmonics: vec![
                Harmonic {
                    order: 1,
                    amplitude_m: 1e-4,
                    phase_rad: 0.3,
                },
                Harmonic {
                    order: 3,
                    amplitude_m: 7e-6,
                    phase_rad: -1.1,
                },
            ],
        };
        let (t1, t2) = (0.01, 0.0137);
        let f = |t: f64| {
            let s = p.state(t);
            0.5 * s.v_m_per_s * s.v_m_per_s + crate::G * s.z_m
        };
        let n = 20_000;
        let h = (t2 - t1) / n as f64;
        let mut sum = f(t1) + f(t2);
        for i in 1..n {
            sum += f(t1 + i as f64 * h) * if i % 2 == 1 { 4.0 } else { 2.0 };
        }
        let simpson = sum * h / 3.0;
        let exact = p.riding_energy_integral(t1, t2, crate::G);
        assert!(
            (exact - simpson).abs() < 1e-10 * simpson.abs(),
            "{exact} vs {simpson}"
        );
    }

    #[test]
    fn jerk_is_the_derivative_of_acceleration() {
        let p = HarmonicPlate {
            freq_hz: 50.0,
            harmonics: vec![
                Harmonic {
                    order: 1,
                    amplitude_m: 2e-4,
                    phase_rad: 0.0,
                },
                Harmonic {
                    order: 2,
                    amplitude_m: 1e-5,
                    phase_rad: 0.5,
                },
            ],
        };
        let c = CosinePlate::from_accel_g(50.0, 2.0);
        for i in 0..20 {
            let t = i as f64 * 1.3e-3;
            let h = 1e-7;
            // Central difference error ~ h² |z⁽⁵⁾|/6 ≈ 1e-14·(2e-4·314⁵) ≈ 6e-6 m/s³, vs jerk ~ 1e3.
            let fd = (p.accel_m_per_s2(t + h) - p.accel_m_per_s2(t - h)) / (2.0 * h);
            assert!((fd - p.jerk_m_per_s3(t)).abs() < 1e-5 * p.jerk_bound_m_per_s3());
            let fd = (c.accel_m_per_s2(t + h) - c.accel_m_per_s2(t - h)) / (2.0 * h);
            assert!((fd - c.jerk_m_per_s3(t)).abs() < 1e-5 * c.jerk_bound_m_per_s3());
        }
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
