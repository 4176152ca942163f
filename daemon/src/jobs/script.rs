//! Protocol scripts (`.rhai`) in the queue.
//!
//! A script submitted with `shaker submit FILE.rhai` is compiled when it is parsed and checked
//! in full ([`shaker_protocols::script::check`]: the dry run under every observation scenario)
//! when it is queued and again when it starts, so a script that would leave the shaker's limits
//! is refused before the drive moves, naming its line. It then runs on the same rig as a scan
//! ([`crate::rig::sim::backend`]: by default the simulated bead layer on the guarded simulated
//! shaker; `set_coverage` rebuilds the layer at the new coverage), every step checked again
//! before it is taken. The searches' trial recipe (`find_a_l` / `find_a_c`: 95 % interval, trial
//! budget, windows) comes from the config's `[script]` section. The safe points are a scan's: before each
//! quench and each search trial, where pauses land and aborts stop the run. The script text is
//! recorded verbatim in the run's MCAP metadata (`protocol`), like any protocol file.
//!
//! Not resumable: a script restarted after a crash or an interlock pause runs from the top.

use serde_json::{Value, json};
use shaker_protocols::script::{
    BackendError, RigBackend, Script, ScriptConfig, ScriptErrorKind, ScriptStep, StepBackend,
    StepOutcome, TrialRecipe, limits_from,
};
use shaker_protocols::steps::OutcomeRule;

use crate::rig::limits::daemon_limits;
use crate::rig::sim::backend::SimRigs;
use crate::service::config::{SafetyConfig, ScriptSearchConfig};
use crate::service::job::Job;
use crate::service::run_ctx::{JobError, RunCtx};
use crate::service::safe_point::requested_stop;
use crate::service::sink::Sink;
use crate::service::types::Event;

/// Whether a submitted protocol is a script (by its file name).
pub fn is_script(path: Option<&str>) -> bool {
    path.is_some_and(|p| shaker_protocols::script::is_script_path(std::path::Path::new(p)))
}

/// A compiled script.
#[derive(Debug, Clone)]
pub struct ScriptProtocol {
    pub script: Script,
}

impl PartialEq for ScriptProtocol {
    fn eq(&self, other: &Self) -> bool {
        self.script.name() == other.script.name() && self.script.source() == other.script.source()
    }
}

fn config(max_gamma_g: f64) -> ScriptConfig {
    ScriptConfig {
        limits: limits_from(&daemon_limits(max_gamma_g)),
        ..ScriptConfig::default()
    }
}

impl ScriptProtocol {
    /// Compiles the script (syntax errors and sandbox violations name the line).
    pub fn parse(text: &str, path: &str) -> Result<Self, String> {
        // Compilation does not depend on the limits; `check` applies them.
        let script =
            Script::compile(path, text, &ScriptConfig::default()).map_err(|e| e.to_string())?;
        Ok(Self { script })
    }

    /// The full dry run against the daemon's limits.
    pub fn check(&self, max_gamma_g: f64) -> Result<(), String> {
        shaker_protocols::script::check(&self.script, &config(max_gamma_g))
            .map(|_| ())
            .map_err(|e| e.to_string())
    }

    fn run_script(&self, ctx: &mut RunCtx) -> Result<Value, JobError> {
        let cfg = config(ctx.config.safety.max_gamma_g);
        let rigs = SimRigs::new(ctx)?;
        let guards = rigs.shakers().guards().clone();
        let rig = rigs
            .make(0, None)
            .map_err(|e| JobError::Failed(e.to_string()))?;
        let mut n = 0u64;
        let backend = RigBackend::new(rig, recipe(&ctx.config.script)).with_coverage(move |c| {
            // A new layer at the new coverage (the synthetic layer has none: a new seed) on a
            // new shaker.
            n += 1;
            rigs.make(n, Some(c))
        });
        // Not resumable: a pause reports no finished trials.
        let safe = ctx.safe_point_handle();
        let backend = backend.with_safe_point(move || {
            safe.wait(0)
                .map_err(|stop| BackendError::Aborted(stop.reason()))
        });
        let daemon_backend = Published {
            inner: backend,
            sink: ctx.sink.clone(),
            uid: ctx.uid.clone(),
        };
        let (backend, result) = shaker_protocols::script::run(&self.script, &cfg, daemon_backend);
        match result {
            Ok(summary) => {
                let searches: Vec<Value> = backend
                    .inner
                    .searches
                    .iter()
                    .map(|s| json!({"step": s.step, "result": s.estimate}))
                    .collect();
                Ok(json!({
                    "kind": "script",
                    "script": self.script.name(),
                    "records": summary.records.iter().map(|(k, v)| json!({"name": k, "value": v})).collect::<Vec<_>>(),
                    "searches": searches,
                    "steps": summary.steps.len(),
                    "log": summary.log,
                    "rig_time_s": summary.elapsed_s,
                }))
            }
            Err(e) => {
                let stop = (e.kind == ScriptErrorKind::Backend)
                    .then(|| guards.stopped().or_else(|| requested_stop(&ctx.flags)))
                    .flatten();
                Err(match stop {
                    Some(s) => JobError::Stopped(s),
                    None => JobError::Failed(e.to_string()),
                })
            }
        }
    }
}

/// The searches' trial recipe from the config.
fn recipe(c: &ScriptSearchConfig) -> TrialRecipe {
    let d = TrialRecipe::default();
    TrialRecipe {
        ci95_width_g: c.ci95_width_g,
        max_trials: c.max_trials,
        settle_s: c.settle_s,
        a_l_rule: match d.a_l_rule {
            OutcomeRule::GasPersists {
                gas_fraction,
                min_gas_fraction,
                front_won,
                ..
            } => OutcomeRule::GasPersists {
                persist_s: c.a_l_persist_s,
                gas_fraction,
                min_gas_fraction,
                front_won,
            },
            other => other,
        },
        a_c_rule: match d.a_c_rule {
            OutcomeRule::SpontaneousMelt {
                gas_fraction,
                front_won,
                ..
            } => OutcomeRule::SpontaneousMelt {
                window_s: c.a_c_window_s,
                gas_fraction,
                front_won,
            },
            other => other,
        },
        ..d
    }
}

/// Publishes each script step as a live event before the rig takes it.
struct Published<B> {
    inner: B,
    sink: Sink,
    uid: String,
}

impl<B: StepBackend> StepBackend for Published<B> {
    fn execute(&mut self, step: &ScriptStep) -> Result<StepOutcome, BackendError> {
        self.sink.event(Event::Step {
            uid: self.uid.clone(),
            step: format!(
                "{} {}",
                step.function_name(),
                serde_json::to_string(step).unwrap_or_default()
            ),
            trial: None,
        });
        self.inner.execute(step)
    }
    fn time_s(&self) -> f64 {
        self.inner.time_s()
    }
    fn safe_point(&mut self) -> Result<(), BackendError> {
        self.inner.safe_point()
    }
    fn safe_stop(&mut self, reason: &str) {
        self.inner.safe_stop(reason)
    }
}

impl Job for ScriptProtocol {
    fn kind(&self) -> &'static str {
        "script"
    }
    fn check_limits(&self, safety: &SafetyConfig) -> Result<(), String> {
        self.check(safety.max_gamma_g)
    }
    fn run(&self, ctx: &mut RunCtx) -> Result<Value, JobError> {
        self.run_script(ctx)
    }
}
