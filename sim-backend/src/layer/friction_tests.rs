//! Rotating, frictional beads (`layer::spin`, Walton's law of `crate::impact`) against their
//! oracles: the smooth limit, conservation at e = 1 and β0 = 1, Walton's closed form at one
//! plate impact, and rolling without slipping at the speed the contact's angular momentum fixes.

use super::scene::Friction;
use super::tests::{rebuild_cells, surface_frame_energy};
use super::*;
use crate::impact::SPHERE_INERTIA_FACTOR;

fn friction(mu: f64, beta0: f64) -> Friction {
    Friction {
        mu_bead: mu,
        beta0_bead: beta0,
        mu_plate: mu,
        beta0_plate: beta0,
        mu_wall: None,
        beta0_wall: None,
    }
}

fn small_scene(n: usize) -> Scene {
    let mut s = Scene::from_file(concat!(env!("CARGO_MANIFEST_DIR"), "/../scenes/small.toml"))
        .expect("scenes/small.toml");
    s.beads.count = Some(n);
    s
}

/// `n` beads of the small scene as a 2 g gas at 80 Hz for `dt` s (seed 3).
fn gas(s: &Scene, dt: f64) -> Layer {
    let mut l = Layer::new(s, 3);
    l.set_drive(80.0, 2.0);
    l.advance(dt);
    assert!(l.stall().is_none(), "{:?}", l.stall());
    l
}

/// Everything the trajectories are: event counts, and every bead's mode, position, velocity and
/// spin, to the bit.
fn state(l: &Layer) -> (EventCounts, Vec<(Mode, [u64; 9])>) {
    let bits = (0..l.len())
        .map(|i| {
            let (p, v, w) = (l.pos_at(i, l.now), l.vel_at(i, l.now), l.spin[i]);
            let mut b = [0u64; 9];
            for k in 0..3 {
                (b[k], b[3 + k], b[6 + k]) = (p[k].to_bits(), v[k].to_bits(), w[k].to_bits());
            }
            (l.mode[i], b)
        })
        .collect();
    (l.event_counts(), bits)
}

#[test]
fn smooth_limit_gives_the_smooth_engines_events() {
    // β0 = −1 is Walton's smooth sphere whatever μ: the same events and the same bits as a
    // scene without friction (and spins stay exactly zero). The rough layer, same seed, differs.
    let smooth = small_scene(600);
    let mut limit = smooth.clone();
    limit.friction = Some(friction(0.3, -1.0));
    let (a, b) = (gas(&smooth, 0.3), gas(&limit, 0.3));
    assert!(a.events() > 10_000, "{}", a.events());
    assert_eq!(state(&a), state(&b));
    let mut rough = smooth.clone();
    rough.friction = Some(friction(0.2, 0.35));
    let c = gas(&rough, 0.3);
    assert_ne!(state(&a).1, state(&c).1);
    assert!((0..c.len()).any(|i| c.spin[i] != [0.0; 3]));
}

/// FNV-1a over the bits of every bead's position and velocity.
fn fingerprint(l: &Layer) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for i in 0..l.len() {
        let (p, v) = (l.positions_m()[i], l.velocity_m_per_s(i));
        for x in p.iter().chain(&v) {
            for byte in x.to_bits().to_le_bytes() {
                h = (h ^ byte as u64).wrapping_mul(0x0100_0000_01b3);
            }
        }
    }
    h
}

#[test]
fn without_friction_the_engine_gives_the_smooth_engines_trajectories() {
    // scenes/small.toml as shipped (no `[friction]`), 2 g at 80 Hz for 0.5 s, seed 3: events
    // and the fingerprint of every position and velocity as the engine before rotating beads
    // gave them (`cargo run --release -p shaker-sim --example layer_fingerprint --
    // scenes/small.toml 3 80 2 0.5`, the same FNV-1a, on that engine). Any change to the smooth
    // trajectories, by a rough-bead code path or otherwise, shows here.
    let s = Scene::from_file(concat!(env!("CARGO_MANIFEST_DIR"), "/../scenes/small.toml"))
        .expect("scenes/small.toml");
    let l = gas(&s, 0.5);
    assert_eq!(
        (l.events(), fingerprint(&l)),
        (SMOOTH_EVENTS, SMOOTH_FINGERPRINT)
    );
}

const SMOOTH_EVENTS: u64 = 157_291;
const SMOOTH_FINGERPRINT: u64 = 0xb405_d0ea_0d18_a1d9;

