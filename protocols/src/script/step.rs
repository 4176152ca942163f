//! The steps a script asks for, as plain data, and the shaker's limits they are checked against.
//!
//! Every call a script makes (`set_accel_g`, `ramp_g_per_s`, `quench`, …) becomes one
//! [`ScriptStep`]; [`Limits::check`] decides, from the step and the drive state it would start
//! from, whether the shaker may take it. The same check runs in the dry run and again, step by
//! step, in the real run (defence in depth: a branch the dry run never took is still refused).

use serde::{Deserialize, Serialize};

/// One step of a script, in the units its name says.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "step", rename_all = "snake_case")]
pub enum ScriptStep {
    /// Drive frequency for the following steps (the drive stays at its present Γ).
    SetFreq { freq_hz: f64 },
    /// Set Γ, approached from below through the control loop.
    SetAccel { accel_g: f64 },
    /// Ramp Γ linearly to `to_g` at `rate_g_per_s`.
    Ramp { to_g: f64, rate_g_per_s: f64 },
    /// Hold the drive as it is.
    Wait { duration_s: f64 },
    /// Vibrate ≥ 20 s at ≥ 2 g, then switch off abruptly and wait until the layer is asleep.
    Quench { duration_s: f64, accel_g: f64 },
    /// Kick the beads near a point of the plate (x, y from the plate centre).
    Perturb {
        x_cm: f64,
        y_cm: f64,
        speed_m_per_s: f64,
    },
    /// Measure the gaseous region now.
    Observe,
    /// Look at the crystalline phase now (ψ6 regions of beads at rest; takes one frame
    /// interval).
    ObserveCrystal,
    /// Adaptive search for a_l at a frequency, Γ confined to `[lo_g, hi_g]`.
    FindAL { freq_hz: f64, lo_g: f64, hi_g: f64 },
    /// Adaptive search for a_c at a frequency, Γ confined to `[lo_g, hi_g]`.
    FindAC { freq_hz: f64, lo_g: f64, hi_g: f64 },
    /// Change the bead coverage (the simulator rebuilds the layer; the lab asks the operator).
    SetCoverage { coverage: f64 },
    /// Record a named value in the run's results.
    Record {
        name: String,
        value: serde_json::Value,
    },
}

impl ScriptStep {
    /// The script function that produces this step (used in messages).
    pub fn function_name(&self) -> &'static str {
        match self {
            ScriptStep::SetFreq { .. } => "set_freq_hz",
            ScriptStep::SetAccel { .. } => "set_accel_g",
            ScriptStep::Ramp { .. } => "ramp_g_per_s",
            ScriptStep::Wait { .. } => "wait_s",
            ScriptStep::Quench { .. } => "quench",
            ScriptStep::Perturb { .. } => "perturb",
            ScriptStep::Observe => "observe",
            ScriptStep::ObserveCrystal => "observe_crystal",
            ScriptStep::FindAL { .. } => "find_a_l",
            ScriptStep::FindAC { .. } => "find_a_c",
            ScriptStep::SetCoverage { .. } => "set_coverage",
            ScriptStep::Record { .. } => "record",
        }
    }

    /// Whether the step moves (or may move) the drive.
    pub fn moves_drive(&self) -> bool {
        matches!(
            self,
            ScriptStep::SetFreq { .. }
                | ScriptStep::SetAccel { .. }
                | ScriptStep::Ramp { .. }
                | ScriptStep::Quench { .. }
                | ScriptStep::FindAL { .. }
                | ScriptStep::FindAC { .. }
        )
    }
}

/// What the shaker may do. Defaults are the simulated rig's; a lab config overrides them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Limits {
    /// Largest Γ (peak acceleration / g) the shaker may be driven to.
    pub max_accel_g: f64,
    pub min_freq_hz: f64,
    pub max_freq_hz: f64,
    /// Fastest ramp the loop may follow.
    pub max_ramp_rate_g_per_s: f64,
    /// Longest single wait (a script waits longer with a loop, within the time budget).
    pub max_wait_s: f64,
    /// The paper's quench: at least this long …
    pub min_quench_s: f64,
    /// … at at least this Γ.
    pub min_quench_g: f64,
    pub max_perturb_speed_m_per_s: f64,
    /// Perturbations must land on the plate.
    pub plate_radius_cm: f64,
    pub min_coverage: f64,
    pub max_coverage: f64,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_accel_g: 3.0,
            min_freq_hz: 20.0,
            max_freq_hz: 200.0,
            max_ramp_rate_g_per_s: 0.5,
            max_wait_s: 3600.0,
            min_quench_s: 20.0,
            min_quench_g: 2.0,
            max_perturb_speed_m_per_s: 1.0,
            // A_max = 804 cm² in the paper: r = 16 cm.
            plate_radius_cm: 16.0,
            min_coverage: 0.01,
            // Hexagonal close packing of discs.
            max_coverage: 0.9069,
        }
    }
}

