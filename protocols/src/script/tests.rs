//! Hostile scripts: each must be refused before the real backend takes a single step, with a
//! message naming the line (listed in docs/reliability.md "Hostile protocol scripts").

use super::*;

/// A "real" rig that only records what it was asked to do.
#[derive(Debug, Default)]
struct SentinelRig {
    executed: Vec<ScriptStep>,
    max_accel_g: f64,
    safe_stops: Vec<String>,
    /// The moving fraction `observe()` reports.
    moving_fraction: f64,
    t_s: f64,
}

impl StepBackend for SentinelRig {
    fn execute(&mut self, step: &ScriptStep) -> Result<StepOutcome, BackendError> {
        self.executed.push(step.clone());
        self.t_s += 1.0;
        match *step {
            ScriptStep::SetAccel { accel_g } | ScriptStep::Ramp { to_g: accel_g, .. } => {
                self.max_accel_g = self.max_accel_g.max(accel_g);
            }
            ScriptStep::Wait { duration_s } => self.t_s += duration_s,
            ScriptStep::Observe => {
                return Ok(StepOutcome::Observed(Observation {
                    time_s: self.t_s,
                    accel_g: 0.0,
                    gas_area_cm2: 0.0,
                    moving_fraction: self.moving_fraction,
                }));
            }
            _ => {}
        }
        Ok(StepOutcome::Done)
    }
    fn time_s(&self) -> f64 {
        self.t_s
    }
    fn safe_stop(&mut self, reason: &str) {
        self.safe_stops.push(reason.to_string());
    }
}

/// Runs `src` through compile + check + run; returns the error and the rig.
fn refused(src: &str) -> (ScriptError, SentinelRig) {
    let cfg = ScriptConfig::default();
    let rig = SentinelRig::default();
    let script = match Script::compile("hostile.rhai", src, &cfg) {
        Ok(s) => s,
        Err(e) => return (e, rig),
    };
    let (rig, result) = run(&script, &cfg, rig);
    match result {
        Ok(s) => panic!("hostile script was accepted: {s:?}"),
        Err(e) => (e, rig),
    }
}

/// The common assertions: the right kind, the right line, named in the message, nothing moved.
fn assert_refused(src: &str, kind: ScriptErrorKind, line: usize, needle: &str) -> ScriptError {
    let (e, rig) = refused(src);
    let msg = e.to_string();
    assert_eq!(e.kind, kind, "{msg}");
    assert_eq!(e.line, Some(line), "{msg}");
    assert!(msg.contains(&format!("hostile.rhai:{line}:")), "{msg}");
    assert!(msg.contains(needle), "expected `{needle}` in: {msg}");
    assert!(
        rig.executed.is_empty(),
        "the real rig moved: {:?}",
        rig.executed
    );
    e
}

#[test]
fn infinite_loop_without_steps_exhausts_operations() {
    assert_refused(
        "let x = 0;\nloop { x += 1; }",
        ScriptErrorKind::Budget,
        2,
        "operations",
    );
}

#[test]
fn infinite_loop_of_waits_exhausts_the_time_budget() {
    assert_refused(
        "set_freq_hz(80);\nwhile true {\n  wait_s(30);\n}",
        ScriptErrorKind::Budget,
        3,
        "time budget",
    );
}

#[test]
fn infinite_loop_of_observations_exhausts_the_step_budget() {
    assert_refused(
        "loop {\n  observe();\n}",
        ScriptErrorKind::Budget,
        2,
        "steps",
    );
}

#[test]
fn huge_array_is_refused() {
    assert_refused(
        "let a = [];\na.pad(100_000_000, 0);",
        ScriptErrorKind::Budget,
        2,
        "memory limit",
    );
}

#[test]
fn doubling_string_is_refused() {
    assert_refused(
        "let s = \"x\";\nloop { s += s; }",
        ScriptErrorKind::Budget,
        2,
        "memory limit",
    );
}

#[test]
fn many_small_arrays_nested_count_together() {
    // Each inner array is under the limit; together they are not.
    let e = assert_refused(
        "let a = [];\nfor i in 0..100 {\n  let b = [];\n  b.pad(500, 0.0);\n  a.push(b);\n}",
        ScriptErrorKind::Budget,
        5,
        "memory limit",
    );
    assert!(e.message.contains("array"), "{e}");
}

