//! The detector against the simulator's ground truth on synthetic layers, and bad frames.

use super::*;
use shaker_sim::camera::synthetic::{amorphous_layer, displace_disk};
use shaker_sim::camera::{CameraConfig, GasRegionSpec, SimCamera, Snapshot, true_gas_region};

const D: f64 = 1.59e-3;

struct Pair {
    a: Frame,
    b: Frame,
    truth_area: f64,
    truth_perimeter: f64,
    det: PhaseDetector,
}

/// A resting layer at coverage 0.5 with a disk of radius `gas_r` (m) at `centre` set moving
/// (each mover stepping `step` m between frames), filmed 0.5 s apart.
fn pair(plate_r: f64, gas_r: f64, centre: [f64; 2], step: f64, seed: u64) -> Pair {
    let pos = amorphous_layer(0.5, plate_r, D, seed);
    let (moved, moving) = displace_disk(&pos, centre, gas_r, step, plate_r, seed + 1);
    let mut cam = SimCamera::new(
        CameraConfig {
            seed,
            ..CameraConfig::default()
        },
        plate_r,
    )
    .unwrap();
    let a = cam.render(0.0, &pos, D);
    let b = cam.render(0.5, &moved, D);
    let det = PhaseDetector::new(PhaseConfig {
        plate_radius_mm: Some(plate_r * 1e3),
        ..PhaseConfig::default()
    })
    .unwrap();
    let cfg = det.config();
    let spec = GasRegionSpec {
        closing_radius_m: det.closing_radius_px(a.mm_per_px) as f64 * a.mm_per_px * 1e-3,
        min_region_m2: cfg.min_region_cm2 * 1e-4,
        wall_margin_m: cfg.wall_margin_mm * 1e-3,
        ..GasRegionSpec::default()
    };
    let snaps = [
        Snapshot {
            positions_m: &pos,
            moving: &moving,
        },
        Snapshot {
            positions_m: &moved,
            moving: &moving,
        },
    ];
    let t = true_gas_region(&snaps, D, plate_r, &spec);
    Pair {
        a,
        b,
        truth_area: t.area_cm2,
        truth_perimeter: t.perimeter_cm,
        det,
    }
}

fn check_against_truth(p: &Pair, label: &str) -> GasRegion {
    let g = p.det.detect(&p.a, &p.b).unwrap();
    let ea = g.area_cm2 / p.truth_area - 1.0;
    let ep = g.perimeter_cm / p.truth_perimeter - 1.0;
    eprintln!(
        "{label}: area {:.2} vs true {:.2} cm² ({:+.1} %), perimeter {:.2} vs {:.2} cm ({:+.1} %)",
        g.area_cm2,
        p.truth_area,
        100.0 * ea,
        g.perimeter_cm,
        p.truth_perimeter,
        100.0 * ep
    );
    // The detector's stated accuracy: within 10 % once A > 20 cm².
    assert!(ea.abs() < 0.10, "{label}: area off by {:.1} %", 100.0 * ea);
    assert!(
        ep.abs() < 0.10,
        "{label}: perimeter off by {:.1} %",
        100.0 * ep
    );
    g
}

#[test]
fn small_plate_gas_disk_matches_ground_truth() {
    // Small scene: ~2,000 beads on a 5.3 cm plate, 0.215 mm/px. A ≈ 21 and 50 cm².
    let p = pair(0.053, 0.026, [0.005, -0.004], 3e-3, 11);
    let g = check_against_truth(&p, "small, r = 2.6 cm");
    assert!(p.truth_area > 20.0);
    assert_eq!(g.regions, 1);
    assert!(g.moving_fraction > 0.1 && g.moving_fraction < 0.45);
    let p = pair(0.053, 0.04, [0.0, 0.0], 3e-3, 12);
    check_against_truth(&p, "small, r = 4 cm (touches the wall)");
}

#[test]
fn paper_plate_gas_disk_matches_ground_truth() {
    // Paper scene: 32 cm plate at 0.65 mm/px, a bead is 2.4 px across. A ≈ 21 and 200 cm².
    let p = pair(0.16, 0.026, [0.03, 0.02], 3e-3, 21);
    assert!(p.truth_area > 20.0);
    check_against_truth(&p, "paper, r = 2.6 cm");
    let p = pair(0.16, 0.08, [-0.02, 0.0], 3e-3, 22);
    check_against_truth(&p, "paper, r = 8 cm");
}

#[test]
fn a_resting_layer_has_no_gas() {
    let p = pair(0.053, 0.0, [0.0, 0.0], 0.0, 5);
    let g = p.det.detect(&p.a, &p.b).unwrap();
    assert_eq!(g.area_cm2, 0.0);
    assert_eq!(g.perimeter_cm, 0.0);
    assert_eq!(g.regions, 0);
    assert!(g.moving_fraction < 1e-3);
}

