//! Conservation, geometry and bookkeeping checks of the layer engine.

use super::*;

/// A small plate with `n` beads; restitutions and friction as given.
fn scene(n: usize, radius_cm: f64, alpha: f64) -> Scene {
    let mut s = Scene::default();
    s.plate.radius_cm = radius_cm;
    s.beads.count = Some(n);
    s.materials.alpha_bead = alpha;
    s.materials.alpha_plate = alpha;
    s.materials.alpha_wall = alpha;
    s
}

fn elastic_scene(n: usize, radius_cm: f64) -> Scene {
    let mut s = scene(n, radius_cm, 1.0);
    s.materials.plate_tangential_restitution = 1.0;
    s.materials.rolling_resistance_g = 0.0;
    s.roughness.rate_at_1g_hz = 0.0;
    s.roughness.tilt_rad = 0.0;
    s
}

/// Kicks every bead with a random velocity (state set directly: the test is inside the module).
fn heat(layer: &mut Layer, speed: f64, seed: u64) {
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let t = layer.now;
    for i in 0..layer.len() {
        let phi = rng.random_range(0.0..std::f64::consts::TAU);
        let up = speed * rng.random_range(0.2..1.0);
        let side = speed * rng.random_range(0.0..1.0);
        layer.kick(i, t, up, [side * phi.cos(), side * phi.sin()]);
    }
}

