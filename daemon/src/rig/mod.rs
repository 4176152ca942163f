//! Rigs: the control loop joined to instruments or to the simulator, as protocols see them.
//!
//! A rig implements [`shaker_protocols::rig::Rig`]. [`sim::SimRig`] is the simulated rig: the
//! constant-amplitude loop ([`crate::control`]) drives the simulated shaker
//! ([`shaker_sim::shaker::SimShaker`]) in virtual time and the shaker's true plate motion drives
//! the bead layer; [`sim::SimRigFactory`] makes one per frequency for a scan.

pub mod sim;
