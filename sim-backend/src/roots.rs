//! Guaranteed first-root finding, for contact detection (a bead and the plate, two beads).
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
        // m > 0, h < 0: the bound is negative everywhere, nothing is proven. m < 0 (a convex
        // bound), h > 0: the bound never reaches zero.
        return if m > 0.0 { 0.0 } else { f64::INFINITY };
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
    } else {
        // m ≤ 0 < d: the bound only grows (for h < 0, past the round-off penetration).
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

/// Root in the bracket [a, b] with h(a) > 0 ≥ h(b): Newton from the bracket end (kept only if
/// it lands strictly inside the current bracket, and only while the bracket keeps shrinking by
/// half every two steps), else bisection; it stops when the Newton correction falls below the
/// float spacing. Returns the bracket end with the smaller |h|, its h, h′ and the evaluations used.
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
    let (mut x, mut hx, mut dx) = (b, hb, db);
    let mut widths = [f64::INFINITY, f64::INFINITY];
    for _ in 0..MAX_POLISH_STEPS {
        if hx == 0.0 {
            return (x, hx, dx, evals);
        }
        let width = (b - a).abs();
        let newton = x - hx / dx;
        if newton == x {
            // The Newton correction is below the float spacing: converged.
            break;
        }
        let stalled = width > 0.5 * widths[1];
        let inside = newton > a.min(b) && newton < a.max(b);
        let next = if inside && !stalled {
            newton
        } else {
            0.5 * (a + b)
        };
        widths = [width, widths[0]];
        if next == a || next == b || next == x {
            break;
        }
        x = next;
        let (h1, d1) = h(x);
        evals += 1;
        (hx, dx) = (h1, d1);
        if hx > 0.0 {
            (a, ha, da) = (x, hx, dx);
        } else {
            (b, hb, db) = (x, hx, dx);
        }
    }
    if ha.abs() < hb.abs() && da.is_finite() {
        (a, ha, da, evals)
    } else {
        (b, hb, db, evals)
    }
}

/// [`find_first_root`] with a sharper, *local* bound, for gaps whose second derivative is
/// known: `h` returns (h, h′, h″), |h‴| ≤ `h3_bound` and |h″| ≤ `h2_bound`. On a window
/// [t, t + S] the bound h″ ≥ max(h″(t) − J S, −M) gives the quadratic lower bound, so short
/// flights (chatter) are found in two or three evaluations instead of converging from the global
/// bound. The window adapts (it grows while the bound proves it root-free and shrinks to twice the
/// last step). `start`, if given, is (h, h′, h″) at t0, saving one evaluation. Same guarantee as
/// [`first_root`].
pub fn find_first_root_local<F: Fn(f64) -> (f64, f64, f64)>(
    h: F,
    t0: f64,
    start: Option<(f64, f64, f64)>,
    t_max: f64,
    h2_bound: f64,
    h3_bound: f64,
) -> Option<Root> {
    let m_global = if h2_bound.is_finite() {
        h2_bound.abs()
    } else {
        f64::MAX
    };
    let jb = if h3_bound.is_finite() {
        h3_bound.abs()
    } else {
        f64::MAX
    };
    let (mut hv, mut d, mut c) = start.unwrap_or_else(|| h(t0));
    let mut evals = u32::from(start.is_none());
    let mut t = t0;
    // The local bound on −h″ over [t, t + w].
    let m_local = |c: f64, w: f64| (jb * w - c).min(m_global);
    let mut window = {
        let s = safe_step(hv, d, m_global);
        if s.is_finite() && s > 0.0 {
            2.0 * s
        } else {
            t_max - t0
        }
    };
    if not_positive(hv) {
        if not_positive(d) {
            return Some(Root {
                t: t0,
                h: hv,
                dh: d,
                kind: RootKind::Crossing,
                evals,
            });
        }
        // Leaving a contact: prove the region past the round-off penetration root-free.
        let mut s = 0.0;
        for _ in 0..64 {
            let cand = safe_step(hv, d, m_local(c, window));
            if cand <= window {
                s = cand;
                break;
            }
            window *= 4.0;
            if window >= t_max - t {
                s = safe_step(hv, d, m_local(c, t_max - t));
                break;
            }
        }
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
        window = 2.0 * s;
        let (h1, d1, c1) = h(t);
        evals += 1;
        (hv, d, c) = (h1, d1, c1);
        if not_positive(hv) {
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
        let w = window.min(t_max - t).max(0.0);
        let s_local = safe_step(hv, d, m_local(c, w));
        // Either the bound's root lies in the window (a proven step), or the whole window is
        // proven root-free.
        let (s, grow) = if s_local <= w {
            (s_local, false)
        } else {
            (w, true)
        };
        if grow && w >= t_max - t {
            return None;
        }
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
        let t_next = t + s;
        let (hn, dn, cn) = h(t_next);
        evals += 1;
        if not_positive(hn) {
            let h2 = |x: f64| {
                let (a, b, _) = h(x);
                (a, b)
            };
            let (root, hr, dr, e) = polish(&h2, t, hv, t_next, hn, dn);
            return Some(Root {
                t: root,
                h: hr,
                dh: dr,
                kind: RootKind::Crossing,
                evals: evals + e,
            });
        }
        window = if grow { 4.0 * w } else { 2.0 * s };
        t = t_next;
        (hv, d, c) = (hn, dn, cn);
    }
    Some(Root {
        t,
        h: hv,
        dh: d,
        kind: RootKind::Budget,
        evals,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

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
    fn local_bound_variant_agrees_and_never_skips() {
        // sin: h″ = −sin, h‴ = −cos, bounds 1 and 1; roots at kπ.
        let f = |t: f64| (t.sin(), t.cos(), -t.sin());
        let r = find_first_root_local(f, 0.5, None, 100.0, 1.0, 1.0).unwrap();
        assert!((r.t - std::f64::consts::PI).abs() < 1e-14, "{}", r.t);
        // The short dip below zero.
        let eps = 1e-12;
        let g = |t: f64| ((t - 1.0).powi(2) - eps, 2.0 * (t - 1.0), 2.0);
        let r = find_first_root_local(g, 0.0, None, 5.0, 2.0, 0.0).unwrap();
        assert!((r.t - (1.0 - 1e-6)).abs() < 1e-15, "{}", r.t);
        let miss = |t: f64| ((t - 1.0).powi(2) + 1e-9, 2.0 * (t - 1.0), 2.0);
        assert_eq!(find_first_root_local(miss, 0.0, None, 5.0, 2.0, 0.0), None);
        // Leaving a contact with a short flight: h = u s − g s²/2 from h = 0, root at 2u/g.
        let (u, gg) = (1e-6, 9.8);
        let hop = |t: f64| (u * t - 0.5 * gg * t * t, u - gg * t, -gg);
        let r = find_first_root_local(hop, 0.0, None, 1.0, 20.0, 0.0).unwrap();
        assert!((r.t - 2.0 * u / gg).abs() < 1e-20, "{}", r.t);
        assert!(r.evals <= 4, "{} evals", r.evals);
    }
}
