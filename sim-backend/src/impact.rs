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

/// A solid sphere's moment of inertia over m·r², q = I/(m r²) = 2/5.
pub const SPHERE_INERTIA_FACTOR: f64 = 0.4;

/// One surface pair's Walton contact law (Walton & Braun 1986 as in Luding et al., PRE 58, 3416
/// (1998), eqs. 2–7): Coulomb friction coefficient `mu` and the tangential restitution `beta0`
/// of a sticking contact, β0 ∈ [−1, 1] (−1: smooth; +1: perfectly rough). Normal restitution
/// stays each impact's own (α of the plate, bead or wall).
///
/// DynamO's rough spheres (`DynNewtonian::RoughSpheresColl`, `runRoughWallCollision`) use the
/// constant tangential restitution e_t = −β with no Coulomb branch; this law is theirs in the
/// sticking regime.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Walton {
    pub mu: f64,
    pub beta0: f64,
}

impl Walton {
    /// The law of `mu` and `beta0`, or None if the surfaces are smooth (β0 = −1 or μ = 0: no
    /// tangential impulse at any impact).
    pub fn rough(mu: f64, beta0: f64) -> Option<Self> {
        (beta0 > -1.0 && mu > 0.0).then_some(Self { mu, beta0 })
    }

    /// 1 + β for an impact whose tangential slip speed at the contact point is `slip` and whose
    /// normal impulse per unit mass of the bead is `dv_normal`, when a tangential impulse
    /// `slip_to_dv`·(1 + β)·slip per unit mass of the bead reverses the slip to −β·slip: β0 while
    /// that impulse stays inside the Coulomb cone (sticking), else the β whose impulse is μ times
    /// the normal one (sliding; Luding et al. eq. 7, β = min[β0, −1 + μ(1 + e)(1 + 1/q)|v_n|/|v_t|]).
    #[inline]
    pub fn one_plus_beta(&self, slip: f64, dv_normal: f64, slip_to_dv: f64) -> f64 {
        let stick = 1.0 + self.beta0;
        if slip <= 0.0 {
            return stick;
        }
        stick.min(self.mu * dv_normal / (slip_to_dv * slip))
    }
}

/// Velocity and spin changes of a sphere (radius `r`, q = 2/5) at an impact on an immovable
/// surface with unit normal `n` (from the surface to the sphere's centre) that takes
/// `dv_normal` (≥ 0) per unit mass along n, under Walton's law `law`: the contact point's slip
/// g_t = (v − r ω × n)_t becomes −β g_t (Δv = −q/(1+q)·(1+β)·g_t, Δω = −(1/(q r)) n × Δv).
/// Returns (Δv, Δω), both zero for a contact without slip.
#[inline]
pub fn walton_on_surface(
    v: [f64; 3],
    w: [f64; 3],
    n: [f64; 3],
    r: f64,
    dv_normal: f64,
    law: &Walton,
) -> ([f64; 3], [f64; 3]) {
    let wn = cross(w, n);
    let g: [f64; 3] = std::array::from_fn(|k| v[k] - r * wn[k]);
    let gn = dot(g, n);
    let gt: [f64; 3] = std::array::from_fn(|k| g[k] - gn * n[k]);
    let slip = dot(gt, gt).sqrt();
    let k = SPHERE_INERTIA_FACTOR / (1.0 + SPHERE_INERTIA_FACTOR);
    let c = k * law.one_plus_beta(slip, dv_normal, k);
    let dv: [f64; 3] = std::array::from_fn(|i| -c * gt[i]);
    let t = cross(n, dv);
    let dw = std::array::from_fn(|i| -t[i] / (SPHERE_INERTIA_FACTOR * r));
    (dv, dw)
}

