//! Synthetic bead configurations for testing and benchmarking the camera and image pipeline
//! without running the layer: an amorphous resting layer and a disk of it set moving.

use rand::{RngExt, SeedableRng, rngs::StdRng};

/// A resting layer at the given coverage (fraction of the plate covered by bead cross-sections)
/// on a plate of radius `plate_radius_m`: a triangular lattice with the spacing that gives the
/// coverage, each bead jittered at random inside its own cell so no two overlap, then every bead
/// farther than a bead radius from the wall kept. Not a jammed packing, but disordered on the
/// camera's scale, which is what the pipeline sees.
pub fn amorphous_layer(
    coverage: f64,
    plate_radius_m: f64,
    bead_diameter_m: f64,
    seed: u64,
) -> Vec<[f64; 3]> {
    let r = 0.5 * bead_diameter_m;
    // coverage = π r² / (√3/2 a²) for lattice spacing a.
    let a = (std::f64::consts::PI * r * r / (coverage * 3f64.sqrt() / 2.0)).sqrt();
    let jitter = (0.5 * (a - 2.0 * r)).max(0.0);
    let mut rng = StdRng::seed_from_u64(seed);
    let dy = a * 3f64.sqrt() / 2.0;
    let n = (plate_radius_m / dy).ceil() as i64 + 1;
    let mut out = Vec::new();
    for j in -n..=n {
        for i in -n..=n {
            let x0 = (i as f64 + 0.5 * (j & 1) as f64) * a;
            let y0 = j as f64 * dy;
            // Uniform in a disk of radius `jitter`: neighbours stay ≥ a − 2·jitter = 2r apart.
            let rho = jitter * rng.random::<f64>().sqrt();
            let phi = rng.random_range(0.0..std::f64::consts::TAU);
            let (x, y) = (x0 + rho * phi.cos(), y0 + rho * phi.sin());
            if (x * x + y * y).sqrt() <= plate_radius_m - r {
                out.push([x, y, r]);
            }
        }
    }
    out
}

/// Beads within `radius_m` of `centre_m` moved by a random step of length `step_m` in a random
/// direction (kept inside the plate): the positions at the next frame and the moving flags.
pub fn displace_disk(
    positions_m: &[[f64; 3]],
    centre_m: [f64; 2],
    radius_m: f64,
    step_m: f64,
    plate_radius_m: f64,
    seed: u64,
) -> (Vec<[f64; 3]>, Vec<bool>) {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut moved = positions_m.to_vec();
    let mut moving = vec![false; positions_m.len()];
    for (i, p) in positions_m.iter().enumerate() {
        let (dx, dy) = (p[0] - centre_m[0], p[1] - centre_m[1]);
        if dx * dx + dy * dy <= radius_m * radius_m {
            moving[i] = true;
            let phi = rng.random_range(0.0..std::f64::consts::TAU);
            let mut q = [p[0] + step_m * phi.cos(), p[1] + step_m * phi.sin(), p[2]];
            let rq = (q[0] * q[0] + q[1] * q[1]).sqrt();
            if rq > plate_radius_m - p[2] {
                let s = (plate_radius_m - p[2]) / rq;
                q[0] *= s;
                q[1] *= s;
            }
            moved[i] = q;
        }
    }
    (moved, moving)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lattice_layer_has_the_coverage_and_no_overlaps() {
        let (d, rp) = (1.59e-3, 0.053);
        let pos = amorphous_layer(0.5, rp, d, 3);
        let cov = pos.len() as f64 * (d / 2.0).powi(2) / (rp * rp);
        // The wall trims a rim one radius wide: coverage within 5 % of 0.5.
        assert!((cov - 0.5).abs() < 0.025, "coverage {cov}");
        // Neighbours only within a few spacings; brute force is fine at this size.
        for (i, p) in pos.iter().enumerate() {
            for q in &pos[i + 1..] {
                let d2 = (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2);
                assert!(d2 >= d * d * (1.0 - 1e-12));
            }
        }
    }
}
