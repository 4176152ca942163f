//! Prediction: a bead's next plate contact (deferred to a check while it is high above the
//! plate), take-off, rolling update, wall contact, cell crossing and pair contacts, each pushed
//! onto the calendar under the bead's current counter.

use super::engine::Layer;
use super::roots::{first_root_leaving, first_root_leaving_local};
use super::types::{CHATTER_LOCK_PERIODS, Event, EventKind, Mode, prefetch};
use crate::G;
use crate::bead::contact::first_root;

impl Layer {
    pub(super) fn push(&mut self, t: f64, i: usize, j: usize, kind: EventKind) {
        let cj = if kind == EventKind::Pair {
            self.counter[j]
        } else {
            0
        };
        self.calendar.push(
            i,
            Event {
                t,
                i: i as u32,
                j: j as u32,
                ci: self.counter[i],
                cj,
                kind,
            },
        );
    }

    /// Predicts every event of awake bead `i` from time `t` (its state is at `t`).
    pub(super) fn predict(&mut self, i: usize, t: f64) {
        self.predict_but(i, t, usize::MAX);
    }

    /// [`Layer::predict`] without the pair with bead `skip` (`usize::MAX`: none), which its
    /// caller knows would be stale at once (see `bump_and_predict_pair`).
    pub(super) fn predict_but(&mut self, i: usize, t: f64, skip: usize) {
        debug_assert!(self.mode[i] != Mode::Asleep);
        let mut horizon = f64::INFINITY;
        let mut own = None;
        if self.mode[i] == Mode::Free {
            // A deferred plate search (a check) leaves the horizon at the latest the bead can
            // meet the plate, so that the check adds only the contact; whatever is predicted
            // past the contact is dropped there with the bead's counter.
            let (tp, exact, latest) = self.next_plate_contact(i, t);
            horizon = latest;
            own = Some((
                tp,
                if exact {
                    EventKind::Plate
                } else {
                    EventKind::PlateCheck
                },
            ));
        } else {
            let sp = self.kin[i].vel[0].hypot(self.kin[i].vel[1]);
            let period = self.drive.period_s();
            if !self.plate_holds(self.kin[i].pos[0]) {
                match self.next_takeoff(i, t) {
                    Some(tt) => {
                        horizon = tt;
                        own = Some((tt, EventKind::Takeoff));
                    }
                    None => {
                        horizon = t + 2.0 * period;
                        own = Some((horizon, EventKind::Roll));
                    }
                }
            }
            let roll_dt = if sp > 0.0 {
                let mu = self.scene.materials.rolling_resistance_g * G;
                let stop = if mu > 0.0 { sp / mu } else { f64::INFINITY };
                Some(stop.min(period))
            } else if !self.scene.engine.sleeping {
                // Brute-force baseline: a resting bead is revisited every period.
                Some(period)
            } else {
                None
            };
            if let Some(dt) = roll_dt
                && t + dt < horizon
            {
                horizon = t + dt;
                own = Some((horizon, EventKind::Roll));
            }
        }
        self.kin[i].horizon = horizon;
        if let Some((tt, kind)) = own {
            self.push(tt, i, i, kind);
        }
        // Wall, cell and pairs, from the bead's position now.
        let p = self.pos_at(i, t);
        if let Some(tw) = self.wall_time_from(i, t, p)
            && tw < horizon
        {
            self.push(tw, i, i, EventKind::Wall);
        }
        self.predict_cell(i, t, p);
        self.predict_pairs(i, t, None, skip, p);
    }

    #[cfg(test)]
    pub(super) fn wall_time(&self, i: usize, t: f64) -> Option<f64> {
        self.wall_time_from(i, t, self.pos_at(i, t))
    }