/// Velocity and spin changes of two equal spheres (radius `r`, q = 2/5) at a collision with unit
/// normal `n` from j to i whose normal impulse gives i `dv_normal` (≥ 0) per unit mass along n
/// (and j as much along −n), under Walton's law `law`: the contact point's relative slip
/// g_t = (v_i − v_j − r (ω_i + ω_j) × n)_t becomes −β g_t. Returns (Δv_i, Δω): j gets −Δv_i, both
/// spins change by the same Δω (equal and opposite impulses at one contact point, each at
/// lever arm r on opposite sides): momentum and angular momentum are conserved exactly.
#[inline]
pub fn walton_pair(
    [vi, vj]: [[f64; 3]; 2],
    [wi, wj]: [[f64; 3]; 2],
    n: [f64; 3],
    r: f64,
    dv_normal: f64,
    law: &Walton,
) -> ([f64; 3], [f64; 3]) {
    let ws = cross(std::array::from_fn(|k| wi[k] + wj[k]), n);
    let g: [f64; 3] = std::array::from_fn(|k| vi[k] - vj[k] - r * ws[k]);
    let gn = dot(g, n);
    let gt: [f64; 3] = std::array::from_fn(|k| g[k] - gn * n[k]);
    let slip = dot(gt, gt).sqrt();
    // Reduced mass m/2: Δv_i = −½·q/(1+q)·(1+β)·g_t (= −(1+β)/7·g_t for q = 2/5).
    let k = 0.5 * SPHERE_INERTIA_FACTOR / (1.0 + SPHERE_INERTIA_FACTOR);
    let c = k * law.one_plus_beta(slip, dv_normal, k);
    let dv: [f64; 3] = std::array::from_fn(|i| -c * gt[i]);
    let t = cross(n, dv);
    let dw = std::array::from_fn(|i| -t[i] / (SPHERE_INERTIA_FACTOR * r));
    (dv, dw)
}

/// A sphere (radius `r`) on a horizontal surface brought from sliding to rolling by friction:
/// the slip s = v_h − r (ω × ẑ)_h is taken out by the friction impulse −s/(1 + 1/q) at the
/// contact point, which keeps the angular momentum about it (so for any μ > 0 the sliding phase
/// ends at v' = v − (2/7)·s, rolling: ω'_x = −v'_y/r, ω'_y = v'_x/r); the spin about the vertical
/// is kept. Returns (v'_x, v'_y) and ω'.
#[inline]
pub fn roll_without_slipping(vh: [f64; 2], w: [f64; 3], r: f64) -> ([f64; 2], [f64; 3]) {
    let s = [vh[0] - r * w[1], vh[1] + r * w[0]];
    let k = SPHERE_INERTIA_FACTOR / (1.0 + SPHERE_INERTIA_FACTOR);
    let v = [vh[0] - k * s[0], vh[1] - k * s[1]];
    (v, rolling_spin(v, w[2], r))
}

/// The spin of a sphere rolling without slipping at horizontal velocity `vh` on a horizontal
/// surface, with spin `wz` about the vertical.
#[inline]
pub fn rolling_spin(vh: [f64; 2], wz: f64, r: f64) -> [f64; 3] {
    [-vh[1] / r, vh[0] / r, wz]
}