/// One bead on an ideal plate (no rocking, harmonics, kicks or tilt) at 80 Hz and `gamma`,
/// plate restitution `alpha`, rolling resistance off, friction μ = 0.2, β0 = 0.35.
fn one_bead(alpha: f64, gamma: f64) -> Layer {
    let mut s = Scene::default();
    s.plate.radius_cm = 2.0;
    s.plate.rocking = 0.0;
    s.plate.harmonics.clear();
    s.beads.count = Some(1);
    s.materials.alpha_plate = alpha;
    s.materials.rolling_resistance_g = 0.0;
    s.roughness.rate_at_1g_hz = 0.0;
    s.roughness.tilt_rad = 0.0;
    s.friction = Some(friction(0.2, 0.35));
    let mut l = Layer::new(&s, 1);
    l.set_drive(80.0, gamma);
    l
}

/// Sets bead 0 free at `pos`, `vel`, spin `w` at the layer's time and predicts its events.
fn launch(l: &mut Layer, pos: [f64; 3], vel: [f64; 3], w: [f64; 3]) {
    l.mode[0] = Mode::Free;
    l.moving = 1;
    l.kin[0].pos = pos;
    l.kin[0].vel = vel;
    l.kin[0].t_loc = l.now;
    l.spin[0] = w;
    rebuild_cells(l);
    l.resync();
}

#[test]
fn one_oblique_plate_impact_follows_waltons_closed_form() {
    // A still bead meets the plate at relative velocity (v_x, 0, −1 m/s), α = 0.95, μ = 0.2,
    // β0 = 0.35 (sticking for v_x ≤ 7μ(1 + α)/(2(1 + β0)) = 1.011 m/s). Closed forms
    // (Luding et al. 1998, eqs. 2–7 for an immovable partner): sticking v_x' = v_x(1 − 2(1 +
    // β0)/7), ω_y' = 5(1 + β0)v_x/(7r); sliding v_x' = v_x − μ(1 + α)·1 m/s, ω_y' =
    // 5μ(1 + α)/(2r)·1 m/s; the vertical rebound is the smooth law's.
    let (alpha, mu, b0, vz) = (0.95, 0.2, 0.35, 1.0);
    for (vx, sticking) in [(0.3, true), (3.0, false)] {
        let mut l = one_bead(alpha, 0.5);
        let t = l.now;
        let (zp, vp) = l.drive.zv(t);
        let r = l.radius_m;
        l.mode[0] = Mode::Free;
        l.moving = 1;
        l.kin[0].pos = [0.0, 0.0, r + zp];
        l.kin[0].vel = [vx, 0.0, vp - vz];
        l.kin[0].t_loc = t;
        l.plate_impact(0, t);
        assert_eq!(l.mode[0], Mode::Free, "a 1 m/s impact does not lock");
        let (vx1, wy1) = if sticking {
            (
                vx * (1.0 - 2.0 * (1.0 + b0) / 7.0),
                5.0 * (1.0 + b0) * vx / (7.0 * r),
            )
        } else {
            (
                vx - mu * (1.0 + alpha) * vz,
                5.0 * mu * (1.0 + alpha) * vz / (2.0 * r),
            )
        };
        let (v, w) = (l.kin[0].vel, l.spin[0]);
        assert!((v[0] - vx1).abs() < 1e-14, "v_x {} vs {vx1}", v[0]);
        assert!((w[1] - wy1).abs() < 1e-12 * wy1, "ω_y {} vs {wy1}", w[1]);
        assert!((v[2] - (vp + alpha * vz)).abs() < 1e-14, "v_z {}", v[2]);
        assert_eq!((v[1], w[0], w[2]), (0.0, 0.0, 0.0));
    }
}

