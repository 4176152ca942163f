//! Protocol steps as plain data, the limits they are checked against, and what a trial yields.
//!
//! A trial is a short list of [`Step`]s — quench, set Γ (approached from below through the
//! loop), ramp, wait, perturb, observe — that serialises to TOML/JSON as it stands, so a run can
//! record exactly what it did. [`check_steps`] walks a list against the shaker's [`Limits`]
//! before anything moves and refuses it naming the step. The trial outcome rules
//! ([`OutcomeRule`]): a perturbation whose gas persists ≥ 60 s is a positive a_l trial, a layer
//! that melts by itself within 120 s is a positive a_c trial; a [`Verdict`] says how one ended.
//! [`crate::step_runner`] runs a checked list against a rig.

use serde::{Deserialize, Serialize};

/// The kick given to the bead(s) nearest a point (same data as the driver's `PerturbKick`).
pub use shaker_drivers::perturber::PerturbKick;

/// Vibrate hard, then switch off abruptly and let the layer cool: the paper's reproducible
/// amorphous initial state (> 20 s at ≥ 2 g).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Quench {
    /// Drive frequency during the quench.
    pub freq_hz: f64,
    #[serde(default = "Quench::default_accel_g")]
    pub accel_g: f64,
    #[serde(default = "Quench::default_duration_s")]
    pub duration_s: f64,
    /// How long after switching off to wait at most for the layer to come to rest.
    #[serde(default = "Quench::default_settle_max_s")]
    pub settle_max_s: f64,
}

impl Quench {
    fn default_accel_g() -> f64 {
        2.0
    }
    fn default_duration_s() -> f64 {
        25.0
    }
    fn default_settle_max_s() -> f64 {
        30.0
    }
    /// The paper's quench at `freq_hz`: 25 s at 2 g, then off.
    pub fn paper(freq_hz: f64) -> Self {
        Self {
            freq_hz,
            accel_g: Self::default_accel_g(),
            duration_s: Self::default_duration_s(),
            settle_max_s: Self::default_settle_max_s(),
        }
    }
}

/// What an observation reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Observable {
    /// The simulator's own moving flags (ground truth).
    GroundTruth,
    /// The camera and the gas detector (frame differences), as in the lab: the default, so a
    /// simulated scan decides its trials as the lab must (the truth is recorded beside).
    #[default]
    PhaseDetector,
}

/// How an observation decides a trial.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "rule", rename_all = "snake_case", deny_unknown_fields)]
pub enum OutcomeRule {
    /// a_l trial (after a perturbation): positive if a gaseous region persists `persist_s`.
    GasPersists {
        /// The paper's "persists for at least one minute".
        persist_s: f64,
        /// At or above this moving fraction the layer has turned to gas: decided positive.
        gas_fraction: f64,
        /// At the end of `persist_s`, a gaseous region "exists" if at least this fraction moves.
        min_gas_fraction: f64,
        /// Calibrated early decision: a front this large has won (see [`FrontWon`]).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        front_won: Option<FrontWon>,
    },
    /// a_c trial (no perturbation): positive if the layer melts by itself within `window_s`.
    SpontaneousMelt {
        /// The paper's "within two minutes".
        window_s: f64,
        /// Moving fraction that counts as melted.
        gas_fraction: f64,
        /// Calibrated early decision: a front this large has won (see [`FrontWon`]).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        front_won: Option<FrontWon>,
    },
}

/// A calibrated early decision, not a definition: a trial whose moving fraction reaches
/// `moving_fraction` while at least `growth_s` of its window remain is decided positive there.
/// Calibrated on full-length trials (`cargo bench -p shaker-daemon --bench early_decisions`):
/// no front past `moving_fraction` has been seen to die, and none took longer than `growth_s`
/// to grow from there to what the definition asks (a_l: `min_gas_fraction` at the end of
/// `persist_s`; a_c: `gas_fraction` within `window_s`). Its measured error rate is in
/// docs/benchmarks.md; the definitions stay the lab's.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrontWon {
    pub moving_fraction: f64,
    #[serde(default)]
    pub growth_s: f64,
}

impl FrontWon {
    /// Whether a trial `elapsed_s` into a window of `window_s` with `moving_fraction` moving
    /// is decided positive by this rule.
    pub fn decides(&self, moving_fraction: f64, elapsed_s: f64, window_s: f64) -> bool {
        moving_fraction >= self.moving_fraction && elapsed_s <= window_s - self.growth_s
    }
}

