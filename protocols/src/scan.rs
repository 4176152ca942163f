//! Hysteresis scans over frequency: a_l(f), a_c(f) and the frequency f_t where they meet.
