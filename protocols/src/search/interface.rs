//! What every threshold search offers a runner ([`ThresholdSearch`]), what it takes ([`Trial`])
//! and gives back ([`ThresholdEstimate`]), and the settings it refuses ([`SearchError`]).

use serde::{Deserialize, Serialize};

/// One finished trial.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Trial {
    pub accel_g: f64,
    /// Outcome: gas (a_l trial) or spontaneous melt (a_c trial).
    pub positive: bool,
}

/// A threshold with its 95 % credible (or bisection) interval and every trial.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ThresholdEstimate {
    /// Posterior median of θ (Psi) or the final midpoint (bisection), g.
    pub estimate: f64,
    /// 95 % interval, g.
    pub ci95: [f64; 2],
    /// Number of trials used.
    pub trials: usize,
    /// The interval reached the requested width (otherwise the trial cap stopped it).
    pub converged: bool,
    /// The interval touches the edge of the prior range: the threshold may lie outside it.
    pub at_range_edge: bool,
    /// Every trial, in order.
    pub trial_log: Vec<Trial>,
}

/// What every threshold search offers a runner.
pub trait ThresholdSearch {
    /// Γ for the next trial, or `None` once the search has stopped.
    fn next_accel_g(&self) -> Option<f64>;
    /// Γ of the next round's trials, at most `k` (≥ 1), all placed from the current state so
    /// that they can run at once; empty once the search has stopped. A round's trials are
    /// recorded in the order given. The default is the sequential search: one trial a round.
    fn next_round_g(&self, k: usize) -> Vec<f64> {
        let _ = k;
        self.next_accel_g().into_iter().collect()
    }
    /// Adds a finished trial.
    fn record(&mut self, trial: Trial);
    /// The current estimate.
    fn estimate(&self) -> ThresholdEstimate;
    /// The trials so far.
    fn trials(&self) -> &[Trial];
}

impl<T: ThresholdSearch + ?Sized> ThresholdSearch for Box<T> {
    fn next_accel_g(&self) -> Option<f64> {
        (**self).next_accel_g()
    }
    fn next_round_g(&self, k: usize) -> Vec<f64> {
        (**self).next_round_g(k)
    }
    fn record(&mut self, trial: Trial) {
        (**self).record(trial)
    }
    fn estimate(&self) -> ThresholdEstimate {
        (**self).estimate()
    }
    fn trials(&self) -> &[Trial] {
        (**self).trials()
    }
}

/// Invalid search settings.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SearchError {
    #[error("search range [{0}, {1}] g is empty or not finite")]
    BadRange(f64, f64),
    #[error("{0}")]
    BadSetting(String),
}
