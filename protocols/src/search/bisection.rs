//! The bisection baseline: majority of `repeats` trials at each midpoint, the bracket as its
//! interval (its coverage is measured in `docs/benchmarks.md`).

use serde::{Deserialize, Serialize};

use super::interface::{SearchError, ThresholdEstimate, ThresholdSearch, Trial};

/// Settings of the [`Bisection`] baseline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BisectionConfig {
    /// Initial bracket: negative at the bottom, positive at the top (assumed), g.
    pub range_g: [f64; 2],
    /// Trials at each midpoint; the majority decides (stops as soon as it is decided).
    pub repeats: usize,
    /// Stop when the bracket is at most this wide, g.
    pub width_g: f64,
}

/// Plain bisection with repeats: at each midpoint, a majority of `repeats` trials moves the
/// bracket. Its "95 % interval" is the final bracket; its actual coverage is measured.
#[derive(Debug, Clone, PartialEq)]
pub struct Bisection {
    config: BisectionConfig,
    lo: f64,
    hi: f64,
    yes: usize,
    no: usize,
    trials: Vec<Trial>,
}

impl Bisection {
    pub fn new(config: BisectionConfig) -> Result<Self, SearchError> {
        let [lo, hi] = config.range_g;
        if !(lo.is_finite() && hi.is_finite() && hi > lo) {
            return Err(SearchError::BadRange(lo, hi));
        }
        if config.repeats == 0 || config.width_g.is_nan() || config.width_g <= 0.0 {
            return Err(SearchError::BadSetting(
                "repeats must be ≥ 1 and width_g positive".into(),
            ));
        }
        Ok(Self {
            lo,
            hi,
            yes: 0,
            no: 0,
            trials: Vec::new(),
            config,
        })
    }

    /// Replays finished trials (same state as having run them).
    pub fn resume(config: BisectionConfig, trials: &[Trial]) -> Result<Self, SearchError> {
        let mut s = Self::new(config)?;
        for t in trials {
            s.record(*t);
        }
        Ok(s)
    }

    fn mid(&self) -> f64 {
        0.5 * (self.lo + self.hi)
    }
}

impl ThresholdSearch for Bisection {
    fn next_accel_g(&self) -> Option<f64> {
        (self.hi - self.lo > self.config.width_g).then(|| self.mid())
    }

    fn record(&mut self, trial: Trial) {
        self.trials.push(trial);
        if trial.positive {
            self.yes += 1;
        } else {
            self.no += 1;
        }
        let majority = self.config.repeats / 2 + 1;
        if self.yes >= majority || self.no >= majority {
            let mid = self.mid();
            if self.yes > self.no {
                self.hi = mid;
            } else {
                self.lo = mid;
            }
            self.yes = 0;
            self.no = 0;
        }
    }

    fn estimate(&self) -> ThresholdEstimate {
        let [lo0, hi0] = self.config.range_g;
        ThresholdEstimate {
            estimate: self.mid(),
            ci95: [self.lo, self.hi],
            trials: self.trials.len(),
            converged: self.hi - self.lo <= self.config.width_g,
            at_range_edge: self.lo <= lo0 || self.hi >= hi0,
            trial_log: self.trials.clone(),
        }
    }

    fn trials(&self) -> &[Trial] {
        &self.trials
    }
}
