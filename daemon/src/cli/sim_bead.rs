//! `shaker sim bead` and `shaker sim energy-curve`: the paper's single bouncing bead
//! ([`shaker_sim::bead`]) from the command line.

use std::time::Instant;

use anyhow::Context;
use shaker_sim::bead::{self, BeadParams, Method, PerturbDist, RunConfig};

/// The distribution of the perturbation factor r.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum DistArg {
    /// Gaussian, unit variance.
    Gauss,
    /// ±1 with equal probability.
    PlusMinus,
}

/// The integration method.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum MethodArg {
    /// Event-driven, exact to round-off.
    Exact,
    /// The paper's fixed step (see --dt).
    FixedStep,
}

/// The physics and run flags shared by both commands.
#[derive(Debug, Clone, clap::Args)]
pub struct PhysicsArgs {
    /// Drive frequency f (Hz).
    #[arg(long, default_value_t = 80.0)]
    pub freq: f64,
    /// Restitution of bead–plate impacts.
    #[arg(long, default_value_t = 0.9)]
    pub alpha_plate: f64,
    /// Restitution of the random perturbations (v' = α_bead r v).
    #[arg(long, default_value_t = 0.9)]
    pub alpha_bead: f64,
    /// Distribution of r.
    #[arg(long, value_enum, default_value_t = DistArg::Gauss)]
    pub perturb_dist: DistArg,
    /// Time simulated before averaging (s).
    #[arg(long, default_value_t = 25.0)]
    pub transient: f64,
    /// Averaging time (s).
    #[arg(long, default_value_t = 475.0)]
    pub duration: f64,
    /// Seed of the perturbation stream.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[arg(long, value_enum, default_value_t = MethodArg::Exact)]
    pub method: MethodArg,
    /// Time step of --method fixed-step (s).
    #[arg(long, default_value_t = 5e-5)]
    pub dt: f64,
    /// Start at rest this far above the plate (m) instead of resting on it.
    #[arg(long)]
    pub drop_height: Option<f64>,
}

impl PhysicsArgs {
    fn config(&self, accel_g: f64, perturb_rate_hz: f64) -> RunConfig {
        RunConfig {
            params: BeadParams {
                freq_hz: self.freq,
                accel_g,
                alpha_plate: self.alpha_plate,
                alpha_bead: self.alpha_bead,
                perturb_rate_hz,
                perturb_dist: match self.perturb_dist {
                    DistArg::Gauss => PerturbDist::Gauss,
                    DistArg::PlusMinus => PerturbDist::PlusMinus,
                },
            },
            method: match self.method {
                MethodArg::Exact => Method::Exact,
                MethodArg::FixedStep => Method::FixedStep { dt_s: self.dt },
            },
            transient_s: self.transient,
            duration_s: self.duration,
            seed: self.seed,
            drop_height_m: self.drop_height,
            record_impacts: 0,
        }
    }
}

#[derive(Debug, clap::Args)]
pub struct BeadArgs {
    #[command(flatten)]
    pub physics: PhysicsArgs,
    /// Peak plate acceleration a (g).
    #[arg(long, default_value_t = 0.9)]
    pub accel: f64,
    /// Mean perturbation rate f_p (Hz).
    #[arg(long, default_value_t = 100.0)]
    pub perturb_rate: f64,
    /// Return the first N impact times and (plate-frame) impact speeds.
    #[arg(long, default_value_t = 0)]
    pub record_impacts: usize,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, clap::Args)]
pub struct EnergyCurveArgs {
    #[command(flatten)]
    pub physics: PhysicsArgs,
    /// Peak accelerations (g), comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "0.66,0.8,0.9,1.1")]
    pub accels: Vec<f64>,
    /// Perturbation rates (Hz): `lo:hi:n` (n log-spaced values) or a comma-separated list.
    #[arg(long, default_value = "0.1:8000:25")]
    pub perturb_rates: String,
    /// Worker threads (0 = all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Print JSON (`rows` of {accel, perturb_rate, mean_energy, e0, e1}).
    #[arg(long, conflicts_with = "csv")]
    pub json: bool,
    /// Print CSV.
    #[arg(long)]
    pub csv: bool,
    /// Write an SVG plot of E against f_p with the E0 and E1 lines.
    #[arg(long, value_name = "FILE.svg")]
    pub plot: Option<std::path::PathBuf>,
}

#[derive(serde::Serialize)]
struct BeadJson {
    mean_energy: f64,
    e0: f64,
    e1: f64,
    impacts: u64,
    perturbations: u64,
    locked_fraction: f64,
    first_lock_time_s: Option<f64>,
    wall_time_s: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    impact_times: Option<Vec<f64>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    impact_speeds: Option<Vec<f64>>,
    method: &'static str,
    chatter_locks: u64,
    takeoffs: u64,
    mean_energy_error_bound: f64,
}

