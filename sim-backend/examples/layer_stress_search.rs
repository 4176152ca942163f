//! Searches random layer scenes (the ranges of the `random_scenes_stay_physical` property) for a
//! case whose events explode or whose wall time runs away. A watchdog thread reports the case and
//! exits if one case takes longer than the limit (it found the draws in
//! `layer::tests::stress::HUNG`).
//!
//! Run: `cargo run --release -p shaker-sim --example layer_stress_search -- [cases] [seed]
//! [limit_s] [only_case]`

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;
use shaker_sim::layer::{Layer, Scene};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let only: Option<u64> = args.get(4).and_then(|s| s.parse().ok());
    let cases: u64 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(1000);
    let seed: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(1);
    let limit_s: f64 = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(5.0);
    let current = Arc::new(Mutex::new((Instant::now(), String::new())));
    let done = Arc::new(AtomicU64::new(0));
    {
        let current = current.clone();
        std::thread::spawn(move || {
            loop {
                std::thread::sleep(Duration::from_millis(200));
                let Ok((start, desc)) = current.lock().map(|g| g.clone()) else {
                    continue;
                };
                if start.elapsed().as_secs_f64() > limit_s {
                    println!("HANG > {limit_s} s: {desc}");
                    std::process::exit(2);
                }
            }
        });
    }
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let mut worst = (0.0f64, String::new());
    for k in 0..cases {
        let coverage = rng.random_range(0.05f64..0.85);
        let gamma = rng.random_range(0.0f64..3.0);
        let alpha = rng.random_range(0.5f64..1.0);
        let freq = rng.random_range(30.0f64..150.0);
        let rocking = rng.random_range(0.0f64..0.1);
        let lseed = rng.random_range(0u64..1000);
        if only.is_some_and(|o| o != k) {
            continue;
        }
        let desc = format!(
            "case {k}: coverage={coverage:?} gamma={gamma:?} alpha={alpha:?} freq={freq:?} rocking={rocking:?} seed={lseed}"
        );
        if let Ok(mut g) = current.lock() {
            *g = (Instant::now(), desc.clone());
        }
        let t0 = Instant::now();
        let mut s = Scene::default();
        s.plate.radius_cm = 1.2;
        s.plate.rocking = rocking;
        s.beads.coverage = coverage;
        s.materials.alpha_bead = alpha;
        s.materials.alpha_plate = alpha;
        s.materials.alpha_wall = alpha;
        let mut layer = Layer::new(&s, lseed);
        layer.set_drive(freq, gamma);
        layer.perturb_near(0.0, 0.0, 0.3);
        for _ in 0..3 {
            if let Err(e) = layer.try_advance(0.05) {
                println!("STALL {desc}: {e}");
                break;
            }
            let (o, p, w) = (
                layer.max_overlap_m(),
                layer.max_plate_penetration_m(),
                layer.max_wall_excess_m(),
            );
            let finite = layer.positions_m().iter().flatten().all(|c| c.is_finite());
            // The overlap tolerance of `layer::tests::stress::run_case` (riding beads meet
            // horizontally on the rocking plate).
            let x_max: f64 = layer
                .plate_motion()
                .harmonics
                .iter()
                .map(|h| h.amplitude_m.abs())
                .sum();
            let d = layer.bead_diameter_m();
            let o_tol = 1e-10 + (rocking * d * x_max / layer.plate_radius_m()).powi(2) / (2.0 * d);
            if o >= o_tol || p >= 1e-10 || w >= 1e-12 || !finite {
                println!(
                    "GEOMETRY {desc} at t={}: overlap {o:e} plate {p:e} wall {w:e} finite {finite}",
                    layer.time_s()
                );
            }
        }
        // Events per bead per drive period.
        let per_bead_s = layer.events() as f64 / (layer.len() as f64 * 0.15 * freq);
        let wall = t0.elapsed().as_secs_f64();
        if per_bead_s > worst.0 {
            worst = (
                per_bead_s,
                format!("{desc} -> {per_bead_s:.0} ev/bead/period, {wall:.3} s"),
            );
        }
        if per_bead_s > 200.0 || wall > 1.0 {
            println!(
                "SUSPECT {desc} -> {per_bead_s:.0} ev/bead/period, {} events, {wall:.3} s",
                layer.events()
            );
        }
        done.fetch_add(1, Ordering::Relaxed);
    }
    println!("{cases} cases done; worst {}", worst.1);
}