#[test]
fn a_spinning_bead_dropped_on_the_plate_ends_rolling_at_the_analytic_speed() {
    // Every horizontal force on the bead acts at its contact with the plate (impacts, the
    // sliding that ends on the plate; rolling resistance off), so I·ω_y + m·r·v_x is kept from
    // the drop to the end: rolling (ω_y = v_x/r) at v_x = (5·v0 + 2·r·ω0)/7 — for a bead
    // dropped without horizontal speed, 2/7 of r·ω0. α_plate = 0.6 at 0.3 g (below the
    // bouncing orbit's π(1 − α)/(1 + α) = 0.79 g): it bounces a few times, then rides.
    for (v0, w0) in [(0.0, 100.0), (-0.05, 100.0), (0.03, -20.0)] {
        let mut l = one_bead(0.6, 0.3);
        let r = l.radius_m;
        let (zp, _) = l.drive.zv(l.now);
        launch(
            &mut l,
            [0.0, 0.0, r + zp + 1e-3],
            [v0, 0.0, 0.0],
            [0.0, w0, 0.0],
        );
        let mut waited = 0.0;
        while l.mode[0] == Mode::Free && waited < 2.0 {
            l.advance(0.002);
            waited += 0.002;
        }
        assert_eq!(l.mode[0], Mode::Riding, "still free after {waited} s");
        let impacts = l.event_counts().plate;
        assert!(impacts >= 3, "{impacts} plate impacts");
        let expect = (5.0 * v0 + 2.0 * r * w0) / 7.0;
        let v = l.velocity_m_per_s(0);
        let w = l.spin_rad_per_s(0);
        assert!(
            (v[0] - expect).abs() < 1e-12 * (r * w0).abs(),
            "v_x {} vs {expect} ({impacts} impacts)",
            v[0]
        );
        assert_eq!(v[1], 0.0);
        assert!((w[1] * r - v[0]).abs() < 1e-15, "slip {}", v[0] - w[1] * r);
        // It keeps rolling at that speed (no rolling resistance).
        l.advance(0.05);
        assert!((l.velocity_m_per_s(0)[0] - expect).abs() < 1e-12 * (r * w0).abs());
    }
}

/// (energy, angular momentum) per unit mass.
type Invariants = (f64, [f64; 3]);

/// Per unit mass: energy ½v² + ½·q·r²·ω² (no gravity: both beads fall alike) and angular
/// momentum about the pair's centre of mass, of beads 0 and 1 at the layer's time.
fn pair_invariants(l: &Layer) -> Invariants {
    let t = l.now;
    let (p, v) = (
        [l.pos_at(0, t), l.pos_at(1, t)],
        [l.vel_at(0, t), l.vel_at(1, t)],
    );
    let w = [l.spin[0], l.spin[1]];
    let q = SPHERE_INERTIA_FACTOR * l.radius_m * l.radius_m;
    let mut e = 0.0;
    let mut lz = [0.0; 3];
    for b in 0..2 {
        let dp: [f64; 3] = std::array::from_fn(|k| p[b][k] - 0.5 * (p[0][k] + p[1][k]));
        let dv: [f64; 3] = std::array::from_fn(|k| v[b][k] - 0.5 * (v[0][k] + v[1][k]));
        e += 0.5
            * (0..3)
                .map(|k| dv[k] * dv[k] + q * w[b][k] * w[b][k])
                .sum::<f64>();
        let c = [
            dp[1] * dv[2] - dp[2] * dv[1],
            dp[2] * dv[0] - dp[0] * dv[2],
            dp[0] * dv[1] - dp[1] * dv[0],
        ];
        for k in 0..3 {
            lz[k] += c[k] + q * w[b][k];
        }
    }
    (e, lz)
}

/// Two spinning beads meeting obliquely in the air, friction `f`, bead restitution `alpha`:
/// the pair's invariants before and 10 ms later (one collision, no plate contact yet).
fn pair_in_the_air(f: Friction, alpha: f64) -> (Invariants, Invariants, u64) {
    let mut s = Scene::default();
    s.plate.radius_cm = 2.0;
    s.beads.count = Some(2);
    s.materials.alpha_bead = alpha;
    s.materials.tc_s = 0.0;
    s.friction = Some(f);
    let mut l = Layer::new(&s, 1);
    let d = l.diameter_m;
    l.mode = vec![Mode::Free, Mode::Free];
    l.moving = 2;
    l.kin[0].pos = [-2.0 * d, 0.0, 0.02];
    l.kin[1].pos = [2.0 * d, 0.3 * d, 0.02 + 0.2 * d];
    l.kin[0].vel = [0.5, 0.0, 0.0];
    l.kin[1].vel = [-0.5, 0.05, 0.0];
    l.spin[0] = [200.0, -50.0, 300.0];
    l.spin[1] = [-100.0, 400.0, 0.0];
    rebuild_cells(&mut l);
    l.resync();
    let before = pair_invariants(&l);
    l.advance(0.01);
    (before, pair_invariants(&l), l.event_counts().pair)
}

