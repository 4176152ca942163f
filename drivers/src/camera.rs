//! The camera looking down on the plate.
//!
//! A [`Camera`] delivers timestamped 8-bit grayscale [`Frame`]s of the whole plate with a known
//! scale. A frame the camera could not deliver is an error of kind [`ErrorKind::Timeout`] (the
//! frame is missing, the camera may recover) or [`ErrorKind::Disconnected`]; a delivered frame
//! whose buffer does not match its stated size is caught by [`Frame::check_layout`]. What the
//! pixels show (all black, saturated) is judged by the image pipeline, not here.

use crate::error::{Error, ErrorKind};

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

/// Why a frame's layout is unusable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FrameLayoutError {
    #[error("frame at t = {t_s} s is empty ({width}×{height} pixels)")]
    Empty { t_s: f64, width: u32, height: u32 },
    #[error("frame at t = {t_s} s holds {len} bytes, but {width}×{height} needs {expected}")]
    PixelCount {
        t_s: f64,
        width: u32,
        height: u32,
        len: usize,
        expected: usize,
    },
    #[error("frame at t = {t_s} s has an invalid scale of {mm_per_px} mm/px")]
    Scale { t_s: f64, mm_per_px: f64 },
    #[error("frame has an invalid timestamp {t_s} s")]
    Time { t_s: f64 },
}

impl Error for FrameLayoutError {
    fn kind(&self) -> ErrorKind {
        ErrorKind::InvalidReply
    }
}

impl Frame {
    /// Checks that the buffer matches the stated size and that scale and time are usable.
    pub fn check_layout(&self) -> Result<(), FrameLayoutError> {
        let t_s = self.t_s;
        if !t_s.is_finite() {
            return Err(FrameLayoutError::Time { t_s });
        }
        if self.width == 0 || self.height == 0 {
            return Err(FrameLayoutError::Empty {
                t_s,
                width: self.width,
                height: self.height,
            });
        }
        let expected = self.width as usize * self.height as usize;
        if self.pixels.len() != expected {
            return Err(FrameLayoutError::PixelCount {
                t_s,
                width: self.width,
                height: self.height,
                len: self.pixels.len(),
                expected,
            });
        }
        if !(self.mm_per_px.is_finite() && self.mm_per_px > 0.0) {
            return Err(FrameLayoutError::Scale {
                t_s,
                mm_per_px: self.mm_per_px,
            });
        }
        Ok(())
    }

    /// Area of one pixel in cm².
    pub fn pixel_area_cm2(&self) -> f64 {
        let cm = self.mm_per_px / 10.0;
        cm * cm
    }
}

/// A camera delivering timestamped grayscale frames.
pub trait Camera {
    type Error: Error;

    /// Captures (or waits for) the next frame. A frame that never came is an error of kind
    /// [`ErrorKind::Timeout`], so callers can skip it and go on.
    fn capture(&mut self) -> Result<Frame, Self::Error>;
    /// Frames per second.
    fn frame_rate_hz(&self) -> f64;
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(w: u32, h: u32, len: usize) -> Frame {
        Frame {
            t_s: 0.0,
            width: w,
            height: h,
            mm_per_px: 0.625,
            pixels: vec![0; len],
        }
    }

    #[test]
    fn layout_checks_catch_bad_buffers() {
        assert!(frame(4, 3, 12).check_layout().is_ok());
        assert!(matches!(
            frame(4, 3, 11).check_layout(),
            Err(FrameLayoutError::PixelCount { expected: 12, .. })
        ));
        assert!(matches!(
            frame(0, 3, 0).check_layout(),
            Err(FrameLayoutError::Empty { .. })
        ));
        let mut f = frame(2, 2, 4);
        f.mm_per_px = 0.0;
        assert!(matches!(
            f.check_layout(),
            Err(FrameLayoutError::Scale { .. })
        ));
        f.mm_per_px = 1.0;
        f.t_s = f64::NAN;
        assert!(matches!(
            f.check_layout(),
            Err(FrameLayoutError::Time { .. })
        ));
    }
}
