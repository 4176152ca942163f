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
    /// CPU time the trial took on the thread that ran it, s (what a trial costs a core whatever
    /// else the machine does; absent where the platform does not say, and in older journals).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cpu_s: Option<f64>,
    /// The simulator's ground truth's verdict beside a camera decision (see
    /// [`crate::truth_check`]); absent when the truth decided or on a physical rig.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub truth_positive: Option<bool>,
    /// The observation's samples (what an early-decision rule is calibrated on and replayed
    /// against); absent for ramps and in journals written before it was recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trace: Option<crate::steps::ObservationTrace>,
}

/// CPU time of the calling thread, s (a trial runs on one thread: its rig, layer and camera).
#[cfg(unix)]
fn thread_cpu_s() -> Option<f64> {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec through the valid pointer it is given.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    (rc == 0).then_some(ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9)
}

#[cfg(not(unix))]
fn thread_cpu_s() -> Option<f64> {
    None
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
    let cpu0 = thread_cpu_s();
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
        cpu_s: cpu0.zip(thread_cpu_s()).map(|(a, b)| b - a),
        truth_positive,
        trace: ex.trace,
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
    fn journal_lines_with_and_without_a_trace_read_back() {
        // A line as journals wrote it before traces were recorded.
        let old = r#"{"accel_g":0.824,"early":true,"freq_hz":120.0,"index":0,"kind":"a_l_trial","positive":false,"rig_time_s":94.1,"truth_positive":false,"wall_s":846.3}"#;
        let rec: TrialRecord = serde_json::from_str(old).unwrap();
        assert!(rec.trace.is_none() && rec.truth_positive == Some(false));
        let mut with = rec.clone();
        with.trace = Some(crate::steps::ObservationTrace {
            elapsed_s: vec![0.5, 1.0],
            moving_fraction: vec![0.001234, 0.0],
            all_asleep: vec![false, true],
            decided_index: 1,
            ..Default::default()
        });
        let line = serde_json::to_string(&with).unwrap();
        assert!(
            line.contains(r#""moving_fraction":[0.001234,0.0]"#),
            "{line}"
        );
        let back: TrialRecord = serde_json::from_str(&line).unwrap();
        assert_eq!(back, with);
        // Unmeasured series stay out of the line.
        assert!(
            !line.contains("gas_cover") && !line.contains("truth_moving"),
            "{line}"
        );
    }

    #[cfg(unix)]
    #[test]
    fn the_thread_clock_counts_this_threads_work_and_not_anothers() {
        fn spin(s: f64) -> u64 {
            let t = std::time::Instant::now();
            let mut x = 0u64;
            while t.elapsed().as_secs_f64() < s {
                x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
            }
            x
        }
        let a = thread_cpu_s().unwrap();
        // Another thread busy for 0.3 s while this one waits for it.
        std::thread::spawn(|| spin(0.3)).join().unwrap();
        let waited = thread_cpu_s().unwrap() - a;
        spin(0.2);
        let worked = thread_cpu_s().unwrap() - a - waited;
        // Busy-spinning for 0.2 s of wall time takes at most 0.2 s of this thread's CPU, and
        // most of it unless the machine is starved; waiting for the other thread takes ~none.
        assert!(waited < 0.05, "{waited} s counted while waiting");
        assert!(worked <= 0.2 + 0.01, "{worked} s in 0.2 s of wall time");
        assert!(worked > 0.02, "{worked} s counted for 0.2 s of spinning");
    }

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
