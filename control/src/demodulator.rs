//! Lock-in demodulation of accelerometer samples over whole drive cycles.
//!
//! Each window spans the whole number of drive cycles closest to (and at least) the loop's
//! minimum update period. The fundamental is a least-squares fit of `a0 + a cos θ + b sin θ`
//! with θ = 2π f t on the drive's clock: exact for a sinusoid plus offset even when the window
//! is not an exact number of cycles at this sample rate (plain I/Q correlation would leak the
//! negative-frequency image by ~δ/2k for a residual of δ cycles in k). Harmonics 2…n are
//! correlated plainly (they only feed the THD figure). The residual after the fit estimates the
//! noise, hence the standard deviation of the amplitude estimate, which the update law uses to
//! tell a real gain change from noise.
//!
//! [`block_amplitude_g`] applies the same fit to one block of any length: the service's guard
//! watches Γ with it, independently of the loop.

use shaker_drivers::AccelBlock;
use shaker_drivers::accel::solve3;

/// One demodulated window.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Demodulated {
    /// Time just after the window's last sample, s.
    pub t_end_s: f64,
    /// Fundamental amplitude, g (peak).
    pub amplitude_g: f64,
    /// Phase of the fundamental against cos(2π f t), rad.
    pub phase_rad: f64,
    /// Total harmonic distortion: √(Σ_{k≥2} A_k²)/A_1.
    pub thd: f64,
    /// Standard deviation of `amplitude_g` due to the noise seen in the window, g.
    pub amplitude_sigma_g: f64,
    /// Largest |sample| in the window, g (for saturation checks).
    pub peak_abs_g: f64,
}

/// A fault in the sample stream.
#[derive(Debug, Clone, PartialEq)]
pub enum StreamFault {
    NotANumber {
        t_s: f64,
    },
    /// The block starts before the previous one ended (repeated or stale data).
    Stale {
        t0_s: f64,
        expected_t_s: f64,
    },
    /// The block starts after a gap.
    Gap {
        t0_s: f64,
        expected_t_s: f64,
    },
    SampleRate {
        expected_hz: f64,
        got_hz: f64,
    },
}

const MAX_HARMONIC: usize = 5;

/// The streaming demodulator.
#[derive(Debug, Clone)]
pub struct Demodulator {
    freq_hz: f64,
    sample_rate_hz: f64,
    window_len: usize,
    // accumulators of the current window
    count: usize,
    t_first: f64,
    n: f64,
    sc: f64,
    ss: f64,
    scc: f64,
    sss: f64,
    scs: f64,
    sy: f64,
    syc: f64,
    sys: f64,
    syy: f64,
    harm: [(f64, f64); MAX_HARMONIC + 1],
    peak: f64,
    // reference oscillator
    c: f64,
    s: f64,
    dc: f64,
    ds: f64,
    /// Time of the sample expected next, if the stream has started.
    expected_t: Option<f64>,
    /// Samples before this time are skipped (settling after a drive change).
    skip_until_s: f64,
}

/// Window length in samples for drive frequency `freq_hz`: the whole number of cycles that
/// covers at least `min_window_s`, rounded to the nearest sample.
pub fn window_len(freq_hz: f64, sample_rate_hz: f64, min_window_s: f64) -> usize {
    let cycles = (min_window_s * freq_hz).ceil().max(1.0);
    ((cycles * sample_rate_hz / freq_hz).round() as usize).max(8)
}

impl Demodulator {
    pub fn new(freq_hz: f64, sample_rate_hz: f64, min_window_s: f64) -> Self {
        let w = std::f64::consts::TAU * freq_hz / sample_rate_hz;
        let (ds, dc) = w.sin_cos();
        Self {
            freq_hz,
            sample_rate_hz,
            window_len: window_len(freq_hz, sample_rate_hz, min_window_s),
            count: 0,
            t_first: 0.0,
            n: 0.0,
            sc: 0.0,
            ss: 0.0,
            scc: 0.0,
            sss: 0.0,
            scs: 0.0,
            sy: 0.0,
            syc: 0.0,
            sys: 0.0,
            syy: 0.0,
            harm: [(0.0, 0.0); MAX_HARMONIC + 1],
            peak: 0.0,
            c: 1.0,
            s: 0.0,
            dc,
            ds,
            expected_t: None,
            skip_until_s: f64::NEG_INFINITY,
        }
    }

