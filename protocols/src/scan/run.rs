//! Running a scan: the searches of every frequency on worker threads, each trial journaled.
//!
//! [`run_scan`] checks every step of every trial against the rig's limits before anything
//! moves, then for each frequency runs the a_c and the a_l search (each after its optional
//! ramp first guess), on `workers` threads (one rig per frequency, or per search with
//! [`ScanOptions::rig_per_threshold`], made by a [`RigFactory`]; highest frequency first). An
//! observer ([`ScanObserver`]) sees every step start, every trial outcome and every result,
//! and is asked at a safe point before each trial whether to go on (the daemon pauses there: a
//! quench or a perturbation is never replayed). Finished trials handed back in
//! [`ScanOptions::finished`] are not run again: the searches are rebuilt from them.
//!
//! A search runs in rounds of `search.trials_per_round` trials placed from one posterior
//! ([`ThresholdSearch::next_round_g`]); a round's trials run at once, each on a rig of its own
//! ([`RigFactory::make_slot`]), or, with [`run_scan_on`], wherever a [`TrialExecutor`] runs
//! them (a Slurm cluster).

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use serde::{Deserialize, Serialize};

use super::plan::{PlanError, ScanPlan, TrialKind};
use super::report::{FirstGuess, FrequencyResult, ScanResult, transition_frequency};
use crate::executor::execute_with;
use crate::rig::{Rig, RigError};
use crate::search::{SearchError, ThresholdEstimate, ThresholdSearch, Trial};
use crate::steps::{Limits, Step};
use crate::truth_check::TruthComparison;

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
    #[error("trial executor: {0}")]
    Executor(String),
}

/// Makes one rig per frequency (each worker thread owns its rig), and for a search that runs
/// k trials a round at once, the rigs of the other slots.
pub trait RigFactory: Sync {
    type Rig: Rig + Send;
    /// The limits every rig from this factory enforces.
    fn limits(&self) -> Limits;
    fn make(&self, freq_hz: f64) -> Result<Self::Rig, RigError>;
    /// Rigs one search may run trials on at once: a round's trial of slot s runs on rig
    /// s mod this, after the earlier slots of that rig. 1 (the default): one physical rig,
    /// a round's trials one after another.
    fn rigs_per_search(&self) -> usize {
        1
    }
    /// The rig of slot `slot` ≥ 1 at a frequency, independent of the others (a seed of its
    /// own); slot 0's is [`RigFactory::make`].
    fn make_slot(&self, freq_hz: f64, slot: usize) -> Result<Self::Rig, RigError> {
        let _ = slot;
        self.make(freq_hz)
    }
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

/// One trial to run: its search (frequency and kind), its index there, its Γ (`None`: a ramp,
/// which measures a Γ) and its place in its round.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrialSpec {
    pub freq_hz: f64,
    pub kind: TrialKind,
    /// 0-based index among this frequency's trials of this kind.
    pub index: usize,
    pub accel_g: Option<f64>,
    /// Place in its round (0 … k − 1): which of the search's rigs runs it.
    pub slot: usize,
}

/// Runs one trial's steps on `rig` (`on_step` sees each step start) and makes its record. On a
/// rig fault the drive is switched off (best effort) before the error returns.
pub fn run_trial_steps<R: Rig + ?Sized>(
    rig: &mut R,
    plan: &ScanPlan,
    spec: &TrialSpec,
    on_step: &mut dyn FnMut(usize, &Step),
) -> Result<TrialRecord, ScanError> {
    let freq_hz = spec.freq_hz;
    let steps = plan
        .trial_steps(spec.kind, freq_hz, spec.accel_g)
        .ok_or_else(|| {
            ScanError::Refused(PlanError {
                field: None,
                message: format!(
                    "no steps for a {:?} without a Γ or a first guess",
                    spec.kind
                ),
            })
        })?;
    let wall = std::time::Instant::now();
    let ex = match execute_with(rig, &steps, on_step) {
        Ok(ex) => ex,
        Err(source) => {
            // Safety first: whatever failed, the drive goes to 0 (best effort).
            let _ = rig.drive_off();
            return Err(ScanError::Rig { freq_hz, source });
        }
    };
    let (accel_g, positive, early, truth_positive) = match spec.kind {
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
            (spec.accel_g, v.positive, v.early, v.truth_positive)
        }
    };
    Ok(TrialRecord {
        freq_hz,
        kind: spec.kind,
        index: spec.index,
        accel_g,
        positive,
        early,
        rig_time_s: ex.duration_s,
        wall_s: Some(wall.elapsed().as_secs_f64()),
        truth_positive,
    })
}

