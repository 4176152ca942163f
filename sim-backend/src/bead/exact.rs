//! The exact, event-driven single bead.
//!
//! The bead is either in flight (a parabola anchored at its last event) or riding (locked to)
//! the plate. Events: impacts (first root of the gap, guaranteed by [`super::contact`]),
//! take-offs (first time the plate's acceleration reaches −g, found the same way), perturbations
//! (from [`super::perturb`]) and chatter locks.
//!
//! **Chatter** is summed by the bound of [`crate::impact`] (the whole infinite sequence provably
//! ends within a window on which the effective gravity stays positive): the bead locks at
//! t + Δ₀, the true locking time lying in [t, t + Δ₊]. Perturbations are never allowed inside the
//! window (otherwise the chatter is followed impact by impact). What is approximated is only the
//! energy integral over the window, whose error is bounded by Δ₊ (|v_p|max ρu + ½(ρu)² +
//! g u²/(2g₋)) with ρ = 1 + κu (g₋ and κ as there), and reported
//! ([`super::Stats::energy_integral_error_bound`]).

use super::params::RunConfig;
use super::perturb::Perturbations;
use super::stats::Stats;
use crate::impact::{Chatter, chatter_window, rebound_relative};
use crate::plate::PlateMotion;
use crate::roots::{RootKind, find_first_root, find_first_root_local};

/// The bead's state between events.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Mode {
    /// Ballistic from (t_a, z_a, v_a); no contact is possible before `search_from`.
    Flight {
        t_a: f64,
        z_a: f64,
        v_a: f64,
        search_from: f64,
    },
    /// Locked to the plate.
    Riding,
}

/// The exact single bead on a plate `P`.
#[derive(Debug, Clone)]
pub struct ExactBead<P: PlateMotion> {
    plate: P,
    g: f64,
    alpha_plate: f64,
    alpha_bead: f64,
    gap_h2_bound: f64,
    jerk_bound: f64,
    snap_bound: f64,
    plate_speed_bound: f64,
    position_scale_m: f64,
    /// Highest point the plate reaches, with a margin of a few ulps for round-off.
    plate_top_m: f64,
    can_take_off: bool,
    /// Step taken past a degenerate (tangent) take-off point, s.
    tangent_skip_s: f64,
    chatter_summation: bool,
    /// (gap, gap', gap'') at the current flight's `search_from`, when already known.
    start_cache: Option<(f64, f64, f64)>,
    t: f64,
    mode: Mode,
    perturb: Perturbations,
    stats: Stats,
}

impl<P: PlateMotion> ExactBead<P> {
    /// A bead at t = 0 riding the plate, or at rest `cfg.drop_height_m` above it.
    pub fn new(plate: P, cfg: &RunConfig) -> Self {
        let g = crate::G;
        let a_max = plate.accel_bound_m_per_s2();
        let mode = match cfg.drop_height_m {
            Some(h) if h > 0.0 => Mode::Flight {
                t_a: 0.0,
                z_a: plate.position_m(0.0) + h,
                v_a: 0.0,
                search_from: 0.0,
            },
            _ => Mode::Riding,
        };
        let t_end = cfg.transient_s + cfg.duration_s;
        // |v_p| ≤ a_max/ω for a pure cosine; for a harmonic sum Σ|A_i|w_i ≤ a_max/ω too.
        let omega = std::f64::consts::TAU * plate.freq_hz();
        let mut stats = Stats::new(cfg.transient_s, t_end, cfg.record_impacts);
        if mode == Mode::Riding {
            stats.lock(0.0);
        }
        Self {
            g,
            alpha_plate: cfg.params.alpha_plate,
            alpha_bead: cfg.params.alpha_bead,
            gap_h2_bound: g + a_max,
            jerk_bound: plate.jerk_bound_m_per_s3(),
            snap_bound: plate.snap_bound_m_per_s4(),
            plate_speed_bound: a_max / omega,
            position_scale_m: a_max / (omega * omega),
            plate_top_m: plate.position_bound_m() * (1.0 + 1e-12),
            can_take_off: a_max >= g,
            tangent_skip_s: 1e-9 / plate.freq_hz(),
            chatter_summation: true,
            start_cache: None,
            t: 0.0,
            mode,
            perturb: Perturbations::new(
                cfg.seed,
                cfg.params.perturb_rate_hz,
                cfg.params.perturb_dist,
                0.0,
            ),
            stats,
            plate,
        }
    }