impl OutcomeRule {
    /// The paper's a_l rule: gas persists ≥ 60 s; ≥ 90 % moving counts as gas.
    pub fn paper_a_l() -> Self {
        Self::GasPersists {
            persist_s: 60.0,
            gas_fraction: 0.9,
            min_gas_fraction: 0.05,
            front_won: None,
        }
    }
    /// The paper's a_c rule: spontaneous melt within 120 s.
    pub fn paper_a_c() -> Self {
        Self::SpontaneousMelt {
            window_s: 120.0,
            gas_fraction: 0.9,
            front_won: None,
        }
    }
}

/// What a ramp watches for; the ramp stops at the first crossing.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "event", rename_all = "snake_case", deny_unknown_fields)]
pub enum RampWatch {
    /// The moving fraction rises to `fraction` (melting, on an up-ramp).
    Melt { fraction: f64 },
    /// The moving fraction falls to `fraction` (freezing, on a down-ramp).
    Freeze { fraction: f64 },
}

/// One protocol step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "step", rename_all = "snake_case", deny_unknown_fields)]
pub enum Step {
    /// See [`Quench`].
    Quench(Quench),
    /// Bring Γ to `accel_g` at `freq_hz`, always approached from below (from a lower Γ at
    /// `approach_rate_g_per_s`), so that the layer never sees an overshoot; done once the loop
    /// holds Γ there ([`crate::rig::Rig::set_accel_from_below`]), so the next step starts with
    /// the plate at Γ.
    SetAccel {
        freq_hz: f64,
        accel_g: f64,
        approach_rate_g_per_s: f64,
    },
    /// Change Γ linearly to `to_g` at `rate_g_per_s` (at the current frequency).
    Ramp {
        to_g: f64,
        rate_g_per_s: f64,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        watch: Option<RampWatch>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        observable: Option<Observable>,
    },
    /// Let time pass at the current drive.
    Wait { duration_s: f64 },
    /// Kick the bead(s) nearest a point.
    Perturb {
        x_cm: f64,
        y_cm: f64,
        speed_m_per_s: f64,
    },
    /// Watch the layer and decide the trial by `rule`.
    Observe {
        #[serde(default)]
        observable: Observable,
        rule: OutcomeRule,
        sample_every_s: f64,
    },
    /// Drive to 0 (no ramp).
    DriveOff,
}

impl Step {
    /// The step's name as written in protocol files (`quench`, `set_accel`, ...).
    pub fn name(&self) -> &'static str {
        match self {
            Step::Quench(_) => "quench",
            Step::SetAccel { .. } => "set_accel",
            Step::Ramp { .. } => "ramp",
            Step::Wait { .. } => "wait",
            Step::Perturb { .. } => "perturb",
            Step::Observe { .. } => "observe",
            Step::DriveOff => "drive_off",
        }
    }
}

/// What the shaker (and the protocol) may do. The tighter of the protocol's and the rig's
/// limits applies ([`Limits::tighter`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Limits {
    /// The shaker's safe maximum peak acceleration.
    pub max_accel_g: f64,
    pub min_freq_hz: f64,
    pub max_freq_hz: f64,
    /// Fastest Γ ramp the loop can follow.
    #[serde(default = "Limits::default_max_ramp_rate")]
    pub max_ramp_rate_g_per_s: f64,
    /// Hardest kick the perturber gives.
    #[serde(default = "Limits::default_max_perturb_speed")]
    pub max_perturb_speed_m_per_s: f64,
    /// Longest single wait/observation (guards against a typo of hours).
    #[serde(default = "Limits::default_max_duration")]
    pub max_duration_s: f64,
}

impl Limits {
    fn default_max_ramp_rate() -> f64 {
        5.0
    }
    fn default_max_perturb_speed() -> f64 {
        2.0
    }
    fn default_max_duration() -> f64 {
        3600.0
    }

    /// The lab shaker: Γ ≤ 3 g, 40–140 Hz (the paper's frequency range).
    pub fn lab() -> Self {
        Self {
            max_accel_g: 3.0,
            min_freq_hz: 40.0,
            max_freq_hz: 140.0,
            max_ramp_rate_g_per_s: Self::default_max_ramp_rate(),
            max_perturb_speed_m_per_s: Self::default_max_perturb_speed(),
            max_duration_s: Self::default_max_duration(),
        }
    }