#[test]
fn the_wall_is_not_front() {
    // A gas disk cut by the wall: its perimeter is the arc inside the plate only, shorter than
    // the closed outline. Compared with the truth, which excludes the wall the same way.
    let p = pair(0.053, 0.03, [0.04, 0.0], 3e-3, 7);
    let g = check_against_truth(&p, "small, at the wall");
    let no_wall = PhaseDetector::new(PhaseConfig::default()).unwrap();
    let g_all = no_wall.detect(&p.a, &p.b).unwrap();
    assert!(g_all.perimeter_cm > g.perimeter_cm + 2.0);
    assert_eq!(g_all.area_cm2, g.area_cm2);
}

fn frames() -> (PhaseDetector, Frame, Frame) {
    let p = pair(0.053, 0.02, [0.0, 0.0], 3e-3, 9);
    (p.det, p.a, p.b)
}

#[test]
fn bad_frames_are_refused() {
    let (det, a, b) = frames();
    assert!(det.detect(&a, &b).is_ok());

    let mut short = b.clone();
    short.pixels.pop();
    assert!(matches!(
        det.detect(&a, &short),
        Err(PhaseError::Layout(FrameLayoutError::PixelCount { .. }))
    ));

    let small = Frame {
        width: 256,
        height: 256,
        pixels: b.pixels[..256 * 256].to_vec(),
        ..b.clone()
    };
    let e = det.detect(&a, &small).unwrap_err();
    assert!(matches!(e, PhaseError::SizeMismatch { .. }));
    assert!(e.to_string().contains("256×256"), "{e}");
    // Both frames cropped alike: only a detector that knows the camera's size refuses them.
    let small_a = Frame {
        width: 256,
        height: 256,
        pixels: a.pixels[..256 * 256].to_vec(),
        ..a.clone()
    };
    assert!(det.detect(&small_a, &small).is_ok());
    let sized = PhaseDetector::new(PhaseConfig {
        frame_size_px: Some([512, 512]),
        ..det.config().clone()
    })
    .unwrap();
    assert!(sized.detect(&a, &b).is_ok());
    let e = sized.detect(&small_a, &small).unwrap_err();
    assert!(matches!(e, PhaseError::WrongSize { w: 256, .. }), "{e}");
    assert!(e.to_string().contains("512×512"), "{e}");

    let black = Frame {
        pixels: vec![0; b.pixels.len()],
        ..b.clone()
    };
    assert!(matches!(
        det.detect(&a, &black),
        Err(PhaseError::AllBlack { max_dn: 0, .. })
    ));
    // Lens cap with sensor noise: still black.
    let dim = Frame {
        pixels: b.pixels.iter().map(|&p| p / 10).collect(),
        ..b.clone()
    };
    assert!(matches!(
        det.detect(&a, &dim),
        Err(PhaseError::AllBlack { .. })
    ));

    let white = Frame {
        pixels: b.pixels.iter().map(|&p| p.saturating_mul(8)).collect(),
        ..b.clone()
    };
    let e = det.detect(&a, &white).unwrap_err();
    assert!(matches!(e, PhaseError::Saturated { .. }), "{e}");

    let rescaled = Frame {
        mm_per_px: b.mm_per_px * 1.01,
        ..b.clone()
    };
    assert!(matches!(
        det.detect(&a, &rescaled),
        Err(PhaseError::ScaleMismatch { .. })
    ));
    assert!(matches!(
        det.detect(&b, &a),
        Err(PhaseError::TimeOrder { .. })
    ));
    assert!(matches!(
        det.detect(&a, &a),
        Err(PhaseError::TimeOrder { .. })
    ));

    // A missing frame between two delivered ones: the gap is caught.
    let gappy = PhaseDetector::new(PhaseConfig {
        max_dt_s: Some(0.75),
        ..det.config().clone()
    })
    .unwrap();
    let late = Frame {
        t_s: 1.0,
        ..b.clone()
    };
    assert!(gappy.detect(&a, &b).is_ok());
    assert!(matches!(
        gappy.detect(&a, &late),
        Err(PhaseError::Gap { .. })
    ));
}

#[test]
fn bad_settings_are_refused() {
    for cfg in [
        PhaseConfig {
            closing_radius_mm: -1.0,
            ..PhaseConfig::default()
        },
        PhaseConfig {
            plate_radius_mm: Some(0.0),
            ..PhaseConfig::default()
        },
        PhaseConfig {
            max_dt_s: Some(f64::NAN),
            ..PhaseConfig::default()
        },
    ] {
        assert!(matches!(
            PhaseDetector::new(cfg),
            Err(PhaseError::Config { .. })
        ));
    }
}

#[test]
fn images_match_the_measurement() {
    let (det, a, b) = frames();
    let (g, imgs) = det.detect_with_images(&a, &b).unwrap();
    let on = imgs.gas.pixels().filter(|p| p.0[0] == 255).count() as f64;
    assert!((on * a.pixel_area_cm2() - g.area_cm2).abs() < 1e-9);
    assert_eq!(imgs.difference.dimensions(), (a.width, a.height));
}