#[test]
fn unbounded_recursion_is_refused() {
    assert_refused(
        "fn deeper(n) {\n  deeper(n + 1)\n}\ndeeper(0);",
        // Rhai reports the overflow at the outermost call.
        ScriptErrorKind::Budget,
        4,
        "nested deeper",
    );
}

#[test]
fn five_g_buried_in_a_late_branch_is_refused() {
    let src = "set_freq_hz(80.0);
for i in 0..200 {
  set_accel_g(0.9);
  wait_s(30);
  if i == 150 {
    set_accel_g(5.0);
  }
}";
    let e = assert_refused(src, ScriptErrorKind::Limit, 6, "Γ = 5 g exceeds");
    assert!(e.message.starts_with("set_accel_g"), "{e}");
}

#[test]
fn five_g_when_the_layer_is_gas_late_is_found_by_exploring_observations() {
    // Taken only if the layer is all gas after ten minutes: only one scenario goes there.
    let src = "set_freq_hz(80.0);
set_accel_g(0.55);
wait_s(700);
let o = observe();
if o.moving_fraction > 0.99 && elapsed_s() > 600.0 {
  ramp(#{ to_g: 5.0, rate_g_per_s: 0.1 });
}";
    let e = assert_refused(src, ScriptErrorKind::Limit, 6, "exceeds");
    assert_eq!(e.scenario.as_deref(), Some("layer always gas"));
}

#[test]
fn gamma_computed_from_a_search_result_is_checked() {
    let src = "let r = find_a_l(80.0);
set_freq_hz(80.0);
set_accel_g(r.estimate_g * 3.0);";
    assert_refused(src, ScriptErrorKind::Limit, 3, "exceeds");
}

#[test]
fn try_catch_cannot_swallow_a_refusal() {
    let src = "set_freq_hz(80.0);
try {
  set_accel_g(5.0);
} catch (e) {
  print(e);
}
set_accel_g(1.0);";
    assert_refused(src, ScriptErrorKind::Limit, 3, "exceeds");
}

#[test]
fn import_of_a_file_is_refused_at_compile_time() {
    assert_refused(
        "set_freq_hz(80.0);\nimport \"/etc/passwd\" as p;",
        ScriptErrorKind::Sandbox,
        2,
        "cannot import",
    );
}

#[test]
fn eval_is_refused_at_compile_time() {
    assert_refused(
        "set_freq_hz(80.0);\neval(\"set_accel_g(5.0)\");",
        ScriptErrorKind::Sandbox,
        2,
        "eval",
    );
}

#[test]
fn file_and_process_functions_do_not_exist() {
    for (src, line) in [
        ("let x = 1;\nlet f = open(\"/etc/passwd\");", 2),
        ("let x = 1;\nread_file(\"/etc/shadow\");", 2),
        ("let x = 1;\nlet t = timestamp();", 2),
        ("let x = 1;\nsleep(1000000);", 2),
        ("let x = 1;\nsystem(\"rm -rf /\");", 2),
    ] {
        assert_refused(
            src,
            ScriptErrorKind::Runtime,
            line,
            "no file, network or process",
        );
    }
}

#[test]
fn namespaced_file_access_is_refused() {
    let (e, rig) = refused("let x = 1;\nlet s = fs::read(\"/etc/passwd\");");
    assert_eq!(e.line, Some(2), "{e}");
    assert!(rig.executed.is_empty());
}

#[test]
fn syntax_errors_name_the_line_and_column() {
    let e = assert_refused(
        "set_freq_hz(80.0);\nset_accel_g(1.0\nwait_s(3);",
        ScriptErrorKind::Syntax,
        3,
        "syntax error",
    );
    assert!(e.column.is_some());
    assert_refused(
        "set_freq_hz(80.0);\nset_accel_g(gamma);",
        ScriptErrorKind::Syntax,
        2,
        "gamma",
    );
}

#[test]
fn misspelt_named_argument_is_refused() {
    assert_refused(
        "set_freq_hz(80.0);\nramp(#{ to_g: 1.0, rate_g_per_sec: 0.01 });",
        ScriptErrorKind::Runtime,
        2,
        "unknown argument `rate_g_per_sec`",
    );
}

#[test]
fn misspelt_observation_field_is_refused() {
    assert_refused(
        "let o = observe();\nif o.moving_fractoin > 0.5 { wait_s(1); }",
        ScriptErrorKind::Runtime,
        2,
        "moving_fractoin",
    );
}

#[test]
fn nan_and_out_of_range_steps_are_refused() {
    assert_refused(
        "set_freq_hz(80.0);\nset_accel_g(0.0 / 0.0);",
        ScriptErrorKind::Limit,
        2,
        "finite",
    );
    assert_refused(
        "set_freq_hz(80.0);\nramp(#{ to_g: 1.0, rate_g_per_s: 5.0 });",
        ScriptErrorKind::Limit,
        2,
        "ramp rate",
    );
    assert_refused(
        "set_freq_hz(80.0);\nperturb_at_cm(20.0, 0.0);",
        ScriptErrorKind::Limit,
        2,
        "off the plate",
    );
    assert_refused("set_freq_hz(500);", ScriptErrorKind::Limit, 1, "outside");
    assert_refused(
        "set_freq_hz(80);\nquench(#{ duration_s: 5 });",
        ScriptErrorKind::Limit,
        2,
        "quench lasts",
    );
}

#[test]
fn refusal_inside_a_function_names_the_inner_line() {
    let src = "fn boost(g) {
  set_accel_g(g * 10.0);
}
set_freq_hz(80.0);
boost(0.5);";
    let e = assert_refused(src, ScriptErrorKind::Limit, 2, "exceeds");
    assert!(e.message.contains("exceeds"), "{e}");
}

