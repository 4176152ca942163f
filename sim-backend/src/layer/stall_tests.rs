//! Regression tests built from the layer states of stalls seen in scans (positions and
//! velocities as logged, to the bit).
//!
//! The file is long because each test carries its logged state (tens of beads' positions,
//! velocities and spins as printed at the stall); the states are data, not code to share.

use super::collide::{nearest_separating, separating_velocity};
use super::tests::{rebuild_cells, surface_frame_energy};
use super::*;

/// The small scene with `n` beads.
fn small_scene(n: usize) -> Scene {
    let mut s = Scene::from_file(concat!(env!("CARGO_MANIFEST_DIR"), "/../scenes/small.toml"))
        .expect("scenes/small.toml");
    s.beads.count = Some(n);
    s
}

/// One bead's engine state, as logged (positions and velocities at the bead's local time).
struct Bead {
    mode: Mode,
    pos: [f64; 3],
    vel: [f64; 3],
    t_loc: f64,
    last_coll: f64,
    /// Index into the same list (u32::MAX: none).
    last_partner: u32,
    chatter_exit: f64,
    roll_t: f64,
    search_from: f64,
}

/// A layer holding exactly `beads` at time `t` on `plate`, with the random stream at
/// `rng_state`: the state the engine had (the event calendar is rebuilt, as at every plate
/// change).
fn layer_from_beads(
    scene: &Scene,
    plate: HarmonicPlate,
    t: f64,
    rng_state: u128,
    beads: &[Bead],
) -> Layer {
    let mut l = Layer::new(scene, 1);
    assert_eq!(l.len(), beads.len());
    l.now = t;
    for (i, b) in beads.iter().enumerate() {
        l.mode[i] = b.mode;
        l.kin[i].pos = b.pos;
        l.kin[i].vel = b.vel;
        l.kin[i].t_loc = b.t_loc;
        l.last_coll[i] = b.last_coll;
        l.last_partner[i] = b.last_partner;
        l.chatter_exit[i] = b.chatter_exit;
        l.roll_t[i] = b.roll_t;
        l.search_from[i] = b.search_from;
    }
    l.moving = l.mode.iter().filter(|&&m| m != Mode::Asleep).count();
    rebuild_cells(&mut l);
    l.rng = Pcg64Mcg::new(rng_state);
    // The beads' states are under this plate already (brought to `t` by `set_plate_motion`).
    l.drive = Drive::new(plate.clone());
    l.set_plate_motion(plate);
    l
}

/// The plate of the 140 Hz scan trial (the simulated shaker's waveform at Γ ≈ 0.98 g).
fn plate_140hz() -> HarmonicPlate {
    let h = |order, amplitude_m, phase_rad| Harmonic {
        order,
        amplitude_m,
        phase_rad,
    };
    HarmonicPlate {
        freq_hz: 140.0,
        harmonics: vec![
            h(1, 1.24027700244979e-5, 5.563252219757466),
            h(2, 4.450546349886423e-9, 1.6585508669995337),
            h(3, 1.4327185417646423e-10, 4.046553919621083),
        ],
    }
}

const RNG: u128 = 145523183713652218047162491088740288921;

#[test]
fn free_beads_wedged_at_the_wall_between_riding_ones_settle() {
    // From a 140 Hz hysteresis-scan trial on the small scene (replayed from the trial's state;
    // docs/physics.md, "the engine's contact rules"): free beads 5 and 10 hover on the plate
    // at the wall (gap ~5e-12 m, ~1e-6 m/s relative to it, the plate's acceleration near −g so
    // the chatter lock cannot take them), touching each other and riding neighbours 8 and 12.
    // Without the jam rule for beads on the plate (`on_plate_level`) every contact is a
    // free–riding one that gives the free bead the stacking hop floor sideways, and the
    // sequence runs ~1e-10 s per event: the stall guard stops it 3.4e-4 s later (1e6 events).
    // The 19 beads within 5 mm of bead 5, 0.3 ms before that stall.
    let beads = [
        Bead {
            mode: Mode::Asleep,
            pos: [-0.010802524480227019, -0.050373992345647996, 0.000795],
            vel: [0.0, 0.0, 0.0],
            t_loc: 89.07983780896573,
            last_coll: 89.07983780896573,
            last_partner: 12,
            chatter_exit: f64::NAN,
            roll_t: 89.07983780896573,
            search_from: f64::NEG_INFINITY,
        }, // 58
        Bead {
            mode: Mode::Free,
            pos: [
                -0.012164049922193365,
                -0.04627118763722105,
                0.0008096170737939597,
            ],
            vel: [
                0.020570174412322884,
                0.0026328661826167787,
                0.03609735090729089,
            ],
            t_loc: 89.07917261242427,
            last_coll: 89.07917261242427,
            last_partner: 15,
            chatter_exit: f64::NAN,
            roll_t: 85.37248604352192,
            search_from: f64::NEG_INFINITY,
        }, // 203
        Bead {
            mode: Mode::Asleep,
            pos: [
                -0.013439295775278356,
                -0.04736456143243527,
                0.0007899807505552649,
            ],
            vel: [0.0, 0.0, 0.0],
            t_loc: 89.05557294439882,
            last_coll: 89.05144547485979,
            last_partner: 6,
            chatter_exit: f64::NAN,
            roll_t: 89.05557294439882,
            search_from: f64::NEG_INFINITY,
        }, // 278
        Bead {
            mode: Mode::Asleep,
            pos: [
                -0.01842667201434417,
                -0.048844854216957036,
                0.000807162611904395,
            ],
            vel: [0.0, 0.0, 0.0],
            t_loc: 89.05004396661958,
            last_coll: 89.05004396661958,
            last_partner: 14,
            chatter_exit: f64::NAN,
            roll_t: 89.05004396661958,
            search_from: f64::NEG_INFINITY,
        }, // 282
        Bead {
            mode: Mode::Asleep,
            pos: [
                -0.010632825227690601,
                -0.04879285737806578,
                0.0008072089573622975,
            ],
            vel: [0.0, 0.0, 0.0],
            t_loc: 89.07870714978365,
            last_coll: 89.07731012312009,
            last_partner: 0,
            chatter_exit: f64::NAN,
            roll_t: 89.07870714978365,
            search_from: f64::NEG_INFINITY,
        }, // 308
        Bead {
            mode: Mode::Free,
            pos: [
                -0.015418897816023906,
                -0.04987604249672216,
                0.0008063491975437953,
            ],
            vel: [
                -3.731159320161646e-6,
                -2.1944647079869835e-5,
                -0.004148383120535169,
            ],
            t_loc: 89.079837808664,
            last_coll: 89.079837808664,
            last_partner: 10,
            chatter_exit: f64::NAN,
            roll_t: 89.07945315399171,
            search_from: f64::NEG_INFINITY,
        }, // 456
        Bead {
            mode: Mode::Asleep,
            pos: [
                -0.015028315146980137,
                -0.04723755779014996,
                0.0008072929454016663,
            ],
            vel: [0.0, 0.0, 0.0],
            t_loc: 89.07976651315279,
            last_coll: 89.07962207847507,
            last_partner: 11,
            chatter_exit: f64::NAN,
            roll_t: 89.07976651315279,
            search_from: f64::NEG_INFINITY,
        }, // 632
        Bead {
            mode: Mode::Asleep,
            pos: [
                -0.01416063640450931,
                -0.04590511618312406,
                0.0007839854880172729,
            ],
            vel: [0.0, 0.0, 0.0],
            t_loc: 89.05864299512267,
            last_coll: 89.05810249452372,
            last_partner: 6,
            chatter_exit: f64::NAN,
            roll_t: 89.05864299512267,
            search_from: f64::NEG_INFINITY,
        }, // 677
        Bead {
            mode: Mode::Asleep,
            pos: [
                -0.016930637512349724,
                -0.049383352847142896,
                0.0008072606211820472,
            ],
            vel: [0.0, 0.0, 0.0],
            t_loc: 89.07983780847825,
            last_coll: 89.07983780847825,
            last_partner: 11,
            chatter_exit: f64::NAN,
            roll_t: 89.07983780847825,
            search_from: f64::NEG_INFINITY,
        }, // 713
        Bead {
            mode: Mode::Asleep,
            pos: [
                -0.015604827366479754,
                -0.045226870746123866,
                0.0007934652385713384,
            ],
            vel: [0.0, 0.0, 0.0],
            t_loc: 89.05051504119,
            last_coll: 89.05004396661958,
            last_partner: 16,
            chatter_exit: f64::NAN,
            roll_t: 89.05051504119,
            search_from: f64::NEG_INFINITY,
        }, // 755
        Bead {
            mode: Mode::Free,
            pos: [
                -0.013892855243474729,
                -0.05032246613770816,
                0.0008063590861782606,
            ],
            vel: [
                -0.00010833241177277163,
                5.762660759142991e-6,
                -0.004151707570088659,
            ],
            t_loc: 89.07983780896573,
            last_coll: 89.07983780896573,
            last_partner: 12,
            chatter_exit: f64::NAN,
            roll_t: 89.07945315398624,
            search_from: f64::NEG_INFINITY,
        }, // 962
        Bead {
            mode: Mode::Asleep,
            pos: [
                -0.01649372313876455,
                -0.047854560568857424,
                0.000807282696873001,
            ],
            vel: [0.0, 0.0, 0.0],
            t_loc: 89.07983780847825,
            last_coll: 89.07983780847825,
            last_partner: 8,
            chatter_exit: f64::NAN,
            roll_t: 89.07983780847825,
            search_from: f64::NEG_INFINITY,
        }, // 998
        Bead {
            mode: Mode::Asleep,
            pos: [
                -0.012353925372650893,
                -0.050722209621190735,
                0.000807259854592358,
            ],
            vel: [0.0, 0.0, 0.0],
            t_loc: 89.07983780896573,
            last_coll: 89.07983780896573,
            last_partner: 0,
            chatter_exit: f64::NAN,
            roll_t: 89.07983780896573,
            search_from: f64::NEG_INFINITY,
        }, // 1112
        Bead {
            mode: Mode::Asleep,
            pos: [-0.019905613714281754, -0.04826104606883069, 0.000795],
            vel: [0.0, 0.0, 0.0],
            t_loc: 89.0719271248599,
            last_coll: 89.0719271248599,
            last_partner: 4294967295,
            chatter_exit: f64::NAN,
            roll_t: 89.0719271248599,
            search_from: f64::NEG_INFINITY,
        }, // 1129
        Bead {
            mode: Mode::Asleep,
            pos: [
                -0.01800540321751427,
                -0.04731167692753191,
                0.0008069133859588403,
            ],
            vel: [0.0, 0.0, 0.0],
            t_loc: 89.05004396661958,
            last_coll: 89.05004396661958,
            last_partner: 3,
            chatter_exit: f64::NAN,
            roll_t: 89.05004396661958,
            search_from: f64::NEG_INFINITY,
        }, // 1450
        Bead {
            mode: Mode::Free,
            pos: [
                -0.011917088087468712,
                -0.04784700485546219,
                0.0008065007339055783,
            ],
            vel: [
                0.00211975805728087,
                -0.004214794332649956,
                -0.0038541034872868886,
            ],
            t_loc: 89.07980570648984,
            last_coll: 89.07968417513108,
            last_partner: 4294967295,
            chatter_exit: f64::NAN,
            roll_t: 89.07917261242427,
            search_from: f64::NEG_INFINITY,
        }, // 1471
        Bead {
            mode: Mode::Asleep,
            pos: [
                -0.016785822500219805,
                -0.0462915186616269,
                0.0008004478845371803,
            ],
            vel: [0.0, 0.0, 0.0],
            t_loc: 89.05081351167274,
            last_coll: 89.05004396661958,
            last_partner: 14,
            chatter_exit: f64::NAN,
            roll_t: 89.05081351167274,
            search_from: f64::NEG_INFINITY,
        }, // 1786
        Bead {
            mode: Mode::Asleep,
            pos: [
                -0.014317629368187243,
                -0.048729173427663065,
                0.0008060180979985429,
            ],
            vel: [0.0, 0.0, 0.0],
            t_loc: 88.90971354140419,
            last_coll: 88.90967643806079,
            last_partner: 5,
            chatter_exit: f64::NAN,
            roll_t: 88.90971354140419,
            search_from: f64::NEG_INFINITY,
        }, // 1872
        Bead {
            mode: Mode::Riding,
            pos: [
                -0.01279149885272908,
                -0.04917566381126841,
                0.0008072847283141939,
            ],
            vel: [
                0.0020396530942332165,
                0.00022970359361449628,
                -0.0006761139074549064,
            ],
            t_loc: 89.07946082123865,
            last_coll: 89.07945315399813,
            last_partner: 10,
            chatter_exit: f64::NAN,
            roll_t: 89.07946082123865,
            search_from: f64::NEG_INFINITY,
        }, // 1977
    ];
    let mut l = layer_from_beads(
        &small_scene(beads.len()),
        plate_140hz(),
        89.07983781,
        RNG,
        &beads,
    );
    // 1e5 events with the default per-bead rate: a stall is found within 1e5 events, and
    // any physical sequence of 19 beads stays far below it (docs: < 2e5 per bead per s).
    l.set_stall_guard(100_000, STALL_EVENTS_PER_BEAD_S);
    l.try_advance(0.5).unwrap();
    assert!(l.max_overlap_m() < 1e-10, "overlap {}", l.max_overlap_m());
    assert!(l.max_plate_penetration_m() < 1e-10);
    assert!(l.max_wall_excess_m() < 1e-12);
    // The wedged beads and their neighbours come to rest and sleep (Γ < 1 here); bead 1, which
    // was in flight at 0.03 m/s, may keep hopping (bouncing orbits exist at Γ = 0.98 for
    // α_plate = 0.95, above π(1 − α)/(1 + α) ≈ 0.08).
    for k in (0..l.len()).filter(|&k| k != 1) {
        assert!(
            !l.is_moving(k),
            "bead {k} (mode {:?}) still moving",
            l.mode[k]
        );
    }
}

