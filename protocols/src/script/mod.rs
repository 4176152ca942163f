//! Protocol scripts: custom experiment sequences in Rhai, checked in full before the shaker moves.
//!
//! A lab keeps inventing protocol variants ("quench, then step Γ down 0.005 g every 30 s until a
//! crystal forms, then perturb at three places"); scripts let users write them without
//! recompiling shaker. The script language is [Rhai](https://rhai.rs), embedded and sandboxed
//! ([`engine`]): no file, network or process access, bounded operations and memory.
//!
//! Scripts call step functions whose names carry their units:
//!
//! | function | step |
//! |---|---|
//! | `set_freq_hz(f)` | drive frequency |
//! | `set_accel_g(g)` | Γ, approached from below through the loop |
//! | `ramp(#{ to_g: g, rate_g_per_s: r })` | linear ramp of Γ |
//! | `wait_s(s)` | hold the drive |
//! | `quench()`, `quench(#{ duration_s: s, accel_g: g })` | ≥ 20 s at ≥ 2 g, then off until asleep |
//! | `perturb(#{ x_cm: x, y_cm: y, speed_m_per_s: v })`, `perturb_at_cm(x, y)` | kick the beads near (x, y) |
//! | `observe()` | `#{ time_s, accel_g, gas_area_cm2, moving_fraction }` |
//! | `observe_crystal()` | `#{ time_s, crystal_fraction, regions, area_cm2, largest_region_beads, mean_abs_psi6, at_rest_fraction }`: ψ6 regions of beads at rest (`crate::crystal`); takes one frame interval |
//! | `find_a_l(f)`, `find_a_c(f)`, or with `#{ freq_hz, lo_g, hi_g }` | `#{ estimate_g, ci95_g: [lo, hi], trials }` |
//! | `set_coverage(c)` | bead coverage (simulator rebuilds the layer; the lab asks the operator) |
//! | `record(name, value)` | a named result of the run |
//! | `elapsed_s()`, `max_accel_g()` | the backend's clock since start; the Γ limit |
//!
//! **Check before run** ([`check`]): the script first runs, in full, against the dry-run
//! backend ([`dry_run`]) under every observation [`dry_run::scenarios`] — thresholds low, mid
//! and high, a layer that never melts, one always gas, random observations — recording each step
//! in virtual time. A step outside the [`step::Limits`], a script over its operation, step or
//! time [`Budget`], or any runtime error rejects the script with its line and column, before the
//! real backend gets a single step. [`run`] always checks first, and then checks every step again
//! before the real backend takes it, since a real observation may take a branch no scenario did.
//!
//! Safe points: the daemon may pause or abort before each `quench` and each search
//! ([`backend::StepBackend::safe_point`]), the same places a scan pauses (between trials).

pub mod backend;
pub mod config;
pub mod dry_run;
pub mod engine;
pub mod error;
pub mod rig_backend;
pub mod step;

#[cfg(test)]
mod tests;

use std::sync::{Arc, Mutex};

use serde::{Deserialize, Serialize};

pub use backend::{BackendError, Observation, StepBackend, StepOutcome, ThresholdEstimate};
pub use config::{Budget, Defaults, ScriptConfig};
pub use dry_run::{DryRunBackend, DryRunTiming, ObservationModel, Scenario};
pub use error::{ScriptError, ScriptErrorKind};
pub use rig_backend::{RigBackend, TrialRecipe, limits_from};
pub use step::{DriveState, LimitViolation, Limits, ScriptStep, StepRecord};

use engine::{Host, Mode, lock};

/// A compiled script and its verbatim text (recorded in the run's metadata).
#[derive(Debug, Clone)]
pub struct Script {
    name: String,
    source: String,
    ast: rhai::AST,
}

impl Script {
    /// Compiles `source`; syntax errors and sandbox violations (`import`, `eval`) are reported
    /// with their line and column.
    pub fn compile(name: &str, source: &str, cfg: &ScriptConfig) -> Result<Script, ScriptError> {
        let engine = engine::sandboxed_engine(cfg);
        let mut ast = engine
            .compile(source)
            .map_err(|e| ScriptError::from_parse(&e, name))?;
        ast.set_source(name);
        Ok(Script {
            name: name.to_string(),
            source: source.to_string(),
            ast,
        })
    }

