//! The first contact of a ballistic bead with the moving plate, found by the guaranteed root
//! search of [`crate::roots`] (which the layer's bead–bead and bead–plate searches use too; the
//! two it names through this module are re-exported here).

use crate::roots::{Root, find_first_root};
pub use crate::roots::{find_first_root_local, first_root};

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
