//! `shaker sim control`: hold a target acceleration with the feedback loop on the simulated
//! shaker, in virtual time, and report how well the *true* plate acceleration was held.

use anyhow::Context as _;
use shaker_sim::shaker::GainStep;

mod run;
#[cfg(test)]
mod tests;

use run::{SimControlReport, SimControlSpec, run_sim_control};

#[derive(Debug, clap::Args)]
pub struct ControlArgs {
    /// Drive frequency, Hz (the paper: 40–140).
    #[arg(long, value_name = "HZ")]
    pub freq: f64,
    /// Target peak acceleration Γ, in g.
    #[arg(long, value_name = "G")]
    pub accel: f64,
    /// Simulated duration, s (virtual time).
    #[arg(long, value_name = "SECONDS")]
    pub duration: f64,
    /// Seed of the simulator's noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Print the result as one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Accelerometer noise, g RMS per sample.
    #[arg(long, value_name = "G", default_value_t = 0.01)]
    pub noise_g: f64,
    /// Amplifier gain drift, % per minute.
    #[arg(
        long,
        value_name = "P",
        default_value_t = 0.0,
        allow_hyphen_values = true
    )]
    pub gain_drift_pct_per_min: f64,
    /// A step of the amplifier gain: PCT@SECONDS, e.g. -5@20.
    #[arg(long, value_name = "PCT@SECONDS", value_parser = parse_gain_step, allow_hyphen_values = true)]
    pub gain_step: Option<GainStep>,
    /// From this time on the accelerometer delivers no samples.
    #[arg(long, value_name = "SECONDS")]
    pub accel_dropout_at: Option<f64>,
    /// Setpoint ramp rate, g/s.
    #[arg(long, value_name = "G_PER_S")]
    pub ramp_rate: Option<f64>,
    /// Accelerometer sample rate, samples/s.
    #[arg(long, value_name = "HZ")]
    pub sample_rate: Option<f64>,
    /// Convergence factor of the update law on the way up (0 < c < 1).
    #[arg(long, value_name = "C")]
    pub convergence: Option<f64>,
}

/// Parses `PCT@SECONDS`.
fn parse_gain_step(s: &str) -> Result<GainStep, String> {
    let (pct, at) = s
        .split_once('@')
        .ok_or_else(|| format!("`{s}` is not PCT@SECONDS (e.g. -5@20)"))?;
    let pct: f64 = pct
        .trim()
        .parse()
        .map_err(|_| format!("step `{pct}` in `{s}` is not a number of percent"))?;
    let at_s: f64 = at
        .trim()
        .parse()
        .map_err(|_| format!("time `{at}` in `{s}` is not a number of seconds"))?;
    if !(pct.is_finite() && pct > -100.0) {
        return Err(format!("step {pct} % must be above -100 %"));
    }
    if !(at_s.is_finite() && at_s >= 0.0) {
        return Err(format!("step time {at_s} s must be ≥ 0"));
    }
    Ok(GainStep { pct, at_s })
}

/// The run the arguments describe; errors name the flag.
pub fn spec_from_args(args: &ControlArgs) -> anyhow::Result<SimControlSpec> {
    if !(args.freq.is_finite() && (1.0..=1000.0).contains(&args.freq)) {
        anyhow::bail!("--freq {} Hz is outside [1, 1000] Hz", args.freq);
    }
    if !(args.accel.is_finite() && args.accel > 0.0) {
        anyhow::bail!("--accel {} g must be a positive number of g", args.accel);
    }
    if !(args.duration.is_finite() && args.duration > 0.0 && args.duration <= 1e6) {
        anyhow::bail!("--duration {} s must be in (0, 1e6] s", args.duration);
    }
    if !(args.noise_g.is_finite() && args.noise_g >= 0.0) {
        anyhow::bail!("--noise-g {} must be a number ≥ 0", args.noise_g);
    }
    if !args.gain_drift_pct_per_min.is_finite() {
        anyhow::bail!("--gain-drift-pct-per-min must be a finite number");
    }
    if let Some(t) = args.accel_dropout_at
        && !(t.is_finite() && t >= 0.0)
    {
        anyhow::bail!("--accel-dropout-at {t} s must be ≥ 0");
    }
    let mut spec = SimControlSpec::new(args.freq, args.accel, args.duration, args.seed);
    spec.shaker.noise_g = args.noise_g;
    spec.shaker.gain_drift_pct_per_min = args.gain_drift_pct_per_min;
    spec.shaker.gain_step = args.gain_step;
    spec.shaker.dropout_at_s = args.accel_dropout_at;
    if let Some(r) = args.ramp_rate {
        spec.control.ramp_rate_g_per_s = r;
    }
    if let Some(fs) = args.sample_rate {
        spec.shaker.sample_rate_hz = fs;
    }
    if let Some(c) = args.convergence {
        spec.control.convergence = c;
    }
    spec.control
        .validate()
        .context("the control settings from the command line are not valid")?;
    spec.shaker
        .validate()
        .context("the simulated-shaker settings from the command line are not valid")?;
    Ok(spec)
}

pub fn run(args: ControlArgs) -> anyhow::Result<()> {
    let spec = spec_from_args(&args)?;
    let report = run_sim_control(&spec).context("running the control loop on the simulator")?;
    if args.json {
        crate::cli::output::print_json(&report)
    } else {
        print_human(&report);
        Ok(())
    }
}

fn print_human(r: &SimControlReport) {
    let opt = |v: Option<f64>, unit: &str| match v {
        Some(x) => format!("{x:.4} {unit}"),
        None => "—".to_string(),
    };
    println!(
        "held {:.3} g at {} Hz for {:.1} s simulated ({:.2} s wall, {} updates)",
        r.target_g, r.freq_hz, r.simulated_s, r.wall_time_s, r.updates
    );
    println!("  settle time      {}", opt(r.settle_time_s, "s"));
    println!("  overshoot        {:.4} %", r.overshoot_pct);
    println!("  rms error        {}", opt(r.rms_error_pct, "%"));
    println!("  max error        {}", opt(r.max_error_pct, "%"));
    println!("  final drive      {:.4} V", r.final_drive_volts);
    if let Some(reason) = &r.abort_reason {
        println!("  ABORTED          {reason}");
    }
}
