//! Speed of the control loop on the simulated shaker: one simulated hour (3.6e7 samples at
//! 10 kS/s, 72 000 updates) must take < 4 s of wall time. Also the per-sample cost of the two
//! halves (simulated shaker; lock-in + update law) on one 500-sample block.
//!
//! `cargo bench -p shaker-control --bench control`

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use shaker_control::{self as control, ControlConfig, ControlLoop, Demodulator};
use shaker_drivers::{Accelerometer, DriveSource};
use shaker_sim::shaker::{ShakerParams, SimShaker};

fn one_hour(freq_hz: f64, accel_g: f64) -> f64 {
    let params = ShakerParams {
        gain_drift_pct_per_min: 1.0 / 60.0,
        ..ShakerParams::default()
    };
    let mut sim = SimShaker::new(params, 1).unwrap();
    let mut lp = ControlLoop::new(ControlConfig::new(freq_hz, accel_g)).unwrap();
    sim.set_block_len(lp.window_len(10_000.0));
    control::start(&mut lp, &mut sim, 0.0).unwrap();
    let out = control::run_for(&mut lp, &mut sim, 3600.0, |_, _, _| {}).unwrap();
    assert!(!lp.is_finished(), "{:?}", out.last.abort_reason);
    assert!(out.last.t_s >= 3600.0 - 1e-6);
    sim.true_fundamental_g()
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("control_hour");
    g.sample_size(10);
    g.measurement_time(Duration::from_secs(30));
    g.warm_up_time(Duration::from_secs(1));
    g.bench_function("80Hz_0.93g_one_simulated_hour", |b| {
        b.iter(|| black_box(one_hour(80.0, 0.93)))
    });
    g.finish();

    let mut g = c.benchmark_group("control_block_500_samples");
    g.bench_function("sim_shaker_read_block", |b| {
        let mut sim = SimShaker::new(ShakerParams::default(), 1).unwrap();
        sim.set_frequency_hz(80.0).unwrap();
        sim.set_amplitude_volts(0.7).unwrap();
        sim.set_output(true).unwrap();
        b.iter(|| black_box(sim.read_block().unwrap()))
    });
    g.bench_function("demodulator_push", |b| {
        let mut sim = SimShaker::new(ShakerParams::default(), 1).unwrap();
        sim.set_frequency_hz(80.0).unwrap();
        sim.set_amplitude_volts(0.7).unwrap();
        sim.set_output(true).unwrap();
        let blocks: Vec<_> = (0..64).map(|_| sim.read_block().unwrap()).collect();
        let mut li = Demodulator::new(80.0, 10_000.0, 0.05);
        let mut i = 0;
        b.iter(|| {
            // replay the blocks with advancing timestamps, so the stream stays contiguous
            let mut blk = blocks[i % blocks.len()].clone();
            blk.t0_s = i as f64 * 0.05;
            i += 1;
            black_box(li.push(&blk).unwrap())
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
