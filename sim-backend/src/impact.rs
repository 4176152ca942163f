//! The impact law of a bead on the plate, and the chatter it leads to: the one place both the
//! single bead ([`crate::bead`]) and the bead layer ([`crate::layer`]) take them from.
//!
//! **The law** (the paper's): a bead arriving at velocity v on a plate moving at v_p leaves at
//! v' = (1 + α) v_p − α v, α the bead–plate restitution. In the plate's frame (u = v − v_p) that
//! is u' = −α u: the approach speed is reversed and scaled by α. The two forms are equal in exact
//! arithmetic but round differently, and each integrator keeps the form it holds its state in —
//! the fixed-step and brute-force reference beads lab-frame velocities ([`rebound_velocity`]),
//! the exact bead and the layer plate-frame speeds ([`rebound_relative`]) — so that no
//! integrator converts its state to apply the law (the conversion would round). On a locally
//! tilted surface (the layer's roughness) the normal part of the relative velocity follows the
//! law and the tangential part is scaled by the tangential restitution ([`tilted_rebound`]).
//!
//! **Chatter.** After an impact with outgoing plate-frame speed u, the bead feels the effective
//! gravity G(t) = g + a_p(t) in the plate frame, |G'| ≤ J (the plate's jerk bound). On a window
//! of length w after the impact, G ≥ g₋ = G(t) − J w > 0. Writing G = G_k + δ with |δ(σ)| ≤ Jσ
//! on the flight starting at s_k with speed u_k, the flight time satisfies
//! |τ − 2u_k/G_k| ≤ Jτ²/(3G_k) and the landing speed u_k' = ∫G − u_k ≤ u_k + (5/6)Jτ²; with
//! τ ≤ 2u_k/g₋ this gives u_k' ≤ u_k(1 + κu_k), κ = 10J/(3g₋²). So the speeds after impact fall at
//! least geometrically, u_k ≤ u βᵏ with β = α(1 + κu) < 1, and the infinitely many impacts end by
//! Δ₊ = 2u/(g₋(1 − β)). If Δ₊ ≤ w the bound is self-consistent and the chatter can be summed:
//! the bead locks at t + Δ₀, Δ₀ = 2u/(G(t)(1 − α)) (the geometric series at constant G), while
//! the true locking time lies in [t, t + Δ₊] ([`chatter_window`]). The locking time does not
//! propagate: the bead rides until the plate's acceleration reaches −g, a time fixed by the plate
//! alone and, because G > 0 on the window, after the window.

/// The bead's velocity after an impact: v' = (1 + α) v_p − α v (m/s), for a bead arriving at
/// `v_m_per_s` on a plate moving at `v_plate_m_per_s`, restitution `alpha`.
#[inline]
pub fn rebound_velocity(v_plate_m_per_s: f64, v_m_per_s: f64, alpha: f64) -> f64 {
    (1.0 + alpha) * v_plate_m_per_s - alpha * v_m_per_s
}

/// The same law in the plate's frame: the bead arriving at relative velocity `u_m_per_s` (< 0:
/// approaching) leaves at u' = −α u.
#[inline]
pub fn rebound_relative(u_m_per_s: f64, alpha: f64) -> f64 {
    -alpha * u_m_per_s
}

/// The law against a surface with unit normal `n`: the relative velocity `u`'s normal component
/// is reversed and scaled by `alpha`, its tangential part scaled by `tangential` (the tangential
/// restitution). `None` if `u` does not approach the surface (u·n ≥ 0: a graze, for which callers
/// use the flat law).
#[inline]
pub fn tilted_rebound(u: [f64; 3], n: [f64; 3], alpha: f64, tangential: f64) -> Option<[f64; 3]> {
    let un = u[0] * n[0] + u[1] * n[1] + u[2] * n[2];
    if un >= 0.0 {
        return None;
    }
    Some(std::array::from_fn(|k| {
        tangential * (u[k] - un * n[k]) - alpha * un * n[k]
    }))
}

