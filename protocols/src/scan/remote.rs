//! Trials that run somewhere else than on this process's rigs (a cluster): a
//! [`TrialExecutor`] runs each round's trials at once, with [`RoundHooks`] for the safe point
//! and the journal.

use std::sync::atomic::{AtomicBool, Ordering};

use super::lane::{Lane, LaneMaker};
use super::observer::{SafePoint, ScanEvent, ScanObserver};
use super::plan::ScanPlan;
use super::trial::{ScanError, TrialRecord, TrialSpec};
use crate::steps::Limits;

/// What a [`TrialExecutor`] is given with a round.
pub struct RoundHooks<'a> {
    /// Asked before each trial starts (the safe point): `false` = start no more trials, finish
    /// or cancel the started ones and return [`ScanError::Stopped`].
    pub go_on: &'a (dyn Fn() -> bool + Sync),
    /// Every finished trial, as it comes in (the journal).
    pub finished: &'a (dyn Fn(&TrialRecord) + Sync),
}

/// Runs a scan's trials somewhere else than on this process's rigs (a cluster): each trial
/// from its [`TrialSpec`] and the plan, on a rig of its own.
/// [`run_scan_on`](super::run_scan_on) uses it.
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

/// Lanes whose trials a [`TrialExecutor`] runs.
pub(super) struct RemoteLanes<'a, E: TrialExecutor + ?Sized, O: ScanObserver + ?Sized> {
    pub(super) plan: &'a ScanPlan,
    pub(super) executor: &'a E,
    pub(super) observer: &'a O,
    pub(super) stop: &'a AtomicBool,
}

pub(super) struct RemoteLane<'a, E: TrialExecutor + ?Sized, O: ScanObserver + ?Sized> {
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
