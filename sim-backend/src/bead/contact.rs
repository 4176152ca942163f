//! Guaranteed first-root finding for contact detection.
//!
//! An event-driven simulation must find the *first* time a gap function h(t) reaches zero; a
//! root finder that can jump over a short excursion below zero (a grazing impact) silently
//! changes the physics. [`first_root`] cannot: it uses a bound M on |h''| so that, from any point
//! t with h(t) = h and h'(t) = d,
//!
//! ```text
//! h(t + s) ≥ q(s) = h + d s − M s²/2      for s ≥ 0 (Taylor with remainder),
//! ```
//!
//! and q stays positive up to its first positive root s*. No root of h can lie in [t, t + s*), so
//! the search steps to t + s* (conservative advancement) and repeats. Near a simple root the
//! steps converge quadratically (s* agrees with the Newton step to O(h²)); once h(t) ≤ 0 the root
//! is bracketed and polished by safeguarded Newton/bisection to round-off.
//!
//! **The guarantee.** Every point skipped was proven root-free by the bound, so the returned time
//! is never later than the true first root (up to the rounding of one addition, ~1 ulp of t).
//! Tangency (grazing) is where conservative advancement slows down — to linear convergence
//! toward the touching point — so it is handled explicitly: when the next proven-safe step falls
//! below the time resolution (4 ulp of t) the point is reported as a contact, since there
//! h(t) ≤ |h'| δ + M δ²/2 with δ = 4 ulp(t): the gap is zero to the precision of the clock. After a
//! fixed budget of [`MAX_ADVANCE_STEPS`] steps (only reached for degenerate, higher-order
//! tangencies, where each step shrinks the distance to the touching point by a fixed factor) the
//! current point is also reported as a contact ([`RootKind::Budget`]): conservative — never after
//! a root — and the gap there is the last computed h, reported so that callers can tell.

/// Step budget for one search; see the module docs.
pub const MAX_ADVANCE_STEPS: u32 = 10_000;
/// Iteration budget of the bracketed polish (bisection alone needs < 1100 for any f64 bracket).
const MAX_POLISH_STEPS: u32 = 200;

/// How a root search ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RootKind {
    /// h changed sign; the root was polished to round-off.
    Crossing,
    /// h reached zero to the clock's resolution without a sign change: a grazing contact, or a
    /// simple root approached from above to round-off.
    Graze,
    /// The step budget ran out while approaching a degenerate tangency; the time is a point
    /// proven to be no later than any root, with gap `h`.
    Budget,
}

/// The result of [`find_first_root`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Root {
    /// The contact time.
    pub t: f64,
    /// The value of h at `t` (≈ 0).
    pub h: f64,
    /// The derivative of h at `t`.
    pub dh: f64,
    pub kind: RootKind,
    /// Evaluations of h used.
    pub evals: u32,
}

/// First t in [t0, t_max] with h(t) = 0, given h(t0) > 0, `h` returning (value, derivative) and
/// |h''| ≤ `h2_bound` on the interval. Never skips a root (grazing included); `None` if h stays
/// positive on the whole interval. See the module docs for the precise guarantee.
///
/// If h(t0) ≤ 0 but h'(t0) > 0, t0 is taken as a contact being left (round-off penetration right
/// after an impact) and the search looks past it; if h(t0) ≤ 0 and h'(t0) ≤ 0, t0 is returned.
pub fn first_root<F: Fn(f64) -> (f64, f64)>(
    h: F,
    t0: f64,
    t_max: f64,
    h2_bound: f64,
) -> Option<f64> {
    find_first_root(h, t0, t_max, h2_bound).map(|r| r.t)
}

/// `!(a >= b)` spelled out: true when a < b or either is NaN (NaN never counts as progress).
#[inline]
fn not_at_least(a: f64, b: f64) -> bool {
    a.is_nan() || b.is_nan() || a < b
}

/// `!(x > 0)`: zero, negative or NaN.
#[inline]
fn not_positive(x: f64) -> bool {
    x.is_nan() || x <= 0.0
}