    /// Limits allowing only what both allow.
    pub fn tighter(&self, other: &Limits) -> Limits {
        Limits {
            max_accel_g: self.max_accel_g.min(other.max_accel_g),
            min_freq_hz: self.min_freq_hz.max(other.min_freq_hz),
            max_freq_hz: self.max_freq_hz.min(other.max_freq_hz),
            max_ramp_rate_g_per_s: self.max_ramp_rate_g_per_s.min(other.max_ramp_rate_g_per_s),
            max_perturb_speed_m_per_s: self
                .max_perturb_speed_m_per_s
                .min(other.max_perturb_speed_m_per_s),
            max_duration_s: self.max_duration_s.min(other.max_duration_s),
        }
    }
}

/// A step that breaks the limits, named by its position and kind.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{context}step {index} ({name}): {reason}")]
pub struct LimitError {
    /// Where the step list came from (e.g. "80 Hz a_c trial: "), may be empty.
    pub context: String,
    /// 1-based position of the step in its list.
    pub index: usize,
    pub name: &'static str,
    /// The step's parameter at fault (`accel_g`, `freq_hz`, ...).
    pub param: &'static str,
    pub reason: String,
}

fn positive(what: &str, v: f64) -> Result<(), String> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(format!("{what} must be positive and finite, got {v}"))
    }
}

fn fraction(what: &str, v: f64) -> Result<(), String> {
    if v.is_finite() && v > 0.0 && v <= 1.0 {
        Ok(())
    } else {
        Err(format!("{what} must lie in (0, 1], got {v}"))
    }
}

fn accel_ok(what: &str, v: f64, lim: &Limits) -> Result<(), String> {
    if !v.is_finite() || v < 0.0 {
        return Err(format!("{what} must be ≥ 0 g and finite, got {v}"));
    }
    if v > lim.max_accel_g {
        return Err(format!(
            "{what} {v} g exceeds the shaker's safe maximum {} g",
            lim.max_accel_g
        ));
    }
    Ok(())
}

fn freq_ok(v: f64, lim: &Limits) -> Result<(), String> {
    if !v.is_finite() || v < lim.min_freq_hz || v > lim.max_freq_hz {
        return Err(format!(
            "frequency {v} Hz lies outside the shaker's range {}–{} Hz",
            lim.min_freq_hz, lim.max_freq_hz
        ));
    }
    Ok(())
}

fn duration_ok(what: &str, v: f64, lim: &Limits) -> Result<(), String> {
    positive(what, v)?;
    if v > lim.max_duration_s {
        return Err(format!(
            "{what} {v} s exceeds the longest allowed {} s",
            lim.max_duration_s
        ));
    }
    Ok(())
}

fn rate_ok(v: f64, lim: &Limits) -> Result<(), String> {
    positive("ramp rate", v)?;
    if v > lim.max_ramp_rate_g_per_s {
        return Err(format!(
            "ramp rate {v} g/s exceeds the loop's fastest {} g/s",
            lim.max_ramp_rate_g_per_s
        ));
    }
    Ok(())
}

