//! Scripts on a real [`Rig`]: each script step becomes a protocol [`Step`] (checked again by
//! [`check_steps`] against the rig's own limits, a third line of defence), and `find_a_l` /
//! `find_a_c` run the Psi search of [`crate::search`] with the scan's trial recipe.
//!
//! Coverage cannot be changed by a rig on its own: a backend made [`RigBackend::with_coverage`]
//! rebuilds its rig (the simulator: a new layer); without it `set_coverage` is refused as
//! unsupported (in the lab, it needs an operator).

use crate::rig::{Rig, RigError};
use crate::search::{PsiConfig, PsiSearch, ThresholdSearch, Trial};
use crate::steps::{self, Observable, OutcomeRule, PerturbKick, Quench, Step, check_steps};

use super::backend::{BackendError, Observation, StepBackend, StepOutcome, ThresholdEstimate};
use super::step::{Limits, ScriptStep};

/// How the searches' trials are made (the scan file's `[approach]`, `[a_l]`, `[a_c]`,
/// `[search]` settings).
#[derive(Debug, Clone, PartialEq)]
pub struct TrialRecipe {
    pub observable: Observable,
    pub sample_every_s: f64,
    pub approach_rate_g_per_s: f64,
    pub settle_s: f64,
    pub quench: Quench,
    pub kick: PerturbKick,
    pub a_l_rule: OutcomeRule,
    pub a_c_rule: OutcomeRule,
    pub ci95_width_g: f64,
    pub max_trials: usize,
    pub grid_step_g: f64,
}

impl Default for TrialRecipe {
    fn default() -> Self {
        TrialRecipe {
            observable: Observable::GroundTruth,
            sample_every_s: 0.5,
            approach_rate_g_per_s: 0.5,
            settle_s: 2.0,
            quench: Quench::paper(80.0),
            kick: PerturbKick {
                x_cm: 0.0,
                y_cm: 0.0,
                speed_m_per_s: 0.5,
            },
            a_l_rule: OutcomeRule::paper_a_l(),
            a_c_rule: OutcomeRule::paper_a_c(),
            ci95_width_g: 0.01,
            max_trials: 40,
            grid_step_g: 0.001,
        }
    }
}

type CoverageFn<R> = Box<dyn FnMut(f64) -> Result<R, RigError> + Send>;
type SafePointFn = Box<dyn FnMut() -> Result<(), BackendError> + Send>;

/// A search a script ran, with every trial (for the run's record).
#[derive(Debug, Clone, PartialEq)]
pub struct SearchRun {
    pub step: ScriptStep,
    pub estimate: crate::search::ThresholdEstimate,
}

/// A [`StepBackend`] over any [`Rig`].
pub struct RigBackend<R: Rig> {
    pub rig: R,
    pub recipe: TrialRecipe,
    /// Every search the script ran.
    pub searches: Vec<SearchRun>,
    /// The protocol steps sent to the rig, in order.
    pub rig_steps: Vec<Step>,
    freq_hz: Option<f64>,
    t0_s: f64,
    plate_radius_cm: f64,
    coverage: Option<CoverageFn<R>>,
    safe_point: Option<SafePointFn>,
}

impl<R: Rig> RigBackend<R> {
    pub fn new(rig: R, recipe: TrialRecipe) -> Self {
        let t0_s = rig.time_s();
        RigBackend {
            rig,
            recipe,
            searches: Vec::new(),
            rig_steps: Vec::new(),
            freq_hz: None,
            t0_s,
            plate_radius_cm: Limits::default().plate_radius_cm,
            coverage: None,
            safe_point: None,
        }
    }

    /// `set_coverage(c)` replaces the rig by `make(c)`.
    pub fn with_coverage(
        mut self,
        make: impl FnMut(f64) -> Result<R, RigError> + Send + 'static,
    ) -> Self {
        self.coverage = Some(Box::new(make));
        self
    }

    /// Called at every safe point (before each quench and each search trial): the daemon
    /// pauses by blocking in it and aborts by returning an error.
    pub fn with_safe_point(
        mut self,
        f: impl FnMut() -> Result<(), BackendError> + Send + 'static,
    ) -> Self {
        self.safe_point = Some(Box::new(f));
        self
    }

    /// The script limits this rig enforces (its protocol limits; plate and coverage from
    /// [`Limits::default`]).
    pub fn script_limits(&self) -> Limits {
        limits_from(&self.rig.limits())
    }

