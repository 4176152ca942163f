//! Hysteresis scans over frequency: a_l(f), a_c(f) and the frequency f_t where they meet.
//!
//! A [`ScanPlan`] (compiled from a [`ScanFile`]) turns each trial into a step list: quench,
//! Γ from below, (perturb,) observe, drive off. [`run_scan`] checks every step of every trial
//! against the rig's limits before anything moves, then for each frequency runs the a_c and the
//! a_l search (each after its optional ramp first guess), on `workers` threads (one rig per
//! frequency, or per search with [`ScanOptions::rig_per_threshold`], made by a [`RigFactory`];
//! highest frequency first). An observer ([`ScanObserver`]) sees every step start, every trial
//! outcome and every result, and is asked at a safe point before each trial whether to go on
//! (the daemon pauses there: a quench or a perturbation is never replayed). Finished trials
//! handed back in [`ScanOptions::finished`] are not run again: the searches are rebuilt from
//! them ([`PsiSearch::resume`]). Results go out as JSON, CSV and an SVG phase diagram in the
//! style of the paper's Fig. 4 ([`write_outputs`]).

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use serde::{Deserialize, Serialize};

use crate::executor::execute_with;
use crate::file::{
    ACSettings, ALSettings, ApproachSettings, FirstGuessSettings, Method, QuenchSettings, ScanFile,
    SearchSettings,
};
use crate::rig::{Rig, RigError};
use crate::search::{
    Bisection, BisectionConfig, PsiConfig, PsiSearch, SearchError, ThresholdEstimate,
    ThresholdSearch, Trial,
};
use crate::steps::{
    LimitError, Limits, Observable, OutcomeRule, Quench, RampWatch, Step, check_steps,
};
use crate::truth_check::TruthComparison;

/// What a trial is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrialKind {
    /// Perturbed: does the gas persist?
    ALTrial,
    /// Unperturbed: does the layer melt by itself?
    ACTrial,
    /// Slow up-ramp without perturbation (first guess of a_c).
    UpRamp,
    /// Slow down-ramp from the gas (first guess of a_l, the freezing point).
    DownRamp,
}

/// One finished trial of a scan (what the daemon journals).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrialRecord {
    pub freq_hz: f64,
    pub kind: TrialKind,
    /// 0-based index among this frequency's trials of this kind.
    pub index: usize,
    /// Γ of the trial (ramps: Γ where the watched event came, if it came).
    pub accel_g: Option<f64>,
    pub positive: bool,
    /// Decided early (all asleep, or gas) rather than at the end of the window.
    pub early: bool,
    /// Rig time the trial took, s.
    pub rig_time_s: f64,
    /// Wall-clock time the trial took, s (on the simulator, what the trial cost to compute;
    /// absent in journals written before it was recorded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wall_s: Option<f64>,
    /// The simulator's ground truth's verdict beside a camera decision (see
    /// [`crate::truth_check`]); absent when the truth decided or on a physical rig.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub truth_positive: Option<bool>,
}

/// A threshold search failed to start.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{}{message}", field.as_ref().map_or(String::new(), |f| format!("field `{f}`: ")))]
pub struct PlanError {
    /// Dotted path in the scan file of the setting responsible.
    pub field: Option<String>,
    pub message: String,
}

/// Why a scan stopped without a result.
#[derive(Debug, thiserror::Error)]
pub enum ScanError {
    #[error("refused before anything moved: {0}")]
    Refused(PlanError),
    #[error("{freq_hz} Hz: rig: {source}")]
    Rig {
        freq_hz: f64,
        #[source]
        source: RigError,
    },
    #[error("search: {0}")]
    Search(#[from] SearchError),
    #[error("stopped at a safe point")]
    Stopped,
}

/// A scan compiled from its file: everything needed to build any trial's steps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScanPlan {
    pub name: String,
    pub frequencies_hz: Vec<f64>,
    pub observable: Observable,
    pub sample_every_s: f64,
    pub limits: Limits,
    pub quench: QuenchSettings,
    pub approach: ApproachSettings,
    pub a_l: ALSettings,
    pub a_c: ACSettings,
    pub search: SearchSettings,
    pub first_guess: Option<FirstGuessSettings>,
}

/// How long the down-ramp holds the gas before ramping, s.
const DOWN_RAMP_HOLD_S: f64 = 10.0;

fn plan_err(field: &str, message: impl Into<String>) -> PlanError {
    PlanError {
        field: Some(field.to_string()),
        message: message.into(),
    }
}

impl ScanPlan {
    /// Compiles a scan file (shape checks only; limits are checked by [`ScanPlan::check`]).
    pub fn from_file(f: &ScanFile) -> Result<Self, PlanError> {
        if f.frequencies_hz.is_empty() {
            return Err(plan_err("frequencies_hz", "no frequencies to scan"));
        }
        for (name, r) in [
            ("a_l.range_g", f.a_l.range_g),
            ("a_c.range_g", f.a_c.range_g),
        ] {
            if !(r[0].is_finite() && r[1].is_finite() && r[1] > r[0] && r[0] >= 0.0) {
                return Err(plan_err(
                    name,
                    format!("range [{}, {}] g must be increasing and ≥ 0", r[0], r[1]),
                ));
            }
        }
        let s = &f.search;
        if s.ci95_width_g.is_nan() || s.ci95_width_g <= 0.0 || s.max_trials == 0 || s.repeats == 0 {
            return Err(plan_err(
                "search",
                "ci95_width_g must be positive, max_trials and repeats ≥ 1",
            ));
        }
        Ok(Self {
            name: f.name.clone(),
            frequencies_hz: f.frequencies_hz.clone(),
            observable: f.observable,
            sample_every_s: f.sample_every_s,
            limits: f.limits,
            quench: f.quench,
            approach: f.approach,
            a_l: f.a_l,
            a_c: f.a_c,
            search: f.search.clone(),
            first_guess: f.first_guess,
        })
    }

