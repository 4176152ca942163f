//! The accelerometer on the plate.

use crate::error::Error;

/// A block of equally spaced accelerometer samples, in units of g (9.81 m/s²).
#[derive(Debug, Clone, PartialEq)]
pub struct AccelBlock {
    /// Time of the first sample in seconds, on the same clock as the drive source's phase.
    pub t0_s: f64,
    /// Sample rate in samples per second.
    pub sample_rate_hz: f64,
    /// The samples, in g.
    pub samples_g: Vec<f64>,
}

impl AccelBlock {
    /// Duration covered by the block, in seconds.
    pub fn duration_s(&self) -> f64 {
        self.samples_g.len() as f64 / self.sample_rate_hz
    }
    /// Time of sample `i` in seconds.
    pub fn time_of(&self, i: usize) -> f64 {
        self.t0_s + i as f64 / self.sample_rate_hz
    }
}

/// An accelerometer (with its conditioning amplifier and ADC) delivering blocks of samples.
pub trait Accelerometer {
    type Error: Error;

    /// Blocks until the next block of samples is available and returns it.
    fn read_block(&mut self) -> Result<AccelBlock, Self::Error>;
    /// Samples per second.
    fn sample_rate_hz(&self) -> f64;
    /// The channel's clipping level in g, if known: samples at or beyond it are saturated, and
    /// the control loop aborts on them.
    fn full_scale_g(&self) -> Option<f64> {
        None
    }
}
