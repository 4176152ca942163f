//! `shaker front`: the front-velocity protocol (β at a list of (f, Γ) points, through the
//! camera and the phase detector) run from a file such as `examples/front-velocity.toml`.
//!
//! `--backend sim` runs it in virtual time on the simulated rig (loop + simulated shaker +
//! bead layer, filmed by the simulated camera). The JSON has `points`: one object per (f, Γ)
//! with `freq_hz`, `accel_g`, `beta_cm_per_s`, `beta_err_cm_per_s` (null with `beta_error`
//! when no β could be fitted) and the area/perimeter `series`.
//!
//! `--backend serial --config CFG` runs the file on the instruments of CFG with the camera of
//! `[backend.camera]`, through the daemon's front-velocity job (`crate::jobs::front`, started as
//! `shaker scan --backend serial` starts it: [`super::scan::lab`]); the output is the same, with
//! `scene` null, and the daemon's data dir (`lab-N` under `--out`, default
//! `results/<name>/`) keeps the run's recording.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use serde_json::Value;
use shaker_protocols::front_velocity::{
    FrontPointResult, load_front_velocity, run_front_velocity, sim_scene,
};
use shaker_protocols::rig::Rig;
use shaker_protocols::scan::RigFactory;

use super::progress::PointProgress;
use crate::jobs::front::FrontProtocol;
use crate::service::job::Job;
use crate::service::types::Event;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Backend {
    /// The simulated rig: loop + simulated shaker + bead layer + simulated camera.
    Sim,
    /// The instruments and camera of `--config` (`[backend] kind = "serial"`), through the
    /// daemon's job.
    Serial,
}