    /// [`Layer::wall_time`] with bead `i`'s position at `t` given.
    #[inline]
    fn wall_time_from(&self, i: usize, t: f64, p: [f64; 3]) -> Option<f64> {
        let v = self.kin[i].vel;
        let a = v[0] * v[0] + v[1] * v[1];
        if a == 0.0 {
            return None;
        }
        let b = p[0] * v[0] + p[1] * v[1];
        let c = p[0] * p[0] + p[1] * p[1] - self.wall_radius_m * self.wall_radius_m;
        if c >= 0.0 && b > 0.0 {
            return Some(t);
        }
        // Scaled by |v|² so that b² and a·c cannot underflow for tiny speeds (a bead slowed by
        // many chatter impacts): unscaled, b² → 0 once made (−b + √disc)/a = −b/a < 0, an event
        // in the past, re-found forever.
        let (bs, cs) = (b / a, c / a);
        let disc = (bs * bs - cs).max(0.0);
        let root = disc.sqrt();
        // The larger root, without cancellation: for b > 0 (outward) it is −c/(b + √disc).
        let tau = if bs > 0.0 {
            -cs / (bs + root)
        } else {
            root - bs
        };
        (tau.is_finite() && tau >= 0.0).then_some(t + tau.max(0.0))
    }

    /// The next cell crossing of bead `i`, at `p` at time `t`.
    pub(super) fn predict_cell(&mut self, i: usize, t: f64, p: [f64; 3]) {
        let v = self.kin[i].vel;
        let n = self.n_cells;
        let c = self.cell_of[i] as usize;
        let (cx, cy) = (c % n, c / n);
        let edge = |k: usize| k as f64 * self.cell_w - self.plate_radius_m;
        let mut best = (f64::INFINITY, c);
        if v[0] > 0.0 && cx + 1 < n {
            best = best.min_by_time(((edge(cx + 1) - p[0]) / v[0], c + 1));
        } else if v[0] < 0.0 && cx > 0 {
            best = best.min_by_time(((edge(cx) - p[0]) / v[0], c - 1));
        }
        if v[1] > 0.0 && cy + 1 < n {
            best = best.min_by_time(((edge(cy + 1) - p[1]) / v[1], c + n));
        } else if v[1] < 0.0 && cy > 0 {
            best = best.min_by_time(((edge(cy) - p[1]) / v[1], c - n));
        }
        let tc = t + best.0.max(0.0);
        if best.0.is_finite() && tc < self.kin[i].horizon {
            self.push(tc, i, best.1, EventKind::Cell);
        }
    }

    /// Pair predictions of `i` (at `pos` at time `t`) with the beads of its 3×3 block (minus the
    /// block around `old`, if given: after a cell crossing only new neighbours need
    /// predicting), but bead `skip` (`usize::MAX`: none).
    pub(super) fn predict_pairs(
        &mut self,
        i: usize,
        t: f64,
        old: Option<(usize, usize)>,
        skip: usize,
        pos: [f64; 3],
    ) {
        let n = self.n_cells;
        let c = self.cell_of[i] as usize;
        let (cx, cy) = (c % n, c / n);
        let mut found = std::mem::take(&mut self.scratch_pairs);
        found.clear();
        let i_asleep = self.mode[i] == Mode::Asleep;
        let mut gather = |c0: usize, c1: usize| {
            self.cells.for_each_in(c0, c1, |j| {
                let j = j as usize;
                if j == i || j == skip || (i_asleep && self.mode[j] == Mode::Asleep) {
                    return;
                }
                prefetch(&self.kin[j]);
                found.push((f64::NAN, j as u32));
            });
        };
        let (x0, x1) = (cx.saturating_sub(1), (cx + 1).min(n - 1));
        for yy in cy.saturating_sub(1)..=(cy + 1).min(n - 1) {
            let row = yy * n;
            match old {
                // The row's columns outside the old block: left and right of it.
                Some((ox, oy)) if yy.abs_diff(oy) <= 1 => {
                    if ox >= 2 && x0 <= x1.min(ox - 2) {
                        gather(row + x0, row + x1.min(ox - 2));
                    }
                    if x0.max(ox + 2) <= x1 {
                        gather(row + x0.max(ox + 2), row + x1);
                    }
                }
                _ => gather(row + x0, row + x1),
            }
        }
        // The partners are gathered (and their kinematics fetched) first, so that the cache
        // misses overlap instead of queueing behind each pair's prediction; the events are
        // pushed once all are predicted. Bead i's side of every pair is computed once.
        let own = Own {
            pos,
            vel: self.vel_at(i, t),
            horizon: self.kin[i].horizon,
            free: self.mode[i] == Mode::Free,
        };
        let mut kept = 0;
        for k in 0..found.len() {
            let j = found[k].1;
            if let Some(tp) = self.pair_time(i, j as usize, t, &own) {
                found[kept] = (tp, j);
                kept += 1;
            }
        }
        for &(tp, j) in &found[..kept] {
            self.push(tp, i, j as usize, EventKind::Pair);
        }
        self.scratch_pairs = found;
    }

