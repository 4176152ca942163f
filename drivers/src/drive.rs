//! The drive source: the signal generator (and power amplifier) that drives the shaker.

use crate::error::Error;

/// A sine source that drives the power amplifier of the shaker.
///
/// The output is `drive_volts * sin(2π f t + φ)`; implementations keep the phase continuous when
/// the amplitude or the frequency changes. Setting the amplitude is the control loop's actuator.
pub trait DriveSource {
    type Error: Error;

    /// Sets the drive frequency in Hz.
    fn set_frequency_hz(&mut self, freq_hz: f64) -> Result<(), Self::Error>;
    /// Sets the peak drive amplitude in volts (≥ 0).
    fn set_amplitude_volts(&mut self, drive_volts: f64) -> Result<(), Self::Error>;
    /// Switches the output on or off. Off means 0 V at the amplifier input.
    fn set_output(&mut self, on: bool) -> Result<(), Self::Error>;
    /// The largest peak amplitude the source can produce, in volts.
    fn max_amplitude_volts(&self) -> f64;
    /// The smallest nonzero peak amplitude the source produces, in volts: a function
    /// generator's floor (below it the output stays off, or is raised to it). 0: no floor.
    fn min_amplitude_volts(&self) -> f64 {
        0.0
    }
}

impl<T: DriveSource + ?Sized> DriveSource for &mut T {
    type Error = T::Error;
    fn set_frequency_hz(&mut self, freq_hz: f64) -> Result<(), Self::Error> {
        (**self).set_frequency_hz(freq_hz)
    }
    fn set_amplitude_volts(&mut self, drive_volts: f64) -> Result<(), Self::Error> {
        (**self).set_amplitude_volts(drive_volts)
    }
    fn set_output(&mut self, on: bool) -> Result<(), Self::Error> {
        (**self).set_output(on)
    }
    fn max_amplitude_volts(&self) -> f64 {
        (**self).max_amplitude_volts()
    }
    fn min_amplitude_volts(&self) -> f64 {
        (**self).min_amplitude_volts()
    }
}
