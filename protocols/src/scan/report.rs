//! A scan's result and its outputs: f_t, JSON, CSV and the Fig. 4-style phase diagram.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::crystal::points::{CrystalPoint, CrystalPointKind};
use crate::search::ThresholdEstimate;
use crate::truth_check::TruthComparison;

/// First guesses from the ramps.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct FirstGuess {
    /// Γ where the up-ramp melted (None: it did not).
    pub a_c_g: Option<f64>,
    /// Γ where the down-ramp froze (None: it did not).
    pub a_l_g: Option<f64>,
}

/// a_l and a_c at one frequency.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrequencyResult {
    pub freq_hz: f64,
    pub a_l: ThresholdEstimate,
    pub a_c: ThresholdEstimate,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub first_guess: Option<FirstGuess>,
    /// Rig time spent at this frequency, s.
    pub rig_time_s: f64,
    /// The a_l trials' camera decisions against the ground truth (simulated camera only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub a_l_truth: Option<TruthComparison>,
    /// The same for a_c.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub a_c_truth: Option<TruthComparison>,
    /// The crystal's freezing and evaporation points (the scan file's `[crystal]`; empty when
    /// not asked for), each with its interval, or the reason it has none.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub crystal_points: Vec<CrystalPoint>,
}

/// The scan's result: one entry per frequency (ascending) and f_t.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScanResult {
    pub name: String,
    pub results: Vec<FrequencyResult>,
    /// Where a_c(f) − a_l(f) first closes (linear interpolation); null if not bracketed.
    pub f_t_hz: Option<f64>,
}

/// The frequency where the band a_l..a_c closes: where the resolved gap
/// `a_c.ci95[0] − a_l.ci95[1]` (positive while the two 95 % intervals are apart) first turns
/// ≤ 0 between neighbouring frequencies, interpolated linearly. Using the intervals, not the
/// estimates, keeps noise from inventing a crossing: above f_t an a_l trial at Γ ≥ a_c melts
/// by itself, so the measured a_l sits on a_c and the estimates' sign is noise.
pub fn transition_frequency(results: &[FrequencyResult]) -> Option<f64> {
    let gap = |r: &FrequencyResult| r.a_c.ci95[0] - r.a_l.ci95[1];
    results.windows(2).find_map(|w| {
        let (g0, g1) = (gap(&w[0]), gap(&w[1]));
        (g0 > 0.0 && g1 <= 0.0)
            .then(|| w[0].freq_hz + (w[1].freq_hz - w[0].freq_hz) * g0 / (g0 - g1))
    })
}

/// The scan as CSV: one row per frequency.
pub fn to_csv(result: &ScanResult) -> String {
    let mut s = String::from(
        "freq_hz,a_l_g,a_l_lo_g,a_l_hi_g,a_l_trials,a_c_g,a_c_lo_g,a_c_hi_g,a_c_trials\n",
    );
    for r in &result.results {
        s.push_str(&format!(
            "{},{:.5},{:.5},{:.5},{},{:.5},{:.5},{:.5},{}\n",
            r.freq_hz,
            r.a_l.estimate,
            r.a_l.ci95[0],
            r.a_l.ci95[1],
            r.a_l.trials,
            r.a_c.estimate,
            r.a_c.ci95[0],
            r.a_c.ci95[1],
            r.a_c.trials
        ));
    }
    s
}

