//! Criterion timings of the single bead: exact vs the paper's fixed step on the same simulated
//! time, and the cost per impact of the exact method on a bouncing workload.
//!
//! `cargo bench -p shaker-sim --bench bead`

use criterion::{Criterion, criterion_group, criterion_main};
use shaker_sim::bead::{BeadParams, Method, RunConfig, run};

fn config(method: Method, accel_g: f64, perturb_rate_hz: f64, duration_s: f64) -> RunConfig {
    RunConfig {
        params: BeadParams {
            accel_g,
            perturb_rate_hz,
            ..BeadParams::default()
        },
        method,
        transient_s: 0.0,
        duration_s,
        seed: 1,
        drop_height_m: Some(0.002),
        record_impacts: 0,
    }
}

fn bead(c: &mut Criterion) {
    let mut g = c.benchmark_group("bead_50s_0.9g_fp100");
    g.sample_size(10);
    g.bench_function("exact", |b| {
        b.iter(|| run(&config(Method::Exact, 0.9, 100.0, 50.0)).unwrap())
    });
    g.bench_function("fixed_step_5e-5", |b| {
        b.iter(|| run(&config(Method::FixedStep { dt_s: 5e-5 }, 0.9, 100.0, 50.0)).unwrap())
    });
    g.finish();
    let mut g = c.benchmark_group("bead_10s_period1_0.4g");
    g.sample_size(20);
    g.bench_function("exact", |b| {
        b.iter(|| run(&config(Method::Exact, 0.4, 0.0, 10.0)).unwrap())
    });
    g.bench_function("fixed_step_5e-5", |b| {
        b.iter(|| run(&config(Method::FixedStep { dt_s: 5e-5 }, 0.4, 0.0, 10.0)).unwrap())
    });
    g.finish();
}

criterion_group!(benches, bead);
criterion_main!(benches);
