//! The lab camera on the instrument rig: the `[backend.camera]` GenICam camera, opened with the
//! instruments and stamped on their clock, and the phase detector's look at the layer through it.
//!
//! Frames carry rig time: seconds since the instruments were opened, on the host's monotonic
//! clock, the zero of the reconstructed accelerometer blocks ([`crate::rig::serial`]); the
//! camera's own timestamps are mapped onto it by [`FrameClock`]. A missed frame
//! (`ErrorKind::Timeout`) is tried once more; a second miss, a camera gone
//! (`ErrorKind::Disconnected`), or a frame that cannot be judged (dark, saturated, wrong pixel
//! format or scale) is an error, and the rig switches the drive off before it returns it
//! ([`camera_fault`] says so in the message). The driver needs the cargo feature `genicam`; a
//! build without it reads the config and says how to rebuild when the camera is to be opened.

use std::time::Instant;

use shaker_drivers::genicam::{CameraBackendConfig, FrameClock, GenicamCamera, GenicamError};
use shaker_drivers::{Camera, Error as _, ErrorKind, Frame};
use shaker_protocols::gas_detector::{GasRegion, PhaseConfig, PhaseDetector};
use shaker_protocols::rig::{Observation, RigError};

/// Where the rig's frames come from: the GenICam camera (or, in tests, a scripted source).
pub trait FrameSource: Send {
    /// The next checked frame (complete, Mono8, lit, at a plausible scale), or why not.
    fn capture(&mut self) -> Result<Frame, GenicamError>;
    /// Why the camera is disconnected, if it is.
    fn lost(&self) -> Option<&str> {
        None
    }
    /// What the camera reported when it was opened (vendor, model, region, rate).
    fn info_json(&self) -> serde_json::Value {
        serde_json::Value::Null
    }
}

impl FrameSource for GenicamCamera {
    fn capture(&mut self) -> Result<Frame, GenicamError> {
        Camera::capture(self)
    }
    fn lost(&self) -> Option<&str> {
        GenicamCamera::lost(self)
    }
    fn info_json(&self) -> serde_json::Value {
        serde_json::to_value(self.info()).unwrap_or(serde_json::Value::Null)
    }
}

/// The opened camera and what the phase detector needs to know about its frames.
pub struct LabCamera {
    cam: Box<dyn FrameSource>,
    frame_rate_hz: f64,
    plate_radius_mm: f64,
    /// Frames delivered so far.
    pub frames: u64,
    /// Frames missed and replaced by the next one.
    pub missed: u64,
}

impl LabCamera {
    /// Opens the configured camera; frame times count from `epoch` (the instruments' clock zero).
    pub fn open(cfg: &CameraBackendConfig, epoch: Instant) -> Result<Self, GenicamError> {
        let CameraBackendConfig::Genicam(g) = cfg;
        let cam = GenicamCamera::open_with_clock(g, FrameClock::new(epoch))?;
        Ok(Self::from_source(
            Box::new(cam),
            g.frame_rate_hz,
            g.plate_diameter_mm / 2.0,
        ))
    }

    /// Frames from `cam` at `frame_rate_hz`, of a plate of radius `plate_radius_mm`.
    pub fn from_source(
        cam: Box<dyn FrameSource>,
        frame_rate_hz: f64,
        plate_radius_mm: f64,
    ) -> Self {
        Self {
            cam,
            frame_rate_hz,
            plate_radius_mm,
            frames: 0,
            missed: 0,
        }
    }

    /// The next checked frame; one missed frame is replaced by the next.
    pub fn capture(&mut self) -> Result<Frame, GenicamError> {
        let f = match self.cam.capture() {
            Err(e) if e.kind() == ErrorKind::Timeout => {
                self.missed += 1;
                tracing::warn!(error = %e, "camera frame missed; taking the next one");
                self.cam.capture()
            }
            r => r,
        }?;
        self.frames += 1;
        Ok(f)
    }

    pub fn frame_rate_hz(&self) -> f64 {
        self.frame_rate_hz
    }

    /// Half the configured plate diameter (the plate centred in the image).
    pub fn plate_radius_mm(&self) -> f64 {
        self.plate_radius_mm
    }

    /// Why the camera is disconnected, if it is.
    pub fn lost(&self) -> Option<&str> {
        self.cam.lost()
    }

    /// What the camera reported when it was opened (vendor, model, region, rate).
    pub fn info_json(&self) -> serde_json::Value {
        self.cam.info_json()
    }
}

