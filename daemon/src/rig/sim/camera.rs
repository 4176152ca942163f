//! The simulated camera on the simulated rig: frames of the layer as the lab's camera takes them.

use shaker_drivers::Frame;
use shaker_protocols::front_velocity::CameraRig;
use shaker_protocols::rig::RigError;
use shaker_sim::camera::{CameraConfig, SimCamera};

use super::SimRig;
use super::layer::SimLayer;
use super::plant::SimPlant;

impl<L: SimLayer, P: SimPlant> CameraRig for SimRig<L, P> {
    fn capture_frame(&mut self) -> Result<Frame, RigError> {
        if self.camera.is_none() {
            let cfg = CameraConfig {
                seed: self.seed ^ 0x00ca_3e7a,
                ..self.cfg.camera.clone()
            };
            let cam = SimCamera::new(cfg, self.layer.plate_radius_m())
                .map_err(|e| RigError::Simulation(format!("camera on the simulated layer: {e}")))?;
            self.camera = Some(cam);
        }
        // The rig's clock: the layer stands at the asked time, the shaker may be ahead.
        let t = self.t_s;
        let (pos, d) = (self.layer.positions_m(), self.layer.bead_diameter_m());
        match self.camera.as_mut() {
            Some(cam) => Ok(cam.render(t, pos, d)),
            None => Err(RigError::Unsupported {
                what: "a camera on this simulated layer",
            }),
        }
    }

    fn frame_rate_hz(&self) -> f64 {
        self.cfg.camera.frame_rate_hz
    }

    fn plate_radius_mm(&self) -> f64 {
        self.layer.plate_radius_m() * 1e3
    }

    fn set_frame_rate_hz(&mut self, fps: f64) -> Result<(), RigError> {
        if !(fps.is_finite() && fps > 0.0 && fps <= 60.0) {
            return Err(RigError::Simulation(format!(
                "camera frame rate {fps}: must be in (0, 60] frames/s"
            )));
        }
        if fps != self.cfg.camera.frame_rate_hz {
            self.cfg.camera.frame_rate_hz = fps;
            self.camera = None;
        }
        Ok(())
    }
}
