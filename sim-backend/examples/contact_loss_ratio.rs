//! The contact law alone against Painter & Behringer's friction-to-inelastic loss ratio (PRE 62,
//! 2380 (2000): beads that slide on the plate after a collision lose 5–6× what their normal
//! restitution takes). Two beads rolling on the plate collide (Walton's law of
//! `shaker_sim::impact`, the contact normal horizontal, the plate taking the vertical part of the
//! impulse), then both slide into rolling again (`roll_without_slipping`). Velocities are 2-D
//! Gaussian, collisions weighted by their rate (∝ |g|, impact parameter uniform); the ratio is
//! speed-independent (Walton's sticking criterion compares speeds). Printed per (μ, β0): the
//! mean loss to the normal restitution, to bead–bead friction, to sliding on the plate, and
//! (friction + sliding)/normal.
//!
//! Run: `cargo run --release -p shaker-sim --example contact_loss_ratio -- [samples] [seed]`

use rand::{RngExt, SeedableRng};
use rand_distr::{Distribution, StandardNormal};
use rand_pcg::Pcg64Mcg;
use shaker_sim::impact::{
    SPHERE_INERTIA_FACTOR, Walton, roll_without_slipping, rolling_spin, walton_pair,
};

const R: f64 = 0.795e-3;

fn energy(v: [[f64; 3]; 2], w: [[f64; 3]; 2]) -> f64 {
    let sq = |a: [f64; 3]| a.iter().map(|c| c * c).sum::<f64>();
    (0..2)
        .map(|b| 0.5 * sq(v[b]) + 0.5 * SPHERE_INERTIA_FACTOR * R * R * sq(w[b]))
        .sum()
}

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let samples: usize = a.get(1).and_then(|s| s.parse().ok()).unwrap_or(200_000);
    let seed: u64 = a.get(2).and_then(|s| s.parse().ok()).unwrap_or(1);
    let e = 0.93;
    println!("e = {e}, {samples} collisions per row, seed {seed}");
    println!(
        "mu     beta0  normal    bead-bead  sliding   (bead-bead+sliding)/normal  sliding/normal"
    );
    for (mu, beta0) in [
        (0.1, 0.3),
        (0.1, 0.45),
        (0.2, 0.375),
        (0.3, 0.3),
        (0.3, 0.45),
    ] {
        let law = Walton::rough(mu, beta0).expect("rough");
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        let (mut ln, mut lt, mut ls, mut wsum) = (0.0, 0.0, 0.0, 0.0);
        for _ in 0..samples {
            let mut g2 = || -> [f64; 3] {
                let x: f64 = StandardNormal.sample(&mut rng);
                let y: f64 = StandardNormal.sample(&mut rng);
                [x, y, 0.0]
            };
            let v = [g2(), g2()];
            let g = [v[0][0] - v[1][0], v[0][1] - v[1][1]];
            let gl = g[0].hypot(g[1]);
            if gl == 0.0 {
                continue;
            }
            // Contact normal from j to i: n·ĝ = −cos θ, sin θ = b/d uniform in [−1, 1).
            let s: f64 = rng.random_range(-1.0..1.0);
            let c = (1.0 - s * s).sqrt();
            let gh = [g[0] / gl, g[1] / gl];
            let n = [-c * gh[0] - s * gh[1], -c * gh[1] + s * gh[0], 0.0];
            let w = [
                rolling_spin([v[0][0], v[0][1]], 0.0, R),
                rolling_spin([v[1][0], v[1][1]], 0.0, R),
            ];
            let e0 = energy(v, w);
            let gn = (v[0][0] - v[1][0]) * n[0] + (v[0][1] - v[1][1]) * n[1];
            let lambda = 0.5 * (1.0 + e) * -gn;
            let normal_loss = 0.25 * (1.0 - e * e) * gn * gn;
            let (dv, dw) = walton_pair(v, w, n, R, lambda, &law);
            // The plate takes the vertical part of the impulse (both beads stay on it).
            let mut v1 = v;
            let mut w1 = w;
            for k in 0..2 {
                v1[0][k] += lambda * n[k] + dv[k];
                v1[1][k] -= lambda * n[k] + dv[k];
            }
            for wb in &mut w1 {
                for (c, d) in wb.iter_mut().zip(dw) {
                    *c += d;
                }
            }
            let e1 = energy(v1, w1);
            let mut v2 = v1;
            let mut w2 = w1;
            for b in 0..2 {
                let (vh, wr) = roll_without_slipping([v1[b][0], v1[b][1]], w1[b], R);
                v2[b] = [vh[0], vh[1], 0.0];
                w2[b] = wr;
            }
            let e2 = energy(v2, w2);
            // Weight by the collision rate ∝ |g|.
            ln += gl * normal_loss;
            lt += gl * (e0 - e1 - normal_loss);
            ls += gl * (e1 - e2);
            wsum += gl;
        }
        let (ln, lt, ls) = (ln / wsum, lt / wsum, ls / wsum);
        println!(
            "{mu:<6} {beta0:<6} {ln:<9.4} {lt:<10.4} {ls:<9.4} {:<27.2} {:.2}",
            (lt + ls) / ln,
            ls / ln
        );
    }
}
