//! The simulated shaker: amplifier → electrodynamic shaker → plate, with drift, noise, harmonics.
