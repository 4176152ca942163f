//! The paper's single bouncing bead: one bead on a vibrating plate, kicked at random times.
//!
//! Two methods simulate the same model (section "BOUNCING BALL MODEL" of Losert, Cooper & Gollub):
//!
//! - [`exact::ExactBead`], event-driven: flights are parabolas, the next impact is the *first*
//!   root of the bead–plate gap, found with a guarantee by [`contact`]; chattering (infinitely
//!   many impacts in finite time) is summed as a geometric series in the plate frame with a proven
//!   bound on the locking time, after which the bead rides the plate and takes off exactly where
//!   the plate's acceleration reaches −g. A bead locked below 1 g costs nothing until the next
//!   perturbation.
//! - [`fixed_step::FixedStepBead`], the paper's own method: positions on a fixed grid δt,
//!   impacts located to O(δt²) by interpolating the gap, the bead called stuck if it bounces
//!   more than once in one step.
//!
//! Both draw perturbations (Poisson times of rate f_p, kicks v' = α_bead r v) from the same
//! dedicated random stream ([`perturb::Perturbations`]), so with the same seed they see the same
//! perturbations. [`run`] runs one configuration and returns a [`RunSummary`] (mean energy E
//! against the paper's E0 and E1); [`energy_curve`] sweeps accelerations × perturbation rates on
//! all cores (the paper's Fig. 7).

pub mod contact;
pub mod exact;
pub mod fixed_step;
pub mod params;
pub mod perturb;
pub mod reference;
pub mod stats;

pub use params::{BeadError, BeadParams, Method, RunConfig, period1_orbit, period1_threshold_g};
pub use perturb::PerturbDist;
pub use stats::{RunSummary, Stats};

use crate::plate::PlateMotion;
use params::{invalid, positive};

/// Runs one configuration on the paper's cosine plate.
pub fn run(cfg: &RunConfig) -> Result<RunSummary, BeadError> {
    run_on(cfg.params.plate(), cfg)
}

/// Runs one configuration on any plate motion (e.g. the simulated shaker's harmonic waveform).
/// `cfg.params.accel_g` and `freq_hz` are then used only for E0 and E1.
pub fn run_on<P: PlateMotion>(plate: P, cfg: &RunConfig) -> Result<RunSummary, BeadError> {
    cfg.validate()?;
    let t_end = cfg.transient_s + cfg.duration_s;
    let stats = match cfg.method {
        Method::Exact => {
            let mut b = exact::ExactBead::new(plate, cfg);
            b.advance_to(t_end);
            b.into_stats()
        }
        Method::FixedStep { dt_s } => {
            let mut b = fixed_step::FixedStepBead::new(plate, cfg, dt_s);
            b.advance_to(t_end);
            b.into_stats()
        }
    };
    Ok(RunSummary::from_stats(&cfg.params, stats))
}

/// One point of the energy curve.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct CurvePoint {
    pub accel: f64,
    pub perturb_rate: f64,
    pub mean_energy: f64,
    pub e0: f64,
    pub e1: f64,
}

/// The paper's Fig. 7: mean energy for every (acceleration, perturbation rate) pair, on
/// `threads` worker threads (0 = all cores). `base` supplies the rest of the physics, the
/// method, times and seed; each point uses the same seed. Rows come out acceleration-major.
pub fn energy_curve(
    base: &RunConfig,
    accels_g: &[f64],
    rates_hz: &[f64],
    threads: usize,
) -> Result<Vec<CurvePoint>, BeadError> {
    let jobs: Vec<RunConfig> = accels_g
        .iter()
        .flat_map(|&a| {
            rates_hz.iter().map(move |&r| {
                let mut c = base.clone();
                c.params.accel_g = a;
                c.params.perturb_rate_hz = r;
                c.record_impacts = 0;
                c
            })
        })
        .collect();
    for j in &jobs {
        j.validate()?;
    }
    let threads = if threads == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        threads
    };
    // Longest first (cost grows with f_p), so no core is left with one long run at the end.
    let mut order: Vec<usize> = (0..jobs.len()).collect();
    order.sort_by(|&a, &b| {
        jobs[b]
            .params
            .perturb_rate_hz
            .total_cmp(&jobs[a].params.perturb_rate_hz)
    });
    let next = std::sync::atomic::AtomicUsize::new(0);
    let mut results: Vec<Option<Result<RunSummary, BeadError>>> = vec![None; jobs.len()];
    let slots: Vec<std::sync::Mutex<&mut Option<Result<RunSummary, BeadError>>>> =
        results.iter_mut().map(std::sync::Mutex::new).collect();
    // Work-stealing by index: the runs differ in cost by orders of magnitude (f_p spans 1e5),
    // so static chunking would leave cores idle.
    std::thread::scope(|s| {
        for _ in 0..threads.min(jobs.len()).max(1) {
            s.spawn(|| {
                loop {
                    let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let Some(&i) = order.get(k) else { break };
                    let job = &jobs[i];
                    let r = run(job);
                    if let Ok(mut slot) = slots[i].lock() {
                        **slot = Some(r);
                    }
                }
            });
        }
    });
    drop(slots);
    let mut out = Vec::with_capacity(jobs.len());
    for (job, r) in jobs.iter().zip(results) {
        let s = r.unwrap_or_else(|| run(job))?;
        out.push(CurvePoint {
            accel: job.params.accel_g,
            perturb_rate: job.params.perturb_rate_hz,
            mean_energy: s.mean_energy,
            e0: s.e0,
            e1: s.e1,
        });
    }
    Ok(out)
}

/// `n` log-spaced values from `lo` to `hi` inclusive (the CLI's `lo:hi:n`).
pub fn log_space(lo: f64, hi: f64, n: usize) -> Result<Vec<f64>, BeadError> {
    positive("range start", lo)?;
    positive("range end", hi)?;
    if n == 0 {
        return Err(invalid("range count", 0.0, "must be ≥ 1"));
    }
    if n == 1 {
        return Ok(vec![lo]);
    }
    let (a, b) = (lo.ln(), hi.ln());
    Ok((0..n)
        .map(|i| {
            if i == 0 {
                lo
            } else if i + 1 == n {
                hi
            } else {
                (a + (b - a) * i as f64 / (n - 1) as f64).exp()
            }
        })
        .collect())
}

#[cfg(test)]
mod tests;
