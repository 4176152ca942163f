//! The image pipeline on one 512×512 frame pair of the paper's plate (18,400 beads at coverage
//! 0.5), for gas regions of 0, ~200 and ~630 cm², and the simulated camera's render; and one
//! camera observation of a scan trial on the small scene (2,000 beads: two frames rendered, one
//! pair detected), which a camera-decided trial pays once per second of observation. Run with
//! `cargo bench -p shaker-protocols --bench phase_pipeline`.
//!
//! The machine is shared (load ≈ 6 per core while this was written), so wall time says little
//! about one core; the benchmarks therefore measure the calling thread's CPU time
//! (`CLOCK_THREAD_CPUTIME_ID`), which is what "on one core" means. The `wall/` group is the
//! same work in wall time for comparison.

use criterion::measurement::{Measurement, ValueFormatter};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use shaker_drivers::Frame;
use shaker_protocols::gas_detector::{PhaseConfig, PhaseDetector};
use shaker_sim::camera::synthetic::{amorphous_layer, displace_disk};
use shaker_sim::camera::{CameraConfig, SimCamera};
use std::hint::black_box;

/// CPU time of the calling thread, in ns.
struct ThreadCpuTime;

fn thread_cpu_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; the clock id is a constant Linux supports.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    assert_eq!(rc, 0, "clock_gettime(CLOCK_THREAD_CPUTIME_ID) failed");
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

struct NsFormatter;

impl ValueFormatter for NsFormatter {
    fn scale_values(&self, ns: f64, values: &mut [f64]) -> &'static str {
        let (f, unit) = if ns < 1e3 {
            (1.0, "ns (cpu)")
        } else if ns < 1e6 {
            (1e-3, "µs (cpu)")
        } else {
            (1e-6, "ms (cpu)")
        };
        values.iter_mut().for_each(|v| *v *= f);
        unit
    }
    fn scale_throughputs(&self, ns: f64, t: &Throughput, values: &mut [f64]) -> &'static str {
        let n = match *t {
            Throughput::Elements(n) | Throughput::Bytes(n) | Throughput::BytesDecimal(n) => n,
            _ => 1,
        } as f64;
        let _ = ns;
        values.iter_mut().for_each(|v| *v = n * 1e9 / *v);
        "elem/s (cpu)"
    }
    fn scale_for_machines(&self, _values: &mut [f64]) -> &'static str {
        "ns"
    }
}

impl Measurement for ThreadCpuTime {
    type Intermediate = u64;
    type Value = u64;
    fn start(&self) -> u64 {
        thread_cpu_ns()
    }
    fn end(&self, i: u64) -> u64 {
        thread_cpu_ns() - i
    }
    fn add(&self, a: &u64, b: &u64) -> u64 {
        a + b
    }
    fn zero(&self) -> u64 {
        0
    }
    fn to_f64(&self, v: &u64) -> f64 {
        *v as f64
    }
    fn formatter(&self) -> &dyn ValueFormatter {
        &NsFormatter
    }
}

struct Fixture {
    det: PhaseDetector,
    pairs: Vec<(f64, Frame, Frame)>,
    positions: Vec<[f64; 3]>,
}

const D: f64 = 1.59e-3;
const RP: f64 = 0.16;

fn fixture() -> Fixture {
    let positions = amorphous_layer(0.5, RP, D, 1);
    let det = PhaseDetector::new(PhaseConfig {
        plate_radius_mm: Some(160.0),
        ..PhaseConfig::default()
    })
    .unwrap();
    let mut pairs = Vec::new();
    for gas_r in [0.0, 0.08, 0.14] {
        let (moved, _) = displace_disk(&positions, [0.0, 0.0], gas_r, 3e-3, RP, 2);
        let mut cam = SimCamera::new(CameraConfig::default(), RP).unwrap();
        let a = cam.render(0.0, &positions, D);
        let b = cam.render(0.5, &moved, D);
        let area = det.detect(&a, &b).unwrap().area_cm2;
        pairs.push((area, a, b));
    }
    Fixture {
        det,
        pairs,
        positions,
    }
}

fn cpu(c: &mut Criterion<ThreadCpuTime>) {
    let f = fixture();
    let mut group = c.benchmark_group("phase_pipeline");
    for (area, a, b) in &f.pairs {
        group.bench_function(format!("detect_{area:.0}cm2"), |bch| {
            bch.iter(|| f.det.detect(black_box(a), black_box(b)).unwrap())
        });
    }
    let mut cam = SimCamera::new(CameraConfig::default(), RP).unwrap();
    group.bench_function("render_18400_beads", |bch| {
        bch.iter(|| cam.render(0.0, black_box(&f.positions), D))
    });
    // One observation of a camera-decided trial on the small scene (5.3 cm plate, 0.215 mm/px):
    // what `SimRig::observe(PhaseDetector)` costs besides advancing the layer. A resting layer
    // with a 1.5 cm gas disk, the typical a_l trial near threshold.
    let small_r = 0.053;
    let small = amorphous_layer(0.5, small_r, D, 3);
    let (moved, _) = displace_disk(&small, [0.0, 0.0], 0.015, 3e-3, small_r, 4);
    let small_det = PhaseDetector::new(PhaseConfig {
        plate_radius_mm: Some(small_r * 1e3),
        ..PhaseConfig::default()
    })
    .unwrap();
    let mut small_cam = SimCamera::new(CameraConfig::default(), small_r).unwrap();
    group.bench_function("observe_small_scene_2000_beads", |bch| {
        bch.iter(|| {
            let a = small_cam.render(0.0, black_box(&small), D);
            let b = small_cam.render(0.5, black_box(&moved), D);
            small_det.detect(&a, &b).unwrap()
        })
    });
    group.finish();
}

fn wall(c: &mut Criterion) {
    let f = fixture();
    let mut group = c.benchmark_group("wall");
    let (area, a, b) = &f.pairs[2];
    group.bench_function(format!("detect_{area:.0}cm2"), |bch| {
        bch.iter(|| f.det.detect(black_box(a), black_box(b)).unwrap())
    });
    group.finish();
}

criterion_group! {
    name = cpu_benches;
    config = Criterion::default().with_measurement(ThreadCpuTime);
    targets = cpu
}
criterion_group!(wall_benches, wall);
criterion_main!(cpu_benches, wall_benches);
