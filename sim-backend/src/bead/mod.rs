//! The paper's single bouncing bead: one bead on a vibrating plate, kicked at random times.
//!
//! Two methods simulate the same model (section "BOUNCING BALL MODEL" of Losert, Cooper & Gollub):
//!
//! - [`exact::ExactBead`], event-driven: flights are parabolas, the next impact is the *first*
//!   root of the bead–plate gap, found with a guarantee by [`contact`]; chattering (infinitely
//!   many impacts in finite time) is summed as a geometric series in the plate frame with a proven
//!   bound on the locking time, after which the bead rides the plate and takes off exactly where
//!   the plate's acceleration reaches −g. A bead locked below 1 g costs nothing until the next
//!   perturbation.
//! - [`fixed_step::FixedStepBead`], the paper's own method: positions on a fixed grid δt,
//!   impacts located to O(δt²) by interpolating the gap, the bead called stuck if it bounces
//!   more than once in one step.
//!
//! Both draw perturbations (Poisson times of rate f_p, kicks v' = α_bead r v) from the same
//! dedicated random stream ([`perturb::Perturbations`]), so with the same seed they see the same
//! perturbations. [`run`] runs one configuration and returns a [`RunSummary`] (mean energy E
//! against the paper's E0 and E1); [`energy_curve`] sweeps accelerations × perturbation rates on
//! all cores (the paper's Fig. 7).

pub mod contact;
pub mod exact;
pub mod fixed_step;
pub mod perturb;
pub mod reference;

use crate::plate::{CosinePlate, PlateMotion};
pub use perturb::PerturbDist;

/// A bad parameter, named.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BeadError {
    #[error("invalid {name} = {value}: {reason}")]
    InvalidParameter {
        name: &'static str,
        value: f64,
        reason: &'static str,
    },
}

/// The physics of the model.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BeadParams {
    /// Drive frequency f (Hz).
    pub freq_hz: f64,
    /// Peak plate acceleration a in g (Γ).
    pub accel_g: f64,
    /// Restitution of bead–plate impacts.
    pub alpha_plate: f64,
    /// Restitution of the random bead–bead perturbations.
    pub alpha_bead: f64,
    /// Mean perturbation rate f_p (Hz); 0 = none.
    pub perturb_rate_hz: f64,
    pub perturb_dist: PerturbDist,
}

impl Default for BeadParams {
    /// The paper's values: f = 80 Hz, α_plate = α_bead = 0.9, Gaussian kicks; a = 0.9 g, f_p = 100 Hz.
    fn default() -> Self {
        Self {
            freq_hz: 80.0,
            accel_g: 0.9,
            alpha_plate: 0.9,
            alpha_bead: 0.9,
            perturb_rate_hz: 100.0,
            perturb_dist: PerturbDist::Gauss,
        }
    }
}

impl BeadParams {
    /// E0 = a²/(16π² f²): the mean specific energy of a bead locked to the plate (m²/s²).
    pub fn e0(&self) -> f64 {
        let a = self.accel_g * crate::G;
        a * a / (16.0 * std::f64::consts::PI.powi(2) * self.freq_hz * self.freq_hz)
    }
    /// E1 = g²/(8 f²): the energy of period-1 bouncing at the moment of contact (m²/s²).
    pub fn e1(&self) -> f64 {
        crate::G * crate::G / (8.0 * self.freq_hz * self.freq_hz)
    }
    /// The paper's plate for these parameters.
    pub fn plate(&self) -> CosinePlate {
        CosinePlate::from_accel_g(self.freq_hz, self.accel_g)
    }

    pub fn validate(&self) -> Result<(), BeadError> {
        positive("freq_hz", self.freq_hz)?;
        non_negative("accel_g", self.accel_g)?;
        unit_interval("alpha_plate", self.alpha_plate)?;
        unit_interval("alpha_bead", self.alpha_bead)?;
        non_negative("perturb_rate_hz", self.perturb_rate_hz)?;
        Ok(())
    }
}

fn invalid(name: &'static str, value: f64, reason: &'static str) -> BeadError {
    BeadError::InvalidParameter {
        name,
        value,
        reason,
    }
}
fn positive(name: &'static str, v: f64) -> Result<(), BeadError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(invalid(name, v, "must be finite and > 0"))
    }
}
fn non_negative(name: &'static str, v: f64) -> Result<(), BeadError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(invalid(name, v, "must be finite and ≥ 0"))
    }
}
fn unit_interval(name: &'static str, v: f64) -> Result<(), BeadError> {
    if (0.0..=1.0).contains(&v) {
        Ok(())
    } else {
        Err(invalid(name, v, "must lie in [0, 1]"))
    }
}

