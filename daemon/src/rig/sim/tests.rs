//! The simulated rig's wiring, on a toy layer with known thresholds.

use super::*;
use crate::rig::sim::factory::SimRigFactory;
use shaker_protocols::file::parse_scan;
use shaker_protocols::scan::{Quiet, ScanOptions, ScanPlan, run_scan};
use shaker_protocols::step_runner::execute;
use shaker_protocols::steps::{Observable, OutcomeRule, Step};

/// A mean-field stand-in for the bead layer, for testing the rig's wiring only: the
/// moving count grows logistically above 0.9 g (a_l = 0.9), decays below, and everything
/// moves at ≥ 1 g (a_c = 1). It records the largest fundamental it was given.
#[derive(Clone)]
struct Toy {
    t: f64,
    n: f64,
    m: f64,
    accel_g: f64,
    max_seen_g: f64,
    /// The toy "stalls" (reports a fault) past this time.
    fault_at_s: f64,
    /// Bead centres for the camera (none: the toy cannot be filmed).
    pos: Vec<[f64; 3]>,
}

impl Toy {
    fn new() -> Self {
        Self {
            t: 0.0,
            n: 200.0,
            m: 0.0,
            accel_g: 0.0,
            max_seen_g: 0.0,
            fault_at_s: f64::INFINITY,
            pos: Vec::new(),
        }
    }

    /// A toy with a ring of resting beads on a 1 cm plate, for the camera.
    fn filmable() -> Self {
        let pos = (0..12)
            .map(|k| {
                let phi = k as f64 * std::f64::consts::TAU / 12.0;
                [5e-3 * phi.cos(), 5e-3 * phi.sin(), 0.8e-3]
            })
            .collect();
        Self { pos, ..Self::new() }
    }
}

impl SimLayer for Toy {
    fn set_plate_motion(&mut self, plate: HarmonicPlate) {
        self.accel_g = fundamental_g(&plate);
        self.max_seen_g = self.max_seen_g.max(self.accel_g);
    }
    fn set_drive(&mut self, _f: f64, a: f64) {
        self.accel_g = a;
    }
    fn advance(&mut self, dt: f64) {
        let steps = (dt / 0.01).ceil().max(1.0) as usize;
        let h = dt / steps as f64;
        for _ in 0..steps {
            if self.accel_g >= 1.0 {
                self.m = self.n;
            } else if self.m > 0.0 {
                let r = if self.accel_g > 0.9 { 2.0 } else { -2.0 };
                self.m += h * r * self.m * (1.0 - self.m / self.n).max(0.02);
                if self.m < 0.5 {
                    self.m = 0.0;
                }
                self.m = self.m.min(self.n);
            }
        }
        self.t += dt;
    }
    fn time_s(&self) -> f64 {
        self.t
    }
    fn perturb_near(&mut self, _x: f64, _y: f64, _v: f64) {
        self.m = self.m.max(3.0);
    }
    fn len(&self) -> usize {
        self.n as usize
    }
    fn moving_count(&self) -> usize {
        self.m.round() as usize
    }
    fn bead_diameter_m(&self) -> f64 {
        1.59e-3
    }
    fn positions_m(&self) -> &[[f64; 3]] {
        &self.pos
    }
    fn plate_radius_m(&self) -> f64 {
        if self.pos.is_empty() { 0.0 } else { 0.01 }
    }
    fn fault(&self) -> Option<String> {
        (self.t > self.fault_at_s).then(|| format!("toy stalled at {} s", self.t))
    }
}

fn rig() -> SimRig<Toy> {
    SimRig::new(|_| Toy::new(), SimRigConfig::default(), 7).unwrap()
}

#[test]
fn a_stalled_layer_fails_the_rig_with_the_drive_off() {
    let stalling = || {
        let cfg = SimRigConfig::default();
        SimRig::new(
            |_| Toy {
                fault_at_s: 0.5,
                ..Toy::new()
            },
            cfg,
            7,
        )
        .unwrap()
    };
    // Drive off (no control loop running), then through the loop.
    let mut r = stalling();
    let e = r.advance(1.0).unwrap_err();
    assert!(matches!(e, RigError::Simulation(_)), "{e}");
    let mut r = stalling();
    let e = r
        .set_accel_from_below(80.0, 0.93, 0.5)
        .and_then(|_| r.advance(1.0))
        .unwrap_err();
    assert!(matches!(e, RigError::Simulation(_)), "{e}");
    assert_eq!(r.commanded_accel_g(), 0.0);
}

