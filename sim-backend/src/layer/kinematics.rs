//! Where a bead is between events: positions and velocities from its stored state (free flight,
//! riding the plate, asleep), the plate surface's motion under it, rolling resistance (and the
//! rolling-update event), and the cell grid's geometry (and the cell-crossing event).

use super::engine::Layer;
use super::types::{MIN_HOP_PERIODS, Mode};
use crate::G;

impl Layer {
    /// Local amplitude factor of the rocking mode.
    #[inline]
    pub(super) fn rock(&self, x: f64) -> f64 {
        1.0 + self.scene.plate.rocking * x / self.plate_radius_m
    }

    #[inline]
    pub(super) fn cell_coords(&self, x: f64, y: f64) -> (usize, usize) {
        let n = self.n_cells as f64;
        let cx = ((x + self.plate_radius_m) / self.cell_w)
            .floor()
            .clamp(0.0, n - 1.0);
        let cy = ((y + self.plate_radius_m) / self.cell_w)
            .floor()
            .clamp(0.0, n - 1.0);
        (cx as usize, cy as usize)
    }

    #[inline]
    pub(super) fn cell_index(&self, x: f64, y: f64) -> usize {
        let (cx, cy) = self.cell_coords(x, y);
        cy * self.n_cells + cx
    }

    pub(super) fn for_neighbours(&self, x: f64, y: f64, mut f: impl FnMut(usize)) {
        let (cx, cy) = self.cell_coords(x, y);
        self.for_cells_around(cx, cy, |c| {
            let (a, b) = self.cells.beads(c);
            for &j in a.iter().chain(b) {
                f(j as usize);
            }
        });
    }

    #[inline]
    pub(super) fn for_cells_around(&self, cx: usize, cy: usize, mut f: impl FnMut(usize)) {
        let n = self.n_cells;
        for yy in cy.saturating_sub(1)..=(cy + 1).min(n - 1) {
            for xx in cx.saturating_sub(1)..=(cx + 1).min(n - 1) {
                f(yy * n + xx);
            }
        }
    }

    /// Position of bead `i` at time `t` (≥ its local time), without changing it.
    #[inline(always)]
    pub(super) fn pos_at(&self, i: usize, t: f64) -> [f64; 3] {
        if self.mode[i] == Mode::Free {
            let k = &self.kin[i];
            let (p, v) = (k.pos, k.vel);
            let tau = t - k.t_loc;
            [
                p[0] + v[0] * tau,
                p[1] + v[1] * tau,
                p[2] + v[2] * tau - 0.5 * G * tau * tau,
            ]
        } else {
            self.pos_on_plate_at(i, t)
        }
    }

    /// [`Layer::pos_at`] of a bead riding the plate or asleep on it.
    #[inline(never)]
    fn pos_on_plate_at(&self, i: usize, t: f64) -> [f64; 3] {
        let p = self.kin[i].pos;
        let v = self.kin[i].vel;
        let tau = t - self.kin[i].t_loc;
        match self.mode[i] {
            Mode::Asleep => {
                let (zp, _) = self.drive.zv(t);
                [p[0], p[1], self.radius_m + self.rock(p[0]) * zp]
            }
            _ => {
                let x = p[0] + v[0] * tau;
                let (zp, _) = self.drive.zv(t);
                [x, p[1] + v[1] * tau, self.radius_m + self.rock(x) * zp]
            }
        }
    }

    #[inline(always)]
    pub(super) fn vel_at(&self, i: usize, t: f64) -> [f64; 3] {
        if self.mode[i] == Mode::Free {
            let k = &self.kin[i];
            [k.vel[0], k.vel[1], k.vel[2] - G * (t - k.t_loc)]
        } else {
            self.vel_on_plate_at(i, t)
        }
    }

