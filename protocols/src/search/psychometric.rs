//! The psychometric model the searches assume, and the entropy arithmetic on it.

/// The logistic function 1 / (1 + e^(−z)).
pub(super) fn logistic(z: f64) -> f64 {
    1.0 / (1.0 + (-z).exp())
}

/// The psychometric model the searches assume: P(positive | Γ) = λ + (1 − 2λ)·logistic((Γ − θ)/w),
/// for threshold θ, width w > 0 and lapse λ (all in g but λ).
pub fn p_positive(accel_g: f64, threshold_g: f64, width_g: f64, lapse: f64) -> f64 {
    lapse + (1.0 - 2.0 * lapse) * logistic((accel_g - threshold_g) / width_g)
}

/// Σ m ln m over positive entries (the 0 ln 0 = 0 convention).
pub(super) fn sum_m_ln_m(m: impl Iterator<Item = f64>) -> f64 {
    m.filter(|&x| x > 0.0).map(|x| x * x.ln()).sum()
}