#[test]
fn gamma_is_approached_from_below_through_the_loop() {
    let mut r = rig();
    r.quench(&Quench::paper(80.0)).unwrap();
    let mut max_g: f64 = 0.0;
    r.set_accel_from_below(80.0, 0.93, 0.5).unwrap();
    for _ in 0..40 {
        r.advance(0.1).unwrap();
        max_g = max_g.max(r.true_fundamental_g());
    }
    let g = r.true_fundamental_g();
    // The loop holds within its 1 % settle band and does not overshoot by more.
    assert!((g - 0.93).abs() < 0.01 * 0.93, "{g}");
    assert!(max_g < 0.93 * 1.01, "overshoot to {max_g}");
    // The layer saw the shaker's true plate, not the request.
    assert!(
        (r.layer().accel_g - g).abs() < 0.01,
        "{}",
        r.layer().accel_g
    );
    r.drive_off().unwrap();
    assert_eq!(r.commanded_accel_g(), 0.0);
    assert!(r.observe(Observable::GroundTruth).unwrap().settled);
}

#[test]
fn the_layer_hook_sees_every_update_each_idle_interval_and_each_new_layer() {
    use std::sync::Mutex;
    let seen: Arc<Mutex<Vec<(f64, bool)>>> = Arc::default();
    let mut r = rig();
    let s = seen.clone();
    r.set_layer_hook(
        0.5,
        Box::new(move |l: &Toy, t, replaced| {
            s.lock().unwrap().push((t, replaced));
            // The layer has caught up with the rig's clock when the hook sees it.
            assert!(l.t > 0.0 || t == 0.0);
        }),
    );
    // Drive off: 2 s in pieces of at most 0.5 s.
    r.advance(2.0).unwrap();
    assert_eq!(seen.lock().unwrap().len(), 4);
    r.quench(&Quench::paper(80.0)).unwrap();
    assert!(seen.lock().unwrap().iter().any(|&(_, replaced)| replaced));
    // Drive on: once per control update (50 ms blocks).
    r.set_drive(80.0, 0.5).unwrap();
    let before = seen.lock().unwrap().len();
    r.advance(1.0).unwrap();
    let n = seen.lock().unwrap().len() - before;
    assert!(
        (19..=21).contains(&n),
        "{n} hook calls in 1 s of 50 ms updates"
    );
    let v = seen.lock().unwrap();
    assert!(
        v.windows(2).all(|w| w[1].0 >= w[0].0),
        "rig time never goes back"
    );
}

#[test]
fn quenches_reuse_snapshots_and_keep_lab_time() {
    let mut r = rig();
    let q = Quench::paper(80.0);
    let t0 = r.time_s();
    for _ in 0..3 {
        r.quench(&q).unwrap();
    }
    let s = r.stats();
    assert_eq!((s.quenches_simulated, s.snapshot_restores), (2, 1));
    assert!(r.time_s() - t0 >= 3.0 * q.duration_s);
}

#[test]
fn a_request_below_the_loop_start_level_is_held_once_it_stops_changing() {
    let mut r = rig();
    r.set_accel_from_below(80.0, 0.2, 0.5).unwrap();
    assert!(r.true_fundamental_g() < 0.2 * 1.01);
    r.advance(3.0).unwrap();
    let g = r.true_fundamental_g();
    assert!((g - 0.2).abs() < 0.01 * 0.2, "{g}");
}

