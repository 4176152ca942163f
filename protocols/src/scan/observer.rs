//! What a scan tells its watcher ([`ScanEvent`]: every step start, trial outcome, frequency
//! result and the whole result) and the safe point between trials where the watcher may stop it
//! ([`ScanObserver`]; the daemon journals, reports progress and pauses through it).

use super::plan::TrialKind;
use super::report::{FrequencyResult, ScanResult};
use super::trial::TrialRecord;
use crate::steps::Step;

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
