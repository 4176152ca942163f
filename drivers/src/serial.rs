//! Real instruments over serial ports (SR830 lock-in, SCPI function generator, serial perturber).
