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

/// Solves a 3×3 system by Gaussian elimination with partial pivoting: the normal equations of
/// the three-parameter sine fit (offset, cosine, sine) over a window of samples, which the
/// loop's demodulator and the simulated shaker's per-cycle truth both solve. None for a
/// singular system (a pivot below 1e-12).
#[inline]
#[allow(clippy::needless_range_loop)] // index loops read like the algebra
pub fn solve3(mut m: [[f64; 3]; 3], mut r: [f64; 3]) -> Option<[f64; 3]> {
    for col in 0..3 {
        let piv = (col..3).max_by(|&a, &b| m[a][col].abs().total_cmp(&m[b][col].abs()))?;
        if m[piv][col].abs() < 1e-12 {
            return None;
        }
        m.swap(col, piv);
        r.swap(col, piv);
        for row in col + 1..3 {
            let f = m[row][col] / m[col][col];
            for k in col..3 {
                m[row][k] -= f * m[col][k];
            }
            r[row] -= f * r[col];
        }
    }
    let mut x = [0.0; 3];
    for row in (0..3).rev() {
        let mut acc = r[row];
        for k in row + 1..3 {
            acc -= m[row][k] * x[k];
        }
        x[row] = acc / m[row][row];
    }
    Some(x)
}
