//! A scan compiled from its file: every trial's step list, checked against the limits before
//! anything moves.
//!
//! [`ScanPlan::from_file`] compiles a [`ScanFile`] (shape checks); [`ScanPlan::check`] checks
//! every step any trial could run against the tighter of the plan's and the rig's limits and
//! names the scan-file field behind a refused step; [`load_scan`] does both for a file on disk
//! and points the error at the field's line.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::crystal::points::CrystalPointSettings;
use crate::file::{
    ACSettings, ALSettings, ApproachSettings, FileError, FirstGuessSettings, Method,
    QuenchSettings, ScanFile, SearchSettings, line_of, parse_scan, span_of,
};
use crate::search::{
    Bisection, BisectionConfig, PsiConfig, PsiSearch, SearchError, ThresholdSearch, Trial,
};
use crate::steps::{
    LimitError, Limits, Observable, OutcomeRule, Quench, RampWatch, Step, check_steps,
};

/// What a trial is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrialKind {
    /// Perturbed: does the gas persist?
    ALTrial,
    /// Unperturbed: does the layer melt by itself?
    ACTrial,
    /// Slow up-ramp without perturbation (first guess of a_c).
    UpRamp,
    /// Slow down-ramp from the gas (first guess of a_l, the freezing point).
    DownRamp,
}

/// A threshold search failed to start.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{}{message}", field.as_ref().map_or(String::new(), |f| format!("field `{f}`: ")))]
pub struct PlanError {
    /// Dotted path in the scan file of the setting responsible.
    pub field: Option<String>,
    pub message: String,
}

/// A scan compiled from its file: everything needed to build any trial's steps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScanPlan {
    pub name: String,
    pub frequencies_hz: Vec<f64>,
    pub observable: Observable,
    pub sample_every_s: f64,
    pub limits: Limits,
    pub quench: QuenchSettings,
    pub approach: ApproachSettings,
    pub a_l: ALSettings,
    pub a_c: ACSettings,
    pub search: SearchSettings,
    pub first_guess: Option<FirstGuessSettings>,
    /// Freezing/evaporation points per frequency, after the thresholds (None: not measured).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub crystal: Option<CrystalPointSettings>,
}

/// How long the down-ramp holds the gas before ramping, s.
const DOWN_RAMP_HOLD_S: f64 = 10.0;

fn plan_err(field: &str, message: impl Into<String>) -> PlanError {
    PlanError {
        field: Some(field.to_string()),
        message: message.into(),
    }
}

impl ScanPlan {
    /// Compiles a scan file (shape checks only; limits are checked by [`ScanPlan::check`]).
    pub fn from_file(f: &ScanFile) -> Result<Self, PlanError> {
        if f.frequencies_hz.is_empty() {
            return Err(plan_err("frequencies_hz", "no frequencies to scan"));
        }
        for (name, r) in [
            ("a_l.range_g", f.a_l.range_g),
            ("a_c.range_g", f.a_c.range_g),
        ] {
            if !(r[0].is_finite() && r[1].is_finite() && r[1] > r[0] && r[0] >= 0.0) {
                return Err(plan_err(
                    name,
                    format!("range [{}, {}] g must be increasing and ≥ 0", r[0], r[1]),
                ));
            }
        }
        let s = &f.search;
        if s.ci95_width_g.is_nan() || s.ci95_width_g <= 0.0 || s.max_trials == 0 || s.repeats == 0 {
            return Err(plan_err(
                "search",
                "ci95_width_g must be positive, max_trials and repeats ≥ 1",
            ));
        }
        if s.trials_per_round == 0 {
            return Err(plan_err("search.trials_per_round", "must be ≥ 1"));
        }
        if let Some(c) = &f.crystal {
            c.validate().map_err(|m| plan_err("crystal", m))?;
        }
        Ok(Self {
            name: f.name.clone(),
            frequencies_hz: f.frequencies_hz.clone(),
            observable: f.observable,
            sample_every_s: f.sample_every_s,
            limits: f.limits,
            quench: f.quench,
            approach: f.approach,
            a_l: f.a_l,
            a_c: f.a_c,
            search: f.search.clone(),
            first_guess: f.first_guess,
            crystal: f.crystal.clone(),
        })
    }

