//! Rotating beads: each bead's spin, Walton's contact law at its impacts ([`crate::impact`]:
//! [`walton_pair`], [`walton_on_surface`]) and what the plate does to a spinning bead that rides
//! it. Nothing here runs for smooth surfaces (no `[friction]`, or β0 = −1 or μ = 0 for a surface),
//! so smooth spheres keep the smooth engine's trajectories to the bit.
//!
//! **Riding beads roll.** A bead on the plate presses on it with m(g + s·a_p) > 0, so with plate
//! friction μ > 0 its slip s = v_h − r(ω × ẑ)_h decays at (7/2)·μ(g + s·a_p): it stops within
//! 2|s|/(7μg) (a 0.1 m/s slip at μ = 0.2: 15 ms, about one period at 80 Hz), and the impulse that
//! stops it acts at the contact point, so the angular momentum about that point — hence the
//! rolling velocity v − (2/7)·s — does not depend on μ or on how the plate moves meanwhile. The
//! engine takes that sliding phase as instantaneous: a bead that comes onto the plate, or leaves
//! a collision or a wall hit still riding, rolls at once at v − (2/7)·s
//! ([`roll_without_slipping`]); its motion stays linear between events, as every riding bead's
//! must for the pair predictions. While it rides, its horizontal spin is the rolling one of its
//! velocity (rolling resistance slows both); only the spin about the vertical is stored. When it
//! leaves the plate (take-off, a kick, a collision that lifts it) it takes that spin into the air,
//! where free flight keeps it.

use super::engine::Layer;
use super::types::Mode;
use crate::impact::{Walton, roll_without_slipping, rolling_spin, walton_on_surface, walton_pair};

impl Layer {
    /// Spin of bead `i` (rad/s): the stored one in flight (and on a smooth plate); on a rough
    /// plate the rolling spin of its horizontal velocity and its stored spin about the vertical.
    #[inline]
    pub(super) fn spin_at(&self, i: usize) -> [f64; 3] {
        if self.mode[i] != Mode::Free && self.laws.plate.is_some() {
            let v = self.kin[i].vel;
            let wz = self.spin[i][2];
            if self.mode[i] == Mode::Asleep {
                [0.0, 0.0, wz]
            } else {
                rolling_spin([v[0], v[1]], wz, self.radius_m)
            }
        } else {
            self.spin[i]
        }
    }

    /// Riding bead `i` is about to leave the plate: its spin is stored as it is now (call before
    /// its mode changes).
    #[inline]
    pub(super) fn spin_leaves_plate(&mut self, i: usize) {
        if self.laws.plate.is_some() {
            self.spin[i] = self.spin_at(i);
        }
    }

    /// Bead `i`, riding, rolls without slipping (a rough plate; see the module docs).
    #[inline]
    pub(super) fn roll_on_plate(&mut self, i: usize) {
        if self.laws.plate.is_none() || self.mode[i] != Mode::Riding {
            return;
        }
        let v = self.kin[i].vel;
        let (vh, w) = roll_without_slipping([v[0], v[1]], self.spin[i], self.radius_m);
        self.kin[i].vel[0] = vh[0];
        self.kin[i].vel[1] = vh[1];
        self.spin[i] = w;
    }

    /// Walton's law at a bead–plate impact of free bead `i` (surface normal ẑ) whose normal
    /// velocity changes by `dv_normal`, its velocity at the impact in `kin[i].vel`: the
    /// horizontal velocity and the spin change (the vertical velocity does not: Δv ⊥ ẑ).
    #[inline]
    pub(super) fn plate_friction(&mut self, i: usize, dv_normal: f64, law: &Walton) {
        let (dv, dw) = walton_on_surface(
            self.kin[i].vel,
            self.spin[i],
            [0.0, 0.0, 1.0],
            self.radius_m,
            dv_normal,
            law,
        );
        self.kin[i].vel[0] += dv[0];
        self.kin[i].vel[1] += dv[1];
        for (w, d) in self.spin[i].iter_mut().zip(dw) {
            *w += d;
        }
    }