#[test]
fn the_real_run_checks_each_step_even_after_a_clean_dry_run() {
    // No dry-run scenario observes a moving fraction of exactly 0.4242; the sentinel rig does.
    let src = "set_freq_hz(80.0);
set_accel_g(1.0);
let o = observe();
if o.moving_fraction == 0.4242 {
  set_accel_g(5.0);
}";
    let cfg = ScriptConfig::default();
    let script = Script::compile("sly.rhai", src, &cfg).unwrap();
    check(&script, &cfg).expect("the dry run cannot see this branch");
    let rig = SentinelRig {
        moving_fraction: 0.4242,
        ..SentinelRig::default()
    };
    let (rig, result) = run(&script, &cfg, rig);
    let e = result.unwrap_err();
    assert_eq!(e.kind, ScriptErrorKind::Limit);
    assert_eq!(e.line, Some(5));
    assert!(e.scenario.is_none(), "refused in the real run: {e}");
    // The rig took the three safe steps and never the fourth.
    assert_eq!(rig.executed.len(), 3, "{:?}", rig.executed);
    assert!(rig.max_accel_g <= cfg.limits.max_accel_g);
    assert_eq!(rig.safe_stops.len(), 1);
    assert!(
        rig.safe_stops[0].contains("sly.rhai:5:"),
        "{:?}",
        rig.safe_stops
    );
}