    /// The same plan with the calibrated early decisions off: every trial runs until the
    /// lab's definition (or the always-safe stops: ≥ `gas_fraction` moving, all at rest)
    /// decides it.
    pub fn without_early_decisions(mut self) -> Self {
        self.a_l.front_won = None;
        self.a_c.front_won = None;
        self
    }

    fn quench_step(&self, freq_hz: f64) -> Step {
        Step::Quench(Quench {
            freq_hz,
            accel_g: self.quench.accel_g,
            duration_s: self.quench.duration_s,
            settle_max_s: self.quench.settle_max_s,
        })
    }

    fn set_accel(&self, freq_hz: f64, accel_g: f64) -> Step {
        Step::SetAccel {
            freq_hz,
            accel_g,
            approach_rate_g_per_s: self.approach.rate_g_per_s,
        }
    }

    /// An a_l trial at (f, Γ): quench, Γ from below, hold, perturb, does the gas persist?
    pub fn a_l_trial(&self, freq_hz: f64, accel_g: f64) -> Vec<Step> {
        vec![
            self.quench_step(freq_hz),
            self.set_accel(freq_hz, accel_g),
            Step::Wait {
                duration_s: self.approach.settle_s,
            },
            Step::Perturb {
                x_cm: self.a_l.perturb.x_cm,
                y_cm: self.a_l.perturb.y_cm,
                speed_m_per_s: self.a_l.perturb.speed_m_per_s,
            },
            Step::Observe {
                observable: self.observable,
                rule: OutcomeRule::GasPersists {
                    persist_s: self.a_l.persist_s,
                    gas_fraction: self.a_l.gas_fraction,
                    min_gas_fraction: self.a_l.min_gas_fraction,
                    front_won: self.a_l.front_won,
                },
                sample_every_s: self.sample_every_s,
            },
            Step::DriveOff,
        ]
    }

    /// An a_c trial at (f, Γ): quench, Γ from below, does the layer melt by itself?
    pub fn a_c_trial(&self, freq_hz: f64, accel_g: f64) -> Vec<Step> {
        vec![
            self.quench_step(freq_hz),
            self.set_accel(freq_hz, accel_g),
            Step::Observe {
                observable: self.observable,
                rule: OutcomeRule::SpontaneousMelt {
                    window_s: self.a_c.window_s,
                    gas_fraction: self.a_c.gas_fraction,
                    front_won: self.a_c.front_won,
                },
                sample_every_s: self.sample_every_s,
            },
            Step::DriveOff,
        ]
    }

    /// Slow up-ramp through the a_c range without perturbation, watching for the melt.
    pub fn up_ramp(&self, freq_hz: f64, g: &FirstGuessSettings) -> Vec<Step> {
        vec![
            self.quench_step(freq_hz),
            self.set_accel(freq_hz, self.a_c.range_g[0]),
            Step::Ramp {
                to_g: self.a_c.range_g[1],
                rate_g_per_s: g.up_rate_g_per_s,
                watch: Some(RampWatch::Melt {
                    fraction: self.a_c.gas_fraction,
                }),
                observable: Some(self.observable),
            },
            Step::DriveOff,
        ]
    }

    /// Slow down-ramp from the gas through the a_l range, watching for the freeze.
    pub fn down_ramp(&self, freq_hz: f64, g: &FirstGuessSettings) -> Vec<Step> {
        vec![
            self.set_accel(freq_hz, g.down_from_g),
            Step::Wait {
                duration_s: DOWN_RAMP_HOLD_S,
            },
            Step::Ramp {
                to_g: self.a_l.range_g[0],
                rate_g_per_s: g.down_rate_g_per_s,
                watch: Some(RampWatch::Freeze {
                    fraction: self.a_l.min_gas_fraction,
                }),
                observable: Some(self.observable),
            },
            Step::DriveOff,
        ]
    }