#[test]
fn free_bead_at_plate_level_is_not_pushed_sideways_by_the_stacking_floor() {
    // A stall's pump, in isolation: a free bead at plate level meets a riding bead
    // side by side (contact normal horizontal but for the rocking height difference), again
    // within the stacking window. The stacking floor is for a bead on top of a riding one;
    // along a horizontal normal the pair's relative acceleration is ~0, so it must not apply:
    // the pair separates at the speed the collision law gives. With the floor along |n_z| = 1
    // the free bead would leave at ½(g + s·a_max)·window ≈ 6.9e-4 m/s (140 Hz), 7× its approach
    // speed, every time.
    let mut s = small_scene(2);
    s.roughness.rate_at_1g_hz = 0.0;
    let mut l = Layer::new(&s, 1);
    l.set_drive(140.0, 0.98);
    let t = 1e-3;
    let d = l.diameter_m;
    let (x0, y0) = (-0.02, 0.0);
    for k in 0..2 {
        l.kin[k].t_loc = t;
        l.roll_t[k] = t;
        if l.mode[k] == Mode::Asleep {
            l.moving += 1;
        }
    }
    l.mode[0] = Mode::Riding;
    l.kin[0].pos = [x0, y0, 0.0];
    l.kin[0].vel = [0.0; 3];
    l.mode[1] = Mode::Free;
    let x1 = x0 + d;
    let (zp, vp) = l.drive.zv(t);
    let approach = 1e-4;
    l.kin[1].pos = [x1, y0, l.radius_m + l.rock(x1) * zp];
    l.kin[1].vel = [-approach, 0.0, l.surface_vz(x1, -approach, zp, vp)];
    // A repeat for the free bead (within the stacking window), but not a jam.
    l.last_coll[1] = t - 1e-7;
    rebuild_cells(&mut l);
    l.collide(0, 1, t);
    // A repeat within t_c is elastic (TC rule): the pair separates at the approach speed.
    let sep = l.vel_at(1, t)[0] - l.vel_at(0, t)[0];
    assert!(
        sep > 0.0 && sep < 1.01 * approach,
        "separation {sep:e} m/s for an approach of {approach:e} m/s"
    );
}

/// A free bead above asleep beads on the plate at 80 Hz: bead 0 is free at (x, y) from the
/// hollow's centre, `lift_m` above the height at which it touches the highest of `supports`
/// (x, y of each asleep bead from the centre), at rest relative to the plate but for the
/// horizontal velocity `v_h`; every other bead in `supports` is asleep on the plate.
fn free_bead_over_asleep_ones(
    supports: &[[f64; 2]],
    free_xy: [f64; 2],
    lift_m: f64,
    v_h: [f64; 2],
    gamma: f64,
    t0: f64,
) -> Layer {
    let mut s = small_scene(1 + supports.len());
    s.roughness.rate_at_1g_hz = 0.0;
    let mut l = Layer::new(&s, 1);
    l.set_drive(80.0, gamma);
    let (cx, cy) = (-0.02, 0.01);
    let r = l.radius_m;
    let d = l.diameter_m;
    l.now = t0;
    let (zp, vp) = l.drive.zv(t0);
    for (k, q) in supports.iter().enumerate() {
        let b = k + 1;
        l.mode[b] = Mode::Asleep;
        l.kin[b].pos = [cx + q[0], cy + q[1], r];
        l.kin[b].vel = [0.0; 3];
        l.kin[b].t_loc = t0;
    }
    let (x, y) = (cx + free_xy[0], cy + free_xy[1]);
    let touch = supports
        .iter()
        .map(|q| {
            let rho2 = (free_xy[0] - q[0]).powi(2) + (free_xy[1] - q[1]).powi(2);
            r + l.rock(cx + q[0]) * zp + (d * d - rho2).max(0.0).sqrt()
        })
        .fold(f64::NEG_INFINITY, f64::max);
    l.mode[0] = Mode::Free;
    l.kin[0].pos = [x, y, touch + lift_m];
    l.kin[0].vel = [v_h[0], v_h[1], l.surface_vz(x, v_h[0], zp, vp)];
    l.kin[0].t_loc = t0;
    l.moving = 1;
    rebuild_cells(&mut l);
    l.resync();
    l
}