    /// [`Layer::vel_at`] of a bead riding the plate or asleep on it.
    #[inline(never)]
    fn vel_on_plate_at(&self, i: usize, t: f64) -> [f64; 3] {
        let v = self.kin[i].vel;
        match self.mode[i] {
            Mode::Asleep => {
                let (_, vp) = self.drive.zv(t);
                [0.0, 0.0, self.rock(self.kin[i].pos[0]) * vp]
            }
            _ => {
                let (zp, vp) = self.drive.zv(t);
                let x = self.kin[i].pos[0] + v[0] * (t - self.kin[i].t_loc);
                [v[0], v[1], self.surface_vz(x, v[0], zp, vp)]
            }
        }
    }

    /// Vertical velocity of the plate surface under a bead at `x` moving at `vx`: d/dt of
    /// s(x)·z_p, including the rocking mode's slope (a riding bead that rolls across a rocking
    /// plate rises and falls with it; without that term a take-off left the bead at the plate's
    /// velocity but not the surface's, and the surface could overtake it by ~1e-9 m).
    #[inline]
    pub(super) fn surface_vz(&self, x: f64, vx: f64, zp: f64, vp: f64) -> f64 {
        self.rock(x) * vp + self.scene.plate.rocking * vx / self.plate_radius_m * zp
    }

    /// Brings bead `i`'s stored state to time `t`.
    pub(super) fn sync(&mut self, i: usize, t: f64) {
        if self.mode[i] == Mode::Free {
            let p = self.pos_at(i, t);
            let v = self.vel_at(i, t);
            self.kin[i].pos = p;
            self.kin[i].vel = v;
        } else if self.mode[i] == Mode::Riding {
            let tau = t - self.kin[i].t_loc;
            self.kin[i].pos[0] += self.kin[i].vel[0] * tau;
            self.kin[i].pos[1] += self.kin[i].vel[1] * tau;
        }
        self.kin[i].t_loc = t;
    }

    /// Rolling resistance of a riding bead: the constant deceleration accrued since the last
    /// update is applied as one impulse (the motion between updates is linear).
    pub(super) fn apply_roll(&mut self, i: usize, t: f64) {
        let mu = self.scene.materials.rolling_resistance_g * G;
        let dv = mu * (t - self.roll_t[i]).max(0.0);
        self.roll_t[i] = t;
        let v = &mut self.kin[i].vel;
        let sp = v[0].hypot(v[1]);
        // A bead that would stop within a nanosecond stops now (the stop time is computed in
        // floating point and may land a rounding short of it).
        if sp <= dv + mu * 1e-9 || sp == 0.0 {
            v[0] = 0.0;
            v[1] = 0.0;
        } else {
            let k = 1.0 - dv / sp;
            v[0] *= k;
            v[1] *= k;
        }
    }

    /// True if riding bead `i` is slower than the speed rolling resistance removes within the
    /// hop window (`MIN_HOP_PERIODS`): it would stop within the window, after rolling at most
    /// v²/(2μ) (< 3e-9 m with the scenes' μ = 0.02 g at 80 Hz), so it is stopped at once.
    pub(super) fn rolls_to_rest(&self, i: usize) -> bool {
        let mu = self.scene.materials.rolling_resistance_g * G;
        let window = MIN_HOP_PERIODS * self.drive.period_s();
        self.kin[i].vel[0].hypot(self.kin[i].vel[1]) <= mu * window
    }

    pub(super) fn roll_update(&mut self, i: usize, t: f64) {
        self.sync(i, t);
        if self.mode[i] == Mode::Riding {
            self.apply_roll(i, t);
        }
        self.bump_and_predict(i, t);
    }

    pub(super) fn cross_cell(&mut self, i: usize, t: f64, new_cell: usize) {
        let old = self.cell_of[i] as usize;
        self.cells.remove(old, i as u32);
        self.cells.insert(new_cell, i as u32);
        self.cell_of[i] = new_cell as u32;
        // The trajectory is unchanged: keep the other predictions, add the new neighbours.
        let n = self.n_cells;
        let (ox, oy) = (old % n, old / n);
        let p = self.pos_at(i, t);
        self.predict_cell(i, t, p);
        self.predict_pairs(i, t, Some((ox, oy)), usize::MAX, p);
    }
}