    /// Checks every step any trial of this scan could run (at the top of each range, where
    /// Γ is highest) against the tighter of the plan's and the rig's limits.
    pub fn check(&self, rig_limits: &Limits) -> Result<(), PlanError> {
        let lim = self.limits.tighter(rig_limits);
        for (i, &f) in self.frequencies_hz.iter().enumerate() {
            let mut lists = vec![
                (TrialKind::ALTrial, self.a_l_trial(f, self.a_l.range_g[1])),
                (TrialKind::ACTrial, self.a_c_trial(f, self.a_c.range_g[1])),
            ];
            if let Some(g) = &self.first_guess {
                lists.push((TrialKind::UpRamp, self.up_ramp(f, g)));
                lists.push((TrialKind::DownRamp, self.down_ramp(f, g)));
            }
            for (kind, steps) in lists {
                let ctx = format!("{f} Hz {}: ", kind_label(kind));
                check_steps(&steps, &lim, &ctx).map_err(|e| PlanError {
                    field: Some(field_for(i, kind, &e)),
                    message: e.to_string(),
                })?;
            }
            if let Some(c) = &self.crystal {
                // The crystal protocols go no higher than the gas they make at `melt_g`, and
                // ramp no faster than they bring it there.
                let steps = [
                    Step::SetAccel {
                        freq_hz: f,
                        accel_g: c.melt_g,
                        approach_rate_g_per_s: c.rate_g_per_s.max(0.5),
                    },
                    Step::DriveOff,
                ];
                let ctx = format!("{f} Hz crystal points: ");
                check_steps(&steps, &lim, &ctx).map_err(|e| plan_err("crystal", e.to_string()))?;
            }
        }
        Ok(())
    }

    /// The steps of a trial of `kind` at `freq_hz` (ramps: no Γ; `None` if the plan has no
    /// first guess for a ramp, or a search trial has no Γ).
    pub fn trial_steps(
        &self,
        kind: TrialKind,
        freq_hz: f64,
        accel_g: Option<f64>,
    ) -> Option<Vec<Step>> {
        Some(match kind {
            TrialKind::ALTrial => self.a_l_trial(freq_hz, accel_g?),
            TrialKind::ACTrial => self.a_c_trial(freq_hz, accel_g?),
            TrialKind::UpRamp => self.up_ramp(freq_hz, self.first_guess.as_ref()?),
            TrialKind::DownRamp => self.down_ramp(freq_hz, self.first_guess.as_ref()?),
        })
    }

    pub(super) fn psi_config(&self, range_g: [f64; 2]) -> PsiConfig {
        PsiConfig {
            grid_step_g: self.search.grid_step_g,
            ci95_width_g: self.search.ci95_width_g,
            max_trials: self.search.max_trials,
            ..PsiConfig::over(range_g)
        }
    }

    pub(super) fn make_search(
        &self,
        range_g: [f64; 2],
        done: &[Trial],
    ) -> Result<Box<dyn ThresholdSearch + Send>, SearchError> {
        Ok(match self.search.method {
            Method::Psi => Box::new(PsiSearch::resume(self.psi_config(range_g), done)?),
            Method::Bisection => Box::new(Bisection::resume(
                BisectionConfig {
                    range_g,
                    repeats: self.search.repeats,
                    width_g: self.search.ci95_width_g,
                },
                done,
            )?),
        })
    }
}

fn kind_label(kind: TrialKind) -> &'static str {
    match kind {
        TrialKind::ALTrial => "a_l trial",
        TrialKind::ACTrial => "a_c trial",
        TrialKind::UpRamp => "up-ramp",
        TrialKind::DownRamp => "down-ramp",
    }
}

