//! Sleeping: a bead riding at rest where the plate cannot lift it has no events until a moving
//! bead hits it or the drive changes. A drive change brings every bead to the present under the
//! old motion, wakes the beads the new one can lift, and rebuilds the calendar.

use std::sync::OnceLock;

use super::drive::Drive;
use super::engine::Layer;
use super::types::Mode;
use crate::plate::HarmonicPlate;

impl Layer {
    /// True if a bead riding at rest at `x` can never be lifted by the plate alone, or only by
    /// less than `materials.lock_hop_m`: `held_s` covers both (and the still plate), see
    /// `Drive::held_amplitude`.
    #[inline]
    pub(super) fn plate_holds(&self, x: f64) -> bool {
        self.rock(x) <= self.held_s
    }

    pub(super) fn can_sleep(&self, i: usize) -> bool {
        self.scene.engine.sleeping
            && self.mode[i] == Mode::Riding
            && self.kin[i].vel[0] == 0.0
            && self.kin[i].vel[1] == 0.0
            && self.plate_holds(self.kin[i].pos[0])
    }

    pub(super) fn wake(&mut self, i: usize) {
        if self.mode[i] == Mode::Asleep {
            self.mode[i] = Mode::Riding;
            self.moving += 1;
            self.roll_t[i] = self.kin[i].t_loc;
            self.kin[i].vel = [0.0; 3];
        }
    }

    /// Puts bead `i` to sleep at `t` and predicts its moving neighbours' pairs with it, but
    /// bead `skip`'s (`usize::MAX`: none; see `bump_and_predict_pair`).
    pub(super) fn fall_asleep(&mut self, i: usize, t: f64, skip: usize) {
        self.mode[i] = Mode::Asleep;
        self.moving -= 1;
        self.kin[i].vel = [0.0; 3];
        self.kin[i].t_loc = t;
        self.kin[i].horizon = f64::INFINITY;
        self.counter[i] = self.counter[i].wrapping_add(1);
        // Moving neighbours must learn about the now static bead.
        self.predict_pairs(i, t, None, skip, self.pos_at(i, t));
    }

    pub(super) fn apply_plate(&mut self, plate: HarmonicPlate) {
        let now = self.now;
        self.positions_cache = OnceLock::new();
        // Bring everything to `now` under the old motion.
        for i in 0..self.len() {
            if self.mode[i] != Mode::Asleep {
                self.sync(i, now);
                if self.mode[i] == Mode::Riding {
                    self.apply_roll(i, now);
                }
            }
        }
        self.drive = Drive::new(plate);
        self.held_s = self.drive.held_amplitude(
            self.scene.materials.lock_hop_m,
            1.0 + self.scene.plate.rocking.abs(),
        );
        // The new waveform may start at a slightly different height: a free bead that would now
        // be inside the plate is put on its surface.
        let (zp, vp) = self.drive.zv(now);
        for i in 0..self.len() {
            if self.mode[i] == Mode::Free {
                let s = self.rock(self.kin[i].pos[0]);
                let floor = self.radius_m + s * zp;
                if self.kin[i].pos[2] < floor {
                    self.kin[i].pos[2] = floor;
                    self.kin[i].vel[2] = self.kin[i].vel[2].max(s * vp);
                }
            } else if self.mode[i] == Mode::Asleep && !self.plate_holds(self.kin[i].pos[0]) {
                self.kin[i].t_loc = now;
                self.wake(i);
            }
        }
        if !self.scene.engine.sleeping {
            for i in 0..self.len() {
                if self.mode[i] == Mode::Asleep {
                    self.kin[i].t_loc = now;
                    self.wake(i);
                }
            }
        }
        self.resync();
    }

    /// Rebuilds the event calendar from scratch at `now`.
    pub(super) fn resync(&mut self) {
        let now = self.now;
        self.calendar.clear();
        for i in 0..self.len() {
            if self.mode[i] == Mode::Asleep && !self.scene.engine.sleeping {
                self.kin[i].t_loc = now;
                self.wake(i);
            }
            if self.mode[i] != Mode::Asleep {
                self.sync(i, now);
                self.search_from[i] = f64::NEG_INFINITY;
                self.chatter_exit[i] = f64::NAN;
                self.counter[i] = self.counter[i].wrapping_add(1);
            }
        }
        for i in 0..self.len() {
            if self.mode[i] != Mode::Asleep {
                self.predict(i, now);
            }
        }
        self.schedule_kicks(now);
    }
}
