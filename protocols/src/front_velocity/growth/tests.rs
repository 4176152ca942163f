//! Tests of the growth analysis on constructed points.

use super::*;
use crate::beta_fit::GrowthLaw;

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
