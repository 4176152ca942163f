//! Bead–bead collisions: smooth inelastic hard spheres (restitution α_bead, elastic under the TC
//! rule), with the plate backing a bead that rides it, and the rules for what hard spheres
//! cannot represent — sustained contacts, jams and a bead resting in a wedge between two others.

use super::engine::Layer;
use super::types::{CHATTER_LOCK_PERIODS, MIN_HOP_PERIODS, Mode, SEPARATION_FLOOR_M_PER_S};
use crate::G;
use crate::impact::rebound_relative;

/// Two riding beads that collide again within this many drive periods are jammed (see
/// `collide`). Far below any free flight between neighbours at gas speeds (1e-4 periods at
/// 80 Hz is 1.25 µs: 0.1 m/s covers 1e-4 d in it).
const JAM_PERIODS: f64 = 1e-4;

impl Layer {
    /// Smooth hard spheres: the normal relative velocity is reversed and scaled by α_bead (1 under
    /// the TC rule), the tangential one kept; momentum is conserved between free beads. A bead on
    /// the plate that the impulse pushes down bounces off the plate (impact law) — this is how a
    /// resting bead hit from above is lifted; one pushed up leaves the plate.
    pub(super) fn collide(&mut self, i: usize, j: usize, t: f64) {
        for k in [i, j] {
            if self.mode[k] == Mode::Asleep {
                self.kin[k].t_loc = t;
                self.wake(k);
            }
            self.sync(k, t);
            if self.mode[k] == Mode::Riding {
                self.apply_roll(k, t);
            }
        }
        let (pi, pj) = (self.pos_at(i, t), self.pos_at(j, t));
        let (vi, vj) = (self.vel_at(i, t), self.vel_at(j, t));
        let on_plate = [self.mode[i] == Mode::Riding, self.mode[j] == Mode::Riding];
        let mut n = [pi[0] - pj[0], pi[1] - pj[1], pi[2] - pj[2]];
        if on_plate[0] && on_plate[1] {
            n[2] = 0.0; // both ride the plate: the contact is horizontal (see pair prediction)
        }
        let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
        if len > 0.0 {
            for c in &mut n {
                *c /= len;
            }
        }
        let tc = self.scene.materials.tc_s;
        let alpha = if t - self.last_coll[i] < tc || t - self.last_coll[j] < tc {
            1.0
        } else {
            self.scene.materials.alpha_bead
        };
        // Normal relative speed after the collision: α times the approach speed, and never less
        // than a separation floor so that a grazing contact cannot be found again at once.
        let sep =
            |vn: f64, a: f64| if vn < 0.0 { -a * vn } else { vn }.max(SEPARATION_FLOOR_M_PER_S);
        let (zp, vp, _) = self.drive.zva(t);
        let vpl = [
            self.surface_vz(pi[0], vi[0], zp, vp),
            self.surface_vz(pj[0], vj[0], zp, vp),
        ];
        let alpha_p = self.scene.materials.alpha_plate;
        let mut new_v = [vi, vj];
        // A bead on the plate pushed below the plate's velocity meets the plate at once (impact
        // law), which can send it back into its partner: the sequence is resolved within the event,
        // repeats being elastic (TC rule: they are closer than t_c).
        for round in 0..8 {
            let vn = (0..3)
                .map(|k| (new_v[0][k] - new_v[1][k]) * n[k])
                .sum::<f64>();
            if round > 0 && vn >= 0.0 {
                break;
            }
            let lambda = 0.5 * (sep(vn, if round == 0 { alpha } else { 1.0 }) - vn);
            for c in 0..3 {
                new_v[0][c] += lambda * n[c];
                new_v[1][c] -= lambda * n[c];
            }
            for k in 0..2 {
                let u = new_v[k][2] - vpl[k];
                if on_plate[k] && u < 0.0 {
                    new_v[k][2] = vpl[k] + rebound_relative(u, alpha_p);
                }
            }
        }
        // Still approaching after the rounds (a bead squeezed between its partner and the plate):
        // the plate backs it, its vertical velocity stays, its horizontal inertia (|n_h|² along n)
        // takes part.
        let vn = (0..3)
            .map(|k| (new_v[0][k] - new_v[1][k]) * n[k])
            .sum::<f64>();
        if vn < 0.0 {
            let nh2 = n[0] * n[0] + n[1] * n[1];
            let backed = [on_plate[0] && n[2] < 0.0, on_plate[1] && n[2] > 0.0];
            let w = [
                if backed[0] { nh2 } else { 1.0 },
                if backed[1] { nh2 } else { 1.0 },
            ];
            let lambda = (sep(vn, 1.0) - vn) / (w[0] + w[1]);
            for (idx, sign) in [(0usize, 1.0), (1, -1.0)] {
                let dir = if backed[idx] { [n[0], n[1], 0.0] } else { n };
                for c in 0..3 {
                    new_v[idx][c] += sign * lambda * dir[c];
                }
            }
        }
        // A repeat within the stacking window (see `MIN_HOP_PERIODS`), checked before the
        // times are overwritten.
        let stack_window = MIN_HOP_PERIODS * self.drive.period_s();
        let repeat = t - self.last_coll[i] < stack_window || t - self.last_coll[j] < stack_window;
        let jam_window = JAM_PERIODS * self.drive.period_s();
        let (recent_i, recent_j) = (
            t - self.last_coll[i] < jam_window,
            t - self.last_coll[j] < jam_window,
        );
        // Both were in a collision just now, or the same pair meets again.
        let again_i = recent_i && (recent_j || self.last_partner[i] == j as u32);
        let again_j = recent_j && self.last_partner[j] == i as u32;
        // Repeats first: `on_plate_level` evaluates the plate for a free bead, and most
        // collisions in a gas are not repeats.
        let jammed = (again_i || again_j)
            && self.on_plate_level(i, pi, vi, t)
            && self.on_plate_level(j, pj, vj, t);
        // A free bead meeting a bead on the plate within the jam window of its last collision,
        // with another bead: (free, this partner, that one), checked by `held_between` below.
        let supported = if on_plate[0] != on_plate[1] && !jammed {
            let (f, q) = if on_plate[0] { (j, i) } else { (i, j) };
            let p = self.last_partner[f] as usize;
            (t - self.last_coll[f] < jam_window
                && p != q
                && p < self.len()
                && self.mode[p] != Mode::Free)
                .then_some((f, q, p))
        } else {
            None
        };
        self.last_coll[i] = t;
        self.last_coll[j] = t;
        self.last_partner[i] = j as u32;
        self.last_partner[j] = i as u32;
        for (idx, &b) in [i, j].iter().enumerate() {
            let p = if idx == 0 { pi } else { pj };
            let v = new_v[idx];
            self.search_from[b] = f64::NEG_INFINITY;
            self.chatter_exit[b] = f64::NAN;
            if on_plate[idx] {
                let s = self.rock(p[0]);
                let (zp, vp, ap) = self.drive.zva(t);
                let (vpl, apl) = (self.surface_vz(p[0], v[0], zp, vp), s * ap);
                // Not pushed down (see above): it stays on the plate or leaves it upward.
                let u_out = (v[2] - vpl).max(0.0);
                if self.locks(u_out, apl, self.scene.materials.alpha_plate, v[0]) {
                    self.kin[b].vel = [v[0], v[1], 0.0];
                } else {
                    self.mode[b] = Mode::Free;
                    self.kin[b].pos = p;
                    self.kin[b].vel = [v[0], v[1], vpl + u_out];
                }
            } else {
                self.kin[b].vel = v;
            }
        }
        if jammed {
            // Jammed: two beads on the plate (`on_plate_level`) meet within `JAM_PERIODS` of
            // each one's previous collision (or the same pair again), i.e. they are pressed
            // together inside a cluster or against the wall: hard spheres then resolve a bead
            // sliding into that corner as an endless sequence of collisions at one instant
            // (each removes only the small normal part of the sliding velocity). Plate friction
            // stops such a jam: the pair comes to rest on the plate (its momentum goes to the
            // plate). A free bead in it — one hovering within a lock window's hop of the
            // surface, e.g. nudged up by a neighbour standing a rocking height lower while the
            // plate's acceleration is near −g — is locked onto the plate with it: left free,
            // every contact with a riding neighbour gave it the stacking floor of
            // `separate_from_plate_bead` sideways, and wedged between riding neighbours and
            // the wall it bounced between them ~1e-10 s apart for ever (stalls seen in
            // hysteresis scans; `stall_tests`).
            for (idx, &b) in [i, j].iter().enumerate() {
                if self.mode[b] == Mode::Free {
                    self.kin[b].pos = if idx == 0 { pi } else { pj };
                    self.mode[b] = Mode::Riding;
                    self.roll_t[b] = t;
                }
                self.kin[b].vel = [0.0; 3];
            }
        } else {
            if on_plate[0] != on_plate[1] && len > 0.0 {
                self.separate_from_plate_bead(i, j, t, n, repeat, stack_window);
                if let Some((f, q, p)) = supported
                    && self.mode[q] == Mode::Riding
                    && self.held_between(f, [q, p], t, jam_window)
                {
                    self.rest_on_supports(f, [q, p], t, stack_window);
                }
            }
            if self.mode[i] == Mode::Riding
                && self.mode[j] == Mode::Riding
                && self.rolls_to_rest(i)
                && self.rolls_to_rest(j)
            {
                // Both left rolling slower than the hop window's worth of rolling resistance
                // (see `rolls_to_rest`): stopped now. Otherwise a touching cluster of riding
                // beads passes floor-level speeds (SEPARATION_FLOOR_M_PER_S) around at ever
                // shorter intervals — millions of events before rolling resistance has stopped
                // them all.
                self.kin[i].vel = [0.0; 3];
                self.kin[j].vel = [0.0; 3];
            }
        }
        self.bump_and_predict(i, t);
        self.bump_and_predict(j, t);
    }

