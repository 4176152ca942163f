//! Checks the tests and probes read (overlaps, plate penetration, wall excess, the energy sum)
//! and the XYZ export.

use super::engine::Layer;
use crate::G;

impl Layer {
    /// Σ (½ v² + g z) over the beads at the current time (J/kg per bead mass; z from the plate's
    /// mean surface): conserved on a still plate when every restitution is 1.
    pub fn specific_energy_sum(&self) -> f64 {
        (0..self.len())
            .map(|i| {
                let p = self.pos_at(i, self.now);
                let v = self.vel_at(i, self.now);
                0.5 * (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]) + G * p[2]
            })
            .sum()
    }

    /// Largest overlap between two beads at the current time (m; 0 if none). O(N).
    pub fn max_overlap_m(&self) -> f64 {
        let p = self.positions_m();
        let mut worst = 0.0f64;
        for i in 0..p.len() {
            self.for_neighbours(p[i][0], p[i][1], |j| {
                if j > i {
                    let d2 = (0..3).map(|k| (p[i][k] - p[j][k]).powi(2)).sum::<f64>();
                    worst = worst.max(self.diameter_m - d2.sqrt());
                }
            });
        }
        worst
    }

    /// Deepest penetration of a bead into the plate at the current time (m; 0 if none).
    pub fn max_plate_penetration_m(&self) -> f64 {
        let (zp, _) = self.drive.zv(self.now);
        let p = self.positions_m();
        p.iter()
            .map(|q| self.radius_m + self.rock(q[0]) * zp - q[2])
            .fold(0.0, f64::max)
    }

    /// Furthest excursion of a bead centre beyond the wall's reach (m; 0 if none).
    pub fn max_wall_excess_m(&self) -> f64 {
        self.positions_m()
            .iter()
            .map(|q| q[0].hypot(q[1]) - self.wall_radius_m)
            .fold(0.0, f64::max)
    }

    /// Writes the bead centres as an XYZ file (3-D export; mm).
    pub fn write_xyz(&self, mut out: impl std::io::Write) -> std::io::Result<()> {
        writeln!(out, "{}", self.len())?;
        writeln!(
            out,
            "t_s={} bead_diameter_mm={}",
            self.now,
            self.diameter_m * 1e3
        )?;
        for (i, p) in self.positions_m().iter().enumerate() {
            let tag = if self.is_moving(i) { "M" } else { "S" };
            writeln!(
                out,
                "{tag} {:.5} {:.5} {:.5}",
                p[0] * 1e3,
                p[1] * 1e3,
                p[2] * 1e3
            )?;
        }
        Ok(())
    }
}
