//! Settings of the Psi search: the grid over (θ, w, λ), the candidate stimuli, the stopping
//! rule (interval width, trial bounds) and which entropy the placement minimises.

use serde::{Deserialize, Serialize};

use crate::search::interface::SearchError;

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

/// Settings of a [`PsiSearch`](super::PsiSearch).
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

    pub(super) fn validate(&self) -> Result<(), SearchError> {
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