    /// True if bead `i` (at `p`, moving at `v` at time `t`) is on the plate: riding it, or free
    /// within one chatter-lock window's hop of its surface — a gap of at most ½·H·S² and a
    /// vertical speed relative to the surface of at most H·S, with S the lock window
    /// (`CHATTER_LOCK_PERIODS`) and H = g + s·a_max the largest relative acceleration: such a
    /// bead is back on the surface (or just left it) within about S, the resolution at which
    /// `locks` treats a bead as resting on the plate — if the plate holds it at all (its
    /// acceleration above −g). Used by the jam rule (`collide`).
    pub(super) fn on_plate_level(&self, i: usize, p: [f64; 3], v: [f64; 3], t: f64) -> bool {
        match self.mode[i] {
            Mode::Free => {
                if self.drive.still {
                    return false;
                }
                let s = self.rock(p[0]);
                let (zp, vp, ap) = self.drive.zva(t);
                let h = G + s * self.drive.a_max;
                let w = CHATTER_LOCK_PERIODS * self.drive.period_s();
                let gap = p[2] - self.radius_m - s * zp;
                let u = v[2] - self.surface_vz(p[0], v[0], zp, vp);
                // Not while the plate falls away faster than g: nothing then holds a bead on it.
                G + s * ap > 1e-6 && gap <= 0.5 * h * w * w && u.abs() <= h * w
            }
            Mode::Riding | Mode::Asleep => true,
        }
    }

