//! `shaker sim layer`: prepare a bead layer (optionally quench it), vibrate it at (f, Γ), perturb
//! one bead and record how many beads move.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use serde::Serialize;
use shaker_sim::layer::{Layer, Scene};

#[derive(Debug, clap::Args)]
pub struct LayerArgs {
    /// Scene file (TOML), e.g. scenes/small.toml.
    #[arg(long)]
    pub scene: PathBuf,
    /// Drive frequency (Hz).
    #[arg(long, default_value_t = 80.0)]
    pub freq: f64,
    /// Peak plate acceleration of the fundamental (g).
    #[arg(long, default_value_t = 0.93)]
    pub accel: f64,
    /// Preparation before the run: `quench` (the paper's: ≥ 20 s at ≥ 2 g, off, free cooling)
    /// or `none` (beads placed at rest), or `gas` (the quench's shaking without the switch-off:
    /// the run starts from the hot gas, to see whether it freezes at Γ — the down side of the
    /// hysteresis loop).
    #[arg(long, default_value = "none")]
    pub prepare: Prepare,
    /// Kick the bead nearest to X,Y (cm from the plate centre) once the drive is on.
    #[arg(long, value_parser = parse_point, allow_hyphen_values = true)]
    pub perturb_at: Option<(f64, f64)>,
    /// Kick speed (m/s) for --perturb-at.
    #[arg(long, default_value_t = 0.3)]
    pub perturb_speed: f64,
    /// Observation time after the drive is set (s).
    #[arg(long, default_value_t = 30.0)]
    pub duration: f64,
    /// Sampling interval of the moving count (s).
    #[arg(long, default_value_t = 0.5)]
    pub sample_every: f64,
    /// Seed (default: the scene's).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Write the final bead positions as an XYZ file (3-D export).
    #[arg(long)]
    pub export_3d: Option<PathBuf>,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Prepare {
    None,
    Quench,
    Gas,
}

pub(crate) fn parse_point(s: &str) -> Result<(f64, f64), String> {
    let (x, y) = s
        .split_once(',')
        .ok_or_else(|| format!("expected X,Y in cm, got `{s}`"))?;
    let p = |v: &str| {
        v.trim()
            .parse::<f64>()
            .map_err(|e| format!("bad coordinate `{v}`: {e}"))
    };
    Ok((p(x)?, p(y)?))
}

#[derive(Debug, Serialize)]
struct Sample {
    t: f64,
    moving: usize,
    moving_fraction: f64,
}

#[derive(Debug, Serialize)]
struct Output {
    beads: usize,
    events: u64,
    wall_time_s: f64,
    series: Vec<Sample>,
    quench_cooling_s: Option<f64>,
    quench_all_asleep: Option<bool>,
    perturbed_bead: Option<usize>,
}

pub fn run(args: LayerArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.duration.is_finite() && args.duration >= 0.0,
        "--duration must be ≥ 0"
    );
    anyhow::ensure!(
        args.sample_every.is_finite() && args.sample_every > 0.0,
        "--sample-every must be > 0"
    );
    anyhow::ensure!(
        args.freq.is_finite() && args.freq > 0.0 && args.freq <= 1e4,
        "--freq must be in (0, 10000] Hz"
    );
    anyhow::ensure!(
        args.accel.is_finite() && (0.0..=20.0).contains(&args.accel),
        "--accel must be in [0, 20] g"
    );
    let scene = Scene::from_file(&args.scene)
        .with_context(|| format!("loading scene {}", args.scene.display()))?;
    let seed = args.seed.unwrap_or(scene.seed);
    let started = Instant::now();
    let mut layer = Layer::new(&scene, seed);
    let n = layer.len();
    let (mut cooling, mut asleep) = (None, None);
    if args.prepare == Prepare::Quench {
        let mut q = layer.clone();
        // Quench at the run's frequency.
        q.set_drive(args.freq, 0.0);
        let report = q.quench();
        layer = q;
        cooling = Some(report.cooling_s);
        asleep = Some(report.all_asleep);
    } else if args.prepare == Prepare::Gas {
        let q = &scene.quench;
        layer.set_drive(args.freq, q.accel_g);
        layer.advance(q.duration_s);
    }
    layer.set_drive(args.freq, args.accel);
    let t0 = layer.time_s();
    let perturbed = match args.perturb_at {
        Some((x, y)) => layer.perturb_near(x, y, args.perturb_speed),
        None => None,
    };
    let mut series = Vec::new();
    let frac = |m: usize| if n == 0 { 0.0 } else { m as f64 / n as f64 };
    series.push(Sample {
        t: 0.0,
        moving: layer.moving_count(),
        moving_fraction: frac(layer.moving_count()),
    });
    let steps = (args.duration / args.sample_every).round() as u64;
    for k in 1..=steps {
        let target = t0 + k as f64 * args.sample_every;
        layer.try_advance(target - layer.time_s())?;
        series.push(Sample {
            t: layer.time_s() - t0,
            moving: layer.moving_count(),
            moving_fraction: frac(layer.moving_count()),
        });
    }
    if let Some(path) = &args.export_3d {
        let file =
            std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
        layer.write_xyz(std::io::BufWriter::new(file))?;
    }
    let out = Output {
        beads: n,
        events: layer.events(),
        wall_time_s: started.elapsed().as_secs_f64(),
        series,
        quench_cooling_s: cooling,
        quench_all_asleep: asleep,
        perturbed_bead: perturbed,
    };
    if args.json {
        super::output::print_json(&out)?;
    } else {
        println!(
            "{} beads, {} events, {:.2} s wall",
            out.beads, out.events, out.wall_time_s
        );
        if let (Some(c), Some(a)) = (cooling, asleep) {
            println!("quench: cooled in {c:.2} s, all asleep: {a}");
        }
        println!("{:>8} {:>8} {:>8}", "t_s", "moving", "fraction");
        for s in &out.series {
            println!("{:>8.2} {:>8} {:>8.3}", s.t, s.moving, s.moving_fraction);
        }
    }
    Ok(())
}
