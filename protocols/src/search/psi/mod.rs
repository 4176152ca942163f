//! The Psi search: the posterior on a grid over (θ, w, λ), updated by each trial
//! ([`ThresholdSearch::record`]; [`PsiSearch::resume`] replays a journal), the stopping rule (the
//! 95 % interval of θ at most `ci95_width_g` wide, or the trial cap) and the estimate. Where the
//! next trials go is `placement.rs`; the settings are [`config`].

pub mod config;
mod placement;

use config::PsiConfig;

use super::interface::{SearchError, ThresholdEstimate, ThresholdSearch, Trial};
use super::psychometric::{logistic, p_positive};

/// The Psi search (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct PsiSearch {
    config: PsiConfig,
    thetas: Vec<f64>,
    widths: Vec<f64>,
    /// Posterior, normalised, indexed `(w * n_lapses + l) * n_theta + i`.
    posterior: Vec<f64>,
    /// Logistic table `F[w][k + n_theta − 1]` for Γ − θ = k grid steps.
    logistic: Vec<Vec<f64>>,
    trials: Vec<Trial>,
}

impl PsiSearch {
    /// A fresh search with a uniform prior.
    pub fn new(config: PsiConfig) -> Result<Self, SearchError> {
        config.validate()?;
        let [lo, hi] = config.range_g;
        let n = ((hi - lo) / config.grid_step_g).round() as usize + 1;
        let thetas: Vec<f64> = (0..n).map(|i| lo + i as f64 * config.grid_step_g).collect();
        let [w0, w1] = config.width_range_g;
        let nw = config.n_widths;
        let widths: Vec<f64> = (0..nw)
            .map(|s| {
                if nw == 1 {
                    w0
                } else {
                    w0 * (w1 / w0).powf(s as f64 / (nw - 1) as f64)
                }
            })
            .collect();
        let logistic_table = widths
            .iter()
            .map(|w| {
                (0..2 * n - 1)
                    .map(|k| logistic((k as f64 - (n as f64 - 1.0)) * config.grid_step_g / w))
                    .collect()
            })
            .collect();
        let cells = n * nw * config.lapses.len();
        Ok(Self {
            thetas,
            widths,
            posterior: vec![1.0 / cells as f64; cells],
            logistic: logistic_table,
            trials: Vec::new(),
            config,
        })
    }

    /// A search that has already seen `trials` (in order): the same state, bit for bit, as
    /// a search that ran them.
    pub fn resume(config: PsiConfig, trials: &[Trial]) -> Result<Self, SearchError> {
        let mut s = Self::new(config)?;
        for t in trials {
            s.record(*t);
        }
        Ok(s)
    }

    pub fn config(&self) -> &PsiConfig {
        &self.config
    }

    /// The normalised posterior over the grid (for tests and diagnostics).
    pub fn posterior(&self) -> &[f64] {
        &self.posterior
    }

    fn n_theta(&self) -> usize {
        self.thetas.len()
    }

    /// Marginal posterior of θ on the grid.
    pub fn threshold_marginal(&self) -> Vec<f64> {
        let n = self.n_theta();
        let mut m = vec![0.0; n];
        for block in self.posterior.chunks_exact(n) {
            for (mi, p) in m.iter_mut().zip(block) {
                *mi += p;
            }
        }
        m
    }

    /// Quantile `q` of the θ marginal, each grid mass spread evenly over its cell.
    fn quantile(&self, marginal: &[f64], q: f64) -> f64 {
        let step = self.config.grid_step_g;
        let [lo, hi] = self.config.range_g;
        let mut acc = 0.0;
        for (i, &m) in marginal.iter().enumerate() {
            if acc + m >= q && m > 0.0 {
                let frac = (q - acc) / m;
                let x = self.thetas[i] - 0.5 * step + frac * step;
                return x.clamp(lo, hi);
            }
            acc += m;
        }
        hi
    }

    fn ci95(&self) -> [f64; 2] {
        let m = self.threshold_marginal();
        [self.quantile(&m, 0.025), self.quantile(&m, 0.975)]
    }

    fn done(&self) -> bool {
        let n = self.trials.len();
        if n >= self.config.max_trials {
            return true;
        }
        let [a, b] = self.ci95();
        n >= self.config.min_trials && b - a <= self.config.ci95_width_g
    }
}

impl ThresholdSearch for PsiSearch {
    fn next_accel_g(&self) -> Option<f64> {
        if self.done() {
            None
        } else {
            Some(self.best_stimulus())
        }
    }

    /// k = 1: the entropy-minimising stimulus; k > 1: the stimuli nearest the j/(k + 1)
    /// quantiles of the θ posterior (`placement.rs`). Never past the trial cap.
    fn next_round_g(&self, k: usize) -> Vec<f64> {
        self.round_stimuli(k)
    }

    fn record(&mut self, trial: Trial) {
        let n = self.n_theta();
        let nl = self.config.lapses.len();
        let mut total = 0.0;
        for (w, &width) in self.widths.iter().enumerate() {
            for (l, &lapse) in self.config.lapses.iter().enumerate() {
                let block = &mut self.posterior[(w * nl + l) * n..(w * nl + l + 1) * n];
                for (p, &theta) in block.iter_mut().zip(&self.thetas) {
                    let yes = p_positive(trial.accel_g, theta, width, lapse);
                    *p *= if trial.positive { yes } else { 1.0 - yes };
                    total += *p;
                }
            }
        }
        if total > 0.0 && total.is_finite() {
            self.posterior.iter_mut().for_each(|p| *p /= total);
        }
        self.trials.push(trial);
    }

    fn estimate(&self) -> ThresholdEstimate {
        let m = self.threshold_marginal();
        let ci95 = [self.quantile(&m, 0.025), self.quantile(&m, 0.975)];
        let [lo, hi] = self.config.range_g;
        let edge = self.config.grid_step_g;
        ThresholdEstimate {
            estimate: self.quantile(&m, 0.5),
            ci95,
            trials: self.trials.len(),
            converged: ci95[1] - ci95[0] <= self.config.ci95_width_g,
            at_range_edge: ci95[0] <= lo + edge || ci95[1] >= hi - edge,
            trial_log: self.trials.clone(),
        }
    }

    fn trials(&self) -> &[Trial] {
        &self.trials
    }
}
