//! Cost of the gas a trial in the band a_l < Γ < a_c pays for: quench (the scene's), then Γ at f
//! with one bead kicked at the centre, `warm` s for the front to cross the layer, then `steps`
//! steps of 0.5 s, each timed, with the engine's work counters by kind.
//!
//! Run: `cargo run --release -p shaker-sim --example layer_band_probe -- [scene.toml] [freq_hz]
//! [accel_g] [warm_s] [steps] [kick_m_per_s]` (defaults scenes/small.toml 80 0.88 30 10 0.5; a
//! kick of 0: no perturbation, as in an a_c trial).

use std::time::Instant;

mod common;

use shaker_sim::layer::{Layer, Scene};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let path = args.get(1).cloned().unwrap_or_else(|| {
        concat!(env!("CARGO_MANIFEST_DIR"), "/../scenes/small.toml").to_string()
    });
    let arg = |k: usize, d: f64| args.get(k).and_then(|s| s.parse().ok()).unwrap_or(d);
    let (freq, accel, warm, steps) = (arg(2, 80.0), arg(3, 0.88), arg(4, 30.0), arg(5, 10.0));
    let kick = arg(6, 0.5);
    let s = Scene::from_file(&path)?;
    let mut l = Layer::new(&s, 1);
    l.set_drive(freq, 0.0);
    let q = l.quench();
    l.set_drive(freq, accel);
    if kick > 0.0 {
        l.perturb_near(0.0, 0.0, kick);
    }
    let t0 = Instant::now();
    let e0 = l.events();
    l.try_advance(warm)?;
    println!(
        "quench {} events; front stage {warm} s: {} events, {:.3} s wall, moving {} of {}",
        q.events,
        l.events() - e0,
        t0.elapsed().as_secs_f64(),
        l.moving_count(),
        l.len()
    );
    let c0 = l.event_counts();
    // Mean bead modes over the steps: asleep, riding, free.
    let mut modes = [0usize; 3];
    let (events, wall) = common::timed_steps(&mut l, steps as usize, |l| {
        for (sum, m) in modes.iter_mut().zip(l.mode_counts()) {
            *sum += m;
        }
        format!("moving {}", l.moving_count())
    })?;
    let c = l.event_counts();
    let n = steps.max(1.0);
    println!(
        "mean beads asleep {:.0}, riding {:.0}, free {:.0}",
        modes[0] as f64 / n,
        modes[1] as f64 / n,
        modes[2] as f64 / n
    );
    let per_s = |a: u64, b: u64| (a - b) as f64 / (common::STEP_S * steps);
    println!(
        "per simulated s: plate {:.0}, takeoff {:.0}, wall {:.0}, cell {:.0}, pair {:.0}, roll {:.0}, \
         kick {:.0}, plate_check {:.0}, stale {:.0}",
        per_s(c.plate, c0.plate),
        per_s(c.takeoff, c0.takeoff),
        per_s(c.wall, c0.wall),
        per_s(c.cell, c0.cell),
        per_s(c.pair, c0.pair),
        per_s(c.roll, c0.roll),
        per_s(c.kick, c0.kick),
        per_s(c.plate_check, c0.plate_check),
        per_s(c.stale, c0.stale),
    );
    common::print_total(events, wall, steps as usize);
    Ok(())
}
