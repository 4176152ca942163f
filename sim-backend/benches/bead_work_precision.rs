//! Work–precision study of the single bead: impact-time error against CPU time, exact vs the
//! paper's fixed step, on one workload; then the speed ratio on the paper's own run length.
//!
//! `cargo bench -p shaker-sim --bench bead_work_precision`
//!
//! Workload: f = 80 Hz, Γ = 0.4, α_plate = 0.9, no perturbations, the bead dropped from 2 mm
//! at t = 0 and followed for 10 s (≈ 800 impacts): it settles onto the stable period-1 orbit
//! without chattering, so impact k of every method can be paired with impact k of the reference,
//! and errors are local (the orbit is contracting), not chaotically amplified.
//!
//! Reference: [`shaker_sim::bead::reference::reference_impacts`], a brute-force integrator that
//! scans the gap every 1 µs and bisects sign changes to adjacent floats, sharing no code with the
//! exact method's root finder. It cannot miss an impact here (a miss needs an approach speed
//! < g·1 µs ≈ 1e-5 m/s; the slowest impact is printed), and it is cross-checked against itself
//! at 0.5 µs and against the exact method.

use std::time::Instant;

use shaker_sim::bead::{BeadParams, Method, RunConfig, reference::reference_impacts, run};

const DROP_M: f64 = 0.002;
const T_END_S: f64 = 10.0;

fn params() -> BeadParams {
    BeadParams {
        accel_g: 0.4,
        perturb_rate_hz: 0.0,
        ..BeadParams::default()
    }
}

fn config(method: Method) -> RunConfig {
    RunConfig {
        params: params(),
        method,
        transient_s: 0.0,
        duration_s: T_END_S,
        seed: 1,
        drop_height_m: Some(DROP_M),
        record_impacts: 100_000,
    }
}

fn max_err(a: &[f64], b: &[f64]) -> (f64, usize) {
    let n = a.len().min(b.len());
    let e = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max);
    (e, n)
}

/// This thread's CPU time (s). The machine is shared (load ≫ cores), so wall time measures
/// the scheduler as much as the code; thread CPU time is what the run costs (and equals wall time
/// on an idle core).
fn thread_cpu_s() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec through a valid pointer.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

/// CPU time per run: the median of `reps` batches, each repeated until it has used ≥ 50 ms.
fn time_it(reps: usize, f: impl Fn()) -> f64 {
    let mut ts: Vec<f64> = (0..reps)
        .map(|_| {
            let t0 = thread_cpu_s();
            let mut n = 0u32;
            while thread_cpu_s() - t0 < 0.05 || n == 0 {
                f();
                n += 1;
            }
            (thread_cpu_s() - t0) / f64::from(n)
        })
        .collect();
    ts.sort_by(f64::total_cmp);
    ts[ts.len() / 2]
}

fn main() {
    let p = params();
    let plate = p.plate();
    let t0 = Instant::now();
    let (ref_t, ref_v) = reference_impacts(&plate, p.alpha_plate, DROP_M, T_END_S, 1e-6, 1e-3);
    let ref_wall = t0.elapsed().as_secs_f64(); // wall: run once
    let (ref2_t, _) = reference_impacts(&plate, p.alpha_plate, DROP_M, T_END_S, 5e-7, 1e-3);
    let (self_err, _) = max_err(&ref_t, &ref2_t);
    let slowest = ref_v.iter().copied().fold(f64::INFINITY, f64::min);
    println!(
        "reference: {} impacts in {T_END_S} s, slowest approach {slowest:.3e} m/s, {ref_wall:.3} s wall",
        ref_t.len()
    );
    println!(
        "reference 1 µs vs 0.5 µs scan: max |Δt| = {self_err:.2e} s over {} impacts (counts {} / {})",
        ref_t.len().min(ref2_t.len()),
        ref_t.len(),
        ref2_t.len()
    );
    println!();
    println!(
        "| method | δt (s) | impacts (ref {}) | max impact-time error (s) | CPU time per run (s) |",
        ref_t.len()
    );
    println!("|---|---|---|---|---|");
    let reps = 5;
    let exact = run(&config(Method::Exact)).unwrap();
    let (e_exact, _) = max_err(&exact.impact_times, &ref_t);
    let w_exact = time_it(reps, || {
        run(&config(Method::Exact)).unwrap();
    });
    println!(
        "| exact | — | {} | {e_exact:.2e} | {w_exact:.2e} |",
        exact.impacts
    );
    let mut paper = (0.0, 0.0);
    for dt in [2e-4, 1e-4, 5e-5, 2e-5, 1e-5, 5e-6, 2e-6, 1e-6] {
        let m = Method::FixedStep { dt_s: dt };
        let s = run(&config(m)).unwrap();
        let (e, n) = max_err(&s.impact_times, &ref_t);
        let w = time_it(if dt < 5e-6 { 1 } else { 3 }, || {
            run(&config(m)).unwrap();
        });
        let note = if s.impacts as usize == ref_t.len() {
            String::new()
        } else {
            format!(" (paired {n})")
        };
        println!(
            "| fixed-step | {dt:.0e} | {}{note} | {e:.2e} | {w:.2e} |",
            s.impacts
        );
        if dt == 5e-5 {
            paper = (e, w);
        }
    }
    println!();
    println!(
        "at the paper's δt = 5e-5 s: exact costs {:.0}× less CPU time with {:.1e}× smaller impact-time error (one run, shared machine)",
        paper.1 / w_exact,
        paper.0 / e_exact.max(f64::MIN_POSITIVE)
    );
    // The paper's own run: Γ = 0.9, f_p = 100 Hz, 25 s + 475 s, same perturbations for both.
    let paper_run = |method| RunConfig {
        params: BeadParams::default(),
        method,
        ..RunConfig::default()
    };
    let we = time_it(3, || {
        run(&paper_run(Method::Exact)).unwrap();
    });
    let wf = time_it(3, || {
        run(&paper_run(Method::FixedStep { dt_s: 5e-5 })).unwrap();
    });
    let (se, sf) = (
        run(&paper_run(Method::Exact)).unwrap(),
        run(&paper_run(Method::FixedStep { dt_s: 5e-5 })).unwrap(),
    );
    println!(
        "paper run (0.9 g, f_p = 100 Hz, 500 s, CPU time): exact {we:.3} s (E/E1 = {:.3}), fixed-step 5e-5 {wf:.3} s (E/E1 = {:.3}): ratio {:.1}×",
        se.mean_energy / se.e1,
        sf.mean_energy / sf.e1,
        wf / we
    );
}
