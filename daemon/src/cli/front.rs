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
        super::plot::beta::draw(path, &file.name, &points)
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
    let pool = file.sim.as_ref().and_then(|s| s.pool_every_s);
    let factory = crate::rig::sim::factory::layer_factory(&scene, snapshots, pool, args.seed)?;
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
        super::plot::beta::draw(path, &file.name, &points)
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
        crate::cli::plot::beta::draw(&path, "test", &pts).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        // The point without a β is the one open circle (at β = 0); each point with a β is a
        // filled circle and its error bar's centre mark, and the legend has one more: five.
        let circles: Vec<&str> = text.split("<circle").skip(1).collect();
        let open = circles
            .iter()
            .filter(|c| c.contains("fill=\"none\""))
            .count();
        assert_eq!((circles.len() - open, open), (5, 1), "{text}");
        // The legend names the frequency once, the caption the file.
        let lines: Vec<&str> = text.lines().map(str::trim).collect();
        assert_eq!(lines.iter().filter(|l| **l == "80 Hz").count(), 1, "{text}");
        assert!(lines.contains(&"Front velocity β (test)"), "{text}");
        std::fs::remove_file(&path).unwrap();
    }
}