#[test]
fn free_bead_held_between_two_asleep_beads_above_plate_level_settles() {
    // A stall of an 80 Hz scan (docs/physics.md, "the engine's contact rules"): a free bead
    // rested 3.3 µm above plate level between two asleep beads on the plate, almost
    // exactly 2d apart (2d − 7 nm) and each backed by a touching neighbour, so the three lay on a
    // line with the free bead's contact normals at |n_z| ≈ 2e-3. Each contact woke the support,
    // whose push into its backer the jam rule stopped, and the stacking floor along the nearly
    // horizontal normal sent the free bead straight into the other support, which it touched:
    // 1e6 events in 2.2e-4 s. Hand-built here: supports at ±ρ on a line, ρ = √(d² − δ²), backers
    // touching them further out, the free bead dropped 1 nm onto the supports at rest relative
    // to the plate, sliding 1e-5 m/s along the line and 1e-4 m/s across it (as bead 1974 did),
    // at 80 Hz, Γ = 0.87, at two plate phases and two heights δ. Without `held_between` every
    // case stalls within 7e-4 s under the guard below (1e5 events in 1.4e-4 to 6.9e-4 s).
    let d = small_scene(1).bead_diameter_m();
    for (delta, t0) in [(3.3e-6f64, 0.0), (3.3e-6, 0.004), (1.6e-6, 0.0)] {
        let rho = (d * d - delta * delta).sqrt();
        let supports = [[-rho, 0.0], [rho, 0.0], [-rho - d, 0.0], [rho + d, 0.0]];
        let mut l =
            free_bead_over_asleep_ones(&supports, [3e-10, 0.0], 1e-9, [1e-5, 1e-4], 0.87, t0);
        // 1e5 events at the default per-bead rate: 1e5 events within 0.02 s of simulated time
        // for these 5 beads is a stall.
        l.set_stall_guard(100_000, STALL_EVENTS_PER_BEAD_S);
        let r = l.try_advance(0.5);
        eprintln!("δ = {delta:e}, t0 = {t0}: {} events, {r:?}", l.events());
        assert!(r.is_ok(), "δ = {delta:e}, t0 = {t0}: {r:?}");
        // Resting on its supports the bead hops at most ~2 events per hop window (1e-2 period,
        // 1.25e-4 s at 80 Hz): ≤ 8,000 in 0.5 s even if it stayed in the wedge. It slides out
        // instead (1e-4 m/s across the line: out of the wedge after δ/1e-4 m/s ≈ 0.03 s), lands
        // on the plate and sleeps: ~1,000–2,000 events.
        assert!(l.events() < 8_000, "δ = {delta:e}: {} events", l.events());
        assert!(l.max_overlap_m() < 1e-10, "overlap {}", l.max_overlap_m());
        assert!(l.max_plate_penetration_m() < 1e-10);
        for k in 0..l.len() {
            assert!(
                !l.is_moving(k),
                "δ = {delta:e}: bead {k} (mode {:?}) moving",
                l.mode[k]
            );
        }
    }
}

/// The plate of a 140 Hz a_c trial of a hysteresis scan (the simulated shaker's waveform at
/// Γ ≈ 0.97 g) at its stall (`free_bead_wedged_at_plate_level_falls_through`).
fn plate_140hz_wedge() -> HarmonicPlate {
    let h = |order, amplitude_m, phase_rad| Harmonic {
        order,
        amplitude_m,
        phase_rad,
    };
    HarmonicPlate {
        freq_hz: 140.0,
        harmonics: vec![
            h(1, 1.2325602623877237e-5, 1.479181770080885),
            h(2, 4.395371262744348e-9, 6.056780582005544),
            h(3, 1.4061583675712173e-10, 4.3607131857654196),
        ],
    }
}

