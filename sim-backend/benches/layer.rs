//! Bead-layer speed: events per second in the gas, the cost of an asleep layer, and what sleeping
//! saves against brute-force baselines. Run: `cargo bench -p shaker-sim --bench layer`.

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use shaker_sim::layer::{Layer, Scene};

fn scene(path: &str) -> Scene {
    let p = format!("{}/../scenes/{path}", env!("CARGO_MANIFEST_DIR"));
    Scene::from_file(&p).expect("scene")
}

/// A small scene vibrated at 2 g for 1 s, so the benchmark starts in the gas.
fn hot(scene: &Scene) -> Layer {
    let mut l = Layer::new(scene, 1);
    l.set_drive(80.0, 2.0);
    l.advance(1.0);
    l
}

fn gas(c: &mut Criterion) {
    let s = scene("small.toml");
    let start = hot(&s);
    // Events in one 0.05 s step of the gas (for the throughput figure).
    let mut probe = start.clone();
    let e0 = probe.events();
    probe.advance(0.05);
    let per_step = probe.events() - e0;
    let mut g = c.benchmark_group("layer_gas_small_2g");
    g.throughput(Throughput::Elements(per_step));
    g.sample_size(10).measurement_time(Duration::from_secs(5));
    g.bench_function("event_driven", |b| {
        b.iter_batched(
            || start.clone(),
            |mut l| {
                l.advance(0.05);
                black_box(l.events())
            },
            criterion::BatchSize::LargeInput,
        )
    });
    let mut brute = s.clone();
    brute.engine.sync_all_every_event = true;
    let start_brute = hot(&brute);
    g.bench_function("brute_force_sync_all", |b| {
        b.iter_batched(
            || start_brute.clone(),
            |mut l| {
                l.advance(0.005);
                black_box(l.events())
            },
            criterion::BatchSize::LargeInput,
        )
    });
    g.finish();
}

fn asleep(c: &mut Criterion) {
    let mut s = scene("paper.toml");
    let mut g = c.benchmark_group("layer_asleep_paper");
    g.sample_size(20);
    // Fully asleep paper-scale layer (18,400 beads) at 0.9 g: only roughness kicks cost anything.
    let mut asleep = Layer::new(&s, 1);
    asleep.set_drive(80.0, 0.9);
    // `iter_batched_ref`: the clone is made and dropped outside the timing (dropping a paper
    // layer's ~60 k per-bead and per-cell lists takes ~50 µs, more than the advance).
    g.bench_function("advance_1s_0.9g_sleeping", |b| {
        b.iter_batched_ref(
            || asleep.clone(),
            |l| {
                l.advance(1.0);
                black_box(l.moving_count())
            },
            criterion::BatchSize::LargeInput,
        )
    });
    let mut off = Layer::new(&s, 1);
    off.set_drive(80.0, 0.0);
    g.bench_function("advance_1s_drive_off_sleeping", |b| {
        b.iter(|| {
            off.advance(1.0);
            black_box(off.moving_count())
        })
    });
    // Baseline: sleeping off, every resting bead revisited once per drive period.
    s.engine.sleeping = false;
    s.roughness.rate_at_1g_hz = 0.0;
    let mut awake = Layer::new(&s, 1);
    awake.set_drive(80.0, 0.9);
    g.bench_function("advance_0.1s_0.9g_no_sleeping", |b| {
        b.iter(|| {
            awake.advance(0.1);
            black_box(awake.moving_count())
        })
    });
    g.finish();
}

criterion_group!(benches, gas, asleep);
criterion_main!(benches);