/// The drive state a step starts from (what the limit check needs to know).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DriveState {
    pub freq_hz: Option<f64>,
    pub accel_g: f64,
}

impl DriveState {
    /// The state after `step` has been taken (searches leave the drive off).
    pub fn after(self, step: &ScriptStep) -> DriveState {
        match *step {
            ScriptStep::SetFreq { freq_hz } => DriveState {
                freq_hz: Some(freq_hz),
                ..self
            },
            ScriptStep::SetAccel { accel_g } => DriveState { accel_g, ..self },
            ScriptStep::Ramp { to_g, .. } => DriveState {
                accel_g: to_g,
                ..self
            },
            ScriptStep::Quench { .. } => DriveState {
                accel_g: 0.0,
                ..self
            },
            ScriptStep::FindAL { freq_hz, .. } | ScriptStep::FindAC { freq_hz, .. } => DriveState {
                freq_hz: Some(freq_hz),
                accel_g: 0.0,
            },
            _ => self,
        }
    }
}

/// Why a step was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{function}: {reason}")]
pub struct LimitViolation {
    pub function: &'static str,
    pub reason: String,
}

impl Limits {
    /// Checks that `step`, taken from `state`, stays inside the limits.
    pub fn check(&self, step: &ScriptStep, state: &DriveState) -> Result<(), LimitViolation> {
        let fail = |reason: String| {
            Err(LimitViolation {
                function: step.function_name(),
                reason,
            })
        };
        let finite = |name: &str, v: f64| {
            if v.is_finite() {
                Ok(())
            } else {
                Err(LimitViolation {
                    function: step.function_name(),
                    reason: format!("{name} must be a finite number, got {v}"),
                })
            }
        };
        let accel_ok = |name: &str, g: f64| -> Result<(), LimitViolation> {
            finite(name, g)?;
            if g < 0.0 {
                return fail(format!("{name} = {g} g is negative"));
            }
            if g > self.max_accel_g {
                return fail(format!(
                    "Γ = {g} g exceeds the shaker's limit of {} g",
                    self.max_accel_g
                ));
            }
            Ok(())
        };
        let freq_ok = |f: f64| -> Result<(), LimitViolation> {
            finite("freq_hz", f)?;
            if !(self.min_freq_hz..=self.max_freq_hz).contains(&f) {
                return fail(format!(
                    "f = {f} Hz is outside the shaker's range {}–{} Hz",
                    self.min_freq_hz, self.max_freq_hz
                ));
            }
            Ok(())
        };
        let needs_freq = || -> Result<(), LimitViolation> {
            if state.freq_hz.is_none() {
                return fail("no drive frequency yet: call set_freq_hz(f) first".into());
            }
            Ok(())
        };
        match step {
            ScriptStep::SetFreq { freq_hz } => freq_ok(*freq_hz),
            ScriptStep::SetAccel { accel_g } => {
                needs_freq()?;
                accel_ok("accel_g", *accel_g)
            }
            ScriptStep::Ramp { to_g, rate_g_per_s } => {
                needs_freq()?;
                accel_ok("to_g", *to_g)?;
                finite("rate_g_per_s", *rate_g_per_s)?;
                if *rate_g_per_s <= 0.0 || *rate_g_per_s > self.max_ramp_rate_g_per_s {
                    return fail(format!(
                        "ramp rate {rate_g_per_s} g/s is outside (0, {}] g/s",
                        self.max_ramp_rate_g_per_s
                    ));
                }
                Ok(())
            }
            ScriptStep::Wait { duration_s } => {
                finite("duration_s", *duration_s)?;
                if *duration_s < 0.0 || *duration_s > self.max_wait_s {
                    return fail(format!(
                        "wait of {duration_s} s is outside [0, {}] s",
                        self.max_wait_s
                    ));
                }
                Ok(())
            }
            ScriptStep::Quench {
                duration_s,
                accel_g,
            } => {
                needs_freq()?;
                accel_ok("accel_g", *accel_g)?;
                finite("duration_s", *duration_s)?;
                if *accel_g < self.min_quench_g {
                    return fail(format!(
                        "a quench needs Γ ≥ {} g, got {accel_g} g",
                        self.min_quench_g
                    ));
                }
                if *duration_s < self.min_quench_s || *duration_s > self.max_wait_s {
                    return fail(format!(
                        "a quench lasts {}–{} s, got {duration_s} s",
                        self.min_quench_s, self.max_wait_s
                    ));
                }
                Ok(())
            }
            ScriptStep::Perturb {
                x_cm,
                y_cm,
                speed_m_per_s,
            } => {
                finite("x_cm", *x_cm)?;
                finite("y_cm", *y_cm)?;
                finite("speed_m_per_s", *speed_m_per_s)?;
                if x_cm.hypot(*y_cm) > self.plate_radius_cm {
                    return fail(format!(
                        "({x_cm}, {y_cm}) cm is off the plate (radius {} cm)",
                        self.plate_radius_cm
                    ));
                }
                if *speed_m_per_s <= 0.0 || *speed_m_per_s > self.max_perturb_speed_m_per_s {
                    return fail(format!(
                        "kick speed {speed_m_per_s} m/s is outside (0, {}] m/s",
                        self.max_perturb_speed_m_per_s
                    ));
                }
                Ok(())
            }
            ScriptStep::Observe | ScriptStep::ObserveCrystal | ScriptStep::Record { .. } => Ok(()),
            ScriptStep::FindAL {
                freq_hz,
                lo_g,
                hi_g,
            }
            | ScriptStep::FindAC {
                freq_hz,
                lo_g,
                hi_g,
            } => {
                freq_ok(*freq_hz)?;
                accel_ok("lo_g", *lo_g)?;
                accel_ok("hi_g", *hi_g)?;
                if lo_g >= hi_g {
                    return fail(format!("empty search range [{lo_g}, {hi_g}] g"));
                }
                // The search quenches before each trial.
                if self.min_quench_g > self.max_accel_g {
                    return fail("the shaker cannot reach the quench acceleration".into());
                }
                Ok(())
            }
            ScriptStep::SetCoverage { coverage } => {
                finite("coverage", *coverage)?;
                if !(self.min_coverage..=self.max_coverage).contains(coverage) {
                    return fail(format!(
                        "coverage {coverage} is outside [{}, {}]",
                        self.min_coverage, self.max_coverage
                    ));
                }
                Ok(())
            }
        }
    }
}