    pub fn time_s(&self) -> f64 {
        self.t
    }

    /// Puts the bead in flight from height `z_m` with velocity `v_m_per_s` at `t_s` (≥ the
    /// current time, and at or above the plate), e.g. to start on a known orbit.
    pub fn set_flight(&mut self, t_s: f64, z_m: f64, v_m_per_s: f64) {
        self.t = t_s;
        self.start_cache = None;
        self.mode = Mode::Flight {
            t_a: t_s,
            z_a: z_m,
            v_a: v_m_per_s,
            search_from: t_s,
        };
    }

    /// Disables chatter summation (impacts are then followed one by one until the contact is
    /// below the clock's resolution): the cross-check of the summation.
    pub fn set_chatter_summation(&mut self, on: bool) {
        self.chatter_summation = on;
    }
    pub fn mode(&self) -> Mode {
        self.mode
    }
    pub fn stats(&self) -> &Stats {
        &self.stats
    }
    pub fn into_stats(self) -> Stats {
        self.stats
    }
    pub fn plate(&self) -> &P {
        &self.plate
    }

    /// Bead height and velocity at `t` on the current segment.
    pub fn bead_state(&self, t: f64) -> (f64, f64) {
        match self.mode {
            Mode::Riding => {
                let p = self.plate.state(t);
                (p.z_m, p.v_m_per_s)
            }
            Mode::Flight { t_a, z_a, v_a, .. } => {
                let tau = t - t_a;
                (z_a + tau * (v_a - 0.5 * self.g * tau), v_a - self.g * tau)
            }
        }
    }

    /// Runs until `t_end`.
    pub fn advance_to(&mut self, t_end: f64) {
        while self.t < t_end {
            self.step(t_end);
        }
    }

    /// Processes one segment: up to the next event or `t_end`, whichever is first.
    pub fn step(&mut self, t_end: f64) {
        let t_p = self.perturb.next_time_s();
        let horizon = t_p.min(t_end);
        let reached = match self.mode {
            Mode::Riding => self.ride_until(horizon),
            Mode::Flight { .. } => self.fly_until(horizon),
        };
        if reached && horizon == t_p {
            self.perturbation();
        }
    }

    /// Rides to the take-off point or `horizon`; true if `horizon` was reached.
    fn ride_until(&mut self, horizon: f64) -> bool {
        let t0 = self.t;
        if self.can_take_off {
            let (plate, g) = (&self.plate, self.g);
            // k(t) = a_p + g > 0 while riding; take-off at its first root.
            let k = |t: f64| {
                let (a, j) = plate.accel_jerk(t);
                (a + g, j)
            };
            if let Some(r) = find_first_root(k, t0, horizon, self.snap_bound) {
                self.stats.add_riding(&self.plate, self.g, t0, r.t);
                self.t = r.t;
                self.take_off(horizon);
                return false;
            }
        }
        self.stats.add_riding(&self.plate, self.g, t0, horizon);
        self.t = horizon;
        true
    }