    fn quench_step(&self, freq_hz: f64) -> Step {
        Step::Quench(Quench {
            freq_hz,
            accel_g: self.quench.accel_g,
            duration_s: self.quench.duration_s,
            settle_max_s: self.quench.settle_max_s,
        })
    }

    fn set_accel(&self, freq_hz: f64, accel_g: f64) -> Step {
        Step::SetAccel {
            freq_hz,
            accel_g,
            approach_rate_g_per_s: self.approach.rate_g_per_s,
        }
    }

    /// An a_l trial at (f, Γ): quench, Γ from below, hold, perturb, does the gas persist?
    pub fn a_l_trial(&self, freq_hz: f64, accel_g: f64) -> Vec<Step> {
        vec![
            self.quench_step(freq_hz),
            self.set_accel(freq_hz, accel_g),
            Step::Wait {
                duration_s: self.approach.settle_s,
            },
            Step::Perturb {
                x_cm: self.a_l.perturb.x_cm,
                y_cm: self.a_l.perturb.y_cm,
                speed_m_per_s: self.a_l.perturb.speed_m_per_s,
            },
            Step::Observe {
                observable: self.observable,
                rule: OutcomeRule::GasPersists {
                    persist_s: self.a_l.persist_s,
                    gas_fraction: self.a_l.gas_fraction,
                    min_gas_fraction: self.a_l.min_gas_fraction,
                },
                sample_every_s: self.sample_every_s,
            },
            Step::DriveOff,
        ]
    }

    /// An a_c trial at (f, Γ): quench, Γ from below, does the layer melt by itself?
    pub fn a_c_trial(&self, freq_hz: f64, accel_g: f64) -> Vec<Step> {
        vec![
            self.quench_step(freq_hz),
            self.set_accel(freq_hz, accel_g),
            Step::Observe {
                observable: self.observable,
                rule: OutcomeRule::SpontaneousMelt {
                    window_s: self.a_c.window_s,
                    gas_fraction: self.a_c.gas_fraction,
                },
                sample_every_s: self.sample_every_s,
            },
            Step::DriveOff,
        ]
    }

    /// Slow up-ramp through the a_c range without perturbation, watching for the melt.
    pub fn up_ramp(&self, freq_hz: f64, g: &FirstGuessSettings) -> Vec<Step> {
        vec![
            self.quench_step(freq_hz),
            self.set_accel(freq_hz, self.a_c.range_g[0]),
            Step::Ramp {
                to_g: self.a_c.range_g[1],
                rate_g_per_s: g.up_rate_g_per_s,
                watch: Some(RampWatch::Melt {
                    fraction: self.a_c.gas_fraction,
                }),
                observable: Some(self.observable),
            },
            Step::DriveOff,
        ]
    }

    /// Slow down-ramp from the gas through the a_l range, watching for the freeze.
    pub fn down_ramp(&self, freq_hz: f64, g: &FirstGuessSettings) -> Vec<Step> {
        vec![
            self.set_accel(freq_hz, g.down_from_g),
            Step::Wait {
                duration_s: DOWN_RAMP_HOLD_S,
            },
            Step::Ramp {
                to_g: self.a_l.range_g[0],
                rate_g_per_s: g.down_rate_g_per_s,
                watch: Some(RampWatch::Freeze {
                    fraction: self.a_l.min_gas_fraction,
                }),
                observable: Some(self.observable),
            },
            Step::DriveOff,
        ]
    }

    /// Checks every step any trial of this scan could run (at the top of each range, where
    /// Γ is highest) against the tighter of the plan's and the rig's limits.
    pub fn check(&self, rig_limits: &Limits) -> Result<(), PlanError> {
        let lim = self.limits.tighter(rig_limits);
        for (i, &f) in self.frequencies_hz.iter().enumerate() {
            let mut lists = vec![
                (TrialKind::ALTrial, self.a_l_trial(f, self.a_l.range_g[1])),
                (TrialKind::ACTrial, self.a_c_trial(f, self.a_c.range_g[1])),
            ];
            if let Some(g) = &self.first_guess {
                lists.push((TrialKind::UpRamp, self.up_ramp(f, g)));
                lists.push((TrialKind::DownRamp, self.down_ramp(f, g)));
            }
            for (kind, steps) in lists {
                let ctx = format!("{f} Hz {}: ", kind_label(kind));
                check_steps(&steps, &lim, &ctx).map_err(|e| PlanError {
                    field: Some(field_for(i, kind, &e)),
                    message: e.to_string(),
                })?;
            }
        }
        Ok(())
    }

    fn psi_config(&self, range_g: [f64; 2]) -> PsiConfig {
        PsiConfig {
            grid_step_g: self.search.grid_step_g,
            ci95_width_g: self.search.ci95_width_g,
            max_trials: self.search.max_trials,
            ..PsiConfig::over(range_g)
        }
    }

