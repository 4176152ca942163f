//! What a run accumulates (flight and riding energy, impacts, locks) and what it reports.

use super::params::BeadParams;
use crate::plate::PlateMotion;

/// Counters and integrals a run accumulates; the averages cover [window_start_s, window_end_s].
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Stats {
    pub window_start_s: f64,
    pub window_end_s: f64,
    /// ∫ (½ v² + g z) dt over the window (m²/s).
    pub energy_integral: f64,
    /// Time spent locked to (riding) the plate within the window (s).
    pub locked_time_s: f64,
    /// Individually resolved impacts over the whole run.
    pub impacts: u64,
    /// Perturbations applied over the whole run.
    pub perturbations: u64,
    /// Chatter sequences summed to their locking time (exact method).
    pub chatter_locks: u64,
    /// Take-offs from the riding state.
    pub takeoffs: u64,
    /// Gap/acceleration evaluations spent by the root searches (exact method): the cost measure.
    pub root_evals: u64,
    pub first_lock_time_s: Option<f64>,
    /// A bound on the error of `energy_integral` from summed chatter (exact method, m²/s).
    pub energy_integral_error_bound: f64,
    /// The last summed chatter: (start time, Δ₀, Δ₊) — lock at start + Δ₀, true lock time
    /// proven within [start, start + Δ₊].
    pub last_chatter_window: Option<(f64, f64, f64)>,
    pub impact_times_s: Vec<f64>,
    pub impact_speeds_m_per_s: Vec<f64>,
    pub record_limit: usize,
}

impl Stats {
    pub(super) fn new(window_start_s: f64, window_end_s: f64, record_limit: usize) -> Self {
        Self {
            window_start_s,
            window_end_s,
            record_limit,
            ..Self::default()
        }
    }
    /// The part of [t1, t2] inside the window.
    #[inline]
    pub(super) fn clip(&self, t1: f64, t2: f64) -> Option<(f64, f64)> {
        let (a, b) = (t1.max(self.window_start_s), t2.min(self.window_end_s));
        (b > a).then_some((a, b))
    }
    #[inline]
    pub(super) fn add_flight(&mut self, t1: f64, t2: f64, energy: f64) {
        if let Some((a, b)) = self.clip(t1, t2) {
            self.energy_integral += energy * (b - a);
        }
    }
    #[inline]
    pub(super) fn add_riding<P: PlateMotion + ?Sized>(
        &mut self,
        plate: &P,
        g: f64,
        t1: f64,
        t2: f64,
    ) {
        if let Some((a, b)) = self.clip(t1, t2) {
            self.energy_integral += plate.riding_energy_integral(a, b, g);
            self.locked_time_s += b - a;
        }
    }
    #[inline]
    pub(super) fn record_impact(&mut self, t: f64, speed: f64) {
        self.impacts += 1;
        if self.impact_times_s.len() < self.record_limit {
            self.impact_times_s.push(t);
            self.impact_speeds_m_per_s.push(speed);
        }
    }
    pub(super) fn lock(&mut self, t: f64) {
        if self.first_lock_time_s.is_none() {
            self.first_lock_time_s = Some(t);
        }
    }
}

/// What a run reports (the JSON of `shaker sim bead`, minus the wall time).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RunSummary {
    /// Time-averaged ½ v² + g z over the averaging window (m²/s²).
    pub mean_energy: f64,
    pub e0: f64,
    pub e1: f64,
    /// Individually resolved impacts over the whole run (a summed chatter counts its explicit
    /// impacts only).
    pub impacts: u64,
    pub perturbations: u64,
    /// Fraction of the averaging window spent locked to the plate.
    pub locked_fraction: f64,
    /// First time the bead locked to the plate (s from the start), if ever.
    pub first_lock_time_s: Option<f64>,
    pub chatter_locks: u64,
    pub takeoffs: u64,
    pub root_evals: u64,
    /// Bound on |error| of `mean_energy` from summed chatter (exact method; 0 for fixed-step).
    pub mean_energy_error_bound: f64,
    pub impact_times: Vec<f64>,
    /// Relative (plate-frame) approach speeds of the recorded impacts (m/s).
    pub impact_speeds: Vec<f64>,
}

impl RunSummary {
    pub(super) fn from_stats(params: &BeadParams, s: Stats) -> Self {
        let window = s.window_end_s - s.window_start_s;
        Self {
            mean_energy: s.energy_integral / window,
            e0: params.e0(),
            e1: params.e1(),
            impacts: s.impacts,
            perturbations: s.perturbations,
            locked_fraction: s.locked_time_s / window,
            first_lock_time_s: s.first_lock_time_s,
            chatter_locks: s.chatter_locks,
            takeoffs: s.takeoffs,
            root_evals: s.root_evals,
            mean_energy_error_bound: s.energy_integral_error_bound / window,
            impact_times: s.impact_times_s,
            impact_speeds: s.impact_speeds_m_per_s,
        }
    }
}