/// What a [`TrialExecutor`] is given with a round.
pub struct RoundHooks<'a> {
    /// Asked before each trial starts (the safe point): `false` = start no more trials, finish
    /// or cancel the started ones and return [`ScanError::Stopped`].
    pub go_on: &'a (dyn Fn() -> bool + Sync),
    /// Every finished trial, as it comes in (the journal).
    pub finished: &'a (dyn Fn(&TrialRecord) + Sync),
}

/// Runs a scan's trials somewhere else than on this process's rigs (a cluster): each trial
/// from its [`TrialSpec`] and the plan, on a rig of its own. [`run_scan_on`] uses it.
pub trait TrialExecutor: Sync {
    /// The limits every trial is checked against before anything runs.
    fn limits(&self) -> Limits;
    /// Runs the trials of one round at once; returns their records in the order given.
    fn run_round(
        &self,
        plan: &ScanPlan,
        trials: &[TrialSpec],
        hooks: &RoundHooks<'_>,
    ) -> Result<Vec<TrialRecord>, ScanError>;
}

/// Where the trials of one unit of work (a frequency, or one threshold of it) run.
trait Lane {
    /// Runs a round's trials (each reported to the observer as it finishes); returns them in
    /// order.
    fn run_round(&mut self, trials: &[TrialSpec]) -> Result<Vec<TrialRecord>, ScanError>;
    /// Rig time this lane's trials have taken so far, s.
    fn rig_time_s(&self) -> f64;
}

trait LaneMaker: Sync {
    type Lane: Lane;
    fn lane(&self) -> Self::Lane;
}

/// Lanes on rigs made here by a [`RigFactory`].
struct LocalLanes<'a, F: RigFactory, O: ScanObserver + ?Sized> {
    plan: &'a ScanPlan,
    factory: &'a F,
    observer: &'a O,
    stop: &'a AtomicBool,
}

impl<'a, F: RigFactory, O: ScanObserver + ?Sized> LaneMaker for LocalLanes<'a, F, O> {
    type Lane = LocalLane<'a, F, O>;
    fn lane(&self) -> Self::Lane {
        LocalLane {
            plan: self.plan,
            factory: self.factory,
            observer: self.observer,
            stop: self.stop,
            rigs: Vec::new(),
        }
    }
}

/// A unit's rigs: rig `s` runs the round's trials of slot `s` (modulo the rigs the factory
/// allows a search), so which rig ran which trial does not depend on the thread count.
struct LocalLane<'a, F: RigFactory, O: ScanObserver + ?Sized> {
    plan: &'a ScanPlan,
    factory: &'a F,
    observer: &'a O,
    stop: &'a AtomicBool,
    /// Made lazily, so a fully journaled unit costs no rig at all.
    rigs: Vec<Option<F::Rig>>,
}

/// One trial on `rig`, after asking the safe point; the outcome goes to the observer.
fn local_trial<R: Rig + ?Sized, O: ScanObserver + ?Sized>(
    rig: &mut R,
    plan: &ScanPlan,
    observer: &O,
    stop: &AtomicBool,
    spec: &TrialSpec,
) -> Result<TrialRecord, ScanError> {
    if stop.load(Ordering::SeqCst) || observer.safe_point() == SafePoint::Stop {
        stop.store(true, Ordering::SeqCst);
        return Err(ScanError::Stopped);
    }
    let (freq_hz, kind, index) = (spec.freq_hz, spec.kind, spec.index);
    let rec = run_trial_steps(rig, plan, spec, &mut |step_index, step| {
        observer.event(&ScanEvent::StepStarted {
            freq_hz,
            kind,
            index,
            step_index,
            step,
        })
    })?;
    observer.event(&ScanEvent::TrialOutcome(&rec));
    Ok(rec)
}

/// The first real error of a set of results, else "stopped" if any stopped.
fn first_error(errors: impl IntoIterator<Item = ScanError>) -> Option<ScanError> {
    let mut first = None;
    for e in errors {
        match e {
            ScanError::Stopped => {
                first.get_or_insert(ScanError::Stopped);
            }
            e => {
                if matches!(first, None | Some(ScanError::Stopped)) {
                    first = Some(e);
                }
            }
        }
    }
    first
}