    /// Time of the next contact of beads `i` and `j` after `t`, if before both horizons.
    #[inline]
    pub(super) fn pair_time(&self, i: usize, j: usize, t: f64, own: &Own) -> Option<f64> {
        let limit = own.horizon.min(self.kin[j].horizon);
        let fi = own.free;
        let fj = self.mode[j] == Mode::Free;
        let (pj, vj) = (self.pos_at(j, t), self.vel_at(j, t));
        let (pi, vi) = (own.pos, own.vel);
        let d = self.diameter_m;
        let dh = [pi[0] - pj[0], pi[1] - pj[1]];
        let dvh = [vi[0] - vj[0], vi[1] - vj[1]];
        if fi && fj {
            // Gravity cancels: |Δr + Δv τ| = d.
            let dr = [dh[0], dh[1], pi[2] - pj[2]];
            let dv = [dvh[0], dvh[1], vi[2] - vj[2]];
            return quadratic_contact(dr, dv, d)
                .map(|tau| t + tau)
                .filter(|&x| x < limit);
        }
        // Horizontal approach is necessary in every other case; check it on [t, limit].
        let a = dvh[0] * dvh[0] + dvh[1] * dvh[1];
        let b = dh[0] * dvh[0] + dh[1] * dvh[1];
        if !fi && !fj {
            // Both on the plate: their heights differ by at most rocking·|Δx|/R·X (< 1e-7 d for
            // the shipped scenes), so the contact is taken as horizontal; neighbours that met in
            // 3-D can then stand up to (rocking·d·X/R)²/(2d) closer than d (1e-15 m on the small
            // scene at 2 g; ~1e-9 m on the stress tests' 1.2 cm plates).
            return quadratic_contact([dh[0], dh[1], 0.0], [dvh[0], dvh[1], 0.0], d)
                .map(|tau| t + tau)
                .filter(|&x| x < limit);
        }
        let mut span = (limit - t).min(0.1);
        // Contact needs |Δh| ≤ d: the window [τa, τb] of that (analytic).
        let c0 = dh[0] * dh[0] + dh[1] * dh[1] - d * d;
        let (tau_a, tau_b) = if a > 0.0 {
            let disc = b * b - a * c0;
            if disc < 0.0 {
                return None;
            }
            let sq = disc.sqrt();
            ((-b - sq) / a, (-b + sq) / a)
        } else if c0 <= 0.0 {
            (f64::NEG_INFINITY, f64::INFINITY)
        } else {
            return None;
        };
        if tau_b < 0.0 || tau_a > span {
            return None;
        }
        span = span.min(tau_b);
        let t_start = t + tau_a.max(0.0);
        // One free (f), one on the plate (q): F(τ) = |Δh|² + Δz² − d², Δz = z_f(τ) − r − s z_p.
        let (q, sign) = if fi { (j, 1.0) } else { (i, -1.0) };
        let (pf, vf) = if fi { (pi, vi) } else { (pj, vj) };
        // The riding partner's amplitude factor follows its x: s(τ) = s0 + ds·τ.
        let pq = self.pos_at(q, t);
        let s0 = self.rock(pq[0]);
        let ds = self.scene.plate.rocking * self.kin[q].vel[0] / self.plate_radius_m;
        let s = 1.0 + self.scene.plate.rocking.abs(); // bound on s (|x| ≤ R)
        let r = self.radius_m;
        let drive = &self.drive;
        let dz0 = pf[2] - r - s0 * drive.zv(t).0;
        let d1 = vf[2].abs() + G * span + s * drive.v_max + ds.abs() * drive.x_max_m;
        let d0 = dz0.abs() + vf[2].abs() * span + 0.5 * G * span * span + 2.0 * s * drive.x_max_m;
        let d2 = G + s * drive.a_max + 2.0 * ds.abs() * drive.v_max;
        let bound = 2.0 * a + 2.0 * d1 * d1 + 2.0 * d0 * d2;
        let dh0 = [sign * dh[0], sign * dh[1]];
        let dv0 = [sign * dvh[0], sign * dvh[1]];
        let h = |tt: f64| {
            let tau = tt - t;
            let hx = dh0[0] + dv0[0] * tau;
            let hy = dh0[1] + dv0[1] * tau;
            let (zp, vp) = drive.zv(tt);
            let sq = s0 + ds * tau;
            let dz = pf[2] + vf[2] * tau - 0.5 * G * tau * tau - r - sq * zp;
            let dzv = vf[2] - G * tau - ds * zp - sq * vp;
            (
                hx * hx + hy * hy + dz * dz - d * d,
                2.0 * (hx * dv0[0] + hy * dv0[1] + dz * dzv),
            )
        };
        // Nor before the free bead is down within d of the top of the partner's reach.
        let t_start =
            t_start.max(t + self.free_above_time(pf[2], vf[2], r + s * drive.x_max_m + d));
        if t_start > t + span {
            return None;
        }
        first_root_leaving(h, t_start, t + span, bound).filter(|&x| x < limit)
    }