#[derive(Debug, clap::Args)]
pub struct FrontProtocolArgs {
    /// The front-velocity file (TOML), e.g. examples/front-velocity.toml.
    pub file: PathBuf,
    #[arg(long, value_enum, default_value = "sim")]
    pub backend: Backend,
    /// Seed of every random thing in the simulation.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Print the result as one JSON document on stdout.
    #[arg(long)]
    pub json: bool,
    /// Scene file for `--backend sim` (overrides the file's `[sim] scene`).
    #[arg(long)]
    pub scene: Option<PathBuf>,
    /// Draw β ± its error against Γ (one series per frequency) into this SVG.
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// The daemon's config file for `--backend serial`: the instruments' links and the camera.
    #[arg(long, value_name = "CFG")]
    pub config: Option<PathBuf>,
    /// `--backend serial`: the daemon's data dir (`lab-N`, with the run's recording) goes under
    /// this directory (default `results/<name>/`).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// One line of the text output per point.
fn print_points(name: &str, points: &[FrontPointResult]) {
    println!("{name}: {} points", points.len());
    for r in points {
        match (r.beta_cm_per_s, r.beta_err_cm_per_s) {
            (Some(b), Some(e)) => println!(
                "  {:6.1} Hz  {:.3} g  β = {b:.4} ± {e:.4} cm/s  ({} points, max A {:.1} cm²)",
                r.freq_hz, r.accel_g, r.beta_points, r.max_area_cm2
            ),
            _ => println!(
                "  {:6.1} Hz  {:.3} g  no β: {}  (max A {:.1} cm²)",
                r.freq_hz,
                r.accel_g,
                r.beta_error.as_deref().unwrap_or("?"),
                r.max_area_cm2
            ),
        }
    }
}

/// `--backend serial`: the file on the instruments of `--config`, through the daemon's job.
fn run_serial(args: FrontProtocolArgs, wall: Instant) -> anyhow::Result<()> {
    if args.scene.is_some() {
        anyhow::bail!(
            "--scene does not go with --backend serial: the instruments film the real layer"
        );
    }
    let (cfg_path, config) = super::scan::lab::serial_config(args.config.as_deref())?;
    let text = std::fs::read_to_string(&args.file)
        .with_context(|| format!("cannot read {}", args.file.display()))?;
    let name = args.file.display().to_string();
    // The daemon's own parse and checks, before it is started: nothing moves if they fail.
    let job = FrontProtocol::parse(&text, &name).map_err(anyhow::Error::msg)?;
    job.check_limits(&config.safety)
        .map_err(|e| anyhow::anyhow!("{name}: {e}"))?;
    job.check_backend(&config.backend)
        .map_err(|e| anyhow::anyhow!("{}: {e}", cfg_path.display()))?;
    let file = &job.file;
    let parent = args
        .out
        .clone()
        .unwrap_or_else(|| Path::new("results").join(&file.name));
    let progress = PointProgress::new(file.points.len());
    let run =
        super::scan::lab::run_on_instruments(&cfg_path, &args.file, args.seed, &parent, |e| {
            if let Event::TrialFinished { record, .. } = e
                && let Ok(r) = serde_json::from_value::<FrontPointResult>(record.clone())
            {
                progress.inc();
                tracing::info!(
                    freq_hz = r.freq_hz,
                    accel_g = r.accel_g,
                    beta_cm_per_s = ?r.beta_cm_per_s,
                    "front-velocity point done"
                );
            }
        });
    progress.finish();
    let run = run?;
    let results = run.completed()?;
    let points: Vec<FrontPointResult> = serde_json::from_value(results["points"].clone())
        .context("the daemon's front-velocity result")?;
    if let Some(path) = &args.plot {
        plot::draw(path, &file.name, &points)
            .with_context(|| format!("drawing {}", path.display()))?;
    }
    let recording = run.recording.as_deref().unwrap_or("(none)");
    if args.json {
        eprintln!("recording: {recording}");
        let v = serde_json::json!({
            "name": file.name,
            "seed": args.seed,
            "scene": Value::Null,
            "points": points,
            "rig_time_s": results["rig_time_s"],
            "wall_time_s": wall.elapsed().as_secs_f64(),
        });
        super::output::print_json(&v)
    } else {
        print_points(&file.name, &points);
        println!("  wall time {:.1} s", wall.elapsed().as_secs_f64());
        println!("  wrote {recording}");
        Ok(())
    }
}

pub fn run(args: FrontProtocolArgs) -> anyhow::Result<()> {
    let wall = Instant::now();
    if args.backend == Backend::Serial {
        return run_serial(args, wall);
    }
    if args.config.is_some() || args.out.is_some() {
        anyhow::bail!("--config and --out go with --backend serial");
    }
    // Parse with the lab limits first; the rig's own limits are checked again before it moves.
    let lab = shaker_protocols::steps::Limits::lab();
    let file = load_front_velocity(&args.file, &lab)?;
    let scene = match (&args.scene, sim_scene(&file, &args.file)) {
        (Some(s), _) => s.clone(),
        (None, Some(s)) => s,
        (None, None) => anyhow::bail!(
            "{}: no `[sim] scene` in the file and no --scene given",
            args.file.display()
        ),
    };
    let snapshots = file.sim.as_ref().map_or(1, |s| s.snapshots);
    let factory = crate::rig::sim::factory::layer_factory(&scene, snapshots, args.seed)?;
    let first = file.points.first().map_or(80.0, |p| p.freq_hz);
    let mut rig = factory.make(first)?;
    // Refuse before anything moves if the rig's limits are tighter than the file's.
    file.check(&rig.limits())
        .with_context(|| format!("{}", args.file.display()))?;
    // The bar (stderr, terminal only) names the point being filmed and the last β.
    let progress = PointProgress::new(file.points.len());
    let label = |i: usize| {
        file.points
            .get(i)
            .map(|p| format!("{} Hz, Γ = {:.3} g", p.freq_hz, p.accel_g))
            .unwrap_or_default()
    };
    progress.now(&label(0), "-");
    let mut done = 0;
    let points = run_front_velocity(&mut rig, &file, |r| {
        done += 1;
        let last = match (r.beta_cm_per_s, r.beta_err_cm_per_s) {
            (Some(b), Some(e)) => format!(
                "{} Hz {:.3} g: β = {b:.3} ± {e:.3} cm/s",
                r.freq_hz, r.accel_g
            ),
            _ => format!("{} Hz {:.3} g: no β", r.freq_hz, r.accel_g),
        };
        progress.inc();
        progress.now(&label(done), &last);
        tracing::info!(
            freq_hz = r.freq_hz,
            accel_g = r.accel_g,
            beta_cm_per_s = ?r.beta_cm_per_s,
            beta_err_cm_per_s = ?r.beta_err_cm_per_s,
            "front-velocity point done"
        );
    })?;
    progress.finish();
    if let Some(path) = &args.plot {
        plot::draw(path, &file.name, &points)
            .with_context(|| format!("drawing {}", path.display()))?;
    }
    if args.json {
        let v = serde_json::json!({
            "name": file.name,
            "seed": args.seed,
            "scene": scene.display().to_string(),
            "points": points,
            "rig_time_s": rig.time_s(),
            "wall_time_s": wall.elapsed().as_secs_f64(),
        });
        super::output::print_json(&v)
    } else {
        print_points(&file.name, &points);
        println!("  wall time {:.1} s", wall.elapsed().as_secs_f64());
        Ok(())
    }
}

mod plot {
    //! β ± error against Γ, one colour per frequency; points without a β are drawn as open
    //! circles at 0 (no front: the gas died or was never fitted).
    use plotters::prelude::*;
    use shaker_protocols::front_velocity::FrontPointResult;
    use std::path::Path;

