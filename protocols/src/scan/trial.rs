//! One trial of a scan: what to run ([`TrialSpec`]), running its steps on a rig
//! ([`run_trial_steps`]: the drive goes to 0 on a rig fault) and what it leaves behind
//! ([`TrialRecord`], the line the daemon journals), with the errors that stop a scan
//! ([`ScanError`]).

use serde::{Deserialize, Serialize};

use super::plan::{PlanError, ScanPlan, TrialKind};
use crate::rig::{Rig, RigError};
use crate::search::SearchError;
use crate::step_runner::execute_with;
use crate::steps::Step;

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
    /// The rig's error is in the message and not a `source`: a caller that prints the chain
    /// (anyhow's `{:#}`) would give it twice.
    #[error("{freq_hz} Hz: rig: {error}")]
    Rig { freq_hz: f64, error: RigError },
    #[error("search: {0}")]
    Search(#[from] SearchError),
    #[error("stopped at a safe point")]
    Stopped,
    #[error("trial executor: {0}")]
    Executor(String),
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
        Err(error) => {
            // Safety first: whatever failed, the drive goes to 0 (best effort).
            let _ = rig.drive_off();
            return Err(ScanError::Rig { freq_hz, error });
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

/// The first real error of a set of results, else "stopped" if any stopped.
pub(super) fn first_error(errors: impl IntoIterator<Item = ScanError>) -> Option<ScanError> {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_rig_error_is_said_once_when_the_chain_is_printed() {
        let e = ScanError::Rig {
            freq_hz: 140.0,
            error: RigError::Simulation("bead layer stalled at t = 1 s".into()),
        };
        // What anyhow's `{:#}` prints: the message, then each source after ": ".
        let mut chain = e.to_string();
        let mut next = std::error::Error::source(&e);
        while let Some(s) = next {
            chain.push_str(&format!(": {s}"));
            next = s.source();
        }
        assert_eq!(
            chain,
            "140 Hz: rig: simulation: bead layer stalled at t = 1 s"
        );
    }
}