#[test]
fn elastic_perfectly_rough_beads_conserve_energy_and_angular_momentum() {
    // e = 1, β0 = 1 and μ so large that the contact sticks: the energy of relative motion and
    // spin and the angular momentum about the centre of mass are kept to rounding (~1e-16
    // relative per operation; 1e-13 leaves room for the dozens of operations of the flight
    // and the collision). At e = 0.93, μ = 0.2, β0 = 0.35 the energy falls and the angular
    // momentum is still exact (equal and opposite impulses at one point).
    let ((e0, l0), (e1, l1), pairs) = pair_in_the_air(friction(1e6, 1.0), 1.0);
    assert_eq!(pairs, 1);
    assert!((e1 - e0).abs() < 1e-13 * e0, "energy {e0} → {e1}");
    let scale = l0.iter().map(|c| c.abs()).fold(0.0, f64::max);
    for k in 0..3 {
        assert!(
            (l1[k] - l0[k]).abs() < 1e-13 * scale,
            "L_{k} {} → {}",
            l0[k],
            l1[k]
        );
    }
    let ((e0, l0), (e1, l1), pairs) = pair_in_the_air(friction(0.2, 0.35), 0.93);
    assert_eq!(pairs, 1);
    assert!(e1 < e0 * (1.0 - 1e-3), "energy {e0} → {e1}");
    for k in 0..3 {
        assert!(
            (l1[k] - l0[k]).abs() < 1e-13 * scale,
            "L_{k} {} → {}",
            l0[k],
            l1[k]
        );
    }
}

#[test]
fn elastic_perfectly_rough_layer_on_still_plate_conserves_energy_with_spin() {
    // As `tests::elastic_layer_on_still_plate_conserves_energy` with rough beads, plate and wall
    // (e = 1, β0 = 1, μ = 1e6: every contact sticks and reflects its slip): Σ ½v² + g·z +
    // ½·q·r²·ω² is invariant; locking is off (lock_hop_m = 0), since a bead that comes to ride
    // slides into rolling, which dissipates. Same tolerance as the smooth test.
    let mut s = Scene::default();
    s.plate.radius_cm = 2.5;
    s.beads.count = Some(300);
    s.materials.alpha_bead = 1.0;
    s.materials.alpha_plate = 1.0;
    s.materials.alpha_wall = 1.0;
    s.materials.plate_tangential_restitution = 1.0;
    s.materials.rolling_resistance_g = 0.0;
    s.materials.lock_hop_m = 0.0;
    s.roughness.rate_at_1g_hz = 0.0;
    s.roughness.tilt_rad = 0.0;
    s.friction = Some(friction(1e6, 1.0));
    let mut l = Layer::new(&s, 5);
    let mut rng = Pcg64Mcg::seed_from_u64(7);
    let t = l.now;
    for i in 0..l.len() {
        let phi = rng.random_range(0.0..std::f64::consts::TAU);
        let (up, side) = (
            0.3 * rng.random_range(0.2..1.0),
            0.3 * rng.random_range(0.0..1.0),
        );
        l.kick(i, t, up, [side * phi.cos(), side * phi.sin()]);
    }
    let e0 = l.specific_energy_with_spin_sum();
    l.advance(0.5);
    let e1 = l.specific_energy_with_spin_sum();
    assert!(l.events() > 20_000, "{}", l.events());
    assert!((0..l.len()).any(|i| l.spin[i] != [0.0; 3]), "no bead spins");
    let rel = (e1 - e0).abs() / e0;
    assert!(
        rel < 1e-10,
        "relative drift {rel:e} over {} events",
        l.events()
    );
}

#[test]
fn rough_gas_keeps_geometry_and_rolling_beads_do_not_slip() {
    // The small scene's beads as a rough 2 g gas (μ 0.2, β0 0.35): geometry within the smooth
    // engine's tolerances, no stall, and every bead on the plate rolls without slipping.
    let mut s = small_scene(800);
    s.friction = Some(friction(0.2, 0.35));
    let mut l = Layer::new(&s, 3);
    l.set_drive(80.0, 2.0);
    l.advance(0.5);
    assert!(l.stall().is_none(), "{:?}", l.stall());
    assert!(l.max_overlap_m() < 1e-10, "{}", l.max_overlap_m());
    assert!(
        l.max_plate_penetration_m() < 1e-10,
        "{}",
        l.max_plate_penetration_m()
    );
    assert!(l.max_wall_excess_m() < 1e-12, "{}", l.max_wall_excess_m());
    l.set_drive(80.0, 0.5);
    l.advance(0.5);
    let r = l.radius_m;
    let mut riding = 0;
    for i in 0..l.len() {
        if l.mode[i] == Mode::Riding {
            riding += 1;
            let (v, w) = (l.velocity_m_per_s(i), l.spin_rad_per_s(i));
            assert!((v[0] - r * w[1]).abs() < 1e-15 && (v[1] + r * w[0]).abs() < 1e-15);
        }
    }
    assert!(riding > 0);
}

