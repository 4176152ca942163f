//! The camera looking down on the plate.

use crate::error::Error;

/// One 8-bit grayscale frame of the whole plate.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Capture time in seconds (same clock as the accelerometer).
    pub t_s: f64,
    pub width: u32,
    pub height: u32,
    /// Scale of the image, millimetres per pixel (square pixels).
    pub mm_per_px: f64,
    /// Row-major pixels, `width * height` bytes.
    pub pixels: Vec<u8>,
}

/// A camera delivering timestamped grayscale frames.
pub trait Camera {
    type Error: Error;

    /// Captures (or waits for) the next frame.
    fn capture(&mut self) -> Result<Frame, Self::Error>;
    /// Frames per second.
    fn frame_rate_hz(&self) -> f64;
}
