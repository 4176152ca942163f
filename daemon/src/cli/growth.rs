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
use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::Serialize;
use shaker_protocols::beta_fit::{GrowthLaw, fit_growth_law};
use shaker_protocols::front_velocity::FrontPointResult;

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

#[derive(Debug, Clone, Serialize)]
pub struct PointGrowth {
    pub freq_hz: f64,
    pub accel_g: f64,
    pub beta_cm_per_s: Option<f64>,
    pub beta_err_cm_per_s: Option<f64>,
    pub growth_law: Option<GrowthLaw>,
    /// Time (s after the kick) the area took from the fit range's lower to its upper end.
    pub fit_range_crossing_s: Option<f64>,
    pub fit_range_cm2: [f64; 2],
}

#[derive(Debug, Clone, Serialize)]
pub struct LinearFit {
    pub slope: f64,
    pub slope_err: f64,
    pub intercept: f64,
    pub intercept_err: f64,
    /// Where the line crosses zero, with its standard error (delta method, covariance kept).
    pub zero_crossing_g: f64,
    pub zero_crossing_err_g: f64,
    pub points: usize,
    pub chi2_per_dof: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct FrequencyGrowth {
    pub freq_hz: f64,
    pub beta_fit: Option<LinearFit>,
    /// Weighted mean power-law exponent over the points and the points' spread (sd).
    pub exponent_mean: Option<f64>,
    pub exponent_sd: Option<f64>,
    /// Plain mean of every point's exponent, with its sd and standard error (the spread over
    /// Γ and repeats, not the least-squares errors).
    pub exponent_spread: Option<Spread>,
    /// Slope of the exponent against Γ (per g) with its error: 0 if it does not depend on a.
    /// Every point weighs the same and the error comes from the scatter about the line
    /// ([`ordinary_fit`]): the exponents' least-squares errors are lower bounds, and the
    /// spread between repeats at one Γ is several times larger.
    pub exponent_vs_accel: Option<LinearFit>,
    pub a_l_g: Option<f64>,
}

/// Mean, sample sd and standard error of the mean of the values present (`n` of them).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Spread {
    pub mean: f64,
    /// NaN (null in JSON) with one value.
    pub sd: f64,
    pub sem: f64,
    pub n: usize,
}

impl Spread {
    pub fn of(values: impl IntoIterator<Item = f64>) -> Option<Spread> {
        let v: Vec<f64> = values.into_iter().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return None;
        }
        let k = v.len() as f64;
        let mean = v.iter().sum::<f64>() / k;
        let sd = if v.len() > 1 {
            (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (k - 1.0)).sqrt()
        } else {
            f64::NAN
        };
        Some(Spread {
            mean,
            sd,
            sem: sd / k.sqrt(),
            n: v.len(),
        })
    }
}

/// The repeats at one (f, Γ) (one per input file that has the point).
#[derive(Debug, Clone, Serialize)]
pub struct GroupGrowth {
    pub freq_hz: f64,
    pub accel_g: f64,
    pub repeats: usize,
    /// Over the repeats whose front gave the value.
    pub exponent: Option<Spread>,
    pub beta_cm_per_s: Option<Spread>,
    pub fit_range_crossing_s: Option<Spread>,
}