    /// The bead leaves the plate at `self.t` with the plate's velocity, where g + a_p = 0 (or
    /// < 0): gap = gap' = 0 and gap'' = −(g + a_p) ≥ 0, so the gap stays positive until g + a_p
    /// returns to 0 — no contact is possible before then.
    fn take_off(&mut self, horizon: f64) {
        let (plate, g) = (&self.plate, self.g);
        let t = self.t;
        let minus_k = |s: f64| {
            let (a, j) = plate.accel_jerk(s);
            (-(a + g), -j)
        };
        let sep = find_first_root(minus_k, t, horizon, self.snap_bound);
        let search_from = match sep {
            None => horizon,
            Some(r) => r.t,
        };
        let resolution = 4.0 * f64::EPSILON * t.abs().max(1.0);
        if search_from - t <= resolution && sep.is_some_and(|r| r.kind != RootKind::Budget) {
            // a_p touches −g without going below (e.g. Γ = 1 exactly): the bead does not
            // leave. Ride past the tangent point.
            let t2 = (t + self.tangent_skip_s).min(horizon);
            self.stats.add_riding(&self.plate, self.g, t, t2);
            self.t = t2;
            self.mode = Mode::Riding;
            return;
        }
        let p = self.plate.state(t);
        self.stats.takeoffs += 1;
        self.start_cache = None;
        self.mode = Mode::Flight {
            t_a: t,
            z_a: p.z_m,
            v_a: p.v_m_per_s,
            search_from,
        };
    }

    /// Flies to the next impact or `horizon`; true if `horizon` was reached.
    fn fly_until(&mut self, horizon: f64) -> bool {
        let Mode::Flight {
            t_a,
            z_a,
            v_a,
            search_from,
        } = self.mode
        else {
            return false;
        };
        let energy = 0.5 * v_a * v_a + self.g * z_a;
        let t0 = self.t;
        // Envelope skip: the gap is ≥ (bead height − max z_p), so no contact is possible while
        // the bead is above the plate's highest point z_top. The parabola is above z_top on
        // (τ₁, τ₂); a search covers [from, τ₁] (if the bead starts below z_top and rises through
        // it) and [τ₂, horizon], never the part above (one square root instead of evaluations).
        let from = search_from.max(t0);
        let z_top = self.plate_top_m;
        let disc = v_a * v_a + 2.0 * self.g * (z_a - z_top);
        let (above_from, above_to) = if disc > 0.0 {
            let r = disc.sqrt();
            (t_a + (v_a - r) / self.g, t_a + (v_a + r) / self.g)
        } else {
            (f64::INFINITY, f64::INFINITY)
        };
        let mut hit = None;
        let mut cache = self.start_cache.take().filter(|_| from == t0);
        let mut intervals = [(from, horizon), (f64::INFINITY, f64::INFINITY)];
        if above_to > from && above_from < horizon {
            intervals = [(from, above_from.min(horizon)), (above_to, horizon)];
        }
        for (a, b) in intervals {
            if a >= b {
                cache = None;
                continue;
            }
            let (plate, g) = (&self.plate, self.g);
            let evals = std::cell::Cell::new(0u64);
            let gap = |t: f64| {
                evals.set(evals.get() + 1);
                let tau = t - t_a;
                let p = plate.state(t);
                (
                    z_a + tau * (v_a - 0.5 * g * tau) - p.z_m,
                    v_a - g * tau - p.v_m_per_s,
                    -g - p.a_m_per_s2,
                )
            };
            let r =
                find_first_root_local(gap, a, cache.take(), b, self.gap_h2_bound, self.jerk_bound);
            self.stats.root_evals += evals.get();
            if r.is_some() {
                hit = r;
                break;
            }
        }
        match hit {
            None => {
                self.stats.add_flight(t0, horizon, energy);
                self.t = horizon;
                true
            }
            Some(r) => {
                self.stats.add_flight(t0, r.t, energy);
                self.t = r.t;
                self.impact(v_a - self.g * (r.t - t_a));
                false
            }
        }
    }