pub fn run_bead(args: BeadArgs) -> anyhow::Result<()> {
    let mut cfg = args.physics.config(args.accel, args.perturb_rate);
    cfg.record_impacts = args.record_impacts;
    let start = Instant::now();
    let s = bead::run(&cfg).context("bad `sim bead` parameters")?;
    let wall_time_s = start.elapsed().as_secs_f64();
    let asked = args.record_impacts > 0;
    let out = BeadJson {
        mean_energy: s.mean_energy,
        e0: s.e0,
        e1: s.e1,
        impacts: s.impacts,
        perturbations: s.perturbations,
        locked_fraction: s.locked_fraction,
        first_lock_time_s: s.first_lock_time_s,
        wall_time_s,
        impact_times: asked.then(|| s.impact_times.clone()),
        impact_speeds: asked.then(|| s.impact_speeds.clone()),
        method: match cfg.method {
            Method::Exact => "exact",
            Method::FixedStep { .. } => "fixed-step",
        },
        chatter_locks: s.chatter_locks,
        takeoffs: s.takeoffs,
        mean_energy_error_bound: s.mean_energy_error_bound,
    };
    if args.json {
        return super::output::print_json(&out);
    }
    println!("method             {}", out.method);
    println!(
        "mean_energy        {:.6e} m²/s²  (E/E1 = {:.4})",
        out.mean_energy,
        out.mean_energy / out.e1
    );
    println!("e0                 {:.6e} m²/s²", out.e0);
    println!("e1                 {:.6e} m²/s²", out.e1);
    println!("impacts            {}", out.impacts);
    println!("perturbations      {}", out.perturbations);
    println!("locked_fraction    {:.4}", out.locked_fraction);
    match out.first_lock_time_s {
        Some(t) => println!("first_lock_time_s  {t:.9}"),
        None => println!("first_lock_time_s  never"),
    }
    println!("wall_time_s        {:.3}", out.wall_time_s);
    if let (Some(t), Some(v)) = (&out.impact_times, &out.impact_speeds) {
        println!("impact  time_s            speed_m_per_s");
        for (i, (t, v)) in t.iter().zip(v).enumerate() {
            println!("{i:6}  {t:.15}  {v:.9e}");
        }
    }
    Ok(())
}

/// `lo:hi:n` → n log-spaced values; otherwise a comma-separated list.
fn parse_rates(s: &str) -> anyhow::Result<Vec<f64>> {
    let parts: Vec<&str> = s.split(':').collect();
    if parts.len() == 3 {
        let lo: f64 = parts[0]
            .trim()
            .parse()
            .with_context(|| format!("--perturb-rates: bad start {:?}", parts[0]))?;
        let hi: f64 = parts[1]
            .trim()
            .parse()
            .with_context(|| format!("--perturb-rates: bad end {:?}", parts[1]))?;
        let n: usize = parts[2]
            .trim()
            .parse()
            .with_context(|| format!("--perturb-rates: bad count {:?}", parts[2]))?;
        return bead::log_space(lo, hi, n).context("--perturb-rates");
    }
    if parts.len() != 1 {
        anyhow::bail!("--perturb-rates: expected lo:hi:n or a comma-separated list, got {s:?}");
    }
    s.split(',')
        .map(|x| {
            x.trim()
                .parse::<f64>()
                .with_context(|| format!("--perturb-rates: bad rate {x:?}"))
        })
        .collect()
}

#[derive(serde::Serialize)]
struct CurveJson {
    rows: Vec<bead::CurvePoint>,
    wall_time_s: f64,
    threads: usize,
}

pub fn run_energy_curve(args: EnergyCurveArgs) -> anyhow::Result<()> {
    let rates = parse_rates(&args.perturb_rates)?;
    if args.accels.is_empty() {
        anyhow::bail!("--accels: at least one acceleration needed");
    }
    let base = args.physics.config(args.accels[0], rates[0]);
    let threads = if args.threads == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        args.threads
    };
    let start = Instant::now();
    let rows = bead::energy_curve(&base, &args.accels, &rates, threads)
        .context("bad `sim energy-curve` parameters")?;
    let wall_time_s = start.elapsed().as_secs_f64();
    if let Some(path) = &args.plot {
        super::plot::energy::draw(path, &rows, &args.accels, args.physics.freq)
            .with_context(|| format!("writing the plot {}", path.display()))?;
    }
    if args.json {
        return super::output::print_json(&CurveJson {
            rows,
            wall_time_s,
            threads,
        });
    }
    if args.csv {
        println!("accel,perturb_rate,mean_energy,e0,e1");
        for r in &rows {
            println!(
                "{},{},{},{},{}",
                r.accel, r.perturb_rate, r.mean_energy, r.e0, r.e1
            );
        }
        return Ok(());
    }
    println!(
        "{:>7} {:>12} {:>14} {:>8} {:>12} {:>12}",
        "accel_g", "f_p_hz", "E_m2_per_s2", "E/E1", "E0", "E1"
    );
    for r in &rows {
        println!(
            "{:>7.3} {:>12.4} {:>14.6e} {:>8.4} {:>12.4e} {:>12.4e}",
            r.accel,
            r.perturb_rate,
            r.mean_energy,
            r.mean_energy / r.e1,
            r.e0,
            r.e1
        );
    }
    eprintln!(
        "{} runs in {wall_time_s:.2} s wall on {threads} threads",
        rows.len()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rates_parse_as_log_range_or_list() {
        let r = parse_rates("0.1:8000:25").unwrap();
        assert_eq!(r.len(), 25);
        assert_eq!((r[0], r[24]), (0.1, 8000.0));
        assert_eq!(parse_rates("1, 2,3").unwrap(), vec![1.0, 2.0, 3.0]);
        assert!(parse_rates("1:2").is_err());
        assert!(parse_rates("0:10:5").is_err());
        assert!(parse_rates("x").is_err());
    }
}
