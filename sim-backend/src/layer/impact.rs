//! The layer's plate and wall impacts: a free bead meets the plate (the impact law of
//! [`crate::impact`], on a flat or locally tilted surface), locks onto it when the rest of the
//! chatter is negligible or provably summable, leaves it when the plate's downward acceleration
//! passes g, and bounces off the circular wall.

use rand_distr::{Distribution, StandardNormal};

use super::engine::Layer;
use super::types::{CHATTER_LOCK_PERIODS, MIN_HOP_PERIODS, Mode, SEPARATION_FLOOR_M_PER_S};
use crate::G;
use crate::bead::contact::first_root;
use crate::impact::{chatter_window, rebound_relative, tilted_rebound};

/// Relative speeds below this (m/s; a hop of ~5e-20 m) lock whatever the restitution.
const LOCK_SPEED_FLOOR: f64 = 1e-9;

impl Layer {
    /// The impact law ([`crate::impact`]) against the local plate, whose surface moves at
    /// s(x)·v_p plus the rocking slope's term; then chatter lock if the remaining chatter
    /// sequence is negligibly short or provably summable.
    pub(super) fn plate_impact(&mut self, i: usize, t: f64) {
        self.sync(i, t);
        let s = self.rock(self.kin[i].pos[0]);
        let (zp, vp, ap) = self.drive.zva(t);
        let vpl = self.surface_vz(self.kin[i].pos[0], self.kin[i].vel[0], zp, vp);
        let (zpl, apl) = (s * zp, s * ap);
        let alpha = self.scene.materials.alpha_plate;
        // A rough plate (`layer::spin`) takes the tangential part by Walton's law instead.
        let law = self.laws.plate;
        let kt = if law.is_some() {
            1.0
        } else {
            self.scene.materials.plate_tangential_restitution
        };
        let u_in = self.kin[i].vel[2] - vpl;
        let tilt = self.scene.roughness.tilt_rad;
        let mut u_out = if u_in < 0.0 && tilt > 0.0 {
            self.rough_impact(i, u_in, alpha, tilt, kt)
        } else if u_in < 0.0 {
            self.kin[i].vel[0] *= kt;
            self.kin[i].vel[1] *= kt;
            rebound_relative(u_in, alpha)
        } else {
            u_in
        };
        if let Some(law) = &law
            && u_in < 0.0
        {
            self.plate_friction(i, (1.0 + alpha) * -u_in, law);
        }
        // The end of a summed chatter stretch (below): the bead leaves as the last hop did.
        if !self.chatter_exit[i].is_nan() {
            u_out = self.chatter_exit[i];
            self.chatter_exit[i] = f64::NAN;
        }
        self.kin[i].pos[2] = self.radius_m + zpl;
        self.search_from[i] = f64::NEG_INFINITY;
        if self.locks(u_out, apl, alpha, self.kin[i].vel[0]) {
            self.mode[i] = Mode::Riding;
            self.roll_t[i] = t;
            self.roll_on_plate(i);
        } else {
            // Never leave at exactly the plate's speed: with the plate falling away faster than
            // g the gap then opens only quadratically, h'(t) = 0, and the root search returns
            // the same impact at the same time, forever.
            u_out = u_out.max(SEPARATION_FLOOR_M_PER_S);
            let hold = G + apl;
            let window = CHATTER_LOCK_PERIODS * self.drive.period_s();
            if hold > 1e-6 && 2.0 * u_out < hold * window {
                // Hops shorter than the lock window, in a chatter too long to lock (α near 1):
                // the plate's acceleration is constant over the window to the same accuracy
                // the lock assumes, so the K hops that fit in it form the geometric series
                // u_k = α^k u and are taken as one hop of the same duration S_K (apex
                // hold·S_K²/8 < 1e-9 m), landing with the K-th hop's exit speed and the
                // tangential restitution of the K impacts. Unsummed, such chatter costs one event
                // per hop 2u/(g + a_p), unbounded as u → 0 (a hang for α → 1).
                let x = hold * window / (2.0 * u_out);
                let k = if alpha < 1.0 {
                    let arg = 1.0 - x * (1.0 - alpha);
                    // arg > 0 here: otherwise the whole series fits in the window, and `locks`
                    // has locked the bead.
                    (arg.ln() / alpha.ln()).floor().max(1.0)
                } else {
                    x.floor().max(1.0)
                };
                let ak = alpha.powf(k);
                let span = if alpha < 1.0 {
                    2.0 * u_out * (1.0 - ak) / (hold * (1.0 - alpha))
                } else {
                    2.0 * u_out * k / hold
                };
                if let Some(law) = &law {
                    // The K − 1 impacts after this one, at landing speeds u_out·α^(m−1).
                    let mut u_m = u_out;
                    for _ in 1..k as u64 {
                        self.plate_friction(i, (1.0 + alpha) * u_m, law);
                        u_m *= alpha;
                    }
                } else {
                    let kt_rest = kt.powf(k - 1.0);
                    self.kin[i].vel[0] *= kt_rest;
                    self.kin[i].vel[1] *= kt_rest;
                }
                self.chatter_exit[i] = u_out * ak;
                u_out = 0.5 * hold * span;
            }
            self.kin[i].vel[2] = vpl + u_out;
            if G + apl <= 1e-6 {
                // The plate falls away faster than g: the gap (h = 0, h' = u_out > 0, h'' =
                // −g − a_p ≥ 0) can only open until the plate's acceleration is back above −g.
                // Searching before that finds round-off roots ~1e-10 s apart, for ever (a stall
                // seen in a 40 Hz scan: a bead wedged at the wall during a 2 g quench).
                self.search_from[i] = self.plate_release_end(self.kin[i].pos[0], t);
            }
        }
        self.bump_and_predict(i, t);
    }

