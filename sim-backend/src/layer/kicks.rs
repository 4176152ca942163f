//! Kicks: the plate's roughness kicks resting beads at random (a Poisson process whose rate grows
//! with the local Γ, drawn by thinning), and [`Layer::perturb_near`] kicks one bead on purpose.

use rand::RngExt;

use super::engine::Layer;
use super::types::{Event, EventKind, Mode};
use crate::G;

impl Layer {
    pub(super) fn kick_rate_hz(&self, x: f64) -> f64 {
        let rough = &self.scene.roughness;
        if self.drive.still || rough.rate_at_1g_hz == 0.0 {
            return 0.0;
        }
        let gamma_local = self.rock(x) * self.drive.max_down_accel / G;
        rough.rate_at_1g_hz * ((gamma_local.min(1.0) - 1.0) / rough.width_g).exp()
    }

    pub(super) fn schedule_kicks(&mut self, now: f64) {
        self.kick_gen = self.kick_gen.wrapping_add(1);
        let x_max = self.plate_radius_m * self.scene.plate.rocking.signum();
        self.kick_rate_max_hz = self.kick_rate_hz(x_max).max(self.kick_rate_hz(-x_max));
        self.push_next_kick(now);
    }

    pub(super) fn push_next_kick(&mut self, now: f64) {
        let total = self.kick_rate_max_hz * self.len() as f64;
        if total > 1e-9 {
            let u: f64 = self.rng.random_range(f64::MIN_POSITIVE..1.0);
            let owner = self.len();
            self.calendar.push(
                owner,
                Event {
                    t: now - u.ln() / total,
                    i: u32::MAX,
                    j: 0,
                    ci: self.kick_gen,
                    cj: 0,
                    kind: EventKind::Kick,
                },
            );
        }
    }

    pub(super) fn roughness_kick(&mut self, t: f64) {
        self.push_next_kick(t);
        let n = self.len();
        if n == 0 {
            return;
        }
        // Thinning: a uniformly chosen bead accepts with its local rate over the maximum rate.
        let i = self.rng.random_range(0..n);
        let accept: f64 = self.rng.random_range(0.0..1.0);
        if self.mode[i] == Mode::Free
            || accept * self.kick_rate_max_hz >= self.kick_rate_hz(self.kin[i].pos[0])
        {
            return;
        }
        let mean = self.scene.roughness.kick_m_per_s;
        let e1: f64 = self.rng.random_range(f64::MIN_POSITIVE..1.0);
        let e2: f64 = self.rng.random_range(f64::MIN_POSITIVE..1.0);
        let phi = self.rng.random_range(0.0..std::f64::consts::TAU);
        let (up, side) = (-mean * e1.ln(), -mean * e2.ln());
        self.kick(i, t, up, [side * phi.cos(), side * phi.sin()]);
    }

    /// Gives bead `i` an upward speed `up` relative to the plate and adds `horizontal`.
    pub(super) fn kick(&mut self, i: usize, t: f64, up: f64, horizontal: [f64; 2]) {
        if self.mode[i] == Mode::Asleep {
            self.kin[i].t_loc = t;
            self.wake(i);
        }
        self.sync(i, t);
        if self.mode[i] == Mode::Riding {
            self.apply_roll(i, t);
            let p = self.pos_at(i, t);
            let v = self.vel_at(i, t);
            self.kin[i].pos = p;
            self.kin[i].vel = [v[0], v[1], v[2] + up];
            self.spin_leaves_plate(i);
            self.mode[i] = Mode::Free;
        } else {
            self.kin[i].vel[2] += up;
        }
        self.kin[i].vel[0] += horizontal[0];
        self.kin[i].vel[1] += horizontal[1];
        self.search_from[i] = f64::NEG_INFINITY;
        self.chatter_exit[i] = f64::NAN;
        self.counter[i] = self.counter[i].wrapping_add(1);
        self.predict(i, t);
    }
}