/// The phase diagram as SVG, in the style of the paper's Fig. 4: a_l (circles) and a_c
/// (squares) against f with their 95 % intervals, and f_t if bracketed.
pub fn phase_diagram_svg(result: &ScanResult, title: &str) -> Result<String, String> {
    use plotters::prelude::*;
    let mut svg = String::new();
    {
        // A strip under the plot names each crystal point asked for and not found (two lines
        // each: which, and why).
        let missing_n = result
            .results
            .iter()
            .flat_map(|r| r.crystal_points.iter())
            .filter(|p| p.estimate_g.is_none())
            .count() as u32;
        let root =
            SVGBackend::with_string(&mut svg, (720, 480 + 30 * missing_n)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let (plot, notes) = root.split_vertically(480);
        let fs: Vec<f64> = result.results.iter().map(|r| r.freq_hz).collect();
        let (f0, f1) = fs
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &f| {
                (a.min(f), b.max(f))
            });
        let (mut g0, mut g1) = (f64::INFINITY, f64::NEG_INFINITY);
        for r in &result.results {
            for e in [&r.a_l, &r.a_c] {
                g0 = g0.min(e.ci95[0]);
                g1 = g1.max(e.ci95[1]);
            }
            for [lo, hi] in r.crystal_points.iter().filter_map(|p| p.interval_g) {
                g0 = g0.min(lo);
                g1 = g1.max(hi);
            }
        }
        if !g0.is_finite() {
            (g0, g1) = (0.7, 1.1);
        }
        let pad_f = ((f1 - f0) * 0.08).max(5.0);
        let pad_g = ((g1 - g0) * 0.15).max(0.02);
        let mut chart = ChartBuilder::on(&plot)
            .caption(title, ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(56)
            .build_cartesian_2d((f0 - pad_f)..(f1 + pad_f), (g0 - pad_g)..(g1 + pad_g))
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_desc("f (Hz)")
            .y_desc("a / g")
            .disable_mesh()
            .draw()
            .map_err(|e| e.to_string())?;
        let series = [
            ("a_l (perturbed)", BLUE, 0usize),
            ("a_c (spontaneous)", RED, 1usize),
        ];
        for (label, color, which) in series {
            let pts: Vec<(f64, f64, f64, f64)> = result
                .results
                .iter()
                .map(|r| {
                    let e = if which == 0 { &r.a_l } else { &r.a_c };
                    (r.freq_hz, e.estimate, e.ci95[0], e.ci95[1])
                })
                .collect();
            chart
                .draw_series(LineSeries::new(pts.iter().map(|p| (p.0, p.1)), color))
                .map_err(|e| e.to_string())?
                .label(label)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
                });
            chart
                .draw_series(
                    pts.iter()
                        .map(|p| ErrorBar::new_vertical(p.0, p.2, p.1, p.3, color.filled(), 8)),
                )
                .map_err(|e| e.to_string())?;
            if which == 0 {
                chart
                    .draw_series(
                        pts.iter()
                            .map(|p| Circle::new((p.0, p.1), 5, color.filled())),
                    )
                    .map_err(|e| e.to_string())?;
            } else {
                chart
                    .draw_series(pts.iter().map(|p| {
                        Rectangle::new(
                            [(p.0 - 0.012 * (f1 - f0 + 1.0), p.1), (p.0, p.1)],
                            color.filled(),
                        )
                    }))
                    .map_err(|e| e.to_string())?;
                chart
                    .draw_series(
                        pts.iter()
                            .map(|p| TriangleMarker::new((p.0, p.1), 7, color.filled())),
                    )
                    .map_err(|e| e.to_string())?;
            }
        }
        // The crystal's points as open symbols (the paper's): freezing ○, evaporation △, each
        // with its interval; a point asked for and not found is named under the plot.
        let mut missing = Vec::new();
        for (kind, color, label) in [
            (
                CrystalPointKind::Freezing,
                GREEN.mix(0.9),
                "crystal freezing",
            ),
            (
                CrystalPointKind::Evaporation,
                MAGENTA.mix(0.9),
                "crystal evaporation",
            ),
        ] {
            let pts: Vec<(f64, f64, [f64; 2])> = result
                .results
                .iter()
                .flat_map(|r| r.crystal_points.iter())
                .filter(|p| p.kind == kind)
                .filter_map(|p| match (p.estimate_g, p.interval_g) {
                    (Some(g), Some(iv)) => Some((p.freq_hz, g, iv)),
                    _ => {
                        missing.push((
                            format!("{} Hz, no {} point:", p.freq_hz, kind.name()),
                            p.reason.as_deref().unwrap_or("not found").to_string(),
                        ));
                        None
                    }
                })
                .collect();
            if pts.is_empty() {
                continue;
            }
            chart
                .draw_series(
                    pts.iter()
                        .map(|p| ErrorBar::new_vertical(p.0, p.2[0], p.1, p.2[1], color, 8)),
                )
                .map_err(|e| e.to_string())?;
            let stroke = color.stroke_width(2);
            if kind == CrystalPointKind::Freezing {
                chart
                    .draw_series(pts.iter().map(|p| Circle::new((p.0, p.1), 6, stroke)))
                    .map_err(|e| e.to_string())?
                    .label(label)
                    .legend(move |(x, y)| Circle::new((x + 9, y), 5, stroke));
            } else {
                chart
                    .draw_series(
                        pts.iter()
                            .map(|p| TriangleMarker::new((p.0, p.1), 7, stroke)),
                    )
                    .map_err(|e| e.to_string())?
                    .label(label)
                    .legend(move |(x, y)| TriangleMarker::new((x + 9, y), 6, stroke));
            }
        }
        for (k, (which, why)) in missing.iter().enumerate() {
            let y = 2 + 30 * k as i32;
            let head = ("sans-serif", 12).into_font().color(&BLACK);
            let body = ("sans-serif", 11).into_font().color(&BLACK);
            notes
                .draw(&Text::new(which.clone(), (70, y), head))
                .map_err(|e| e.to_string())?;
            notes
                .draw(&Text::new(why.clone(), (84, y + 14), body))
                .map_err(|e| e.to_string())?;
        }
        if let Some(ft) = result.f_t_hz {
            chart
                .draw_series(DashedLineSeries::new(
                    vec![(ft, g0 - pad_g), (ft, g1 + pad_g)],
                    6,
                    4,
                    BLACK.stroke_width(1),
                ))
                .map_err(|e| e.to_string())?
                .label(format!("f_t ≈ {ft:.0} Hz"))
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], BLACK));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            // a_l rises with f: the lower right is where no threshold is.
            .position(SeriesLabelPosition::LowerRight)
            .draw()
            .map_err(|e| e.to_string())?;
        root.present().map_err(|e| e.to_string())?;
    }
    Ok(svg)
}