    /// Time (from now) until a free bead at height `z` with vertical speed `vz` is first below
    /// `level` (0 if it is already).
    pub(super) fn free_above_time(&self, z: f64, vz: f64, level: f64) -> f64 {
        let h = z - level;
        if h <= 0.0 {
            0.0
        } else {
            (vz + (vz * vz + 2.0 * G * h).sqrt()) / G
        }
    }

    /// Next contact of free bead `i` with the plate (always exists: the bead falls), true, and
    /// the contact again; or, if the bead cannot reach the plate for more than a lock window
    /// yet, the time it comes down to the top of the plate's reach, false (`EventKind::PlateCheck`: the
    /// search is done then) and the latest time the contact can be (the bead is down to the
    /// plate's lowest reach). Three in four flights predicted in a gas end in a collision before
    /// the check (a collision re-predicts the bead), so most searches are never needed.
    pub(super) fn next_plate_contact(&self, i: usize, t: f64) -> (f64, bool, f64) {
        let p = self.kin[i].pos;
        let v = self.kin[i].vel;
        let tau0 = t - self.kin[i].t_loc;
        let z0 = p[2] + v[2] * tau0 - 0.5 * G * tau0 * tau0;
        let vz0 = v[2] - G * tau0;
        // The local amplitude factor s = 1 + rocking·x/R changes along the flight: s(τ) =
        // s0 + ds·τ (taking s at the start only put beads that fly across a rocking plate up
        // to ~1e-7 m into it).
        let s0 = self.rock(p[0] + v[0] * tau0);
        let ds = self.scene.plate.rocking * v[0] / self.plate_radius_m;
        // |x| ≤ R inside the wall, so s never exceeds this.
        let s_hi = 1.0 + self.scene.plate.rocking.abs();
        let r = self.radius_m;
        let drive = &self.drive;
        // The bead is surely down by the time it reaches the plate's lowest reach.
        let h_low = (z0 - r + s_hi * drive.x_max_m).max(0.0);
        let t_low = t + (vz0 + (vz0 * vz0 + 2.0 * G * h_low).sqrt()) / G;
        if drive.still {
            let h0 = (z0 - r).max(0.0);
            let tp = t + (vz0 + (vz0 * vz0 + 2.0 * G * h0).sqrt()) / G;
            return (tp, true, tp);
        }
        // Nor can it touch before it comes down to the top of the plate's reach (analytic).
        let t_top = t + self.free_above_time(z0, vz0, r + s_hi * drive.x_max_m);
        let start = self.search_from[i].max(t_top);
        if start >= t_low {
            return (t_low, true, t_low);
        }
        // The lock window as the minimum deferral: at the check the bead is at the top of the
        // reach (start − t ≈ 0), so the search is done then, never deferred again.
        if start - t > CHATTER_LOCK_PERIODS * drive.period_s() {
            return (start, false, t_low);
        }
        // (h, h', h''): the local bound h'' ≥ h''(t) − J·S finds a short hop (chatter, where
        // h'' = −(g + s·a_p) is far from the global bound near take-off) in a few evaluations.
        let h = |tt: f64| {
            let tau = tt - t;
            let (zp, vp, ap) = drive.zva(tt);
            let s = s0 + ds * tau;
            (
                z0 + vz0 * tau - 0.5 * G * tau * tau - r - s * zp,
                vz0 - G * tau - ds * zp - s * vp,
                -G - 2.0 * ds * vp - s * ap,
            )
        };
        // h'' = −g − 2 ds·v_p − s·a_p; h''' = −3 ds·a_p − s·j_p.
        let bound = G + s_hi * drive.a_max + 2.0 * ds.abs() * drive.v_max;
        let jerk = s_hi * drive.jerk_max + 3.0 * ds.abs() * drive.a_max;
        // A bead rising out of the reach (a rebound) is searched only until it leaves it; its
        // landing is then a check when it comes back down, like any other flight: the full
        // search took ~7 evaluations, and three in four such flights end in a collision.
        let top = r + s_hi * drive.x_max_m;
        let mut t_end = t_low + 1e-12;
        let mut back_down = None;
        let disc = vz0 * vz0 - 2.0 * G * (top - z0);
        if vz0 > 0.0 && top > z0 && disc > 0.0 {
            let sq = disc.sqrt();
            // Rising through the top at 2(top − z0)/(vz0 + √disc) (free of cancellation),
            // back down through it at (vz0 + √disc)/g.
            let (exit, down) = (t + 2.0 * (top - z0) / (vz0 + sq), t + (vz0 + sq) / G);
            if down - exit > CHATTER_LOCK_PERIODS * drive.period_s() {
                (t_end, back_down) = (exit, Some(down));
            }
        }
        let root = if start < t_end {
            first_root_leaving_local(h, start, t_end, bound, jerk)
        } else {
            None
        };
        match (root, back_down) {
            (Some(tp), _) => (tp, true, tp),
            (None, Some(down)) => (down, false, t_low),
            (None, None) => (t_low, true, t_low),
        }
    }

