//! Adaptive Bayesian threshold searches for a_l and a_c.
