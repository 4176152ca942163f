//! Films a simulated scene with the simulated camera and measures the gaseous region's area
//! and perimeter from frame differences (the gas detector), the simulator's ground truth beside
//! every point, and fits β to both series (`shaker sim front` prints what this measures).
//!
//! [`measure_front`] is generic over [`BeadScene`], so it runs on the event-driven layer and on
//! scripted fixtures alike; next to every image-derived point it records the simulator's ground
//! truth (`true_area_cm2`, `true_perimeter_cm`), drawn the same way from the beads displaced
//! between the two frames by more than the camera resolves (`true_min_displacement_m`; see
//! `shaker_sim::camera::truth`), and, for comparison only, the area the simulator's awake flags
//! would give (`awake_area_cm2`).

use std::path::{Path, PathBuf};

use serde::Serialize;
use shaker_sim::camera::{
    BeadScene, CameraConfig, GasRegionSpec, SimCamera, Snapshot, displaced_flags,
    pair_moving_flags, true_gas_region,
};

use shaker_protocols::beta_fit::{
    BetaConfig, BetaFit, FrontSample, GrowthLaw, fit_beta, fit_growth_law,
};
use shaker_protocols::crystal::centres::{CentreConfig, CentreError, CentreFinder};
use shaker_protocols::crystal::{CrystalConfig, crystal_regions, draw, rest_flags};
use shaker_protocols::gas_detector::{PhaseConfig, PhaseDetector, PhaseError};

