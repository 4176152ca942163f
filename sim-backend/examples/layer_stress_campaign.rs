//! The stress campaign (`shaker_sim::layer::campaign`): every scene of the grid (coverage 0.03–0.8,
//! restitution 0.5–0.999, 20–200 Hz, 0.3–5 g, tilt and kicks on/off: 1024 scenes) from seeds
//! 1..=`seeds`, counting stalls, runaways, non-finite numbers, overlaps beyond tolerance and energy
//! gains with the drive off; prints every failed case and the counts. `rough` as the fourth
//! argument runs the same cases with rotating beads (`campaign::rough_cases`: a `[friction]`
//! table on every scene, μ ∈ [0.1, 0.3] and β0 ∈ [0.3, 0.45] drawn per case, one case in five
//! β0 = −1).
//!
//! Run: `cargo run --release -p shaker-sim --example layer_stress_campaign -- [seeds] [workers]
//! [every] [smooth|rough]` (defaults 20, 1, 1, smooth; `every` = k takes every k-th scene of the
//! grid).

use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use shaker_sim::layer::campaign::{CampaignScene, Tally, grid, rough_cases, run_case};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let arg = |k: usize, default: u64| -> u64 {
        args.get(k)
            .map(|s| {
                s.parse().unwrap_or_else(|_| {
                    eprintln!("argument {k} ({s:?}) is not a whole number");
                    std::process::exit(2)
                })
            })
            .unwrap_or(default)
    };
    let seeds = arg(1, 20);
    let workers = arg(2, 1).max(1) as usize;
    let every = arg(3, 1).max(1) as usize;
    let rough = match args.get(4).map(String::as_str) {
        None | Some("smooth") => false,
        Some("rough") => true,
        Some(other) => {
            eprintln!("argument 4 ({other:?}) is neither smooth nor rough");
            std::process::exit(2)
        }
    };
    let scenes: Vec<CampaignScene> = grid().into_iter().step_by(every).collect();
    let cases: Vec<(CampaignScene, u64)> = if rough {
        rough_cases(seeds, every)
    } else {
        scenes
            .iter()
            .flat_map(|s| (1..=seeds).map(move |seed| (*s, seed)))
            .collect()
    };
    let next = AtomicUsize::new(0);
    let tally = Mutex::new(Tally::new());
    let start = Instant::now();
    std::thread::scope(|scope| {
        for _ in 0..workers {
            scope.spawn(|| {
                loop {
                    let k = next.fetch_add(1, Ordering::Relaxed);
                    let Some((sc, seed)) = cases.get(k) else {
                        break;
                    };
                    let r = run_case(sc, *seed);
                    if r.failed() {
                        println!("FAILED {sc} seed {seed}: {r:?}");
                    }
                    let mut t = tally.lock().unwrap_or_else(|e| e.into_inner());
                    t.add(&r);
                    if t.cases.is_multiple_of(1000) {
                        eprintln!(
                            "{} of {} cases, {:.0} s",
                            t.cases,
                            cases.len(),
                            start.elapsed().as_secs_f64()
                        );
                    }
                }
            });
        }
    });
    let t = tally.into_inner().unwrap_or_else(|e| e.into_inner());
    println!(
        "{} {} scenes x {seeds} seeds = {} cases ({}-{} beads), {} events, {:.1} s wall \
         ({workers} workers)",
        scenes.len(),
        if rough { "rough" } else { "smooth" },
        t.cases,
        t.beads.0,
        t.beads.1,
        t.events,
        start.elapsed().as_secs_f64()
    );
    println!(
        "stalls {} | runaways {} | non-finite {} | overlaps {} | energy gains {} | \
         (energy rises within the floors' bound: {} cases)",
        t.stalls, t.runaways, t.non_finite, t.overlaps, t.energy_gains, t.floor_gains
    );
    println!(
        "worst: {:.0} events per bead per period; overlap {:e} m ({:.3} of its tolerance), plate \
         penetration {:e} m, wall excess {:e} m; energy {:e} J/kg beyond the bound, largest rise \
         within it {:e} J/kg",
        t.worst_events_per_bead_period,
        t.worst_overlap_m,
        t.worst_overlap_ratio,
        t.worst_penetration_m,
        t.worst_wall_excess_m,
        t.worst_energy_excess,
        t.worst_floor_gain
    );
    if t.failures() > 0 {
        std::process::exit(1);
    }
}