#[test]
fn free_bead_wedged_at_plate_level_falls_through() {
    // A stall of a 140 Hz hysteresis scan (examples/hysteresis.toml cut to 140 Hz, seed 1: an
    // a_c trial at t = 129.787 s, 1e6 events in 1.6e-8 s), the full engine state of the 42
    // beads within 5 mm of those involved, at the stall, to the bit. Free bead 27 is at plate
    // level (9e-10 m above the plate), falling at 6.5 mm/s onto the plate (0.77 mm/s relative
    // to it), in a wedge between asleep beads 35 and 9 (2° off a line; contact normals at
    // n_z = −7e-7 and +2e-6: below the one's centre, above the other's) and touching riding
    // bead 39. Each contact woke a support, whose push into its own asleep neighbour (0, 13) at
    // ~1e-10 m/s was stopped (`rolls_to_rest`) and which went back to sleep, while the collision
    // law's separation floor sent the free bead back into the other support, which it touched:
    // four pair events at one instant, for ever. Its centre is not above both supports
    // (`rest_on_supports` does not apply) and it falls faster than the jam rule's lock-window
    // speed, 0.14 mm/s (`on_plate_level`). Without `leave_wedge` the guard below stops it at
    // once (1e5 events in 2.4e-9 s).
    let beads = [
        Bead {
            mode: Mode::Asleep,
            pos: [-0.05019332680695996, 0.007971038000856592, 0.000795],
            vel: [0.0, 0.0, 0.0],
            t_loc: 129.7869516074468,
            last_coll: 129.7869516074468,
            last_partner: 35,
            chatter_exit: f64::NAN,
            roll_t: 129.7869516074468,
            search_from: f64::NEG_INFINITY,
        }, // 8
        Bead {
            mode: Mode::Free,
            pos: [
                -0.045363833565485824,
                0.008190605656439236,
                0.0008015983493502614,
            ],
            vel: [
                0.016539502151733502,
                -0.013017101015697367,
                0.04261670053516581,
            ],
            t_loc: 129.7780144468045,
            last_coll: 129.75922979207337,
            last_partner: 28,
            chatter_exit: f64::NAN,
            roll_t: 128.52690296120457,
            search_from: f64::NEG_INFINITY,
        }, // 27
        Bead {
            mode: Mode::Free,
            pos: [
                -0.04349042293595933,
                0.013964720707895343,
                0.0008842918770828496,
            ],
            vel: [
                0.012302301945929076,
                0.021559373235466136,
                0.009781187584192177,
            ],
            t_loc: 129.78646533358813,
            last_coll: 129.78646533358813,
            last_partner: 11,
            chatter_exit: f64::NAN,
            roll_t: 117.64574986107924,
            search_from: f64::NEG_INFINITY,
        }, // 126
        Bead {
            mode: Mode::Asleep,
            pos: [-0.049933126269574815, 0.015233020906789883, 0.000795],
            vel: [0.0, 0.0, 0.0],
            t_loc: 129.78453831580512,
            last_coll: 129.78453831580512,
            last_partner: 34,
            chatter_exit: f64::NAN,
            roll_t: 129.78453831580512,
            search_from: f64::NEG_INFINITY,
        }, // 215
        Bead {
            mode: Mode::Asleep,
            pos: [
                -0.04839828700120152,
                0.009155357935697184,
                0.0008041154397411454,
            ],
            vel: [0.0, 0.0, 0.0],
            t_loc: 129.7848362547064,
            last_coll: 129.7848362547064,
            last_partner: 35,
            chatter_exit: f64::NAN,
            roll_t: 129.7848362547064,
            search_from: f64::NEG_INFINITY,
        }, // 228
        Bead {
            mode: Mode::Free,
            pos: [
                -0.04560482267543488,
                0.00630395457439469,
                0.0008054807470908524,
            ],
            vel: [
                0.006692977418933223,
                -0.014058171468404292,
                0.027381229758198452,
            ],
            t_loc: 129.78461177880013,
            last_coll: 129.7591606538227,
            last_partner: 1,
            chatter_exit: f64::NAN,
            roll_t: 128.55536381177683,
            search_from: f64::NEG_INFINITY,
        }, // 381
        Bead {
            mode: Mode::Asleep,
            pos: [-0.051426960051233414, 0.008975311171994625, 0.000795],
            vel: [0.0, 0.0, 0.0],
            t_loc: 124.57374637041208,
            last_coll: 124.57305188588863,
            last_partner: 35,
            chatter_exit: f64::NAN,
            roll_t: 124.57374637041208,
            search_from: f64::NEG_INFINITY,
        }, // 395
        Bead {
            mode: Mode::Riding,
            pos: [
                -0.04529508867512014,
                0.014568139080661348,
                0.0007921070603760368,
            ],
            vel: [0.0014338535622876781, 0.0009821159318321997, 0.0],
            t_loc: 129.78615375481016,
            last_coll: 129.78615375481016,
            last_partner: 38,
            chatter_exit: f64::NAN,
            roll_t: 129.78615375481016,
            search_from: f64::NEG_INFINITY,
        }, // 456
        Bead {
            mode: Mode::Free,
            pos: [
                -0.044635018291511515,
                0.010452062478361916,
                0.0008053516491324106,
            ],
            vel: [
                -0.01681803880839635,
                0.022226379681340745,
                0.07347404009806958,
            ],
            t_loc: 129.77628504021186,
            last_coll: 129.76502063991185,
            last_partner: 17,
            chatter_exit: f64::NAN,
            roll_t: 127.23410676946465,
            search_from: f64::NEG_INFINITY,
        }, // 646
        Bead {
            mode: Mode::Asleep,
            pos: [
                -0.04919992071220982,
                0.012632964359613608,
                0.0007981915001057115,
            ],
            vel: [0.0, 0.0, 0.0],
            t_loc: 129.7869516074468,
            last_coll: 129.7869516074468,
            last_partner: 13,
            chatter_exit: f64::NAN,
            roll_t: 129.7869516074468,
            search_from: f64::NEG_INFINITY,
        }, // 664
        Bead {
            mode: Mode::Free,
            pos: [
                -0.048057682898843185,
                0.010707756276133254,
                0.0009471454652712801,
            ],
            vel: [
                -0.0010965228766475666,
                0.0005132138121506086,
                0.0384356277663159,
            ],
            t_loc: 129.78453831581044,
            last_coll: 129.78453831581044,
            last_partner: 27,
            chatter_exit: f64::NAN,
            roll_t: 129.64743293584553,
            search_from: f64::NEG_INFINITY,
        }, // 670
        Bead {
            mode: Mode::Free,
            pos: [
                -0.0446477251814296,
                0.012874613170323762,
                0.0009047141482587256,
            ],
            vel: [
                0.0019907443128985916,
                0.002644332479205881,
                0.013957027221091354,
            ],
            t_loc: 129.78646533358813,
            last_coll: 129.78646533358813,
            last_partner: 2,
            chatter_exit: f64::NAN,
            roll_t: 129.58956113357021,
            search_from: f64::NEG_INFINITY,
        }, // 947
        Bead {
            mode: Mode::Asleep,
            pos: [-0.05059276943057997, 0.004817768840105514, 0.000795],
            vel: [0.0, 0.0, 0.0],
            t_loc: 129.78453831580526,
            last_coll: 129.78453831580526,
            last_partner: 31,
            chatter_exit: f64::NAN,
            roll_t: 129.78453831580526,
            search_from: f64::NEG_INFINITY,
        }, // 979
        Bead {
            mode: Mode::Asleep,
            pos: [-0.04814330601779399, 0.013821099616032062, 0.000795],
            vel: [0.0, 0.0, 0.0],
            t_loc: 129.7869516074468,
            last_coll: 129.7869516074468,
            last_partner: 9,
            chatter_exit: f64::NAN,
            roll_t: 129.7869516074468,
            search_from: f64::NEG_INFINITY,
        }, // 1001
        Bead {
            mode: Mode::Riding,
            pos: [
                -0.044300975937561306,
                0.01590358488647503,
                0.0007965176518804244,
            ],
            vel: [
                0.0008448395636251486,
                -0.0025309002316041703,
                -0.011786413500242458,
            ],
            t_loc: 129.7856748578349,
            last_coll: 129.77042460895964,
            last_partner: 18,
            chatter_exit: f64::NAN,
            roll_t: 129.7856748578349,
            search_from: f64::NEG_INFINITY,
        }, // 1008
        Bead {
            mode: Mode::Asleep,
            pos: [-0.047401007817081384, 0.016672090668578624, 0.000795],
            vel: [0.0, 0.0, 0.0],
            t_loc: 129.77390002591062,
            last_coll: 129.77390002591062,
            last_partner: 18,
            chatter_exit: f64::NAN,
            roll_t: 129.77390002591062,
            search_from: f64::NEG_INFINITY,
        }, // 1023
        Bead {
            mode: Mode::Riding,
            pos: [-0.049057328100398166, 0.004361583973033554, 0.000795],
            vel: [-0.0054077815493826535, -0.002678304801347796, 0.0],
            t_loc: 129.78563104426024,
            last_coll: 129.78563104426024,
            last_partner: 4294967295,
            chatter_exit: f64::NAN,
            roll_t: 129.78563104426024,
            search_from: f64::NEG_INFINITY,
        }, // 1043
        Bead {
            mode: Mode::Free,
            pos: [
                -0.04660845424871394,
                0.01013825062641969,
                0.001305018804336928,
            ],
            vel: [
                0.011797421089489214,
                -0.034236922795488935,
                -0.04330827748810187,
            ],
            t_loc: 129.78408753482316,
            last_coll: 129.78408753482316,
            last_partner: 10,
            chatter_exit: f64::NAN,
            roll_t: 120.84748989932305,
            search_from: f64::NEG_INFINITY,
        }, // 1056
        Bead {
            mode: Mode::Asleep,
            pos: [-0.04591871785479625, 0.01609683727423087, 0.000795],
            vel: [0.0, 0.0, 0.0],
            t_loc: 129.77390002591062,
            last_coll: 129.77390002591062,
            last_partner: 15,
            chatter_exit: f64::NAN,
            roll_t: 129.77390002591062,
            search_from: f64::NEG_INFINITY,
        }, // 1067
        Bead {
            mode: Mode::Asleep,
            pos: [-0.05037386286529949, 0.013705326155476968, 0.000795],
            vel: [0.0, 0.0, 0.0],
            t_loc: 129.7869516074468,
            last_coll: 129.7869516074468,
            last_partner: 39,
            chatter_exit: f64::NAN,
            roll_t: 129.7869516074468,
            search_from: f64::NEG_INFINITY,
        }, // 1085
        Bead {
            mode: Mode::Asleep,
            pos: [
                -0.04759326138505146,
                0.012325317744785796,
                0.0007891514603118093,
            ],
            vel: [0.0, 0.0, 0.0],
            t_loc: 129.7816499325502,
            last_coll: 129.7708882428604,
            last_partner: 38,
            chatter_exit: f64::NAN,
            roll_t: 129.7816499325502,
            search_from: f64::NEG_INFINITY,
        }, // 1101
        Bead {
            mode: Mode::Asleep,
            pos: [-0.049446070713152754, 0.016746585205046943, 0.000795],
            vel: [0.0, 0.0, 0.0],
            t_loc: 129.78260898408539,
            last_coll: 129.78260898408539,
            last_partner: 3,
            chatter_exit: f64::NAN,
            roll_t: 129.78260898408539,
            search_from: f64::NEG_INFINITY,
        }, // 1107
        Bead {
            mode: Mode::Asleep,
            pos: [
                -0.04748810087907172,
                0.0049808743622298465,
                0.00078308541719056,
            ],
            vel: [0.0, 0.0, 0.0],
            t_loc: 129.78601566455274,
            last_coll: 129.7757266791559,
            last_partner: 25,
            chatter_exit: f64::NAN,
            roll_t: 129.78601566455274,
            search_from: f64::NEG_INFINITY,
        }, // 1140
        Bead {
            mode: Mode::Riding,
            pos: [-0.04864944078654598, 0.007585333307644017, 0.000795],
            vel: [-0.00030559424135657325, -0.0017569840125110255, 0.0],
            t_loc: 129.7847703581718,
            last_coll: 129.7847703581718,
            last_partner: 4,
            chatter_exit: f64::NAN,
            roll_t: 129.7847703581718,
            search_from: f64::NEG_INFINITY,
        }, // 1212
        Bead {
            mode: Mode::Asleep,
            pos: [-0.050442000586233444, 0.006400604509268413, 0.000795],
            vel: [0.0, 0.0, 0.0],
            t_loc: 129.78453831580526,
            last_coll: 129.78453831580526,
            last_partner: 26,
            chatter_exit: f64::NAN,
            roll_t: 129.78453831580526,
            search_from: f64::NEG_INFINITY,
        }, // 1221
        Bead {
            mode: Mode::Asleep,
            pos: [
                -0.047401204311831556,
                0.006584648730705508,
                0.0007958956630555986,
            ],
            vel: [0.0, 0.0, 0.0],
            t_loc: 129.77887010596092,
            last_coll: 129.7757266791559,
            last_partner: 22,
            chatter_exit: f64::NAN,
            roll_t: 129.77887010596092,
            search_from: f64::NEG_INFINITY,
        }, // 1281
        Bead {
            mode: Mode::Asleep,
            pos: [-0.05167769899526596, 0.007401179065168425, 0.000795],
            vel: [0.0, 0.0, 0.0],
            t_loc: 129.78453831580526,
            last_coll: 129.78453831580526,
            last_partner: 24,
            chatter_exit: f64::NAN,
            roll_t: 129.78453831580526,
            search_from: f64::NEG_INFINITY,
        }, // 1313
        Bead {
            mode: Mode::Free,
            pos: [
                -0.04959392951122754,
                0.011092556275278076,
                0.0007849396934225179,
            ],
            vel: [
                -3.559356363320408e-8,
                6.6042766361306805e-9,
                -0.006499500831035445,
            ],
            t_loc: 129.7869516074468,
            last_coll: 129.7869516074468,
            last_partner: 9,
            chatter_exit: f64::NAN,
            roll_t: 129.78453831580424,
            search_from: f64::NEG_INFINITY,
        }, // 1323
        Bead {
            mode: Mode::Asleep,
            pos: [
                -0.0471476709042851,
                0.008156751556262332,
                0.00078996965929041,
            ],
            vel: [0.0, 0.0, 0.0],
            t_loc: 129.7815370513075,
            last_coll: 129.77566592793306,
            last_partner: 25,
            chatter_exit: f64::NAN,
            roll_t: 129.7815370513075,
            search_from: f64::NEG_INFINITY,
        }, // 1326
        Bead {
            mode: Mode::Asleep,
            pos: [-0.05111478717617433, 0.010613225566923772, 0.000795],
            vel: [0.0, 0.0, 0.0],
            t_loc: 129.7848362547064,
            last_coll: 129.7848362547064,
            last_partner: 35,
            chatter_exit: f64::NAN,
            roll_t: 129.7848362547064,
            search_from: f64::NEG_INFINITY,
        }, // 1396
        Bead {
            mode: Mode::Asleep,
            pos: [-0.05188844433134539, 0.005740328376745592, 0.000795],
            vel: [0.0, 0.0, 0.0],
            t_loc: 121.60195562644192,
            last_coll: 121.60195562644192,
            last_partner: 24,
            chatter_exit: f64::NAN,
            roll_t: 121.60195562644192,
            search_from: f64::NEG_INFINITY,
        }, // 1424
        Bead {
            mode: Mode::Asleep,
            pos: [-0.05203919001799606, 0.004157490501600564, 0.000795],
            vel: [0.0, 0.0, 0.0],
            t_loc: 129.78453831580526,
            last_coll: 129.78453831580526,
            last_partner: 12,
            chatter_exit: f64::NAN,
            roll_t: 129.78453831580526,
            search_from: f64::NEG_INFINITY,
        }, // 1475
        Bead {
            mode: Mode::Asleep,
            pos: [-0.04687507976712687, 0.014807851240074893, 0.000795],
            vel: [0.0, 0.0, 0.0],
            t_loc: 129.77480364525425,
            last_coll: 129.77480364525425,
            last_partner: 34,
            chatter_exit: f64::NAN,
            roll_t: 129.77480364525425,
            search_from: f64::NEG_INFINITY,
        }, // 1483
        Bead {
            mode: Mode::Riding,
            pos: [-0.048890936054771794, 0.006013848932554704, 0.000795],
            vel: [-0.000856962018797365, -0.0055762318423966915, 0.0],
            t_loc: 129.78443702380616,
            last_coll: 129.78443702380616,
            last_partner: 23,
            chatter_exit: f64::NAN,
            roll_t: 129.78443702380616,
            search_from: f64::NEG_INFINITY,
        }, // 1551
        Bead {
            mode: Mode::Asleep,
            pos: [-0.048351665982744874, 0.015397591138544454, 0.000795],
            vel: [0.0, 0.0, 0.0],
            t_loc: 129.78453831580512,
            last_coll: 129.78453831580512,
            last_partner: 3,
            chatter_exit: f64::NAN,
            roll_t: 129.78453831580512,
            search_from: f64::NEG_INFINITY,
        }, // 1575
        Bead {
            mode: Mode::Asleep,
            pos: [-0.049940845023091256, 0.00954086377106629, 0.000795],
            vel: [0.0, 0.0, 0.0],
            t_loc: 129.7869516074468,
            last_coll: 129.7869516074468,
            last_partner: 0,
            chatter_exit: f64::NAN,
            roll_t: 129.7869516074468,
            search_from: f64::NEG_INFINITY,
        }, // 1635
        Bead {
            mode: Mode::Asleep,
            pos: [-0.050738575392115896, 0.0032344682932747447, 0.000795],
            vel: [0.0, 0.0, 0.0],
            t_loc: 129.78299337460442,
            last_coll: 129.78299337460442,
            last_partner: 4294967295,
            chatter_exit: f64::NAN,
            roll_t: 129.78299337460442,
            search_from: f64::NEG_INFINITY,
        }, // 1769
        Bead {
            mode: Mode::Riding,
            pos: [-0.04680720968219293, 0.018160141169401896, 0.000795],
            vel: [-0.000984142164756897, -0.0025640040569317665, 0.0],
            t_loc: 129.78301579505964,
            last_coll: 129.78301579505964,
            last_partner: 4294967295,
            chatter_exit: f64::NAN,
            roll_t: 129.78301579505964,
            search_from: f64::NEG_INFINITY,
        }, // 1813
        Bead {
            mode: Mode::Riding,
            pos: [
                -0.04627146331265093,
                0.013313231686792503,
                0.0007863608564723511,
            ],
            vel: [0.0014646945672483636, -0.002127086198321286, 0.0],
            t_loc: 129.78615375481016,
            last_coll: 129.78615375481016,
            last_partner: 7,
            chatter_exit: f64::NAN,
            roll_t: 129.78615375481016,
            search_from: f64::NEG_INFINITY,
        }, // 1902
        Bead {
            mode: Mode::Riding,
            pos: [-0.05076787166429767, 0.012164918071133079, 0.000795],
            vel: [-2.1500989586798067e-8, 1.9640524659293915e-8, 0.0],
            t_loc: 129.7869516074468,
            last_coll: 129.7869516074468,
            last_partner: 27,
            chatter_exit: f64::NAN,
            roll_t: 129.7869516074468,
            search_from: f64::NEG_INFINITY,
        }, // 1935
        Bead {
            mode: Mode::Riding,
            pos: [-0.04498127718129628, 0.017460042741258664, 0.000795],
            vel: [0.001348862655354064, -0.004413181932496789, 0.0],
            t_loc: 129.78374403770516,
            last_coll: 129.78374403770516,
            last_partner: 4294967295,
            chatter_exit: f64::NAN,
            roll_t: 129.78374403770516,
            search_from: f64::NEG_INFINITY,
        }, // 1992
        Bead {
            mode: Mode::Riding,
            pos: [-0.04837982001971822, 0.01792608063053637, 0.000795],
            vel: [-0.0021378289765082445, 0.0019325735220215097, 0.0],
            t_loc: 129.78260898408539,
            last_coll: 129.78260898408539,
            last_partner: 21,
            chatter_exit: f64::NAN,
            roll_t: 129.78260898408539,
            search_from: f64::NEG_INFINITY,
        }, // 2010
    ];
    let mut l = layer_from_beads(
        &small_scene(beads.len()),
        plate_140hz_wedge(),
        129.7869516074468,
        209690897737519225067434019423222527305,
        &beads,
    );
    // 1e5 events at the default per-bead rate (as in the tests above).
    l.set_stall_guard(100_000, STALL_EVENTS_PER_BEAD_S);
    let r = l.try_advance(1.0);
    eprintln!("{} events, {r:?}", l.events());
    assert!(r.is_ok(), "{r:?}");
    assert!(l.max_overlap_m() < 1e-10, "overlap {}", l.max_overlap_m());
    assert!(l.max_plate_penetration_m() < 1e-10);
    assert!(l.max_wall_excess_m() < 1e-12);
    // Leaving the wedge, the bead hops between the plate and its three supports (the plate
    // falls at 5.9 mm/s here), each contact reopening at least a stacking window (1e-2 period)
    // later (`leave_wedge`): ≤ 3 × 2 events per window, ~60,000 per second for it and the
    // supports it wakes. It lands and sleeps within 0.8 s (~40,000 events in all), as do its
    // supports (9, 35, 39) and their backers (0, 13); the beads in flight at the start may keep
    // bouncing (see the test above).
    assert!(l.events() < 100_000, "{} events", l.events());
    for k in [0, 9, 13, 27, 35, 39] {
        assert!(
            !l.is_moving(k),
            "bead {k} (mode {:?}) still moving",
            l.mode[k]
        );
    }
}