    /// Reads and compiles a `.rhai` file; the file name is used in messages.
    pub fn from_file(path: &std::path::Path, cfg: &ScriptConfig) -> Result<Script, ScriptError> {
        let name = path.display().to_string();
        let source = std::fs::read_to_string(path).map_err(|e| ScriptError {
            kind: ScriptErrorKind::Runtime,
            message: format!("cannot read the script: {e}"),
            script: name.clone(),
            line: None,
            column: None,
            scenario: None,
        })?;
        Script::compile(&name, &source, cfg)
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    /// The script text, verbatim.
    pub fn source(&self) -> &str {
        &self.source
    }
}

/// Whether a protocol file is a script (by its extension).
pub fn is_script_path(path: &std::path::Path) -> bool {
    path.extension().is_some_and(|e| e == "rhai")
}

/// What a run did.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct RunSummary {
    pub steps: Vec<StepRecord>,
    pub records: Vec<(String, serde_json::Value)>,
    /// What the script printed.
    pub log: Vec<String>,
    /// Time the run took on the backend's clock.
    pub elapsed_s: f64,
    /// Largest Γ target the script set.
    pub max_accel_g: f64,
}

/// The dry run under one scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScenarioReport {
    pub scenario: String,
    pub steps: usize,
    pub virtual_time_s: f64,
    pub max_accel_g: f64,
}

/// Runs `script` against `backend` in `mode`, returning the backend and what happened.
fn execute<B: StepBackend + Send + 'static>(
    script: &Script,
    cfg: &ScriptConfig,
    backend: B,
    mode: Mode,
) -> (B, Result<RunSummary, ScriptError>) {
    let t0_s = backend.time_s();
    let host = Arc::new(Mutex::new(Host {
        backend: Some(backend),
        cfg: cfg.clone(),
        state: DriveState::default(),
        steps: Vec::new(),
        records: Vec::new(),
        log: Vec::new(),
        max_accel_g: 0.0,
        fault: None,
        t0_s,
        script_name: script.name.clone(),
    }));
    let mut engine = engine::sandboxed_engine(cfg);
    engine::register(&mut engine, &host, mode);
    let result = engine.run_ast(&script.ast);
    drop(engine);
    let mut h = lock(&host);
    let fault = h.fault.take();
    let outcome = match (fault, result) {
        // A refusal wins even if the script caught something and went on.
        (Some(f), _) => Err(f),
        (None, Err(e)) => Err(ScriptError::from_eval(&e, &script.name, cfg)),
        (None, Ok(())) => Ok(()),
    };
    let mut backend = match h.backend.take() {
        Some(b) => b,
        // The host always holds the backend; only a bug could take it.
        None => unreachable!("script host lost its backend"),
    };
    let summary = RunSummary {
        steps: std::mem::take(&mut h.steps),
        records: std::mem::take(&mut h.records),
        log: std::mem::take(&mut h.log),
        elapsed_s: backend.time_s() - t0_s,
        max_accel_g: h.max_accel_g,
    };
    drop(h);
    match outcome {
        Ok(()) => {
            if mode == Mode::Real {
                backend.safe_stop("script finished");
            }
            (backend, Ok(summary))
        }
        Err(e) => {
            if mode == Mode::Real {
                backend.safe_stop(&e.to_string());
            }
            (backend, Err(e))
        }
    }
}

/// Dry-runs `script` under every scenario; the first refusal rejects it.
pub fn check(script: &Script, cfg: &ScriptConfig) -> Result<Vec<ScenarioReport>, ScriptError> {
    let (lo, hi) = cfg.defaults.search_range_g;
    let mut reports = Vec::new();
    for sc in dry_run::scenarios(lo, hi) {
        let backend = DryRunBackend::new(
            sc.model.clone(),
            cfg.timing.clone(),
            cfg.limits.plate_radius_cm,
        );
        let (_, result) = execute(script, cfg, backend, Mode::DryRun);
        match result {
            Ok(s) => reports.push(ScenarioReport {
                scenario: sc.name,
                steps: s.steps.len(),
                virtual_time_s: s.elapsed_s,
                max_accel_g: s.max_accel_g,
            }),
            Err(mut e) => {
                e.scenario = Some(sc.name);
                return Err(e);
            }
        }
    }
    Ok(reports)
}

/// Checks `script` ([`check`]) and, if it passes, runs it on `backend`, checking every step
/// again before the backend takes it. The backend is stopped safely at the end, and on any
/// refusal or error; a script refused by the check never reaches it.
pub fn run<B: StepBackend + Send + 'static>(
    script: &Script,
    cfg: &ScriptConfig,
    backend: B,
) -> (B, Result<RunSummary, ScriptError>) {
    if let Err(e) = check(script, cfg) {
        return (backend, Err(e));
    }
    execute(script, cfg, backend, Mode::Real)
}

/// Runs `script` on `backend` without the dry run (every step is still checked before it is
/// taken). For benchmarks and for callers that ran [`check`] themselves.
pub fn run_checked_steps_only<B: StepBackend + Send + 'static>(
    script: &Script,
    cfg: &ScriptConfig,
    backend: B,
) -> (B, Result<RunSummary, ScriptError>) {
    execute(script, cfg, backend, Mode::Real)
}
