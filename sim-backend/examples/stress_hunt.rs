//! Diagnostic (not a test): draws scenes from the stress property's ranges and reports slow ones.
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;
use shaker_sim::layer::{Layer, Scene};
use std::time::Instant;
fn main() {
    let a: Vec<String> = std::env::args().collect();
    let tilt: f64 = a.get(1).and_then(|s| s.parse().ok()).unwrap_or(0.05);
    let cases: u64 = a.get(2).and_then(|s| s.parse().ok()).unwrap_or(200);
    let mut r = Pcg64Mcg::seed_from_u64(7);
    for c in 0..cases {
        let coverage = r.random_range(0.05..0.85);
        let gamma = r.random_range(0.0..3.0);
        let alpha = r.random_range(0.5..1.0);
        let freq = r.random_range(30.0..150.0);
        let rocking = r.random_range(0.0..0.1);
        let seed = r.random_range(0u64..1000);
        let mut s = Scene::default();
        s.plate.radius_cm = 1.2;
        s.plate.rocking = rocking;
        s.beads.coverage = coverage;
        s.materials.alpha_bead = alpha;
        s.materials.alpha_plate = alpha;
        s.materials.alpha_wall = alpha;
        s.roughness.tilt_rad = tilt;
        let mut l = Layer::new(&s, seed);
        l.set_drive(freq, gamma);
        l.perturb_near(0.0, 0.0, 0.3);
        let t0 = Instant::now();
        let mut worst = 0u64;
        for _ in 0..30 {
            let e0 = l.events();
            l.advance(0.005);
            worst = worst.max(l.events() - e0);
            if t0.elapsed().as_secs_f64() > 5.0 {
                break;
            }
        }
        let w = t0.elapsed().as_secs_f64();
        if w > 1.0 || c % 50 == 0 {
            println!("case {c}: cov {coverage:.3} gamma {gamma:.3} alpha {alpha:.3} f {freq:.1} rock {rocking:.3} seed {seed} n {} t {:.3} events {} wall {w:.2}s worst/5ms {worst}", l.len(), l.time_s(), l.events());
        }
    }
}
