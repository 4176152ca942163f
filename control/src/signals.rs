//! What goes into the loop (a demodulated reading) and what comes out (its answer).

use serde::Serialize;

use crate::abort::AbortReason;
use crate::state::LoopState;

/// An already-demodulated reading (e.g. an SR830 lock-in's R and θ, converted to g).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DemodReading {
    /// Time at the end of the reading's integration, s.
    pub t_s: f64,
    /// Fundamental amplitude, g (peak).
    pub amplitude_g: f64,
    /// Phase against the drive, rad.
    pub phase_rad: f64,
    /// THD if the instrument measures it.
    pub thd: Option<f64>,
    /// Standard deviation of `amplitude_g`, g, if known.
    pub amplitude_sigma_g: Option<f64>,
}

/// What the loop answers after each input.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ControlOutput {
    /// Time of the end of the data the answer is based on, s.
    pub t_s: f64,
    /// The drive amplitude to apply now, V.
    pub drive_volts: f64,
    /// Whether the generator output should be on.
    pub output_on: bool,
    pub state: LoopState,
    pub target_g: f64,
    /// The ramping setpoint, g.
    pub setpoint_g: f64,
    /// Fundamental of the last completed window, g.
    pub measured_g: Option<f64>,
    pub phase_rad: Option<f64>,
    /// Standard deviation of `measured_g` the loop used, g.
    pub measured_sigma_g: Option<f64>,
    pub thd: Option<f64>,
    /// Filtered plant gain, g/V.
    pub gain_g_per_volt: Option<f64>,
    /// A window completed with this input.
    pub updated: bool,
    /// The warning band has been exceeded for the set number of updates.
    pub warning: bool,
    pub abort_reason: Option<AbortReason>,
    /// Control updates so far.
    pub updates: u64,
}

/// One measurement in the loop's terms.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Measurement {
    pub t_s: f64,
    pub amplitude_g: f64,
    pub phase_rad: f64,
    pub thd: Option<f64>,
    pub sigma_g: f64,
}
