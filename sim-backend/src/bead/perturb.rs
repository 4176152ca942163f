//! The random perturbations: Poisson times of rate f_p and kick factors r, from their own
//! random stream so that every method with the same seed sees the same perturbations.

use rand::SeedableRng;
use rand_distr::{Distribution, Exp, StandardNormal};
use rand_pcg::Pcg64Mcg;

/// The distribution of r in v' = α_bead r v.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PerturbDist {
    /// Gaussian, unit variance.
    Gauss,
    /// ±1 with equal probability.
    PlusMinus,
}

/// The perturbation stream: the next perturbation's time and, on demand, its kick factor.
#[derive(Debug, Clone)]
pub struct Perturbations {
    // A named, version-stable generator (PCG-64 MCG): same seed, same stream, forever.
    rng: Pcg64Mcg,
    gap: Option<Exp<f64>>,
    dist: PerturbDist,
    next_time_s: f64,
}

/// Stream separation: the perturbation stream's seed is derived from the run's seed with this
/// constant so that other random uses of the seed never share it.
const STREAM_KEY: u64 = 0x7065_7274_7572_6221; // "perturb!"

impl Perturbations {
    /// Perturbations at rate `rate_hz` (0 = never) starting after `t0_s`.
    pub fn new(seed: u64, rate_hz: f64, dist: PerturbDist, t0_s: f64) -> Self {
        let mut rng = Pcg64Mcg::seed_from_u64(seed ^ STREAM_KEY);
        let gap = (rate_hz > 0.0 && rate_hz.is_finite())
            .then(|| Exp::new(rate_hz).ok())
            .flatten();
        let next_time_s = match &gap {
            Some(e) => t0_s + e.sample(&mut rng),
            None => f64::INFINITY,
        };
        Self {
            rng,
            gap,
            dist,
            next_time_s,
        }
    }
    /// Time of the next perturbation (∞ if none).
    #[inline]
    pub fn next_time_s(&self) -> f64 {
        self.next_time_s
    }
    /// Takes the pending perturbation: returns its r and schedules the next one.
    pub fn take(&mut self) -> f64 {
        let r = match self.dist {
            PerturbDist::Gauss => StandardNormal.sample(&mut self.rng),
            PerturbDist::PlusMinus => {
                if rand::Rng::next_u32(&mut self.rng) & 1 == 0 {
                    1.0
                } else {
                    -1.0
                }
            }
        };
        if let Some(e) = &self.gap {
            self.next_time_s += e.sample(&mut self.rng);
        }
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_stream_and_poisson_rate() {
        let mut a = Perturbations::new(7, 1000.0, PerturbDist::Gauss, 0.0);
        let mut b = Perturbations::new(7, 1000.0, PerturbDist::Gauss, 0.0);
        let mut n = 0u32;
        let (mut sum, mut sum2) = (0.0, 0.0);
        while a.next_time_s() < 100.0 {
            assert_eq!(a.next_time_s().to_bits(), b.next_time_s().to_bits());
            let (ra, rb) = (a.take(), b.take());
            assert_eq!(ra.to_bits(), rb.to_bits());
            sum += ra;
            sum2 += ra * ra;
            n += 1;
        }
        // Poisson count with mean 1e5: σ ≈ 316, so ±2000 is > 6σ.
        assert!((n as f64 - 1e5).abs() < 2000.0, "{n}");
        // Unit variance: the sample variance's σ is ≈ √(2/n) ≈ 0.0045; allow 0.03.
        let var = sum2 / n as f64 - (sum / n as f64).powi(2);
        assert!((var - 1.0).abs() < 0.03, "{var}");
    }

    #[test]
    fn plus_minus_is_plus_or_minus_one_and_zero_rate_never_fires() {
        let mut p = Perturbations::new(3, 50.0, PerturbDist::PlusMinus, 0.0);
        let mut plus = 0;
        for _ in 0..1000 {
            let r = p.take();
            assert!(r == 1.0 || r == -1.0);
            plus += (r > 0.0) as i32;
        }
        // Binomial(1000, ½): σ ≈ 16; ±100 is > 6σ.
        assert!((plus - 500).abs() < 100, "{plus}");
        assert_eq!(
            Perturbations::new(3, 0.0, PerturbDist::Gauss, 0.0).next_time_s(),
            f64::INFINITY
        );
    }
}