/// One step a run took, where in the script it was asked for, and when (backend clock).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepRecord {
    pub line: Option<usize>,
    pub column: Option<usize>,
    pub t_s: f64,
    pub step: ScriptStep,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accel_above_limit_is_refused_and_at_limit_allowed() {
        let l = Limits::default();
        let s = DriveState {
            freq_hz: Some(80.0),
            accel_g: 0.0,
        };
        assert!(l.check(&ScriptStep::SetAccel { accel_g: 3.0 }, &s).is_ok());
        let e = l
            .check(&ScriptStep::SetAccel { accel_g: 3.0001 }, &s)
            .unwrap_err();
        assert!(e.to_string().contains("exceeds"), "{e}");
        assert!(
            l.check(&ScriptStep::SetAccel { accel_g: f64::NAN }, &s)
                .is_err()
        );
        assert!(
            l.check(&ScriptStep::SetAccel { accel_g: -0.1 }, &s)
                .is_err()
        );
    }

    #[test]
    fn drive_steps_need_a_frequency_first() {
        let l = Limits::default();
        let e = l
            .check(
                &ScriptStep::SetAccel { accel_g: 1.0 },
                &DriveState::default(),
            )
            .unwrap_err();
        assert!(e.reason.contains("set_freq_hz"), "{e}");
    }

    #[test]
    fn quench_must_be_the_papers_quench() {
        let l = Limits::default();
        let s = DriveState {
            freq_hz: Some(80.0),
            accel_g: 0.0,
        };
        let q = |duration_s, accel_g| ScriptStep::Quench {
            duration_s,
            accel_g,
        };
        assert!(l.check(&q(20.0, 2.0), &s).is_ok());
        assert!(l.check(&q(19.9, 2.0), &s).is_err());
        assert!(l.check(&q(20.0, 1.9), &s).is_err());
        assert!(l.check(&q(20.0, 3.5), &s).is_err());
    }

    #[test]
    fn perturbations_must_land_on_the_plate() {
        let l = Limits::default();
        let s = DriveState::default();
        let p = |x_cm, y_cm| ScriptStep::Perturb {
            x_cm,
            y_cm,
            speed_m_per_s: 0.3,
        };
        assert!(l.check(&p(11.0, 11.0), &s).is_ok());
        assert!(l.check(&p(12.0, 12.0), &s).is_err());
    }
}
