//! The sandboxed Rhai engine and the script functions bound to a [`StepBackend`].
//!
//! The engine starts from `Engine::new_raw` and gets only pure packages (arithmetic, logic,
//! maths, strings, arrays, maps, iterators): no `print` to stdout, no `sleep`, no time, no
//! `eval`, no `import` (and a module resolver that resolves nothing). Every limit Rhai offers is
//! set: operations, string, array and map sizes (nested data counted), call depth, expression
//! depth, variables and functions. The script functions turn each call into a [`ScriptStep`],
//! check it against the limits and the budgets, and only then hand it to the backend. The first
//! refusal is remembered: the error raised is not catchable (`try`/`catch` cannot swallow it),
//! and every later step fails too.

use std::sync::{Arc, Mutex, MutexGuard, OnceLock, PoisonError};
use std::time::Instant;

use rhai::module_resolvers::DummyModuleResolver;
use rhai::packages::{
    ArithmeticPackage, BasicArrayPackage, BasicFnPackage, BasicIteratorPackage, BasicMapPackage,
    BasicMathPackage, BasicStringPackage, LogicPackage, MoreStringPackage, Package,
};
use rhai::{Dynamic, Engine, EvalAltResult, Map, NativeCallContext, Position, Shared};

use super::backend::{StepBackend, StepOutcome};
use super::config::ScriptConfig;
use super::error::{ScriptError, ScriptErrorKind};
use super::step::StepRecord;
use super::step::{DriveState, ScriptStep};

type RhaiResult<T> = Result<T, Box<EvalAltResult>>;

/// The pure packages scripts get, built once.
fn packages() -> &'static [Shared<rhai::Module>] {
    static PACKAGES: OnceLock<Vec<Shared<rhai::Module>>> = OnceLock::new();
    PACKAGES.get_or_init(|| {
        vec![
            ArithmeticPackage::new().as_shared_module(),
            LogicPackage::new().as_shared_module(),
            BasicMathPackage::new().as_shared_module(),
            BasicStringPackage::new().as_shared_module(),
            MoreStringPackage::new().as_shared_module(),
            BasicArrayPackage::new().as_shared_module(),
            BasicMapPackage::new().as_shared_module(),
            BasicIteratorPackage::new().as_shared_module(),
            BasicFnPackage::new().as_shared_module(),
        ]
    })
}

/// An engine with the sandbox and the budgets of `cfg`, but no script functions yet.
pub(crate) fn sandboxed_engine(cfg: &ScriptConfig) -> Engine {
    let b = &cfg.budget;
    let mut engine = Engine::new_raw();
    for p in packages() {
        engine.register_global_module(p.clone());
    }
    engine
        .set_module_resolver(DummyModuleResolver::new())
        .disable_symbol("import")
        .disable_symbol("export")
        .disable_symbol("eval")
        .set_strict_variables(true)
        .set_fail_on_invalid_map_property(true)
        .set_max_operations(b.max_operations)
        .set_max_string_size(b.max_string_bytes)
        .set_max_array_size(b.max_array_len)
        .set_max_map_size(b.max_map_len)
        .set_max_call_levels(b.max_call_levels)
        .set_max_expr_depths(b.max_expr_depth, b.max_expr_depth / 2)
        .set_max_variables(b.max_variables)
        .set_max_functions(b.max_functions)
        .set_max_modules(0);
    engine
}

/// Which run this is: the dry run does not get wall-clock time; the real run does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Mode {
    DryRun,
    Real,
}

/// The state script functions share: the backend, the drive state and what was done.
pub(crate) struct Host<B> {
    pub backend: Option<B>,
    pub cfg: ScriptConfig,
    pub state: DriveState,
    pub steps: Vec<StepRecord>,
    pub records: Vec<(String, serde_json::Value)>,
    pub log: Vec<String>,
    pub max_accel_g: f64,
    /// The first refusal; once set, every step fails.
    pub fault: Option<ScriptError>,
    pub t0_s: f64,
    pub script_name: String,
}

pub(crate) type SharedHost<B> = Arc<Mutex<Host<B>>>;

pub(crate) fn lock<B>(host: &SharedHost<B>) -> MutexGuard<'_, Host<B>> {
    // A panic in a backend poisons the lock; the state is still the best record we have.
    host.lock().unwrap_or_else(PoisonError::into_inner)
}

fn terminate(message: String, pos: Position) -> Box<EvalAltResult> {
    // ErrorTerminated is not catchable by the script's try/catch.
    EvalAltResult::ErrorTerminated(Dynamic::from(message), pos).into()
}

fn runtime(message: String, pos: Position) -> Box<EvalAltResult> {
    EvalAltResult::ErrorRuntime(Dynamic::from(message), pos).into()
}