    /// A demodulator whose windows are exactly `window_len` samples (not whole cycles).
    pub fn with_window_len(freq_hz: f64, sample_rate_hz: f64, window_len: usize) -> Self {
        let mut li = Self::new(freq_hz, sample_rate_hz, 1.0 / freq_hz);
        li.window_len = window_len.max(1);
        li
    }

    pub fn window_len(&self) -> usize {
        self.window_len
    }

    pub fn window_s(&self) -> f64 {
        self.window_len as f64 / self.sample_rate_hz
    }

    pub fn sample_rate_hz(&self) -> f64 {
        self.sample_rate_hz
    }

    /// Drops the partial window and skips samples before `t_s`.
    pub fn restart_at(&mut self, t_s: f64) {
        self.clear_window();
        self.skip_until_s = t_s;
    }

    fn clear_window(&mut self) {
        self.count = 0;
        self.n = 0.0;
        self.sc = 0.0;
        self.ss = 0.0;
        self.scc = 0.0;
        self.sss = 0.0;
        self.scs = 0.0;
        self.sy = 0.0;
        self.syc = 0.0;
        self.sys = 0.0;
        self.syy = 0.0;
        self.harm = [(0.0, 0.0); MAX_HARMONIC + 1];
        self.peak = 0.0;
    }

    /// Feeds a block; returns the windows it completed.
    pub fn push(&mut self, block: &AccelBlock) -> Result<Vec<Demodulated>, StreamFault> {
        let fs = self.sample_rate_hz;
        if (block.sample_rate_hz - fs).abs() > 1e-9 * fs {
            return Err(StreamFault::SampleRate {
                expected_hz: fs,
                got_hz: block.sample_rate_hz,
            });
        }
        let dt = 1.0 / fs;
        if let Some(exp) = self.expected_t {
            if block.t0_s < exp - 0.5 * dt {
                return Err(StreamFault::Stale {
                    t0_s: block.t0_s,
                    expected_t_s: exp,
                });
            }
            if block.t0_s > exp + 0.5 * dt {
                return Err(StreamFault::Gap {
                    t0_s: block.t0_s,
                    expected_t_s: exp,
                });
            }
        }
        self.expected_t = Some(block.t0_s + block.samples_g.len() as f64 * dt);
        if let Some(i) = block.samples_g.iter().position(|y| !y.is_finite()) {
            return Err(StreamFault::NotANumber {
                t_s: block.time_of(i),
            });
        }
        let mut out = Vec::new();
        let omega = std::f64::consts::TAU * self.freq_hz;
        let mut i = 0;
        let len = block.samples_g.len();
        // Skip settling samples.
        while i < len && block.time_of(i) < self.skip_until_s - 0.25 * dt {
            i += 1;
        }
        while i < len {
            if self.count == 0 {
                self.t_first = block.time_of(i);
                let (s, c) = (omega * self.t_first).sin_cos();
                self.s = s;
                self.c = c;
            }
            let take = (self.window_len - self.count).min(len - i);
            self.accumulate(&block.samples_g[i..i + take]);
            i += take;
            if self.count == self.window_len {
                out.push(self.finish());
                self.clear_window();
            }
        }
        Ok(out)
    }

    #[inline]
    fn accumulate(&mut self, ys: &[f64]) {
        let (dc, ds) = (self.dc, self.ds);
        let (mut c, mut s) = (self.c, self.s);
        let mut acc = [
            self.n, self.sc, self.ss, self.scc, self.sss, self.scs, self.sy, self.syc, self.sys,
            self.syy,
        ];
        let mut harm = self.harm;
        let mut peak = self.peak;
        for &y in ys {
            acc[0] += 1.0;
            acc[1] += c;
            acc[2] += s;
            acc[3] += c * c;
            acc[4] += s * s;
            acc[5] += c * s;
            acc[6] += y;
            acc[7] += y * c;
            acc[8] += y * s;
            acc[9] += y * y;
            // harmonics k = 2..5 as powers of e^{jθ}
            let (mut hc, mut hs) = (c, s);
            for h in harm.iter_mut().skip(2) {
                let nc = hc * c - hs * s;
                hs = hs * c + hc * s;
                hc = nc;
                h.0 += y * hc;
                h.1 += y * hs;
            }
            peak = f64::max(peak, y.abs());
            let ns = s * dc + c * ds;
            c = c * dc - s * ds;
            s = ns;
        }
        [
            self.n, self.sc, self.ss, self.scc, self.sss, self.scs, self.sy, self.syc, self.sys,
            self.syy,
        ] = acc;
        self.harm = harm;
        self.peak = peak;
        self.c = c;
        self.s = s;
        self.count += ys.len();
    }

