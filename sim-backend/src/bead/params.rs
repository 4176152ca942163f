//! The bead's parameters (the paper's α, f, Γ, perturbation rate and size) and a run's
//! configuration, checked before anything runs.

use super::perturb::PerturbDist;
use crate::plate::CosinePlate;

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

pub(super) fn invalid(name: &'static str, value: f64, reason: &'static str) -> BeadError {
    BeadError::InvalidParameter {
        name,
        value,
        reason,
    }
}
pub(super) fn positive(name: &'static str, v: f64) -> Result<(), BeadError> {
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