/// The isolated bouncer's horizontal energy (a measurement, printed): one bead on the small
/// scene's plate without rocking, harmonics or kicks, at 80 Hz and `gamma`, kicked straight up
/// at 0.2 m/s, then `duration` s. Returns (mean ½|v_h|², mean ½·q·r²·|ω|², mean take-off energy
/// ½u² over the plate impacts (u the speed leaving the plate, in its frame), impacts).
fn bouncer(tilt: f64, rough: bool, gamma: f64, duration: f64) -> (f64, f64, f64, u64) {
    let mut s = small_scene(1);
    s.plate.rocking = 0.0;
    s.plate.harmonics.clear();
    s.roughness.rate_at_1g_hz = 0.0;
    s.roughness.tilt_rad = tilt;
    s.friction = rough.then(|| friction(0.2, 0.375));
    let mut l = Layer::new(&s, 2);
    l.set_drive(80.0, gamma);
    let t = l.now;
    l.kick(0, t, 0.2, [0.0, 0.0]);
    let dt = 1e-4;
    let steps = (duration / dt) as usize;
    let q = SPHERE_INERTIA_FACTOR * l.radius_m * l.radius_m;
    let (mut eh, mut er, mut eto, mut n) = (0.0, 0.0, 0.0, 0u64);
    let mut impacts = l.event_counts().plate;
    for _ in 0..steps {
        l.advance(dt);
        let v = l.velocity_m_per_s(0);
        let w = l.spin_rad_per_s(0);
        eh += 0.5 * (v[0] * v[0] + v[1] * v[1]);
        er += 0.5 * q * (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]);
        let now = l.event_counts().plate;
        if now > impacts && l.mode[0] == Mode::Free {
            // State just after the last impact: u = v_z − v_surface at that time.
            let tl = l.kin[0].t_loc;
            let (_, vp) = l.drive.zv(tl);
            let u = l.kin[0].vel[2] - vp;
            eto += 0.5 * u * u;
            n += 1;
        }
        impacts = now;
    }
    (
        eh / steps as f64,
        er / steps as f64,
        eto / n.max(1) as f64,
        n,
    )
}

/// Run: `cargo test --release -p shaker-sim --lib -- --ignored isolated_bouncer --nocapture`.
#[test]
#[ignore]
fn isolated_bouncer_horizontal_energy_with_and_without_tilt() {
    for gamma in [0.9, 2.0] {
        for rough in [false, true] {
            for tilt in [0.0, 0.05] {
                let (eh, er, eto, n) = bouncer(tilt, rough, gamma, 60.0);
                println!(
                    "gamma {gamma} rough {rough} tilt {tilt}: <½v_h²> {eh:.3e} J/kg, <½qr²ω²> \
                     {er:.3e}, <½u²> at take-off {eto:.3e} ({n} impacts sampled): ratio h/take-off \
                     {:.3}, (h+rot)/take-off {:.3}",
                    eh / eto,
                    (eh + er) / eto
                );
            }
        }
    }
}

mod rough_stress {
    use super::*;
    use proptest::prelude::*;

    /// As `tests::stress`: a random scene on a 1.2 cm plate with rough beads, plate and wall, one
    /// bead kicked, three 0.05 s steps; finite state, the smooth engine's geometry tolerances
    /// (with the horizontal-contact allowance), no stall (2e5 events at > 1e6 per bead per
    /// second fail the case), < 2000 events per bead per period.
    #[allow(clippy::too_many_arguments)]
    fn run_case(
        coverage: f64,
        gamma: f64,
        alpha: f64,
        freq: f64,
        rocking: f64,
        mu: f64,
        beta0: f64,
        seed: u64,
    ) -> Result<(), TestCaseError> {
        let mut s = Scene::default();
        s.plate.radius_cm = 1.2;
        s.plate.rocking = rocking;
        s.beads.coverage = coverage;
        s.materials.alpha_bead = alpha;
        s.materials.alpha_plate = alpha;
        s.materials.alpha_wall = alpha;
        s.friction = Some(friction(mu, beta0));
        let mut l = Layer::new(&s, seed);
        l.set_stall_guard(200_000, 1e6);
        l.set_drive(freq, gamma);
        l.perturb_near(0.0, 0.0, 0.3);
        let x_max: f64 = l
            .plate_motion()
            .harmonics
            .iter()
            .map(|h| h.amplitude_m.abs())
            .sum();
        let d = l.bead_diameter_m();
        let overlap_tol = 1e-10 + (rocking * d * x_max / l.plate_radius_m()).powi(2) / (2.0 * d);
        for _ in 0..3 {
            if let Err(e) = l.try_advance(0.05) {
                return Err(TestCaseError::fail(e.to_string()));
            }
            for i in 0..l.len() {
                let (p, w) = (l.pos_at(i, l.now), l.spin_at(i));
                prop_assert!(p.iter().chain(&w).all(|c| c.is_finite()));
            }
            prop_assert!(
                l.max_overlap_m() < overlap_tol,
                "overlap {}",
                l.max_overlap_m()
            );
            prop_assert!(l.max_plate_penetration_m() < 1e-10);
            prop_assert!(l.max_wall_excess_m() < 1e-12);
        }
        let per_bead_period = l.events() as f64 / (l.len() as f64 * 0.15 * freq);
        prop_assert!(
            per_bead_period < 2000.0,
            "{per_bead_period} events per bead per period"
        );
        Ok(())
    }

