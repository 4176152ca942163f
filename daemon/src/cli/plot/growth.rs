//! `shaker growth`'s figures: A(t) on log–log axes (Fig. 5), dA/dt against P(A) (Fig. 6)
//! and β(Γ) with its fit (the β figure), as SVG.

use std::path::Path;

use plotters::prelude::*;
use shaker_protocols::beta_fit::{BetaConfig, fit_beta};
use shaker_protocols::front_velocity::FrontPointResult;
use shaker_protocols::front_velocity::growth::{GrowthReport, same};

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
        .position(|g| same(g.freq_hz, p.freq_hz) && same(g.accel_g, p.accel_g))
        .unwrap_or(0);
    let first = rep.points[..i]
        .iter()
        .all(|q| !(same(q.freq_hz, p.freq_hz) && same(q.accel_g, p.accel_g)));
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
            g.is_none() || !(same(q.freq_hz, p.freq_hz) && same(q.accel_g, p.accel_g))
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
        c.draw_series(
            at.iter()
                .filter_map(|p| Some(Circle::new((p.accel_g, p.beta_cm_per_s?), 4, col.filled()))),
        )?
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