/// Growth at `freq_hi_hz` against `freq_lo_hz` at the same Γ: how many times longer the area
/// takes to cross the fit range, and how many times smaller β is (errors from the standard
/// errors of the means, first order).
#[derive(Debug, Clone, Serialize)]
pub struct Slowdown {
    pub accel_g: f64,
    pub freq_lo_hz: f64,
    pub freq_hi_hz: f64,
    pub crossing_ratio: Option<f64>,
    pub crossing_ratio_err: Option<f64>,
    pub beta_ratio: Option<f64>,
    pub beta_ratio_err: Option<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct GrowthReport {
    pub points: Vec<PointGrowth>,
    /// The points grouped by (f, Γ), in order of frequency then Γ.
    pub groups: Vec<GroupGrowth>,
    pub frequencies: Vec<FrequencyGrowth>,
    pub slowdowns: Vec<Slowdown>,
}

/// a/b with the first-order error of the ratio from the standard errors (0 where one is NaN).
fn ratio(a: Spread, b: Spread) -> (f64, f64) {
    let r = a.mean / b.mean;
    let rel = |s: Spread| {
        if s.sem.is_finite() {
            s.sem / s.mean
        } else {
            0.0
        }
    };
    (r, r.abs() * (rel(a).powi(2) + rel(b).powi(2)).sqrt())
}

fn same(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-9
}

fn groups_of(points: &[PointGrowth]) -> Vec<GroupGrowth> {
    let mut keys: Vec<(f64, f64)> = points.iter().map(|p| (p.freq_hz, p.accel_g)).collect();
    keys.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    keys.dedup_by(|a, b| same(a.0, b.0) && same(a.1, b.1));
    keys.into_iter()
        .map(|(f, g)| {
            let at: Vec<&PointGrowth> = points
                .iter()
                .filter(|p| same(p.freq_hz, f) && same(p.accel_g, g))
                .collect();
            GroupGrowth {
                freq_hz: f,
                accel_g: g,
                repeats: at.len(),
                exponent: Spread::of(at.iter().filter_map(|p| Some(p.growth_law?.exponent))),
                beta_cm_per_s: Spread::of(at.iter().filter_map(|p| p.beta_cm_per_s)),
                fit_range_crossing_s: Spread::of(at.iter().filter_map(|p| p.fit_range_crossing_s)),
            }
        })
        .collect()
}

fn slowdowns_of(groups: &[GroupGrowth]) -> Vec<Slowdown> {
    let mut out = Vec::new();
    for lo in groups {
        for hi in groups {
            if !(same(lo.accel_g, hi.accel_g) && hi.freq_hz > lo.freq_hz) {
                continue;
            }
            let c = lo
                .fit_range_crossing_s
                .zip(hi.fit_range_crossing_s)
                .map(|(l, h)| ratio(h, l));
            let b = lo
                .beta_cm_per_s
                .zip(hi.beta_cm_per_s)
                .map(|(l, h)| ratio(l, h));
            out.push(Slowdown {
                accel_g: lo.accel_g,
                freq_lo_hz: lo.freq_hz,
                freq_hi_hz: hi.freq_hz,
                crossing_ratio: c.map(|x| x.0),
                crossing_ratio_err: c.map(|x| x.1),
                beta_ratio: b.map(|x| x.0),
                beta_ratio_err: b.map(|x| x.1),
            });
        }
    }
    out
}

/// Weighted least squares y = a + b x (weights 1/σ²); errors scaled by √χ²/dof when that is
/// above 1, so scatter beyond the error bars widens them.
pub fn linear_fit(x: &[f64], y: &[f64], sigma: &[f64]) -> Option<LinearFit> {
    let n = x.len();
    if n < 2 {
        return None;
    }
    let w: Vec<f64> = sigma
        .iter()
        .map(|s| if *s > 0.0 { 1.0 / (s * s) } else { 1.0 })
        .collect();
    let (mut s, mut sx, mut sy, mut sxx, mut sxy) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for i in 0..n {
        s += w[i];
        sx += w[i] * x[i];
        sy += w[i] * y[i];
        sxx += w[i] * x[i] * x[i];
        sxy += w[i] * x[i] * y[i];
    }
    let det = s * sxx - sx * sx;
    if det.abs() < 1e-300 {
        return None;
    }
    let b = (s * sxy - sx * sy) / det;
    let a = (sxx * sy - sx * sxy) / det;
    let chi2: f64 = (0..n).map(|i| w[i] * (y[i] - a - b * x[i]).powi(2)).sum();
    let dof = n.saturating_sub(2);
    let chi2_dof = if dof > 0 { chi2 / dof as f64 } else { 0.0 };
    let scale = chi2_dof.max(1.0);
    let (var_a, var_b, cov_ab) = (sxx / det * scale, s / det * scale, -sx / det * scale);
    let x0 = -a / b;
    // x0 = −a/b: ∂x0/∂a = −1/b, ∂x0/∂b = a/b².
    let (da, db) = (-1.0 / b, a / (b * b));
    let var_x0 = da * da * var_a + db * db * var_b + 2.0 * da * db * cov_ab;
    Some(LinearFit {
        slope: b,
        slope_err: var_b.sqrt(),
        intercept: a,
        intercept_err: var_a.sqrt(),
        zero_crossing_g: x0,
        zero_crossing_err_g: var_x0.max(0.0).sqrt(),
        points: n,
        chi2_per_dof: chi2_dof,
    })
}

/// Ordinary least squares y = a + b x (equal weights), errors from the residual scatter.
pub fn ordinary_fit(x: &[f64], y: &[f64]) -> Option<LinearFit> {
    if x.len() < 3 {
        return linear_fit(x, y, &vec![1.0; x.len()]);
    }
    let first = linear_fit(x, y, &vec![1.0; x.len()])?;
    // σ = the residual rms makes χ²/dof = 1: the errors are those of the scatter.
    let rms = first.chi2_per_dof.sqrt();
    if rms > 0.0 {
        linear_fit(x, y, &vec![rms; x.len()])
    } else {
        Some(first)
    }
}

fn crossing_time(p: &FrontPointResult, lo: f64, hi: f64) -> Option<f64> {
    let first = |a: f64| p.series.iter().find(|s| s.area_cm2 >= a).map(|s| s.t_s);
    Some(first(hi)? - first(lo)?)
}

pub fn analyse(points: &[FrontPointResult], a_l: &BTreeMap<u64, f64>) -> GrowthReport {
    let mut out = Vec::new();
    for p in points {
        let [lo, hi] = p.fit_range_cm2;
        out.push(PointGrowth {
            freq_hz: p.freq_hz,
            accel_g: p.accel_g,
            beta_cm_per_s: p.beta_cm_per_s,
            beta_err_cm_per_s: p.beta_err_cm_per_s,
            growth_law: fit_growth_law(&p.series, 0.0, lo, hi).ok(),
            fit_range_crossing_s: crossing_time(p, lo, hi),
            fit_range_cm2: p.fit_range_cm2,
        });
    }
    let mut freqs: Vec<f64> = out.iter().map(|p| p.freq_hz).collect();
    freqs.sort_by(f64::total_cmp);
    freqs.dedup();
    let frequencies = freqs
        .iter()
        .map(|&f| {
            let at: Vec<&PointGrowth> = out.iter().filter(|p| p.freq_hz == f).collect();
            let with_beta: Vec<&&PointGrowth> =
                at.iter().filter(|p| p.beta_cm_per_s.is_some()).collect();
            let beta_fit = linear_fit(
                &with_beta.iter().map(|p| p.accel_g).collect::<Vec<_>>(),
                &with_beta
                    .iter()
                    .map(|p| p.beta_cm_per_s.unwrap_or(0.0))
                    .collect::<Vec<_>>(),
                &with_beta
                    .iter()
                    .map(|p| p.beta_err_cm_per_s.unwrap_or(0.0))
                    .collect::<Vec<_>>(),
            );
            let laws: Vec<(f64, GrowthLaw)> = at
                .iter()
                .filter_map(|p| p.growth_law.map(|g| (p.accel_g, g)))
                .filter(|(_, g)| g.exponent_err.is_finite() && g.exponent_err > 0.0)
                .collect();
            let (exponent_mean, exponent_sd) = if laws.is_empty() {
                (None, None)
            } else {
                let w: f64 = laws.iter().map(|(_, g)| 1.0 / g.exponent_err.powi(2)).sum();
                let m = laws
                    .iter()
                    .map(|(_, g)| g.exponent / g.exponent_err.powi(2))
                    .sum::<f64>()
                    / w;
                let k = laws.len() as f64;
                let mu = laws.iter().map(|(_, g)| g.exponent).sum::<f64>() / k;
                let sd = if laws.len() > 1 {
                    (laws
                        .iter()
                        .map(|(_, g)| (g.exponent - mu).powi(2))
                        .sum::<f64>()
                        / (k - 1.0))
                        .sqrt()
                } else {
                    f64::NAN
                };
                (Some(m), Some(sd))
            };
            let exponent_vs_accel = ordinary_fit(
                &laws.iter().map(|(a, _)| *a).collect::<Vec<_>>(),
                &laws.iter().map(|(_, g)| g.exponent).collect::<Vec<_>>(),
            );
            FrequencyGrowth {
                freq_hz: f,
                beta_fit,
                exponent_mean,
                exponent_sd,
                exponent_spread: Spread::of(laws.iter().map(|(_, g)| g.exponent)),
                exponent_vs_accel,
                a_l_g: a_l.get(&(f.round() as u64)).copied(),
            }
        })
        .collect();
    let groups = groups_of(&out);
    let slowdowns = slowdowns_of(&groups);
    GrowthReport {
        points: out,
        groups,
        frequencies,
        slowdowns,
    }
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
        plot::area(&p("area"), &points, &report)?;
        plot::rate(&p("dadt-vs-p"), &points, &report)?;
        plot::beta(&p("beta"), &report)?;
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

mod plot {
    use super::{GrowthReport, Path};
    use plotters::prelude::*;
    use shaker_protocols::beta_fit::{BetaConfig, fit_beta};
    use shaker_protocols::front_velocity::FrontPointResult;

    fn colour(i: usize) -> RGBColor {
        const C: [RGBColor; 10] = [
            RGBColor(31, 119, 180),
            RGBColor(255, 127, 14),
            RGBColor(44, 160, 44),
            RGBColor(214, 39, 40),
            RGBColor(148, 103, 189),
            RGBColor(140, 86, 75),
            RGBColor(227, 119, 194),
            RGBColor(127, 127, 127),
            RGBColor(188, 189, 34),
            RGBColor(23, 190, 207),
        ];
        C[i % C.len()]
    }

    /// The index of the point's (f, Γ) group: its colour, and whether it is the group's first
    /// point (which carries the legend entry).
    fn group_of(rep: &GrowthReport, p: &FrontPointResult, i: usize) -> (usize, bool) {
        let k = rep
            .groups
            .iter()
            .position(|g| super::same(g.freq_hz, p.freq_hz) && super::same(g.accel_g, p.accel_g))
            .unwrap_or(0);
        let first = rep.points[..i]
            .iter()
            .all(|q| !(super::same(q.freq_hz, p.freq_hz) && super::same(q.accel_g, p.accel_g)));
        (k, first)
    }

    /// Fig. 5: A(t) log–log, one colour per (f, Γ), the power-law fit over the fit range.
    pub fn area(path: &Path, pts: &[FrontPointResult], rep: &GrowthReport) -> anyhow::Result<()> {
        let root = SVGBackend::new(path, (720, 520)).into_drawing_area();
        root.fill(&WHITE)?;
        let t_hi = pts
            .iter()
            .flat_map(|p| p.series.iter().map(|s| s.t_s))
            .fold(1.0, f64::max);
        let a_hi = pts.iter().map(|p| p.max_area_cm2).fold(1.0, f64::max);
        let mut c = ChartBuilder::on(&root)
            .caption(
                "Gas area A(t) after the kick (Fig. 5 style)",
                ("sans-serif", 18),
            )
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(55)
            .build_cartesian_2d((0.2..t_hi * 1.2).log_scale(), (0.5..a_hi * 1.5).log_scale())?;
        c.configure_mesh()
            .x_desc("t after perturbation (s)")
            .y_desc("A (cm²)")
            .draw()?;
        for (i, (p, g)) in pts.iter().zip(&rep.points).enumerate() {
            let (k, first) = group_of(rep, p, i);
            let col = colour(k);
            let group = &rep.groups[k];
            let label = match (group.exponent, g.growth_law) {
                (Some(n), _) if group.repeats > 1 => format!(
                    "{} Hz, {} g: n = {:.2} ± {:.2} (sd {:.2}, {} of {} runs)",
                    p.freq_hz, p.accel_g, n.mean, n.sem, n.sd, n.n, group.repeats
                ),
                (_, Some(l)) => format!(
                    "{} Hz, {} g: n = {:.2} ± {:.2}",
                    p.freq_hz, p.accel_g, l.exponent, l.exponent_err
                ),
                _ => format!("{} Hz, {} g", p.freq_hz, p.accel_g),
            };
            let marker = if p.freq_hz < 60.0 { 0 } else { 1 };
            let anno = c.draw_series(
                p.series
                    .iter()
                    .filter(|s| s.area_cm2 > 0.5 && s.t_s > 0.2)
                    .map(move |s| {
                        if marker == 0 {
                            Circle::new((s.t_s, s.area_cm2), 2, col.filled()).into_dyn()
                        } else {
                            TriangleMarker::new((s.t_s, s.area_cm2), 3, col.filled()).into_dyn()
                        }
                    }),
            )?;
            if first {
                anno.label(label).legend(move |(x, y)| {
                    if marker == 0 {
                        Circle::new((x, y), 3, col.filled()).into_dyn()
                    } else {
                        TriangleMarker::new((x, y), 4, col.filled()).into_dyn()
                    }
                });
            }
            if let Some(l) = g.growth_law {
                let [lo, hi] = g.fit_range_cm2;
                // The fit range's span in t, within the filmed time (a slow front's line
                // would run on past its last frame).
                let t_last = p.series.last().map_or(f64::INFINITY, |s| s.t_s);
                let (t0, t1) = (
                    (lo / l.prefactor_cm2).powf(1.0 / l.exponent),
                    (hi / l.prefactor_cm2).powf(1.0 / l.exponent).min(t_last),
                );
                c.draw_series(LineSeries::new(
                    (0..20).map(|k| {
                        let t = t0 * (t1 / t0).powf(k as f64 / 19.0);
                        (t, l.prefactor_cm2 * t.powf(l.exponent))
                    }),
                    BLACK.stroke_width(1),
                ))?;
            }
        }
        c.configure_series_labels()
            .border_style(BLACK)
            .background_style(WHITE.mix(0.9))
            .label_font(("sans-serif", 11))
            .position(SeriesLabelPosition::LowerRight)
            .draw()?;
        root.present()?;
        Ok(())
    }

    /// Fig. 6: smoothed dA/dt against P, fitted points filled, the β lines.
    pub fn rate(path: &Path, pts: &[FrontPointResult], rep: &GrowthReport) -> anyhow::Result<()> {
        let root = SVGBackend::new(path, (720, 520)).into_drawing_area();
        root.fill(&WHITE)?;
        let fits: Vec<_> = pts
            .iter()
            .map(|p| {
                let cfg = BetaConfig {
                    window: 11,
                    min_area_cm2: p.fit_range_cm2[0],
                    max_area_cm2: p.fit_range_cm2[1],
                };
                fit_beta(&p.series, &cfg).ok()
            })
            .collect();
        let p_hi = fits
            .iter()
            .flatten()
            .flat_map(|f| f.points.iter().map(|q| q.perimeter_cm))
            .fold(1.0, f64::max);
        let r_hi = fits
            .iter()
            .flatten()
            .flat_map(|f| f.points.iter().map(|q| q.dadt_cm2_per_s))
            .fold(1.0, f64::max);
        let mut c = ChartBuilder::on(&root)
            .caption(
                "dA/dt against the front perimeter P (Fig. 6 style; 11-point running averages)",
                ("sans-serif", 16),
            )
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(55)
            .build_cartesian_2d(0.0..p_hi * 1.05, 0.0..r_hi * 1.05)?;
        c.configure_mesh()
            .x_desc("P (cm)")
            .y_desc("dA/dt (cm²/s)")
            .draw()?;
        for (i, (p, f)) in pts.iter().zip(&fits).enumerate() {
            let Some(f) = f else { continue };
            let (k, _) = group_of(rep, p, i);
            let col = colour(k);
            let group = &rep.groups[k];
            // The legend entry goes with the group's first point that has a fit.
            let first = pts[..i].iter().zip(&fits[..i]).all(|(q, g)| {
                g.is_none()
                    || !(super::same(q.freq_hz, p.freq_hz) && super::same(q.accel_g, p.accel_g))
            });
            let anno = c.draw_series(f.points.iter().map(|q| {
                let style = if q.fitted {
                    col.filled()
                } else {
                    col.stroke_width(1)
                };
                Circle::new((q.perimeter_cm, q.dadt_cm2_per_s), 3, style)
            }))?;
            if first {
                let label = match group.beta_cm_per_s {
                    Some(b) if group.repeats > 1 => format!(
                        "{} Hz, {} g: β = {:.3} ± {:.3} cm/s (sd {:.3}, {} of {} runs)",
                        p.freq_hz, p.accel_g, b.mean, b.sem, b.sd, b.n, group.repeats
                    ),
                    _ => format!(
                        "{} Hz, {} g: β = {:.3} ± {:.3} cm/s",
                        p.freq_hz, p.accel_g, f.beta_cm_per_s, f.beta_err_cm_per_s
                    ),
                };
                anno.label(label)
                    .legend(move |(x, y)| Circle::new((x, y), 3, col.filled()));
            }
            let pm = f
                .points
                .iter()
                .filter(|q| q.fitted)
                .map(|q| q.perimeter_cm)
                .fold(0.0, f64::max);
            c.draw_series(LineSeries::new(
                [(0.0, 0.0), (pm, f.beta_cm_per_s * pm)],
                col.stroke_width(1),
            ))?;
        }
        c.configure_series_labels()
            .border_style(BLACK)
            .background_style(WHITE.mix(0.9))
            .label_font(("sans-serif", 11))
            .position(SeriesLabelPosition::UpperLeft)
            .draw()?;
        root.present()?;
        Ok(())
    }

    /// β(Γ) per frequency, the weighted linear fit and its zero crossing, a_l(f) dashed.
    pub fn beta(path: &Path, rep: &GrowthReport) -> anyhow::Result<()> {
        let root = SVGBackend::new(path, (720, 520)).into_drawing_area();
        root.fill(&WHITE)?;
        let mut g_lo = rep
            .points
            .iter()
            .map(|p| p.accel_g)
            .fold(f64::INFINITY, f64::min);
        let g_hi = rep.points.iter().map(|p| p.accel_g).fold(0.0, f64::max);
        for f in &rep.frequencies {
            if let Some(b) = &f.beta_fit {
                g_lo = g_lo.min(b.zero_crossing_g);
            }
            if let Some(a) = f.a_l_g {
                g_lo = g_lo.min(a);
            }
        }
        let (g_lo, g_hi) = (g_lo - 0.01, g_hi + 0.01);
        let b_hi = rep
            .points
            .iter()
            .filter_map(|p| Some(p.beta_cm_per_s? + p.beta_err_cm_per_s?))
            .fold(0.1, f64::max);
        let mut c = ChartBuilder::on(&root)
            .caption(
                "Front velocity β against Γ; lines: weighted fits, dashed: a_l(f)",
                ("sans-serif", 16),
            )
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(55)
            .build_cartesian_2d(g_lo..g_hi, -0.05 * b_hi..b_hi * 1.1)?;
        c.configure_mesh()
            .x_desc("Γ (g)")
            .y_desc("β (cm/s)")
            .draw()?;
        for (i, f) in rep.frequencies.iter().enumerate() {
            let col = colour(i);
            let at: Vec<_> = rep
                .points
                .iter()
                .filter(|p| p.freq_hz == f.freq_hz)
                .collect();
            c.draw_series(at.iter().filter_map(|p| {
                let (b, e) = (p.beta_cm_per_s?, p.beta_err_cm_per_s?);
                Some(ErrorBar::new_vertical(
                    p.accel_g,
                    b - e,
                    b,
                    b + e,
                    col.filled(),
                    6,
                ))
            }))?;
            let label = match &f.beta_fit {
                Some(b) => format!(
                    "{} Hz: zero at {:.3} ± {:.3} g{}",
                    f.freq_hz,
                    b.zero_crossing_g,
                    b.zero_crossing_err_g,
                    f.a_l_g
                        .map(|a| format!(", a_l = {a:.3} g"))
                        .unwrap_or_default()
                ),
                None => format!("{} Hz", f.freq_hz),
            };
            c.draw_series(at.iter().filter_map(|p| {
                Some(Circle::new((p.accel_g, p.beta_cm_per_s?), 4, col.filled()))
            }))?
            .label(label)
            .legend(move |(x, y)| Circle::new((x, y), 4, col.filled()));
            // Points without β (the front died): open circles at 0.
            c.draw_series(
                at.iter()
                    .filter(|p| p.beta_cm_per_s.is_none())
                    .map(|p| Circle::new((p.accel_g, 0.0), 4, col.stroke_width(1))),
            )?;
            if let Some(b) = &f.beta_fit {
                let x1 = at.iter().map(|p| p.accel_g).fold(0.0, f64::max);
                c.draw_series(LineSeries::new(
                    [(b.zero_crossing_g, 0.0), (x1, b.intercept + b.slope * x1)],
                    col.stroke_width(2),
                ))?;
            }
            if let Some(a) = f.a_l_g {
                c.draw_series(DashedLineSeries::new(
                    [(a, -0.05 * b_hi), (a, b_hi * 1.1)],
                    6,
                    4,
                    col.stroke_width(1),
                ))?;
            }
        }
        c.draw_series(LineSeries::new([(g_lo, 0.0), (g_hi, 0.0)], BLACK.mix(0.4)))?;
        c.configure_series_labels()
            .border_style(BLACK)
            .background_style(WHITE.mix(0.9))
            .label_font(("sans-serif", 12))
            .position(SeriesLabelPosition::UpperLeft)
            .draw()?;
        root.present()?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(f: f64, g: f64, beta: Option<f64>, n: Option<f64>, cross: Option<f64>) -> PointGrowth {
        PointGrowth {
            freq_hz: f,
            accel_g: g,
            beta_cm_per_s: beta,
            beta_err_cm_per_s: beta.map(|b| 0.1 * b),
            growth_law: n.map(|n| GrowthLaw {
                exponent: n,
                exponent_err: 0.05,
                prefactor_cm2: 1.0,
                t0_s: 0.0,
                points_used: 10,
            }),
            fit_range_crossing_s: cross,
            fit_range_cm2: [5.5, 44.0],
        }
    }

    /// Repeats at one (f, Γ) are grouped with their mean, sd and standard error; a front that
    /// died counts as a repeat without values; the slowdown between two frequencies at the same
    /// Γ is the ratio of the means.
    #[test]
    fn repeats_are_grouped_and_give_the_slowdown_at_the_same_gamma() {
        let pts = vec![
            point(40.0, 0.94, Some(3.0), Some(1.2), Some(0.9)),
            point(80.0, 0.94, Some(0.6), Some(1.0), Some(3.6)),
            point(40.0, 0.94, Some(2.0), Some(1.4), Some(1.1)),
            point(80.0, 0.94, Some(0.4), Some(0.8), Some(4.4)),
            point(80.0, 0.94, None, None, None),
            point(40.0, 0.78, Some(1.0), Some(1.0), Some(3.0)),
        ];
        let g = groups_of(&pts);
        assert_eq!(g.len(), 3);
        assert_eq!((g[0].freq_hz, g[0].accel_g, g[0].repeats), (40.0, 0.78, 1));
        let g40 = &g[1];
        assert_eq!((g40.freq_hz, g40.accel_g, g40.repeats), (40.0, 0.94, 2));
        let n = g40.exponent.unwrap();
        // 1.2 and 1.4: sd √0.02, standard error 0.1.
        assert!((n.mean - 1.3).abs() < 1e-12, "{n:?}");
        assert!((n.sd - 0.02f64.sqrt()).abs() < 1e-12, "{n:?}");
        assert!((n.sem - 0.1).abs() < 1e-9, "{n:?}");
        let g80 = &g[2];
        assert_eq!(g80.repeats, 3);
        assert_eq!(g80.beta_cm_per_s.unwrap().n, 2);
        assert!(g[0].exponent.unwrap().sd.is_nan());
        let d = slowdowns_of(&g);
        assert_eq!(d.len(), 1);
        let d = &d[0];
        assert_eq!((d.freq_lo_hz, d.freq_hi_hz, d.accel_g), (40.0, 80.0, 0.94));
        // Crossing 4.0 s against 1.0 s; β 2.5 against 0.5.
        assert!((d.crossing_ratio.unwrap() - 4.0).abs() < 1e-9);
        assert!((d.beta_ratio.unwrap() - 5.0).abs() < 1e-9);
        // (sem/mean)² summed: crossing 0.1/1.0 and 0.4/4.0 → 4 · √0.02.
        assert!((d.crossing_ratio_err.unwrap() - 4.0 * 0.02f64.sqrt()).abs() < 1e-9);
    }

    /// Equal weights, errors from the scatter: the textbook slope error
    /// s / √Σ(x − x̄)² with s² = Σ r² / (n − 2).
    #[test]
    fn the_ordinary_fit_takes_its_errors_from_the_scatter() {
        let x = [0.74, 0.78, 0.82, 0.86, 0.90];
        let r = [0.1, -0.2, 0.15, -0.05, 0.0];
        let y: Vec<f64> = x.iter().zip(r).map(|(a, e)| 1.0 + 2.0 * a + e).collect();
        let f = ordinary_fit(&x, &y).unwrap();
        let xm = x.iter().sum::<f64>() / 5.0;
        let sxx: f64 = x.iter().map(|a| (a - xm).powi(2)).sum();
        let b = x.iter().zip(&y).map(|(a, v)| (a - xm) * v).sum::<f64>() / sxx;
        let a = y.iter().sum::<f64>() / 5.0 - b * xm;
        let s2 = x
            .iter()
            .zip(&y)
            .map(|(u, v)| (v - a - b * u).powi(2))
            .sum::<f64>()
            / 3.0;
        assert!((f.slope - b).abs() < 1e-9, "{f:?}");
        assert!((f.slope_err - (s2 / sxx).sqrt()).abs() < 1e-9, "{f:?}");
        assert!((f.chi2_per_dof - 1.0).abs() < 1e-9);
    }

    #[test]
    fn the_linear_fit_recovers_a_line_and_its_zero() {
        // β = 9 (Γ − 0.87) exactly, equal errors: the fit returns the line and zero at 0.87.
        let x = [0.89, 0.91, 0.93, 0.95];
        let y: Vec<f64> = x.iter().map(|a| 9.0 * (a - 0.87)).collect();
        let f = linear_fit(&x, &y, &[0.05; 4]).unwrap();
        assert!((f.slope - 9.0).abs() < 1e-9);
        assert!((f.zero_crossing_g - 0.87).abs() < 1e-9);
        // The zero-crossing error follows the delta method: with σ = 0.05 cm/s on four points
        // 0.02 g apart, σ(x0) = σ/|b|·√(1/n + (x0 − x̄)²/Σ(x − x̄)²).
        let xm = 0.92;
        let sxx: f64 = x.iter().map(|a| (a - xm) * (a - xm)).sum();
        let want = 0.05 / 9.0 * (0.25 + (0.87_f64 - xm).powi(2) / sxx).sqrt();
        assert!(
            (f.zero_crossing_err_g / want - 1.0).abs() < 1e-6,
            "{} vs {want}",
            f.zero_crossing_err_g
        );
    }
}