/// The rig films the real layer (a 3.5 cm plate with the small scene's beads): at rest with
/// the drive off the phase detector sees no gas; 3 s after a kick at 0.93 g it sees the
/// front (the tiny-layer test in `cli::sim_front` checks such areas against the truth).
#[test]
fn the_phase_detector_films_the_real_layer() {
    let small = include_str!("../../../../scenes/small.toml");
    // The plate radius must be there to be replaced, else this films the 5.3 cm plate.
    assert!(
        small.contains("radius_cm = 5.3"),
        "scenes/small.toml no longer says radius_cm = 5.3"
    );
    let text = small.replace("radius_cm = 5.3", "radius_cm = 3.5");
    let scene = shaker_sim::layer::Scene::from_toml_str(&text).unwrap();
    let mut rig = SimRig::new(
        move |s| shaker_sim::layer::Layer::new(&scene, s),
        SimRigConfig::default(),
        1,
    )
    .unwrap();
    let still = rig.observe(Observable::PhaseDetector).unwrap();
    assert_eq!(still.gas_area_cm2, Some(0.0), "{still:?}");
    assert!(still.t_s > 0.0, "observing takes a frame interval");
    rig.set_accel_from_below(80.0, 0.93, 2.0).unwrap();
    rig.perturb(&PerturbKick {
        x_cm: 0.0,
        y_cm: 0.0,
        speed_m_per_s: 0.3,
    })
    .unwrap();
    rig.advance(3.0).unwrap();
    let obs = rig.observe(Observable::PhaseDetector).unwrap();
    let a = obs.gas_area_cm2.unwrap();
    assert!(a > 5.0 && obs.gas_cover() > 0.05, "{obs:?}");
    // Some beads moved, fewer than the closed region's share of the plate suggests; the
    // simulator's own reading rides along, and it too sees beads awake.
    assert!(obs.moving_fraction > 0.0 && obs.moving_fraction < obs.gas_cover() + 0.05);
    assert!(
        obs.truth.is_some_and(|t| t.moving_fraction > 0.0),
        "{obs:?}"
    );
    assert!(!obs.settled);
    let f = rig.capture_frame().unwrap();
    assert_eq!((f.width, f.height), (512, 512));
}

#[test]
fn over_limit_drive_is_refused_and_leaves_the_drive_off() {
    let mut r = rig();
    r.set_accel_from_below(80.0, 0.5, 0.5).unwrap();
    let e = r.set_drive(80.0, 3.2).unwrap_err();
    assert!(e.to_string().contains("refused"), "{e}");
    assert_eq!(r.commanded_accel_g(), 0.0);
}

#[test]
fn a_l_trials_on_the_toy_layer_decide_early_both_ways() {
    let trial = |a: f64| {
        vec![
            Step::Quench(Quench::paper(80.0)),
            Step::SetAccel {
                freq_hz: 80.0,
                accel_g: a,
                approach_rate_g_per_s: 0.5,
            },
            Step::Wait { duration_s: 1.0 },
            Step::Perturb {
                x_cm: 0.0,
                y_cm: 0.0,
                speed_m_per_s: 0.5,
            },
            Step::Observe {
                observable: Observable::GroundTruth,
                rule: OutcomeRule::paper_a_l(),
                sample_every_s: 0.5,
            },
            Step::DriveOff,
        ]
    };
    let mut r = rig();
    let lo = execute(&mut r, &trial(0.85)).unwrap().verdict.unwrap();
    let hi = execute(&mut r, &trial(0.95)).unwrap().verdict.unwrap();
    assert!(!lo.positive && lo.early, "{lo:?}");
    assert!(hi.positive && hi.early, "{hi:?}");
}

#[test]
fn scan_on_the_toy_layer_finds_its_thresholds_through_the_loop() {
    // The toy layer has no bead positions to film: decided by its moving count.
    let text = r#"
frequencies_hz = [60, 100]
observable = "ground_truth"
[a_l]
range_g = [0.80, 1.00]
perturb = { x_cm = 0.0, y_cm = 0.0, speed_m_per_s = 0.5 }
persist_s = 20.0
[a_c]
range_g = [0.90, 1.05]
window_s = 10.0
"#;
    let plan =
        ScanPlan::from_file(&parse_scan(text, std::path::Path::new("t.toml")).unwrap()).unwrap();
    let f = SimRigFactory::new(|_| Toy::new(), SimRigConfig::default(), 3);
    let opts = ScanOptions {
        workers: 2,
        ..Default::default()
    };
    let res = run_scan(&plan, &f, &Quiet, &opts).unwrap();
    for r in &res.results {
        // Toy thresholds: a_l = 0.9, a_c = 1.0 in *true* plate acceleration; the loop
        // holds Γ to ≪ 0.01 g, so the searches land within their 0.01 g intervals.
        assert!((r.a_l.estimate - 0.9).abs() < 0.01, "{r:?}");
        assert!((r.a_c.estimate - 1.0).abs() < 0.01, "{r:?}");
    }
}

