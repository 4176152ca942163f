//! The simulated rig that shaker is tested against, in virtual time.
//!
//! Two halves: the *simulated shaker* ([`shaker`]) — amplifier, electrodynamic shaker and plate as a
//! linear system with gain drift, noise, quantisation and harmonics, implementing the instrument
//! traits of `shaker-drivers` — and the *plate-and-bead physics*: the plate's motion ([`plate`]),
//! the paper's single bouncing bead ([`bead`]) and a whole event-driven bead layer ([`layer`]),
//! seen through a simulated camera ([`camera`]); every contact time is found by the guaranteed
//! first-root search of [`roots`]. Instrument emulators that speak real command sets
//! over pseudo-terminals live in [`emulator`]. Everything random takes a seed; the same seed gives
//! the same bits.

pub mod bead;
pub mod camera;
pub mod emulator;
pub mod impact;
pub mod layer;
pub mod plate;
pub mod roots;
pub mod shaker;

/// Standard gravity in m/s²; accelerations in g are multiples of this.
pub const G: f64 = 9.80665;
