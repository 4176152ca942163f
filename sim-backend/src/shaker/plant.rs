//! The electrodynamic shaker and its payload as a linear state-space system.
//!
//! Two masses: the armature `m1` on its suspension (`k_s`, `c_s`) to the body, and the payload
//! `m2` (table, container, beads) joined to it by the armature's own stiffness (`k_c`, `c_c`).
//! The force is `Bl · i` from the amplifier current. The state is `[x1, v1, x2, v2]`; the output
//! is the payload acceleration, which is where the accelerometer sits. With `k_c ≫ k_s` the
//! system has a suspension resonance near `√(k_s/(m1+m2))/2π` and an armature resonance near
//! `√(k_c/μ)/2π` (μ the reduced mass); between them the response is the mass line
//! `a ≈ Bl i/(m1+m2)`, where the drive band 40–140 Hz lies.
//!
//! Discretisation is exact for an input held over each sample (zero-order hold):
//! `x[n+1] = Φ x[n] + Γ i[n]` with `[Φ Γ; 0 1] = exp([A B; 0 0] T)`, computed once per sample rate.
#![allow(clippy::needless_range_loop)] // index loops read like the matrix algebra they do

use super::error::ShakerParamError;
use super::expm::{Mat, expm};

/// Physical parameters of the shaker and payload. [`Default`]: a VTS500-class shaker (1 kg
/// armature, Bl = 20 N/A) carrying a 2 kg container: 10 Hz suspension resonance (damping ratio
/// 0.2) and 2.5 kHz armature resonance (damping ratio 0.03).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct PlantParams {
    pub force_constant_n_per_amp: f64,
    pub armature_mass_kg: f64,
    pub payload_mass_kg: f64,
    pub suspension_hz: f64,
    pub suspension_damping_ratio: f64,
    pub armature_hz: f64,
    pub armature_damping_ratio: f64,
}

impl Default for PlantParams {
    fn default() -> Self {
        Self {
            force_constant_n_per_amp: 20.0,
            armature_mass_kg: 1.0,
            payload_mass_kg: 2.0,
            suspension_hz: 10.0,
            suspension_damping_ratio: 0.2,
            armature_hz: 2500.0,
            armature_damping_ratio: 0.03,
        }
    }
}

impl PlantParams {
    pub(crate) fn validate(&self, sample_rate_hz: f64) -> Result<(), ShakerParamError> {
        let bad = |field: &'static str, message: String| ShakerParamError { field, message };
        let pos = |x: f64| x.is_finite() && x > 0.0;
        if !pos(self.force_constant_n_per_amp) {
            return Err(bad(
                "plant.force_constant_n_per_amp",
                "must be positive".into(),
            ));
        }
        if !pos(self.armature_mass_kg) {
            return Err(bad("plant.armature_mass_kg", "must be positive".into()));
        }
        if !pos(self.payload_mass_kg) {
            return Err(bad("plant.payload_mass_kg", "must be positive".into()));
        }
        if !(pos(self.suspension_hz) && self.suspension_hz * 10.0 < self.armature_hz) {
            return Err(bad(
                "plant.suspension_hz",
                format!(
                    "{} Hz must be positive and below a tenth of the armature resonance",
                    self.suspension_hz
                ),
            ));
        }
        if !(pos(self.armature_hz) && self.armature_hz < 0.5 * sample_rate_hz) {
            return Err(bad(
                "plant.armature_hz",
                format!(
                    "{} Hz must be positive and below the Nyquist frequency {} Hz",
                    self.armature_hz,
                    0.5 * sample_rate_hz
                ),
            ));
        }
        for (field, z) in [
            (
                "plant.suspension_damping_ratio",
                self.suspension_damping_ratio,
            ),
            ("plant.armature_damping_ratio", self.armature_damping_ratio),
        ] {
            if !(z.is_finite() && z > 0.0 && z < 1.0) {
                return Err(bad(field, format!("{z} must be in (0, 1)")));
            }
        }
        Ok(())
    }

    /// Continuous-time matrices (A, B, C) of the model, input in amperes, output in m/s².
    pub fn state_space(&self) -> (Mat<4>, [f64; 4], [f64; 4]) {
        let (m1, m2) = (self.armature_mass_kg, self.payload_mass_kg);
        let total = m1 + m2;
        let mu = m1 * m2 / total;
        let ws = std::f64::consts::TAU * self.suspension_hz;
        let wa = std::f64::consts::TAU * self.armature_hz;
        let ks = ws * ws * total;
        let cs = 2.0 * self.suspension_damping_ratio * (ks * total).sqrt();
        let kc = wa * wa * mu;
        let cc = 2.0 * self.armature_damping_ratio * (kc * mu).sqrt();
        let a = [
            [0.0, 1.0, 0.0, 0.0],
            [-(ks + kc) / m1, -(cs + cc) / m1, kc / m1, cc / m1],
            [0.0, 0.0, 0.0, 1.0],
            [kc / m2, cc / m2, -kc / m2, -cc / m2],
        ];
        let b = [0.0, self.force_constant_n_per_amp / m1, 0.0, 0.0];
        let c = [kc / m2, cc / m2, -kc / m2, -cc / m2];
        (a, b, c)
    }