impl<F: RigFactory, O: ScanObserver + ?Sized> LocalLane<'_, F, O> {
    fn rig(&mut self, r: usize, freq_hz: f64) -> Result<&mut F::Rig, ScanError> {
        if self.rigs.len() <= r {
            self.rigs.resize_with(r + 1, || None);
        }
        if self.rigs[r].is_none() {
            let made = if r == 0 {
                self.factory.make(freq_hz)
            } else {
                self.factory.make_slot(freq_hz, r)
            };
            self.rigs[r] = Some(made.map_err(|source| ScanError::Rig { freq_hz, source })?);
        }
        self.rigs[r].as_mut().ok_or(ScanError::Stopped)
    }
}

impl<F: RigFactory, O: ScanObserver + ?Sized> Lane for LocalLane<'_, F, O> {
    fn run_round(&mut self, trials: &[TrialSpec]) -> Result<Vec<TrialRecord>, ScanError> {
        let per_search = self.factory.rigs_per_search().max(1);
        let rig_of = |t: &TrialSpec| t.slot % per_search;
        let (plan, observer, stop) = (self.plan, self.observer, self.stop);
        let used: std::collections::BTreeSet<usize> = trials.iter().map(rig_of).collect();
        if used.len() <= 1 {
            // One rig: the trials one after another (the sequential search's only case).
            let mut out = Vec::with_capacity(trials.len());
            for t in trials {
                let rig = self.rig(rig_of(t), t.freq_hz)?;
                out.push(local_trial(rig, plan, observer, stop, t)?);
            }
            return Ok(out);
        }
        for &r in &used {
            self.rig(r, trials[0].freq_hz)?;
        }
        // Each rig on a thread of its own, running its slots in order.
        let mut results: Vec<Option<Result<TrialRecord, ScanError>>> =
            (0..trials.len()).map(|_| None).collect();
        std::thread::scope(|s| {
            let handles: Vec<_> = self
                .rigs
                .iter_mut()
                .enumerate()
                .filter_map(|(r, rig)| Some((r, rig.as_mut()?)))
                .filter(|(r, _)| used.contains(r))
                .map(|(r, rig)| {
                    s.spawn(move || {
                        let mut done = Vec::new();
                        for (i, t) in trials.iter().enumerate().filter(|(_, t)| rig_of(t) == r) {
                            let res = local_trial(rig, plan, observer, stop, t);
                            let failed = res.is_err();
                            done.push((i, res));
                            if failed {
                                stop.store(true, Ordering::SeqCst);
                                break;
                            }
                        }
                        done
                    })
                })
                .collect();
            for h in handles {
                match h.join() {
                    Ok(done) => {
                        for (i, res) in done {
                            results[i] = Some(res);
                        }
                    }
                    Err(_) => {
                        stop.store(true, Ordering::SeqCst);
                    }
                }
            }
        });
        let mut out = Vec::with_capacity(trials.len());
        let mut errors = Vec::new();
        for r in results {
            match r {
                Some(Ok(rec)) => out.push(rec),
                Some(Err(e)) => errors.push(e),
                None => errors.push(ScanError::Stopped),
            }
        }
        match first_error(errors) {
            Some(e) => Err(e),
            None => Ok(out),
        }
    }

    fn rig_time_s(&self) -> f64 {
        self.rigs.iter().flatten().fold(0.0, |t, r| t + r.time_s())
    }
}

/// Lanes whose trials a [`TrialExecutor`] runs.
struct RemoteLanes<'a, E: TrialExecutor + ?Sized, O: ScanObserver + ?Sized> {
    plan: &'a ScanPlan,
    executor: &'a E,
    observer: &'a O,
    stop: &'a AtomicBool,
}

struct RemoteLane<'a, E: TrialExecutor + ?Sized, O: ScanObserver + ?Sized> {
    lanes: &'a RemoteLanes<'a, E, O>,
    spent_s: f64,
}

impl<'a, E: TrialExecutor + ?Sized, O: ScanObserver + ?Sized> LaneMaker
    for &'a RemoteLanes<'a, E, O>
{
    type Lane = RemoteLane<'a, E, O>;
    fn lane(&self) -> Self::Lane {
        RemoteLane {
            lanes: self,
            spent_s: 0.0,
        }
    }
}