    fn run_steps(&mut self, list: &[Step]) -> Result<steps::Executed, BackendError> {
        // The rig's own check, on top of the script's: the steps must pass both.
        let lim = self.rig.limits();
        let mut ctx_list = Vec::with_capacity(list.len() + 1);
        if let Some(f) = self.freq_hz {
            // Gives a ramp the frequency context `check_steps` wants; Γ 0 is always allowed.
            ctx_list.push(Step::SetAccel {
                freq_hz: f,
                accel_g: 0.0,
                approach_rate_g_per_s: lim.max_ramp_rate_g_per_s,
            });
        }
        ctx_list.extend_from_slice(list);
        check_steps(&ctx_list, &lim, "script: ").map_err(|e| BackendError::Fault(e.to_string()))?;
        self.rig_steps.extend_from_slice(list);
        crate::step_runner::execute(&mut self.rig, list).map_err(rig_error)
    }

    fn search(&mut self, step: &ScriptStep) -> Result<ThresholdEstimate, BackendError> {
        let (freq_hz, lo_g, hi_g, upper) = match *step {
            ScriptStep::FindAL {
                freq_hz,
                lo_g,
                hi_g,
            } => (freq_hz, lo_g, hi_g, false),
            ScriptStep::FindAC {
                freq_hz,
                lo_g,
                hi_g,
            } => (freq_hz, lo_g, hi_g, true),
            _ => return Err(BackendError::Fault("not a search".into())),
        };
        let r = &self.recipe;
        let config = PsiConfig {
            grid_step_g: r.grid_step_g,
            ci95_width_g: r.ci95_width_g,
            max_trials: r.max_trials,
            ..PsiConfig::over([lo_g, hi_g])
        };
        let mut search = PsiSearch::new(config).map_err(|e| BackendError::Fault(e.to_string()))?;
        while let Some(accel_g) = search.next_accel_g() {
            if !search.trials().is_empty()
                && let Some(sp) = self.safe_point.as_mut()
            {
                sp()?;
            }
            let list = self.trial(freq_hz, accel_g, upper);
            let out = self.run_steps(&list)?;
            let positive = out.verdict.is_some_and(|v| v.positive);
            search.record(Trial { accel_g, positive });
        }
        self.freq_hz = Some(freq_hz);
        let estimate = search.estimate();
        let out = ThresholdEstimate {
            estimate_g: estimate.estimate,
            ci95_g: estimate.ci95,
            trials: estimate.trials,
        };
        self.searches.push(SearchRun {
            step: step.clone(),
            estimate,
        });
        Ok(out)
    }

    /// The scan's a_l trial (quench, Γ from below, settle, kick, does the gas persist?) or
    /// a_c trial (quench, Γ from below, does it melt by itself?).
    fn trial(&self, freq_hz: f64, accel_g: f64, upper: bool) -> Vec<Step> {
        let r = &self.recipe;
        let mut list = vec![
            Step::Quench(Quench {
                freq_hz,
                ..r.quench
            }),
            Step::SetAccel {
                freq_hz,
                accel_g,
                approach_rate_g_per_s: r.approach_rate_g_per_s,
            },
        ];
        if !upper {
            list.push(Step::Wait {
                duration_s: r.settle_s,
            });
            list.push(Step::Perturb {
                x_cm: r.kick.x_cm,
                y_cm: r.kick.y_cm,
                speed_m_per_s: r.kick.speed_m_per_s,
            });
        }
        list.push(Step::Observe {
            observable: r.observable,
            rule: if upper { r.a_c_rule } else { r.a_l_rule },
            sample_every_s: r.sample_every_s,
        });
        list.push(Step::DriveOff);
        list
    }
}

/// Script limits from a rig's protocol limits.
pub fn limits_from(rig: &steps::Limits) -> Limits {
    Limits {
        max_accel_g: rig.max_accel_g,
        min_freq_hz: rig.min_freq_hz,
        max_freq_hz: rig.max_freq_hz,
        max_ramp_rate_g_per_s: rig.max_ramp_rate_g_per_s,
        max_wait_s: rig.max_duration_s,
        max_perturb_speed_m_per_s: rig.max_perturb_speed_m_per_s,
        ..Limits::default()
    }
}

