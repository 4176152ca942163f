//! Scripting overhead: the same 1,000-step protocol as a TOML step list and as a Rhai script,
//! on a rig that does nothing (so only the protocol machinery is timed), against one update of
//! the control loop.
//!
//!   cargo bench -p shaker-daemon --bench script
//!
//! The protocol: 500 × (wait 1 s, perturb at the centre). The TOML list is parsed once and run
//! with `check_steps` + `step_runner::execute` (what a scan does with its trial lists); the script is
//! compiled once and run with the per-step limit checks (`run_checked_steps_only`). The dry-run
//! check a script gets once before it starts is timed separately.

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;

use shaker_control::{ControlConfig, ControlLoop};
use shaker_drivers::accel::AccelBlock;
use shaker_protocols::rig::{Observation, Rig, RigError};
use shaker_protocols::script::{
    RigBackend, Script, ScriptConfig, TrialRecipe, check, limits_from, run_checked_steps_only,
};
use shaker_protocols::step_runner::execute;
use shaker_protocols::steps::{Limits, Observable, PerturbKick, Step, check_steps};

const PAIRS: usize = 500;

/// A rig whose every action is free: only time passes.
#[derive(Debug, Default)]
struct NullRig {
    t_s: f64,
    freq_hz: f64,
    accel_g: f64,
    kicks: u64,
}

impl Rig for NullRig {
    fn limits(&self) -> Limits {
        Limits::lab()
    }
    fn time_s(&self) -> f64 {
        self.t_s
    }
    fn commanded_accel_g(&self) -> f64 {
        self.accel_g
    }
    fn commanded_freq_hz(&self) -> f64 {
        self.freq_hz
    }
    fn set_drive(&mut self, freq_hz: f64, accel_g: f64) -> Result<(), RigError> {
        self.freq_hz = freq_hz;
        self.accel_g = accel_g;
        Ok(())
    }
    fn advance(&mut self, dt_s: f64) -> Result<(), RigError> {
        self.t_s += dt_s;
        Ok(())
    }
    fn perturb(&mut self, _kick: &PerturbKick) -> Result<(), RigError> {
        self.kicks += 1;
        Ok(())
    }
    fn observe(&mut self, _what: Observable) -> Result<Observation, RigError> {
        Ok(Observation {
            t_s: self.t_s,
            moving_fraction: 0.0,
            gas_area_cm2: None,
            all_asleep: true,
            settled: true,
            gas_cover_fraction: None,
            truth: None,
        })
    }
}

fn toml_protocol() -> String {
    let mut s = String::new();
    for _ in 0..PAIRS {
        s.push_str("[[steps]]\nstep = \"wait\"\nduration_s = 1.0\n\n");
        s.push_str(
            "[[steps]]\nstep = \"perturb\"\nx_cm = 0.0\ny_cm = 0.0\nspeed_m_per_s = 0.3\n\n",
        );
    }
    s
}

const SCRIPT: &str = "for i in 0..500 {\n  wait_s(1.0);\n  perturb_at_cm(0.0, 0.0);\n}\n";

#[derive(serde::Deserialize)]
struct Doc {
    steps: Vec<Step>,
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("scripting");
    g.sample_size(20);
    g.measurement_time(std::time::Duration::from_secs(3));

    // One control update: lock-in demodulation of a 500-sample block (50 ms at 10 kS/s, four
    // 80 Hz cycles) and the drive update, on a linear plant of 0.5 g/V held at 0.9 g.
    let cfg = ControlConfig::new(80.0, 0.9);
    let mut lp = ControlLoop::new(cfg).expect("loop config");
    lp.start(0.0).expect("start");
    let n = 500;
    let rate = 10_000.0;
    let unit: Vec<f64> = (0..n)
        .map(|i| (2.0 * std::f64::consts::PI * 80.0 * i as f64 / rate).cos())
        .collect();
    let mut block = AccelBlock {
        t0_s: 0.0,
        sample_rate_hz: rate,
        samples_g: unit.clone(),
    };
    let mut k = 0u64;
    g.bench_function("control_update", |b| {
        b.iter(|| {
            let a = 0.5 * lp.drive_volts();
            for (s, u) in block.samples_g.iter_mut().zip(&unit) {
                *s = a * u;
            }
            k += 1;
            block.t0_s = k as f64 * n as f64 / rate;
            black_box(lp.update(&block));
        })
    });

    let text = toml_protocol();
    g.bench_function("toml_parse_1000_steps", |b| {
        b.iter(|| black_box(toml::from_str::<Doc>(&text).expect("toml").steps.len()))
    });
    let steps = toml::from_str::<Doc>(&text).expect("toml").steps;
    assert_eq!(steps.len(), 2 * PAIRS);
    g.bench_function("toml_run_1000_steps", |b| {
        b.iter(|| {
            let mut rig = NullRig::default();
            check_steps(&steps, &rig.limits(), "").expect("limits");
            black_box(execute(&mut rig, &steps).expect("run"));
            assert_eq!(rig.kicks, PAIRS as u64);
        })
    });

    let script_cfg = ScriptConfig {
        limits: limits_from(&Limits::lab()),
        ..ScriptConfig::default()
    };
    g.bench_function("script_compile", |b| {
        b.iter(|| black_box(Script::compile("bench.rhai", SCRIPT, &script_cfg).expect("compile")))
    });
    let script = Script::compile("bench.rhai", SCRIPT, &script_cfg).expect("compile");
    g.bench_function("script_run_1000_steps", |b| {
        b.iter(|| {
            let backend = RigBackend::new(NullRig::default(), TrialRecipe::default());
            let (backend, r) = run_checked_steps_only(&script, &script_cfg, backend);
            assert_eq!(r.expect("run").steps.len(), 2 * PAIRS);
            assert_eq!(backend.rig.kicks, PAIRS as u64);
        })
    });
    let empty = Script::compile("empty.rhai", "let x = 1;", &script_cfg).expect("compile");
    g.bench_function("script_run_empty", |b| {
        b.iter(|| {
            let backend = RigBackend::new(NullRig::default(), TrialRecipe::default());
            black_box(
                run_checked_steps_only(&empty, &script_cfg, backend)
                    .1
                    .expect("run"),
            );
        })
    });
    g.bench_function("script_check_1000_steps", |b| {
        b.iter(|| black_box(check(&script, &script_cfg).expect("check")))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