impl<E: TrialExecutor + ?Sized, O: ScanObserver + ?Sized> Lane for RemoteLane<'_, E, O> {
    fn run_round(&mut self, trials: &[TrialSpec]) -> Result<Vec<TrialRecord>, ScanError> {
        let l = self.lanes;
        let go_on = || {
            let ok =
                !l.stop.load(Ordering::SeqCst) && l.observer.safe_point() == SafePoint::Continue;
            if !ok {
                l.stop.store(true, Ordering::SeqCst);
            }
            ok
        };
        let finished = |rec: &TrialRecord| l.observer.event(&ScanEvent::TrialOutcome(rec));
        let hooks = RoundHooks {
            go_on: &go_on,
            finished: &finished,
        };
        let recs = l
            .executor
            .run_round(l.plan, trials, &hooks)
            .inspect_err(|_| {
                l.stop.store(true, Ordering::SeqCst);
            })?;
        if recs.len() != trials.len() {
            return Err(ScanError::Executor(format!(
                "{} records for a round of {} trials",
                recs.len(),
                trials.len()
            )));
        }
        self.spent_s += recs.iter().map(|r| r.rig_time_s).sum::<f64>();
        Ok(recs)
    }

    fn rig_time_s(&self) -> f64 {
        self.spent_s
    }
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