    /// After a collision between a free bead and a bead on the plate: the riding bead's vertical
    /// velocity was reset to the plate's (or clamped to leave upward), which can leave the pair
    /// approaching or barely separating. The free bead then gets the missing normal speed (the
    /// plate backs its partner). For a repeat within the stacking window — a free bead resting
    /// on a plate-riding one, which hard spheres can only represent as ever shorter hops, the
    /// plate's dissipation making the sequence collapse (a Zeno sequence that never reaches the
    /// end of the step) — the floor is the speed whose hop against the largest relative
    /// acceleration along the normal, (g + s·a_max)·|n_z|, lasts at least the window: the next
    /// contact of the pair is then at least `stack_window` later, whatever the plate does.
    pub(super) fn separate_from_plate_bead(
        &mut self,
        i: usize,
        j: usize,
        t: f64,
        n: [f64; 3],
        repeat: bool,
        stack_window: f64,
    ) {
        let (vi, vj) = (self.vel_at(i, t), self.vel_at(j, t));
        let vn = (0..3).map(|k| (vi[k] - vj[k]) * n[k]).sum::<f64>();
        let floor = if repeat {
            // Only vertical accelerations differ (g on the free bead, s·a_p on the riding one),
            // so along n the pair's relative acceleration is at most (g + s·a_max)·|n_z|. With
            // |n_z| = 1 assumed, a free bead wedged at plate level between riding neighbours
            // (n nearly horizontal) got ~0.7 mm/s sideways at every contact (140 Hz) and
            // bounced between them and the wall ~1e-10 s per event (a scan stall).
            let s = self
                .rock(self.kin[i].pos[0])
                .max(self.rock(self.kin[j].pos[0]));
            (0.5 * (G + s * self.drive.a_max) * n[2].abs() * stack_window)
                .max(SEPARATION_FLOOR_M_PER_S)
        } else {
            SEPARATION_FLOOR_M_PER_S
        };
        if vn >= floor {
            return;
        }
        let extra = floor - vn;
        // n points from j to i: i moves along +n, j along −n.
        let (b, sign) = if self.mode[i] == Mode::Free {
            (i, 1.0)
        } else if self.mode[j] == Mode::Free {
            (j, -1.0)
        } else {
            return; // both still on the plate: the contact is left horizontally by the rounds
        };
        for (v, nk) in self.kin[b].vel.iter_mut().zip(n) {
            *v += sign * extra * nk;
        }
    }

