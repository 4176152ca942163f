//! One threshold at one frequency: the optional ramp first guess (narrowing the search range
//! around it), then the search in rounds of `search.trials_per_round` trials from one
//! posterior, resumed from journaled trials (a search is a pure function of its trials in
//! order, so replaying the rounds reproduces every proposal and only the missing trials run),
//! and the frequency's result once both thresholds are in.

use super::lane::Lane;
use super::plan::{ScanPlan, TrialKind};
use super::report::{FirstGuess, FrequencyResult};
use super::trial::{ScanError, TrialRecord, TrialSpec};
use crate::search::{ThresholdEstimate, ThresholdSearch, Trial};
use crate::truth_check::TruthComparison;

fn narrowed(range: [f64; 2], guess: Option<f64>, half_width: f64, min_width: f64) -> [f64; 2] {
    match guess {
        Some(g) => {
            let lo = (g - half_width).max(range[0]);
            let hi = (g + half_width).min(range[1]);
            if hi - lo >= min_width {
                [lo, hi]
            } else {
                range
            }
        }
        None => range,
    }
}

pub(super) struct Worker<'a> {
    pub(super) plan: &'a ScanPlan,
    pub(super) finished: &'a [TrialRecord],
}

impl Worker<'_> {
    fn done_of(&self, freq_hz: f64, kind: TrialKind) -> Vec<&TrialRecord> {
        let mut v: Vec<&TrialRecord> = self
            .finished
            .iter()
            .filter(|t| t.freq_hz == freq_hz && t.kind == kind)
            .collect();
        v.sort_by_key(|t| t.index);
        v
    }

    /// One search, in rounds of `search.trials_per_round` trials from one posterior. Journaled
    /// trials are not run again: a search is a pure function of its trials in order, so
    /// replaying the rounds reproduces every proposal, and a round's journaled trials are taken
    /// as they are while its missing ones run. A round's outcomes are recorded together, in
    /// slot order, once all are in.
    fn search(
        &self,
        lane: &mut impl Lane,
        freq_hz: f64,
        kind: TrialKind,
        range_g: [f64; 2],
    ) -> Result<(ThresholdEstimate, Option<TruthComparison>), ScanError> {
        let k = self.plan.search.trials_per_round.max(1);
        // (Γ, verdict, the truth's verdict beside it) of every trial, in the search's order.
        let mut decisions: Vec<(f64, bool, Option<bool>)> = Vec::new();
        let mut journaled: std::collections::HashMap<usize, &TrialRecord> = Default::default();
        for t in self.done_of(freq_hz, kind) {
            if t.accel_g.is_some() {
                journaled.entry(t.index).or_insert(t);
            }
        }
        let mut search = self.plan.make_search(range_g, &[])?;
        loop {
            let round = search.next_round_g(k);
            if round.is_empty() {
                break;
            }
            let n0 = search.trials().len();
            let mut outcomes: Vec<Option<(Trial, Option<bool>)>> = round
                .iter()
                .enumerate()
                .map(|(j, &a)| {
                    journaled.get(&(n0 + j)).map(|t| {
                        (
                            Trial {
                                accel_g: t.accel_g.unwrap_or(a),
                                positive: t.positive,
                            },
                            t.truth_positive,
                        )
                    })
                })
                .collect();
            let to_run: Vec<TrialSpec> = round
                .iter()
                .enumerate()
                .filter(|(j, _)| outcomes[*j].is_none())
                .map(|(j, &a)| TrialSpec {
                    freq_hz,
                    kind,
                    index: n0 + j,
                    accel_g: Some(a),
                    slot: j,
                })
                .collect();
            if !to_run.is_empty() {
                let recs = lane.run_round(&to_run)?;
                for (spec, rec) in to_run.iter().zip(recs) {
                    outcomes[spec.slot] = Some((
                        Trial {
                            accel_g: round[spec.slot],
                            positive: rec.positive,
                        },
                        rec.truth_positive,
                    ));
                }
            }
            for (t, truth) in outcomes.into_iter().flatten() {
                decisions.push((t.accel_g, t.positive, truth));
                search.record(t);
            }
        }
        let truth = TruthComparison::from_trials(&decisions, self.plan.psi_config(range_g))?;
        Ok((search.estimate(), truth))
    }

    fn ramp(
        &self,
        lane: &mut impl Lane,
        freq_hz: f64,
        kind: TrialKind,
    ) -> Result<Option<f64>, ScanError> {
        if let Some(rec) = self.done_of(freq_hz, kind).first() {
            return Ok(rec.accel_g);
        }
        let spec = TrialSpec {
            freq_hz,
            kind,
            index: 0,
            accel_g: None,
            slot: 0,
        };
        let rec = lane.run_round(&[spec])?;
        Ok(rec.first().and_then(|r| r.accel_g))
    }

    /// One threshold at one frequency on `lane`: the ramp first guess for it (if the plan has
    /// one), then its search. Returns the estimate, the ramp's guess and the rig time spent
    /// (journaled trials included).
    pub(super) fn unit(
        &self,
        lane: &mut impl Lane,
        freq_hz: f64,
        kind: TrialKind,
    ) -> Result<UnitResult, ScanError> {
        let rig_t0 = lane.rig_time_s();
        let plan = self.plan;
        let (ramp_kind, mut range) = match kind {
            TrialKind::ACTrial => (TrialKind::UpRamp, plan.a_c.range_g),
            _ => (TrialKind::DownRamp, plan.a_l.range_g),
        };
        let mut guess = None;
        if let Some(g) = &plan.first_guess {
            let found = self.ramp(lane, freq_hz, ramp_kind)?;
            range = narrowed(range, found, g.half_width_g, 2.0 * plan.search.ci95_width_g);
            guess = Some(found);
        }
        let (estimate, truth) = self.search(lane, freq_hz, kind, range)?;
        let journaled_s = self
            .finished
            .iter()
            .filter(|t| t.freq_hz == freq_hz && (t.kind == kind || t.kind == ramp_kind))
            .map(|t| t.rig_time_s)
            .sum::<f64>();
        Ok(UnitResult {
            estimate,
            truth,
            guess,
            rig_time_s: journaled_s + lane.rig_time_s() - rig_t0,
        })
    }
}

/// What [`Worker::unit`] measured.
pub(super) struct UnitResult {
    estimate: ThresholdEstimate,
    truth: Option<TruthComparison>,
    /// The ramp's first guess (None: no ramp in the plan; Some(None): it saw nothing).
    guess: Option<Option<f64>>,
    rig_time_s: f64,
}

/// The frequency's result once both of its thresholds are in.
pub(super) fn frequency_result(
    freq_hz: f64,
    a_c: &UnitResult,
    a_l: &UnitResult,
) -> FrequencyResult {
    let first_guess = match (a_c.guess, a_l.guess) {
        (None, None) => None,
        (c, l) => Some(FirstGuess {
            a_c_g: c.flatten(),
            a_l_g: l.flatten(),
        }),
    };
    FrequencyResult {
        freq_hz,
        a_l: a_l.estimate.clone(),
        a_c: a_c.estimate.clone(),
        first_guess,
        rig_time_s: a_c.rig_time_s + a_l.rig_time_s,
        a_l_truth: a_l.truth.clone(),
        a_c_truth: a_c.truth.clone(),
        crystal_points: Vec::new(),
    }
}