struct Worker<'a> {
    plan: &'a ScanPlan,
    finished: &'a [TrialRecord],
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
    fn unit(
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

/// Runs a scan on rigs made here: checks all steps against `factory.limits()` first (refusing
/// with the step named), then measures a_l and a_c at every frequency.
pub fn run_scan<F: RigFactory, O: ScanObserver + ?Sized>(
    plan: &ScanPlan,
    factory: &F,
    observer: &O,
    options: &ScanOptions,
) -> Result<ScanResult, ScanError> {
    plan.check(&factory.limits()).map_err(ScanError::Refused)?;
    let stop = AtomicBool::new(false);
    let lanes = LocalLanes {
        plan,
        factory,
        observer,
        stop: &stop,
    };
    run_units(plan, &lanes, observer, options, &stop)
}

/// Runs a scan whose trials `executor` runs (a cluster): the same searches, rounds and journal
/// as [`run_scan`]; each round's trials go to the executor at once.
pub fn run_scan_on<E: TrialExecutor + ?Sized, O: ScanObserver + ?Sized>(
    plan: &ScanPlan,
    executor: &E,
    observer: &O,
    options: &ScanOptions,
) -> Result<ScanResult, ScanError> {
    plan.check(&executor.limits()).map_err(ScanError::Refused)?;
    let stop = AtomicBool::new(false);
    let lanes = RemoteLanes {
        plan,
        executor,
        observer,
        stop: &stop,
    };
    run_units(plan, &&lanes, observer, options, &stop)
}

fn run_units<M: LaneMaker, O: ScanObserver + ?Sized>(
    plan: &ScanPlan,
    lanes: &M,
    observer: &O,
    options: &ScanOptions,
    stop: &AtomicBool,
) -> Result<ScanResult, ScanError> {
    let worker = Worker {
        plan,
        finished: &options.finished,
    };
    let n = plan.frequencies_hz.len();
    // Units of work, each on a lane (rigs) of its own: each frequency, or each threshold of
    // each frequency; highest frequency first (the costliest trials: thresholds nearest 1 g),
    // so the last unit to start is a cheap one and the workers finish together. The order does
    // not change any result: a unit's rigs depend only on the frequency.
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
            let mut lane = lanes.lane();
            for &kind in kinds {
                let r = worker.unit(&mut lane, plan.frequencies_hz[i], kind);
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
    let mut errors = Vec::new();
    for (i, pair) in slots.into_iter().enumerate() {
        let mut done = Vec::with_capacity(2);
        for r in pair.into_iter().flatten() {
            match r {
                Ok(u) => done.push(u),
                // A real fault outranks the "stopped" of the workers it stopped.
                Err(e) => errors.push(e),
            }
        }
        if let [c, l] = &done[..] {
            results.push(frequency_result(plan.frequencies_hz[i], c, l));
        }
    }
    if let Some(e) = first_error(errors) {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::file::parse_scan;
    use crate::rig::synthetic::PsychometricRig;
    use crate::scan::report::{ScanJson, phase_diagram_svg, to_csv};
    use std::path::Path;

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
        fn rigs_per_search(&self) -> usize {
            usize::MAX
        }
        fn make_slot(&self, freq_hz: f64, slot: usize) -> Result<PsychometricRig, RigError> {
            Ok(PsychometricRig::paper_like(
                freq_hz as u64 + 1000 * slot as u64,
            ))
        }
    }

    /// Runs every trial on a fresh rig seeded by the trial alone, as a cluster job does.
    struct FreshRigPerTrial {
        rounds: AtomicUsize,
    }
    impl TrialExecutor for FreshRigPerTrial {
        fn limits(&self) -> Limits {
            Limits::lab()
        }
        fn run_round(
            &self,
            plan: &ScanPlan,
            trials: &[TrialSpec],
            hooks: &RoundHooks<'_>,
        ) -> Result<Vec<TrialRecord>, ScanError> {
            self.rounds.fetch_add(1, Ordering::SeqCst);
            let mut out = Vec::new();
            for t in trials {
                if !(hooks.go_on)() {
                    return Err(ScanError::Stopped);
                }
                let seed = t.freq_hz as u64 * 7919 + t.index as u64 * 2 + t.kind as u64;
                let mut rig = PsychometricRig::paper_like(seed);
                let rec = run_trial_steps(&mut rig, plan, t, &mut |_, _| {})?;
                (hooks.finished)(&rec);
                out.push(rec);
            }
            Ok(out)
        }
    }

    fn batched_plan(k: usize) -> ScanPlan {
        let mut p = plan();
        p.search.trials_per_round = k;
        p.search.max_trials = 200;
        p
    }

    #[test]
    fn a_batched_scan_finds_the_thresholds_in_rounds_whatever_the_workers() {
        let run = |workers| {
            let opts = ScanOptions {
                workers,
                rig_per_threshold: true,
                ..Default::default()
            };
            run_scan(&batched_plan(8), &Synthetic, &Quiet, &opts).unwrap()
        };
        let r = run(1);
        assert_eq!(r, run(3));
        for x in &r.results {
            let a_l = (0.88 + 0.0015 * (x.freq_hz - 80.0)).min(0.94);
            assert!((x.a_l.estimate - a_l).abs() < 0.01, "{x:?}");
            assert!((x.a_c.estimate - 0.94).abs() < 0.01, "{x:?}");
            // Whole rounds of 8 (the cap of 200 is never reached).
            assert!(x.a_l.converged && x.a_l.trials % 8 == 0, "{x:?}");
        }
    }

    #[test]
    fn an_executor_runs_the_rounds_and_the_journal_resumes_a_stopped_batched_scan() {
        let exec = FreshRigPerTrial {
            rounds: AtomicUsize::new(0),
        };
        let plan = batched_plan(4);
        let full = run_scan_on(&plan, &exec, &Quiet, &ScanOptions::default()).unwrap();
        let trials: usize = full
            .results
            .iter()
            .map(|x| x.a_l.trials + x.a_c.trials)
            .sum();
        assert_eq!(exec.rounds.load(Ordering::SeqCst) * 4, trials);

        // Stop after 6 trials (in the middle of the second round), journal through JSON.
        let stopper = Recorder {
            stop_after: Some(6),
            ..Default::default()
        };
        let e = run_scan_on(&plan, &exec, &stopper, &ScanOptions::default()).unwrap_err();
        assert!(matches!(e, ScanError::Stopped), "{e}");
        let done: Vec<TrialRecord> = stopper
            .trials
            .lock()
            .unwrap()
            .iter()
            .map(|t| serde_json::from_str(&serde_json::to_string(t).unwrap()).unwrap())
            .collect();
        assert_eq!(done.len(), 6);
        let rest = Recorder::default();
        let opts = ScanOptions {
            finished: done.clone(),
            ..Default::default()
        };
        let resumed = run_scan_on(&plan, &exec, &rest, &opts).unwrap();
        // Each trial is a pure function of its spec here, so the resumed scan is the
        // uninterrupted one, and none of the journaled trials ran again.
        assert_eq!(resumed, full);
        let new = rest.trials.lock().unwrap();
        assert_eq!(done.len() + new.len(), trials);
        assert!(new.iter().all(|t| {
            !done
                .iter()
                .any(|d| (d.freq_hz, d.kind, d.index) == (t.freq_hz, t.kind, t.index))
        }));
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
        // What the journal hands back: the records after a trip through JSON lines.
        let done: Vec<TrialRecord> = done
            .iter()
            .map(|t| serde_json::to_string(t).unwrap())
            .map(|l| serde_json::from_str(&l).unwrap())
            .collect();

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
}