type Fault = (&'static str, String);

fn at(param: &'static str) -> impl FnOnce(String) -> Fault {
    move |reason| (param, reason)
}

fn check_one(step: &Step, lim: &Limits, freq_set: &mut bool) -> Result<(), Fault> {
    match step {
        Step::Quench(q) => {
            freq_ok(q.freq_hz, lim).map_err(at("freq_hz"))?;
            accel_ok("quench Γ", q.accel_g, lim).map_err(at("accel_g"))?;
            if q.accel_g < 2.0 {
                return Err((
                    "accel_g",
                    format!("quench Γ {} g is below the 2 g a quench needs", q.accel_g),
                ));
            }
            duration_ok("quench duration", q.duration_s, lim).map_err(at("duration_s"))?;
            duration_ok("quench settle time", q.settle_max_s, lim).map_err(at("settle_max_s"))?;
        }
        Step::SetAccel {
            freq_hz,
            accel_g,
            approach_rate_g_per_s,
        } => {
            freq_ok(*freq_hz, lim).map_err(at("freq_hz"))?;
            accel_ok("Γ", *accel_g, lim).map_err(at("accel_g"))?;
            rate_ok(*approach_rate_g_per_s, lim).map_err(at("approach_rate_g_per_s"))?;
            *freq_set = true;
        }
        Step::Ramp {
            to_g,
            rate_g_per_s,
            watch,
            ..
        } => {
            if !*freq_set {
                return Err((
                    "to_g",
                    "a ramp needs a frequency: put a set_accel step before it".into(),
                ));
            }
            accel_ok("ramp end Γ", *to_g, lim).map_err(at("to_g"))?;
            rate_ok(*rate_g_per_s, lim).map_err(at("rate_g_per_s"))?;
            match watch {
                Some(RampWatch::Melt { fraction: f }) | Some(RampWatch::Freeze { fraction: f }) => {
                    fraction("ramp watch fraction", *f).map_err(at("watch"))?
                }
                None => {}
            }
        }
        Step::Wait { duration_s } => {
            duration_ok("wait", *duration_s, lim).map_err(at("duration_s"))?
        }
        Step::Perturb {
            x_cm,
            y_cm,
            speed_m_per_s,
        } => {
            if !x_cm.is_finite() || !y_cm.is_finite() {
                return Err(("x_cm", "perturbation position must be finite".into()));
            }
            positive("perturbation speed", *speed_m_per_s).map_err(at("speed_m_per_s"))?;
            if *speed_m_per_s > lim.max_perturb_speed_m_per_s {
                return Err((
                    "speed_m_per_s",
                    format!(
                        "perturbation speed {speed_m_per_s} m/s exceeds the perturber's {} m/s",
                        lim.max_perturb_speed_m_per_s
                    ),
                ));
            }
        }
        Step::Observe {
            rule,
            sample_every_s,
            ..
        } => {
            positive("observation interval", *sample_every_s).map_err(at("sample_every_s"))?;
            match rule {
                OutcomeRule::GasPersists {
                    persist_s,
                    gas_fraction,
                    min_gas_fraction,
                    front_won,
                } => {
                    duration_ok("persistence time", *persist_s, lim).map_err(at("persist_s"))?;
                    fraction("gas fraction", *gas_fraction).map_err(at("gas_fraction"))?;
                    fraction("minimum gas fraction", *min_gas_fraction)
                        .map_err(at("min_gas_fraction"))?;
                    front_won_ok(front_won.as_ref())?;
                }
                OutcomeRule::SpontaneousMelt {
                    window_s,
                    gas_fraction,
                    front_won,
                } => {
                    duration_ok("melt window", *window_s, lim).map_err(at("window_s"))?;
                    fraction("gas fraction", *gas_fraction).map_err(at("gas_fraction"))?;
                    front_won_ok(front_won.as_ref())?;
                }
            }
        }
        Step::DriveOff => {}
    }
    Ok(())
}

fn front_won_ok(w: Option<&FrontWon>) -> Result<(), Fault> {
    if let Some(w) = w {
        fraction("decided-front fraction", w.moving_fraction)
            .map_err(at("front_won.moving_fraction"))?;
        if !(w.growth_s.is_finite() && w.growth_s >= 0.0) {
            return Err(at("front_won.growth_s")(format!(
                "growth time {} s must be finite and ≥ 0",
                w.growth_s
            )));
        }
    }
    Ok(())
}

/// Checks every step against `limits`, in order, before anything moves.
pub fn check_steps(steps: &[Step], limits: &Limits, context: &str) -> Result<(), LimitError> {
    let mut freq_set = false;
    for (i, step) in steps.iter().enumerate() {
        check_one(step, limits, &mut freq_set).map_err(|(param, reason)| LimitError {
            context: context.to_string(),
            index: i + 1,
            name: step.name(),
            param,
            reason,
        })?;
    }
    Ok(())
}

/// How a trial ended.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Verdict {
    pub positive: bool,
    /// Decided before the end of the observation window (all asleep, or gas).
    pub early: bool,
    /// Rig time (s) when the outcome was decided.
    pub decided_at_s: f64,
    /// Moving fraction at that moment.
    pub moving_fraction: f64,
    /// The simulator's ground truth's verdict on the same trial, when a simulated camera
    /// decided it (the truth read by the same rule from the same samples; observation goes
    /// on until both have decided). `None` when the observable was the truth itself.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub truth_positive: Option<bool>,
}

/// What executing a step list produced.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Executed {
    /// The verdict of the (last) observe step, if any.
    pub verdict: Option<Verdict>,
    /// Γ where the (last) watched ramp saw its event; `None` if it never came.
    pub ramp_crossing_g: Option<f64>,
    /// Whether a watched ramp ran.
    pub ramp_watched: bool,
    /// Rig time spent, s.
    pub duration_s: f64,
    /// Every sample the (last) observe step took, as its rule saw them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trace: Option<ObservationTrace>,
}

