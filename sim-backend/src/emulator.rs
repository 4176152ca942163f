//! Emulated instruments (SR830, SCPI function generator, serial perturber) on pseudo-terminals.
