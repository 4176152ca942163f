//! Trials on rigs made in this process by a [`RigFactory`]: a unit's rigs made lazily, rig `s`
//! running the round's trials of slot `s` (modulo the rigs the factory allows a search), each
//! rig on a thread of its own when a round uses several; the safe point asked before every trial.

use std::sync::atomic::{AtomicBool, Ordering};

use super::lane::{Lane, LaneMaker};
use super::observer::{SafePoint, ScanEvent, ScanObserver};
use super::plan::ScanPlan;
use super::trial::{ScanError, TrialRecord, TrialSpec, first_error, run_trial_steps};
use crate::rig::{Rig, RigError};
use crate::steps::Limits;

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

/// Lanes on rigs made here by a [`RigFactory`].
pub(super) struct LocalLanes<'a, F: RigFactory, O: ScanObserver + ?Sized> {
    pub(super) plan: &'a ScanPlan,
    pub(super) factory: &'a F,
    pub(super) observer: &'a O,
    pub(super) stop: &'a AtomicBool,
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
pub(super) struct LocalLane<'a, F: RigFactory, O: ScanObserver + ?Sized> {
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
            self.rigs[r] = Some(made.map_err(|error| ScanError::Rig { freq_hz, error })?);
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
