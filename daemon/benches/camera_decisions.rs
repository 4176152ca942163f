//! What deciding a scan's trials from camera frames costs: the same trials (same scan file,
//! seed, Γ list and order) run once decided by the simulator's ground truth and once by the
//! camera pipeline (two rendered frames and the gas detector per observation, the truth
//! recorded beside), on the simulated rig a scan uses. Prints CPU and wall time per trial for
//! both and their ratio.
//!
//!     cargo bench -p shaker-daemon --bench camera_decisions
//!
//! Settings (environment; defaults in brackets):
//! - `CAM_FILE` [examples/threshold-80hz.toml] — the scan file (trial steps, rules, scene);
//!   `CAM_FREQ` [80] Hz; `CAM_SEED` [1] — the rig's seed (both passes use it).
//! - `CAM_AL` [0.84,0.86,0.88,0.90] and `CAM_AC` [0.95,0.97] — the Γ of the a_l and a_c
//!   trials (g), each run `CAM_REPS` [2] times; an empty value skips that threshold.
//!
//! CPU time is the calling thread's (`CLOCK_THREAD_CPUTIME_ID`): the rig, the layer and the
//! camera all run on it, so this is the trial's cost on one core even on a shared machine.

use std::path::Path;
use std::time::Instant;

use shaker_daemon::rig::sim::factory::layer_factory;
use shaker_protocols::scan::{RigFactory, ScanPlan, load_scan};
use shaker_protocols::step_runner::execute;
use shaker_protocols::steps::{Limits, Observable};

mod common;
use common::env_or;

fn thread_cpu_s() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; the clock id is a constant Linux supports.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    assert_eq!(rc, 0, "clock_gettime(CLOCK_THREAD_CPUTIME_ID) failed");
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

fn list(spec: &str) -> Vec<f64> {
    spec.split(',')
        .filter_map(|s| s.trim().parse().ok())
        .collect()
}

/// Totals of one pass.
#[derive(Default)]
struct Pass {
    trials: usize,
    cpu_s: f64,
    wall_s: f64,
    rig_s: f64,
    positives: usize,
    /// Camera decisions the truth beside them disagreed with.
    disagreements: usize,
}

fn main() -> Result<(), String> {
    // Run from the workspace root whatever cargo's bench directory is.
    let root = Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .ok_or("daemon/ sits in the workspace")?;
    let file = root.join(env_or("CAM_FILE", "examples/threshold-80hz.toml"));
    let freq_hz: f64 = env_or("CAM_FREQ", "80")
        .parse()
        .map_err(|e| format!("CAM_FREQ: {e}"))?;
    let seed: u64 = env_or("CAM_SEED", "1")
        .parse()
        .map_err(|e| format!("CAM_SEED: {e}"))?;
    let reps: usize = env_or("CAM_REPS", "2")
        .parse()
        .map_err(|e| format!("CAM_REPS: {e}"))?;
    let a_l = list(&env_or("CAM_AL", "0.84,0.86,0.88,0.90"));
    let a_c = list(&env_or("CAM_AC", "0.95,0.97"));
    let scan = load_scan(&file, &Limits::lab()).map_err(|e| e.to_string())?;
    let sim = scan
        .sim
        .clone()
        .ok_or_else(|| format!("{}: no [sim] section", file.display()))?;
    let scene = file.parent().unwrap_or(Path::new(".")).join(&sim.scene);
    let mut results = Vec::new();
    for observable in [Observable::GroundTruth, Observable::PhaseDetector] {
        let mut plan = ScanPlan::from_file(&scan).map_err(|e| e.to_string())?;
        plan.observable = observable;
        // A fresh factory per pass: the same quenched snapshots and the same rig seed.
        let factory = layer_factory(&scene, sim.snapshots, sim.pool_every_s, seed)
            .map_err(|e| e.to_string())?;
        let mut rig = factory.make(freq_hz).map_err(|e| e.to_string())?;
        let mut pass = Pass::default();
        for _ in 0..reps {
            let trials = a_l
                .iter()
                .map(|&g| ("a_l", g, plan.a_l_trial(freq_hz, g)))
                .chain(a_c.iter().map(|&g| ("a_c", g, plan.a_c_trial(freq_hz, g))));
            for (kind, g, steps) in trials {
                let (cpu0, wall0) = (thread_cpu_s(), Instant::now());
                let ex = execute(&mut rig, &steps).map_err(|e| format!("{kind} Γ {g}: {e}"))?;
                let cpu = thread_cpu_s() - cpu0;
                let wall = wall0.elapsed().as_secs_f64();
                let v = ex
                    .verdict
                    .ok_or_else(|| format!("{kind} Γ {g}: no verdict"))?;
                eprintln!(
                    "{observable:?} {kind} Γ {g:.3}: {} (truth {:?}), {:.1} s rig, {cpu:.2} s cpu",
                    if v.positive { "positive" } else { "negative" },
                    v.truth_positive,
                    ex.duration_s
                );
                pass.trials += 1;
                pass.cpu_s += cpu;
                pass.wall_s += wall;
                pass.rig_s += ex.duration_s;
                pass.positives += v.positive as usize;
                pass.disagreements += v.truth_positive.is_some_and(|t| t != v.positive) as usize;
            }
        }
        results.push((observable, pass));
    }
    println!(
        "{} at {freq_hz} Hz, seed {seed}: a_l at {a_l:?} g, a_c at {a_c:?} g, {reps} times each",
        file.display()
    );
    println!(
        "| decided by | trials | positive | disagreements with truth | rig s / trial | CPU s / trial | wall s / trial |"
    );
    println!("|---|---|---|---|---|---|---|");
    for (o, p) in &results {
        let n = p.trials.max(1) as f64;
        println!(
            "| {o:?} | {} | {} | {} | {:.1} | {:.2} | {:.2} |",
            p.trials,
            p.positives,
            p.disagreements,
            p.rig_s / n,
            p.cpu_s / n,
            p.wall_s / n
        );
    }
    if let [(_, truth), (_, cam)] = &results[..] {
        println!(
            "camera / truth CPU per trial: {:.2}×",
            (cam.cpu_s / cam.trials.max(1) as f64) / (truth.cpu_s / truth.trials.max(1) as f64)
        );
    }
    Ok(())
}