    proptest! {
        // 64 unpinned cases per run (~1–3 s in the test profile); `PROPTEST_CASES=N` for a
        // longer search.
        #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]
        #[test]
        fn random_rough_scenes_stay_physical(
            coverage in 0.05f64..0.85,
            gamma in 0.0f64..3.0,
            alpha in 0.5f64..1.0,
            freq in 30.0f64..150.0,
            rocking in 0.0f64..0.1,
            mu in 0.0f64..1.0,
            beta0 in -1.0f64..=1.0,
            seed in 0u64..1000,
        ) {
            run_case(coverage, gamma, alpha, freq, rocking, mu, beta0, seed)?;
        }
    }
}

/// Replays one `rough_stress` draw, `CASE=coverage,Γ,α,f,rocking,μ,β0,seed`, and prints what a
/// failure involves (a stall's next events and the beads in them, or the beads inside the
/// plate): `CASE=… cargo test --release -p shaker-sim --lib -- --ignored replay_rough_case
/// --nocapture`.
#[test]
#[ignore]
fn replay_rough_case() {
    let a: Vec<f64> = std::env::var("CASE")
        .expect("CASE=coverage,gamma,alpha,freq,rocking,mu,beta0,seed")
        .split(',')
        .map(|x| x.parse().expect("a number"))
        .collect();
    let mut s = Scene::default();
    s.plate.radius_cm = 1.2;
    s.plate.rocking = a[4];
    s.beads.coverage = a[0];
    s.materials.alpha_bead = a[2];
    s.materials.alpha_plate = a[2];
    s.materials.alpha_wall = a[2];
    s.friction = Some(friction(a[5], a[6]));
    let mut l = Layer::new(&s, a[7] as u64);
    l.set_stall_guard(200_000, 1e6);
    l.set_drive(a[3], a[1]);
    l.perturb_near(0.0, 0.0, 0.3);
    for _ in 0..3 {
        l.try_advance(0.05).ok();
        let pen = l.max_plate_penetration_m();
        if pen >= 1e-10 {
            for i in 0..l.len() {
                let p = l.pos_at(i, l.now);
                let s = l.rock(p[0]);
                let (zp, _) = l.drive.zv(l.now);
                let gap = p[2] - l.radius_m - s * zp;
                if gap < -1e-10 {
                    println!(
                        "pen {gap:e} bead {i}: mode {:?} pos {:?} vel {:?} spin {:?} t_loc {} last_coll {} search_from {} chatter_exit {}",
                        l.mode[i],
                        l.kin[i].pos,
                        l.kin[i].vel,
                        l.spin[i],
                        l.kin[i].t_loc,
                        l.last_coll[i],
                        l.search_from[i],
                        l.chatter_exit[i]
                    );
                }
            }
            panic!("penetration {pen:e} at {}", l.now);
        }
    }
    if let Err(e) = l.try_advance(0.15) {
        for x in &e.sample {
            println!("{x}");
        }
        let mut seen = std::collections::BTreeSet::new();
        for x in &e.sample {
            for tok in x.split_whitespace() {
                if let Some(v) = tok.strip_prefix("i=").or(tok.strip_prefix("j=")) {
                    seen.insert(v.parse::<usize>().unwrap_or(usize::MAX));
                }
            }
        }
        for i in seen.into_iter().filter(|&i| i < l.len()) {
            println!(
                "bead {i}: mode {:?} pos {:?} vel {:?} spin {:?} last_coll {} partner {}",
                l.mode[i], l.kin[i].pos, l.kin[i].vel, l.spin[i], l.last_coll[i], l.last_partner[i]
            );
        }
        panic!("{e}");
    }
}

