//! `shaker sim front`: film a perturbed layer with the simulated camera, measure the gaseous
//! region's area and perimeter from frame differences, and fit the front velocity β.
//!
//! The measurement is [`film`] (the simulated camera over the simulated layer, the same phase
//! detector and β fit as the lab's); this file parses the arguments, prepares the layer, prints
//! the report and draws the plot.

pub mod film;

use std::path::PathBuf;

use anyhow::Context;
use film::{FilmedPair, FrontFits, FrontOptions, fit_run, measure_front};
use serde::Serialize;
use shaker_protocols::beta_fit::BetaConfig;
use shaker_protocols::gas_detector::PhaseConfig;
use shaker_sim::camera::CameraConfig;

#[derive(Debug, clap::Args)]
pub struct FrontArgs {
    /// Scene file (TOML), e.g. scenes/small.toml.
    #[arg(long)]
    pub scene: PathBuf,
    /// Drive frequency (Hz).
    #[arg(long, default_value_t = 80.0)]
    pub freq: f64,
    /// Peak plate acceleration Γ (g).
    #[arg(long, default_value_t = 0.93)]
    pub accel: f64,
    /// Filmed time after the perturbation (s).
    #[arg(long, default_value_t = 30.0)]
    pub duration: f64,
    /// Seed of the layer, the perturbation and the camera noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Preparation before the drive is set: `none` (beads placed at rest) or `quench`.
    #[arg(long, default_value = "none")]
    pub prepare: Prepare,
    /// Where to perturb, "X,Y" in cm from the plate centre.
    #[arg(long, value_parser = parse_point, allow_hyphen_values = true, default_value = "0,0")]
    pub perturb_at: (f64, f64),
    /// Kick speed of the perturbed bead (m/s).
    #[arg(long, default_value_t = 0.3)]
    pub perturb_speed: f64,
    /// Camera frame rate (frames/s): 2 as the paper's slow camera, up to 60.
    #[arg(long, default_value_t = 2.0)]
    pub fps: f64,
    /// Image scale (mm/px); default: the plate fills the 512×512 image.
    #[arg(long)]
    pub mm_per_px: Option<f64>,
    /// Closing radius of the gas region (mm).
    #[arg(long, default_value_t = 4.0)]
    pub closing_mm: f64,
    /// β is fitted over smoothed areas in [min, max] cm²; default: the paper's 50–400 cm² of
    /// 804 cm², scaled to the plate.
    #[arg(long)]
    pub fit_min_cm2: Option<f64>,
    #[arg(long)]
    pub fit_max_cm2: Option<f64>,
    /// The ground truth counts a bead as moving if it was displaced between the two frames by
    /// more than this (mm); default: the smallest shift the camera resolves at the threshold.
    #[arg(long)]
    pub truth_min_move_mm: Option<f64>,
    /// Print JSON on stdout.
    #[arg(long)]
    pub json: bool,
    /// Write the frames, difference/gas images and crystal overlays (PNG) into this directory.
    #[arg(long)]
    pub frames: Option<PathBuf>,
    /// Draw A(t) and dA/dt against P (SVG).
    #[arg(long)]
    pub plot: Option<PathBuf>,
}

// The layer commands share how a run is prepared and how a point on the plate is written.
pub use super::sim_layer::Prepare;
use super::sim_layer::parse_point;

#[derive(Debug, Serialize)]
struct Report<'a> {
    scene: String,
    beads: usize,
    freq_hz: f64,
    accel_g: f64,
    duration_s: f64,
    seed: u64,
    fps: f64,
    mm_per_px: f64,
    closing_radius_px: u8,
    true_min_displacement_mm: f64,
    plate_area_cm2: f64,
    #[serde(flatten)]
    fits: &'a FrontFits,
    wall_time_s: f64,
    series: &'a [FilmedPair],
}

pub fn run(args: FrontArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.duration.is_finite() && args.duration > 0.0,
        "--duration must be positive, got {}",
        args.duration
    );
    anyhow::ensure!(
        args.fps > 0.0 && args.fps <= 60.0,
        "--fps must be in (0, 60], got {}",
        args.fps
    );
    let started = std::time::Instant::now();
    let mut layer = crate::cli::sim_front::layer_scene::prepare(&args)?;
    let opts = FrontOptions {
        camera: CameraConfig {
            frame_rate_hz: args.fps,
            mm_per_px: args.mm_per_px,
            seed: args.seed,
            ..CameraConfig::default()
        },
        phase: PhaseConfig {
            closing_radius_mm: args.closing_mm,
            ..PhaseConfig::default()
        },
        duration_s: args.duration,
        frames_dir: args.frames.clone(),
        truth_min_displacement_m: args.truth_min_move_mm.map(|mm| mm * 1e-3),
    };
    let run = measure_front(&mut layer, &opts)?;
    let plate_r = layer.plate_radius_m();
    let plate_area_cm2 = std::f64::consts::PI * (plate_r * 100.0).powi(2);
    let mut cfg = BetaConfig::for_plate_area(plate_area_cm2);
    if let Some(v) = args.fit_min_cm2 {
        cfg.min_area_cm2 = v;
    }
    if let Some(v) = args.fit_max_cm2 {
        cfg.max_area_cm2 = v;
    }
    let fits = fit_run(&run.points, &cfg);
    if let Some(path) = &args.plot {
        draw_plot(path, &run.points, &fits, args.freq, args.accel)
            .with_context(|| format!("drawing {}", path.display()))?;
    }
    let report = Report {
        scene: args.scene.display().to_string(),
        beads: layer.len(),
        freq_hz: args.freq,
        accel_g: args.accel,
        duration_s: args.duration,
        seed: args.seed,
        fps: args.fps,
        mm_per_px: run.mm_per_px,
        closing_radius_px: run.closing_radius_px,
        true_min_displacement_mm: run.true_min_displacement_m * 1e3,
        plate_area_cm2,
        fits: &fits,
        wall_time_s: started.elapsed().as_secs_f64(),
        series: &run.points,
    };
    if args.json {
        super::output::print_json(&report)
    } else {
        match (fits.beta_cm_per_s, fits.beta_err_cm_per_s) {
            (Some(b), Some(e)) => println!(
                "beta = {b:.4} ± {e:.4} cm/s ({} points; true {:?})",
                fits.beta_points, fits.true_beta_cm_per_s
            ),
            _ => println!(
                "beta: not fitted ({})",
                fits.beta_error.as_deref().unwrap_or("?")
            ),
        }
        for p in &run.points {
            println!(
                "t {:6.2} s  A {:8.2} cm² (true {:8.2})  P {:7.2} cm (true {:7.2})",
                p.t, p.area_cm2, p.true_area_cm2, p.perimeter_cm, p.true_perimeter_cm
            );
        }
        Ok(())
    }
}