/// Σ ½|v − v_f ẑ|² + ½·q·r²·|ω|² over the beads at `t` (J/kg): the energy in the frame that
/// moves with the plate's surface under bead 0 (v_f = its vertical speed), where the plate,
/// infinitely massive, does no work at one instant but through the rocking mode's spread of
/// surface speeds, and that spread (the largest |s(x_k)·v_p − v_f| over the beads).
pub(super) fn surface_frame_energy(l: &Layer, t: f64) -> (f64, f64) {
    let (zp, vp) = l.drive.zv(t);
    let surface = |k: usize| l.surface_vz(l.pos_at(k, t)[0], l.vel_at(k, t)[0], zp, vp);
    let vf = surface(0);
    let q = crate::impact::SPHERE_INERTIA_FACTOR;
    let r2 = l.radius_m * l.radius_m;
    let e = (0..l.len())
        .map(|i| {
            let v = l.vel_at(i, t);
            let w = l.spin_at(i);
            0.5 * (v[0] * v[0] + v[1] * v[1] + (v[2] - vf) * (v[2] - vf))
                + 0.5 * q * r2 * (w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
        })
        .sum();
    let spread = (0..l.len())
        .map(|k| (surface(k) - vf).abs())
        .fold(0.0, f64::max);
    (e, spread)
}

/// Puts every bead in the cell of its position (after a test has set positions directly).
pub(super) fn rebuild_cells(layer: &mut Layer) {
    layer.cells.clear();
    for i in 0..layer.len() {
        let c = layer.cell_index(layer.kin[i].pos[0], layer.kin[i].pos[1]);
        layer.cell_of[i] = c as u32;
        layer.cells.insert(c, i as u32);
    }
}

#[test]
fn event_kinds_survive_the_calendars_three_bits() {
    // The calendar stores a kind as its discriminant in 3 bits and reads it back with
    // `from_bits`: every kind must come back as itself, and all eight values are kinds.
    let kinds = [
        EventKind::Plate,
        EventKind::Takeoff,
        EventKind::Wall,
        EventKind::Cell,
        EventKind::Pair,
        EventKind::Roll,
        EventKind::Kick,
        EventKind::PlateCheck,
    ];
    assert_eq!(kinds.len(), EventKind::COUNT);
    for (bits, k) in kinds.into_iter().enumerate() {
        assert_eq!(k as usize, bits);
        assert_eq!(EventKind::from_bits(k as u8), k);
        assert_eq!(
            EventKind::from_bits(k as u8 | 0xf8),
            k,
            "only the low 3 bits count"
        );
    }
}

#[test]
fn new_layer_is_asleep_and_costs_nothing() {
    let mut layer = Layer::new(&scene(500, 3.0, 0.9), 3);
    assert_eq!(layer.len(), 500);
    assert_eq!(layer.moving_count(), 0);
    layer.advance(100.0);
    assert_eq!(layer.events(), 0);
    assert!(layer.max_overlap_m() <= 0.0, "{}", layer.max_overlap_m());
}

#[test]
fn elastic_layer_on_still_plate_conserves_energy() {
    // All restitutions 1, no rolling resistance, plate still: Σ ½v² + g z is invariant. Each event
    // changes it only by round-off (~1e-16 relative); over the ~1e5 events here a relative drift
    // of 1e-10 would already be ~1000× round-off, so that is the tolerance.
    let mut layer = Layer::new(&elastic_scene(300, 2.5), 5);
    heat(&mut layer, 0.3, 7);
    let e0 = layer.specific_energy_sum();
    layer.advance(0.5);
    let e1 = layer.specific_energy_sum();
    assert!(layer.events() > 20_000, "{}", layer.events());
    let rel = (e1 - e0).abs() / e0;
    assert!(
        rel < 1e-10,
        "relative energy drift {rel:e} over {} events",
        layer.events()
    );
}

#[test]
fn pair_collision_conserves_momentum_and_dissipates_as_alpha_says() {
    // Two free beads meeting in the air, away from plate and wall, oblique impact.
    let mut s = scene(2, 2.0, 0.8);
    s.materials.tc_s = 0.0;
    let mut layer = Layer::new(&s, 1);
    let d = layer.diameter_m;
    layer.mode = vec![Mode::Free, Mode::Free];
    layer.moving = 2;
    layer.kin[0].pos = [-2.0 * d, 0.0, 0.02];
    layer.kin[1].pos = [2.0 * d, 0.3 * d, 0.02];
    layer.kin[0].vel = [0.5, 0.0, 0.0];
    layer.kin[1].vel = [-0.5, 0.0, 0.0];
    rebuild_cells(&mut layer);
    layer.resync();
    // Momentum and normal velocity before and after, a few ms later (no plate contact yet:
    // the beads fall 20 mm in ~64 ms).
    let p_before = [layer.vel_at(0, 0.0), layer.vel_at(1, 0.0)];
    layer.advance(0.01);
    assert!(layer.events() >= 1);
    let t = layer.now;
    let (v0, v1) = (layer.vel_at(0, t), layer.vel_at(1, t));
    for k in 0..3 {
        // Gravity acts on both alike; subtract it from the vertical component.
        let g_shift = if k == 2 { -2.0 * G * t } else { 0.0 };
        let before = p_before[0][k] + p_before[1][k] + g_shift;
        let after = v0[k] + v1[k];
        assert!(
            (after - before).abs() < 1e-14,
            "component {k}: {before} vs {after}"
        );
    }
    // Normal relative speed after = α × before: at contact Δy = 0.3 d, so n = (√0.91, 0.3, 0).
    let n = [0.91f64.sqrt(), 0.3, 0.0];
    let vn_before = (0.5 - -0.5) * n[0];
    let vn_after: f64 = (0..3).map(|k| (v0[k] - v1[k]) * n[k]).sum();
    assert!(
        (vn_after + 0.8 * vn_before).abs() < 1e-12,
        "{vn_after} vs {vn_before}"
    );
}

#[test]
fn hot_layer_keeps_geometry_within_tolerance() {
    // Vibrated at 2.5 g: many impacts, collisions and wall hits. Overlaps come only from
    // round-off in contact times (~1e-16 s × 1 m/s), so 1e-10 m (1e-7 d) is generous.
    let mut layer = Layer::new(&scene(400, 2.5, 0.9), 11);
    layer.set_drive(80.0, 2.5);
    for _ in 0..10 {
        layer.advance(0.05);
        assert!(
            layer.max_overlap_m() < 1e-10,
            "overlap {}",
            layer.max_overlap_m()
        );
        assert!(
            layer.max_plate_penetration_m() < 1e-10,
            "below plate {}",
            layer.max_plate_penetration_m()
        );
        assert!(
            layer.max_wall_excess_m() < 1e-12,
            "{}",
            layer.max_wall_excess_m()
        );
    }
    assert!(layer.events() > 5_000, "{}", layer.events());
    assert_eq!(layer.moving_count(), layer.len());
}

#[test]
fn quench_ends_with_every_bead_asleep() {
    let mut s = scene(400, 2.5, 0.9);
    s.quench.duration_s = 1.0;
    let mut layer = Layer::new(&s, 2);
    let report = layer.quench();
    assert!(
        report.all_asleep,
        "{report:?}, moving {}",
        layer.moving_count()
    );
    assert_eq!(layer.moving_count(), 0);
    let e = layer.events();
    layer.advance(10.0);
    assert_eq!(
        layer.events(),
        e,
        "an asleep layer with the drive off has no events"
    );
    assert!(layer.max_overlap_m() < 1e-10);
}

#[test]
fn same_seed_same_bits_and_clones_evolve_identically() {
    let s = scene(300, 2.2, 0.9);
    let run = |seed| {
        let mut l = Layer::new(&s, seed);
        l.set_drive(80.0, 1.5);
        l.advance(0.2);
        l
    };
    let (a, b) = (run(4), run(4));
    assert_eq!(a.positions_m(), b.positions_m());
    assert_eq!(a.events(), b.events());
    let mut c = a.clone();
    let mut a = a;
    a.advance(0.1);
    c.advance(0.1);
    assert_eq!(a.positions_m(), c.positions_m());
    assert_ne!(run(5).positions_m(), b.positions_m());
}

#[test]
fn perturbed_bead_wakes_and_settles_back_far_below_1g() {
    // At 0.1 g, below π(1−α)/(1+α) = 0.165 g where the period-1 bouncing orbit first exists
    // (α = 0.9), no bead can keep bouncing: the kicked bead and whatever it hits come to rest.
    let mut layer = Layer::new(&scene(300, 2.2, 0.9), 9);
    layer.set_drive(80.0, 0.1);
    assert_eq!(layer.moving_count(), 0);
    let i = layer.perturb_near(0.0, 0.0, 0.2).unwrap();
    assert!(layer.is_moving(i));
    layer.advance(5.0);
    assert_eq!(layer.moving_count(), 0);
}

#[test]
fn wall_time_survives_tiny_speeds() {
    // A bead slowed by thousands of chatter impacts (tangential restitution per impact) reaches
    // horizontal speeds of 1e-160 m/s: |v|² is then subnormal and b² underflows. The wall
    // time must stay in the future (it once came out ~ −1e157 s: an event in the past,
    // re-found forever).
    let mut layer = Layer::new(&scene(2, 2.0, 0.9), 1);
    layer.mode = vec![Mode::Free, Mode::Free];
    layer.moving = 2;
    let t = 0.1;
    layer.kin[0].t_loc = t;
    layer.kin[1].t_loc = t;
    let rw = layer.wall_radius_m;
    for (k, v) in [1e-160, 1e-155, 1e-100, 1e-20].into_iter().enumerate() {
        layer.kin[0].pos = [0.8 * rw, 0.0, 0.01];
        layer.kin[0].vel = [v, 0.02 * v, 0.0];
        if let Some(tw) = layer.wall_time(0, t) {
            assert!(tw >= t, "case {k}: wall time {tw} before now {t}");
        }
        // Outward-moving and inside: an exact root exists; when it is representable it must be
        // (0.2·R_w)/v up to rounding.
        if v >= 1e-100 {
            let tw = layer.wall_time(0, t).unwrap();
            let expect = (rw - 0.8 * rw) / v;
            assert!(((tw - t) / expect - 1.0).abs() < 1e-3, "case {k}: {tw}");
        }
    }
}

#[test]
fn stall_guard_stops_advance_and_leaves_a_consistent_layer() {
    // The hard safety net of `try_advance`, triggered on purpose with an absurdly low limit
    // (1 event per bead per second over 2,000 events) on a hot layer: it must stop early with
    // an error, keep the geometry and resume normally under the default guard.
    let mut layer = Layer::new(&scene(400, 2.5, 0.9), 11);
    layer.set_drive(80.0, 2.5);
    layer.set_stall_guard(2_000, 1.0);
    let err = layer.try_advance(0.2).unwrap_err();
    assert!(err.events >= 2_000, "{err:?}");
    assert!(
        layer.time_s() > 0.0 && layer.time_s() < 0.2,
        "{}",
        layer.time_s()
    );
    assert_eq!(layer.stall(), Some(&err));
    assert!(layer.max_overlap_m() < 1e-10);
    assert!(layer.max_plate_penetration_m() < 1e-10);
    layer.set_stall_guard(STALL_WINDOW_EVENTS, STALL_EVENTS_PER_BEAD_S);
    let t = layer.time_s();
    layer.try_advance(0.05).unwrap();
    assert!((layer.time_s() - (t + 0.05)).abs() < 1e-12);
    assert!(layer.max_overlap_m() < 1e-10);
}

#[test]
fn near_elastic_chatter_is_summed_and_settles() {
    // α_plate = 0.999 on a plate at Γ = 0.001, below π(1 − α)/(1 + α) = 0.0016 where bouncing
    // orbits first exist, so a kicked bead must come to rest. Its chatter from the kick's
    // 0.014 m/s up lasts 2u/(g(1 − α)) ≈ 2.9 s: ln(u0/u_s)/(1 − α) ≈ 5,500 hops down to
    // u_s = g·(1e-3 period)/2 = 6e-5 m/s, where hops get shorter than 1e-3 period, then
    // another ~6,900 (to the lock speed 6e-8 m/s) unsummed — and for α → 1 without end.
    // Summed over stretches of 1e-3 period (`plate_impact`), the tail costs about one event
    // per stretch: ~100 here.
    let mut s = scene(1, 1.0, 0.999);
    s.roughness.rate_at_1g_hz = 0.0;
    s.plate.rocking = 0.0;
    s.plate.harmonics.clear();
    let mut layer = Layer::new(&s, 1);
    layer.set_drive(80.0, 0.001);
    layer.perturb_near(0.0, 0.0, 0.02);
    layer.try_advance(5.0).unwrap();
    assert_eq!(layer.moving_count(), 0, "still moving after 5 s");
    assert!(layer.events() < 7_000, "{} events", layer.events());
    assert!(layer.max_plate_penetration_m() < 1e-10);
}

mod stress {
    use super::*;
    use proptest::prelude::*;

    /// Stall guard for the stress cases: 2e5 events at over 1e6 per bead per simulated second
    /// (3× the property's bound below at 150 Hz) fail the case within a fraction of a second
    /// instead of hanging the suite.
    const GUARD: (u64, f64) = (200_000, 1e6);

    /// One stress case: the scene, drive and kick of the property; checks after each of three
    /// 0.05 s steps; returns the events per bead per drive period.
    fn run_case(
        coverage: f64,
        gamma: f64,
        alpha: f64,
        freq: f64,
        rocking: f64,
        seed: u64,
    ) -> Result<f64, TestCaseError> {
        let mut s = Scene::default();
        s.plate.radius_cm = 1.2;
        s.plate.rocking = rocking;
        s.beads.coverage = coverage;
        s.materials.alpha_bead = alpha;
        s.materials.alpha_plate = alpha;
        s.materials.alpha_wall = alpha;
        let mut layer = Layer::new(&s, seed);
        layer.set_stall_guard(GUARD.0, GUARD.1);
        layer.set_drive(freq, gamma);
        layer.perturb_near(0.0, 0.0, 0.3);
        let steps = 3;
        let x_max: f64 = layer
            .plate_motion()
            .harmonics
            .iter()
            .map(|h| h.amplitude_m.abs())
            .sum();
        let d = layer.bead_diameter_m();
        let overlap_tol =
            1e-10 + (rocking * d * x_max / layer.plate_radius_m()).powi(2) / (2.0 * d);
        for _ in 0..steps {
            if let Err(e) = layer.try_advance(0.05) {
                return Err(TestCaseError::fail(e.to_string()));
            }
            for p in layer.positions_m() {
                prop_assert!(p.iter().all(|c| c.is_finite()));
            }
            // Tolerances: contact times are exact to round-off, so 1e-10 m (1e-7 d) is
            // generous for overlaps and penetration; the wall is a projection (1e-12 m). Plus,
            // for overlaps, the model's one approximation: two beads riding the plate meet
            // horizontally although their heights differ by up to rocking·d/R·X (X the plate's
            // amplitude), so neighbours that touched in 3-D can later stand up to
            // (rocking·d·X/R)²/(2d) closer than d — 1e-15 m on the small scene at 2 g, but up to
            // ~4e-8 m on these 1.2 cm plates at 30 Hz, 3 g, rocking 0.1.
            prop_assert!(
                layer.max_overlap_m() < overlap_tol,
                "overlap {} (tolerance {overlap_tol:e})",
                layer.max_overlap_m()
            );
            prop_assert!(layer.max_plate_penetration_m() < 1e-10);
            prop_assert!(layer.max_wall_excess_m() < 1e-12);
        }
        // No hang: events per bead per drive period stay bounded. Chatter costs at most one
        // plate event per 1e-3 period (shorter hops are summed, `plate_impact`), sustained
        // contacts one per 1e-2 period (`MIN_HOP_PERIODS`): 1000 for the plate, and as much again
        // allowed for collisions in a dense near-elastic layer; a Zeno sequence exceeds it by
        // orders of magnitude. Seen in 30,000 release-mode draws (examples/layer_stress_search.rs,
        // draw seeds 1–10): ≤ 110 for all but dense near-elastic draws, 554 at most (α = 0.9996,
        // coverage 0.85: hops that never lock).
        let per_bead_period =
            layer.events() as f64 / (layer.len() as f64 * 0.05 * steps as f64 * freq);
        prop_assert!(
            per_bead_period < 2000.0,
            "{per_bead_period} events per bead per period"
        );
        Ok(per_bead_period)
    }

    /// Draws that hang (or crawl) without the engine's contact rules (docs/physics.md), one per
    /// mechanism, as found with `cargo run --release -p shaker-sim --example
    /// layer_stress_search` (draw seeds 1–4): (coverage, Γ, α, f, rocking, seed).
    const HUNG: [(f64, f64, f64, f64, f64, u64); 7] = [
        // A free bead resting on a plate-riding one: ever shorter hops, effective restitution
        // α_plate (a Zeno sequence; `separate_from_plate_bead`).
        (
            0.6955686796549836,
            0.7521675078341559,
            0.6411291916710982,
            143.02305174371799,
            0.06208325783050264,
            235,
        ),
        // A bead sliding along the wall with a rounding-level normal speed: the same wall event
        // at the same time, forever (`wall`).
        (
            0.7778254703189157,
            2.457868826866074,
            0.5908480450054444,
            41.93971698472544,
            0.0069209027395441105,
            249,
        ),
        // A touching cluster of riding beads passing floor-level speeds around: millions of
        // events before rolling resistance stops them (`rolls_to_rest`).
        (
            0.8227081677209371,
            0.5174947903139338,
            0.7176031038622657,
            67.17998702794426,
            0.01468443302970357,
            556,
        ),
        // Riding beads jammed against the wall: endless collisions at one instant (`collide`,
        // jammed), and (next) the same with partners alternating along a chain.
        (
            0.8209115052858544,
            0.07695263165013233,
            0.5488023633016695,
            66.4912663797841,
            0.036065338283178976,
            391,
        ),
        (
            0.8418702139390802,
            0.38240425988277704,
            0.6639331239658567,
            47.35772021618942,
            0.06893477345811137,
            503,
        ),
        // α = 0.9997: unsummed chatter of ~10^4 hops per landing, and horizontal speeds of
        // 1e-160 m/s whose wall time came out in the past (`plate_impact`, `wall_time`).
        (
            0.7750799840404295,
            0.9823267105831697,
            0.9997108582362623,
            96.13392111200939,
            0.027117499351869936,
            237,
        ),
        // An impact at exactly the plate's speed while the plate falls away faster than g: the
        // gap opens quadratically, h' = 0, the same impact found again at once (`plate_impact`;
        // found with draw seed 1 while fixing the penetration below).
        (
            0.8208721671207584,
            1.6840362571774994,
            0.9091647035559205,
            37.576478839008146,
            0.09048301048069901,
            793,
        ),
    ];

    /// Draws that put beads up to 8e-8 m into a rocking plate (draw seeds 1 and 2): the plate
    /// searches took the amplitude factor s(x) at the start of a flight, and a riding bead's
    /// vertical speed lacked the rocking slope term (`next_plate_contact`, `surface_vz`).
    const PENETRATED: [(f64, f64, f64, f64, f64, u64); 4] = [
        (
            0.552829602271194,
            2.805463722498261,
            0.9009274867131039,
            38.63786179539672,
            0.07629778757342619,
            116,
        ),
        (
            0.7324052476323502,
            1.043826023812366,
            0.8827003992061735,
            39.63230488664532,
            0.06024279608000214,
            323,
        ),
        (
            0.4043150320692479,
            1.6690228862323613,
            0.5782419824556202,
            48.87511924917487,
            0.0777627801124094,
            93,
        ),
        // Not a bug: two riding neighbours 2e-10 m closer than d on a rocking plate, within the
        // horizontal-contact bound of 1e-9 m for this draw (draw seed 6; see `run_case`).
        (
            0.8268949776441721,
            1.3477034752630361,
            0.5540664328808264,
            38.36227291769063,
            0.05983111445210221,
            529,
        ),
    ];

    #[test]
    fn draws_that_failed_now_pass() {
        for (k, &(coverage, gamma, alpha, freq, rocking, seed)) in
            HUNG.iter().chain(&PENETRATED).enumerate()
        {
            if let Err(e) = run_case(coverage, gamma, alpha, freq, rocking, seed) {
                panic!("case {k}: {e}");
            }
        }
    }

    proptest! {
        // Modest cases (≤ 150 beads, 0.15 s): the suite's CPU budget is small; the point is the
        // spread of parameters, not duration (256 cases: ~2–5 s in the test profile).
        // Not pinned: every run draws new scenes, so CI keeps exploring the space (a failure is
        // saved by proptest under proptest-regressions/, with the case printed). That is safe
        // now: the six mechanisms that hung and the rocking-plate penetration were fixed, the
        // final engine passes 30,000 release-mode draws from these ranges (draw seeds 1–10 of
        // examples/layer_stress_search.rs), and the stall guard turns any new hang into a
        // failure within a fraction of a second rather than a stuck suite.
        #![proptest_config(ProptestConfig {
            cases: 256,
            ..ProptestConfig::default()
        })]
        #[test]
        fn random_scenes_stay_physical(
            coverage in 0.05f64..0.85,
            gamma in 0.0f64..3.0,
            alpha in 0.5f64..1.0,
            freq in 30.0f64..150.0,
            rocking in 0.0f64..0.1,
            seed in 0u64..1000,
        ) {
            run_case(coverage, gamma, alpha, freq, rocking, seed)?;
        }
    }
}