fn rig_error(e: RigError) -> BackendError {
    match e {
        RigError::Aborted(m) => BackendError::Aborted(m),
        RigError::Unsupported { what } => BackendError::Unsupported(what.to_string()),
        other => BackendError::Fault(other.to_string()),
    }
}

impl<R: Rig> StepBackend for RigBackend<R> {
    fn execute(&mut self, step: &ScriptStep) -> Result<StepOutcome, BackendError> {
        let approach = self.recipe.approach_rate_g_per_s;
        let list = match *step {
            ScriptStep::SetFreq { freq_hz } => {
                let accel_g = self.rig.commanded_accel_g();
                self.freq_hz = Some(freq_hz);
                if accel_g > 0.0 {
                    // A new frequency: Γ approached from below again.
                    vec![Step::SetAccel {
                        freq_hz,
                        accel_g,
                        approach_rate_g_per_s: approach,
                    }]
                } else {
                    vec![]
                }
            }
            ScriptStep::SetAccel { accel_g } => vec![Step::SetAccel {
                freq_hz: self.freq_hz.ok_or_else(no_freq)?,
                accel_g,
                approach_rate_g_per_s: approach,
            }],
            ScriptStep::Ramp { to_g, rate_g_per_s } => vec![Step::Ramp {
                to_g,
                rate_g_per_s,
                watch: None,
                observable: None,
            }],
            ScriptStep::Wait { duration_s } if duration_s > 0.0 => vec![Step::Wait { duration_s }],
            ScriptStep::Wait { .. } => vec![],
            ScriptStep::Quench {
                duration_s,
                accel_g,
            } => vec![Step::Quench(Quench {
                freq_hz: self.freq_hz.ok_or_else(no_freq)?,
                accel_g,
                duration_s,
                settle_max_s: self.recipe.quench.settle_max_s,
            })],
            ScriptStep::Perturb {
                x_cm,
                y_cm,
                speed_m_per_s,
            } => vec![Step::Perturb {
                x_cm,
                y_cm,
                speed_m_per_s,
            }],
            ScriptStep::Observe => {
                let obs = self
                    .rig
                    .observe(self.recipe.observable)
                    .map_err(rig_error)?;
                let area_cm2 = std::f64::consts::PI * self.plate_radius_cm.powi(2);
                return Ok(StepOutcome::Observed(Observation {
                    time_s: obs.t_s - self.t0_s,
                    accel_g: self.rig.commanded_accel_g(),
                    gas_area_cm2: obs.gas_area_cm2.unwrap_or(obs.moving_fraction * area_cm2),
                    moving_fraction: obs.moving_fraction,
                }));
            }
            ScriptStep::ObserveCrystal => {
                let c = self
                    .rig
                    .observe_crystal(self.recipe.observable)
                    .map_err(rig_error)?;
                return Ok(StepOutcome::Crystal(crate::crystal::CrystalObservation {
                    t_s: c.t_s - self.t0_s,
                    ..c
                }));
            }
            ScriptStep::FindAL { .. } | ScriptStep::FindAC { .. } => {
                return self.search(step).map(StepOutcome::Threshold);
            }
            ScriptStep::SetCoverage { coverage } => {
                let Some(make) = self.coverage.as_mut() else {
                    return Err(BackendError::Unsupported(
                        "set_coverage (the bead coverage is changed by an operator)".into(),
                    ));
                };
                let mut rig = make(coverage).map_err(rig_error)?;
                // Keep one clock across rebuilt rigs.
                let dt = self.rig.time_s() - rig.time_s();
                if dt > 0.0 {
                    rig.advance(dt).map_err(rig_error)?;
                }
                self.rig = rig;
                return Ok(StepOutcome::Done);
            }
            ScriptStep::Record { .. } => vec![],
        };
        self.run_steps(&list)?;
        Ok(StepOutcome::Done)
    }

    fn time_s(&self) -> f64 {
        self.rig.time_s() - self.t0_s
    }

    fn safe_point(&mut self) -> Result<(), BackendError> {
        match self.safe_point.as_mut() {
            Some(sp) => sp(),
            None => Ok(()),
        }
    }

    fn safe_stop(&mut self, reason: &str) {
        if let Err(e) = self.rig.drive_off() {
            tracing::error!("script stop ({reason}): drive off failed: {e}");
        }
    }
}

fn no_freq() -> BackendError {
    BackendError::Fault("no drive frequency set".into())
}