#[test]
fn separating_velocity_removes_only_what_runs_into_the_supports() {
    // Exact cases of the projection onto {w : a₀·w ≥ 0, a₁·w ≥ 0} (`rest_on_supports`).
    let close =
        |w: [f64; 2], e: [f64; 2]| (w[0] - e[0]).abs() < 1e-15 && (w[1] - e[1]).abs() < 1e-15;
    let h = 0.5 * 3f64.sqrt();
    // Already separating: unchanged.
    let w = separating_velocity([1.0, 2.0], [[1.0, 0.0], [0.0, 1.0]]);
    assert!(close(w, [1.0, 2.0]), "{w:?}");
    // Two opposite supports (the wedge of the scan's stall): the part along the line goes, the
    // slide across it stays.
    let w = separating_velocity([-3.0, 2.0], [[1.0, 0.0], [-1.0, 0.0]]);
    assert!(close(w, [0.0, 2.0]), "{w:?}");
    // One support approached, the other not: that one's normal part goes.
    let w = separating_velocity([-1.0, 2.0], [[1.0, 0.0], [0.0, 1.0]]);
    assert!(close(w, [0.0, 2.0]), "{w:?}");
    // Into the corner of two supports 120° apart: neither tangent separates from the other,
    // so nothing is left.
    let w = separating_velocity([-1.0, -1.0], [[1.0, 0.0], [-0.5, h]]);
    assert!(close(w, [0.0, 0.0]), "{w:?}");
}

#[test]
fn nearest_separating_is_the_projection_onto_the_contacts_cone() {
    // Exact cases of min |v − w| subject to n_k·v ≥ c_k (`leave_wedge`).
    let close = |v: [f64; 3], e: [f64; 3]| (0..3).all(|k| (v[k] - e[k]).abs() < 1e-12);
    let (x, mx, z) = ([1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]);
    // Already separating: unchanged.
    let v = nearest_separating([1.0, 2.0, 3.0], &[x, z], &[0.0, 0.0]).unwrap();
    assert!(close(v, [1.0, 2.0, 3.0]), "{v:?}");
    // Two opposite contacts: the part along their line goes, the rest stays.
    let v = nearest_separating([-3.0, 2.0, 1.0], &[x, mx], &[0.0, 0.0]).unwrap();
    assert!(close(v, [0.0, 2.0, 1.0]), "{v:?}");
    // With floors the opposite pair has no solution.
    assert!(nearest_separating([0.0; 3], &[x, mx], &[1e-9, 1e-9]).is_none());
    // A bead 1e-3 rad below the line of two opposite supports, falling at 1 and moving at 0.5
    // towards one of them: it slides down that one's tangent plane (the projection onto it),
    // which leaves the other, and keeps falling.
    let e = 1e-3f64;
    let (a, b) = ([e.cos(), 0.0, -e.sin()], [-e.cos(), 0.0, -e.sin()]);
    let w = [0.5, 0.0, -1.0];
    let v = nearest_separating(w, &[a, b], &[0.0, 0.0]).unwrap();
    let wb = w[0] * b[0] + w[2] * b[2];
    assert!(close(v, [w[0] - wb * b[0], 0.0, w[2] - wb * b[2]]), "{v:?}");
    assert!(v[0] * a[0] + v[2] * a[2] > 0.0 && v[2] < -0.99, "{v:?}");
    // Floors on three normals: the point where the three planes n_k·v = c_k meet, when w runs
    // into all three.
    let y = [0.0, 1.0, 0.0];
    let v = nearest_separating([-1.0, -1.0, -1.0], &[x, y, z], &[0.1, 0.2, 0.3]).unwrap();
    assert!(close(v, [0.1, 0.2, 0.3]), "{v:?}");
}