    /// Walton's law at a bead–wall impact of bead `i` (spin `w` before it, inward
    /// horizontal normal `n`, normal velocity change `dv_normal`); its horizontal velocity (in
    /// `kin[i].vel`) is already the normal law's. A bead riding the plate meets the wall in the
    /// plane: only its horizontal slip counts (the plate holds its height), and it rolls on
    /// afterwards, but not back into the wall: a rolling bead that bounces off a wall slowly
    /// (α_wall < 2/5) keeps a spin that would drive it back, which hard spheres resolve as
    /// ever shorter bounces against the wall; the wall takes that part, and the bead leaves at
    /// least at `min_inward` (the wall rule's floor; without it the same wall event came due at
    /// the same time for ever, `rough_stress`).
    pub(super) fn wall_friction(
        &mut self,
        i: usize,
        w: [f64; 3],
        n: [f64; 3],
        dv_normal: f64,
        min_inward: f64,
    ) {
        let Some(law) = self.laws.wall else {
            return;
        };
        let free = self.mode[i] == Mode::Free;
        let vz = if free { self.kin[i].vel[2] } else { 0.0 };
        let wr = if free { w } else { [0.0, 0.0, w[2]] };
        let v = [self.kin[i].vel[0], self.kin[i].vel[1], vz];
        let (dv, dw) = walton_on_surface(v, wr, n, self.radius_m, dv_normal, &law);
        self.kin[i].vel[0] += dv[0];
        self.kin[i].vel[1] += dv[1];
        if free {
            self.kin[i].vel[2] += dv[2];
            // The vertical velocity changed: a plate search deferred past a take-off's release
            // (`search_from`) no longer holds (it let a bead pushed down at the wall sink 0.4 µm
            // into the plate, `rough_stress`).
            self.search_from[i] = f64::NEG_INFINITY;
            self.chatter_exit[i] = f64::NAN;
        }
        self.spin[i] = std::array::from_fn(|k| w[k] + dw[k]);
        if !free {
            self.roll_on_plate(i);
            let v = &mut self.kin[i].vel;
            let inward = v[0] * n[0] + v[1] * n[1];
            if inward < min_inward {
                v[0] += (min_inward - inward) * n[0];
                v[1] += (min_inward - inward) * n[1];
            }
        }
    }

    /// Walton's tangential impulse of a bead–bead collision (normal `n` from j to i, normal
    /// impulse `dv_normal` per unit mass, velocities `v` at the collision): added to `new_v`,
    /// and the beads' spins after it. None when every surface is smooth (nothing to do).
    ///
    /// `impact` false (the TC rule: a collision within `tc_s` of either bead's previous one)
    /// leaves the contact smooth as well as elastic: such collisions stand for a sustained
    /// contact, which an impact law does not describe, and with friction in them a bead wedged
    /// in a cluster traded spin and translation with its neighbours in endless collisions at
    /// one instant (200,000 events in 0 s: `rough_stress`, coverage 0.85 at 0.1 g, 60 Hz).
    pub(super) fn pair_friction(
        &self,
        ij: [usize; 2],
        v: [[f64; 3]; 2],
        n: [f64; 3],
        dv_normal: f64,
        impact: bool,
        new_v: &mut [[f64; 3]; 2],
    ) -> Option<[[f64; 3]; 2]> {
        if !self.laws.any() {
            return None;
        }
        let mut w = [self.spin_at(ij[0]), self.spin_at(ij[1])];
        if let Some(law) = self.laws.bead.filter(|_| impact) {
            let (dv, dw) = walton_pair(v, w, n, self.radius_m, dv_normal, &law);
            for k in 0..3 {
                new_v[0][k] += dv[k];
                new_v[1][k] -= dv[k];
                w[0][k] += dw[k];
                w[1][k] += dw[k];
            }
        }
        Some(w)
    }

    /// After a bead–bead collision: bead `b`'s spin is `w`; on the plate it slides into rolling
    /// (`roll_on_plate`), under the TC rule too. The plate's friction cannot act during the
    /// collision (its normal force is finite), so the collision changes the bead's velocity and
    /// not its spin, whatever rule gives the impulse; a riding bead's stored state is its
    /// rolling velocity, its horizontal spin implied by it (`spin_at`), so leaving it unrolled
    /// gave it the rolling spin of the new velocity for nothing: ½·q·|Δv|² of energy per unit
    /// mass (a free bead stopped by an elastic TC-rule collision with a riding bead at rest
    /// left it 1.4 times the energy it came with, `pair_energy`).
    pub(super) fn set_spin_after_pair(&mut self, b: usize, w: [f64; 3]) {
        self.spin[b] = w;
        self.roll_on_plate(b);
    }
}

impl Layer {
    /// Σ over beads of the energy per unit mass, ½v² + g·z + ½·q·r²·ω² (translation, height,
    /// rotation; J/kg), at the current time.
    pub fn specific_energy_with_spin_sum(&self) -> f64 {
        let q = crate::impact::SPHERE_INERTIA_FACTOR;
        let r2 = self.radius_m * self.radius_m;
        (0..self.len())
            .map(|i| {
                let p = self.pos_at(i, self.now);
                let v = self.vel_at(i, self.now);
                let w = self.spin_at(i);
                0.5 * (v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
                    + crate::G * p[2]
                    + 0.5 * q * r2 * (w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
            })
            .sum()
    }

    /// Spin of bead `i` at the current time (rad/s).
    pub fn spin_rad_per_s(&self, i: usize) -> [f64; 3] {
        self.spin_at(i)
    }
}
