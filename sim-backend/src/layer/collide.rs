//! Bead–bead collisions: smooth inelastic hard spheres (restitution α_bead, elastic under the TC
//! rule), with the plate backing a bead that rides it, and the rules for what hard spheres
//! cannot represent — sustained contacts, jams and a bead resting in a wedge between two others.

use super::engine::Layer;
use super::types::{CHATTER_LOCK_PERIODS, MIN_HOP_PERIODS, Mode, SEPARATION_FLOOR_M_PER_S};
use crate::G;
use crate::impact::{dot, rebound_relative};

/// Two riding beads that collide again within this many drive periods are jammed (see
/// `collide`). Far below any free flight between neighbours at gas speeds (1e-4 periods at
/// 80 Hz is 1.25 µs: 0.1 m/s covers 1e-4 d in it).
const JAM_PERIODS: f64 = 1e-4;

/// Bead–bead collisions of a free rough bead in a row, each within the jam window
/// (`JAM_PERIODS`) of the one before, after which it is jammed against the beads on the plate it
/// meets, whatever `held_between` says (see `collide`). A sequence of binary collisions among
/// touching beads settles within a few collisions per bead; one that goes on at one instant (or
/// ever closer to one) is a bead pinned by supports that are each backed by an asleep bead.
const JAM_RUN_COLLISIONS: u32 = 64;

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
        let within_tc = t - self.last_coll[i] < tc || t - self.last_coll[j] < tc;
        let alpha = if within_tc {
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
        // Rough beads (`layer::spin`): Walton's tangential impulse, normal to n, so the rounds'
        // normal impulses below are the smooth law's; none under the TC rule.
        let new_w = if self.laws.any() {
            let vn0 = (0..3).map(|k| (vi[k] - vj[k]) * n[k]).sum::<f64>();
            let dv_normal = 0.5 * (sep(vn0, alpha) - vn0);
            self.pair_friction([i, j], [vi, vj], n, dv_normal, !within_tc, &mut new_v)
        } else {
            None
        };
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
        if self.laws.any() {
            // Read by the rotating beads' jam rule below only.
            for k in [i, j] {
                self.jam_run[k] = if t - self.last_coll[k] < jam_window {
                    self.jam_run[k].saturating_add(1)
                } else {
                    0
                };
            }
        }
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
        if let Some(w) = new_w {
            self.set_spin_after_pair(i, w[0]);
            self.set_spin_after_pair(j, w[1]);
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
            self.come_to_rest_on_plate(i, pi, t);
            self.come_to_rest_on_plate(j, pj, t);
        } else {
            if on_plate[0] != on_plate[1] && len > 0.0 {
                self.separate_from_plate_bead(i, j, t, n, repeat, stack_window);
                let mut wedged = false;
                if let Some((f, q, p)) = supported
                    && self.mode[q] == Mode::Riding
                    && self.held_between(f, [q, p], t, jam_window)
                {
                    wedged = true;
                    if self.centre_above(f, [q, p], t) {
                        self.rest_on_supports(f, [q, p], t, stack_window);
                    } else {
                        self.leave_wedge(f, &[q, p], t, stack_window);
                    }
                }
                // A free bead at the wall sent into it by a bead on the plate: wedged between
                // the two (the wall is one more support of `leave_wedge`).
                let (f, q) = if on_plate[0] { (j, i) } else { (i, j) };
                if !wedged
                    && self.mode[f] == Mode::Free
                    && self.mode[q] == Mode::Riding
                    && self.presses_on_wall(f, t)
                {
                    self.leave_wedge(f, &[q], t, stack_window);
                }
                // Rotating beads: a free bead still meeting beads on the plate after
                // `JAM_RUN_COLLISIONS` collisions within the jam window is pinned, whether or not
                // `held_between` sees a wedge: a free bead rising at plate level under the
                // overhang of a backed bead, each collision (or wedge exit) handing the push to
                // the support, which stops against its backer (rough 40 and 120 Hz scans and the
                // rough campaign, 1e6 events in 0 s). Within a hop of the plate it rests on it;
                // above, it leaves the wedge.
                if self.laws.any()
                    && self.mode[f] == Mode::Free
                    && self.mode[q] == Mode::Riding
                    && self.jam_run[f] >= JAM_RUN_COLLISIONS
                {
                    self.jam_run[f] = 0;
                    let pf = self.pos_at(f, t);
                    if !self.rest_on_plate_if_within_hop(f, pf, t, stack_window) {
                        self.leave_wedge(f, &[q], t, stack_window);
                    }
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
        self.bump_and_predict_pair(i, j, t);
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
        let (b, o, sign) = if self.mode[i] == Mode::Free {
            (i, j, 1.0)
        } else if self.mode[j] == Mode::Free {
            (j, i, -1.0)
        } else {
            return; // both still on the plate: the contact is left horizontally by the rounds
        };
        if self.laws.any() && self.mode[o] == Mode::Riding && !self.rolls_to_rest(o) {
            // A rolling partner: the floor is an impulse between the two, as the collision's
            // own. The partner takes its horizontal part (the plate its vertical one) and rolls
            // with it (`roll_on_plate`: 5/7 of a horizontal change stays in its velocity), so the
            // pair's energy in the plate's frame grows by at most ½·floor², in any horizontal
            // frame. Given to the free bead alone it grows by floor·(n·v) in the frame where the
            // partner moves at v: a free bead hopping on a rolling bead gained ~1e-5 J/kg a hop
            // with the drive off (the rough stress campaign). A partner at rest by its rolling
            // resistance (`rolls_to_rest`) stays still, as before: pushing it sideways into its
            // backers fed a chain of beads in contact at one instant for ever (the rough
            // campaign's α = 0.999 row at 20 Hz).
            // A riding bead's vertical velocity is the plate's (kin holds 0): only n_h moves it.
            let nh2 = n[0] * n[0] + n[1] * n[1];
            let w_o = if self.laws.plate.is_some() {
                5.0 / 7.0 * nh2
            } else {
                nh2
            };
            let lambda = extra / (1.0 + w_o);
            for (v, nk) in self.kin[b].vel.iter_mut().zip(n) {
                *v += sign * lambda * nk;
            }
            self.kin[o].vel[0] -= sign * lambda * n[0];
            self.kin[o].vel[1] -= sign * lambda * n[1];
            self.roll_on_plate(o);
            return;
        }
        for (v, nk) in self.kin[b].vel.iter_mut().zip(n) {
            *v += sign * extra * nk;
        }
    }

    /// True if free bead `f`, just sent off support `s[0]` (a bead on the plate) by the collision
    /// law, is wedged between it and `s[1]` (on the plate too, its partner of a moment ago): it
    /// would meet `s[1]` again within the jam window `jam_window`, as it met `s[0]` after `s[1]`.
    /// Hard spheres can only represent a bead in such a wedge as collisions back and forth at
    /// ever shorter intervals, each removing a little of the velocity that runs into the supports:
    /// its centre above both, it rests on them (`rest_on_supports`); otherwise it leaves the
    /// wedge along the velocity that sequence converges to (`leave_wedge`).
    pub(super) fn held_between(&self, f: usize, s: [usize; 2], t: f64, jam_window: f64) -> bool {
        let pf = self.pos_at(f, t);
        let vf = self.vel_at(f, t);
        let pp = self.pos_at(s[1], t);
        let vp = self.vel_at(s[1], t);
        let dr: [f64; 3] = std::array::from_fn(|k| pf[k] - pp[k]);
        let dist = (dr[0] * dr[0] + dr[1] * dr[1] + dr[2] * dr[2]).sqrt();
        if dist == 0.0 {
            return false;
        }
        let approach = -(0..3).map(|k| dr[k] * (vf[k] - vp[k])).sum::<f64>() / dist;
        approach > 0.0 && (dist - self.diameter_m).max(0.0) < approach * jam_window
    }

    /// Puts free bead `f` (at `pf`) at rest on the plate, as a jammed bead, if its gap to the
    /// surface is within a stacking window's hop, ½·H·window² (H = g + s·a_max), and the plate
    /// holds it (its acceleration above −g); returns whether it did.
    pub(super) fn rest_on_plate_if_within_hop(
        &mut self,
        f: usize,
        pf: [f64; 3],
        t: f64,
        stack_window: f64,
    ) -> bool {
        let s = self.rock(pf[0]);
        let (zp, _, ap) = self.drive.zva(t);
        let h = G + s * self.drive.a_max;
        let gap = pf[2] - self.radius_m - s * zp;
        if G + s * ap <= 1e-6 || gap > 0.5 * h * stack_window * stack_window {
            return false;
        }
        self.come_to_rest_on_plate(f, pf, t);
        true
    }

    /// Bead `b` (at `p`) at rest on the plate at `t`: a free one riding it from `p`, its
    /// velocity and horizontal spin zero (the plate takes the momentum).
    fn come_to_rest_on_plate(&mut self, b: usize, p: [f64; 3], t: f64) {
        if self.mode[b] == Mode::Free {
            self.kin[b].pos = p;
            self.mode[b] = Mode::Riding;
            self.roll_t[b] = t;
        }
        self.kin[b].vel = [0.0; 3];
        self.spin[b] = [0.0, 0.0, self.spin[b][2]];
    }

    /// True if a centre at `p` is at the wall's reach (to rounding: 1e-12 of the radius).
    pub(super) fn at_wall(&self, p: [f64; 3]) -> bool {
        p[0].hypot(p[1]) >= self.wall_radius_m * (1.0 - 1e-12)
    }

    /// True if free bead `f` is at the wall's reach at `t` and moving into it.
    pub(super) fn presses_on_wall(&self, f: usize, t: f64) -> bool {
        let p = self.pos_at(f, t);
        let v = self.vel_at(f, t);
        self.at_wall(p) && p[0] * v[0] + p[1] * v[1] > 0.0
    }

    /// True if bead `f`'s centre is above the centres of both `s` at time `t` (they carry it).
    pub(super) fn centre_above(&self, f: usize, s: [usize; 2], t: f64) -> bool {
        let z = self.pos_at(f, t)[2];
        s.iter().all(|&b| z > self.pos_at(b, t)[2])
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

    /// A free bead `f` wedged between beads on the plate (`held_between`: `s`) with its centre not
    /// above both — e.g. at plate level, a rocking height below one support and above the other
    /// — leaves the wedge with the velocity nearest to its own that separates from every bead on
    /// the plate it touches (`s` and any other within 1e-9·d of contact) at once, each contact k
    /// at least at the rate c_k below: the projection of its velocity onto the polyhedral cone
    /// {v : n_k·(v − v_k) ≥ c_k} of the contacts' normals n_k (`nearest_separating`). Without the
    /// floors that is the limit of the collision sequence itself: each collision reflects the
    /// normal part into one support, which passes it on to its backers (and is stopped there), and
    /// the bead's velocity converges to its part that runs into no contact — a sequence at one
    /// instant, ~1e-10 m/s a step (the 140 Hz stall of `stall_tests`: a bead 9e-10 m above the
    /// plate, falling at 0.8 mm/s onto it between two asleep beads 2° off a line and touching a
    /// third, its contact normals at n_z = −7e-7, +2e-6 and −4e-6). The floor c_k is the larger
    /// of the separation floor and the speed whose contact the largest relative acceleration
    /// along that normal, H·|n_z| with H = g + s·a_max (only vertical accelerations differ),
    /// cannot close again within the stacking window: like the stacking hop, it bounds the
    /// bead's event rate in the wedge. Nearly opposite normals need a large velocity to open both
    /// at first order: the floors' part of the change is at most the stacking hop of a vertical
    /// normal, ½·H·window (scaled down towards the floorless projection, which stays feasible).
    pub(super) fn leave_wedge(&mut self, f: usize, s: &[usize], t: f64, stack_window: f64) {
        const MAX_CONTACTS: usize = 8;
        let pf = self.pos_at(f, t);
        let v = self.vel_at(f, t);
        let mut touching = [0usize; MAX_CONTACTS];
        let mut m = 0;
        for &b in s.iter().take(MAX_CONTACTS - 1) {
            touching[m] = b;
            m += 1;
        }
        let near = self.diameter_m * (1.0 + 1e-9);
        self.for_neighbours(pf[0], pf[1], |b| {
            if m < MAX_CONTACTS - 1 && b != f && !s.contains(&b) && self.mode[b] != Mode::Free {
                let pb = self.pos_at(b, t);
                let d2 = (0..3).map(|c| (pf[c] - pb[c]).powi(2)).sum::<f64>();
                if d2 < near * near {
                    touching[m] = b;
                    m += 1;
                }
            }
        });
        let mut n = [[0.0; 3]; MAX_CONTACTS];
        let mut vs = [[0.0; 3]; MAX_CONTACTS];
        let mut rock = self.rock(pf[0]);
        for k in 0..m {
            let b = touching[k];
            let pb = self.pos_at(b, t);
            let d: [f64; 3] = std::array::from_fn(|c| pf[c] - pb[c]);
            let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            if len == 0.0 {
                return;
            }
            n[k] = d.map(|x| x / len);
            vs[k] = self.vel_at(b, t);
            if self.laws.any() && self.mode[b] == Mode::Riding && self.rolls_to_rest(b) {
                // A rolling support slower than the hop window's rolling resistance is at rest:
                // it stops where it next collides (`rolls_to_rest`), within ~1e-11 m. Following
                // it at its speed left the bead closing on it again once it had stopped against
                // its backer: a free bead rising at plate level between rough beads whose centres
                // straddle its own by nanometres pushed them apart by n_z·u at every contact, for
                // ever (the rough stress campaign's α = 0.5 stalls, `campaign::tests`). Smooth
                // beads keep following their supports (the smooth campaign has no such stall, and
                // the smooth engine's trajectories stay those of the committed journals).
                vs[k][0] = 0.0;
                vs[k][1] = 0.0;
            }
            rock = rock.max(self.rock(pb[0]));
        }
        let h = G + rock * self.drive.a_max;
        // In the frame of the supports' mean vertical motion (the plate's), relative to which
        // each support's own velocity enters its constraint.
        let frame = (0..m).map(|k| vs[k][2]).sum::<f64>() / m as f64;
        // The wall, if the bead is at its reach: a contact with the inward normal, at rest.
        if self.at_wall(pf) {
            let r = pf[0].hypot(pf[1]);
            n[m] = [-pf[0] / r, -pf[1] / r, 0.0];
            vs[m] = [0.0, 0.0, frame];
            m += 1;
        }
        let w = [v[0], v[1], v[2] - frame];
        let rate = |k: usize| -> f64 {
            n[k][0] * vs[k][0] + n[k][1] * vs[k][1] + n[k][2] * (vs[k][2] - frame)
        };
        let mut c_bare: [f64; MAX_CONTACTS] =
            std::array::from_fn(|k| if k < m { rate(k) } else { 0.0 });
        let Some(mut bare) = nearest_separating(w, &n[..m], &c_bare[..m]) else {
            return;
        };
        if dot(bare, bare) > dot(w, w) {
            // Supports closing in on the bead: separating from all of them at once needs more
            // speed than it has — without bound for nearly opposite normals (a support rate c
            // and a wall opposite it need |v_z| ≥ c/|n_z|: 1e5 times the bead's energy at
            // n_z ≈ 1e-3, `pair_energy`; the 3.3e5 m/s bead of a 40 Hz rough scan's stall).
            // The supports have the bead's mass, not the plate's: the bead leaves no faster
            // than it came (the projection onto a set holding the plate frame's rest is
            // non-expansive), and a support that still closes on it meets it in a pair event,
            // which exchanges momentum.
            for c in &mut c_bare[..m] {
                *c = c.min(0.0);
            }
            bare = match nearest_separating(w, &n[..m], &c_bare[..m]) {
                Some(b) => b,
                None => return,
            };
        }
        let c_floor: [f64; MAX_CONTACTS] = std::array::from_fn(|k| {
            if k < m {
                c_bare[k] + (0.5 * h * n[k][2].abs() * stack_window).max(SEPARATION_FLOOR_M_PER_S)
            } else {
                0.0
            }
        });
        let out = match nearest_separating(w, &n[..m], &c_floor[..m]) {
            Some(floored) => {
                // Between the two both stay separating (the constraints are linear in c).
                let dv = [
                    floored[0] - bare[0],
                    floored[1] - bare[1],
                    floored[2] - bare[2],
                ];
                let len = (dv[0] * dv[0] + dv[1] * dv[1] + dv[2] * dv[2]).sqrt();
                let cap = 0.5 * h * stack_window;
                let k = if len <= cap {
                    1.0
                } else if t - self.wedge_capped_t[f] < stack_window {
                    // Back in the wedge within the hop window of a capped exit: the bead is caged
                    // (separating from every contact needs more than the hop). Added at every
                    // exit, the floors' part piled up: a free bead at plate level between three
                    // rough beads on the plate (two nearly opposite) gained 0.53 mm/s upward at
                    // each of ~2,600 exits at one instant, 1.4 m/s in all (the rough stress
                    // campaign, α 0.5 at 120 Hz, 0.3 g). Within a hop of the plate it rests on
                    // it, as a jammed bead does (`collide`); above, the floors' part tops its
                    // speed along it up to the cap.
                    if self.rest_on_plate_if_within_hop(f, pf, t, stack_window) {
                        return;
                    }
                    let along = dot(bare, dv) / len;
                    (cap - along.clamp(0.0, cap)) / len
                } else {
                    cap / len
                };
                if len > cap {
                    self.wedge_capped_t[f] = t;
                }
                [
                    bare[0] + k * dv[0],
                    bare[1] + k * dv[1],
                    bare[2] + k * dv[2],
                ]
            }
            None => bare,
        };
        self.kin[f].vel = [out[0], out[1], frame + out[2]];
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

/// The velocity nearest to `w` with n_k·v ≥ c_k for every contact k (unit normals `n`, at most 8),
/// None if there is none. The nearest point of a polyhedral set is the projection onto the plane,
/// line or point where some of its constraints hold with equality (at most three in 3-D): every
/// such projection is tried and the nearest one that satisfies all constraints (to rounding,
/// 1e-9 of the speeds involved) is returned.
pub(super) fn nearest_separating(w: [f64; 3], n: &[[f64; 3]], c: &[f64]) -> Option<[f64; 3]> {
    let m = n.len().min(c.len()).min(8);
    let scale = dot(w, w).sqrt() + c[..m].iter().fold(0.0f64, |a, &x| a.max(x.abs()));
    let tol = 1e-9 * scale;
    let feasible = |v: [f64; 3]| (0..m).all(|k| dot(v, n[k]) >= c[k] - tol);
    let mut best: Option<([f64; 3], f64)> = None;
    let mut consider = |v: [f64; 3]| {
        let d = [v[0] - w[0], v[1] - w[1], v[2] - w[2]];
        let d2 = dot(d, d);
        if v.iter().all(|x| x.is_finite()) && best.is_none_or(|(_, b)| d2 < b) && feasible(v) {
            best = Some((v, d2));
        }
    };
    consider(w);
    // One active constraint: the projection onto its plane.
    for a in 0..m {
        let l = c[a] - dot(w, n[a]);
        consider(std::array::from_fn(|k| w[k] + l * n[a][k]));
    }
    // Two: v = w + λ_a n_a + λ_b n_b on both planes (Gram system).
    for a in 0..m {
        for b in a + 1..m {
            let g = dot(n[a], n[b]);
            let det = 1.0 - g * g;
            if det <= 1e-24 {
                continue;
            }
            let (ra, rb) = (c[a] - dot(w, n[a]), c[b] - dot(w, n[b]));
            let la = (ra - g * rb) / det;
            let lb = (rb - g * ra) / det;
            consider(std::array::from_fn(|k| w[k] + la * n[a][k] + lb * n[b][k]));
        }
    }
    // Three: the point where three planes meet (Cramer's rule).
    for a in 0..m {
        for b in a + 1..m {
            for e in b + 1..m {
                let (na, nb, ne) = (n[a], n[b], n[e]);
                let cross = |x: [f64; 3], y: [f64; 3]| {
                    [
                        x[1] * y[2] - x[2] * y[1],
                        x[2] * y[0] - x[0] * y[2],
                        x[0] * y[1] - x[1] * y[0],
                    ]
                };
                let (bc, ca, ab) = (cross(nb, ne), cross(ne, na), cross(na, nb));
                let det = dot(na, bc);
                if det.abs() <= 1e-12 {
                    continue;
                }
                consider(std::array::from_fn(|k| {
                    (c[a] * bc[k] + c[b] * ca[k] + c[e] * ab[k]) / det
                }));
            }
        }
    }
    best.map(|(v, _)| v)
}