/// A summable chatter: lock at +Δ₀, true lock time within +Δ₊, with the bound's g₋ and ρ.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Chatter {
    pub(crate) d0: f64,
    pub(crate) dplus: f64,
    pub(crate) gm: f64,
    pub(crate) rho: f64,
}

/// The chatter after an impact leaving at plate-frame speed `u` under effective gravity `g_eff`
/// = g + a_p (restitution `alpha`, |G'| ≤ `jerk_bound`), if the bound of the module docs proves
/// the whole infinite sequence ends within a window on which G stays positive: for window
/// factors c, w = c Δ₀, g₋ = g_eff − J w, κ = 10J/(3g₋²), β = α(1 + κu) < 1 and
/// Δ₊ = 2u/(g₋(1 − β)) ≤ w.
pub(crate) fn chatter_window(u: f64, g_eff: f64, alpha: f64, jerk_bound: f64) -> Option<Chatter> {
    if alpha >= 1.0 || g_eff <= 0.0 {
        return None;
    }
    let d0 = 2.0 * u / (g_eff * (1.0 - alpha));
    for c in [1.25, 1.5, 2.0, 3.0] {
        let w = c * d0;
        let gm = g_eff - jerk_bound * w;
        if gm <= 0.0 {
            continue;
        }
        let rho = 1.0 + 10.0 * jerk_bound * u / (3.0 * gm * gm);
        let beta = alpha * rho;
        if beta >= 1.0 {
            continue;
        }
        let dplus = 2.0 * u / (gm * (1.0 - beta));
        if dplus <= w {
            return Some(Chatter { d0, dplus, gm, rho });
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_forms_are_the_papers_law() {
        // v' = (1 + α) v_p − α v: a bead falling at 1 m/s onto a plate rising at 0.5 m/s with
        // α = 0.9 leaves at 1.9·0.5 + 0.9 = 1.85 m/s, i.e. 1.35 m/s relative to the plate.
        let (vp, v, alpha) = (0.5, -1.0, 0.9);
        assert!((rebound_velocity(vp, v, alpha) - 1.85).abs() < 1e-15);
        assert!((vp + rebound_relative(v - vp, alpha) - 1.85).abs() < 1e-15);
        // On a flat surface the tilted law is the flat one, the tangential part scaled.
        let out = tilted_rebound([0.2, 0.0, v - vp], [0.0, 0.0, 1.0], alpha, 0.5).unwrap();
        assert_eq!(out, [0.1, 0.0, rebound_relative(v - vp, alpha)]);
        // A bead that does not approach the surface has no impact.
        assert!(tilted_rebound([1.0, 0.0, 0.0], [0.6, 0.0, 0.8], alpha, 0.5).is_none());
    }

    #[test]
    fn a_tilted_impact_conserves_energy_when_elastic() {
        // α = 1 and no tangential loss: a reflection, |u'| = |u|.
        let norm = (1.0f64 + 0.04 + 0.01).sqrt();
        let n = [0.2 / norm, -0.1 / norm, 1.0 / norm];
        let u = [0.3, 0.1, -1.2];
        let out = tilted_rebound(u, n, 1.0, 1.0).unwrap();
        let e = |w: [f64; 3]| w.iter().map(|c| c * c).sum::<f64>();
        assert!((e(out) - e(u)).abs() < 1e-14, "{} vs {}", e(out), e(u));
    }

    #[test]
    fn chatter_window_brackets_the_constant_gravity_series() {
        // On a still plate (J = 0) the series ends exactly at Δ₀ = 2u/(g(1 − α)).
        let (u, g, alpha) = (0.01, crate::G, 0.5);
        let c = chatter_window(u, g, alpha, 0.0).unwrap();
        assert!((c.d0 - 2.0 * u / (g * (1.0 - alpha))).abs() < 1e-15);
        assert!((c.dplus - c.d0).abs() < 1e-15);
        // A jerk widens the bound; nothing is summed elastically or against a falling plate.
        let c = chatter_window(u, g, alpha, 50.0).unwrap();
        assert!(c.dplus > c.d0);
        assert!(chatter_window(u, g, 1.0, 0.0).is_none());
        assert!(chatter_window(u, -1.0, alpha, 0.0).is_none());
    }
}