    fn make_search(
        &self,
        range_g: [f64; 2],
        done: &[Trial],
    ) -> Result<Box<dyn ThresholdSearch + Send>, SearchError> {
        Ok(match self.search.method {
            Method::Psi => Box::new(PsiSearch::resume(self.psi_config(range_g), done)?),
            Method::Bisection => Box::new(Bisection::resume(
                BisectionConfig {
                    range_g,
                    repeats: self.search.repeats,
                    width_g: self.search.ci95_width_g,
                },
                done,
            )?),
        })
    }
}

fn kind_label(kind: TrialKind) -> &'static str {
    match kind {
        TrialKind::ALTrial => "a_l trial",
        TrialKind::ACTrial => "a_c trial",
        TrialKind::UpRamp => "up-ramp",
        TrialKind::DownRamp => "down-ramp",
    }
}

/// The scan-file field behind a step's parameter.
fn field_for(freq_index: usize, kind: TrialKind, e: &LimitError) -> String {
    match (e.name, e.param) {
        (_, "freq_hz") => format!("frequencies_hz[{freq_index}]"),
        ("quench", p) => format!("quench.{p}"),
        ("set_accel", "approach_rate_g_per_s") => "approach.rate_g_per_s".into(),
        ("set_accel", _) => match kind {
            TrialKind::ALTrial => "a_l.range_g".into(),
            TrialKind::ACTrial | TrialKind::UpRamp => "a_c.range_g".into(),
            TrialKind::DownRamp => "first_guess.down_from_g".into(),
        },
        ("ramp", "rate_g_per_s") => match kind {
            TrialKind::UpRamp => "first_guess.up_rate_g_per_s".into(),
            _ => "first_guess.down_rate_g_per_s".into(),
        },
        ("ramp", _) => match kind {
            TrialKind::UpRamp => "a_c.range_g".into(),
            _ => "a_l.range_g".into(),
        },
        ("wait", _) => "approach.settle_s".into(),
        ("perturb", p) => format!("a_l.perturb.{p}"),
        ("observe", "sample_every_s") => "sample_every_s".into(),
        ("observe", p) => match kind {
            TrialKind::ALTrial => format!("a_l.{p}"),
            _ => format!("a_c.{p}"),
        },
        (name, _) => name.into(),
    }
}

/// Makes one rig per frequency (each worker thread owns its rig).
pub trait RigFactory: Sync {
    type Rig: Rig + Send;
    /// The limits every rig from this factory enforces.
    fn limits(&self) -> Limits;
    fn make(&self, freq_hz: f64) -> Result<Self::Rig, RigError>;
}

/// What the scan reports as it goes.
#[derive(Debug, Clone, Copy)]
pub enum ScanEvent<'a> {
    /// A step of a trial starts.
    StepStarted {
        freq_hz: f64,
        kind: TrialKind,
        index: usize,
        step_index: usize,
        step: &'a Step,
    },
    /// A trial finished (journal this: it is what a resumed scan skips).
    TrialOutcome(&'a TrialRecord),
    /// One frequency is done.
    FrequencyDone(&'a FrequencyResult),
    /// The whole scan is done.
    Result(&'a ScanResult),
}

/// What to do at a safe point (between trials).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SafePoint {
    Continue,
    Stop,
}

/// Watches a scan. `safe_point` is called before every trial; block in it to pause.
pub trait ScanObserver: Sync {
    fn event(&self, _event: &ScanEvent<'_>) {}
    fn safe_point(&self) -> SafePoint {
        SafePoint::Continue
    }
}

/// An observer that ignores everything.
pub struct Quiet;
impl ScanObserver for Quiet {}

/// Options of [`run_scan`].
#[derive(Debug, Clone, Default)]
pub struct ScanOptions {
    /// Worker threads; 0 or 1 = sequential. Frequencies run in parallel (and, with
    /// `rig_per_threshold`, the two searches of a frequency too).
    pub workers: usize,
    /// Each threshold search of a frequency on a rig of its own, so that a frequency's a_c and
    /// a_l searches can run in parallel (the simulator: `shaker scan --backend sim`). Off: one
    /// rig per frequency, a_c then a_l on it (one physical rig; the daemon's record stays one
    /// continuous run per frequency). The result for a given setting does not depend on
    /// `workers`.
    pub rig_per_threshold: bool,
    /// Trials already finished (from a journal): not run again.
    pub finished: Vec<TrialRecord>,
}

/// First guesses from the ramps.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct FirstGuess {
    /// Γ where the up-ramp melted (None: it did not).
    pub a_c_g: Option<f64>,
    /// Γ where the down-ramp froze (None: it did not).
    pub a_l_g: Option<f64>,
}

/// a_l and a_c at one frequency.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrequencyResult {
    pub freq_hz: f64,
    pub a_l: ThresholdEstimate,
    pub a_c: ThresholdEstimate,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub first_guess: Option<FirstGuess>,
    /// Rig time spent at this frequency, s.
    pub rig_time_s: f64,
    /// The a_l trials' camera decisions against the ground truth (simulated camera only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub a_l_truth: Option<TruthComparison>,
    /// The same for a_c.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub a_c_truth: Option<TruthComparison>,
}

/// The scan's result: one entry per frequency (ascending) and f_t.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScanResult {
    pub name: String,
    pub results: Vec<FrequencyResult>,
    /// Where a_c(f) − a_l(f) first closes (linear interpolation); null if not bracketed.
    pub f_t_hz: Option<f64>,
}