/// The period-1 orbit (one bounce per period, v' = −v = g/(2f)): the take-off speed and the plate
/// velocity at impact, v_p = (1−α)/(1+α) · g/(2f). It exists only if the plate can reach that
/// velocity, i.e. for Γ ≥ π(1−α)/(1+α); `None` below.
pub fn period1_orbit(params: &BeadParams) -> Option<(f64, f64)> {
    let v_takeoff = crate::G / (2.0 * params.freq_hz);
    let a = params.alpha_plate;
    let v_plate = (1.0 - a) / (1.0 + a) * v_takeoff;
    let plate = params.plate();
    let v_plate_max = plate.amplitude_m * std::f64::consts::TAU * params.freq_hz;
    (v_plate <= v_plate_max).then_some((v_takeoff, v_plate))
}

/// Γ below which the period-1 orbit does not exist: π(1−α)/(1+α).
pub fn period1_threshold_g(alpha_plate: f64) -> f64 {
    std::f64::consts::PI * (1.0 - alpha_plate) / (1.0 + alpha_plate)
}

/// How to integrate.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum Method {
    /// Event-driven, exact to round-off.
    Exact,
    /// The paper's fixed step δt.
    FixedStep { dt_s: f64 },
}

/// One simulation: physics, method, times and initial condition.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RunConfig {
    pub params: BeadParams,
    pub method: Method,
    /// Time simulated before averaging starts (s).
    pub transient_s: f64,
    /// Averaging time after the transient (s).
    pub duration_s: f64,
    pub seed: u64,
    /// Start at rest this far above the plate (m); `None`: start at rest on (riding) the plate.
    pub drop_height_m: Option<f64>,
    /// Record the first N impacts (times and relative impact speeds).
    pub record_impacts: usize,
}

impl Default for RunConfig {
    /// The paper's run: 25 s transient, 475 s averaged.
    fn default() -> Self {
        Self {
            params: BeadParams::default(),
            method: Method::Exact,
            transient_s: 25.0,
            duration_s: 475.0,
            seed: 1,
            drop_height_m: None,
            record_impacts: 0,
        }
    }
}