/// A pair event with a bead on the plate (`collide`) against the oracle of issue 29: no contact
/// rule adds energy. At one instant the plate, infinitely massive, does no work in the frame of
/// its own vertical motion, so there Σ ½|v − v_p ẑ|² + ½·q·r²·|ω|² over the beads can only fall,
/// except for the floors (separation floor, stacking hop), which add at most their own speed,
/// and, on a rocking plate, for the spread of the surface's speeds under the beads.
mod pair_energy {
    use super::*;
    use proptest::prelude::*;

    /// One free bead (0) touching a bead on the plate (1), its centre `lift`·d above the higher
    /// of its own plate level and bead 1's centre, and a second bead on the plate (2) touching
    /// bead 0 on the far side (angle `spread` off the line, |spread| ≤ 2 so that it stays ≥ 65°
    /// from bead 1, which it cannot overlap; far away if `wedge` is false), bead 0 having just
    /// collided with bead 2 if `recent`. On a rocking plate (`rocking`) beads on the plate stand
    /// at different heights, so that bead 0 can be above one support and below the other.
    pub(super) struct Case {
        pub(super) gamma: f64,
        pub(super) freq: f64,
        pub(super) phase: f64,
        pub(super) alpha: f64,
        pub(super) mu: f64,
        pub(super) beta0: f64,
        pub(super) rocking: f64,
        pub(super) lift: f64,
        pub(super) phi: f64,
        pub(super) spread: f64,
        pub(super) wedge: bool,
        pub(super) recent: bool,
        pub(super) asleep: [bool; 2],
        pub(super) v0: [f64; 3],
        pub(super) w0: [f64; 3],
        pub(super) v1: [f64; 2],
        pub(super) v2: [f64; 2],
        pub(super) wz: [f64; 2],
        pub(super) wall: bool,
    }

    /// The layer of `c` at the instant of the pair event.
    pub(super) fn layer_of(c: &Case) -> (Layer, f64) {
        let mut s = Scene::default();
        s.plate.radius_cm = 1.2;
        s.plate.rocking = c.rocking;
        s.plate.harmonics.clear();
        s.beads.count = Some(3);
        s.materials.alpha_bead = c.alpha;
        s.materials.alpha_plate = c.alpha;
        s.materials.alpha_wall = c.alpha;
        s.roughness.rate_at_1g_hz = 0.0;
        s.friction = Some(friction(c.mu, c.beta0));
        let mut l = Layer::new(&s, 1);
        l.set_drive(c.freq, c.gamma);
        l.advance(c.phase / c.freq + 1.0);
        let t = l.now;
        let (zp, _) = l.drive.zv(t);
        let (r, d) = (l.radius_m, l.diameter_m);
        let level = |l: &Layer, x: f64| r + l.rock(x) * zp;
        // Bead 0 along `u` from bead 1 (at the wall's reach, bead 1 inside it, if `wall`).
        let u = if c.wall {
            [1.0, 0.0]
        } else {
            [c.phi.cos(), c.phi.sin()]
        };
        let mut x1 = if c.wall { l.wall_radius_m - d } else { 0.0 };
        let (mut p0, mut p1) = ([0.0; 3], [0.0; 3]);
        for _ in 0..3 {
            p1 = [x1, 0.0, level(&l, x1)];
            let z0 = p1[2].max(level(&l, p0[0])) + c.lift * d;
            let rho = (d * d - (z0 - p1[2]).powi(2)).sqrt();
            p0 = [p1[0] + rho * u[0], p1[1] + rho * u[1], z0];
            if c.wall {
                x1 += l.wall_radius_m - p0[0];
            }
        }
        let a = u[1].atan2(u[0]) + c.spread;
        let mut p2 = [p1[0] - 3.0 * d * u[0], p1[1] - 3.0 * d * u[1], 0.0];
        for _ in 0..3 {
            p2[2] = level(&l, p2[0]);
            if c.wedge {
                let rho = (d * d - (p0[2] - p2[2]).powi(2)).sqrt();
                p2 = [p0[0] + rho * a.cos(), p0[1] + rho * a.sin(), p2[2]];
            }
        }
        let pos = [p0, p1, p2];
        for (i, p) in pos.iter().enumerate() {
            l.kin[i].pos = *p;
            l.kin[i].t_loc = t;
            l.roll_t[i] = t;
            l.last_coll[i] = f64::NEG_INFINITY;
            l.last_partner[i] = u32::MAX;
            l.chatter_exit[i] = f64::NAN;
            l.search_from[i] = f64::NEG_INFINITY;
        }
        l.mode[0] = Mode::Free;
        for (k, b) in [1usize, 2].into_iter().enumerate() {
            if c.asleep[k] {
                l.mode[b] = Mode::Asleep;
                l.kin[b].vel = [0.0; 3];
            } else {
                l.mode[b] = Mode::Riding;
                let v = if k == 0 { c.v1 } else { c.v2 };
                l.kin[b].vel = [v[0], v[1], 0.0];
            }
            l.spin[b] = [0.0, 0.0, c.wz[k]];
        }
        // Approaching bead 1.
        let n: [f64; 3] = std::array::from_fn(|k| (p0[k] - p1[k]) / d);
        let v1 = l.vel_at(1, t);
        let mut v0 = c.v0;
        let vn: f64 = (0..3).map(|k| (v0[k] - v1[k]) * n[k]).sum();
        if vn >= 0.0 {
            for k in 0..3 {
                v0[k] -= 2.0 * vn * n[k];
            }
        }
        l.kin[0].vel = v0;
        l.spin[0] = c.w0;
        if c.recent {
            l.last_coll[0] = t;
            l.last_partner[0] = 2;
            l.last_coll[2] = t;
            l.last_partner[2] = 0;
        }
        l.moving = l.mode.iter().filter(|&&m| m != Mode::Asleep).count();
        rebuild_cells(&mut l);
        (l, t)
    }

