//! Adaptive Bayesian threshold searches for a_l and a_c, and the bisection baseline.
//!
//! Each trial at a Γ has a yes/no outcome (gas persisted after a kick; the layer melted by
//! itself). [`PsiSearch`] models P(yes | Γ) as a logistic psychometric function with threshold
//! θ, width w and a small symmetric lapse rate λ,
//! `P = λ + (1 − 2λ) / (1 + exp(−(Γ − θ)/w))`, keeps the posterior on a grid over (θ, w, λ),
//! and puts the next trial at the Γ that minimises the expected entropy of the θ posterior
//! (the Psi method of Kontsevich & Tyler with the threshold-marginal criterion of Prins'
//! Psi-marginal; [`EntropyOf::Joint`] gives the QUEST+ criterion over all parameters). It stops
//! when the equal-tailed 95 % credible interval of θ is ≤ `ci95_width_g`, or at the trial cap.
//!
//! A search can also run in rounds of k trials placed from one posterior, so that k rigs (or
//! cluster jobs) run them at once ([`ThresholdSearch::next_round_g`]; the Psi search puts them
//! at the posterior's j/(k + 1) quantiles; [`run_rounds_to_end`]).
//!
//! A search is a pure function of its configuration and its finished trials, in order:
//! [`PsiSearch::resume`] replays them and reproduces the state bit for bit, so a restarted
//! daemon redoes none. [`Bisection`] (majority of `repeats` trials at each midpoint) is the
//! baseline the Psi search is compared against in `docs/benchmarks.md`.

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

/// Which entropy the Psi search minimises.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum EntropyOf {
    /// Entropy of the threshold's marginal posterior (Psi-marginal): width and lapse are
    /// nuisance parameters, learned only as far as they matter for θ.
    #[default]
    Threshold,
    /// Entropy of the joint posterior over (θ, w, λ) (QUEST+, original Psi).
    Joint,
}

/// Settings of a [`PsiSearch`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PsiConfig {
    /// Prior range of θ (uniform), g. Trials are placed inside it too.
    pub range_g: [f64; 2],
    /// Resolution of the θ grid, g.
    #[serde(default = "PsiConfig::default_grid_step")]
    pub grid_step_g: f64,
    /// Candidate Γ every `stimulus_stride` grid points.
    #[serde(default = "PsiConfig::default_stride")]
    pub stimulus_stride: usize,
    /// Range of the logistic width w (log-spaced grid), g.
    #[serde(default = "PsiConfig::default_width_range")]
    pub width_range_g: [f64; 2],
    #[serde(default = "PsiConfig::default_n_widths")]
    pub n_widths: usize,
    /// Lapse rates considered (uniform prior).
    #[serde(default = "PsiConfig::default_lapses")]
    pub lapses: Vec<f64>,
    /// Stop when the 95 % interval of θ is at most this wide, g.
    #[serde(default = "PsiConfig::default_ci95_width")]
    pub ci95_width_g: f64,
    #[serde(default = "PsiConfig::default_min_trials")]
    pub min_trials: usize,
    #[serde(default = "PsiConfig::default_max_trials")]
    pub max_trials: usize,
    #[serde(default)]
    pub entropy_of: EntropyOf,
}

impl PsiConfig {
    fn default_grid_step() -> f64 {
        0.001
    }
    fn default_stride() -> usize {
        2
    }
    fn default_width_range() -> [f64; 2] {
        [0.0005, 0.03]
    }
    fn default_n_widths() -> usize {
        8
    }
    fn default_lapses() -> Vec<f64> {
        vec![0.01, 0.05]
    }
    fn default_ci95_width() -> f64 {
        0.01
    }
    fn default_min_trials() -> usize {
        4
    }
    fn default_max_trials() -> usize {
        40
    }

    /// Defaults over `range_g`.
    pub fn over(range_g: [f64; 2]) -> Self {
        Self {
            range_g,
            grid_step_g: Self::default_grid_step(),
            stimulus_stride: Self::default_stride(),
            width_range_g: Self::default_width_range(),
            n_widths: Self::default_n_widths(),
            lapses: Self::default_lapses(),
            ci95_width_g: Self::default_ci95_width(),
            min_trials: Self::default_min_trials(),
            max_trials: Self::default_max_trials(),
            entropy_of: EntropyOf::default(),
        }
    }

