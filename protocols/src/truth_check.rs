//! The camera's trial decisions against the simulator's ground truth.
//!
//! On the simulated rig a trial decided by the camera (`observable = "phase_detector"`, the
//! lab's only way) also carries the verdict the simulator's own awake flags give by the same
//! rule from the same samples ([`crate::steps::Verdict::truth_positive`]). [`TruthComparison`]
//! counts how often the two disagreed and fits the threshold the truth's verdicts give for the
//! same trials, so a scan reports both thresholds side by side.

use serde::{Deserialize, Serialize};

use crate::search::{PsiConfig, PsiSearch, SearchError, ThresholdEstimate, ThresholdSearch, Trial};

/// One threshold's camera decisions compared with the ground truth's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TruthComparison {
    /// Trials with a ground-truth verdict beside the camera's.
    pub trials: usize,
    /// Trials where the two verdicts differ.
    pub disagreements: usize,
    /// Camera positive, truth negative.
    pub camera_only_positive: usize,
    /// Camera negative, truth positive.
    pub truth_only_positive: usize,
    /// `disagreements / trials` (0 without trials).
    pub disagreement_rate: f64,
    /// The threshold the truth's verdicts give for the same trials (Ψ posterior over the
    /// search's grid; the trials were placed by the camera's search).
    pub truth_estimate: ThresholdEstimate,
}

impl TruthComparison {
    /// From (Γ, camera verdict, truth verdict) triples; `None` if no trial has a truth verdict.
    pub fn from_trials(
        trials: &[(f64, bool, Option<bool>)],
        config: PsiConfig,
    ) -> Result<Option<Self>, SearchError> {
        let with_truth: Vec<(f64, bool, bool)> = trials
            .iter()
            .filter_map(|&(a, c, t)| t.map(|t| (a, c, t)))
            .collect();
        if with_truth.is_empty() {
            return Ok(None);
        }
        let camera_only_positive = with_truth.iter().filter(|t| t.1 && !t.2).count();
        let truth_only_positive = with_truth.iter().filter(|t| !t.1 && t.2).count();
        let disagreements = camera_only_positive + truth_only_positive;
        let truth_trials: Vec<Trial> = with_truth
            .iter()
            .map(|&(accel_g, _, positive)| Trial { accel_g, positive })
            .collect();
        // The estimate only: the posterior from these trials, whatever stopped the search.
        let config = PsiConfig {
            max_trials: config.max_trials.max(truth_trials.len() + 1),
            ..config
        };
        let truth_estimate = PsiSearch::resume(config, &truth_trials)?.estimate();
        Ok(Some(Self {
            trials: with_truth.len(),
            disagreements,
            camera_only_positive,
            truth_only_positive,
            disagreement_rate: disagreements as f64 / with_truth.len() as f64,
            truth_estimate,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_disagreements_and_fits_the_truths_threshold() {
        // Truth: positive at ≥ 0.85 g; the camera also calls 0.80 and 0.82 positive.
        // Γ = 0.700, 0.705, ... 0.895 g; verdicts by grid index (no rounding at the edges).
        let trials: Vec<(f64, bool, Option<bool>)> = (0..40)
            .map(|i| (0.70 + 0.005 * i as f64, i >= 20, Some(i >= 30)))
            .collect();
        let cfg = PsiConfig::over([0.6, 1.05]);
        let c = TruthComparison::from_trials(&trials, cfg.clone())
            .unwrap()
            .unwrap();
        assert_eq!(c.trials, 40);
        assert_eq!(c.camera_only_positive, 10); // 0.800 ..= 0.845
        assert_eq!(c.truth_only_positive, 0);
        assert!((c.disagreement_rate - 0.25).abs() < 1e-12);
        let e = &c.truth_estimate;
        assert!(e.ci95[0] <= 0.85 && e.ci95[1] >= 0.845, "{e:?}");
        // The camera's own trials give the lower threshold.
        let cam: Vec<Trial> = trials
            .iter()
            .map(|&(accel_g, positive, _)| Trial { accel_g, positive })
            .collect();
        let ce = PsiSearch::resume(cfg, &cam).unwrap().estimate();
        assert!(ce.estimate < e.estimate - 0.03, "{ce:?} vs {e:?}");
        // No truth beside any trial: nothing to compare.
        let none: Vec<(f64, bool, Option<bool>)> = vec![(0.9, true, None)];
        assert!(
            TruthComparison::from_trials(&none, PsiConfig::over([0.6, 1.05]))
                .unwrap()
                .is_none()
        );
    }
}
