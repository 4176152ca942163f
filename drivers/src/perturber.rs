//! The bead perturber: sets one bead (or a few) in motion to start a front.

use crate::error::Error;

/// Where and how hard to perturb the layer.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PerturbKick {
    /// Position on the plate in cm from the plate centre.
    pub x_cm: f64,
    pub y_cm: f64,
    /// Kick speed given to the nearest bead, in m/s.
    pub speed_m_per_s: f64,
}

/// A device that perturbs beads on the plate (a solenoid tapper, a bead dropper, ...).
pub trait Perturber {
    type Error: Error;

    /// Applies one perturbation.
    fn perturb(&mut self, kick: PerturbKick) -> Result<(), Self::Error>;
}