/// The scan-file field behind a step's parameter.
fn field_for(freq_index: usize, kind: TrialKind, e: &LimitError) -> String {
    match (e.name, e.param) {
        (_, "freq_hz") => format!("frequencies_hz[{freq_index}]"),
        ("quench", p) => format!("quench.{p}"),
        ("set_accel", "approach_rate_g_per_s") => "approach.rate_g_per_s".into(),
        ("set_accel", _) => match kind {
            TrialKind::ALTrial => "a_l.range_g".into(),
            TrialKind::ACTrial | TrialKind::UpRamp => "a_c.range_g".into(),
            TrialKind::DownRamp => "first_guess.down_from_g".into(),
        },
        ("ramp", "rate_g_per_s") => match kind {
            TrialKind::UpRamp => "first_guess.up_rate_g_per_s".into(),
            _ => "first_guess.down_rate_g_per_s".into(),
        },
        ("ramp", _) => match kind {
            TrialKind::UpRamp => "a_c.range_g".into(),
            _ => "a_l.range_g".into(),
        },
        ("wait", _) => "approach.settle_s".into(),
        ("perturb", p) => format!("a_l.perturb.{p}"),
        ("observe", "sample_every_s") => "sample_every_s".into(),
        ("observe", p) => match kind {
            TrialKind::ALTrial => format!("a_l.{p}"),
            _ => format!("a_c.{p}"),
        },
        (name, _) => name.into(),
    }
}

/// Reads, parses and checks a scan file against `rig_limits` (the tighter of them and the
/// file's own limits applies). Nothing has moved when this returns an error.
pub fn load_scan(path: &Path, rig_limits: &Limits) -> Result<ScanFile, FileError> {
    let text = std::fs::read_to_string(path).map_err(|e| FileError {
        file: path.to_path_buf(),
        line: None,
        field: None,
        message: format!("cannot read: {e}"),
    })?;
    let scan = parse_scan(&text, path)?;
    check_scan(&scan, &text, path, rig_limits)?;
    Ok(scan)
}

