//! GenICam cameras (GigE Vision, USB3 Vision) through Aravis.
//!
//! GenICam is what Basler, FLIR, Allied Vision and most lab machine-vision cameras speak; Aravis
//! (Debian's `libaravis-0.8`) implements GigE Vision and USB3 Vision over it. The driver,
//! [`GenicamCamera`], needs the cargo feature `genicam` (and the system library); without it the
//! same type exists but [`GenicamCamera::open`] says how to build it, so the default build needs
//! no system library. The configuration ([`config`]), the clock mapping ([`clock`]), the
//! lighting check ([`lighting`]), the plate-rim finder ([`rim`]) and what a camera hands back
//! ([`frame`]) are plain Rust and always built.

pub mod clock;
pub mod config;
pub mod error;
pub mod frame;
pub mod lighting;
pub mod rim;

#[cfg(feature = "genicam")]
mod device;
#[cfg(feature = "genicam")]
pub mod emulated;
#[cfg(feature = "genicam")]
pub mod fake_gv;

pub use clock::FrameClock;
pub use config::{
    CameraBackendConfig, GenicamConfig, GenicamConfigError, LightingLimits, Region, check_scale,
};
#[cfg(feature = "genicam")]
pub use device::GenicamCamera;
pub use error::GenicamError;
pub use frame::{CameraInfo, GrabbedFrame};
pub use lighting::{Brightness, LightingFault, check_lighting};
pub use rim::{PlateRim, RimError, find_plate_rim};

#[cfg(not(feature = "genicam"))]
mod unbuilt {
    use super::*;
    use crate::camera::{Camera, Frame};

    /// The GenICam camera in a build without the `genicam` feature: it cannot be opened, and
    /// [`GenicamCamera::open`] says how to get one that can.
    pub struct GenicamCamera {
        never: std::convert::Infallible,
    }

    impl GenicamCamera {
        pub fn open(cfg: &GenicamConfig) -> Result<Self, GenicamError> {
            cfg.validate()?;
            Err(GenicamError::NotBuilt {
                device: cfg.device.clone(),
            })
        }
        pub fn open_with_clock(cfg: &GenicamConfig, _: FrameClock) -> Result<Self, GenicamError> {
            Self::open(cfg)
        }
        pub fn config(&self) -> &GenicamConfig {
            match self.never {}
        }
        pub fn info(&self) -> &CameraInfo {
            match self.never {}
        }
        pub fn set_clock(&mut self, _: FrameClock) {
            match self.never {}
        }
        pub fn missed_frames(&self) -> u64 {
            match self.never {}
        }
        pub fn lost(&self) -> Option<&str> {
            match self.never {}
        }
        pub fn reconnect(&mut self) -> Result<(), GenicamError> {
            match self.never {}
        }
        pub fn grab(&mut self) -> Result<GrabbedFrame, GenicamError> {
            match self.never {}
        }
    }

    impl Camera for GenicamCamera {
        type Error = GenicamError;
        fn capture(&mut self) -> Result<Frame, GenicamError> {
            match self.never {}
        }
        fn frame_rate_hz(&self) -> f64 {
            match self.never {}
        }
    }
}
#[cfg(not(feature = "genicam"))]
pub use unbuilt::GenicamCamera;