#[inline]
pub(crate) fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[inline]
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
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

    // ---- Walton's law ----

    const R: f64 = 0.795e-3;

    fn energy(v: &[[f64; 3]], w: &[[f64; 3]]) -> f64 {
        let sq = |a: &[f64; 3]| a.iter().map(|c| c * c).sum::<f64>();
        v.iter().map(|a| 0.5 * sq(a)).sum::<f64>()
            + w.iter()
                .map(|a| 0.5 * SPHERE_INERTIA_FACTOR * R * R * sq(a))
                .sum::<f64>()
    }

    #[test]
    fn an_oblique_impact_on_the_plate_matches_waltons_closed_form() {
        // A still sphere (ω = 0) hits the plate at (v_x, 0, −v_z), e = 0.95, μ = 0.2, β0 = 0.35.
        // Sticking when v_x/v_z ≤ 7μ(1 + e)/(2(1 + β0)) = 1.011: v_x' = v_x(1 − 2(1 + β0)/7),
        // ω_y' = 5(1 + β0)v_x/(7r), the contact slip v_x' − rω_y' = −β0·v_x. Sliding above it:
        // v_x' = v_x − μ(1 + e)v_z, ω_y' = 5μ(1 + e)v_z/(2r).
        let (e, mu, b0) = (0.95, 0.2, 0.35);
        let law = Walton::rough(mu, b0).unwrap();
        let n = [0.0, 0.0, 1.0];
        let vz = 1.0;
        for (vx, sticking) in [(0.3, true), (1.0, true), (1.05, false), (3.0, false)] {
            let (dv, dw) = walton_on_surface([vx, 0.0, -vz], [0.0; 3], n, R, (1.0 + e) * vz, &law);
            let (vx1, wy1) = if sticking {
                (
                    vx * (1.0 - 2.0 * (1.0 + b0) / 7.0),
                    5.0 * (1.0 + b0) * vx / (7.0 * R),
                )
            } else {
                (
                    vx - mu * (1.0 + e) * vz,
                    5.0 * mu * (1.0 + e) * vz / (2.0 * R),
                )
            };
            assert!(
                (vx + dv[0] - vx1).abs() < 1e-14,
                "v_x {vx}: {} vs {vx1}",
                vx + dv[0]
            );
            assert!(
                (dw[1] - wy1).abs() < 1e-9 * wy1,
                "ω_y {vx}: {} vs {wy1}",
                dw[1]
            );
            assert_eq!((dv[1], dv[2], dw[0], dw[2]), (0.0, 0.0, 0.0, 0.0));
            if sticking {
                let slip = vx + dv[0] - R * dw[1];
                assert!((slip + b0 * vx).abs() < 1e-14, "slip {slip}");
            }
        }
        // Smooth limits: no tangential impulse at all.
        assert!(Walton::rough(0.2, -1.0).is_none() && Walton::rough(0.0, 0.35).is_none());
    }

    #[test]
    fn sliding_to_rolling_keeps_the_angular_momentum_about_the_contact() {
        // A still sphere spinning at ω_y = ω0 ends rolling at (2/7)·r·ω0; in general at
        // v' = (5v + 2r(ω × ẑ))/7, and I·ω_y + m·r·v_x is the same before and after.
        let w0 = 120.0;
        let (v, w) = roll_without_slipping([0.0, 0.0], [0.0, w0, 3.0], R);
        assert!((v[0] - 2.0 / 7.0 * R * w0).abs() < 1e-15, "{v:?}");
        assert_eq!(v[1], 0.0);
        assert_eq!(w, [-v[1] / R, v[0] / R, 3.0]);
        let (v0, wx0) = ([0.05, -0.02], -40.0);
        let (v, w) = roll_without_slipping(v0, [wx0, w0, 0.0], R);
        let q = SPHERE_INERTIA_FACTOR;
        assert!((q * R * w0 + v0[0] - (q * R * w[1] + v[0])).abs() < 1e-15);
        assert!((q * R * wx0 - v0[1] - (q * R * w[0] - v[1])).abs() < 1e-15);
    }

    /// A full collision of two spheres at contact (i at +r·n, j at −r·n from the origin): the
    /// normal law (restitution e) and Walton's tangential law. Returns the velocities and spins
    /// after, the normal impulse per unit mass and the tangential one's size.
    #[allow(clippy::type_complexity)]
    fn collide_pair(
        v: [[f64; 3]; 2],
        w: [[f64; 3]; 2],
        n: [f64; 3],
        e: f64,
        law: &Walton,
    ) -> ([[f64; 3]; 2], [[f64; 3]; 2], f64, f64) {
        let gn = dot(std::array::from_fn(|k| v[0][k] - v[1][k]), n);
        let lambda = 0.5 * (1.0 + e) * (-gn).max(0.0);
        let (dv, dw) = walton_pair(v, w, n, R, lambda, law);
        let vi = std::array::from_fn(|k| v[0][k] + lambda * n[k] + dv[k]);
        let vj = std::array::from_fn(|k| v[1][k] - lambda * n[k] - dv[k]);
        let wi = std::array::from_fn(|k| w[0][k] + dw[k]);
        let wj = std::array::from_fn(|k| w[1][k] + dw[k]);
        (
            [vi, vj],
            [wi, wj],
            lambda,
            dv.iter().map(|c| c * c).sum::<f64>().sqrt(),
        )
    }

    fn angular_momentum(v: &[[f64; 3]; 2], w: &[[f64; 3]; 2], n: [f64; 3]) -> [f64; 3] {
        let arm = [n.map(|c| R * c), n.map(|c| -R * c)];
        std::array::from_fn(|k| {
            (0..2)
                .map(|b| cross(arm[b], v[b])[k] + SPHERE_INERTIA_FACTOR * R * R * w[b][k])
                .sum::<f64>()
        })
    }

    #[test]
    fn elastic_perfectly_rough_pair_conserves_energy_and_angular_momentum() {
        // e = 1, β0 = 1, μ large enough that the contact sticks: the collision is a reflection
        // of the contact point's relative velocity, energy and angular momentum are exact.
        let law = Walton::rough(1e6, 1.0).unwrap();
        let norm = (0.36f64 + 0.64 + 0.01).sqrt();
        let n = [0.6 / norm, 0.8 / norm, -0.1 / norm];
        let v = [[-0.3, -0.2, 0.1], [0.25, 0.4, -0.05]];
        let w = [[30.0, -10.0, 50.0], [-5.0, 80.0, 0.0]];
        let (v1, w1, _, _) = collide_pair(v, w, n, 1.0, &law);
        let (e0, e1) = (energy(&v, &w), energy(&v1, &w1));
        assert!((e1 - e0).abs() < 1e-14 * e0, "{e0} → {e1}");
        let (l0, l1) = (angular_momentum(&v, &w, n), angular_momentum(&v1, &w1, n));
        for k in 0..3 {
            assert!(
                (l1[k] - l0[k]).abs() < 1e-18,
                "L_{k}: {} → {}",
                l0[k],
                l1[k]
            );
        }
    }

    mod walton_properties {
        use super::*;
        use proptest::prelude::*;

        fn unit(a: [f64; 3]) -> Option<[f64; 3]> {
            let len = dot(a, a).sqrt();
            (len > 1e-3).then(|| a.map(|c| c / len))
        }

        proptest! {
            #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]
            #[test]
            fn random_pair_impacts_gain_no_energy_and_respect_coulomb(
                v in prop::array::uniform6(-1.0f64..1.0),
                w in prop::array::uniform6(-500.0f64..500.0),
                nv in prop::array::uniform3(-1.0f64..1.0),
                e in 0.0f64..=1.0,
                mu in 0.0f64..2.0,
                beta0 in -1.0f64..=1.0,
            ) {
                let Some(n) = unit(nv) else { return Ok(()) };
                let Some(law) = Walton::rough(mu, beta0) else { return Ok(()) };
                let v = [[v[0], v[1], v[2]], [v[3], v[4], v[5]]];
                let w = [[w[0], w[1], w[2]], [w[3], w[4], w[5]]];
                let (v1, w1, lambda, jt) = collide_pair(v, w, n, e, &law);
                let (e0, e1) = (energy(&v, &w), energy(&v1, &w1));
                prop_assert!(e1 <= e0 * (1.0 + 1e-13) + 1e-15, "energy {e0} → {e1}");
                prop_assert!(jt <= mu * lambda * (1.0 + 1e-12) + 1e-15, "|J_t| {jt} > μ·J_n {}", mu * lambda);
                // Momentum and angular momentum are exact whatever the law.
                let (l0, l1) = (angular_momentum(&v, &w, n), angular_momentum(&v1, &w1, n));
                for k in 0..3 {
                    prop_assert!((v1[0][k] + v1[1][k] - v[0][k] - v[1][k]).abs() < 1e-14);
                    prop_assert!((l1[k] - l0[k]).abs() < 1e-17, "L_{k} {} → {}", l0[k], l1[k]);
                }
            }

            #[test]
            fn random_surface_impacts_gain_no_energy_and_respect_coulomb(
                v in prop::array::uniform3(-1.0f64..1.0),
                w in prop::array::uniform3(-500.0f64..500.0),
                nv in prop::array::uniform3(-1.0f64..1.0),
                e in 0.0f64..=1.0,
                mu in 0.0f64..2.0,
                beta0 in -1.0f64..=1.0,
            ) {
                let Some(n) = unit(nv) else { return Ok(()) };
                let Some(law) = Walton::rough(mu, beta0) else { return Ok(()) };
                let un = dot(v, n);
                let dvn = (1.0 + e) * (-un).max(0.0);
                let (dv, dw) = walton_on_surface(v, w, n, R, dvn, &law);
                let v1: [f64; 3] = std::array::from_fn(|k| v[k] + dvn * n[k] + dv[k]);
                let w1: [f64; 3] = std::array::from_fn(|k| w[k] + dw[k]);
                let (e0, e1) = (energy(&[v], &[w]), energy(&[v1], &[w1]));
                prop_assert!(e1 <= e0 * (1.0 + 1e-13) + 1e-15, "energy {e0} → {e1}");
                let jt = dot(dv, dv).sqrt();
                prop_assert!(jt <= mu * dvn * (1.0 + 1e-12) + 1e-15, "|J_t| {jt} > μ·J_n {}", mu * dvn);
                // The tangential impulse is tangential.
                prop_assert!(dot(dv, n).abs() <= 1e-15 * (1.0 + jt));
            }
        }
    }
}