/// The small rough scene (scenes/small-rough.toml: Walton's law, μ 0.2, β0 0.375) with `n`
/// beads and no spontaneous kicks.
fn small_rough_scene(n: usize) -> Scene {
    let mut s = Scene::from_file(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../scenes/small-rough.toml"
    ))
    .expect("scenes/small-rough.toml");
    s.beads.count = Some(n);
    s.roughness.rate_at_1g_hz = 0.0;
    s
}

/// A 40 Hz plate at Γ = 0.74 (the a_l trials of the stalled scan ran at 0.72–0.75 g) with the
/// scene's second harmonic (0.5 %), phased so that at the logged time of the rough 40 Hz stall
/// (t = 55.169232579156905 s) the plate is where the logged height of the free bead puts it:
/// z_p = 1.9965e-5 m, rising at 0.029 m/s, its acceleration −1.16 m/s² (above −g: it holds
/// beads). The phase was solved for (bisection on A·cos θ + 0.005·A·cos 2θ = z_p) outside the
/// test; the log has no waveform.
fn plate_40hz_rough_stall() -> HarmonicPlate {
    let a = 0.00011492671883331045;
    let phi = 0.05807272034551403;
    HarmonicPlate {
        freq_hz: 40.0,
        harmonics: vec![
            Harmonic {
                order: 1,
                amplitude_m: a,
                phase_rad: phi,
            },
            Harmonic {
                order: 2,
                amplitude_m: 0.005 * a,
                phase_rad: 2.0 * phi,
            },
        ],
    }
}

const T_ROUGH_40HZ: f64 = 55.169232579156905;

/// The first rough 40 Hz stall (docs/data/crystal-rough/stall-40hz.txt) before its energy gain:
/// free bead 1477 (here 0) at plate level beside riding bead 1762 (here 1), both at their logged
/// horizontal positions (1.3e-11 d short of a diameter apart: touching only with 1477 8.0 nm
/// above 1762's centre), 1762 at its logged velocity; and the neighbour the mechanism needs,
/// a riding bead (2) touching 1477 on its far side, 1e-3 rad off the line through the two (a
/// crystal row), which 1477 has just met (`last_coll`, `last_partner`) and now leaves towards 1762 at
/// `v0` (m/s), while bead 2 follows it at 2·v0 (pushed on from behind; the log has neither).
/// The rocking mode puts bead 2's centre 8 nm above 1477's: 1477 is wedged at plate level
/// between nearly opposite contact normals (n_z = +5e-6 and −5e-6).
fn wedge_at_plate_level_40hz(v0: f64) -> Layer {
    let s = small_rough_scene(3);
    let t = T_ROUGH_40HZ;
    let plate = plate_40hz_rough_stall();
    let mut l = Layer::new(&s, 1);
    l.drive = Drive::new(plate.clone());
    let (zp, vp) = l.drive.zv(t);
    let (r, d) = (l.radius_m, l.diameter_m);
    let q: [f64; 2] = [0.047643259447717766, 0.01531136075834215];
    let f = [0.04835242383485901, 0.016734451012664187];
    let h = (f[0] - q[0]).hypot(f[1] - q[1]);
    let zq = r + l.rock(q[0]) * zp;
    let zf = zq + (d * d - h * h).sqrt();
    // The logged height of 1477, but for the offset's rounding (8.0 nm) in the phase's solution.
    assert!((zf - 0.0008155110434787371).abs() < 1e-10, "z_f {zf}");
    let u = [(f[0] - q[0]) / h, (f[1] - q[1]) / h];
    // Bead 2 1e-3 rad off the line.
    let (ca, sa) = (1e-3f64.cos(), 1e-3f64.sin());
    let e = [ca * u[0] - sa * u[1], sa * u[0] + ca * u[1]];
    let mut p = [f[0] + d * e[0], f[1] + d * e[1], 0.0];
    for _ in 0..3 {
        p[2] = r + l.rock(p[0]) * zp;
        let rho = (d * d - (p[2] - zf).powi(2)).sqrt();
        p = [f[0] + rho * e[0], f[1] + rho * e[1], p[2]];
    }
    let vf = [
        -v0 * u[0],
        -v0 * u[1],
        l.surface_vz(f[0], -v0 * u[0], zp, vp),
    ];
    let bead = |mode, pos, vel, last_coll, last_partner| Bead {
        mode,
        pos,
        vel,
        t_loc: t,
        last_coll,
        last_partner,
        chatter_exit: f64::NAN,
        roll_t: t,
        search_from: f64::NEG_INFINITY,
    };
    let beads = [
        bead(Mode::Free, [f[0], f[1], zf], vf, t, 2),
        bead(
            Mode::Riding,
            [q[0], q[1], zq],
            [-0.002023402730586414, 0.00104434589783051, 0.0],
            f64::NEG_INFINITY,
            u32::MAX,
        ),
        bead(
            Mode::Riding,
            p,
            [-2.0 * v0 * e[0], -2.0 * v0 * e[1], 0.0],
            t,
            0,
        ),
    ];
    layer_from_beads(&s, plate, t, RNG, &beads)
}

#[test]
fn free_bead_wedged_at_plate_level_between_rough_beads_gains_no_energy() {
    // The first rough 40 Hz stall (stall-40hz.txt: bead 1477 free at v_z = 3.3e5 m/s beside
    // riding bead 1762, 1e6 events in 0 s). 1477 meets 1762 just after its partner on the far
    // side (`wedge_at_plate_level_40hz`): held between them, it leaves the wedge by
    // `leave_wedge`, whose projection onto the separating cone asked n₂·v ≥ c₂ (bead 2 closes
    // in at c₂ = 2·v0) and n₁·v ≥ c₁ = −v0 (1762 leaves with 1477's normal velocity, an elastic
    // TC-rule exchange) with n₁ ≈ −n₂: |v| ≥ (c₁ + c₂)/|n₁ + n₂| = v0/2e-8 here, unbounded as
    // the row straightens. Now no pair event adds energy in the plate's frame but for the
    // floors (≤ the stacking hop ½(g + s·a_max)·window on one bead) and the rocking plate's
    // spread of surface speeds, and the layer goes on: the beads come to rest (Γ = 0.74 cannot
    // lift them) without a stall. Without the bound in `leave_wedge` 1477 leaves at ~1e4·v0/1e-4
    // m/s and the layer stalls.
    for v0 in [1e-6, 1e-4, 1e-2] {
        let mut l = wedge_at_plate_level_40hz(v0);
        let t = l.now;
        let (before, spread) = surface_frame_energy(&l, t);
        l.collide(0, 1, t);
        let (after, _) = surface_frame_energy(&l, t);
        // What may be added: the floors, at most the stacking hop on one bead; a plate rebound
        // off a surface moving at Δ ≤ `spread` in this frame, at most 2Δ on that bead's speed
        // (½[(Δ − αu)² − (Δ + u)²] ≤ 2Δ|u|). Every bead is slower than `speed` before.
        let rock = l.rock(l.kin[2].pos[0]);
        let hop =
            0.5 * (G + rock * l.drive.a_max) * super::types::MIN_HOP_PERIODS * l.drive.period_s();
        let speed = (2.0 * before).sqrt();
        let add = hop + 2.0 * spread;
        eprintln!(
            "v0 {v0:e}: energy {before:e} -> {after:e} J/kg, bead 0 at {:?} m/s",
            l.vel_at(0, t)
        );
        assert!(
            after <= before + add * (speed + 0.5 * add),
            "v0 {v0:e}: energy {before:e} -> {after:e} J/kg (hop {hop:e}, spread {spread:e} m/s)"
        );
        l.set_stall_guard(100_000, STALL_EVENTS_PER_BEAD_S);
        let r = l.try_advance(0.5);
        assert!(r.is_ok(), "v0 {v0:e}: {r:?}");
        assert!(l.max_overlap_m() < 1e-10, "overlap {}", l.max_overlap_m());
        assert!(l.max_plate_penetration_m() < 1e-10);
        for k in 0..l.len() {
            assert!(
                !l.is_moving(k),
                "v0 {v0:e}: bead {k} ({:?}) moving",
                l.mode[k]
            );
        }
    }
}

/// The plate of the 40 Hz crystal rig of the rough scan at its stall (Γ ≈ 0.88; the simulated
/// shaker's waveform, as the layer held it).
fn plate_40hz_rough_crystal() -> HarmonicPlate {
    let h = |order, amplitude_m, phase_rad| Harmonic {
        order,
        amplitude_m,
        phase_rad,
    };
    HarmonicPlate {
        freq_hz: 40.0,
        harmonics: vec![
            h(1, 0.0001364807286626459, 1.68936667687219),
            h(2, 3.979458816362722e-8, 0.07534929713882921),
            h(3, 1.070338451245408e-9, 4.782835437619124),
        ],
    }
}