/// Why a filmed measurement failed.
#[derive(Debug, thiserror::Error)]
pub enum FilmError {
    #[error("camera settings: {0}")]
    Camera(#[from] shaker_sim::camera::CameraConfigError),
    #[error("gas detector: {0}")]
    Detector(#[from] PhaseError),
    #[error("bead-centre finder: {0}")]
    Centres(#[from] CentreError),
    #[error("writing {path}: {message}")]
    Write { path: PathBuf, message: String },
}

/// One measured frame pair.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct FilmedPair {
    /// Time of the later frame since the perturbation (s).
    pub t: f64,
    pub area_cm2: f64,
    pub perimeter_cm: f64,
    pub true_area_cm2: f64,
    pub true_perimeter_cm: f64,
    /// Beads the truth counts as moved (displaced by more than `true_min_displacement_mm`).
    pub true_moved_beads: usize,
    /// Area by the simulator's awake flags (awake at either frame or displaced by 1 % of a
    /// diameter): not the truth, shown for comparison.
    pub awake_area_cm2: f64,
    /// The pipeline's moving-fraction indicator.
    pub moving_fraction: f64,
    /// Fraction of beads the simulator says move (later frame).
    pub true_moving_fraction: f64,
    pub regions: usize,
}

/// Settings of one measurement.
#[derive(Debug, Clone)]
pub struct FrontOptions {
    pub camera: CameraConfig,
    pub phase: PhaseConfig,
    pub duration_s: f64,
    /// Write PNGs here.
    pub frames_dir: Option<PathBuf>,
    /// The truth's displacement cut (m); `None` = what the camera resolves at the detector's
    /// threshold ([`SimCamera::resolvable_displacement_m`]).
    pub truth_min_displacement_m: Option<f64>,
}

/// A measurement: the series plus what was used to get it.
#[derive(Debug, Clone)]
pub struct FrontRun {
    pub points: Vec<FilmedPair>,
    pub mm_per_px: f64,
    pub closing_radius_px: u8,
    pub frames: u64,
    /// The truth's displacement cut used (m).
    pub true_min_displacement_m: f64,
}

/// Films `scene` for `duration_s` from its current time and measures every consecutive pair.
pub fn measure_front<S: BeadScene>(
    scene: &mut S,
    opts: &FrontOptions,
) -> Result<FrontRun, FilmError> {
    let plate_r = scene.plate_radius_m();
    let d = scene.bead_diameter_m();
    let mut cam = SimCamera::new(opts.camera.clone(), plate_r)?;
    let det = PhaseDetector::new(PhaseConfig {
        plate_radius_mm: Some(plate_r * 1e3),
        frame_size_px: Some([opts.camera.width_px, opts.camera.height_px]),
        ..opts.phase.clone()
    })?;
    let k = det.closing_radius_px(cam.mm_per_px());
    let spec = GasRegionSpec {
        closing_radius_m: k as f64 * cam.mm_per_px() * 1e-3,
        min_region_m2: det.config().min_region_cm2 * 1e-4,
        wall_margin_m: det.config().wall_margin_mm * 1e-3,
        ..GasRegionSpec::default()
    };
    let min_move_m = opts
        .truth_min_displacement_m
        .unwrap_or_else(|| cam.resolvable_displacement_m(d, det.config().diff_threshold_dn));
    if let Some(dir) = &opts.frames_dir {
        std::fs::create_dir_all(dir).map_err(|e| write_err(dir, e))?;
    }
    let crystal_finder = CentreFinder::new(CentreConfig {
        bead_diameter_mm: d * 1e3,
        plate_radius_mm: Some(plate_r * 1e3),
        ..CentreConfig::default()
    })?;
    let t0 = scene.time_s();
    let dt = 1.0 / opts.camera.frame_rate_hz;
    let n_frames = (opts.duration_s / dt).round() as u64;
    let mut prev_frame = cam.render(0.0, scene.positions_m(), d);
    let mut prev_pos = scene.positions_m().to_vec();
    let mut prev_moving = scene.moving_flags();
    if let Some(dir) = &opts.frames_dir {
        save_png(dir, "frame", 0, &prev_frame)?;
    }
    let mut points = Vec::new();
    for i in 1..=n_frames {
        // Advance to the frame's time on the original clock (no accumulated rounding).
        let target = t0 + i as f64 * dt;
        scene.advance(target - scene.time_s());
        let frame = cam.render(i as f64 * dt, scene.positions_m(), d);
        let moving = scene.moving_flags();
        let (g, images) = if opts.frames_dir.is_some() {
            let (g, imgs) = det.detect_with_images(&prev_frame, &frame)?;
            (g, Some(imgs))
        } else {
            (det.detect(&prev_frame, &frame)?, None)
        };
        let before = Snapshot {
            positions_m: &prev_pos,
            moving: &prev_moving,
        };
        let after = Snapshot {
            positions_m: scene.positions_m(),
            moving: &moving,
        };
        // Truth: the beads displaced by more than the camera can resolve (see the module docs).
        let moved = displaced_flags(&prev_pos, scene.positions_m(), min_move_m);
        let truth = true_gas_region(
            &[
                Snapshot {
                    positions_m: &prev_pos,
                    moving: &moved,
                },
                Snapshot {
                    positions_m: scene.positions_m(),
                    moving: &moved,
                },
            ],
            d,
            plate_r,
            &spec,
        );
        // The earlier definition (awake at either frame, or displaced by 1 % of a diameter),
        // kept for comparison: it counts motionless awake beads as gas.
        let awake = pair_moving_flags(before, after, 0.01 * d);
        let awake_truth = true_gas_region(
            &[
                Snapshot {
                    positions_m: &prev_pos,
                    moving: &awake,
                },
                Snapshot {
                    positions_m: scene.positions_m(),
                    moving: &awake,
                },
            ],
            d,
            plate_r,
            &spec,
        );
        if let (Some(dir), Some(imgs)) = (&opts.frames_dir, images) {
            save_png(dir, "frame", i, &frame)?;
            let path = dir.join(format!("diff_{i:04}.png"));
            imgs.difference
                .save(&path)
                .map_err(|e| write_err(&path, e))?;
            let path = dir.join(format!("gas_{i:04}.png"));
            imgs.gas.save(&path).map_err(|e| write_err(&path, e))?;
            // The crystalline phase as the image shows it (centres found in both frames).
            let path = dir.join(format!("crystal_{i:04}.png"));
            crystal_overlay(&crystal_finder, &prev_frame, &frame, d)?
                .save(&path)
                .map_err(|e| write_err(&path, e))?;
        }
        let n = moving.len().max(1);
        tracing::info!(
            t_s = g.t_s,
            area_cm2 = g.area_cm2,
            true_area_cm2 = truth.area_cm2,
            perimeter_cm = g.perimeter_cm,
            "frame pair {i}/{n_frames}"
        );
        points.push(FilmedPair {
            t: g.t_s,
            area_cm2: g.area_cm2,
            perimeter_cm: g.perimeter_cm,
            true_area_cm2: truth.area_cm2,
            true_perimeter_cm: truth.perimeter_cm,
            true_moved_beads: truth.moving_beads,
            awake_area_cm2: awake_truth.area_cm2,
            moving_fraction: g.moving_fraction,
            true_moving_fraction: moving.iter().filter(|&&m| m).count() as f64 / n as f64,
            regions: g.regions,
        });
        prev_frame = frame;
        prev_pos.clear();
        prev_pos.extend_from_slice(scene.positions_m());
        prev_moving = moving;
    }
    Ok(FrontRun {
        points,
        mm_per_px: cam.mm_per_px(),
        closing_radius_px: k,
        frames: cam.frames_rendered(),
        true_min_displacement_m: min_move_m,
    })
}

/// The later frame with the crystal drawn on it: beads of ψ6 regions red, other beads at rest
/// blue, moving ones green (`shaker_protocols::crystal`).
fn crystal_overlay(
    finder: &CentreFinder,
    a: &shaker_drivers::Frame,
    b: &shaker_drivers::Frame,
    d: f64,
) -> Result<image::RgbImage, FilmError> {
    let cfg = CrystalConfig::default();
    let ca = finder.find(a)?;
    let cb = finder.find(b)?;
    let rest = rest_flags(&ca, &cb, cfg.rest_d * d);
    let (_, member) = crystal_regions(&cb, &rest, d, &cfg);
    let kind: Vec<u8> = (0..cb.len())
        .map(|i| if member[i] { 2 } else { rest[i] as u8 })
        .collect();
    Ok(draw::overlay(b, &cb, &kind, d))
}

fn write_err(path: &Path, e: impl std::fmt::Display) -> FilmError {
    FilmError::Write {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

fn save_png(dir: &Path, what: &str, i: u64, f: &shaker_drivers::Frame) -> Result<(), FilmError> {
    let path = dir.join(format!("{what}_{i:04}.png"));
    let img = image::GrayImage::from_raw(f.width, f.height, f.pixels.clone())
        .ok_or_else(|| write_err(&path, "frame buffer does not match its size"))?;
    img.save(&path).map_err(|e| write_err(&path, e))
}

/// The fits of one run, image-derived and true.
#[derive(Debug, Clone, Serialize)]
pub struct FrontFits {
    pub beta_cm_per_s: Option<f64>,
    pub beta_err_cm_per_s: Option<f64>,
    pub beta_points: usize,
    /// Why β could not be fitted (e.g. the gas never reached the fit range: the front died).
    pub beta_error: Option<String>,
    pub true_beta_cm_per_s: Option<f64>,
    pub true_beta_err_cm_per_s: Option<f64>,
    pub fit_range_cm2: [f64; 2],
    pub growth_law: Option<GrowthLaw>,
    #[serde(skip)]
    pub beta_fit: Option<BetaFit>,
}

pub fn fit_run(points: &[FilmedPair], cfg: &BetaConfig) -> FrontFits {
    let image: Vec<FrontSample> = points
        .iter()
        .map(|p| FrontSample {
            t_s: p.t,
            area_cm2: p.area_cm2,
            perimeter_cm: p.perimeter_cm,
        })
        .collect();
    let truth: Vec<FrontSample> = points
        .iter()
        .map(|p| FrontSample {
            t_s: p.t,
            area_cm2: p.true_area_cm2,
            perimeter_cm: p.true_perimeter_cm,
        })
        .collect();
    let fit = fit_beta(&image, cfg);
    let tfit = fit_beta(&truth, cfg).ok();
    let growth_law = fit_growth_law(&image, 0.0, cfg.min_area_cm2, cfg.max_area_cm2).ok();
    FrontFits {
        beta_cm_per_s: fit.as_ref().ok().map(|f| f.beta_cm_per_s),
        beta_err_cm_per_s: fit.as_ref().ok().map(|f| f.beta_err_cm_per_s),
        beta_points: fit.as_ref().map(|f| f.points_used).unwrap_or(0),
        beta_error: fit.as_ref().err().map(|e| e.to_string()),
        true_beta_cm_per_s: tfit.as_ref().map(|f| f.beta_cm_per_s),
        true_beta_err_cm_per_s: tfit.as_ref().map(|f| f.beta_err_cm_per_s),
        fit_range_cm2: [cfg.min_area_cm2, cfg.max_area_cm2],
        growth_law,
        beta_fit: fit.ok(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shaker_sim::camera::synthetic::GrowingDisk;

    /// A scripted disk of gas growing at a known front velocity, filmed and measured end to end:
    /// frames → image areas and perimeters → β. The disk's area grows as dA/dt = β_s·P_c with
    /// P_c = 2√(πA) its smooth (disk-equivalent) perimeter, but the measured outline is ragged
    /// on the scale of the movers' steps, so P > P_c and the slope through the origin is
    /// β_s·Σ(P·P_c)/Σ(P²) over the fitted points. Image and truth (independent perimeter
    /// estimators) must agree within 3 % + 2σ, and both with that prediction within 5 % + 2σ.
    #[test]
    fn a_scripted_front_gives_its_velocity() {
        let beta_m_per_s = 0.002; // 0.2 cm/s
        let mut scene = GrowingDisk::new(0.053, 1.59e-3, [0.0, 0.0], 0.008, beta_m_per_s, 4);
        let opts = FrontOptions {
            camera: CameraConfig::default(),
            phase: PhaseConfig::default(),
            duration_s: 18.0,
            frames_dir: None,
            truth_min_displacement_m: None,
        };
        let run = measure_front(&mut scene, &opts).unwrap();
        assert_eq!(run.points.len(), 36);
        assert_eq!(run.frames, 37);
        let cfg = BetaConfig {
            window: 11,
            min_area_cm2: 5.0,
            max_area_cm2: 60.0,
        };
        let fits = fit_run(&run.points, &cfg);
        let (b, e) = (fits.beta_cm_per_s.unwrap(), fits.beta_err_cm_per_s.unwrap());
        let tb = fits.true_beta_cm_per_s.unwrap();
        let used: Vec<_> = fits
            .beta_fit
            .as_ref()
            .unwrap()
            .points
            .iter()
            .filter(|q| q.fitted)
            .collect();
        let (spc, spp) = used.iter().fold((0.0, 0.0), |(a, c), q| {
            let pc = 2.0 * (std::f64::consts::PI * q.area_cm2).sqrt();
            (a + q.perimeter_cm * pc, c + q.perimeter_cm * q.perimeter_cm)
        });
        let predicted = 0.2 * spc / spp;
        eprintln!(
            "scripted β 0.2 cm/s (predicted for the ragged outline {predicted:.4}): \
             image {b:.4} ± {e:.4}, truth {tb:.4}, growth {:?}",
            fits.growth_law
        );
        assert!(
            (b - tb).abs() < 0.03 * tb + 2.0 * e,
            "image β {b} vs true {tb}"
        );
        assert!(
            (b - predicted).abs() < 0.05 * predicted + 2.0 * e,
            "β = {b} ± {e} cm/s, predicted {predicted}"
        );
        assert!(
            (tb - predicted).abs() < 0.05 * predicted + 2.0 * e,
            "true β = {tb}"
        );
        for p in run.points.iter().filter(|p| p.true_area_cm2 > 20.0) {
            assert!((p.area_cm2 / p.true_area_cm2 - 1.0).abs() < 0.10, "{p:?}");
        }
        let g = fits.growth_law.unwrap();
        assert!(g.exponent > 1.0 && g.exponent < 2.5, "{g:?}");
    }

    #[test]
    fn frames_are_written() {
        let dir = std::env::temp_dir().join(format!("shaker-film-test-{}", std::process::id()));
        let mut scene = GrowingDisk::new(0.03, 1.59e-3, [0.0, 0.0], 0.008, 0.002, 5);
        let opts = FrontOptions {
            camera: CameraConfig::default(),
            phase: PhaseConfig::default(),
            duration_s: 1.0,
            frames_dir: Some(dir.clone()),
            truth_min_displacement_m: None,
        };
        let run = measure_front(&mut scene, &opts).unwrap();
        assert_eq!(run.points.len(), 2);
        for name in [
            "frame_0000.png",
            "frame_0002.png",
            "diff_0001.png",
            "gas_0002.png",
        ] {
            let img = image::open(dir.join(name)).unwrap().to_luma8();
            assert_eq!(img.dimensions(), (512, 512), "{name}");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// The real (event-driven) layer, filmed: a front started by a kick on a 3.5 cm plate (the
    /// small scene's beads and settings, ~880 beads) at 80 Hz, 0.93 g, grows past 20 cm² (of
    /// 38 cm²) within a few seconds; once it has, the image-derived area must agree with the
    /// ground truth (beads displaced by more than the camera resolves) within 10 % at every
    /// frame pair (the camera pipeline's stated accuracy). The perimeter is only checked loosely
    /// (within 35 % on average): the simulated front is ragged on the bead scale and the two estimators see
    /// that raggedness differently (docs/physics.md, camera section).
    #[test]
    fn tiny_layer_image_area_matches_truth() {
        let text = include_str!("../../../../scenes/small.toml");
        let tiny = text.replace("radius_cm = 5.3", "radius_cm = 3.5");
        assert_ne!(
            tiny, text,
            "scenes/small.toml no longer sets radius_cm = 5.3"
        );
        let scene = shaker_sim::layer::Scene::from_toml_str(&tiny).unwrap();
        let mut layer = shaker_sim::layer::Layer::new(&scene, 1);
        layer.set_drive(80.0, 0.93);
        layer.perturb_near(0.0, 0.0, 0.3).unwrap();
        let opts = FrontOptions {
            camera: CameraConfig::default(),
            phase: PhaseConfig::default(),
            duration_s: 6.0,
            frames_dir: None,
            truth_min_displacement_m: None,
        };
        let run = measure_front(&mut layer, &opts).unwrap();
        let big: Vec<&FilmedPair> = run
            .points
            .iter()
            .filter(|p| p.true_area_cm2 > 20.0)
            .collect();
        for p in &run.points {
            eprintln!(
                "t {:.1} A {:.2} true {:.2} (awake {:.2}) P {:.1} true {:.1}",
                p.t,
                p.area_cm2,
                p.true_area_cm2,
                p.awake_area_cm2,
                p.perimeter_cm,
                p.true_perimeter_cm
            );
        }
        assert!(
            big.len() >= 3,
            "the front reached 20 cm² at only {} pairs",
            big.len()
        );
        for p in &big {
            assert!((p.area_cm2 / p.true_area_cm2 - 1.0).abs() < 0.10, "{p:?}");
        }
        let fronts: Vec<&&FilmedPair> = big.iter().filter(|p| p.true_perimeter_cm > 5.0).collect();
        if !fronts.is_empty() {
            let rel = fronts
                .iter()
                .map(|p| (p.perimeter_cm / p.true_perimeter_cm - 1.0).abs())
                .sum::<f64>()
                / fronts.len() as f64;
            assert!(rel < 0.35, "mean perimeter disagreement {rel}");
        }
    }

    /// The real layer, filmed: image area against ground truth on the small scene (30 s, the
    /// whole plate melts). About a minute of CPU in release; run with
    /// `cargo test --release -p shaker-daemon --lib sim_front::film -- --ignored`.
    #[test]
    #[ignore]
    fn real_layer_image_area_matches_truth() {
        let scene =
            shaker_sim::layer::Scene::from_toml_str(include_str!("../../../../scenes/small.toml"))
                .unwrap();
        let mut layer = shaker_sim::layer::Layer::new(&scene, 1);
        layer.set_drive(80.0, 0.93);
        layer.perturb_near(0.0, 0.0, 0.3).unwrap();
        let opts = FrontOptions {
            camera: CameraConfig::default(),
            phase: PhaseConfig::default(),
            duration_s: 30.0,
            frames_dir: None,
            truth_min_displacement_m: None,
        };
        let run = measure_front(&mut layer, &opts).unwrap();
        let big: Vec<&FilmedPair> = run
            .points
            .iter()
            .filter(|p| p.true_area_cm2 > 20.0)
            .collect();
        assert!(!big.is_empty(), "the front never reached 20 cm²");
        for p in big {
            assert!((p.area_cm2 / p.true_area_cm2 - 1.0).abs() < 0.10, "{p:?}");
        }
    }
}
