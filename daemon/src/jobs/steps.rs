//! `[steps]`: a list of steps (quench / set Γ / wait / perturb / drive off) run `trials` times
//! on the instrument rig ([`crate::rig::serial::SerialRig`]); every trial ends with the drive
//! off, and its record says how well the last set point was held.

use serde::{Deserialize, Serialize};
use serde_json::{Value, json};
use shaker_protocols::step_runner;
use shaker_protocols::steps::{self, Step};

use crate::rig::instruments::serial_shaker;
use crate::rig::limits::daemon_limits;
use crate::rig::serial::SerialRig;
use crate::service::config::{BackendConfig, SafetyConfig};
use crate::service::job::Job;
use crate::service::run_ctx::{JobError, RunCtx};
use crate::service::types::Event;

/// `[steps]`: a list of steps run `trials` times on the instrument rig.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StepsProtocol {
    #[serde(default = "one")]
    pub trials: usize,
    /// The steps of one trial (`[[steps.sequence]]` tables with `step = "quench"`, ...).
    pub sequence: Vec<Step>,
}

fn one() -> usize {
    1
}

impl StepsProtocol {
    pub fn check_limits(&self, max_gamma_g: f64) -> Result<(), String> {
        if self.trials == 0 {
            return Err("steps.trials = 0: must be ≥ 1".into());
        }
        steps::check_steps(&self.sequence, &daemon_limits(max_gamma_g), "steps: ")
            .map_err(|e| e.to_string())
    }

    /// Runs (or resumes) the trials on the serial backend; every trial ends with the drive off.
    fn run_trials(&self, ctx: &mut RunCtx) -> Result<Value, JobError> {
        let BackendConfig::Serial(cfg) = ctx.config.backend.clone() else {
            return Err(JobError::Failed(
                "a [steps] protocol needs the serial backend ([backend] kind = \"serial\")".into(),
            ));
        };
        let sh = serial_shaker(&ctx.guard_maker(), &cfg)?;
        let mut rig = SerialRig::for_run(sh, &cfg, ctx.config.safety.max_gamma_g, &ctx.sink)
            .map_err(|e| JobError::Failed(e.to_string()))?;
        let start = ctx.finished().len();
        for trial in start..self.trials {
            if let Err(e) = ctx.safe_point() {
                let _ = rig.shutdown();
                return Err(e);
            }
            ctx.trial_started(trial, json!({"steps": self.sequence.len()}))?;
            rig.holds.clear();
            let kicks0 = rig.kicks;
            let sink = ctx.sink.clone();
            let uid = ctx.uid.clone();
            let result = step_runner::execute_with(&mut rig, &self.sequence, &mut |i, s| {
                sink.event(Event::Step {
                    uid: uid.clone(),
                    step: format!("{i}:{}", s.name()),
                    trial: Some(trial),
                });
            });
            let off = rig.shutdown();
            match (result, off) {
                (Ok(ex), Ok(())) => {
                    let rec = trial_record(trial, &rig, ex.duration_s, rig.kicks - kicks0);
                    ctx.trial_finished(trial, rec, Some(self.trials))?;
                }
                (Ok(_), Err(off)) => return Err(JobError::Failed(format!("trial {trial}: {off}"))),
                (Err(e), off) => {
                    let off = off.err().map(|o| format!("; {o}")).unwrap_or_default();
                    return Err(match rig.stopped() {
                        Some(s) => JobError::Stopped(s.clone()),
                        None => JobError::Failed(format!(
                            "trial {trial}: {e}{off} (links: {})",
                            rig.link_stats()
                        )),
                    });
                }
            }
        }
        Ok(json!({"kind": "steps", "trials": ctx.finished()}))
    }
}

/// The trial's record: how well the last set point of the trial was held (measured by the
/// lock-in, over the updates at which the loop was holding it: the loop check, the ramp and the
/// settling into the band are not a hold), the kicks, and what the serial links had to do.
fn trial_record(trial: usize, rig: &SerialRig, duration_s: f64, kicks: u32) -> Value {
    let last = rig.holds.last().map_or(0.0, |h| h.target_g);
    let held: Vec<f64> = rig
        .holds
        .iter()
        .filter(|h| h.target_g == last && h.holding)
        .map(|h| h.measured_g)
        .collect();
    let errs: Vec<f64> = held.iter().map(|a| (a - last) / last).collect();
    let n = errs.len().max(1) as f64;
    let rms = (errs.iter().map(|e| e * e).sum::<f64>() / n).sqrt();
    let max = errs.iter().fold(0.0f64, |m, e| m.max(e.abs()));
    json!({
        "trial": trial,
        "duration_s": duration_s,
        "kicks": kicks,
        "hold_gamma_g": last,
        "hold_measured_g": held,
        "hold_updates": errs.len(),
        "gamma_rms_error_pct": 100.0 * rms,
        "gamma_max_error_pct": 100.0 * max,
        "links": rig.link_stats(),
    })
}

impl Job for StepsProtocol {
    fn kind(&self) -> &'static str {
        "steps"
    }
    fn check_limits(&self, safety: &SafetyConfig) -> Result<(), String> {
        StepsProtocol::check_limits(self, safety.max_gamma_g)
    }
    fn total_trials(&self) -> Option<usize> {
        Some(self.trials)
    }
    fn run(&self, ctx: &mut RunCtx) -> Result<Value, JobError> {
        self.run_trials(ctx)
    }
}