    fn validate(&self) -> Result<(), SearchError> {
        let [lo, hi] = self.range_g;
        if !(lo.is_finite() && hi.is_finite() && hi > lo) {
            return Err(SearchError::BadRange(lo, hi));
        }
        let bad = |m: &str| Err(SearchError::BadSetting(m.to_string()));
        if !(self.grid_step_g > 0.0 && (hi - lo) / self.grid_step_g <= 20_000.0) {
            return bad("grid_step_g must be positive and give at most 20000 grid points");
        }
        if self.stimulus_stride == 0 {
            return bad("stimulus_stride must be ≥ 1");
        }
        let [w0, w1] = self.width_range_g;
        if !(w0 > 0.0 && w1 >= w0 && w1.is_finite()) || self.n_widths == 0 {
            return bad("width_range_g must be positive and increasing, n_widths ≥ 1");
        }
        if self.lapses.is_empty() || self.lapses.iter().any(|l| !(0.0..0.5).contains(l)) {
            return bad("lapses must be a non-empty list of rates in [0, 0.5)");
        }
        if self.ci95_width_g.is_nan() || self.ci95_width_g <= 0.0 || self.max_trials == 0 {
            return bad("ci95_width_g must be positive and max_trials ≥ 1");
        }
        Ok(())
    }
}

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

fn logistic(z: f64) -> f64 {
    1.0 / (1.0 + (-z).exp())
}

/// The psychometric model the searches assume: P(positive | Γ) = λ + (1 − 2λ)·logistic((Γ − θ)/w),
/// for threshold θ, width w > 0 and lapse λ (all in g but λ).
pub fn p_positive(accel_g: f64, threshold_g: f64, width_g: f64, lapse: f64) -> f64 {
    lapse + (1.0 - 2.0 * lapse) * logistic((accel_g - threshold_g) / width_g)
}