    /// Continuous-time steady-state payload acceleration per ampere at angular frequency ω,
    /// as (re, im): for i = sin ωt the acceleration is |H| sin(ωt + arg H).
    pub fn continuous_accel_response(&self, omega: f64) -> (f64, f64) {
        let (a, b, c) = self.state_space();
        // Solve (jω I − A) X = B, then H = C X.
        let mut m = [[C64::ZERO; 4]; 4];
        for i in 0..4 {
            for j in 0..4 {
                m[i][j] = C64::new(-a[i][j], if i == j { omega } else { 0.0 });
            }
        }
        let x = solve4(m, b.map(|v| C64::new(v, 0.0)));
        let h = (0..4).fold(C64::ZERO, |acc, i| acc.add(x[i].scale(c[i])));
        (h.re, h.im)
    }
}

/// A tiny complex number for frequency responses.
#[derive(Debug, Clone, Copy, PartialEq)]
struct C64 {
    re: f64,
    im: f64,
}

impl C64 {
    const ZERO: C64 = C64 { re: 0.0, im: 0.0 };
    fn new(re: f64, im: f64) -> Self {
        Self { re, im }
    }
    fn add(self, o: C64) -> C64 {
        C64::new(self.re + o.re, self.im + o.im)
    }
    fn sub(self, o: C64) -> C64 {
        C64::new(self.re - o.re, self.im - o.im)
    }
    fn mul(self, o: C64) -> C64 {
        C64::new(
            self.re * o.re - self.im * o.im,
            self.re * o.im + self.im * o.re,
        )
    }
    fn div(self, o: C64) -> C64 {
        let d = o.re * o.re + o.im * o.im;
        C64::new(
            (self.re * o.re + self.im * o.im) / d,
            (self.im * o.re - self.re * o.im) / d,
        )
    }
    fn scale(self, k: f64) -> C64 {
        C64::new(self.re * k, self.im * k)
    }
    fn abs(self) -> f64 {
        self.re.hypot(self.im)
    }
}

/// Complex 4×4 solve by Gaussian elimination with partial pivoting (the matrices here are
/// well conditioned: jωI − A or zI − Φ away from their poles).
fn solve4(mut m: [[C64; 4]; 4], mut r: [C64; 4]) -> [C64; 4] {
    for col in 0..4 {
        let mut piv = col;
        for row in col + 1..4 {
            if m[row][col].abs() > m[piv][col].abs() {
                piv = row;
            }
        }
        m.swap(col, piv);
        r.swap(col, piv);
        for row in col + 1..4 {
            let f = m[row][col].div(m[col][col]);
            for k in col..4 {
                m[row][k] = m[row][k].sub(f.mul(m[col][k]));
            }
            r[row] = r[row].sub(f.mul(r[col]));
        }
    }
    let mut x = [C64::ZERO; 4];
    for row in (0..4).rev() {
        let mut acc = r[row];
        for k in row + 1..4 {
            acc = acc.sub(m[row][k].mul(x[k]));
        }
        x[row] = acc.div(m[row][row]);
    }
    x
}

/// The discretised plant with its state.
#[derive(Debug, Clone)]
pub struct Plant {
    phi: Mat<4>,
    gamma: [f64; 4],
    c: [f64; 4],
    x: [f64; 4],
    sample_period_s: f64,
}

impl Plant {
    /// Discretises the model at `sample_rate_hz` (zero-order hold) and starts it at rest.
    pub fn new(params: &PlantParams, sample_rate_hz: f64) -> Self {
        let (a, b, c) = params.state_space();
        let t = 1.0 / sample_rate_hz;
        let mut aug: Mat<5> = [[0.0; 5]; 5];
        for i in 0..4 {
            for j in 0..4 {
                aug[i][j] = a[i][j] * t;
            }
            aug[i][4] = b[i] * t;
        }
        let e = expm(&aug);
        let mut phi = [[0.0; 4]; 4];
        let mut gamma = [0.0; 4];
        for i in 0..4 {
            phi[i][..4].copy_from_slice(&e[i][..4]);
            gamma[i] = e[i][4];
        }
        Self {
            phi,
            gamma,
            c,
            x: [0.0; 4],
            sample_period_s: t,
        }
    }

    /// The discrete transition matrix Φ and input vector Γ.
    pub fn matrices(&self) -> (&Mat<4>, &[f64; 4]) {
        (&self.phi, &self.gamma)
    }

    /// Holds `current_amps` for one sample and returns the payload acceleration at the end of
    /// it, m/s².
    #[inline(always)]
    pub fn step(&mut self, current_amps: f64) -> f64 {
        let x = self.x;
        let p = &self.phi;
        let g = &self.gamma;
        let mut nx = [0.0; 4];
        for i in 0..4 {
            nx[i] = p[i][0] * x[0]
                + p[i][1] * x[1]
                + p[i][2] * x[2]
                + p[i][3] * x[3]
                + g[i] * current_amps;
        }
        self.x = nx;
        self.c[0] * nx[0] + self.c[1] * nx[1] + self.c[2] * nx[2] + self.c[3] * nx[3]
    }

