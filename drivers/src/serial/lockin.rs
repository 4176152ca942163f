//! What the control loop reads from a lock-in amplifier: the accelerometer's fundamental,
//! already demodulated at the drive frequency.

use crate::error::Error;

/// One demodulated reading of the accelerometer at the reference frequency.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct LockInReading {
    /// Host time of the reading in seconds since the driver was opened.
    pub t_s: f64,
    /// Peak acceleration of the fundamental in g (R × √2 / accelerometer sensitivity).
    pub amplitude_g: f64,
    /// Phase of the fundamental against the reference, in degrees.
    pub phase_deg: f64,
    /// Reference frequency the lock-in is locked to, in Hz.
    pub ref_freq_hz: f64,
    /// Full-scale sensitivity in use, in V rms.
    pub sensitivity_v: f64,
    /// Output time constant in use, in s.
    pub time_constant_s: f64,
    /// The sensitivity was changed while taking this reading (auto-ranging).
    pub ranged: bool,
}

/// A lock-in amplifier measuring the plate's acceleration.
pub trait LockIn {
    type Error: Error;

    /// Takes one reading (auto-ranging first if the instrument reports an overload).
    fn read_fundamental(&mut self) -> Result<LockInReading, Self::Error>;
    /// The output time constant in seconds: readings closer together than a few of these are
    /// correlated, so the loop updates no faster.
    fn time_constant_s(&self) -> f64;
}