/// Σ m ln m over positive entries (the 0 ln 0 = 0 convention).
fn sum_m_ln_m(m: impl Iterator<Item = f64>) -> f64 {
    m.filter(|&x| x > 0.0).map(|x| x * x.ln()).sum()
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

    /// The grid stimulus minimising the expected posterior entropy.
    fn best_stimulus(&self) -> f64 {
        let n = self.n_theta();
        let nl = self.config.lapses.len();
        let stride = self.config.stimulus_stride;
        let mut best = (f64::INFINITY, self.thetas[0]);
        let mut m_pos = vec![0.0; n];
        let mut m_all = vec![0.0; n];
        for j in (0..n).step_by(stride) {
            m_pos.iter_mut().for_each(|x| *x = 0.0);
            m_all.iter_mut().for_each(|x| *x = 0.0);
            let mut joint_pos = 0.0; // Σ q ln q over (cell, yes)
            let mut joint_neg = 0.0;
            for (w, table) in self.logistic.iter().enumerate() {
                // Γ − θ_i = (j − i) steps → table index j − i + n − 1.
                let f = &table[j..j + n];
                for (l, &lapse) in self.config.lapses.iter().enumerate() {
                    let block = &self.posterior[(w * nl + l) * n..(w * nl + l + 1) * n];
                    for i in 0..n {
                        let p = block[i];
                        // f is reversed in i: index (n − 1 − i) of the slice.
                        let like = lapse + (1.0 - 2.0 * lapse) * f[n - 1 - i];
                        let q = p * like;
                        m_pos[i] += q;
                        m_all[i] += p;
                        if self.config.entropy_of == EntropyOf::Joint {
                            if q > 0.0 {
                                joint_pos += q * q.ln();
                            }
                            let r = p - q;
                            if r > 0.0 {
                                joint_neg += r * r.ln();
                            }
                        }
                    }
                }
            }
            let p_pos: f64 = m_pos.iter().sum();
            let p_neg = 1.0 - p_pos;
            // Expected entropy Σ_o p_o H_o with H_o = ln p_o − (1/p_o) Σ m ln m.
            let (s_pos, s_neg) = match self.config.entropy_of {
                EntropyOf::Threshold => (
                    sum_m_ln_m(m_pos.iter().copied()),
                    sum_m_ln_m(m_all.iter().zip(&m_pos).map(|(a, b)| a - b)),
                ),
                EntropyOf::Joint => (joint_pos, joint_neg),
            };
            let mut eh = 0.0;
            if p_pos > 0.0 {
                eh += p_pos * p_pos.ln() - s_pos;
            }
            if p_neg > 0.0 {
                eh += p_neg * p_neg.ln() - s_neg;
            }
            if eh < best.0 {
                best = (eh, self.thetas[j]);
            }
        }
        best.1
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

    /// k = 1: the entropy-minimising stimulus (the sequential search). k > 1: the stimuli
    /// nearest the j/(k + 1) quantiles of the θ posterior, j = 1…k. On a sharp threshold the k
    /// outcomes of a round cut the θ range into k + 1 cells; equal-mass cells make the round's
    /// answer as informative as k outcomes can be (the k-ary analogue of bisection, which is
    /// also where the entropy criterion puts a single trial on a step). The round never runs
    /// past the trial cap.
    fn next_round_g(&self, k: usize) -> Vec<f64> {
        if self.done() {
            return Vec::new();
        }
        let k = k.clamp(1, self.config.max_trials - self.trials.len());
        if k == 1 {
            return vec![self.best_stimulus()];
        }
        let m = self.threshold_marginal();
        let stride = self.config.stimulus_stride;
        let step = self.config.grid_step_g * stride as f64;
        let lo = self.config.range_g[0];
        let last = (self.n_theta() - 1) / stride * stride;
        (1..=k)
            .map(|j| {
                let q = self.quantile(&m, j as f64 / (k + 1) as f64);
                let i = (((q - lo) / step).round() as usize * stride).min(last);
                self.thetas[i]
            })
            .collect()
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

/// Runs `search` to its end in rounds of `k` trials (`trial`: Γ → outcome); returns the
/// estimate and the number of rounds.
pub fn run_rounds_to_end<S: ThresholdSearch>(
    search: &mut S,
    k: usize,
    mut trial: impl FnMut(f64) -> bool,
) -> (ThresholdEstimate, usize) {
    let mut rounds = 0;
    loop {
        let round = search.next_round_g(k);
        if round.is_empty() {
            return (search.estimate(), rounds);
        }
        rounds += 1;
        // The trials of a round run at once: all outcomes come in before any is recorded.
        let outcomes: Vec<bool> = round.iter().map(|&a| trial(a)).collect();
        for (&accel_g, positive) in round.iter().zip(outcomes) {
            search.record(Trial { accel_g, positive });
        }
    }
}

/// Runs `search` to its end against `trial` (Γ → outcome); returns the estimate.
pub fn run_to_end<S: ThresholdSearch>(
    search: &mut S,
    mut trial: impl FnMut(f64) -> bool,
) -> ThresholdEstimate {
    while let Some(a) = search.next_accel_g() {
        let positive = trial(a);
        search.record(Trial {
            accel_g: a,
            positive,
        });
    }
    search.estimate()
}

pub mod oracle {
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
                return super::p_positive(accel_g, self.threshold_g, self.width_g, self.lapse);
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
}

#[cfg(test)]
mod tests {
    use super::oracle::Oracle;
    use super::*;
    use proptest::prelude::*;

    fn small_config() -> PsiConfig {
        PsiConfig::over([0.80, 1.00])
    }

    #[test]
    fn psi_finds_a_known_threshold_with_calibrated_intervals() {
        // θ = 0.913 g (off-grid), w = 2 mg, lapse 1 %: 20 seeded runs.
        let theta = 0.9134;
        let mut covered = 0;
        let mut converged = 0;
        let mut total_trials = 0;
        for seed in 0..20 {
            let mut o = Oracle::new(theta, 0.002, 0.01, seed);
            let mut s = PsiSearch::new(small_config()).unwrap();
            let e = run_to_end(&mut s, |a| o.trial(a));
            eprintln!(
                "seed {seed}: {} trials, {:.4} [{:.4}, {:.4}]",
                e.trials, e.estimate, e.ci95[0], e.ci95[1]
            );
            if e.converged {
                converged += 1;
                assert!(e.ci95[1] - e.ci95[0] <= 0.01 + 1e-12);
            } else {
                // Only the trial cap stops an unconverged search.
                assert_eq!(e.trials, 40);
            }
            assert!((e.estimate - theta).abs() < 0.01, "seed {seed}: {e:?}");
            if e.ci95[0] <= theta && theta <= e.ci95[1] {
                covered += 1;
            }
            total_trials += e.trials;
        }
        // A calibrated 95 % interval covers the truth in 19 of 20 runs on average;
        // P(≤ 16 of 20) = 1.6 % for a calibrated one, so 17 is the bar.
        assert!(covered >= 17, "covered {covered}/20");
        // A run of unlucky lapses can hold a run at the cap; most runs converge.
        assert!(converged >= 18, "converged {converged}/20");
        // Bisection from 0.2 g to 0.01 g needs 5 decisions; with noise the Psi search needs
        // more than 5 but far fewer than the 40-trial cap.
        let mean = total_trials as f64 / 20.0;
        assert!((5.0..25.0).contains(&mean), "mean trials {mean}");
    }

    #[test]
    fn psi_marks_a_threshold_outside_its_range() {
        let mut o = Oracle::new(1.05, 0.002, 0.0, 1);
        let mut s = PsiSearch::new(small_config()).unwrap();
        let e = run_to_end(&mut s, |a| o.trial(a));
        assert!(e.at_range_edge, "{e:?}");
        assert!(e.ci95[1] > 0.99);
    }

    #[test]
    fn joint_entropy_variant_also_converges() {
        let mut o = Oracle::new(0.87, 0.002, 0.01, 9);
        let cfg = PsiConfig {
            entropy_of: EntropyOf::Joint,
            ..small_config()
        };
        let mut s = PsiSearch::new(cfg).unwrap();
        let e = run_to_end(&mut s, |a| o.trial(a));
        assert!(e.converged && (e.estimate - 0.87).abs() < 0.01, "{e:?}");
    }

    /// The trials as the journal keeps them: one JSON line each, read back.
    fn through_json(trials: &[Trial]) -> Vec<Trial> {
        let text: String = trials
            .iter()
            .map(|t| serde_json::to_string(t).unwrap() + "\n")
            .collect();
        text.lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    }

    /// Bits of a search's state that a resumed search must reproduce.
    fn posterior_bits(s: &PsiSearch) -> Vec<u64> {
        s.posterior().iter().map(|p| p.to_bits()).collect()
    }

    #[test]
    fn search_resumed_from_journaled_trials_continues_bit_for_bit() {
        // A search runs 7 trials; a restarted daemon has only their JSON lines. Resumed from
        // those, it must place the remaining trials where the uninterrupted search does and end
        // with the same estimate, bit for bit.
        let mut o = Oracle::new(0.9, 0.003, 0.02, 4);
        let mut running = PsiSearch::new(small_config()).unwrap();
        for _ in 0..7 {
            let a = running.next_accel_g().unwrap();
            running.record(Trial {
                accel_g: a,
                positive: o.trial(a),
            });
        }
        let journaled = through_json(running.trials());
        let mut resumed = PsiSearch::resume(small_config(), &journaled).unwrap();
        assert_eq!(posterior_bits(&resumed), posterior_bits(&running));
        // Both go on against the same oracle draws.
        let mut o2 = Oracle::new(0.9, 0.003, 0.02, 5);
        let mut o3 = Oracle::new(0.9, 0.003, 0.02, 5);
        let e_running = run_to_end(&mut running, |a| o2.trial(a));
        let e_resumed = run_to_end(&mut resumed, |a| o3.trial(a));
        assert_eq!(e_resumed, e_running);
        assert!(e_running.trials > 7, "{e_running:?}");
        // The comparison has power: one outcome flipped in the journal moves the posterior.
        let mut flipped = journaled.clone();
        flipped[3].positive = !flipped[3].positive;
        let wrong = PsiSearch::resume(small_config(), &flipped).unwrap();
        assert_ne!(
            posterior_bits(&wrong),
            posterior_bits(&PsiSearch::resume(small_config(), &journaled).unwrap())
        );
    }

    #[test]
    fn a_round_of_one_is_the_sequential_search() {
        let mut o = Oracle::new(0.9, 0.003, 0.02, 2);
        let mut s = PsiSearch::new(small_config()).unwrap();
        for _ in 0..6 {
            let round = s.next_round_g(1);
            assert_eq!(round, vec![s.next_accel_g().unwrap()]);
            s.record(Trial {
                accel_g: round[0],
                positive: o.trial(round[0]),
            });
        }
    }

    #[test]
    fn a_round_spreads_over_the_posterior_and_respects_the_cap() {
        let s = PsiSearch::new(small_config()).unwrap();
        // Uniform prior over [0.80, 1.00]: the 1/4, 2/4, 3/4 quantiles, on the 2 mg stimulus grid.
        let r = s.next_round_g(3);
        assert_eq!(r.len(), 3);
        for (a, want) in r.iter().zip([0.85, 0.90, 0.95]) {
            assert!((a - want).abs() <= 0.001 + 1e-12, "{r:?}");
        }
        let cfg = PsiConfig {
            max_trials: 10,
            ..small_config()
        };
        let mut s = PsiSearch::new(cfg).unwrap();
        let mut o = Oracle::new(0.9, 0.003, 0.02, 3);
        let (e, rounds) = run_rounds_to_end(&mut s, 8, |a| o.trial(a));
        // 8 + 2 trials: the second round is cut to the two the cap leaves.
        assert_eq!((e.trials, rounds), (10, 2));
    }

    #[test]
    fn batched_psi_finds_a_known_threshold_in_few_rounds() {
        // θ = 0.9134 g, w = 2 mg, lapse 1 %: rounds of 8 against the sequential search.
        let theta = 0.9134;
        let (mut seq_trials, mut rounds8, mut covered) = (0, 0, 0);
        for seed in 0..10 {
            let cfg = PsiConfig {
                max_trials: 200,
                ..small_config()
            };
            let mut o = Oracle::new(theta, 0.002, 0.01, seed);
            let mut s = PsiSearch::new(cfg.clone()).unwrap();
            let (e, r) = run_rounds_to_end(&mut s, 8, |a| o.trial(a));
            assert!(e.converged, "seed {seed}: {e:?}");
            assert!((e.estimate - theta).abs() < 0.01, "seed {seed}: {e:?}");
            if e.ci95[0] <= theta && theta <= e.ci95[1] {
                covered += 1;
            }
            rounds8 += r;
            let mut o = Oracle::new(theta, 0.002, 0.01, seed);
            let mut s = PsiSearch::new(cfg).unwrap();
            seq_trials += run_to_end(&mut s, |a| o.trial(a)).trials;
        }
        // P(≤ 7 of 10 covered) = 1.2 % for a calibrated 95 % interval.
        assert!(covered >= 8, "covered {covered}/10");
        // Rounds of 8 need far fewer rounds than the sequential search needs trials.
        assert!(
            2 * rounds8 < seq_trials,
            "{rounds8} rounds vs {seq_trials} trials"
        );
    }

    #[test]
    fn bisection_on_a_sharp_threshold_takes_log2_steps() {
        let cfg = BisectionConfig {
            range_g: [0.8, 1.0],
            repeats: 3,
            width_g: 0.01,
        };
        let mut b = Bisection::new(cfg.clone()).unwrap();
        let mut o = Oracle::new(0.9234, 0.0, 0.0, 0);
        let e = run_to_end(&mut b, |a| o.trial(a));
        // 0.2 → 0.00625 g in 5 halvings; a noiseless majority of 3 is decided after 2 trials.
        assert_eq!(e.trials, 10);
        assert!(e.ci95[0] <= 0.9234 && 0.9234 <= e.ci95[1]);
        let r = Bisection::resume(cfg, &e.trial_log).unwrap();
        assert_eq!(r.estimate(), e);
    }

    #[test]
    fn bad_settings_are_refused() {
        assert!(PsiSearch::new(PsiConfig::over([1.0, 0.9])).is_err());
        let cfg = PsiConfig {
            lapses: vec![0.7],
            ..small_config()
        };
        assert!(PsiSearch::new(cfg).is_err());
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn resume_from_json_lines_reproduces_any_trial_list(
            trials in proptest::collection::vec((0.7f64..1.1, any::<bool>()), 0..12)
        ) {
            // Any Γ (not only grid points: a ramp's crossing, a hand-edited journal) must come
            // back from its JSON line as the same f64, or the resumed posterior drifts.
            let cfg = PsiConfig { grid_step_g: 0.004, ..PsiConfig::over([0.8, 1.0]) };
            let trials: Vec<Trial> =
                trials.into_iter().map(|(a, p)| Trial { accel_g: a, positive: p }).collect();
            let mut s = PsiSearch::new(cfg.clone()).unwrap();
            for t in &trials { s.record(*t); }
            let journaled = through_json(&trials);
            for (j, t) in journaled.iter().zip(&trials) {
                prop_assert_eq!(j.accel_g.to_bits(), t.accel_g.to_bits());
            }
            let r = PsiSearch::resume(cfg, &journaled).unwrap();
            prop_assert_eq!(posterior_bits(&r), posterior_bits(&s));
            prop_assert_eq!(r.next_accel_g(), s.next_accel_g());
            let sum: f64 = r.posterior().iter().sum();
            prop_assert!((sum - 1.0).abs() < 1e-9);
        }
    }
}
