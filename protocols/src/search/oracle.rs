//! A synthetic psychometric observer with a known threshold: the legitimate test bed for a
//! threshold search (and the trials-vs-accuracy bench).

use rand::{RngExt, SeedableRng, rngs::StdRng};

/// Yes with probability `λ + (1 − 2λ) logistic((Γ − θ)/w)`, seeded.
pub struct Oracle {
    pub threshold_g: f64,
    pub width_g: f64,
    pub lapse: f64,
    rng: StdRng,
}

impl Oracle {
    pub fn new(threshold_g: f64, width_g: f64, lapse: f64, seed: u64) -> Self {
        Self {
            threshold_g,
            width_g,
            lapse,
            rng: StdRng::seed_from_u64(seed),
        }
    }

    pub fn p_yes(&self, accel_g: f64) -> f64 {
        if self.width_g > 0.0 {
            return super::psychometric::p_positive(
                accel_g,
                self.threshold_g,
                self.width_g,
                self.lapse,
            );
        }
        let f = if accel_g >= self.threshold_g {
            1.0
        } else {
            0.0
        };
        self.lapse + (1.0 - 2.0 * self.lapse) * f
    }

    pub fn trial(&mut self, accel_g: f64) -> bool {
        let p = self.p_yes(accel_g);
        self.rng.random::<f64>() < p
    }
}
