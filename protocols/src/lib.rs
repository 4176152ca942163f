//! Experiment protocols for the vibrated granular layer.
//!
//! A protocol is plain data: steps ([`steps`]) such as quench, set Γ, ramp, wait, perturb and
//! observe, read from files users write ([`file`]). On top of the steps sit the threshold searches
//! for a_l and a_c ([`search`]), the hysteresis scan over frequency ([`scan`]) and the
//! front-velocity measurement ([`front_velocity`], with the β fit of [`beta_fit`]), which find the
//! gaseous region in camera frames with the gas detector of [`gas_detector`]. On the simulator the
//! camera's trial decisions are checked against the ground truth ([`truth_check`]). Protocols run
//! against a [`rig::Rig`], which the daemon implements on real instruments or on the simulator.

pub mod beta_fit;
pub mod crystal;
pub mod file;
pub mod front_velocity;
pub mod gas_detector;
pub mod rig;
pub mod scan;
pub mod script;
pub mod search;
pub mod step_runner;
pub mod steps;
pub mod truth_check;