    /// Next time the local plate's downward acceleration reaches g, within two periods.
    pub(super) fn next_takeoff(&self, i: usize, t: f64) -> Option<f64> {
        let s = self.rock(self.pos_at(i, t)[0]);
        let drive = &self.drive;
        first_root(
            |tt| {
                let (a, j) = drive.accel_jerk(tt);
                (s * a + G, s * j)
            },
            t,
            t + 2.0 * drive.period_s(),
            s * drive.snap_max,
        )
    }
}

/// Bead i's side of its pair predictions at time t.
pub(super) struct Own {
    pos: [f64; 3],
    vel: [f64; 3],
    horizon: f64,
    free: bool,
}

trait MinByTime {
    fn min_by_time(self, o: (f64, usize)) -> (f64, usize);
}

impl MinByTime for (f64, usize) {
    fn min_by_time(self, o: (f64, usize)) -> (f64, usize) {
        if o.0 < self.0 { o } else { self }
    }
}

/// First τ ≥ 0 with |dr + dv τ| = d for approaching spheres (overlap by round-off: τ = 0).
#[inline]
pub(super) fn quadratic_contact(dr: [f64; 3], dv: [f64; 3], d: f64) -> Option<f64> {
    let b = dr[0] * dv[0] + dr[1] * dv[1] + dr[2] * dv[2];
    if b >= 0.0 {
        return None;
    }
    let a = dv[0] * dv[0] + dv[1] * dv[1] + dv[2] * dv[2];
    let c = dr[0] * dr[0] + dr[1] * dr[1] + dr[2] * dr[2] - d * d;
    if c <= 0.0 {
        return Some(0.0);
    }
    let disc = b * b - a * c;
    if disc < 0.0 {
        return None;
    }
    // τ = (−b − √disc)/a = c/(−b + √disc), the second form free of cancellation.
    Some(c / (-b + disc.sqrt()))
}
