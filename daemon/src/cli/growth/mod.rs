//! `shaker growth`: the growth laws of the gaseous region from `shaker front --json` outputs —
//! A(t) on log–log axes with a power-law fit per (f, Γ) (the paper's Fig. 5), dA/dt against
//! P(A) (Fig. 6), and β(Γ) per frequency with a weighted linear fit and its zero crossing
//! (the β figure), set against a_l(f) when given.
//!
//!     shaker front examples/front-growth.toml --backend sim --seed 1 --json > front.json
//!     shaker growth front.json --out-dir docs/ --a-l 40=0.709,80=0.866
//!
//! The power law is fitted over the same area range as β (the paper's 50–400 cm² of 804 cm²,
//! scaled to the plate by the protocol), with t counted from the kick; its error is the
//! least-squares standard error on log A against log t (neighbouring frames are correlated,
//! so it is a lower bound).
//!
//! Inputs from several seeds (`shaker front --seed S` of the same file) are repeats: points at
//! the same (f, Γ) form a group whose exponent, β and fit-range crossing time are reported as
//! mean, sd and standard error over the repeats (the spread that the least-squares errors do
//! not see), share a colour in the figures, and give the slowdown between two frequencies at
//! the same Γ (ratios of the mean crossing times and of the mean β).

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::Context;
use shaker_protocols::front_velocity::FrontPointResult;

use shaker_protocols::front_velocity::growth::{Spread, analyse};

#[derive(Debug, clap::Args)]
pub struct GrowthArgs {
    /// JSON outputs of `shaker front --json` (their `points` are pooled).
    #[arg(required = true)]
    pub inputs: Vec<PathBuf>,
    /// Directory for the figures (growth-area.svg, growth-dadt-vs-p.svg, growth-beta.svg).
    #[arg(long)]
    pub out_dir: Option<PathBuf>,
    /// File-name prefix of the figures.
    #[arg(long, default_value = "growth")]
    pub prefix: String,
    /// a_l(f) to draw and compare with the zero crossing: F=G pairs, comma-separated.
    #[arg(long, value_delimiter = ',')]
    pub a_l: Vec<String>,
    /// Print JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: GrowthArgs) -> anyhow::Result<()> {
    let mut points: Vec<FrontPointResult> = Vec::new();
    for path in &args.inputs {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let v: serde_json::Value =
            serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
        let pts = v.get("points").with_context(|| {
            format!(
                "{}: no `points` (not `shaker front --json`?)",
                path.display()
            )
        })?;
        let mut pts: Vec<FrontPointResult> = serde_json::from_value(pts.clone())
            .with_context(|| format!("{}: `points`", path.display()))?;
        points.append(&mut pts);
    }
    let mut a_l = BTreeMap::new();
    for s in &args.a_l {
        let (f, g) = s
            .split_once('=')
            .with_context(|| format!("--a-l: expected F=G, got `{s}`"))?;
        let f: f64 = f
            .trim()
            .parse()
            .with_context(|| format!("--a-l frequency `{f}`"))?;
        let g: f64 = g
            .trim()
            .parse()
            .with_context(|| format!("--a-l value `{g}`"))?;
        a_l.insert(f.round() as u64, g);
    }
    let report = analyse(&points, &a_l);
    if let Some(dir) = &args.out_dir {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let p = |name: &str| dir.join(format!("{}-{name}.svg", args.prefix));
        super::plot::growth::area(&p("area"), &points, &report)?;
        super::plot::growth::rate(&p("dadt-vs-p"), &points, &report)?;
        super::plot::growth::beta(&p("beta"), &report)?;
    }
    if args.json {
        super::output::print_json(&report)
    } else {
        for p in &report.points {
            println!(
                "{:5.0} Hz {:.3} g  β {:?} ± {:?}  n {:?} ± {:?}",
                p.freq_hz,
                p.accel_g,
                p.beta_cm_per_s,
                p.beta_err_cm_per_s,
                p.growth_law.map(|g| g.exponent),
                p.growth_law.map(|g| g.exponent_err)
            );
        }
        let show = |s: &Option<Spread>| match s {
            Some(s) if s.n > 1 => format!("{:.3} ± {:.3} (sd {:.3}, {})", s.mean, s.sem, s.sd, s.n),
            Some(s) => format!("{:.3} (1)", s.mean),
            None => "-".into(),
        };
        if report.groups.iter().any(|g| g.repeats > 1) {
            for g in &report.groups {
                println!(
                    "{:5.0} Hz {:.3} g  {} repeats  n {}  β {}  crossing {} s",
                    g.freq_hz,
                    g.accel_g,
                    g.repeats,
                    show(&g.exponent),
                    show(&g.beta_cm_per_s),
                    show(&g.fit_range_crossing_s)
                );
            }
        }
        for d in &report.slowdowns {
            let r = |v: Option<f64>, e: Option<f64>| match (v, e) {
                (Some(v), Some(e)) => format!("{v:.2} ± {e:.2}"),
                _ => "-".into(),
            };
            println!(
                "{:.3} g, {:.0} → {:.0} Hz: crossing time × {}, β ÷ {}",
                d.accel_g,
                d.freq_lo_hz,
                d.freq_hi_hz,
                r(d.crossing_ratio, d.crossing_ratio_err),
                r(d.beta_ratio, d.beta_ratio_err)
            );
        }
        for f in &report.frequencies {
            println!(
                "{:5.0} Hz: exponent over all points {}; against Γ {}",
                f.freq_hz,
                show(&f.exponent_spread),
                f.exponent_vs_accel
                    .as_ref()
                    .map(|e| format!("{:.2} ± {:.2} per g", e.slope, e.slope_err))
                    .unwrap_or_else(|| "-".into())
            );
            if let Some(b) = &f.beta_fit {
                println!(
                    "{:5.0} Hz: β = {:.3}(Γ − {:.4} ± {:.4} g) cm/s per g; a_l {:?}; exponent {:?} (sd {:?})",
                    f.freq_hz,
                    b.slope,
                    b.zero_crossing_g,
                    b.zero_crossing_err_g,
                    f.a_l_g,
                    f.exponent_mean,
                    f.exponent_sd
                );
            }
        }
        Ok(())
    }
}