/// The second rough 40 Hz stall (docs/data/crystal-rough/stall-40hz.txt): the 29 beads within
/// 5 mm (horizontally) of bead 1152 at the stall, t = 380.9195368583029 s of the seed-1 40 Hz
/// crystal rig of `shaker scan examples/hysteresis-crystal-rough.toml --backend sim --seed 1`
/// (restricted to 40 Hz and resumed from the scan's journal, it stalls there deterministically),
/// engine state and spins as the engine held them, dumped at the stall; the calendar is rebuilt.
/// Engine numbers, in order: 1152, 1443, 1085, 962, 1295, 727, 225, 763, 1076, 79, 1392, 1483,
/// 1618, 770, 998, 1682, 1341, 1617, 162, 1238, 1598, 1178, 437, 781, 925, 1179, 1106, 1302,
/// 1984 (last partners outside the set are dropped).
fn rough_crystal_stall_40hz() -> Layer {
    let beads: [(Bead, [f64; 3]); 29] = [
        (
            Bead {
                mode: Mode::Asleep,
                pos: [
                    -0.049925363470050776,
                    -0.008403702347659867,
                    0.0009050088601553379,
                ],
                vel: [0.0, 0.0, 0.0],
                t_loc: 380.9195368583029,
                last_coll: 380.9195368583029,
                last_partner: 2,
                chatter_exit: f64::NAN,
                roll_t: 380.9195368583029,
                search_from: f64::NEG_INFINITY,
            },
            [0.0, 0.0, 0.20753325569598693],
        ), // 1152
        (
            Bead {
                mode: Mode::Free,
                pos: [
                    -0.05151419655595287,
                    -0.008464607385735796,
                    0.0009209714135797503,
                ],
                vel: [
                    3.5749103293928276e-6,
                    -2.1750143862371784e-5,
                    0.06497949853110063,
                ],
                t_loc: 380.9195368583029,
                last_coll: 380.9195368583029,
                last_partner: 0,
                chatter_exit: f64::NAN,
                roll_t: 380.9195351939439,
                search_from: f64::NEG_INFINITY,
            },
            [12.835197967505728, -35.83102472723249, -5.765379323088115],
        ), // 1443
        (
            Bead {
                mode: Mode::Asleep,
                pos: [
                    -0.048482352832167064,
                    -0.009071400107843648,
                    0.0009141957901728688,
                ],
                vel: [0.0, 0.0, 0.0],
                t_loc: 380.9195368583029,
                last_coll: 380.9195368583029,
                last_partner: 0,
                chatter_exit: f64::NAN,
                roll_t: 380.9195368583029,
                search_from: f64::NEG_INFINITY,
            },
            [0.0, 0.0, -0.12741943946101464],
        ), // 1085
        (
            Bead {
                mode: Mode::Asleep,
                pos: [
                    -0.04877174899168041,
                    -0.007309469466602788,
                    0.0008669519685085191,
                ],
                vel: [0.0, 0.0, 0.0],
                t_loc: 380.9093563502674,
                last_coll: 380.9093563502674,
                last_partner: 5,
                chatter_exit: f64::NAN,
                roll_t: 380.9093563502674,
                search_from: f64::NEG_INFINITY,
            },
            [
                0.004920676856167405,
                0.017710452345520496,
                0.6070714818908927,
            ],
        ), // 962
        (
            Bead {
                mode: Mode::Asleep,
                pos: [
                    -0.049647423361165094,
                    -0.010154168377820304,
                    0.0009273480221764243,
                ],
                vel: [0.0, 0.0, 0.0],
                t_loc: 380.9195352382916,
                last_coll: 380.9195352382916,
                last_partner: 6,
                chatter_exit: f64::NAN,
                roll_t: 380.9195352382916,
                search_from: f64::NEG_INFINITY,
            },
            [0.0, 0.0, -0.5344099792296003],
        ), // 1295
        (
            Bead {
                mode: Mode::Asleep,
                pos: [
                    -0.050187856487132254,
                    -0.006586462162818722,
                    0.0008751866954052455,
                ],
                vel: [0.0, 0.0, 0.0],
                t_loc: 380.9093563502674,
                last_coll: 380.9093563502674,
                last_partner: 3,
                chatter_exit: f64::NAN,
                roll_t: 380.9093563502674,
                search_from: f64::NEG_INFINITY,
            },
            [
                0.040183970429537176,
                -0.011734472470201325,
                -0.22937118211046637,
            ],
        ), // 727
        (
            Bead {
                mode: Mode::Asleep,
                pos: [
                    -0.051232526074995864,
                    -0.010029471198200874,
                    0.0007075353603903352,
                ],
                vel: [0.0, 0.0, 0.0],
                t_loc: 380.9195352382916,
                last_coll: 380.9195352382916,
                last_partner: 4,
                chatter_exit: f64::NAN,
                roll_t: 380.9195352382916,
                search_from: f64::NEG_INFINITY,
            },
            [0.0, 0.0, -87.0685286477315],
        ), // 225
        (
            Bead {
                mode: Mode::Free,
                pos: [
                    -0.05174802111137189,
                    -0.00689233291549162,
                    0.000958107211690056,
                ],
                vel: [
                    0.17427726971197774,
                    0.023697206102662825,
                    0.12444949440681617,
                ],
                t_loc: 380.9195368583029,
                last_coll: 380.9195368583029,
                last_partner: 16,
                chatter_exit: f64::NAN,
                roll_t: 346.4435502530418,
                search_from: f64::NEG_INFINITY,
            },
            [290.9743088177746, 115.96416371422981, 9.7348500775474],
        ), // 763
        (
            Bead {
                mode: Mode::Asleep,
                pos: [
                    -0.04732867379111017,
                    -0.00797705669269354,
                    0.0009050047677256816,
                ],
                vel: [0.0, 0.0, 0.0],
                t_loc: 380.9128746877421,
                last_coll: 380.91238641938764,
                last_partner: 19,
                chatter_exit: f64::NAN,
                roll_t: 380.9128746877421,
                search_from: f64::NEG_INFINITY,
            },
            [
                -0.11309423766592686,
                0.04147596485856232,
                0.7935060451311471,
            ],
        ), // 1076
        (
            Bead {
                mode: Mode::Riding,
                pos: [
                    -0.04812808719844108,
                    -0.0106229088440055,
                    0.0007201610190729899,
                ],
                vel: [0.06647918452004936, -0.020509902823289374, 0.0],
                t_loc: 380.91953519511844,
                last_coll: 380.91953519511844,
                last_partner: 4,
                chatter_exit: f64::NAN,
                roll_t: 380.91953519511844,
                search_from: f64::NEG_INFINITY,
            },
            [-0.0, 0.0, -0.5280513623413199],
        ), // 79
        (
            Bead {
                mode: Mode::Asleep,
                pos: [
                    -0.04903719858019444,
                    -0.005488967886575237,
                    0.0008294457259975849,
                ],
                vel: [0.0, 0.0, 0.0],
                t_loc: 380.90829502756196,
                last_coll: 380.9072137038721,
                last_partner: 13,
                chatter_exit: f64::NAN,
                roll_t: 380.90829502756196,
                search_from: f64::NEG_INFINITY,
            },
            [0.22322835003981156, 0.14606875466664906, 0.5263941278245541],
        ), // 1392
        (
            Bead {
                mode: Mode::Free,
                pos: [
                    -0.05179249452679685,
                    -0.006548393484960851,
                    0.002510814820834557,
                ],
                vel: [0.33859266080194134, -1.529998759525038, 0.30844283151261376],
                t_loc: 380.9195351089866,
                last_coll: 380.9195351089866,
                last_partner: 7,
                chatter_exit: f64::NAN,
                roll_t: 380.19582072150786,
                search_from: f64::NEG_INFINITY,
            },
            [1618.5063436673713, 402.316380734083, -2219.261603249833],
        ), // 1483
        (
            Bead {
                mode: Mode::Asleep,
                pos: [
                    -0.04695870576058462,
                    -0.009525932396309738,
                    0.0008080871775631745,
                ],
                vel: [0.0, 0.0, 0.0],
                t_loc: 380.91835032498057,
                last_coll: 380.91835032498057,
                last_partner: 20,
                chatter_exit: f64::NAN,
                roll_t: 380.91835032498057,
                search_from: f64::NEG_INFINITY,
            },
            [0.0, 0.0, -1.316264238827184],
        ), // 1618
        (
            Bead {
                mode: Mode::Asleep,
                pos: [
                    -0.04762074580050501,
                    -0.006212414063285922,
                    0.0008128981735246241,
                ],
                vel: [0.0, 0.0, 0.0],
                t_loc: 380.9092586449579,
                last_coll: 380.9092586449579,
                last_partner: 25,
                chatter_exit: f64::NAN,
                roll_t: 380.9092586449579,
                search_from: f64::NEG_INFINITY,
            },
            [
                0.025213647213733193,
                0.019553777114197826,
                -0.498936314132811,
            ],
        ), // 770
        (
            Bead {
                mode: Mode::Asleep,
                pos: [
                    -0.05090322995504732,
                    -0.011585081357872841,
                    0.0008224832808481134,
                ],
                vel: [0.0, 0.0, 0.0],
                t_loc: 380.9171243970208,
                last_coll: 380.9164359366739,
                last_partner: 6,
                chatter_exit: f64::NAN,
                roll_t: 380.9171243970208,
                search_from: f64::NEG_INFINITY,
            },
            [-0.0, 0.0, -0.02970920038404573],
        ), // 998
        (
            Bead {
                mode: Mode::Riding,
                pos: [
                    -0.04929011488556982,
                    -0.011711207360949738,
                    0.0008286464193433329,
                ],
                vel: [0.0006476980330989112, 0.0001896293588489403, 0.0],
                t_loc: 380.9191588986821,
                last_coll: 380.9191588986821,
                last_partner: 18,
                chatter_exit: f64::NAN,
                roll_t: 380.9191588986821,
                search_from: f64::NEG_INFINITY,
            },
            [
                -0.23852749540747206,
                0.8147145070426556,
                -0.6740588761320702,
            ],
        ), // 1682
        (
            Bead {
                mode: Mode::Asleep,
                pos: [
                    -0.05193387067445046,
                    -0.005313671213901792,
                    0.000920867881874566,
                ],
                vel: [0.0, 0.0, 0.0],
                t_loc: 380.9195368583029,
                last_coll: 380.9195368583029,
                last_partner: u32::MAX,
                chatter_exit: f64::NAN,
                roll_t: 380.9195368583029,
                search_from: f64::NEG_INFINITY,
            },
            [0.0, 0.0, 0.8805927568806807],
        ), // 1341
        (
            Bead {
                mode: Mode::Asleep,
                pos: [
                    -0.050446379358067596,
                    -0.004752004423342681,
                    0.0009207488066092796,
                ],
                vel: [0.0, 0.0, 0.0],
                t_loc: 380.9164411447372,
                last_coll: 380.9164411447372,
                last_partner: 16,
                chatter_exit: f64::NAN,
                roll_t: 380.9164411447372,
                search_from: f64::NEG_INFINITY,
            },
            [0.0, 0.0, -0.8901781583904849],
        ), // 1617
        (
            Bead {
                mode: Mode::Free,
                pos: [
                    -0.050140920529515354,
                    -0.012221884889718796,
                    0.0021667519907938053,
                ],
                vel: [
                    -0.00036823690904560624,
                    8.6653815183482e-5,
                    -0.0073684914141308394,
                ],
                t_loc: 380.9191588986821,
                last_coll: 380.9191588986821,
                last_partner: 15,
                chatter_exit: f64::NAN,
                roll_t: 376.58406758303636,
                search_from: f64::NEG_INFINITY,
            },
            [0.02490523224531968, -0.612043600598178, -0.3529040359891041],
        ), // 162
        (
            Bead {
                mode: Mode::Asleep,
                pos: [
                    -0.04617364953217491,
                    -0.006884172081116644,
                    0.000664544415489006,
                ],
                vel: [0.0, 0.0, 0.0],
                t_loc: 380.91340752117804,
                last_coll: 380.91238641938764,
                last_partner: 25,
                chatter_exit: f64::NAN,
                roll_t: 380.91340752117804,
                search_from: f64::NEG_INFINITY,
            },
            [
                -0.15305288517835372,
                0.2390169488430537,
                -1.2076107540384742,
            ],
        ), // 1238
        (
            Bead {
                mode: Mode::Asleep,
                pos: [
                    -0.045802667963844045,
                    -0.00843429298125219,
                    0.0009274066568322688,
                ],
                vel: [0.0, 0.0, 0.0],
                t_loc: 380.91835032498057,
                last_coll: 380.91835032498057,
                last_partner: 12,
                chatter_exit: f64::NAN,
                roll_t: 380.91835032498057,
                search_from: f64::NEG_INFINITY,
            },
            [0.0, 0.0, -2.490437624202636],
        ), // 1598
        (
            Bead {
                mode: Mode::Asleep,
                pos: [
                    -0.046603631267200206,
                    -0.011076817412139072,
                    0.0009048590585577857,
                ],
                vel: [0.0, 0.0, 0.0],
                t_loc: 380.91945402304356,
                last_coll: 380.91716029452925,
                last_partner: 12,
                chatter_exit: f64::NAN,
                roll_t: 380.91945402304356,
                search_from: f64::NEG_INFINITY,
            },
            [0.5655128194424051, 0.02042575907371916, 1.3929730340218631],
        ), // 1178
        (
            Bead {
                mode: Mode::Asleep,
                pos: [
                    -0.04777802367062916,
                    -0.012206376772473283,
                    0.0009193579409831679,
                ],
                vel: [0.0, 0.0, 0.0],
                t_loc: 380.9129434258431,
                last_coll: 380.9126080493101,
                last_partner: u32::MAX,
                chatter_exit: f64::NAN,
                roll_t: 380.9129434258431,
                search_from: f64::NEG_INFINITY,
            },
            [
                0.07933448170640324,
                0.023494032899376047,
                -0.07405046513040571,
            ],
        ), // 437
        (
            Bead {
                mode: Mode::Asleep,
                pos: [
                    -0.04773474700141539,
                    -0.004576864968526927,
                    0.0009258016146946107,
                ],
                vel: [0.0, 0.0, 0.0],
                t_loc: 380.9077032185564,
                last_coll: 380.9077032185564,
                last_partner: u32::MAX,
                chatter_exit: f64::NAN,
                roll_t: 380.9077032185564,
                search_from: f64::NEG_INFINITY,
            },
            [-0.0, 0.0, -0.09823181903761163],
        ), // 781
        (
            Bead {
                mode: Mode::Asleep,
                pos: [
                    -0.049143804371919474,
                    -0.003840193913718437,
                    0.0008152059765858089,
                ],
                vel: [0.0, 0.0, 0.0],
                t_loc: 380.9074849299584,
                last_coll: 380.9074849299584,
                last_partner: 17,
                chatter_exit: f64::NAN,
                roll_t: 380.9074849299584,
                search_from: f64::NEG_INFINITY,
            },
            [-0.0, 0.0, 1.2791699897398485],
        ), // 925
        (
            Bead {
                mode: Mode::Asleep,
                pos: [
                    -0.04631806935514992,
                    -0.005300719493138424,
                    0.0009220224339790343,
                ],
                vel: [0.0, 0.0, 0.0],
                t_loc: 380.9159180019263,
                last_coll: 380.9155230490456,
                last_partner: u32::MAX,
                chatter_exit: f64::NAN,
                roll_t: 380.9159180019263,
                search_from: f64::NEG_INFINITY,
            },
            [0.09434631888494051, 0.02435069582298543, 1.259358890299867],
        ), // 1179
        (
            Bead {
                mode: Mode::Free,
                pos: [
                    -0.04543593108971703,
                    -0.009985085043227586,
                    0.0009227745290924833,
                ],
                vel: [
                    -0.00012257389012339915,
                    0.00020942467974392862,
                    -0.008189376544833338,
                ],
                t_loc: 380.91939044192344,
                last_coll: 380.9193057897807,
                last_partner: u32::MAX,
                chatter_exit: f64::NAN,
                roll_t: 380.9150798673162,
                search_from: f64::NEG_INFINITY,
            },
            [-0.22891842172039334, -0.5255891793055195, 6.419547109482064],
        ), // 1106
        (
            Bead {
                mode: Mode::Asleep,
                pos: [
                    -0.05052470184281272,
                    -0.013138360475848921,
                    0.0008778695094934467,
                ],
                vel: [0.0, 0.0, 0.0],
                t_loc: 380.9176306596072,
                last_coll: 380.9176306596072,
                last_partner: 28,
                chatter_exit: f64::NAN,
                roll_t: 380.9176306596072,
                search_from: f64::NEG_INFINITY,
            },
            [0.0, 0.0, 0.2768720806117416],
        ), // 1302
        (
            Bead {
                mode: Mode::Asleep,
                pos: [
                    -0.04894196649600555,
                    -0.01329017886066192,
                    0.0008888429921776982,
                ],
                vel: [0.0, 0.0, 0.0],
                t_loc: 380.9176792832753,
                last_coll: 380.9176792832753,
                last_partner: u32::MAX,
                chatter_exit: f64::NAN,
                roll_t: 380.9176792832753,
                search_from: f64::NEG_INFINITY,
            },
            [0.0, 0.0, 0.14813982352392374],
        ), // 1984
    ];
    let s = small_rough_scene(beads.len());
    let list: Vec<Bead> = beads.iter().map(|(b, _)| Bead { ..*b }).collect();
    let mut l = layer_from_beads(
        &s,
        plate_40hz_rough_crystal(),
        380.9195368583029,
        RNG,
        &list,
    );
    for (i, (_, w)) in beads.iter().enumerate() {
        l.spin[i] = *w;
    }
    l
}