    /// Chatter resolution: the impacts of a bead leaving at relative speed u form a geometric
    /// series of total duration 2u/((g + a_p)(1 − α)); if that is a negligible part of a period
    /// (the plate's acceleration constant over it), or if the single bead's bound
    /// ([`crate::impact`], "Chatter": the local effective gravity G = g + s·a_p changes at most
    /// at the jerk bound, so the whole series provably ends within a window on which G > 0)
    /// sums it, the bead is locked now. `vx` is the bead's horizontal speed along x (the rocking
    /// mode's s(x) changes along its path).
    pub(super) fn locks(&self, u_out: f64, a_plate: f64, alpha: f64, vx: f64) -> bool {
        let hold = G + a_plate;
        if hold <= 1e-6 {
            return false;
        }
        if u_out < LOCK_SPEED_FLOOR || u_out * u_out <= 2.0 * hold * self.scene.materials.lock_hop_m
        {
            return true;
        }
        if alpha >= 1.0 {
            return false;
        }
        let chatter = 2.0 * u_out / (hold * (1.0 - alpha));
        if chatter < CHATTER_LOCK_PERIODS * self.drive.period_s() {
            return true;
        }
        let rocking = self.scene.plate.rocking.abs();
        let jerk = (1.0 + rocking) * self.drive.jerk_max
            + rocking * vx.abs() / self.plate_radius_m * self.drive.a_max;
        chatter_window(u_out, hold, alpha, jerk).is_some()
    }

    /// The impact law against a locally tilted surface (`roughness.tilt_rad`): the relative
    /// velocity's component along the local normal n is reversed and scaled by α, the rest scaled
    /// by the tangential restitution; the horizontal part of the result is the bead's new
    /// horizontal velocity, while the vertical rebound stays the flat law's −α·u_in (so the tilt
    /// adds a little horizontal energy, ≈ ((1+α)·u_in·tilt)² per impact, which the tangential
    /// restitution and rolling resistance take out again). If the bead does not approach the
    /// tilted surface (a grazing impact), the flat law applies. `kt` is the tangential
    /// restitution (1 on a rough plate, whose tangential law is Walton's, applied after).
    pub(super) fn rough_impact(
        &mut self,
        i: usize,
        u_in: f64,
        alpha: f64,
        tilt: f64,
        kt: f64,
    ) -> f64 {
        let tx: f64 = tilt * Distribution::<f64>::sample(&StandardNormal, &mut self.rng);
        let ty: f64 = tilt * Distribution::<f64>::sample(&StandardNormal, &mut self.rng);
        let norm = (1.0 + tx * tx + ty * ty).sqrt();
        let n = [tx / norm, ty / norm, 1.0 / norm];
        let u = [self.kin[i].vel[0], self.kin[i].vel[1], u_in];
        let Some(out) = tilted_rebound(u, n, alpha, kt) else {
            self.kin[i].vel[0] *= kt;
            self.kin[i].vel[1] *= kt;
            return rebound_relative(u_in, alpha);
        };
        self.kin[i].vel[0] = out[0];
        self.kin[i].vel[1] = out[1];
        // The vertical rebound keeps the flat law: the tilt only scatters sideways, so the
        // vertical dynamics (locking, chatter, the guaranteed root searches) are the flat plate's.
        rebound_relative(u_in, alpha)
    }

