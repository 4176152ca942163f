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
//!
//! Files: [`interface`] (the trait, a trial, an estimate), [`psychometric`] (the model), [`psi`]
//! (the Psi search; [`psi::config`] its settings, `psi/placement.rs` where its trials go),
//! [`bisection`], [`run`] (a search to its end against a trial function) and [`oracle`] (a
//! synthetic observer with a known threshold).

pub mod bisection;
pub mod interface;
pub mod oracle;
pub mod psi;
pub mod psychometric;
pub mod run;

pub use bisection::{Bisection, BisectionConfig};
pub use interface::{SearchError, ThresholdEstimate, ThresholdSearch, Trial};
pub use psi::PsiSearch;
pub use psi::config::{EntropyOf, PsiConfig};
pub use psychometric::p_positive;
pub use run::{run_rounds_to_end, run_to_end};

#[cfg(test)]
mod tests;
