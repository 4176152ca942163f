//! The rough-plate impact law (`roughness.tilt_rad`) against its small-angle statistics.

use super::*;

fn layer_with(tilt: f64, alpha: f64, kt: f64) -> Layer {
    let mut s = Scene::default();
    s.plate.radius_cm = 1.0;
    s.beads.count = Some(1);
    s.materials.alpha_plate = alpha;
    s.materials.plate_tangential_restitution = kt;
    s.roughness.tilt_rad = tilt;
    Layer::new(&s, 5)
}

#[test]
fn tilted_impact_scatters_sideways_with_the_small_angle_rms() {
    // A vertical impact at speed U on a surface whose normal is tilted by (tx, ty), tx,ty ~ N(0, θ²):
    // the horizontal velocity after it is (kt + α)·U·n_z·(n_x, n_y) ≈ (kt + α)·U·(tx, ty), so each
    // component has rms (kt + α)·U·θ up to O(θ²) = 0.25 % at θ = 0.05. With N = 20,000 draws the
    // rms estimate has a relative standard error 1/√(2N) = 0.5 %, so 3 % is > 5σ + the bias.
    let (theta, alpha, kt, u) = (0.05, 0.9, 0.98, 0.4);
    let mut layer = layer_with(theta, alpha, kt);
    let n = 20_000;
    let (mut sx, mut sy, mut sxx, mut syy) = (0.0, 0.0, 0.0, 0.0);
    for _ in 0..n {
        layer.kin[0].vel = [0.0, 0.0, -u];
        let up = layer.rough_impact(0, -u, alpha, theta, kt);
        // The vertical rebound is the flat law's.
        assert_eq!(up, alpha * u);
        let [vx, vy, _] = layer.kin[0].vel;
        sx += vx;
        sy += vy;
        sxx += vx * vx;
        syy += vy * vy;
    }
    let expect = (kt + alpha) * u * theta;
    for (s, ss) in [(sx, sxx), (sy, syy)] {
        let rms = (ss / n as f64).sqrt();
        assert!((rms / expect - 1.0).abs() < 0.03, "rms {rms} vs {expect}");
        // Mean zero: |mean| < 5 standard errors.
        let mean = s / n as f64;
        assert!(mean.abs() < 5.0 * expect / (n as f64).sqrt(), "mean {mean}");
    }
}

/// One bead on an ideal plate except for `tilt` (no kicks, rocking or harmonics), at 80 Hz and
/// 0.9 g, just kicked straight up at 0.2 m/s.
fn vertical_bounce_on(tilt: f64) -> Layer {
    let mut s = Scene::default();
    s.plate.radius_cm = 1.0;
    s.beads.count = Some(1);
    s.roughness.rate_at_1g_hz = 0.0;
    s.roughness.tilt_rad = tilt;
    s.plate.rocking = 0.0;
    s.plate.harmonics.clear();
    let mut layer = Layer::new(&s, 2);
    layer.set_drive(80.0, 0.9);
    let t = layer.now;
    layer.kick(0, t, 0.2, [0.0, 0.0]);
    layer
}

#[test]
fn flat_plate_keeps_a_vertical_bounce_vertical() {
    // tilt 0 is the ideal plate: a vertical drop stays vertical for ever, bit for bit.
    let mut layer = vertical_bounce_on(0.0);
    layer.advance(1.0);
    let v = layer.velocity_m_per_s(0);
    assert_eq!((v[0], v[1]), (0.0, 0.0));
}

#[test]
fn tilted_plate_sets_a_vertical_bounce_wandering() {
    // The kick alone is vertical; the first impact on the rough plate gives it a sideways speed.
    let mut layer = vertical_bounce_on(0.05);
    layer.advance(0.2);
    let v = layer.velocity_m_per_s(0);
    assert!(v[0].hypot(v[1]) > 0.0, "still vertical: {v:?}");
    assert!(layer.max_wall_excess_m() < 1e-12);
}