#[test]
fn free_beads_jammed_at_the_wall_over_a_crystal_row_do_not_stall() {
    // The second rough 40 Hz stall (stall-40hz.txt: 1e6 events in 4.9e-7 s), replayed from the
    // engine's state at the stall (`rough_crystal_stall_40hz`). Free bead 1443 (here 1) rises
    // at 7.5 cm/s relative to the plate at the wall, 78 nm above plate level, 38 nm below the
    // centre of bead 1152 (0), which sits one diameter inside it in a crystal row (1085, 2,
    // touching it horizontally); free bead 763 (7) slides over 1443 and 1341 (16), pressing 1443
    // sideways. Rising, 1443 closes on 1152 along the contact normal (n_z = −2.4e-5) at
    // 1.8e-6 m/s: every contact wakes 1152, which hits 1085 at once and stops with it (both
    // slower than the hop window's rolling resistance, `rolls_to_rest`). Under the TC rule
    // 1152 kept all of its new velocity without rolling, and the exchange took ~2 % of 1443's
    // approach a round: 1e5 events in 6e-13 s under the guard below. Rolling after every pair
    // event (`set_spin_after_pair`) keeps 5/7 of it: the sequence converges ×0.7 a round, and
    // with 763's pushes it ends after ~9e4 events at that instant; the layer then goes on.
    let mut l = rough_crystal_stall_40hz();
    l.set_stall_guard(100_000, STALL_EVENTS_PER_BEAD_S);
    let r = l.try_advance(0.5);
    assert!(r.is_ok(), "{r:?}");
    assert!(l.events() < 150_000, "{} events", l.events());
    assert!(l.max_overlap_m() < 1e-10, "overlap {}", l.max_overlap_m());
    assert!(l.max_plate_penetration_m() < 1e-10);
    assert!(l.max_wall_excess_m() < 1e-12);
}
