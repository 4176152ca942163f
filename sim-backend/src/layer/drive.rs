//! The plate as the layer sees it: a harmonic waveform with precomputed bounds on its derivatives
//! (for the guaranteed root searches) and the true peak downward acceleration (for sleeping and for
//! the roughness rate). The rocking mode scales it locally by s(x) = 1 + rocking · x/R.

use std::f64::consts::TAU;

use crate::G;
use crate::plate::HarmonicPlate;

#[derive(Debug, Clone)]
pub(crate) struct Drive {
    pub plate: HarmonicPlate,
    /// (amplitude m, angular frequency rad/s, phase rad) per harmonic.
    terms: Vec<(f64, f64, f64)>,
    /// Per harmonic: (order, amplitude, ω_k, cos φ, sin φ); evaluated from one sin_cos of the
    /// fundamental by the Chebyshev recurrence.
    fast: Vec<(u32, f64, f64, f64, f64)>,
    omega: f64,
    pub still: bool,
    pub freq_hz: f64,
    pub x_max_m: f64,
    pub v_max: f64,
    pub a_max: f64,
    /// Bound on |z_p'''| (m/s³), for the local root bounds.
    pub jerk_max: f64,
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
        let mut fast: Vec<(u32, f64, f64, f64, f64)> = plate
            .harmonics
            .iter()
            .filter(|h| h.amplitude_m != 0.0 && h.order > 0)
            .map(|h| {
                let (sp, cp) = h.phase_rad.sin_cos();
                (h.order, h.amplitude_m, omega * h.order as f64, cp, sp)
            })
            .collect();
        fast.sort_by_key(|h| h.0);
        let mut d = Self {
            fast: if still { Vec::new() } else { fast },
            omega,
            still,
            freq_hz: plate.freq_hz,
            x_max_m,
            v_max,
            a_max,
            jerk_max,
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

    /// cos and sin of k·ωt + φ for each harmonic, from one sin_cos.
    #[inline]
    fn phases(&self, t: f64, mut f: impl FnMut(f64, f64, f64, f64)) {
        let (s1, c1) = sin_cos(self.omega * t);
        let (mut sk, mut ck) = (0.0f64, 1.0f64);
        let mut k = 0u32;
        for &(order, amp, w, cp, sp) in &self.fast {
            while k < order {
                // (sin, cos) of (k+1)θ from kθ and θ.
                let (sn, cn) = (sk * c1 + ck * s1, ck * c1 - sk * s1);
                sk = sn;
                ck = cn;
                k += 1;
            }
            // cos(kθ + φ), sin(kθ + φ)
            f(amp, w, ck * cp - sk * sp, sk * cp + ck * sp);
        }
    }

    /// (z, v) of the mean plate.
    #[inline]
    pub fn zv(&self, t: f64) -> (f64, f64) {
        let (mut z, mut v) = (0.0, 0.0);
        self.phases(t, |a, w, c, s| {
            z += a * c;
            v -= a * w * s;
        });
        (z, v)
    }

    /// (z, v, a) of the mean plate.
    #[inline]
    pub fn zva(&self, t: f64) -> (f64, f64, f64) {
        let (mut z, mut v, mut acc) = (0.0, 0.0, 0.0);
        self.phases(t, |a, w, c, s| {
            z += a * c;
            v -= a * w * s;
            acc -= a * w * w * c;
        });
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
        self.phases(t, |a, w, c, s| {
            acc -= a * w * w * c;
            j += a * w * w * w * s;
        });
        (acc, j)
    }

    /// Highest rise above the plate (m) of a bead resting at amplitude factor `s` (the local
    /// plate is s·z_p) when the plate lets it go: for each take-off in a period (s·a_p reaching
    /// −g from above, located to 1e-9 of a period), the free flight from the plate's position
    /// and velocity, h(τ) = s·(z_p(t₀) + v_p(t₀)·τ − z_p(t₀ + τ)) − g·τ²/2, sampled at 1/1024 of
    /// a period until it lands. 0 if the plate never lets it go.
    pub fn takeoff_hop_m(&self, s: f64) -> f64 {
        if self.still || s * self.max_down_accel < G {
            return 0.0;
        }
        let n = 1024;
        let period = self.period_s();
        let dt = period / n as f64;
        let f = |t: f64| s * self.accel(t) + G;
        let mut best = 0.0f64;
        let mut prev = f(0.0);
        for k in 1..=n {
            let t = k as f64 * dt;
            let cur = f(t);
            if prev >= 0.0 && cur < 0.0 {
                let (mut lo, mut hi) = (t - dt, t);
                for _ in 0..30 {
                    let mid = 0.5 * (lo + hi);
                    if f(mid) >= 0.0 {
                        lo = mid;
                    } else {
                        hi = mid;
                    }
                }
                let t0 = lo;
                let (z0, v0) = self.zv(t0);
                for m in 1..=n {
                    let tau = m as f64 * dt;
                    let h = s * (z0 + v0 * tau - self.zv(t0 + tau).0) - 0.5 * G * tau * tau;
                    if h < 0.0 {
                        break;
                    }
                    best = best.max(h);
                }
            }
            prev = cur;
        }
        best
    }

    /// The largest amplitude factor s ≤ `s_max` at which a resting bead is lifted by less
    /// than `lock_hop_m` ([`Drive::takeoff_hop_m`], bisected to 1e-6 of s): up to it the plate
    /// holds a resting bead (a lower hop is contact, `materials.lock_hop_m`).
    pub fn held_amplitude(&self, lock_hop_m: f64, s_max: f64) -> f64 {
        if self.still || s_max * self.max_down_accel < G || self.takeoff_hop_m(s_max) < lock_hop_m {
            return s_max;
        }
        let mut lo = G / self.max_down_accel;
        let mut hi = s_max;
        if lock_hop_m <= 0.0 || self.takeoff_hop_m(lo) >= lock_hop_m {
            return lo;
        }
        while hi - lo > 1e-6 {
            let mid = 0.5 * (lo + hi);
            if self.takeoff_hop_m(mid) < lock_hop_m {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        lo
    }

    pub fn period_s(&self) -> f64 {
        if self.still { 1e-2 } else { 1.0 / self.freq_hz }
    }
}

/// sin and cos of `x`, inlined: Cody–Waite reduction by π/2 in three 33-bit parts (exact
/// products for |x| < 2^20·π/2 ≈ 1.6e6 rad, i.e. 30 min of a 140 Hz drive; beyond, libm) and
/// fdlibm's minimax kernels on [−π/4, π/4] (< 1 ulp). The plate is evaluated at every step of
/// every root search, and libm's `sin_cos` call was ~17 % of the engine's time in a gas.
#[inline]
#[allow(clippy::excessive_precision)] // fdlibm's coefficients, as published
pub(crate) fn sin_cos(x: f64) -> (f64, f64) {
    // fdlibm's pio2_1, pio2_2, pio2_3: π/2 in 33-bit pieces.
    const PIO2_1: f64 = f64::from_bits(0x3FF9_21FB_5440_0000);
    const PIO2_2: f64 = f64::from_bits(0x3DD0_B461_1A60_0000);
    const PIO2_3: f64 = f64::from_bits(0x3BA3_198A_2E00_0000);
    if x.is_nan() || x.abs() >= 1.6e6 {
        return x.sin_cos();
    }
    // Round to nearest by the 1.5·2^52 shift (exact for |y| < 2^51; `f64::round` is a libm call
    // without SSE4.1).
    const SHIFT: f64 = 6_755_399_441_055_744.0;
    let n = (x * std::f64::consts::FRAC_2_PI + SHIFT) - SHIFT;
    let r = ((x - n * PIO2_1) - n * PIO2_2) - n * PIO2_3;
    let z = r * r;
    let sin_r = {
        const S1: f64 = -1.666_666_666_666_663_243_48e-1;
        const S2: f64 = 8.333_333_333_322_489_461_24e-3;
        const S3: f64 = -1.984_126_982_985_794_931_34e-4;
        const S4: f64 = 2.755_731_370_707_006_767_89e-6;
        const S5: f64 = -2.505_076_025_340_686_341_95e-8;
        const S6: f64 = 1.589_690_995_211_550_102_21e-10;
        let p = S2 + z * (S3 + z * (S4 + z * (S5 + z * S6)));
        r + r * z * (S1 + z * p)
    };
    let cos_r = {
        const C1: f64 = 4.166_666_666_666_660_190_37e-2;
        const C2: f64 = -1.388_888_888_887_410_957_49e-3;
        const C3: f64 = 2.480_158_728_947_672_941_78e-5;
        const C4: f64 = -2.755_731_435_139_066_330_35e-7;
        const C5: f64 = 2.087_572_321_298_174_827_90e-9;
        const C6: f64 = -1.135_964_755_778_819_482_65e-11;
        let q = z * (C1 + z * (C2 + z * (C3 + z * (C4 + z * (C5 + z * C6)))));
        let hz = 0.5 * z;
        let w = 1.0 - hz;
        w + (((1.0 - w) - hz) + z * q)
    };
    match (n as i64) & 3 {
        0 => (sin_r, cos_r),
        1 => (cos_r, -sin_r),
        2 => (-sin_r, -cos_r),
        _ => (-cos_r, sin_r),
    }
}

#[cfg(test)]
mod tests {
    use super::{Drive, sin_cos};
    use crate::G;
    use crate::plate::{Harmonic, HarmonicPlate};

    fn sine(freq_hz: f64, accel_g: f64) -> Drive {
        let w = std::f64::consts::TAU * freq_hz;
        Drive::new(HarmonicPlate {
            freq_hz,
            harmonics: vec![Harmonic {
                order: 1,
                amplitude_m: accel_g * G / (w * w),
                phase_rad: 0.0,
            }],
        })
    }

    /// The take-off hop against an independent integration: RK4 of h'' = −(g + s·a_p) from
    /// the analytic take-off phase (cos ωt₀ = 1/(sΓ)) at 1e5 steps per period.
    #[test]
    fn takeoff_hop_matches_an_integrated_flight() {
        for (f, gamma, s) in [(80.0, 1.2, 1.0), (140.0, 0.975, 1.03), (40.0, 1.01, 1.0)] {
            let d = sine(f, gamma);
            let w = std::f64::consts::TAU * f;
            let a0 = gamma * G;
            // a_p = −A ω² cos ωt: below −g for |ωt| < acos(1/(sΓ)); take-off where it enters.
            let t0 = -(1.0 / (s * gamma)).acos() / w;
            let acc = |t: f64| -(G - s * a0 * (w * t).cos());
            let (mut h, mut v, mut t, mut best) = (0.0f64, 0.0f64, t0, 0.0f64);
            let dt = 1.0 / (f * 1e5);
            loop {
                let (k1h, k1v) = (v, acc(t));
                let (k2h, k2v) = (v + 0.5 * dt * k1v, acc(t + 0.5 * dt));
                let (k3h, k3v) = (v + 0.5 * dt * k2v, acc(t + 0.5 * dt));
                let (k4h, k4v) = (v + dt * k3v, acc(t + dt));
                h += dt / 6.0 * (k1h + 2.0 * k2h + 2.0 * k3h + k4h);
                v += dt / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v);
                t += dt;
                if h < 0.0 || t > t0 + 1.0 / f {
                    break;
                }
                best = best.max(h);
            }
            let hop = d.takeoff_hop_m(s);
            // Sampling at 1/1024 period misses the apex by at most ~(π/1024)²/2 relative.
            assert!(
                (hop - best).abs() <= 1e-4 * best + 1e-15,
                "f {f} Γ {gamma} s {s}: hop {hop:e} m, integrated {best:e} m"
            );
        }
        // Below 1 g locally the plate never lets go.
        assert_eq!(sine(80.0, 0.95).takeoff_hop_m(1.03), 0.0);
    }

    #[test]
    fn held_amplitude_is_where_the_hop_reaches_lock_hop() {
        let d = sine(140.0, 0.99);
        let s = d.held_amplitude(1e-8, 1.03);
        assert!(s > 1.0 / 0.99 && s < 1.03, "{s}");
        assert!(d.takeoff_hop_m(s) < 1e-8);
        assert!(d.takeoff_hop_m(s + 1e-5) >= 1e-8);
        // Off: only where nothing lifts the bead.
        let s0 = d.held_amplitude(0.0, 1.03);
        assert!((s0 - G / d.max_down_accel).abs() < 1e-12);
        // Nothing lifted anywhere: the whole plate holds.
        assert_eq!(sine(80.0, 0.9).held_amplitude(1e-8, 1.03), 1.03);
    }
    use rand::{RngExt, SeedableRng};

    #[test]
    fn sin_cos_agrees_with_libm_to_an_ulp_or_two() {
        // The kernels are < 1 ulp; with libm's own < 1 ulp the two can differ by ~2 ulp of
        // the result (or of 1 near zeros, where the reduction's absolute error ~1e-16 shows).
        let mut r = rand_pcg::Pcg64Mcg::seed_from_u64(5);
        for k in 0..200_000 {
            let x = match k % 3 {
                0 => r.random_range(-4.0..4.0f64),
                1 => r.random_range(-2e5..2e5f64),
                _ => r.random_range(-1.6e6..1.6e6f64),
            };
            let (s, c) = sin_cos(x);
            let (s0, c0) = x.sin_cos();
            let tol = |v: f64| 2.5 * f64::EPSILON * v.abs().max(1.0e-1);
            assert!((s - s0).abs() <= tol(s0), "sin({x}) = {s}, libm {s0}");
            assert!((c - c0).abs() <= tol(c0), "cos({x}) = {c}, libm {c0}");
        }
        assert_eq!(sin_cos(0.0), (0.0, 1.0));
        assert!(sin_cos(f64::NAN).0.is_nan());
        assert_eq!(sin_cos(1e7), 1e7f64.sin_cos());
    }
}