/// A camera failure as the rig's error, with what became of the drive (`off`).
pub fn camera_fault(e: &GenicamError, off: &str) -> RigError {
    let what = match e.kind() {
        ErrorKind::Disconnected => "camera lost mid-trial",
        ErrorKind::Timeout => "camera frames missed",
        _ => "camera frame unusable",
    };
    RigError::Instrument {
        kind: e.kind(),
        message: format!("{what}: {e}; {off}"),
    }
}

/// The phase detector on two frames one frame interval apart, as the protocols' observation
/// (as on the simulated rig: the detector's share of beads that moved, and the gas region's share
/// of the plate), and the region it found.
pub fn phase_observation(
    a: &Frame,
    b: &Frame,
    plate_radius_mm: f64,
) -> Result<(Observation, GasRegion), String> {
    let det = PhaseDetector::new(PhaseConfig {
        plate_radius_mm: Some(plate_radius_mm),
        frame_size_px: Some([a.width, a.height]),
        ..PhaseConfig::default()
    })
    .map_err(|e| e.to_string())?;
    let g = det.detect(a, b).map_err(|e| e.to_string())?;
    let plate_cm2 = std::f64::consts::PI * (plate_radius_mm / 10.0).powi(2);
    let o = Observation {
        t_s: b.t_s,
        moving_fraction: g.moving_fraction,
        gas_area_cm2: Some(g.area_cm2),
        all_asleep: g.area_cm2 == 0.0,
        // A camera cannot know that nothing will start by itself.
        settled: false,
        gas_cover_fraction: Some((g.area_cm2 / plate_cm2).min(1.0)),
        // No simulator behind the instruments.
        truth: None,
    };
    Ok((o, g))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(t_s: f64, px: impl Fn(u32, u32) -> u8) -> Frame {
        let (w, h) = (200u32, 200u32);
        Frame {
            t_s,
            width: w,
            height: h,
            mm_per_px: 1.0,
            pixels: (0..h)
                .flat_map(|y| (0..w).map(move |x| (x, y)))
                .map(|(x, y)| px(x, y))
                .collect(),
        }
    }

    /// Beads as bright 3 × 3 spots on a grey plate, every 6 px; `shift` moves those inside the
    /// square `moving` by 3 px.
    fn beads(t_s: f64, shift: u32, moving: (u32, u32)) -> Frame {
        frame(t_s, |x, y| {
            let inside = (moving.0..moving.1).contains(&x) && (moving.0..moving.1).contains(&y);
            let xs = if inside { x + shift } else { x };
            if xs % 6 < 3 && y % 6 < 3 { 220 } else { 60 }
        })
    }

    #[test]
    fn a_still_layer_has_no_gas_and_a_moving_patch_is_measured_in_cm2() {
        // 100 mm plate radius at 1 mm/px: the 200 px frame holds the plate.
        let still = phase_observation(&beads(0.0, 0, (0, 0)), &beads(0.5, 0, (0, 0)), 100.0);
        let (o, _) = still.unwrap();
        assert_eq!(o.gas_area_cm2, Some(0.0));
        assert!(o.all_asleep && !o.settled);
        // A 60 × 60 px patch (36 cm²) of moving beads in the middle.
        let (o, g) =
            phase_observation(&beads(0.0, 0, (70, 130)), &beads(0.5, 3, (70, 130)), 100.0).unwrap();
        assert!(
            (25.0..=45.0).contains(&g.area_cm2),
            "gas area {} cm² for a 36 cm² patch",
            g.area_cm2
        );
        assert_eq!(o.t_s, 0.5);
        let plate = std::f64::consts::PI * 100.0;
        assert_eq!(o.gas_cover_fraction, Some(g.area_cm2 / plate));
        assert_eq!(o.moving_fraction, g.moving_fraction);
        assert!(o.truth.is_none());
    }

    #[test]
    fn camera_faults_say_what_was_lost_and_what_the_drive_did() {
        let e = GenicamError::Disconnected {
            device: "127.0.0.1".into(),
            reason: "no answer to a register read".into(),
        };
        let r = camera_fault(&e, "drive switched off (confirmed after 3 ms)");
        let RigError::Instrument { kind, message } = r else {
            panic!("not an instrument error")
        };
        assert_eq!(kind, ErrorKind::Disconnected);
        assert!(message.starts_with("camera lost mid-trial: camera 127.0.0.1"));
        assert!(message.ends_with("drive switched off (confirmed after 3 ms)"));
    }
}