    /// The state `[x1, v1, x2, v2]` (m, m/s).
    pub fn state(&self) -> [f64; 4] {
        self.x
    }

    /// Sets the state (the simulator's hot loop keeps it in locals).
    pub fn set_state(&mut self, x: [f64; 4]) {
        self.x = x;
    }

    /// Φ, Γ and the output row C (payload acceleration = C x).
    pub fn matrices_and_output(&self) -> (&Mat<4>, &[f64; 4], &[f64; 4]) {
        (&self.phi, &self.gamma, &self.c)
    }

    /// Exact steady-state response of the *sampled* system to a sampled sine current at ω:
    /// (re, im) with i[n] = sin(ω n T) giving a[n] = |H| sin(ω n T + arg H), in (m/s²)/A.
    pub fn accel_response(&self, omega: f64) -> (f64, f64) {
        let z = C64::new(
            (omega * self.sample_period_s).cos(),
            (omega * self.sample_period_s).sin(),
        );
        let mut m = [[C64::ZERO; 4]; 4];
        for i in 0..4 {
            for j in 0..4 {
                let d = if i == j { z } else { C64::ZERO };
                m[i][j] = d.sub(C64::new(self.phi[i][j], 0.0));
            }
        }
        let x = solve4(m, self.gamma.map(|v| C64::new(v, 0.0)));
        // Output is read after the update: y[n] = C x[n+1] = C X z e^{jωnT}.
        let h = (0..4).fold(C64::ZERO, |acc, i| acc.add(x[i].scale(self.c[i])));
        let h = h.mul(z);
        (h.re, h.im)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::TAU;

    /// In the mass line the acceleration per ampere is Bl/(m1+m2); the resonances change it by
    /// ω_s²/ω² (suspension) and ω²/ω_a² (armature) to first order, so at 80 Hz with 10 Hz and
    /// 2.5 kHz resonances the response is within 2 % of it.
    #[test]
    fn mass_line_response_is_bl_over_total_mass() {
        let p = PlantParams::default();
        let (re, im) = p.continuous_accel_response(TAU * 80.0);
        let mag = re.hypot(im);
        let mass_line = p.force_constant_n_per_amp / (p.armature_mass_kg + p.payload_mass_kg);
        assert!((mag / mass_line - 1.0).abs() < 0.02, "{mag} vs {mass_line}");
    }

    /// The response peaks near the named resonances.
    #[test]
    fn resonances_are_where_the_parameters_put_them() {
        let p = PlantParams {
            suspension_damping_ratio: 0.02,
            ..PlantParams::default()
        };
        let mag = |f: f64| {
            let (re, im) = p.continuous_accel_response(TAU * f);
            re.hypot(im)
        };
        // Velocity-like peaks: scan the displacement response |H|/ω² near 10 Hz and |H| near 2.5 kHz.
        let peak = |lo: f64, hi: f64, weight: &dyn Fn(f64) -> f64| {
            let mut best = (lo, 0.0);
            let mut f = lo;
            while f < hi {
                let v = mag(f) * weight(f);
                if v > best.1 {
                    best = (f, v);
                }
                f *= 1.001;
            }
            best.0
        };
        let fs = peak(5.0, 20.0, &|f| 1.0 / (f * f));
        let fa = peak(1500.0, 4000.0, &|_| 1.0);
        assert!((fs / 10.0 - 1.0).abs() < 0.01, "suspension peak at {fs} Hz");
        assert!((fa / 2500.0 - 1.0).abs() < 0.02, "armature peak at {fa} Hz");
    }

    /// The sampled system's steady state, found by running it, matches its exact discrete
    /// response; and that differs from the continuous one by the zero-order hold only
    /// (amplitude within 0.1 % at 140 Hz, 10 kS/s, where sinc droop is 0.03 %).
    #[test]
    fn discretised_plant_matches_exact_and_continuous_responses() {
        let p = PlantParams::default();
        let fs = 10_000.0;
        let f = 140.0;
        let mut plant = Plant::new(&p, fs);
        let w = TAU * f;
        let n_settle = (3.0 * fs) as usize;
        let mut peak: f64 = 0.0;
        for n in 0..n_settle + 1000 {
            let y = plant.step((w * n as f64 / fs).sin());
            if n >= n_settle {
                // sample the response on a fine grid: over 1000 samples (14 cycles) the largest
                // |y| is within 1 - cos(π f/fs) ≈ 1e-3 of the amplitude; use a fit instead:
                peak = peak.max(y.abs());
            }
        }
        let (re, im) = plant.accel_response(w);
        let exact = re.hypot(im);
        assert!(peak <= exact * (1.0 + 1e-9), "{peak} > {exact}");
        assert!(peak >= exact * (1.0 - 1.1e-3), "{peak} ≪ {exact}");
        let (cre, cim) = p.continuous_accel_response(w);
        let cont = cre.hypot(cim);
        assert!((exact / cont - 1.0).abs() < 1e-3, "{exact} vs {cont}");
    }
}