    /// The first time after `t` at which the local plate acceleration at `x` is back above −g
    /// (`t` itself if the search finds none within two periods).
    pub(super) fn plate_release_end(&self, x: f64, t: f64) -> f64 {
        let s = self.rock(x);
        let b = s * self.drive.snap_max;
        let drive = &self.drive;
        first_root(
            |tt| {
                let (a, j) = drive.accel_jerk(tt);
                (-(s * a + G), -s * j)
            },
            t,
            t + 2.0 * drive.period_s(),
            b,
        )
        .unwrap_or(t)
    }

    /// The plate's downward acceleration passes g: the riding bead leaves it. It cannot meet the
    /// plate again before the plate's acceleration is back above −g (the gap's second derivative
    /// is positive until then), which is where its plate search starts.
    pub(super) fn takeoff(&mut self, i: usize, t: f64) {
        self.sync(i, t);
        self.apply_roll(i, t);
        let p = self.pos_at(i, t);
        let v = self.vel_at(i, t);
        self.kin[i].pos = p;
        self.kin[i].vel = v;
        self.spin_leaves_plate(i);
        self.mode[i] = Mode::Free;
        self.search_from[i] = self.plate_release_end(p[0], t);
        self.counter[i] = self.counter[i].wrapping_add(1);
        self.predict(i, t);
    }

    pub(super) fn wall(&mut self, i: usize, t: f64) {
        self.sync(i, t);
        if self.mode[i] == Mode::Riding {
            self.apply_roll(i, t);
        }
        let p = self.kin[i].pos;
        let rr = p[0].hypot(p[1]);
        if rr > 0.0 {
            let n = [p[0] / rr, p[1] / rr];
            let v = self.kin[i].vel;
            let vn = v[0] * n[0] + v[1] * n[1];
            if vn > 0.0 {
                // The spin before the impact (a rolling bead's follows its velocity).
                let w = self.laws.wall.map(|_| self.spin_at(i));
                // Leave inward at α·vn, but never slower than the floor: a bead sliding along
                // the curved wall meets it again after a chord of duration 2R·u/v_t², which
                // would shrink geometrically with α (a Zeno sequence; with a rounding-level u the
                // same wall event was found again at the same time, forever). The floor keeps
                // every chord at least a hop window long; its sagitta (~R·(u/v_t)²/2) is far
                // below round-off-level geometry (< 1e-12 m for the scenes here).
                let vt2 = (v[0] * v[0] + v[1] * v[1] - vn * vn).max(0.0);
                let window = MIN_HOP_PERIODS * self.drive.period_s();
                let floor =
                    (window * vt2 / (2.0 * self.wall_radius_m)).max(SEPARATION_FLOOR_M_PER_S);
                let k = vn + (self.scene.materials.alpha_wall * vn).max(floor);
                self.kin[i].vel[0] -= k * n[0];
                self.kin[i].vel[1] -= k * n[1];
                if let Some(w) = w {
                    self.wall_friction(i, w, [-n[0], -n[1], 0.0], k, floor);
                }
            }
            if self.mode[i] == Mode::Riding && self.rolls_to_rest(i) {
                self.kin[i].vel = [0.0; 3]; // see `rolls_to_rest`
            }
            if rr > self.wall_radius_m {
                let f = self.wall_radius_m / rr;
                self.kin[i].pos[0] *= f;
                self.kin[i].pos[1] *= f;
            }
        }
        self.bump_and_predict(i, t);
    }
}