impl<B: StepBackend> Host<B> {
    fn refuse(
        &mut self,
        kind: ScriptErrorKind,
        message: String,
        pos: Position,
    ) -> Box<EvalAltResult> {
        let err = ScriptError::at(kind, message.clone(), &self.script_name, pos);
        self.fault.get_or_insert(err);
        terminate(message, pos)
    }

    /// Checks `step` against the limits and budgets, then takes it on the backend.
    fn step(&mut self, pos: Position, step: ScriptStep) -> RhaiResult<StepOutcome> {
        if let Some(f) = &self.fault {
            return Err(terminate(
                format!("script already refused: {}", f.message),
                pos,
            ));
        }
        let Some(backend) = self.backend.as_mut() else {
            return Err(terminate("no backend".into(), pos));
        };
        let budget = &self.cfg.budget;
        if self.steps.len() >= budget.max_steps {
            let msg = format!(
                "more than {} steps: an unbounded loop? (step budget)",
                budget.max_steps
            );
            return Err(self.refuse(ScriptErrorKind::Budget, msg, pos));
        }
        if let Err(v) = self.cfg.limits.check(&step, &self.state) {
            return Err(self.refuse(ScriptErrorKind::Limit, v.to_string(), pos));
        }
        let elapsed_s = backend.time_s() - self.t0_s;
        let planned_s = match step {
            ScriptStep::Wait { duration_s } => duration_s,
            _ => 0.0,
        };
        if elapsed_s + planned_s > budget.max_time_s {
            let msg = format!(
                "{}: the script would run past its time budget of {} s (at {:.0} s): an unbounded loop?",
                step.function_name(),
                budget.max_time_s,
                elapsed_s + planned_s
            );
            return Err(self.refuse(ScriptErrorKind::Budget, msg, pos));
        }
        let starts_trial = matches!(
            step,
            ScriptStep::Quench { .. } | ScriptStep::FindAL { .. } | ScriptStep::FindAC { .. }
        );
        if starts_trial && let Err(e) = backend.safe_point() {
            return Err(self.refuse(ScriptErrorKind::Backend, e.to_string(), pos));
        }
        let t_s = elapsed_s;
        let outcome = match backend.execute(&step) {
            Ok(o) => o,
            Err(e) => {
                let msg = format!("{}: {e}", step.function_name());
                return Err(self.refuse(ScriptErrorKind::Backend, msg, pos));
            }
        };
        self.state = self.state.after(&step);
        if let ScriptStep::SetAccel { accel_g } | ScriptStep::Ramp { to_g: accel_g, .. } = step {
            self.max_accel_g = self.max_accel_g.max(accel_g);
        }
        if let ScriptStep::Record { name, value } = &step {
            self.records.push((name.clone(), value.clone()));
        }
        self.steps.push(StepRecord {
            line: pos.line(),
            column: pos.position(),
            t_s,
            step,
        });
        Ok(outcome)
    }
}

/// A number argument (scripts write `wait_s(30)` as readily as `wait_s(30.0)`).
fn number(what: &str, v: &Dynamic, pos: Position) -> RhaiResult<f64> {
    if let Ok(x) = v.as_float() {
        return Ok(x);
    }
    if let Ok(i) = v.as_int() {
        return Ok(i as f64);
    }
    Err(runtime(
        format!("{what} must be a number, got {}", v.type_name()),
        pos,
    ))
}

/// Named arguments: a map whose keys (units in their names) must all be known.
struct Args<'a> {
    function: &'static str,
    map: &'a Map,
    pos: Position,
}

impl<'a> Args<'a> {
    fn new(
        function: &'static str,
        map: &'a Map,
        known: &[&str],
        pos: Position,
    ) -> RhaiResult<Self> {
        for k in map.keys() {
            if !known.contains(&k.as_str()) {
                return Err(runtime(
                    format!(
                        "{function}: unknown argument `{k}` (known: {})",
                        known.join(", ")
                    ),
                    pos,
                ));
            }
        }
        Ok(Args { function, map, pos })
    }

    fn get(&self, key: &str, default: Option<f64>) -> RhaiResult<f64> {
        match (self.map.get(key), default) {
            (Some(v), _) => number(&format!("{}: {key}", self.function), v, self.pos),
            (None, Some(d)) => Ok(d),
            (None, None) => Err(runtime(
                format!("{}: missing argument `{key}`", self.function),
                self.pos,
            )),
        }
    }
}