/// The rig stops where it is asked to (to one accelerometer sample), not at the end of the
/// loop's next 50 ms demodulation window, and the loop holds Γ while it is advanced in pieces
/// that do not divide the window. At 15 frames/s a window-bound rig stepped 0.1 s per frame.
#[test]
fn the_rig_stops_at_the_asked_time_not_at_the_next_window() {
    use shaker_drivers::Accelerometer;
    for (f, fps) in [(40.0, 15.0), (80.0, 6.0), (80.0, 12.0)] {
        let mut r = rig();
        r.quench(&Quench::paper(f)).unwrap();
        r.set_accel_from_below(f, 0.93, 0.5).unwrap();
        r.advance(2.0).unwrap();
        let sample_s = 1.0 / r.plant().sample_rate_hz();
        let t0 = r.time_s();
        let n = 45;
        for i in 1..=n {
            let before = r.time_s();
            r.advance(1.0 / fps).unwrap();
            let step = r.time_s() - before;
            // One frame interval, rounded to a sample.
            assert!(
                (step - 1.0 / fps).abs() <= 0.5 * sample_s + 1e-9,
                "{f} Hz, {fps} frames/s, frame {i}: the rig advanced {step} s"
            );
            // The layer (what the camera films) stands at the rig's clock; the shaker is at
            // most one 50 ms window ahead.
            let layer_at = r.layer().t + r.offset_s;
            assert!((layer_at - r.time_s()).abs() < 1e-9, "layer at {layer_at}");
            let ahead = r.plant().time_s() - r.time_s();
            assert!(
                (-1e-9..0.05 + 1e-9).contains(&ahead),
                "shaker {ahead} s ahead"
            );
        }
        // No drift over the run beyond the per-frame rounding.
        let total = r.time_s() - t0;
        assert!(
            (total - n as f64 / fps).abs() <= n as f64 * 0.5 * sample_s + 1e-9,
            "{total}"
        );
        let g = r.true_fundamental_g();
        assert!(
            (g - 0.93).abs() < 0.01 * 0.93,
            "{f} Hz: Γ = {g} after odd-sized steps"
        );
    }
}

/// The front-velocity protocol films at the frame rate its point asks for: every frame pairs
/// with the one before (none refused as "a frame missing in between") and the frames are one
/// frame interval apart. A toy layer of a few beads on a 1 cm plate stands in for the layer.
#[test]
fn the_front_velocity_protocol_films_at_the_asked_frame_rate() {
    use shaker_protocols::front_velocity::{measure_point, parse_front_velocity};
    let text = r#"
name = "timing"
points = [
  { freq_hz = 40.0, accel_g = 0.93, frame_rate_hz = 15.0 },
  { freq_hz = 80.0, accel_g = 0.93, frame_rate_hz = 6.0 },
]
observe_s = 3.0
perturb = { x_cm = 0.0, y_cm = 0.0, speed_m_per_s = 0.3 }
"#;
    let file = parse_front_velocity(
        text,
        std::path::Path::new("t.toml"),
        &SimRigConfig::default().limits,
    )
    .unwrap();
    let mut r = SimRig::new(|_| Toy::filmable(), SimRigConfig::default(), 7).unwrap();
    for p in &file.points {
        let res = measure_point(&mut r, &file, p).unwrap();
        let fps = p.frame_rate_hz.unwrap();
        let frames = (file.observe_s * fps).round() as usize + 1;
        assert_eq!(res.frames_skipped, 0, "{} Hz: {res:?}", p.freq_hz);
        assert_eq!(res.pairs_measured, frames - 1, "{} Hz", p.freq_hz);
        for w in res.series.windows(2) {
            let dt = w[1].t_s - w[0].t_s;
            assert!(
                (dt - 1.0 / fps).abs() < 1e-3,
                "{} Hz at {fps} frames/s: frames {dt} s apart",
                p.freq_hz
            );
        }
    }
}