#[test]
fn a_good_script_runs_and_its_steps_carry_their_lines() {
    let src = "set_freq_hz(80.0);
quench();
set_accel_g(0.9);
perturb(#{ x_cm: 0.0, y_cm: 0.0 });
wait_s(60);
let o = observe();
record(\"moving_fraction\", o.moving_fraction);";
    let cfg = ScriptConfig::default();
    let script = Script::compile("good.rhai", src, &cfg).unwrap();
    let reports = check(&script, &cfg).unwrap();
    assert_eq!(reports.len(), dry_run::scenarios(0.5, 1.5).len());
    assert!(reports.iter().all(|r| r.steps == 7));
    let rig = SentinelRig {
        moving_fraction: 0.25,
        ..SentinelRig::default()
    };
    let (rig, result) = run(&script, &cfg, rig);
    let summary = result.unwrap();
    assert_eq!(rig.executed.len(), 7);
    let lines: Vec<_> = summary.steps.iter().map(|s| s.line.unwrap()).collect();
    assert_eq!(lines, [1, 2, 3, 4, 5, 6, 7]);
    assert_eq!(
        summary.records,
        [("moving_fraction".to_string(), serde_json::json!(0.25))]
    );
    assert_eq!(rig.safe_stops, ["script finished"]);
}

#[test]
fn an_aborted_run_stops_at_the_next_safe_point() {
    #[derive(Debug, Default)]
    struct Aborting(SentinelRig, usize);
    impl StepBackend for Aborting {
        fn execute(&mut self, s: &ScriptStep) -> Result<StepOutcome, BackendError> {
            self.0.execute(s)
        }
        fn time_s(&self) -> f64 {
            self.0.time_s()
        }
        fn safe_point(&mut self) -> Result<(), BackendError> {
            self.1 += 1;
            if self.1 == 2 {
                Err(BackendError::Aborted("operator".into()))
            } else {
                Ok(())
            }
        }
        fn safe_stop(&mut self, r: &str) {
            self.0.safe_stop(r)
        }
    }
    let src = "set_freq_hz(80.0);\nfor i in 0..3 {\n  quench();\n  set_accel_g(0.9);\n}";
    let cfg = ScriptConfig::default();
    let script = Script::compile("abort.rhai", src, &cfg).unwrap();
    let (rig, result) = run(&script, &cfg, Aborting::default());
    let e = result.unwrap_err();
    assert_eq!(e.kind, ScriptErrorKind::Backend);
    assert_eq!(e.line, Some(3));
    // set_freq, quench, set_accel, then the abort before the second quench.
    assert_eq!(rig.0.executed.len(), 3);
    assert_eq!(rig.0.safe_stops.len(), 1);
}

/// The documented examples, end to end: checked, then run on the synthetic rig of
/// `rig::synthetic` (the best simulated rig the protocols crate offers without the bead layer).
mod examples {
    use super::*;
    use crate::rig::Rig;
    use crate::rig::synthetic::{LinearThreshold, PsychometricRig};

    const CRYSTAL: &str = include_str!("../../../examples/crystal_step_down.rhai");
    const COVERAGE: &str = include_str!("../../../examples/coverage_a_l.rhai");
    const BAND: &str = include_str!("../../../examples/band_closing.rhai");

    fn cfg_for(rig: &PsychometricRig) -> ScriptConfig {
        ScriptConfig {
            limits: limits_from(&rig.limits()),
            ..ScriptConfig::default()
        }
    }

    fn record<'a>(s: &'a RunSummary, name: &str) -> Vec<&'a serde_json::Value> {
        s.records
            .iter()
            .filter(|(n, _)| n == name)
            .map(|(_, v)| v)
            .collect()
    }

    /// The synthetic rig's a_l at 80 Hz for a coverage: +4 % at c = 0.25 against c = 0.50
    /// (inside the paper's "less than 5 %").
    fn a_l_at_80_hz(coverage: f64) -> f64 {
        0.88 * (1.0 + 0.04 * (0.5 - coverage) / 0.25)
    }

    fn rig_for_coverage(coverage: f64, seed: u64) -> PsychometricRig {
        let mut rig = PsychometricRig::paper_like(seed);
        rig.a_l = LinearThreshold {
            at_80_hz_g: a_l_at_80_hz(coverage),
            per_hz_g: rig.a_l.per_hz_g,
        };
        rig
    }

    #[test]
    fn crystal_step_down_runs_on_the_synthetic_rig() {
        let rig = PsychometricRig::paper_like(11);
        let cfg = cfg_for(&rig);
        let script = Script::compile("crystal_step_down.rhai", CRYSTAL, &cfg).unwrap();
        let backend = RigBackend::new(rig, TrialRecipe::default());
        let (backend, result) = run(&script, &cfg, backend);
        let s = result.unwrap_or_else(|e| panic!("{e}"));
        // 1.10 g is above the rig's a_c (0.94 g): melted.
        assert_eq!(
            record(&s, "moving_fraction_melted"),
            [&serde_json::json!(1.0)]
        );
        // The synthetic layer's gas only dies below 0.5 g, so it never freezes: the loop must
        // stop at its floor, (1.10 − 0.70)/0.005 = 80 steps down.
        assert_eq!(record(&s, "crystal_formed"), [&serde_json::json!(false)]);
        let ramps = s
            .steps
            .iter()
            .filter(|r| matches!(r.step, ScriptStep::Ramp { .. }))
            .count();
        assert_eq!(ramps, 80);
        assert_eq!(record(&s, "moving_fraction_after_kick").len(), 3);
        assert!(s.max_accel_g <= 1.10 + 1e-12);
        assert_eq!(backend.rig.commanded_accel_g(), 0.0, "drive off at the end");
    }

    #[test]
    fn crystal_step_down_finds_the_freezing_point_of_a_hysteretic_layer() {
        // The dry-run layer freezes partly (crystal + gas) below (a_l + a_c)/2 = 0.85 g.
        let cfg = ScriptConfig::default();
        let script = Script::compile("crystal_step_down.rhai", CRYSTAL, &cfg).unwrap();
        let layer = DryRunBackend::new(
            ObservationModel::Hysteretic {
                a_l_g: 0.8,
                a_c_g: 0.9,
            },
            DryRunTiming::default(),
            cfg.limits.plate_radius_cm,
        );
        let (layer, result) = run(&script, &cfg, layer);
        let s = result.unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(record(&s, "crystal_formed"), [&serde_json::json!(true)]);
        let at = record(&s, "crystal_at_g")[0].as_f64().unwrap();
        // The first level below 0.85 g on the 0.005 g staircase from 1.10 g.
        assert!((0.845 - 1e-9..0.85).contains(&at), "{at}");
        // Kicks below the freezing point but above a_l keep the layer part gas, part crystal.
        assert_eq!(record(&s, "moving_fraction_after_kick").len(), 3);
        assert_eq!(layer.safe_stops, 1);
    }

    #[test]
    fn coverage_a_l_runs_and_resolves_the_coverage_shift() {
        let rig = rig_for_coverage(0.5, 21);
        let cfg = cfg_for(&rig);
        let script = Script::compile("coverage_a_l.rhai", COVERAGE, &cfg).unwrap();
        let mut seed = 100;
        let backend = RigBackend::new(rig, TrialRecipe::default()).with_coverage(move |c| {
            seed += 1;
            Ok(rig_for_coverage(c, seed))
        });
        let (backend, result) = run(&script, &cfg, backend);
        let s = result.unwrap_or_else(|e| panic!("{e}"));
        let runs = record(&s, "a_l");
        assert_eq!(runs.len(), 10, "2 coverages × 5 repeats");
        assert_eq!(backend.searches.len(), 10);
        for r in &runs {
            let c = r["coverage"].as_f64().unwrap();
            let est = r["estimate_g"].as_f64().unwrap();
            // The search stops at a 95 % interval ≤ 0.01 g; the synthetic rig's logistic
            // width (0.002 g) and 1 % lapses add scatter: 0.015 g allows for one unlucky run.
            assert!(
                (est - a_l_at_80_hz(c)).abs() < 0.015,
                "c = {c}: {est} vs {}",
                a_l_at_80_hz(c)
            );
        }
        let summary = record(&s, "a_l_summary");
        let mean = |i: usize| summary[i]["mean_g"].as_f64().unwrap();
        // The rig's shift is 0.0352 g; five repeats resolve it.
        let shift = mean(0) - mean(1);
        assert!((shift - 0.0352).abs() < 0.01, "{shift}");
    }

    #[test]
    fn band_closing_stops_where_the_band_closes() {
        let rig = PsychometricRig::paper_like(31);
        let cfg = cfg_for(&rig);
        let script = Script::compile("band_closing.rhai", BAND, &cfg).unwrap();
        let (_, result) = run(&script, &cfg, RigBackend::new(rig, TrialRecipe::default()));
        let s = result.unwrap_or_else(|e| panic!("{e}"));
        // paper_like: a_l = 0.88 + 0.0015 (f − 80), a_c = 0.94: the band is 0.09 g at 60 Hz
        // and closes at 120 Hz.
        let bands = record(&s, "band");
        let first = bands[0]["band_g"].as_f64().unwrap();
        assert!((first - 0.09).abs() < 0.015, "{first}");
        assert_eq!(record(&s, "f_t_hz"), [&serde_json::json!(120.0)]);
    }
}