/// First root of the lower bound q(s) = h + d s − M s²/2 for s > 0 (∞ if none), computed without
/// cancellation. For h ≤ 0 < d this is the *larger* root, the end of the region the bound
/// proves positive.
#[inline]
fn safe_step(h: f64, d: f64, m: f64) -> f64 {
    let disc = d * d + 2.0 * m * h;
    if disc < 0.0 {
        // Only possible for h < 0: the bound is negative everywhere; nothing is proven.
        return 0.0;
    }
    let root = disc.sqrt();
    if d <= 0.0 {
        let den = root - d;
        if den > 0.0 {
            2.0 * h / den
        } else {
            f64::INFINITY
        }
    } else if m > 0.0 {
        (d + root) / m
    } else if h >= 0.0 {
        f64::INFINITY
    } else {
        // M = 0, h < 0 < d: h is linear and positive after −h/d and forever.
        f64::INFINITY
    }
}

/// [`first_root`] with the details of how the search ended.
pub fn find_first_root<F: Fn(f64) -> (f64, f64)>(
    h: F,
    t0: f64,
    t_max: f64,
    h2_bound: f64,
) -> Option<Root> {
    let m = if h2_bound.is_finite() {
        h2_bound.abs()
    } else {
        f64::MAX
    };
    let (mut hv, mut d) = h(t0);
    let mut evals = 1u32;
    let mut t = t0;
    if not_positive(hv) {
        // Leaving a contact (h ≤ 0, h' > 0): skip the region the bound proves non-negative
        // beyond the round-off penetration, i.e. up to the larger root of q.
        let s = if d > 0.0 { safe_step(hv, d, m) } else { 0.0 };
        if not_positive(s) {
            return Some(Root {
                t: t0,
                h: hv,
                dh: d,
                kind: RootKind::Crossing,
                evals,
            });
        }
        if t_max - t < s {
            return None;
        }
        t += s;
        let (h1, d1) = h(t);
        evals += 1;
        hv = h1;
        d = d1;
        if not_positive(hv) {
            // The bound's root itself (only reachable by rounding): a contact at t.
            return Some(Root {
                t,
                h: hv,
                dh: d,
                kind: RootKind::Graze,
                evals,
            });
        }
    }
    for _ in 0..MAX_ADVANCE_STEPS {
        let s = safe_step(hv, d, m);
        if not_at_least(t_max - t, s) {
            // The bound proves h > 0 on [t, t_max].
            return None;
        }
        let t_next = t + s;
        let resolution = 4.0 * f64::EPSILON * t.abs().max(f64::MIN_POSITIVE);
        if s <= resolution {
            return Some(Root {
                t,
                h: hv,
                dh: d,
                kind: RootKind::Graze,
                evals,
            });
        }
        let (hn, dn) = h(t_next);
        evals += 1;
        if not_positive(hn) {
            let (root, hr, dr, e) = polish(&h, t, hv, t_next, hn, dn);
            return Some(Root {
                t: root,
                h: hr,
                dh: dr,
                kind: RootKind::Crossing,
                evals: evals + e,
            });
        }
        t = t_next;
        hv = hn;
        d = dn;
    }
    Some(Root {
        t,
        h: hv,
        dh: d,
        kind: RootKind::Budget,
        evals,
    })
}

/// Root in the bracket [a, b] with h(a) > 0 ≥ h(b): safeguarded Newton (the step is kept only if
/// it stays inside the current bracket and shrinks it fast enough), else bisection. Returns the
/// bracket end with the smaller |h|, its h, h' and the evaluations used.
fn polish<F: Fn(f64) -> (f64, f64)>(
    h: &F,
    mut a: f64,
    mut ha: f64,
    mut b: f64,
    mut hb: f64,
    mut db: f64,
) -> (f64, f64, f64, u32) {
    let mut evals = 0u32;
    let mut da = f64::NAN;
    let mut x = b;
    let (mut hx, mut dx) = (hb, db);
    let mut width_before = (b - a).abs();
    for _ in 0..MAX_POLISH_STEPS {
        if hx == 0.0 {
            return (x, hx, dx, evals);
        }
        let mut next = x - hx / dx;
        let inside = next > a.min(b) && next < a.max(b);
        if !inside || !next.is_finite() || (b - a).abs() > 0.5 * width_before {
            next = 0.5 * (a + b);
        }
        width_before = (b - a).abs();
        if next == a || next == b {
            break;
        }
        x = next;
        let (h1, d1) = h(x);
        evals += 1;
        hx = h1;
        dx = d1;
        if hx > 0.0 {
            a = x;
            ha = hx;
            da = dx;
        } else {
            b = x;
            hb = hx;
            db = dx;
        }
    }
    if ha.abs() < hb.abs() && da.is_finite() {
        (a, ha, da, evals)
    } else {
        (b, hb, db, evals)
    }
}