#[test]
fn an_approach_from_below_ends_with_the_loop_holding_the_target() {
    let mut r = rig();
    // The plate is at Γ when the step returns: the loop holds it (setpoint there, amplitude in
    // the settle band), which the ramp's last request alone does not give.
    r.set_accel_from_below(80.0, 0.93, 1.0).unwrap();
    assert_eq!(r.loop_state(), Some(LoopState::Holding));
    let g = r.true_fundamental_g();
    assert!((g / 0.93 - 1.0).abs() < 0.01, "{g} g");
    // The same from a lower Γ at the same frequency.
    r.set_accel_from_below(80.0, 0.98, 1.0).unwrap();
    assert_eq!(r.loop_state(), Some(LoopState::Holding));
    // Without the hold, the ramp's end finds the loop still ramping: what the hold adds.
    let mut bare = rig();
    bare.set_drive(80.0, 0.0).unwrap();
    bare.ramp(80.0, 0.93, 1.0, None, Observable::GroundTruth)
        .unwrap();
    assert_ne!(bare.loop_state(), Some(LoopState::Holding));
}

/// The small scene's beads on a 2 cm plate, quenched for 1 s: cheap real layers for the pool.
fn tiny_layer_rig(seed: u64, pool_every_s: f64) -> SimRig<shaker_sim::layer::Layer> {
    let small = include_str!("../../../../scenes/small.toml");
    assert!(small.contains("radius_cm = 5.3"), "scenes/small.toml moved");
    let scene = shaker_sim::layer::Scene::from_toml_str(
        &small.replace("radius_cm = 5.3", "radius_cm = 2.0"),
    )
    .unwrap();
    let cfg = SimRigConfig {
        pool_every_s: Some(pool_every_s),
        ..SimRigConfig::default()
    };
    SimRig::new(move |s| shaker_sim::layer::Layer::new(&scene, s), cfg, seed).unwrap()
}

fn short_quench() -> Quench {
    Quench {
        duration_s: 1.0,
        ..Quench::paper(80.0)
    }
}

/// A pool gives every quench a resting state of its own (one warm-up, then a branch per
/// quench), keeps lab time as a full quench does, and the same seed gives the same states.
#[test]
fn a_quench_pool_gives_every_quench_a_state_of_its_own() {
    let q = short_quench();
    let states = |seed| {
        let mut r = tiny_layer_rig(seed, 0.2);
        let mut out = Vec::new();
        for _ in 0..3 {
            let t0 = r.time_s();
            r.quench(&q).unwrap();
            assert!(r.time_s() - t0 >= q.duration_s, "a quench takes lab time");
            assert_eq!(r.layer().moving_count(), 0, "a quenched layer rests");
            out.push(r.layer().positions_m().to_vec());
        }
        let s = r.stats();
        assert_eq!((s.quenches_simulated, s.pool_branches), (1, 3), "{s:?}");
        out
    };
    let a = states(7);
    assert_ne!(a[0], a[1]);
    assert_ne!(a[1], a[2]);
    assert_eq!(a, states(7), "same seed, same states");
}

/// Two rigs of one factory share the warm-up of a frequency but not their branches: the
/// second rig's first state differs from the first rig's.
#[test]
fn rigs_of_a_factory_share_the_warm_up_and_part_after_it() {
    let small = include_str!("../../../../scenes/small.toml");
    let scene = shaker_sim::layer::Scene::from_toml_str(
        &small.replace("radius_cm = 5.3", "radius_cm = 2.0"),
    )
    .unwrap();
    let cfg = SimRigConfig {
        pool_every_s: Some(0.2),
        ..SimRigConfig::default()
    };
    use shaker_protocols::scan::RigFactory;
    let f = SimRigFactory::new(move |s| shaker_sim::layer::Layer::new(&scene, s), cfg, 3);
    let q = short_quench();
    let (mut a, mut b) = (f.make_slot(80.0, 0).unwrap(), f.make_slot(80.0, 1).unwrap());
    a.quench(&q).unwrap();
    b.quench(&q).unwrap();
    assert_eq!(b.stats().quenches_shared, 1, "the warm-up is shared");
    assert_eq!(b.stats().quenches_simulated, 0);
    assert_ne!(a.layer().positions_m(), b.layer().positions_m());
}