/// The samples an observation took, in order, as the outcome rule saw them: what an early
/// decision rule is calibrated on and replayed against (`daemon/benches/early_decisions.rs`).
/// Fractions are kept to 1e-6 and times to 1 ms, which keeps a journal line a few kB and is
/// finer than one bead of the paper's layer (1/18,367 = 5.4e-5).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ObservationTrace {
    /// Time since the observation began, s.
    pub elapsed_s: Vec<f64>,
    /// The deciding observable's moving fraction.
    pub moving_fraction: Vec<f64>,
    /// The gaseous region's share of the plate, where the observable measures it (camera).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub gas_cover: Vec<f64>,
    /// Whether the observable saw every bead at rest.
    pub all_asleep: Vec<bool>,
    /// The simulator's ground-truth moving fraction beside a camera reading.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub truth_moving_fraction: Vec<f64>,
    /// Index of the sample at which the verdict was decided.
    pub decided_index: usize,
}

impl ObservationTrace {
    /// Samples taken.
    pub fn len(&self) -> usize {
        self.elapsed_s.len()
    }
    /// No sample taken.
    pub fn is_empty(&self) -> bool {
        self.elapsed_s.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn a_c_trial(accel_g: f64) -> Vec<Step> {
        vec![
            Step::Quench(Quench::paper(80.0)),
            Step::SetAccel {
                freq_hz: 80.0,
                accel_g,
                approach_rate_g_per_s: 0.5,
            },
            Step::Observe {
                observable: Observable::GroundTruth,
                rule: OutcomeRule::paper_a_c(),
                sample_every_s: 0.5,
            },
            Step::DriveOff,
        ]
    }

    #[test]
    fn steps_round_trip_through_toml_and_json() {
        #[derive(Serialize, Deserialize, PartialEq, Debug)]
        struct Doc {
            steps: Vec<Step>,
        }
        let doc = Doc {
            steps: a_c_trial(0.9),
        };
        let text = toml::to_string(&doc).unwrap();
        assert!(text.contains("step = \"set_accel\""), "{text}");
        let back: Doc = toml::from_str(&text).unwrap();
        assert_eq!(back, doc);
        let json = serde_json::to_string(&doc).unwrap();
        assert_eq!(serde_json::from_str::<Doc>(&json).unwrap(), doc);
    }

    #[test]
    fn over_limit_accel_is_refused_with_the_step_named() {
        let err = check_steps(&a_c_trial(3.5), &Limits::lab(), "80 Hz a_c trial: ").unwrap_err();
        assert_eq!(err.index, 2);
        assert_eq!(err.name, "set_accel");
        let msg = err.to_string();
        assert!(msg.contains("80 Hz a_c trial: step 2 (set_accel)"), "{msg}");
        assert!(msg.contains("safe maximum 3 g"), "{msg}");
        assert!(check_steps(&a_c_trial(0.9), &Limits::lab(), "").is_ok());
    }

    #[test]
    fn each_kind_of_bad_step_is_refused() {
        let lim = Limits::lab();
        let bad = [
            Step::Quench(Quench {
                accel_g: 1.5,
                ..Quench::paper(80.0)
            }),
            Step::Quench(Quench::paper(200.0)),
            Step::Wait { duration_s: -1.0 },
            Step::Wait {
                duration_s: f64::NAN,
            },
            Step::Ramp {
                to_g: 1.0,
                rate_g_per_s: 0.1,
                watch: None,
                observable: None,
            },
            Step::Perturb {
                x_cm: 0.0,
                y_cm: 0.0,
                speed_m_per_s: 5.0,
            },
            Step::Observe {
                observable: Observable::GroundTruth,
                rule: OutcomeRule::SpontaneousMelt {
                    window_s: 0.0,
                    gas_fraction: 0.9,
                    front_won: None,
                },
                sample_every_s: 0.5,
            },
        ];
        for step in bad {
            let name = step.name();
            let err = check_steps(&[step], &lim, "").unwrap_err();
            assert_eq!(err.name, name);
            assert_eq!(err.index, 1);
        }
    }

    #[test]
    fn tighter_limits_take_the_minimum() {
        let rig = Limits {
            max_accel_g: 2.5,
            min_freq_hz: 30.0,
            max_freq_hz: 120.0,
            ..Limits::lab()
        };
        let t = Limits::lab().tighter(&rig);
        assert_eq!(
            (t.max_accel_g, t.min_freq_hz, t.max_freq_hz),
            (2.5, 40.0, 120.0)
        );
    }
}