/// Writes `scan.json`, `scan.csv` and `fig4-phase-diagram.svg` into `dir`; returns the paths.
pub fn write_outputs(result: &ScanResult, dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir)?;
    let json =
        serde_json::to_string_pretty(&ScanJson::from(result)).map_err(std::io::Error::other)?;
    let svg = phase_diagram_svg(result, &format!("{}: a_l(f), a_c(f)", result.name))
        .map_err(std::io::Error::other)?;
    let files = [
        (dir.join("scan.json"), json),
        (dir.join("scan.csv"), to_csv(result)),
        (dir.join("fig4-phase-diagram.svg"), svg),
    ];
    let mut out = Vec::new();
    for (path, text) in files {
        std::fs::write(&path, text)?;
        out.push(path);
    }
    Ok(out)
}

/// The scan's JSON document (the keys `results`, `freq_hz`, `a_l`, `a_c`, `estimate`, `ci95`,
/// `trials`, `f_t_hz` are a contract).
#[derive(Debug, Clone, Serialize)]
pub struct ScanJson<'a> {
    pub name: &'a str,
    pub results: &'a [FrequencyResult],
    pub f_t_hz: Option<f64>,
}

impl<'a> From<&'a ScanResult> for ScanJson<'a> {
    fn from(r: &'a ScanResult) -> Self {
        Self {
            name: &r.name,
            results: &r.results,
            f_t_hz: r.f_t_hz,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transition_frequency_interpolates_the_closing_band() {
        let est = |x: f64| ThresholdEstimate {
            estimate: x,
            ci95: [x - 0.005, x + 0.005],
            trials: 1,
            converged: true,
            at_range_edge: false,
            trial_log: vec![],
        };
        let fr = |f: f64, l: f64, c: f64| FrequencyResult {
            freq_hz: f,
            a_l: est(l),
            a_c: est(c),
            first_guess: None,
            rig_time_s: 0.0,
            a_l_truth: None,
            a_c_truth: None,
            crystal_points: Vec::new(),
        };
        let r = vec![
            fr(80.0, 0.88, 0.94),
            fr(100.0, 0.90, 0.93),
            fr(120.0, 0.95, 0.93),
        ];
        // Resolved gap 0.02 at 100 Hz, −0.03 at 120 Hz → 108 Hz.
        assert!((transition_frequency(&r).unwrap() - 108.0).abs() < 1e-9);
        assert_eq!(transition_frequency(&r[..2]), None);
    }
}