/// Checks every step of every trial the scan could run against the limits; errors point at
/// the field in the file responsible for the offending step.
pub fn check_scan(
    scan: &ScanFile,
    text: &str,
    path: &Path,
    rig_limits: &Limits,
) -> Result<(), FileError> {
    ScanPlan::from_file(scan)
        .and_then(|plan| plan.check(rig_limits))
        .map_err(|e| FileError {
            file: path.to_path_buf(),
            line: e
                .field
                .as_deref()
                .and_then(|f| span_of(text, f))
                .map(|s| line_of(text, s.start)),
            field: e.field.clone(),
            message: e.message,
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
name = "t"
frequencies_hz = [40, 80]

[a_l]
range_g = [0.70, 1.00]
perturb = { x_cm = 0.0, y_cm = 0.0, speed_m_per_s = 0.5 }

[a_c]
range_g = [0.80, 1.05]
"#;

    #[test]
    fn good_file_passes_the_lab_limits() {
        let s = parse_scan(GOOD, Path::new("t.toml")).unwrap();
        check_scan(&s, GOOD, Path::new("t.toml"), &Limits::lab()).unwrap();
    }

    #[test]
    fn over_limit_range_is_refused_at_its_line_with_the_step_named() {
        let bad = GOOD.replace("range_g = [0.80, 1.05]", "range_g = [0.80, 3.50]");
        let s = parse_scan(&bad, Path::new("s.toml")).unwrap();
        let e = check_scan(&s, &bad, Path::new("s.toml"), &Limits::lab()).unwrap_err();
        assert_eq!(e.field.as_deref(), Some("a_c.range_g"), "{e}");
        assert_eq!(e.line, Some(10), "{e}");
        assert!(e.message.contains("step 2 (set_accel)"), "{e}");
        assert!(e.message.contains("3.5 g exceeds"), "{e}");
    }

    #[test]
    fn frequency_outside_the_rig_range_is_refused() {
        let s = parse_scan(GOOD, Path::new("s.toml")).unwrap();
        let rig = Limits {
            min_freq_hz: 50.0,
            ..Limits::lab()
        };
        let e = check_scan(&s, GOOD, Path::new("s.toml"), &rig).unwrap_err();
        assert_eq!(e.field.as_deref(), Some("frequencies_hz[0]"), "{e}");
        assert_eq!(e.line, Some(3), "{e}");
        assert!(e.message.contains("step 1 (quench)"), "{e}");
    }

    #[test]
    fn the_shipped_example_loads() {
        let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/hysteresis.toml");
        let s = load_scan(&p, &Limits::lab()).unwrap();
        assert_eq!(
            s.frequencies_hz,
            vec![40.0, 60.0, 80.0, 100.0, 120.0, 140.0]
        );
    }

    #[test]
    fn the_paper_scale_example_loads_with_six_frequencies_in_rounds_of_8() {
        let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/hysteresis-paper.toml");
        let s = load_scan(&p, &Limits::lab()).unwrap();
        assert_eq!(
            s.frequencies_hz,
            vec![40.0, 60.0, 80.0, 100.0, 120.0, 140.0]
        );
        assert_eq!(s.search.trials_per_round, 8);
        let sim = s.sim.as_ref().unwrap();
        assert!(sim.scene.ends_with("paper.toml"), "{sim:?}");
        assert!(s.slurm.is_some());
        ScanPlan::from_file(&s).unwrap();
    }

    #[test]
    fn the_80hz_comparison_examples_load_and_compile() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples");
        for (name, method) in [
            ("threshold-80hz.toml", Method::Psi),
            ("threshold-80hz-bisection.toml", Method::Bisection),
        ] {
            let s = load_scan(&dir.join(name), &Limits::lab()).unwrap();
            assert_eq!(s.frequencies_hz, vec![80.0], "{name}");
            assert_eq!(s.search.method, method, "{name}");
            ScanPlan::from_file(&s).unwrap();
        }
    }

    /// examples/hysteresis-crystal.toml is the shipped scan at three of its frequencies with the
    /// `[crystal]` table at its defaults (the scan that draws Fig. 4 with its open symbols).
    #[test]
    fn the_crystal_example_is_the_scan_with_the_default_crystal_table() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples");
        let with = load_scan(&dir.join("hysteresis-crystal.toml"), &Limits::lab()).unwrap();
        let plain = load_scan(&dir.join("hysteresis.toml"), &Limits::lab()).unwrap();
        assert_eq!(
            with.crystal,
            Some(crate::crystal::points::CrystalPointSettings::default())
        );
        assert_eq!(with.frequencies_hz, vec![40.0, 80.0, 120.0]);
        assert!(
            with.frequencies_hz
                .iter()
                .all(|f| plain.frequencies_hz.contains(f))
        );
        assert_eq!(with.a_l, plain.a_l);
        assert_eq!(with.a_c, plain.a_c);
        assert_eq!(with.search, plain.search);
        ScanPlan::from_file(&with).unwrap();
    }

    /// The `[crystal]` block commented out in examples/hysteresis.toml parses, once
    /// uncommented, to these defaults: the example documents what a bare `[crystal]` does.
    #[test]
    fn the_example_documents_the_crystal_table_and_its_defaults() {
        let p =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/hysteresis.toml");
        let text = std::fs::read_to_string(&p).unwrap();
        let at = text
            .find("# [crystal]")
            .expect("the example shows the [crystal] table");
        let block: String = text[at..]
            .lines()
            .take_while(|l| l.starts_with("# "))
            .map(|l| format!("{}\n", &l[2..]))
            .collect();
        let file = parse_scan(&format!("{}\n{block}", &text[..at]), &p).unwrap();
        assert_eq!(
            file.crystal,
            Some(crate::crystal::points::CrystalPointSettings::default()),
            "{block}"
        );
        // Absent: not measured.
        let plain = parse_scan(&text, &p).unwrap();
        assert_eq!(plain.crystal, None);
    }
}