    fn finish(&self) -> Demodulated {
        let m = [
            [self.n, self.sc, self.ss],
            [self.sc, self.scc, self.scs],
            [self.ss, self.scs, self.sss],
        ];
        let x = solve3(m, [self.sy, self.syc, self.sys]).unwrap_or([0.0; 3]);
        let (a0, a, b) = (x[0], x[1], x[2]);
        let amp = a.hypot(b);
        let nn = self.n.max(1.0);
        let mut harm_power = 0.0;
        for h in self.harm.iter().skip(2) {
            let ak = 2.0 / nn * h.0.hypot(h.1);
            harm_power += ak * ak;
        }
        let thd = if amp > 0.0 {
            harm_power.sqrt() / amp
        } else {
            0.0
        };
        // Residual power after removing offset, fundamental and harmonics.
        let fitted = a0 * a0 + 0.5 * amp * amp + 0.5 * harm_power;
        let dof = (nn - 3.0 - 2.0 * (MAX_HARMONIC as f64 - 1.0)).max(1.0);
        let resid = ((self.syy / nn - fitted).max(0.0) * nn / dof).sqrt();
        Demodulated {
            t_end_s: self.t_first + nn / self.sample_rate_hz,
            amplitude_g: amp,
            phase_rad: (-b).atan2(a),
            thd,
            amplitude_sigma_g: resid * (2.0 / nn).sqrt(),
            peak_abs_g: self.peak,
        }
    }
}