/// The frequency where the band a_l..a_c closes: where the resolved gap
/// `a_c.ci95[0] − a_l.ci95[1]` (positive while the two 95 % intervals are apart) first turns
/// ≤ 0 between neighbouring frequencies, interpolated linearly. Using the intervals, not the
/// estimates, keeps noise from inventing a crossing: above f_t an a_l trial at Γ ≥ a_c melts
/// by itself, so the measured a_l sits on a_c and the estimates' sign is noise.
pub fn transition_frequency(results: &[FrequencyResult]) -> Option<f64> {
    let gap = |r: &FrequencyResult| r.a_c.ci95[0] - r.a_l.ci95[1];
    results.windows(2).find_map(|w| {
        let (g0, g1) = (gap(&w[0]), gap(&w[1]));
        (g0 > 0.0 && g1 <= 0.0)
            .then(|| w[0].freq_hz + (w[1].freq_hz - w[0].freq_hz) * g0 / (g0 - g1))
    })
}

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

struct Worker<'a, F: RigFactory, O: ScanObserver + ?Sized> {
    plan: &'a ScanPlan,
    factory: &'a F,
    observer: &'a O,
    finished: &'a [TrialRecord],
    stop: &'a AtomicBool,
}

impl<F: RigFactory, O: ScanObserver + ?Sized> Worker<'_, F, O> {
    fn done_of(&self, freq_hz: f64, kind: TrialKind) -> Vec<&TrialRecord> {
        let mut v: Vec<&TrialRecord> = self
            .finished
            .iter()
            .filter(|t| t.freq_hz == freq_hz && t.kind == kind)
            .collect();
        v.sort_by_key(|t| t.index);
        v
    }

    fn run_trial(
        &self,
        rig: &mut F::Rig,
        freq_hz: f64,
        kind: TrialKind,
        index: usize,
        accel_g: Option<f64>,
        steps: &[Step],
    ) -> Result<TrialRecord, ScanError> {
        if self.stop.load(Ordering::SeqCst) || self.observer.safe_point() == SafePoint::Stop {
            self.stop.store(true, Ordering::SeqCst);
            return Err(ScanError::Stopped);
        }
        let observer = self.observer;
        let wall = std::time::Instant::now();
        let run = execute_with(rig, steps, &mut |step_index, step| {
            observer.event(&ScanEvent::StepStarted {
                freq_hz,
                kind,
                index,
                step_index,
                step,
            })
        });
        let ex = match run {
            Ok(ex) => ex,
            Err(source) => {
                // Safety first: whatever failed, the drive goes to 0 (best effort).
                let _ = rig.drive_off();
                return Err(ScanError::Rig { freq_hz, source });
            }
        };
        let (accel_g, positive, early, truth_positive) = match kind {
            TrialKind::UpRamp | TrialKind::DownRamp => (
                ex.ramp_crossing_g,
                ex.ramp_crossing_g.is_some(),
                false,
                None,
            ),
            _ => {
                let v = ex.verdict.unwrap_or(crate::steps::Verdict {
                    positive: false,
                    early: false,
                    decided_at_s: rig.time_s(),
                    moving_fraction: 0.0,
                    truth_positive: None,
                });
                (accel_g, v.positive, v.early, v.truth_positive)
            }
        };
        let rec = TrialRecord {
            freq_hz,
            kind,
            index,
            accel_g,
            positive,
            early,
            rig_time_s: ex.duration_s,
            wall_s: Some(wall.elapsed().as_secs_f64()),
            truth_positive,
        };
        self.observer.event(&ScanEvent::TrialOutcome(&rec));
        Ok(rec)
    }

    fn search(
        &self,
        rig: &mut Option<F::Rig>,
        freq_hz: f64,
        kind: TrialKind,
        range_g: [f64; 2],
    ) -> Result<(ThresholdEstimate, Option<TruthComparison>), ScanError> {
        // (Γ, verdict, the truth's verdict beside it) of every trial, journaled ones first.
        let mut decisions: Vec<(f64, bool, Option<bool>)> = self
            .done_of(freq_hz, kind)
            .iter()
            .filter_map(|t| t.accel_g.map(|a| (a, t.positive, t.truth_positive)))
            .collect();
        let done: Vec<Trial> = self
            .done_of(freq_hz, kind)
            .iter()
            .filter_map(|t| {
                t.accel_g.map(|a| Trial {
                    accel_g: a,
                    positive: t.positive,
                })
            })
            .collect();
        let mut search = self.plan.make_search(range_g, &done)?;
        while let Some(a) = search.next_accel_g() {
            let steps = match kind {
                TrialKind::ALTrial => self.plan.a_l_trial(freq_hz, a),
                _ => self.plan.a_c_trial(freq_hz, a),
            };
            let index = search.trials().len();
            let r = self.rig(rig, freq_hz)?;
            let rec = self.run_trial(r, freq_hz, kind, index, Some(a), &steps)?;
            decisions.push((a, rec.positive, rec.truth_positive));
            search.record(Trial {
                accel_g: a,
                positive: rec.positive,
            });
        }
        let truth = TruthComparison::from_trials(&decisions, self.plan.psi_config(range_g))?;
        Ok((search.estimate(), truth))
    }

    /// The rig is made lazily, so a fully journaled frequency costs no rig at all.
    fn rig<'r>(
        &self,
        rig: &'r mut Option<F::Rig>,
        freq_hz: f64,
    ) -> Result<&'r mut F::Rig, ScanError> {
        if rig.is_none() {
            *rig = Some(
                self.factory
                    .make(freq_hz)
                    .map_err(|source| ScanError::Rig { freq_hz, source })?,
            );
        }
        rig.as_mut().ok_or(ScanError::Stopped)
    }

    fn ramp(
        &self,
        rig: &mut Option<F::Rig>,
        freq_hz: f64,
        kind: TrialKind,
        steps: &[Step],
    ) -> Result<Option<f64>, ScanError> {
        if let Some(rec) = self.done_of(freq_hz, kind).first() {
            return Ok(rec.accel_g);
        }
        let r = self.rig(rig, freq_hz)?;
        Ok(self.run_trial(r, freq_hz, kind, 0, None, steps)?.accel_g)
    }

    /// One threshold at one frequency on `rig` (made on first use): the ramp first guess for
    /// it (if the plan has one), then its search. Returns the estimate, the ramp's guess and the
    /// rig time spent (journaled trials included).
    fn unit(
        &self,
        rig: &mut Option<F::Rig>,
        freq_hz: f64,
        kind: TrialKind,
    ) -> Result<UnitResult, ScanError> {
        let rig_t0 = rig.as_ref().map_or(0.0, |r| r.time_s());
        let plan = self.plan;
        let (ramp_kind, mut range) = match kind {
            TrialKind::ACTrial => (TrialKind::UpRamp, plan.a_c.range_g),
            _ => (TrialKind::DownRamp, plan.a_l.range_g),
        };
        let mut guess = None;
        if let Some(g) = &plan.first_guess {
            let steps = match ramp_kind {
                TrialKind::UpRamp => plan.up_ramp(freq_hz, g),
                _ => plan.down_ramp(freq_hz, g),
            };
            let found = self.ramp(rig, freq_hz, ramp_kind, &steps)?;
            range = narrowed(range, found, g.half_width_g, 2.0 * plan.search.ci95_width_g);
            guess = Some(found);
        }
        let (estimate, truth) = self.search(rig, freq_hz, kind, range)?;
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
            rig_time_s: journaled_s + rig.as_ref().map_or(0.0, |r| r.time_s()) - rig_t0,
        })
    }
}