impl RunConfig {
    pub fn validate(&self) -> Result<(), BeadError> {
        self.params.validate()?;
        non_negative("transient_s", self.transient_s)?;
        positive("duration_s", self.duration_s)?;
        if let Some(h) = self.drop_height_m {
            non_negative("drop_height_m", h)?;
        }
        if let Method::FixedStep { dt_s } = self.method {
            positive("dt_s", dt_s)?;
            if dt_s > 0.25 / self.params.freq_hz {
                return Err(invalid(
                    "dt_s",
                    dt_s,
                    "must resolve the drive: at most a quarter period",
                ));
            }
        }
        Ok(())
    }
}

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
    fn new(window_start_s: f64, window_end_s: f64, record_limit: usize) -> Self {
        Self {
            window_start_s,
            window_end_s,
            record_limit,
            ..Self::default()
        }
    }
    /// The part of [t1, t2] inside the window.
    #[inline]
    fn clip(&self, t1: f64, t2: f64) -> Option<(f64, f64)> {
        let (a, b) = (t1.max(self.window_start_s), t2.min(self.window_end_s));
        (b > a).then_some((a, b))
    }
    #[inline]
    fn add_flight(&mut self, t1: f64, t2: f64, energy: f64) {
        if let Some((a, b)) = self.clip(t1, t2) {
            self.energy_integral += energy * (b - a);
        }
    }
    #[inline]
    fn add_riding<P: PlateMotion + ?Sized>(&mut self, plate: &P, g: f64, t1: f64, t2: f64) {
        if let Some((a, b)) = self.clip(t1, t2) {
            self.energy_integral += plate.riding_energy_integral(a, b, g);
            self.locked_time_s += b - a;
        }
    }
    #[inline]
    fn record_impact(&mut self, t: f64, speed: f64) {
        self.impacts += 1;
        if self.impact_times_s.len() < self.record_limit {
            self.impact_times_s.push(t);
            self.impact_speeds_m_per_s.push(speed);
        }
    }
    fn lock(&mut self, t: f64) {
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
    fn from_stats(params: &BeadParams, s: Stats) -> Self {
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

/// Runs one configuration on the paper's cosine plate.
pub fn run(cfg: &RunConfig) -> Result<RunSummary, BeadError> {
    run_on(cfg.params.plate(), cfg)
}

/// Runs one configuration on any plate motion (e.g. the simulated shaker's harmonic waveform).
/// `cfg.params.accel_g` and `freq_hz` are then used only for E0 and E1.
pub fn run_on<P: PlateMotion>(plate: P, cfg: &RunConfig) -> Result<RunSummary, BeadError> {
    cfg.validate()?;
    let t_end = cfg.transient_s + cfg.duration_s;
    let stats = match cfg.method {
        Method::Exact => {
            let mut b = exact::ExactBead::new(plate, cfg);
            b.advance_to(t_end);
            b.into_stats()
        }
        Method::FixedStep { dt_s } => {
            let mut b = fixed_step::FixedStepBead::new(plate, cfg, dt_s);
            b.advance_to(t_end);
            b.into_stats()
        }
    };
    Ok(RunSummary::from_stats(&cfg.params, stats))
}

/// One point of the energy curve.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct CurvePoint {
    pub accel: f64,
    pub perturb_rate: f64,
    pub mean_energy: f64,
    pub e0: f64,
    pub e1: f64,
}

/// The paper's Fig. 7: mean energy for every (acceleration, perturbation rate) pair, on
/// `threads` worker threads (0 = all cores). `base` supplies the rest of the physics, the
/// method, times and seed; each point uses the same seed. Rows come out acceleration-major.
pub fn energy_curve(
    base: &RunConfig,
    accels_g: &[f64],
    rates_hz: &[f64],
    threads: usize,
) -> Result<Vec<CurvePoint>, BeadError> {
    let jobs: Vec<RunConfig> = accels_g
        .iter()
        .flat_map(|&a| {
            rates_hz.iter().map(move |&r| {
                let mut c = base.clone();
                c.params.accel_g = a;
                c.params.perturb_rate_hz = r;
                c.record_impacts = 0;
                c
            })
        })
        .collect();
    for j in &jobs {
        j.validate()?;
    }
    let threads = if threads == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        threads
    };
    // Longest first (cost grows with f_p), so no core is left with one long run at the end.
    let mut order: Vec<usize> = (0..jobs.len()).collect();
    order.sort_by(|&a, &b| {
        jobs[b]
            .params
            .perturb_rate_hz
            .total_cmp(&jobs[a].params.perturb_rate_hz)
    });
    let next = std::sync::atomic::AtomicUsize::new(0);
    let mut results: Vec<Option<Result<RunSummary, BeadError>>> = vec![None; jobs.len()];
    let slots: Vec<std::sync::Mutex<&mut Option<Result<RunSummary, BeadError>>>> =
        results.iter_mut().map(std::sync::Mutex::new).collect();
    // Work-stealing by index: the runs differ in cost by orders of magnitude (f_p spans 1e5),
    // so static chunking would leave cores idle.
    std::thread::scope(|s| {
        for _ in 0..threads.min(jobs.len()).max(1) {
            s.spawn(|| {
                loop {
                    let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let Some(&i) = order.get(k) else { break };
                    let job = &jobs[i];
                    let r = run(job);
                    if let Ok(mut slot) = slots[i].lock() {
                        **slot = Some(r);
                    }
                }
            });
        }
    });
    drop(slots);
    let mut out = Vec::with_capacity(jobs.len());
    for (job, r) in jobs.iter().zip(results) {
        let s = r.unwrap_or_else(|| run(job))?;
        out.push(CurvePoint {
            accel: job.params.accel_g,
            perturb_rate: job.params.perturb_rate_hz,
            mean_energy: s.mean_energy,
            e0: s.e0,
            e1: s.e1,
        });
    }
    Ok(out)
}

/// `n` log-spaced values from `lo` to `hi` inclusive (the CLI's `lo:hi:n`).
pub fn log_space(lo: f64, hi: f64, n: usize) -> Result<Vec<f64>, BeadError> {
    positive("range start", lo)?;
    positive("range end", hi)?;
    if n == 0 {
        return Err(invalid("range count", 0.0, "must be ≥ 1"));
    }
    if n == 1 {
        return Ok(vec![lo]);
    }
    let (a, b) = (lo.ln(), hi.ln());
    Ok((0..n)
        .map(|i| {
            if i == 0 {
                lo
            } else if i + 1 == n {
                hi
            } else {
                (a + (b - a) * i as f64 / (n - 1) as f64).exp()
            }
        })
        .collect())
}

#[cfg(test)]
mod tests;
