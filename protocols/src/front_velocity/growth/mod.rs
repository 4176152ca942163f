//! The growth analysis of front runs (`shaker growth`): per point the power-law fit of A(t) over the fit
//! range and the time to cross it, per (f, Γ) group the spread over repeats, per frequency the
//! weighted β(Γ) line and its zero crossing, and the slowdown between frequencies at one Γ.

use std::collections::BTreeMap;

use crate::beta_fit::{GrowthLaw, fit_growth_law};
use crate::front_velocity::FrontPointResult;
use serde::Serialize;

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
pub(super) fn ratio(a: Spread, b: Spread) -> (f64, f64) {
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

pub fn same(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-9
}

pub(super) fn groups_of(points: &[PointGrowth]) -> Vec<GroupGrowth> {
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

pub(super) fn slowdowns_of(groups: &[GroupGrowth]) -> Vec<Slowdown> {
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

pub(super) fn crossing_time(p: &FrontPointResult, lo: f64, hi: f64) -> Option<f64> {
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

#[cfg(test)]
mod tests;