/// What [`Worker::unit`] measured.
struct UnitResult {
    estimate: ThresholdEstimate,
    truth: Option<TruthComparison>,
    /// The ramp's first guess (None: no ramp in the plan; Some(None): it saw nothing).
    guess: Option<Option<f64>>,
    rig_time_s: f64,
}

/// The frequency's result once both of its thresholds are in.
fn frequency_result(freq_hz: f64, a_c: &UnitResult, a_l: &UnitResult) -> FrequencyResult {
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
    }
}

/// Runs a scan: checks all steps against `factory.limits()` first (refusing with the step
/// named), then measures a_l and a_c at every frequency.
pub fn run_scan<F: RigFactory, O: ScanObserver + ?Sized>(
    plan: &ScanPlan,
    factory: &F,
    observer: &O,
    options: &ScanOptions,
) -> Result<ScanResult, ScanError> {
    plan.check(&factory.limits()).map_err(ScanError::Refused)?;
    let stop = AtomicBool::new(false);
    let worker = Worker {
        plan,
        factory,
        observer,
        finished: &options.finished,
        stop: &stop,
    };
    let n = plan.frequencies_hz.len();
    // Units of work, each on a rig of its own: each frequency, or each threshold of each
    // frequency; highest frequency first (the costliest trials: thresholds nearest 1 g), so
    // the last unit to start is a cheap one and the workers finish together. The order does
    // not change any result: a unit's rig depends only on the frequency.
    const A_C: &[TrialKind] = &[TrialKind::ACTrial];
    const A_L: &[TrialKind] = &[TrialKind::ALTrial];
    const BOTH: &[TrialKind] = &[TrialKind::ACTrial, TrialKind::ALTrial];
    let mut units: Vec<(usize, &[TrialKind])> = if options.rig_per_threshold {
        (0..n).flat_map(|i| [(i, A_L), (i, A_C)]).collect()
    } else {
        (0..n).map(|i| (i, BOTH)).collect()
    };
    units.sort_by(|a, b| plan.frequencies_hz[b.0].total_cmp(&plan.frequencies_hz[a.0]));
    let next = AtomicUsize::new(0);
    type Slot = Option<Result<UnitResult, ScanError>>;
    let slots: Mutex<Vec<[Slot; 2]>> = Mutex::new((0..n).map(|_| [None, None]).collect());
    let work = || {
        loop {
            let u = next.fetch_add(1, Ordering::SeqCst);
            if u >= units.len() || stop.load(Ordering::SeqCst) {
                break;
            }
            let (i, kinds) = units[u];
            let mut rig = None;
            for &kind in kinds {
                let r = worker.unit(&mut rig, plan.frequencies_hz[i], kind);
                let failed = r.is_err();
                if failed {
                    stop.store(true, Ordering::SeqCst);
                }
                if let Ok(mut s) = slots.lock() {
                    let k = usize::from(kind == TrialKind::ALTrial);
                    s[i][k] = Some(r);
                    if let [Some(Ok(c)), Some(Ok(l))] = &s[i] {
                        let fr = frequency_result(plan.frequencies_hz[i], c, l);
                        observer.event(&ScanEvent::FrequencyDone(&fr));
                    }
                }
                if failed {
                    break;
                }
            }
        }
    };
    let workers = options.workers.clamp(1, units.len());
    if workers == 1 {
        work();
    } else {
        std::thread::scope(|s| {
            for _ in 0..workers {
                s.spawn(work);
            }
        });
    }
    let slots = slots.into_inner().unwrap_or_default();
    let mut results = Vec::with_capacity(n);
    let mut first_err = None;
    for (i, pair) in slots.into_iter().enumerate() {
        let mut done = Vec::with_capacity(2);
        for r in pair.into_iter().flatten() {
            match r {
                Ok(u) => done.push(u),
                // A real fault outranks the "stopped" of the workers it stopped.
                Err(ScanError::Stopped) => {
                    first_err.get_or_insert(ScanError::Stopped);
                }
                Err(e) => {
                    if matches!(first_err, None | Some(ScanError::Stopped)) {
                        first_err = Some(e);
                    }
                }
            }
        }
        if let [c, l] = &done[..] {
            results.push(frequency_result(plan.frequencies_hz[i], c, l));
        }
    }
    if let Some(e) = first_err {
        return Err(e);
    }
    if results.len() < n {
        return Err(ScanError::Stopped);
    }
    results.sort_by(|a, b| a.freq_hz.total_cmp(&b.freq_hz));
    let result = ScanResult {
        name: plan.name.clone(),
        f_t_hz: transition_frequency(&results),
        results,
    };
    observer.event(&ScanEvent::Result(&result));
    Ok(result)
}

