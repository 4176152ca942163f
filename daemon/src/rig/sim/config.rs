//! Settings of the simulated rig.

use shaker_control::ControlConfig;
use shaker_protocols::steps::Limits;
use shaker_sim::camera::CameraConfig;
use shaker_sim::shaker::ShakerParams;

use crate::rig::limits::accel_capped;

/// Settings of a [`SimRig`].
#[derive(Debug, Clone)]
pub struct SimRigConfig {
    pub shaker: ShakerParams,
    /// The loop's settings (frequency and target are set per drive).
    pub control: ControlConfig,
    pub limits: Limits,
    /// Quenched snapshots per (frequency, quench) the trials cycle through (unless
    /// `pool_every_s` is set).
    pub snapshots: usize,
    /// A quench pool: every quench a branch of the rig's gas at the quench's Γ, run on for this
    /// long (s) since the last branch, then cooled (see the rig's module docs). None: snapshots.
    pub pool_every_s: Option<f64>,
    /// Perturbation position jitter, bead diameters.
    pub perturb_jitter_beads: f64,
    /// Longest free cooling after a simulated quench, s.
    pub max_cooling_s: f64,
    /// Smallest request that starts a new loop at once, g (see the module docs).
    pub loop_start_g: f64,
    /// The simulated camera (its noise seed is replaced by the rig's seed).
    pub camera: CameraConfig,
}

impl Default for SimRigConfig {
    fn default() -> Self {
        let control = ControlConfig::default();
        let limits = accel_capped(&Limits::lab(), control.max_target_g);
        Self {
            shaker: ShakerParams::default(),
            control,
            limits,
            snapshots: 2,
            pool_every_s: None,
            perturb_jitter_beads: 1.0,
            max_cooling_s: 60.0,
            loop_start_g: 0.4,
            camera: CameraConfig::default(),
        }
    }
}
