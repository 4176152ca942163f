//! Rigs: the control loop joined to instruments or to the simulator, as protocols see them.
//!
//! A rig implements [`shaker_protocols::rig::Rig`]. [`sim`] holds the simulated rigs: the
//! constant-amplitude loop (`shaker_control`) drives the simulated shaker in virtual time and
//! the shaker's true plate motion drives the bead layer; in the daemon the same rig runs on the
//! guarded simulated shaker. [`serial`] is the instrument rig on [`instruments`] (SR830
//! lock-in, function generator, perturber over serial ports, joined into one drive source,
//! accelerometer and perturber) and [`lab_camera`] (its GenICam camera). [`setpoint`] is the
//! set-point law every rig holds Γ with (start, ramp, hold, switch-off of the loop), and the
//! `[hold]` jobs with it.
//!
//! What every rig shares: [`limits`] (the daemon's limits, a drive outside them refused
//! before anything moves), [`errors`] (an instrument's error, or the guard's stop, as a rig
//! error), and [`switch_drive_off`] (the drive forced off at daemon start).

pub mod errors;
pub mod instruments;
pub mod lab_camera;
pub mod limits;
pub mod serial;
pub mod setpoint;
pub mod sim;

#[cfg(test)]
mod camera_fault_tests;
#[cfg(test)]
mod same_law_tests;

use crate::service::config::BackendConfig;

/// Forces the backend's drive off at daemon start. The simulated backend starts with its
/// output off (a new simulator per run); the serial backend opens its drive and switches it off.
pub fn switch_drive_off(backend: &BackendConfig) -> Result<(), String> {
    match backend {
        BackendConfig::Sim(_) => Ok(()),
        BackendConfig::Serial(s) => instruments::force_drive_off(s),
    }
}