/// The scan as CSV: one row per frequency.
pub fn to_csv(result: &ScanResult) -> String {
    let mut s = String::from(
        "freq_hz,a_l_g,a_l_lo_g,a_l_hi_g,a_l_trials,a_c_g,a_c_lo_g,a_c_hi_g,a_c_trials\n",
    );
    for r in &result.results {
        s.push_str(&format!(
            "{},{:.5},{:.5},{:.5},{},{:.5},{:.5},{:.5},{}\n",
            r.freq_hz,
            r.a_l.estimate,
            r.a_l.ci95[0],
            r.a_l.ci95[1],
            r.a_l.trials,
            r.a_c.estimate,
            r.a_c.ci95[0],
            r.a_c.ci95[1],
            r.a_c.trials
        ));
    }
    s
}

/// The phase diagram as SVG, in the style of the paper's Fig. 4: a_l (circles) and a_c
/// (squares) against f with their 95 % intervals, and f_t if bracketed.
pub fn phase_diagram_svg(result: &ScanResult, title: &str) -> Result<String, String> {
    use plotters::prelude::*;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (720, 480)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let fs: Vec<f64> = result.results.iter().map(|r| r.freq_hz).collect();
        let (f0, f1) = fs
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &f| {
                (a.min(f), b.max(f))
            });
        let (mut g0, mut g1) = (f64::INFINITY, f64::NEG_INFINITY);
        for r in &result.results {
            for e in [&r.a_l, &r.a_c] {
                g0 = g0.min(e.ci95[0]);
                g1 = g1.max(e.ci95[1]);
            }
        }
        if !g0.is_finite() {
            (g0, g1) = (0.7, 1.1);
        }
        let pad_f = ((f1 - f0) * 0.08).max(5.0);
        let pad_g = ((g1 - g0) * 0.15).max(0.02);
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(56)
            .build_cartesian_2d((f0 - pad_f)..(f1 + pad_f), (g0 - pad_g)..(g1 + pad_g))
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_desc("f (Hz)")
            .y_desc("a / g")
            .disable_mesh()
            .draw()
            .map_err(|e| e.to_string())?;
        let series = [
            ("a_l (perturbed)", BLUE, 0usize),
            ("a_c (spontaneous)", RED, 1usize),
        ];
        for (label, color, which) in series {
            let pts: Vec<(f64, f64, f64, f64)> = result
                .results
                .iter()
                .map(|r| {
                    let e = if which == 0 { &r.a_l } else { &r.a_c };
                    (r.freq_hz, e.estimate, e.ci95[0], e.ci95[1])
                })
                .collect();
            chart
                .draw_series(LineSeries::new(pts.iter().map(|p| (p.0, p.1)), color))
                .map_err(|e| e.to_string())?
                .label(label)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
                });
            chart
                .draw_series(
                    pts.iter()
                        .map(|p| ErrorBar::new_vertical(p.0, p.2, p.1, p.3, color.filled(), 8)),
                )
                .map_err(|e| e.to_string())?;
            if which == 0 {
                chart
                    .draw_series(
                        pts.iter()
                            .map(|p| Circle::new((p.0, p.1), 5, color.filled())),
                    )
                    .map_err(|e| e.to_string())?;
            } else {
                chart
                    .draw_series(pts.iter().map(|p| {
                        Rectangle::new(
                            [(p.0 - 0.012 * (f1 - f0 + 1.0), p.1), (p.0, p.1)],
                            color.filled(),
                        )
                    }))
                    .map_err(|e| e.to_string())?;
                chart
                    .draw_series(
                        pts.iter()
                            .map(|p| TriangleMarker::new((p.0, p.1), 7, color.filled())),
                    )
                    .map_err(|e| e.to_string())?;
            }
        }
        if let Some(ft) = result.f_t_hz {
            chart
                .draw_series(DashedLineSeries::new(
                    vec![(ft, g0 - pad_g), (ft, g1 + pad_g)],
                    6,
                    4,
                    BLACK.stroke_width(1),
                ))
                .map_err(|e| e.to_string())?
                .label(format!("f_t ≈ {ft:.0} Hz"))
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], BLACK));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(|e| e.to_string())?;
        root.present().map_err(|e| e.to_string())?;
    }
    Ok(svg)
}

