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

/// A scripted scene: a resting layer in which a disk of gas grows from `centre_m` with radius
/// `r0_m + front_velocity_m_per_s · t`. Beads inside are moving, and each is shown at a fresh
/// random offset of `step_m` from its resting place at every advance, so two frames differ there
/// and only there. Its dA/dt = β P exactly (for the disk, before it meets the wall), which makes
/// it a fixture with a known front velocity.
#[derive(Debug, Clone)]
pub struct GrowingDisk {
    pub base_m: Vec<[f64; 3]>,
    pub centre_m: [f64; 2],
    pub r0_m: f64,
    pub front_velocity_m_per_s: f64,
    pub step_m: f64,
    pub bead_diameter_m: f64,
    pub plate_radius_m: f64,
    seed: u64,
    t_s: f64,
    frame: u64,
    shown: Vec<[f64; 3]>,
    moving: Vec<bool>,
}

impl GrowingDisk {
    /// A disk starting at radius `r0_m` in an amorphous layer at coverage 0.5.
    pub fn new(
        plate_radius_m: f64,
        bead_diameter_m: f64,
        centre_m: [f64; 2],
        r0_m: f64,
        front_velocity_m_per_s: f64,
        seed: u64,
    ) -> Self {
        let base_m = amorphous_layer(0.5, plate_radius_m, bead_diameter_m, seed);
        let mut s = Self {
            shown: base_m.clone(),
            moving: vec![false; base_m.len()],
            base_m,
            centre_m,
            r0_m,
            front_velocity_m_per_s,
            step_m: 2.0 * bead_diameter_m,
            bead_diameter_m,
            plate_radius_m,
            seed,
            t_s: 0.0,
            frame: 0,
        };
        s.update();
        s
    }

    /// Radius of the gas disk now (m).
    pub fn radius_m(&self) -> f64 {
        self.r0_m + self.front_velocity_m_per_s * self.t_s
    }

    fn update(&mut self) {
        let r = self.radius_m();
        let (shown, moving) = displace_disk(
            &self.base_m,
            self.centre_m,
            r,
            self.step_m,
            self.plate_radius_m,
            self.seed.wrapping_mul(1_000_003).wrapping_add(self.frame),
        );
        self.shown = shown;
        self.moving = moving;
    }
}

impl super::BeadScene for GrowingDisk {
    fn time_s(&self) -> f64 {
        self.t_s
    }
    fn advance(&mut self, dt_s: f64) {
        self.t_s += dt_s;
        self.frame += 1;
        self.update();
    }
    fn positions_m(&self) -> &[[f64; 3]] {
        &self.shown
    }
    fn is_moving(&self, i: usize) -> bool {
        self.moving.get(i).copied().unwrap_or(false)
    }
    fn bead_diameter_m(&self) -> f64 {
        self.bead_diameter_m
    }
    fn plate_radius_m(&self) -> f64 {
        self.plate_radius_m
    }
}