    /// True if free bead `f`, just sent off support `s[0]` (a bead on the plate) by the collision
    /// law, is held up by it and by `s[1]` (on the plate too, its partner of a moment ago): its
    /// centre is above both (so they carry it) and it would meet `s[1]` again within the jam
    /// window `jam_window`, as it met `s[0]` after `s[1]`. Such a bead rests in a wedge between
    /// two beads on the plate, and hard spheres can only represent that as collisions back and
    /// forth at ever shorter intervals (see `rest_on_supports`).
    pub(super) fn held_between(&self, f: usize, s: [usize; 2], t: f64, jam_window: f64) -> bool {
        let pf = self.pos_at(f, t);
        let vf = self.vel_at(f, t);
        let (pq, pp) = (self.pos_at(s[0], t), self.pos_at(s[1], t));
        if pf[2] <= pq[2] || pf[2] <= pp[2] {
            return false;
        }
        let vp = self.vel_at(s[1], t);
        let dr: [f64; 3] = std::array::from_fn(|k| pf[k] - pp[k]);
        let dist = (dr[0] * dr[0] + dr[1] * dr[1] + dr[2] * dr[2]).sqrt();
        if dist == 0.0 {
            return false;
        }
        let approach = -(0..3).map(|k| dr[k] * (vf[k] - vp[k])).sum::<f64>() / dist;
        approach > 0.0 && (dist - self.diameter_m).max(0.0) < approach * jam_window
    }

    /// A free bead `f` held up between two beads on the plate `s` (`held_between`) comes to rest
    /// on them, as a jammed pair comes to rest on the plate (`collide`): its horizontal velocity
    /// loses the parts that run into either support (the nearest velocity, in the plate's frame,
    /// that separates from both; what is left slides along the wedge, which smooth spheres do not
    /// resist), and relative to the plate it leaves upward with the stacking hop floor of
    /// `separate_from_plate_bead` for a vertical normal, ½(g + s·a_max)·window. A vertical relative
    /// velocity u separates it from every support below its centre at the same rate per unit
    /// n_z, so its next contact with any of them is a hop of ≥ the window later, as for a bead
    /// stacked on one riding bead. Before, the stacking floor along the contact normal (nearly
    /// horizontal: a bead 3 µm above plate level between two beads 2d − 7 nm apart has
    /// |n_z| ≈ 2e-3) sent it straight into the other support, which it touched: ~1e6 collisions
    /// in 2e-4 s, the last stall of the 80 Hz scans (`stall_tests`).
    pub(super) fn rest_on_supports(&mut self, f: usize, s: [usize; 2], t: f64, stack_window: f64) {
        let pf = self.pos_at(f, t);
        let v = self.vel_at(f, t);
        let mut normals = [[0.0; 2]; 2];
        let mut support_vz = f64::NEG_INFINITY;
        let mut rock = self.rock(pf[0]);
        for (a, &b) in normals.iter_mut().zip(&s) {
            let pb = self.pos_at(b, t);
            let h = [pf[0] - pb[0], pf[1] - pb[1]];
            let len = h[0].hypot(h[1]);
            if len > 0.0 {
                *a = [h[0] / len, h[1] / len];
            }
            support_vz = support_vz.max(self.vel_at(b, t)[2]);
            rock = rock.max(self.rock(pb[0]));
        }
        let vh = separating_velocity([v[0], v[1]], normals);
        let hop = 0.5 * (G + rock * self.drive.a_max) * stack_window;
        let u = (v[2] - support_vz).max(hop);
        self.kin[f].vel = [vh[0], vh[1], support_vz + u];
    }
}

/// The horizontal velocity nearest to `v` that does not approach either of two contacts with
/// horizontal unit normals `a` (pointing towards the bead): the projection of `v` onto the cone
/// a₀·w ≥ 0, a₁·w ≥ 0 — `v` itself, its projection onto one contact's tangent line, or 0.
pub(super) fn separating_velocity(v: [f64; 2], a: [[f64; 2]; 2]) -> [f64; 2] {
    let dot = |x: [f64; 2], y: [f64; 2]| x[0] * y[0] + x[1] * y[1];
    // Rounding of the projections (two nearly opposite normals leave w·a ≈ ±1e-16·|v|); the
    // bead's vertical hop separates it at ≥ hop·n_z, far more than that.
    let tol = -1e-9 * v[0].hypot(v[1]);
    if dot(v, a[0]) >= 0.0 && dot(v, a[1]) >= 0.0 {
        return v;
    }
    let mut best = [0.0; 2];
    let mut best_d2 = dot(v, v);
    for k in 0..2 {
        let c = dot(v, a[k]);
        let w = [v[0] - c * a[k][0], v[1] - c * a[k][1]];
        if c < 0.0 && dot(w, a[1 - k]) >= tol && c * c < best_d2 {
            best = w;
            best_d2 = c * c;
        }
    }
    best
}