/// Writes `scan.json`, `scan.csv` and `fig4-phase-diagram.svg` into `dir`; returns the paths.
pub fn write_outputs(result: &ScanResult, dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir)?;
    let json =
        serde_json::to_string_pretty(&ScanJson::from(result)).map_err(std::io::Error::other)?;
    let svg = phase_diagram_svg(result, &format!("{}: a_l(f), a_c(f)", result.name))
        .map_err(std::io::Error::other)?;
    let files = [
        (dir.join("scan.json"), json),
        (dir.join("scan.csv"), to_csv(result)),
        (dir.join("fig4-phase-diagram.svg"), svg),
    ];
    let mut out = Vec::new();
    for (path, text) in files {
        std::fs::write(&path, text)?;
        out.push(path);
    }
    Ok(out)
}

/// The scan's JSON document (the keys `results`, `freq_hz`, `a_l`, `a_c`, `estimate`, `ci95`,
/// `trials`, `f_t_hz` are a contract).
#[derive(Debug, Clone, Serialize)]
pub struct ScanJson<'a> {
    pub name: &'a str,
    pub results: &'a [FrequencyResult],
    pub f_t_hz: Option<f64>,
}

impl<'a> From<&'a ScanResult> for ScanJson<'a> {
    fn from(r: &'a ScanResult) -> Self {
        Self {
            name: &r.name,
            results: &r.results,
            f_t_hz: r.f_t_hz,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::file::parse_scan;
    use crate::rig::synthetic::PsychometricRig;

    const SCAN: &str = r#"
name = "synthetic"
frequencies_hz = [40, 80, 120, 140]

[a_l]
range_g = [0.70, 1.05]
perturb = { x_cm = 0.0, y_cm = 0.0, speed_m_per_s = 0.5 }

[a_c]
range_g = [0.80, 1.05]
"#;

    struct Synthetic;
    impl RigFactory for Synthetic {
        type Rig = PsychometricRig;
        fn limits(&self) -> Limits {
            Limits::lab()
        }
        fn make(&self, freq_hz: f64) -> Result<PsychometricRig, RigError> {
            Ok(PsychometricRig::paper_like(freq_hz as u64))
        }
    }

    #[derive(Default)]
    struct Recorder {
        trials: Mutex<Vec<TrialRecord>>,
        steps: AtomicUsize,
        /// Stop at the safe point after this many trials.
        stop_after: Option<usize>,
    }
    impl ScanObserver for Recorder {
        fn event(&self, e: &ScanEvent<'_>) {
            match e {
                ScanEvent::TrialOutcome(t) => self.trials.lock().unwrap().push((*t).clone()),
                ScanEvent::StepStarted { .. } => {
                    self.steps.fetch_add(1, Ordering::SeqCst);
                }
                _ => {}
            }
        }
        fn safe_point(&self) -> SafePoint {
            match self.stop_after {
                Some(n) if self.trials.lock().unwrap().len() >= n => SafePoint::Stop,
                _ => SafePoint::Continue,
            }
        }
    }

    fn plan() -> ScanPlan {
        ScanPlan::from_file(&parse_scan(SCAN, Path::new("s.toml")).unwrap()).unwrap()
    }

    #[test]
    fn with_a_rig_per_threshold_the_result_does_not_depend_on_the_workers() {
        let run = |workers, rig_per_threshold| {
            let opts = ScanOptions {
                workers,
                rig_per_threshold,
                ..Default::default()
            };
            run_scan(&plan(), &Synthetic, &Quiet, &opts).unwrap()
        };
        let one = run(1, true);
        assert_eq!(one, run(2, true));
        assert_eq!(one, run(3, true));
        // One rig per frequency is a different (equally valid) draw of the trials.
        assert_eq!(run(1, false), run(2, false));
    }

    #[test]
    fn scan_finds_the_synthetic_thresholds_and_f_t() {
        let obs = Recorder::default();
        let opts = ScanOptions {
            workers: 2,
            ..Default::default()
        };
        let r = run_scan(&plan(), &Synthetic, &obs, &opts).unwrap();
        let freqs: Vec<f64> = r.results.iter().map(|x| x.freq_hz).collect();
        assert_eq!(freqs, vec![40.0, 80.0, 120.0, 140.0]);
        // paper_like: a_l = 0.88 + 0.0015 (f − 80), a_c = 0.94: they meet at 120 Hz.
        for x in &r.results {
            // Above a_c an a_l trial melts by itself: the measured a_l cannot exceed a_c.
            let a_l = (0.88 + 0.0015 * (x.freq_hz - 80.0)).min(0.94);
            assert!((x.a_l.estimate - a_l).abs() < 0.01, "{x:?}");
            assert!((x.a_c.estimate - 0.94).abs() < 0.01, "{x:?}");
            assert_eq!(x.a_l.trials, x.a_l.trial_log.len());
        }
        // The intervals (±≈0.005 g each) meet ≈ 0.01 g before the true crossing at 120 Hz.
        let ft = r.f_t_hz.unwrap();
        assert!((100.0..125.0).contains(&ft), "{ft}");
        let n: usize = r.results.iter().map(|x| x.a_l.trials + x.a_c.trials).sum();
        assert_eq!(obs.trials.lock().unwrap().len(), n);
        assert!(obs.steps.load(Ordering::SeqCst) >= 4 * n);

        let json = serde_json::to_value(ScanJson::from(&r)).unwrap();
        let first = &json["results"][0];
        assert_eq!(first["freq_hz"], 40.0);
        assert!(first["a_l"]["estimate"].is_f64());
        assert_eq!(first["a_c"]["ci95"].as_array().unwrap().len(), 2);
        assert!(first["a_c"]["trials"].is_u64());
        assert!(json["f_t_hz"].is_f64());
        let csv = to_csv(&r);
        assert_eq!(csv.lines().count(), 5);
        let svg = phase_diagram_svg(&r, "test").unwrap();
        assert!(svg.starts_with("<svg") && svg.contains("f (Hz)"));
    }

    #[test]
    fn stopped_scan_resumes_without_redoing_finished_trials() {
        let stopper = Recorder {
            stop_after: Some(7),
            ..Default::default()
        };
        let one = ScanOptions::default();
        let e = run_scan(&plan(), &Synthetic, &stopper, &one).unwrap_err();
        assert!(matches!(e, ScanError::Stopped));
        let done = stopper.trials.lock().unwrap().clone();
        assert_eq!(done.len(), 7);

        // Resume: the remaining trials only; and the result equals an uninterrupted scan's
        // only if the rig draws the same outcomes — so check the bookkeeping instead.
        let rest = Recorder::default();
        let opts = ScanOptions {
            workers: 1,
            finished: done.clone(),
            rig_per_threshold: false,
        };
        let r = run_scan(&plan(), &Synthetic, &rest, &opts).unwrap();
        let total: usize = r.results.iter().map(|x| x.a_l.trials + x.a_c.trials).sum();
        let new = rest.trials.lock().unwrap();
        assert_eq!(total, done.len() + new.len());
        // The first frequency's first trials are exactly the journaled ones.
        let a_c40: Vec<f64> = r.results[0]
            .a_c
            .trial_log
            .iter()
            .map(|t| t.accel_g)
            .collect();
        let journaled: Vec<f64> = done
            .iter()
            .filter(|t| t.kind == TrialKind::ACTrial && t.freq_hz == 40.0)
            .filter_map(|t| t.accel_g)
            .collect();
        assert_eq!(&a_c40[..journaled.len()], &journaled[..]);
        assert!(new.iter().all(|t| {
            !done
                .iter()
                .any(|d| d.freq_hz == t.freq_hz && d.kind == t.kind && d.index == t.index)
        }));
    }

    #[test]
    fn over_limit_scan_is_refused_before_any_rig_exists() {
        struct Weak;
        impl RigFactory for Weak {
            type Rig = PsychometricRig;
            fn limits(&self) -> Limits {
                Limits {
                    max_accel_g: 1.0,
                    ..Limits::lab()
                }
            }
            fn make(&self, _f: f64) -> Result<PsychometricRig, RigError> {
                panic!("no rig may be made for a refused scan")
            }
        }
        let e = run_scan(&plan(), &Weak, &Quiet, &ScanOptions::default()).unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("step 1 (quench)"), "{msg}");
        assert!(msg.contains("field `quench.accel_g`"), "{msg}");
    }

    #[test]
    fn ramp_first_guesses_narrow_the_prior() {
        let text = format!("{SCAN}\n[first_guess]\nhalf_width_g = 0.05\n");
        let plan = ScanPlan::from_file(&parse_scan(&text, Path::new("s.toml")).unwrap()).unwrap();
        let plan = ScanPlan {
            frequencies_hz: vec![80.0],
            ..plan
        };
        let r = run_scan(&plan, &Synthetic, &Quiet, &ScanOptions::default()).unwrap();
        let fg = r.results[0].first_guess.clone().unwrap();
        // The up-ramp melts a few hundredths above a_c = 0.94 (melt delay × ramp rate).
        let up = fg.a_c_g.unwrap();
        assert!((0.93..1.0).contains(&up), "{fg:?}");
        assert!((r.results[0].a_c.estimate - 0.94).abs() < 0.01);
    }

    #[test]
    fn transition_frequency_interpolates_the_closing_band() {
        let est = |x: f64| ThresholdEstimate {
            estimate: x,
            ci95: [x - 0.005, x + 0.005],
            trials: 1,
            converged: true,
            at_range_edge: false,
            trial_log: vec![],
        };
        let fr = |f: f64, l: f64, c: f64| FrequencyResult {
            freq_hz: f,
            a_l: est(l),
            a_c: est(c),
            first_guess: None,
            rig_time_s: 0.0,
            a_l_truth: None,
            a_c_truth: None,
        };
        let r = vec![
            fr(80.0, 0.88, 0.94),
            fr(100.0, 0.90, 0.93),
            fr(120.0, 0.95, 0.93),
        ];
        // Resolved gap 0.02 at 100 Hz, −0.03 at 120 Hz → 108 Hz.
        assert!((transition_frequency(&r).unwrap() - 108.0).abs() < 1e-9);
        assert_eq!(transition_frequency(&r[..2]), None);
    }
}
