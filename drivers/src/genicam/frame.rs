//! What an opened GenICam camera hands back: a grabbed frame before any check, and the camera's
//! description of itself.

/// A frame as the camera delivered it, before the lighting and scale checks.
#[derive(Debug, Clone, PartialEq)]
pub struct GrabbedFrame {
    /// Rig time of the frame (s), from its device timestamp.
    pub t_s: f64,
    pub width: u32,
    pub height: u32,
    /// Row-major Mono8 pixels, `width * height` bytes.
    pub pixels: Vec<u8>,
    /// The camera's frame counter.
    pub frame_id: u64,
    /// The camera's timestamp (ns on its own clock; 0 if it has none).
    pub device_ns: u64,
}

/// What an opened camera reports about itself.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct CameraInfo {
    pub vendor: String,
    pub model: String,
    pub serial: String,
    /// (x, y, width, height) on the sensor, pixels.
    pub region: (u32, u32, u32, u32),
    pub frame_rate_hz: f64,
    pub exposure_us: Option<f64>,
    pub gain: Option<f64>,
}