    /// An impact at `self.t` of a bead arriving with velocity `v`.
    fn impact(&mut self, v: f64) {
        let t = self.t;
        let p = self.plate.state(t);
        // Approach speed in the plate frame; a graze may report a tiny separating speed.
        let u_in = (v - p.v_m_per_s).min(0.0);
        self.stats.record_impact(t, -u_in);
        let u_out = rebound_relative(u_in, self.alpha_plate);
        let g_eff = self.g + p.a_m_per_s2;
        if g_eff > 0.0 {
            // Contact to the resolution of the numbers: the next hop would be shorter than the
            // clock resolves, or lower than the gap (a difference of heights ~ |z_p| + X)
            // resolves — below that the gap is round-off and the hops would never decay.
            let resolution = 4.0 * f64::EPSILON * t.abs().max(1.0);
            let hop_m = u_out * u_out / (2.0 * g_eff);
            if 2.0 * u_out / g_eff <= resolution
                || hop_m <= 64.0 * f64::EPSILON * (p.z_m.abs() + self.position_scale_m)
            {
                self.lock();
                return;
            }
            if self.chatter_summation
                && let Some(Chatter { d0, dplus, gm, rho }) = self.chatter_window(u_out, g_eff)
                && t + dplus < self.perturb.next_time_s()
            {
                // |relative speed| ≤ ρu and relative height ≤ u²/(2g₋) throughout the window.
                let rho_u = u_out * rho;
                self.stats.energy_integral_error_bound += dplus
                    * (self.plate_speed_bound * rho_u
                        + 0.5 * rho_u * rho_u
                        + self.g * u_out * u_out / (2.0 * gm));
                self.stats.add_riding(&self.plate, self.g, t, t + d0);
                self.stats.chatter_locks += 1;
                self.stats.last_chatter_window = Some((t, d0, dplus));
                self.t = t + d0;
                self.lock();
                return;
            }
        } else if u_out == 0.0 {
            // No rebound while the plate falls away faster than g: the bead leaves it.
            self.take_off(self.perturb.next_time_s());
            return;
        }
        self.mode = Mode::Flight {
            t_a: t,
            z_a: p.z_m,
            v_a: p.v_m_per_s + u_out,
            search_from: t,
        };
        self.start_cache = Some((0.0, u_out, -g_eff));
    }

    /// The summation window of a chatter starting with outgoing plate-frame speed u, if the
    /// bound of [`crate::impact`] closes.
    fn chatter_window(&self, u: f64, g_eff: f64) -> Option<Chatter> {
        chatter_window(u, g_eff, self.alpha_plate, self.jerk_bound)
    }

    fn lock(&mut self) {
        self.mode = Mode::Riding;
        self.stats.lock(self.t);
    }

    /// The pending perturbation, at `self.t`.
    fn perturbation(&mut self) {
        let t = self.t;
        let r = self.perturb.take();
        self.stats.perturbations += 1;
        let riding = self.mode == Mode::Riding;
        if !riding {
            let (z, v) = self.bead_state(t);
            if z > self.plate_top_m {
                // Above the plate's highest point: no plate state needed.
                self.start_cache = None;
                self.mode = Mode::Flight {
                    t_a: t,
                    z_a: z,
                    v_a: v * self.alpha_bead * r,
                    search_from: t,
                };
                return;
            }
        }
        let p = self.plate.state(t);
        let (z, v) = if riding {
            (p.z_m, p.v_m_per_s)
        } else {
            self.bead_state(t)
        };
        let v_new = v * self.alpha_bead * r;
        let u = v_new - p.v_m_per_s;
        if riding || z <= p.z_m {
            if u < 0.0 {
                self.impact(v_new);
            } else if u > 0.0 {
                self.mode = Mode::Flight {
                    t_a: t,
                    z_a: p.z_m,
                    v_a: v_new,
                    search_from: t,
                };
                self.start_cache = Some((0.0, u, -self.g - p.a_m_per_s2));
            } else if self.g + p.a_m_per_s2 > 0.0 {
                self.lock();
            } else {
                self.take_off(self.perturb.next_time_s());
            }
        } else {
            self.mode = Mode::Flight {
                t_a: t,
                z_a: z,
                v_a: v_new,
                search_from: t,
            };
            self.start_cache = Some((z - p.z_m, u, -self.g - p.a_m_per_s2));
        }
    }
}