/// A script value as JSON, for `record`.
fn to_json(v: &Dynamic) -> serde_json::Value {
    use serde_json::Value;
    if v.is_unit() {
        return Value::Null;
    }
    if let Ok(b) = v.as_bool() {
        return Value::Bool(b);
    }
    if let Ok(i) = v.as_int() {
        return Value::from(i);
    }
    if let Ok(x) = v.as_float() {
        return serde_json::Number::from_f64(x).map_or(Value::Null, Value::Number);
    }
    if let Ok(a) = v.as_array_ref() {
        return Value::Array(a.iter().map(to_json).collect());
    }
    if let Ok(m) = v.as_map_ref() {
        return Value::Object(m.iter().map(|(k, v)| (k.to_string(), to_json(v))).collect());
    }
    Value::String(v.to_string())
}

fn outcome_to_dynamic(o: StepOutcome) -> Dynamic {
    match o {
        StepOutcome::Done => Dynamic::UNIT,
        StepOutcome::Observed(obs) => {
            let mut m = Map::new();
            m.insert("time_s".into(), Dynamic::from_float(obs.time_s));
            m.insert("accel_g".into(), Dynamic::from_float(obs.accel_g));
            m.insert("gas_area_cm2".into(), Dynamic::from_float(obs.gas_area_cm2));
            m.insert(
                "moving_fraction".into(),
                Dynamic::from_float(obs.moving_fraction),
            );
            Dynamic::from_map(m)
        }
        StepOutcome::Crystal(c) => {
            let mut m = Map::new();
            m.insert("time_s".into(), Dynamic::from_float(c.t_s));
            m.insert(
                "crystal_fraction".into(),
                Dynamic::from_float(c.crystal_fraction),
            );
            m.insert("regions".into(), Dynamic::from_int(c.regions as rhai::INT));
            m.insert("area_cm2".into(), Dynamic::from_float(c.area_cm2));
            m.insert(
                "largest_region_beads".into(),
                Dynamic::from_int(c.largest_region_beads as rhai::INT),
            );
            m.insert("mean_abs_psi6".into(), Dynamic::from_float(c.mean_abs_psi6));
            m.insert(
                "at_rest_fraction".into(),
                Dynamic::from_float(c.at_rest_fraction),
            );
            Dynamic::from_map(m)
        }
        StepOutcome::Threshold(t) => {
            let mut m = Map::new();
            m.insert("estimate_g".into(), Dynamic::from_float(t.estimate_g));
            m.insert(
                "ci95_g".into(),
                Dynamic::from_array(vec![
                    Dynamic::from_float(t.ci95_g[0]),
                    Dynamic::from_float(t.ci95_g[1]),
                ]),
            );
            m.insert("trials".into(), Dynamic::from_int(t.trials as rhai::INT));
            Dynamic::from_map(m)
        }
    }
}

