//! Running a search to its end against a trial function (Γ → outcome): one trial at a time, or
//! in rounds of k whose outcomes all come in before any is recorded.

use super::interface::{ThresholdEstimate, ThresholdSearch, Trial};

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
