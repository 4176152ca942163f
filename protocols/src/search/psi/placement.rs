//! Where the Psi search puts its next trials: one trial at the grid stimulus that minimises the
//! expected entropy of the posterior (of θ's marginal, or joint), a round of k at once near the
//! j/(k + 1) quantiles of θ's posterior.

use super::PsiSearch;
use super::config::EntropyOf;
use crate::search::psychometric::sum_m_ln_m;

impl PsiSearch {
    /// The Γ of the next round of `k` trials (empty once the search has stopped). k = 1: the
    /// entropy-minimising stimulus (the sequential search). k > 1: the stimuli
    /// nearest the j/(k + 1) quantiles of the θ posterior, j = 1…k. On a sharp threshold the k
    /// outcomes of a round cut the θ range into k + 1 cells; equal-mass cells make the round's
    /// answer as informative as k outcomes can be (the k-ary analogue of bisection, which is
    /// also where the entropy criterion puts a single trial on a step). The round never runs
    /// past the trial cap.
    pub(super) fn round_stimuli(&self, k: usize) -> Vec<f64> {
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

    /// The grid stimulus minimising the expected posterior entropy.
    pub(super) fn best_stimulus(&self) -> f64 {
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