    pub fn draw(path: &Path, name: &str, pts: &[FrontPointResult]) -> anyhow::Result<()> {
        let root = SVGBackend::new(path, (640, 460)).into_drawing_area();
        root.fill(&WHITE)?;
        let g_lo = pts.iter().map(|p| p.accel_g).fold(f64::INFINITY, f64::min);
        let g_hi = pts
            .iter()
            .map(|p| p.accel_g)
            .fold(f64::NEG_INFINITY, f64::max);
        let (g_lo, g_hi) = if g_lo.is_finite() && g_hi > g_lo {
            (g_lo - 0.01, g_hi + 0.01)
        } else {
            (0.8, 1.0)
        };
        let b_hi = pts
            .iter()
            .filter_map(|p| Some(p.beta_cm_per_s? + p.beta_err_cm_per_s?))
            .fold(0.1, f64::max);
        let b_lo = pts
            .iter()
            .filter_map(|p| Some(p.beta_cm_per_s? - p.beta_err_cm_per_s?))
            .fold(-0.05 * b_hi, f64::min);
        let mut c = ChartBuilder::on(&root)
            .caption(format!("Front velocity β ({name})"), ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(g_lo..g_hi, b_lo * 1.1..b_hi * 1.1)?;
        c.configure_mesh()
            .x_desc("Γ (g)")
            .y_desc("β (cm/s)")
            .draw()?;
        let mut freqs: Vec<f64> = pts.iter().map(|p| p.freq_hz).collect();
        freqs.sort_by(f64::total_cmp);
        freqs.dedup();
        for (k, f) in freqs.iter().enumerate() {
            let col = Palette99::pick(k).to_rgba();
            let mine: Vec<&FrontPointResult> = pts.iter().filter(|p| p.freq_hz == *f).collect();
            c.draw_series(mine.iter().filter_map(|p| {
                let (b, e) = (p.beta_cm_per_s?, p.beta_err_cm_per_s?);
                Some(ErrorBar::new_vertical(
                    p.accel_g,
                    b - e,
                    b,
                    b + e,
                    col.filled(),
                    8,
                ))
            }))?;
            c.draw_series(mine.iter().filter_map(|p| {
                Some(Circle::new((p.accel_g, p.beta_cm_per_s?), 4, col.filled()))
            }))?
            .label(format!("{f} Hz"))
            .legend(move |(x, y)| Circle::new((x, y), 4, col.filled()));
            c.draw_series(
                mine.iter()
                    .filter(|p| p.beta_cm_per_s.is_none())
                    .map(|p| Circle::new((p.accel_g, 0.0), 4, col.stroke_width(1))),
            )?;
        }
        c.configure_series_labels()
            .border_style(BLACK)
            .background_style(WHITE)
            .position(SeriesLabelPosition::UpperLeft)
            .draw()?;
        root.present()?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use shaker_protocols::front_velocity::FrontPointResult;

    fn point(accel_g: f64, beta: Option<f64>) -> FrontPointResult {
        FrontPointResult {
            freq_hz: 80.0,
            accel_g,
            frame_rate_hz: 2.0,
            beta_cm_per_s: beta,
            beta_err_cm_per_s: beta.map(|_| 0.03),
            beta_points: 10,
            beta_error: beta.is_none().then(|| "too few points".to_string()),
            pairs_measured: 40,
            frames_skipped: 0,
            max_area_cm2: 50.0,
            final_area_cm2: 50.0,
            fit_range_cm2: [5.0, 44.0],
            perturbed_at_s: 30.0,
            series: Vec::new(),
        }
    }

    #[test]
    fn the_beta_plot_is_written() {
        let path =
            std::env::temp_dir().join(format!("shaker-front-plot-{}.svg", std::process::id()));
        let pts = [
            point(0.88, None),
            point(0.90, Some(-0.02)),
            point(0.92, Some(0.3)),
        ];
        super::plot::draw(&path, "test", &pts).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.contains("<svg") && text.contains("80 Hz"), "{text}");
        std::fs::remove_file(&path).unwrap();
    }
}