/// Registers the script functions on `engine`, bound to `host`.
pub(crate) fn register<B: StepBackend + Send + 'static>(
    engine: &mut Engine,
    host: &SharedHost<B>,
    mode: Mode,
) {
    let (limits, defaults) = {
        let h = lock(host);
        (h.cfg.limits.clone(), h.cfg.defaults.clone())
    };

    macro_rules! step_fn {
        ($name:literal, |$pos:ident $(, $arg:ident)*| $make:expr) => {{
            let h = host.clone();
            engine.register_fn(
                $name,
                move |ctx: NativeCallContext $(, $arg: Dynamic)*| -> RhaiResult<Dynamic> {
                    let $pos = ctx.call_position();
                    let step: ScriptStep = $make;
                    lock(&h).step($pos, step).map(outcome_to_dynamic)
                },
            );
        }};
    }

    step_fn!("set_freq_hz", |pos, f| ScriptStep::SetFreq {
        freq_hz: number("set_freq_hz: freq_hz", &f, pos)?
    });
    step_fn!("set_accel_g", |pos, g| ScriptStep::SetAccel {
        accel_g: number("set_accel_g: accel_g", &g, pos)?
    });
    step_fn!("wait_s", |pos, s| ScriptStep::Wait {
        duration_s: number("wait_s: duration_s", &s, pos)?
    });
    step_fn!("set_coverage", |pos, c| ScriptStep::SetCoverage {
        coverage: number("set_coverage: coverage", &c, pos)?
    });
    step_fn!("observe", |_pos| ScriptStep::Observe);
    step_fn!("observe_crystal", |_pos| ScriptStep::ObserveCrystal);

    let d = defaults.clone();
    step_fn!("quench", |_pos| ScriptStep::Quench {
        duration_s: d.quench_s,
        accel_g: d.quench_g
    });
    let d = defaults.clone();
    step_fn!("quench", |pos, opts| {
        let m = map_arg("quench", &opts, pos)?;
        let a = Args::new("quench", &m, &["duration_s", "accel_g"], pos)?;
        ScriptStep::Quench {
            duration_s: a.get("duration_s", Some(d.quench_s))?,
            accel_g: a.get("accel_g", Some(d.quench_g))?,
        }
    });
    step_fn!("ramp", |pos, opts| {
        let m = map_arg("ramp", &opts, pos)?;
        let a = Args::new("ramp", &m, &["to_g", "rate_g_per_s"], pos)?;
        ScriptStep::Ramp {
            to_g: a.get("to_g", None)?,
            rate_g_per_s: a.get("rate_g_per_s", None)?,
        }
    });
    let d = defaults.clone();
    step_fn!("perturb", |pos, opts| {
        let m = map_arg("perturb", &opts, pos)?;
        let a = Args::new("perturb", &m, &["x_cm", "y_cm", "speed_m_per_s"], pos)?;
        ScriptStep::Perturb {
            x_cm: a.get("x_cm", None)?,
            y_cm: a.get("y_cm", None)?,
            speed_m_per_s: a.get("speed_m_per_s", Some(d.perturb_speed_m_per_s))?,
        }
    });
    let d = defaults.clone();
    step_fn!("perturb_at_cm", |pos, x, y| ScriptStep::Perturb {
        x_cm: number("perturb_at_cm: x_cm", &x, pos)?,
        y_cm: number("perturb_at_cm: y_cm", &y, pos)?,
        speed_m_per_s: d.perturb_speed_m_per_s,
    });
    for upper in [false, true] {
        let name: &'static str = if upper { "find_a_c" } else { "find_a_l" };
        let make = move |freq_hz: f64, lo_g: f64, hi_g: f64| {
            if upper {
                ScriptStep::FindAC {
                    freq_hz,
                    lo_g,
                    hi_g,
                }
            } else {
                ScriptStep::FindAL {
                    freq_hz,
                    lo_g,
                    hi_g,
                }
            }
        };
        let (lo, hi) = defaults.search_range_g;
        let h = host.clone();
        engine.register_fn(
            name,
            move |ctx: NativeCallContext, f: Dynamic| -> RhaiResult<Dynamic> {
                let pos = ctx.call_position();
                let f = if f.is_map() {
                    let m = map_arg(name, &f, pos)?;
                    let a = Args::new(name, &m, &["freq_hz", "lo_g", "hi_g"], pos)?;
                    make(
                        a.get("freq_hz", None)?,
                        a.get("lo_g", Some(lo))?,
                        a.get("hi_g", Some(hi))?,
                    )
                } else {
                    make(number(&format!("{name}: freq_hz"), &f, pos)?, lo, hi)
                };
                lock(&h).step(pos, f).map(outcome_to_dynamic)
            },
        );
    }
    let h = host.clone();
    engine.register_fn(
        "record",
        move |ctx: NativeCallContext, name: &str, value: Dynamic| -> RhaiResult<Dynamic> {
            let step = ScriptStep::Record {
                name: name.to_string(),
                value: to_json(&value),
            };
            lock(&h)
                .step(ctx.call_position(), step)
                .map(outcome_to_dynamic)
        },
    );
    let h = host.clone();
    engine.register_fn("elapsed_s", move || -> f64 {
        let h = lock(&h);
        h.backend.as_ref().map_or(0.0, |b| b.time_s()) - h.t0_s
    });
    engine.register_fn("max_accel_g", move || limits.max_accel_g);

    let h = host.clone();
    let max_log = cfg_max_log(host);
    engine.on_print(move |s| {
        let mut h = lock(&h);
        if h.log.len() < max_log {
            h.log.push(s.to_string());
        }
    });
    engine.on_debug(|_, _, _| {});

    if mode == Mode::DryRun {
        // Each operation is bounded, but some (string and array functions) are not cheap: a
        // wall-clock guard keeps the check itself bounded too.
        let max_wall_s = lock(host).cfg.budget.max_check_wall_s;
        let start = Instant::now();
        engine.on_progress(move |ops| {
            if ops % 1024 == 0 && start.elapsed().as_secs_f64() > max_wall_s {
                Some(Dynamic::from(format!(
                    "the check took longer than {max_wall_s} s of wall time"
                )))
            } else {
                None
            }
        });
    }
}

fn cfg_max_log<B>(host: &SharedHost<B>) -> usize {
    lock(host).cfg.budget.max_log_lines
}

fn map_arg(function: &str, v: &Dynamic, pos: Position) -> RhaiResult<Map> {
    v.as_map_ref().map(|m| m.clone()).map_err(|t| {
        runtime(
            format!("{function}: expected named arguments #{{...}}, got {t}"),
            pos,
        )
    })
}