/// The long geometry check: ≥ 1e7 events of a 2 g gas on the small scene, then the same
/// tolerances as the short test. Run: `cargo test --release -p shaker-sim -- --ignored
/// ten_million_events`.
#[test]
#[ignore]
fn ten_million_events_keep_geometry() {
    let s = Scene::from_file(concat!(env!("CARGO_MANIFEST_DIR"), "/../scenes/small.toml")).unwrap();
    let mut layer = Layer::new(&s, 3);
    layer.set_drive(80.0, 2.0);
    let start = std::time::Instant::now();
    let mut worst = [0.0f64; 3];
    while layer.events() < 10_000_000 {
        layer.try_advance(1.0).unwrap();
        let now = [
            layer.max_overlap_m(),
            layer.max_plate_penetration_m(),
            layer.max_wall_excess_m(),
        ];
        for (w, x) in worst.iter_mut().zip(now) {
            *w = w.max(x);
        }
        assert!(now[0] < 1e-10, "overlap {}", now[0]);
        assert!(now[1] < 1e-10, "below plate {}", now[1]);
        assert!(now[2] < 1e-12, "wall {}", now[2]);
    }
    eprintln!(
        "{} events in {} s simulated, {} beads, {:.1} s wall; worst at the 1 s checks: overlap \
         {:e} m, plate penetration {:e} m, wall excess {:e} m",
        layer.events(),
        layer.time_s(),
        layer.len(),
        start.elapsed().as_secs_f64(),
        worst[0],
        worst[1],
        worst[2]
    );
}
