//! `shaker front`: the front-velocity protocol (β at a list of (f, Γ) points, through the
//! camera and the phase detector) run from a file such as `examples/front-velocity.toml`.
//!
//! `--backend sim` runs it in virtual time on the simulated rig (loop + simulated shaker +
//! bead layer, filmed by the simulated camera). The JSON has `points`: one object per (f, Γ)
//! with `freq_hz`, `accel_g`, `beta_cm_per_s`, `beta_err_cm_per_s` (null with `beta_error`
//! when no β could be fitted) and the area/perimeter `series`.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use shaker_protocols::front_velocity::{load_front_velocity, run_front_velocity, sim_scene};
use shaker_protocols::rig::Rig;
use shaker_protocols::scan::RigFactory;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Backend {
    /// The simulated rig: loop + simulated shaker + bead layer + simulated camera.
    Sim,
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
}

pub fn run(args: FrontProtocolArgs) -> anyhow::Result<()> {
    let wall = Instant::now();
    let Backend::Sim = args.backend;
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
    let factory = crate::rig::sim::layer_factory(&scene, snapshots, args.seed)?;
    let first = file.points.first().map_or(80.0, |p| p.freq_hz);
    let mut rig = factory.make(first)?;
    // Refuse before anything moves if the rig's limits are tighter than the file's.
    file.check(&rig.limits())
        .with_context(|| format!("{}", args.file.display()))?;
    let points = run_front_velocity(&mut rig, &file, |r| {
        tracing::info!(
            freq_hz = r.freq_hz,
            accel_g = r.accel_g,
            beta_cm_per_s = ?r.beta_cm_per_s,
            beta_err_cm_per_s = ?r.beta_err_cm_per_s,
            "front-velocity point done"
        );
    })?;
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
        println!("{}: {} points", file.name, points.len());
        for r in &points {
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
        println!("  wall time {:.1} s", wall.elapsed().as_secs_f64());
        Ok(())
    }
}