    /// The energy before the pair event of `c` and after it, and the most its rules may add:
    /// the floors, at most the stacking hop of a vertical normal, h = ½(g + s·a_max)·window,
    /// on one bead; and the plate's rebounds of beads whose surface moves at Δ ≤ `spread`
    /// relative to the frame, each at most 2Δ|u| (½[(Δ − αu)² − (Δ + u)²] for an approach at
    /// u), at most 16 of them (two beads, 8 rounds), |u| ≤ the speed allowance.
    pub(super) fn pair_event(c: &Case) -> (f64, f64, f64) {
        let (mut l, t) = layer_of(c);
        let (before, spread) = surface_frame_energy(&l, t);
        l.collide(0, 1, t);
        let (after, _) = surface_frame_energy(&l, t);
        let s_max = 1.0 + l.scene.plate.rocking;
        let hop = 0.5
            * (crate::G + s_max * l.drive.a_max)
            * crate::layer::types::MIN_HOP_PERIODS
            * l.drive.period_s();
        let speed = (2.0 * before).sqrt() + hop + spread;
        (
            before,
            after,
            hop * (speed + 0.5 * hop) + 32.0 * spread * speed,
        )
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]
        #[test]
        fn pair_events_with_a_bead_on_the_plate_never_gain_energy(
            gamma in 0.1f64..0.99,
            freq in 30.0f64..150.0,
            phase in 0.0f64..1.0,
            alpha in 0.5f64..=1.0,
            mu in 0.0f64..1.0,
            beta0 in -1.0f64..=1.0,
            rocking in prop_oneof![Just(0.0), 0.0f64..0.1],
            lift_u in 0.0f64..1.0,
            phi in 0.0f64..std::f64::consts::TAU,
            spread_u in 0.0f64..1.0,
            spread_left in any::<bool>(),
            wedge in any::<bool>(),
            recent in any::<bool>(),
            asleep in any::<[bool; 2]>(),
            v0 in prop::array::uniform3(-1.0f64..1.0),
            w0 in prop::array::uniform3(-500.0f64..500.0),
            v1 in prop::array::uniform2(-0.2f64..0.2),
            v2 in prop::array::uniform2(-0.2f64..0.2),
            wz in prop::array::uniform2(-200.0f64..200.0),
            wall in any::<bool>(),
        ) {
            // At the wall bead 0's far side is outside: bead 2 stays inside, |a| > 1.7 (the
            // wall's reach is ~7 d: |a| > 94° keeps a bead touching bead 0 within it).
            let lo = if wall { 1.7 } else { 0.0 };
            let spread = (lo + spread_u * (2.0 - lo)) * if spread_left { 1.0 } else { -1.0 };
            // Lifts from 0 to d/2, most of them tiny (plate level: the wedges of the stalls).
            let c = Case {
                gamma, freq, phase, alpha, mu, beta0, rocking, lift: 0.5 * lift_u.powi(4), phi,
                spread, wedge, recent, asleep, v0, w0, v1, v2, wz, wall,
            };
            let (before, after, allowed) = pair_event(&c);
            prop_assert!(after.is_finite());
            // 1e-12: rounding of the sums.
            prop_assert!(
                after <= before * (1.0 + 1e-12) + allowed,
                "energy {before} -> {after} (ratio {}, allowed {allowed})", after / before
            );
        }
    }
}
