//! The paper's method: fixed step δt, impacts located to O(δt²), "stuck" after two bounces in
//! one step.
//!
//! Our reading of the paper's one paragraph: bead and plate positions are computed on the grid
//! t_k = k δt (the flight between grid points is the exact parabola). When the gap is negative
//! at t_{k+1} an impact happened in the step; its time is located by linear interpolation of
//! the gap between t_k and t_{k+1} (error O(δt²)), the impact law is applied there with the bead
//! put on the plate, and the flight continues to t_{k+1}. If the gap is negative again at
//! t_{k+1} (a second bounce in the same step) the bead is stuck: it moves with the plate until
//! the plate's acceleration at a grid point is below −g, when it is released with the plate's
//! velocity. Perturbations due within a step are applied at its end (the method knows only grid
//! times), and the energy average is the mean of ½v² + g z over the grid points.

use super::params::RunConfig;
use super::perturb::Perturbations;
use super::stats::Stats;
use crate::impact::rebound_velocity;
use crate::plate::{PlateMotion, PlateState};

#[derive(Debug, Clone, Copy, PartialEq)]
enum State {
    Free { z: f64, v: f64 },
    Stuck,
}

/// The fixed-step bead on a plate `P`.
#[derive(Debug, Clone)]
pub struct FixedStepBead<P: PlateMotion> {
    plate: P,
    g: f64,
    alpha_plate: f64,
    alpha_bead: f64,
    dt: f64,
    k: u64,
    state: State,
    /// Plate state at the current grid point.
    p_now: PlateState,
    perturb: Perturbations,
    stats: Stats,
}

impl<P: PlateMotion> FixedStepBead<P> {
    pub fn new(plate: P, cfg: &RunConfig, dt_s: f64) -> Self {
        let p_now = plate.state(0.0);
        let state = match cfg.drop_height_m {
            Some(h) if h > 0.0 => State::Free {
                z: p_now.z_m + h,
                v: 0.0,
            },
            _ => State::Stuck,
        };
        let mut stats = Stats::new(
            cfg.transient_s,
            cfg.transient_s + cfg.duration_s,
            cfg.record_impacts,
        );
        if state == State::Stuck {
            stats.lock(0.0);
        }
        Self {
            g: crate::G,
            alpha_plate: cfg.params.alpha_plate,
            alpha_bead: cfg.params.alpha_bead,
            dt: dt_s,
            k: 0,
            state,
            p_now,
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
        self.k as f64 * self.dt
    }
    pub fn stats(&self) -> &Stats {
        &self.stats
    }
    pub fn into_stats(self) -> Stats {
        self.stats
    }

    pub fn advance_to(&mut self, t_end: f64) {
        while self.time_s() < t_end {
            self.step();
        }
    }

    /// One grid step.
    pub fn step(&mut self) {
        let (g, dt) = (self.g, self.dt);
        let t0 = self.time_s();
        let t1 = (self.k + 1) as f64 * dt;
        let p1 = self.plate.state(t1);
        self.state = match self.state {
            State::Free { z, v } => {
                let z1 = z + dt * (v - 0.5 * g * dt);
                let gap1 = z1 - p1.z_m;
                if gap1 >= 0.0 {
                    State::Free {
                        z: z1,
                        v: v - g * dt,
                    }
                } else {
                    // Locate the impact by linear interpolation of the gap: O(δt²).
                    let gap0 = (z - self.p_now.z_m).max(0.0);
                    let theta = gap0 / (gap0 - gap1);
                    let s = theta * dt;
                    let ti = t0 + s;
                    let pi = self.plate.state(ti);
                    let vi = v - g * s;
                    self.stats.record_impact(ti, (pi.v_m_per_s - vi).max(0.0));
                    let vo = rebound_velocity(pi.v_m_per_s, vi, self.alpha_plate);
                    let r = t1 - ti;
                    let z1 = pi.z_m + r * (vo - 0.5 * g * r);
                    if z1 - p1.z_m < 0.0 {
                        // A second bounce within one step: stuck.
                        self.stats.lock(t1);
                        State::Stuck
                    } else {
                        State::Free {
                            z: z1,
                            v: vo - g * r,
                        }
                    }
                }
            }
            State::Stuck => {
                if p1.a_m_per_s2 < -g {
                    self.stats.takeoffs += 1;
                    State::Free {
                        z: p1.z_m,
                        v: p1.v_m_per_s,
                    }
                } else {
                    State::Stuck
                }
            }
        };
        self.k += 1;
        self.p_now = p1;
        while self.perturb.next_time_s() <= t1 {
            self.perturbation(t1);
        }
        // Rectangle rule on the grid, as the method samples it.
        if t1 > self.stats.window_start_s && t1 <= self.stats.window_end_s {
            let (z, v) = match self.state {
                State::Free { z, v } => (z, v),
                State::Stuck => (p1.z_m, p1.v_m_per_s),
            };
            self.stats.energy_integral += (0.5 * v * v + g * z) * dt;
            if self.state == State::Stuck {
                self.stats.locked_time_s += dt;
            }
        }
    }

    fn perturbation(&mut self, t: f64) {
        let r = self.perturb.take();
        self.stats.perturbations += 1;
        let p = self.p_now;
        self.state = match self.state {
            State::Free { z, v } => State::Free {
                z,
                v: v * self.alpha_bead * r,
            },
            State::Stuck => {
                let v = p.v_m_per_s * self.alpha_bead * r;
                if v > p.v_m_per_s {
                    State::Free { z: p.z_m, v }
                } else {
                    // Kicked into the plate: it bounces straight off.
                    self.stats.record_impact(t, p.v_m_per_s - v);
                    State::Free {
                        z: p.z_m,
                        v: rebound_velocity(p.v_m_per_s, v, self.alpha_plate),
                    }
                }
            }
        };
    }
}