/// Fundamental amplitude of one block at `freq_hz`, g: the lock-in's least-squares fit over the
/// whole block (which need not hold whole cycles). 0 for an empty block or a frequency ≤ 0;
/// NaN if a sample is not a number (so no band check passes on it).
pub fn block_amplitude_g(block: &AccelBlock, freq_hz: f64) -> f64 {
    let n = block.samples_g.len();
    let positive = |x: f64| x.is_finite() && x > 0.0;
    if n == 0 || !positive(freq_hz) || !positive(block.sample_rate_hz) {
        return 0.0;
    }
    let mut li = Demodulator::with_window_len(freq_hz, block.sample_rate_hz, n);
    match li.push(block) {
        Ok(windows) => windows.first().map_or(0.0, |w| w.amplitude_g),
        Err(_) => f64::NAN,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::TAU;

    fn block(t0: f64, fs: f64, n: usize, f: impl Fn(f64) -> f64) -> AccelBlock {
        AccelBlock {
            t0_s: t0,
            sample_rate_hz: fs,
            samples_g: (0..n).map(|i| f(t0 + i as f64 / fs)).collect(),
        }
    }

    /// A pure sinusoid plus offset is fitted exactly (to rounding) at a frequency whose cycle is
    /// not a whole number of samples (140 Hz at 9.7 kS/s), where plain correlation would be
    /// off by ~δ/2k ≈ 1e-3.
    #[test]
    fn fits_amplitude_phase_exactly_for_non_integer_cycles() {
        let (f, fs) = (140.0, 9_700.0);
        let mut li = Demodulator::new(f, fs, 0.05);
        let b = block(0.0123, fs, 3 * li.window_len(), |t| {
            0.2 + 0.93 * (TAU * f * t + 0.7).cos()
        });
        let out = li.push(&b).unwrap();
        assert_eq!(out.len(), 3);
        for d in out {
            assert!((d.amplitude_g - 0.93).abs() < 1e-9, "{}", d.amplitude_g);
            assert!((d.phase_rad - 0.7).abs() < 1e-9);
            assert!(d.thd < 1e-6);
            assert!(d.amplitude_sigma_g < 1e-6);
        }
    }

    /// THD of a known mix: 2nd harmonic 3 %, 3rd 4 % gives 5 %. Harmonic correlation leaks at
    /// most ~1/(πk·window) of the fundamental; with whole-cycle windows at 80 Hz, 10 kS/s the
    /// window is exact, so 1e-6.
    #[test]
    fn thd_of_known_harmonics() {
        let (f, fs) = (80.0, 10_000.0);
        let mut li = Demodulator::new(f, fs, 0.05);
        let b = block(0.0, fs, li.window_len(), |t| {
            let th = TAU * f * t;
            th.sin() + 0.03 * (2.0 * th).sin() + 0.04 * (3.0 * th + 1.0).cos()
        });
        let d = li.push(&b).unwrap()[0];
        assert!((d.thd - 0.05).abs() < 1e-6, "{}", d.thd);
    }

    /// With white noise σ per sample, the amplitude estimate's spread is σ√(2/N) and the
    /// demodulator's own estimate of it agrees (within 15 %: 200 windows give the sample
    /// standard deviation to ~5 %).
    #[test]
    fn noise_estimate_matches_spread() {
        use rand::{SeedableRng, rngs::StdRng};
        use rand_distr::{Distribution, StandardNormal};
        let (f, fs, sigma) = (80.0, 10_000.0, 0.01);
        let mut li = Demodulator::new(f, fs, 0.05);
        let mut rng = StdRng::seed_from_u64(7);
        let n = li.window_len();
        let mut amps = Vec::new();
        let mut est = Vec::new();
        for k in 0..200 {
            let t0 = (k * n) as f64 / fs;
            let b = AccelBlock {
                t0_s: t0,
                sample_rate_hz: fs,
                samples_g: (0..n)
                    .map(|i| {
                        let t = t0 + i as f64 / fs;
                        let z: f64 = StandardNormal.sample(&mut rng);
                        0.5 * (TAU * f * t).sin() + sigma * z
                    })
                    .collect(),
            };
            for d in li.push(&b).unwrap() {
                amps.push(d.amplitude_g);
                est.push(d.amplitude_sigma_g);
            }
        }
        let mean = amps.iter().sum::<f64>() / amps.len() as f64;
        let sd =
            (amps.iter().map(|a| (a - mean).powi(2)).sum::<f64>() / (amps.len() - 1) as f64).sqrt();
        let theory = sigma * (2.0 / n as f64).sqrt();
        let est_mean = est.iter().sum::<f64>() / est.len() as f64;
        assert!((sd / theory - 1.0).abs() < 0.15, "sd {sd} theory {theory}");
        assert!(
            (est_mean / theory - 1.0).abs() < 0.05,
            "est {est_mean} theory {theory}"
        );
    }

    #[test]
    fn gaps_stale_blocks_and_nan_are_faults() {
        let fs = 10_000.0;
        let mut li = Demodulator::new(80.0, fs, 0.05);
        li.push(&block(0.0, fs, 100, |_| 0.0)).unwrap();
        assert!(matches!(
            li.push(&block(0.02, fs, 100, |_| 0.0)),
            Err(StreamFault::Gap { .. })
        ));
        let mut li = Demodulator::new(80.0, fs, 0.05);
        li.push(&block(0.0, fs, 100, |_| 0.0)).unwrap();
        assert!(matches!(
            li.push(&block(0.0, fs, 100, |_| 0.0)),
            Err(StreamFault::Stale { .. })
        ));
        let mut li = Demodulator::new(80.0, fs, 0.05);
        assert!(matches!(
            li.push(&block(0.0, fs, 100, |t| if t > 0.005 {
                f64::NAN
            } else {
                0.0
            })),
            Err(StreamFault::NotANumber { .. })
        ));
        assert!(matches!(
            li.push(&block(0.01, 20_000.0, 100, |_| 0.0)),
            Err(StreamFault::SampleRate { .. })
        ));
    }

    /// One block of 2.3 cycles (not whole) of 0.93 g plus an offset: the block fit gives the
    /// amplitude to rounding, where plain I/Q correlation over the block is off by ~1/(cycles).
    #[test]
    fn a_single_block_of_partial_cycles_is_fitted_exactly() {
        let (f, fs) = (80.0, 10_000.0);
        let n = (2.3 * fs / f) as usize;
        let b = block(0.0371, fs, n, |t| 0.1 + 0.93 * (TAU * f * t + 0.4).sin());
        let a = block_amplitude_g(&b, f);
        assert!((a - 0.93).abs() < 1e-9, "{a}");
        assert_eq!(block_amplitude_g(&block(0.0, fs, 0, |_| 0.0), f), 0.0);
        assert!(block_amplitude_g(&block(0.0, fs, 10, |_| f64::NAN), f).is_nan());
    }

    #[test]
    fn windows_are_whole_cycles_of_at_least_the_minimum() {
        assert_eq!(window_len(80.0, 10_000.0, 0.05), 500);
        assert_eq!(window_len(140.0, 10_000.0, 0.05), 500);
        assert_eq!(window_len(40.0, 10_000.0, 0.05), 500);
        assert_eq!(window_len(55.0, 10_000.0, 0.05), 545); // 3 cycles = 545.45 samples
    }
}