mod layer_scene {
    //! The event-driven layer as the filmed scene.
    use super::{FrontArgs, Prepare};
    use anyhow::Context;
    use shaker_sim::layer::{Layer, Scene};

    pub fn prepare(args: &FrontArgs) -> anyhow::Result<Layer> {
        let scene = Scene::from_file(&args.scene)
            .with_context(|| format!("reading scene {}", args.scene.display()))?;
        let mut layer = Layer::new(&scene, args.seed);
        if args.prepare == Prepare::Quench {
            let q = layer.quench();
            anyhow::ensure!(
                q.all_asleep,
                "the quench did not bring every bead to rest within the scene's max_cooling_s"
            );
        } else if args.prepare == Prepare::Gas {
            anyhow::bail!("--prepare gas starts from a gas: there is no front to measure");
        }
        layer.set_drive(args.freq, args.accel);
        let (x, y) = args.perturb_at;
        layer
            .perturb_near(x, y, args.perturb_speed)
            .context("the scene has no beads to perturb")?;
        Ok(layer)
    }
}

/// The run's figure ([`crate::cli::plot::front_run`]).
fn draw_plot(
    path: &std::path::Path,
    pts: &[FilmedPair],
    fits: &FrontFits,
    freq_hz: f64,
    accel_g: f64,
) -> anyhow::Result<()> {
    use crate::cli::plot::front_run::{AreaPoint, FrontRun, draw};
    let points: Vec<AreaPoint> = pts
        .iter()
        .map(|p| AreaPoint {
            t: p.t,
            area_cm2: p.area_cm2,
            true_area_cm2: p.true_area_cm2,
        })
        .collect();
    draw(
        path,
        &FrontRun {
            points: &points,
            growth_law: fits.growth_law.as_ref(),
            beta_fit: fits.beta_fit.as_ref(),
            beta_cm_per_s: fits.beta_cm_per_s,
            beta_err_cm_per_s: fits.beta_err_cm_per_s,
            freq_hz,
            accel_g,
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use shaker_sim::camera::synthetic::GrowingDisk;

    #[test]
    fn the_front_plot_is_written() {
        let path = std::env::temp_dir().join(format!("shaker-front-{}.svg", std::process::id()));
        let mut scene = GrowingDisk::new(0.03, 1.59e-3, [0.0, 0.0], 0.008, 0.002, 5);
        let opts = FrontOptions {
            camera: CameraConfig::default(),
            phase: PhaseConfig::default(),
            duration_s: 1.0,
            frames_dir: None,
            truth_min_displacement_m: None,
        };
        let run = measure_front(&mut scene, &opts).unwrap();
        let fits = fit_run(&run.points, &BetaConfig::for_plate_area(28.0));
        draw_plot(&path, &run.points, &fits, 80.0, 0.93).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        // One circle per imaged area and per dA/dt point, and the legend's "image" marker.
        let grown = run.points.iter().filter(|p| p.area_cm2 > 0.0).count();
        let rates = fits.beta_fit.as_ref().map_or(0, |b| b.points.len());
        assert!(grown > 0, "the disk grows in the frames");
        assert_eq!(text.matches("<circle").count(), grown + rates + 1, "{text}");
        // A fit is drawn with its value exactly when there is one.
        let lines: Vec<&str> = text.lines().map(str::trim).collect();
        let beta = fits
            .beta_cm_per_s
            .zip(fits.beta_err_cm_per_s)
            .map(|(b, e)| format!("β = {b:.3} ± {e:.3} cm/s"));
        let beta_lines = lines.iter().filter(|l| l.starts_with("β = ")).count();
        assert_eq!(beta_lines, usize::from(beta.is_some()), "{text}");
        if let Some(b) = &beta {
            assert!(lines.contains(&b.as_str()), "{text}");
        }
        let law = fits
            .growth_law
            .as_ref()
            .map(|g| format!("A ∝ t^{:.2}", g.exponent));
        let law_lines = lines.iter().filter(|l| l.starts_with("A ∝ t^")).count();
        assert_eq!(law_lines, usize::from(law.is_some()), "{text}");
        assert!(
            lines.contains(&"image") && lines.contains(&"ground truth"),
            "{text}"
        );
        std::fs::remove_file(&path).unwrap();
    }
}