/// First contact time in [t0, t_max] of a ballistic point with a moving plate: the point is at
/// height `z0_m` with velocity `v0_m_per_s` at `t0` and falls with gravity `g` (m/s²), so the gap is
/// z0 + v0 τ − g τ²/2 − z_p(t) with τ = t − t0. The bound |gap''| ≤ g + max|z_p''| makes the search
/// guaranteed (see [`first_root`]).
pub fn first_plate_contact<P: crate::plate::PlateMotion + ?Sized>(
    plate: &P,
    t0: f64,
    z0_m: f64,
    v0_m_per_s: f64,
    g: f64,
    t_max: f64,
) -> Option<f64> {
    find_plate_contact(plate, t0, z0_m, v0_m_per_s, g, t_max).map(|r| r.t)
}

/// [`first_plate_contact`] with the details of the search.
pub fn find_plate_contact<P: crate::plate::PlateMotion + ?Sized>(
    plate: &P,
    t0: f64,
    z0_m: f64,
    v0_m_per_s: f64,
    g: f64,
    t_max: f64,
) -> Option<Root> {
    let gap = |t: f64| {
        let tau = t - t0;
        let p = plate.state(t);
        (
            z0_m + tau * (v0_m_per_s - 0.5 * g * tau) - p.z_m,
            v0_m_per_s - g * tau - p.v_m_per_s,
        )
    };
    find_first_root(gap, t0, t_max, g.abs() + plate.accel_bound_m_per_s2())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plate::{CosinePlate, PlateMotion};

    #[test]
    fn simple_root_of_a_parabola_to_round_off() {
        // h = 1 − t², root at 1; |h''| = 2.
        let r = find_first_root(|t| (1.0 - t * t, -2.0 * t), 0.0, 10.0, 2.0).unwrap();
        assert_eq!(r.kind, RootKind::Crossing);
        assert!((r.t - 1.0).abs() <= 2.0 * f64::EPSILON, "{}", r.t);
        // Quadratic convergence: a handful of evaluations, not hundreds.
        assert!(r.evals < 20, "{} evals", r.evals);
    }

    #[test]
    fn first_of_several_roots_is_found() {
        // sin has roots at kπ; from t0 = 0.5 the first is π, even with a loose bound M = 10.
        let r = first_root(|t: f64| (t.sin(), t.cos()), 0.5, 100.0, 10.0).unwrap();
        assert!((r - std::f64::consts::PI).abs() < 1e-14, "{r}");
    }

    #[test]
    fn no_root_before_t_max() {
        assert_eq!(
            first_root(|t| (1.0 - t * t, -2.0 * t), 0.0, 0.999, 2.0),
            None
        );
        // A parabola that stays positive forever.
        assert_eq!(first_root(|t| (1.0 + t * t, 2.0 * t), -5.0, 5.0, 2.0), None);
    }

    #[test]
    fn root_just_after_t0() {
        // Root at 1e-12 after t0 = 3.
        let t0 = 3.0;
        let root = t0 + 1e-12;
        let r = first_root(|t| (root - t, -1.0), t0, 4.0, 1.0).unwrap();
        assert!((r - root).abs() < 2.0 * f64::EPSILON * 4.0, "{r}");
    }

    #[test]
    fn root_exactly_at_t_max_is_found() {
        let r = first_root(|t| (2.0 - t, -1.0), 0.0, 2.0, 0.0).unwrap();
        assert_eq!(r, 2.0);
    }

    #[test]
    fn short_dip_below_zero_is_not_skipped() {
        // h = (t − 1)² − ε: dips below zero only on (1 − √ε, 1 + √ε). A Newton/secant search from
        // far away or a coarse grid (step ≥ 2√ε = 2e-6) would miss it.
        let eps = 1e-12;
        let r = find_first_root(
            |t| ((t - 1.0).powi(2) - eps, 2.0 * (t - 1.0)),
            0.0,
            5.0,
            2.0,
        )
        .unwrap();
        assert_ne!(r.kind, RootKind::Budget);
        assert!((r.t - (1.0 - 1e-6)).abs() < 1e-15, "{}", r.t);
        assert!(r.evals < 200, "{} evals", r.evals);
    }

    #[test]
    fn exact_tangency_is_reported_as_a_graze() {
        // h = (t − 1)² touches zero at t = 1 without crossing.
        let r = find_first_root(|t| ((t - 1.0).powi(2), 2.0 * (t - 1.0)), 0.0, 5.0, 2.0).unwrap();
        assert_ne!(r.kind, RootKind::Budget);
        assert!((r.t - 1.0).abs() < 1e-7, "{}", r.t);
        assert!(r.t <= 1.0, "never after the touching point");
        assert!(r.h < 1e-14);
        // Linear convergence at ratio 2 − √2 (bound tight): ~ 70 steps to the clock's resolution.
        assert!(r.evals < 200, "{} evals", r.evals);
    }

    #[test]
    fn near_miss_is_not_a_contact() {
        // h = (t − 1)² + 1e-9 never reaches zero: the search steps past the minimum.
        let r = find_first_root(
            |t| ((t - 1.0).powi(2) + 1e-9, 2.0 * (t - 1.0)),
            0.0,
            5.0,
            2.0,
        );
        assert_eq!(r, None);
    }

    #[test]
    fn loose_bound_still_finds_grazing_dip() {
        // Bound 1000× the true |h''|: slower, still never skips.
        let eps = 1e-10;
        let r = first_root(
            |t| ((t - 1.0).powi(2) - eps, 2.0 * (t - 1.0)),
            0.0,
            5.0,
            2000.0,
        )
        .unwrap();
        assert!((r - (1.0 - 1e-5)).abs() < 1e-13, "{r}");
    }

    #[test]
    fn leaving_a_contact_with_round_off_penetration() {
        // h(t0) = −1e-18 with h' > 0: a contact being left; the next root (of 1 − (t−1)²… here
        // h = t (2 − t) shifted) is found, not t0.
        let r = first_root(|t| (t * (2.0 - t) - 1e-18, 2.0 - 2.0 * t), 0.0, 10.0, 2.0).unwrap();
        assert!((r - 2.0).abs() < 1e-12, "{r}");
        // Approaching (h' ≤ 0) from a penetrated start: contact at t0.
        assert_eq!(
            first_root(|t| (-1e-18 - t, -1.0), 0.5, 10.0, 1.0),
            Some(0.5)
        );
    }

    #[test]
    fn ball_dropped_on_a_still_plate_hits_at_free_fall_time() {
        let plate = CosinePlate {
            amplitude_m: 0.0,
            freq_hz: 50.0,
        };
        let h0 = 0.01;
        let t = first_plate_contact(&plate, 0.0, h0, 0.0, crate::G, 10.0).unwrap();
        let exact = (2.0 * h0 / crate::G).sqrt();
        assert!((t - exact).abs() < 1e-15, "{t} vs {exact}");
    }

    #[test]
    fn ball_on_vibrating_plate_first_contact_matches_dense_scan() {
        // Independent check: scan the gap on a fine grid and bisect the first sign change.
        let plate = CosinePlate::from_accel_g(80.0, 3.0);
        let (z0, v0, g) = (plate.amplitude_m * 1.5, 0.05, crate::G);
        let gap = |t: f64| z0 + v0 * t - 0.5 * g * t * t - plate.position_m(t);
        let t = first_plate_contact(&plate, 0.0, z0, v0, g, 1.0).unwrap();
        let dt = 1e-6;
        let mut k = 1;
        while gap(k as f64 * dt) > 0.0 {
            k += 1;
        }
        let (mut a, mut b) = ((k - 1) as f64 * dt, k as f64 * dt);
        for _ in 0..100 {
            let m = 0.5 * (a + b);
            if gap(m) > 0.0 { a = m } else { b = m }
        }
        assert!((t - a).abs() < 1e-14, "{t} vs {a}");
    }
}
