//! `shaker sim front --plot`: A(t) (log–log, as the paper's Fig. 5) and dA/dt against P
//! (Fig. 6) side by side, for one filmed run.

use std::path::Path;

use plotters::prelude::*;
use shaker_protocols::beta_fit::{BetaFit, GrowthLaw};

/// One frame pair of the run: time since the kick, the imaged and the true gas area.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AreaPoint {
    pub t: f64,
    pub area_cm2: f64,
    pub true_area_cm2: f64,
}

/// What the figure shows of a run: its areas and fits, at (f, Γ).
#[derive(Debug, Clone, Copy)]
pub struct FrontRun<'a> {
    pub points: &'a [AreaPoint],
    pub growth_law: Option<&'a GrowthLaw>,
    pub beta_fit: Option<&'a BetaFit>,
    pub beta_cm_per_s: Option<f64>,
    pub beta_err_cm_per_s: Option<f64>,
    pub freq_hz: f64,
    pub accel_g: f64,
}

pub fn draw(path: &Path, run: &FrontRun) -> anyhow::Result<()> {
    let (pts, f, a) = (run.points, run.freq_hz, run.accel_g);
    let root = SVGBackend::new(path, (1100, 480)).into_drawing_area();
    root.fill(&WHITE)?;
    let (left, right) = root.split_horizontally(550);
    let grown: Vec<&AreaPoint> = pts.iter().filter(|p| p.area_cm2 > 0.0).collect();
    let (t_lo, t_hi) = (
        grown.first().map(|p| p.t).unwrap_or(0.5).max(0.1),
        pts.last().map(|p| p.t).unwrap_or(1.0).max(1.0),
    );
    let a_hi = pts
        .iter()
        .map(|p| p.area_cm2.max(p.true_area_cm2))
        .fold(1.0, f64::max);
    let mut c = ChartBuilder::on(&left)
        .caption(
            format!("Gas area, f = {f} Hz, Γ = {a} g"),
            ("sans-serif", 18),
        )
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(55)
        .build_cartesian_2d(
            (t_lo..t_hi * 1.1).log_scale(),
            (0.1..a_hi * 1.5).log_scale(),
        )?;
    c.configure_mesh()
        .x_desc("t after perturbation (s)")
        .y_desc("A (cm²)")
        .draw()?;
    c.draw_series(
        grown
            .iter()
            .map(|p| Circle::new((p.t, p.area_cm2), 3, BLUE.filled())),
    )?
    .label("image")
    .legend(|(x, y)| Circle::new((x, y), 3, BLUE.filled()));
    c.draw_series(LineSeries::new(
        pts.iter()
            .filter(|p| p.true_area_cm2 > 0.0)
            .map(|p| (p.t, p.true_area_cm2)),
        BLACK,
    ))?
    .label("ground truth")
    .legend(|(x, y)| PathElement::new(vec![(x - 10, y), (x + 10, y)], BLACK));
    if let Some(g) = run.growth_law {
        c.draw_series(LineSeries::new(
            (0..50).map(|i| {
                let t = t_lo * (t_hi / t_lo).powf(i as f64 / 49.0);
                (t, g.prefactor_cm2 * (t - g.t0_s).powf(g.exponent))
            }),
            RED.stroke_width(1),
        ))?
        .label(format!("A ∝ t^{:.2}", g.exponent))
        .legend(|(x, y)| PathElement::new(vec![(x - 10, y), (x + 10, y)], RED));
    }
    c.configure_series_labels()
        .border_style(BLACK)
        .background_style(WHITE)
        .position(SeriesLabelPosition::UpperLeft)
        .draw()?;

    let rate: Vec<(f64, f64, bool)> = run
        .beta_fit
        .map(|b| {
            b.points
                .iter()
                .map(|q| (q.perimeter_cm, q.dadt_cm2_per_s, q.fitted))
                .collect()
        })
        .unwrap_or_default();
    let p_hi = rate.iter().map(|r| r.0).fold(1.0, f64::max);
    let r_hi = rate.iter().map(|r| r.1).fold(0.1, f64::max);
    let r_lo = rate.iter().map(|r| r.1).fold(0.0, f64::min);
    let mut c = ChartBuilder::on(&right)
        .caption("dA/dt vs P (11-point running average)", ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(55)
        .build_cartesian_2d(0.0..p_hi * 1.1, r_lo * 1.1..r_hi * 1.1)?;
    c.configure_mesh()
        .x_desc("P (cm)")
        .y_desc("dA/dt (cm²/s)")
        .draw()?;
    c.draw_series(rate.iter().map(|&(p, r, fitted)| {
        let col = if fitted {
            BLUE
        } else {
            RGBColor(170, 170, 170)
        };
        Circle::new((p, r), 3, col.filled())
    }))?;
    if let (Some(b), Some(e)) = (run.beta_cm_per_s, run.beta_err_cm_per_s) {
        c.draw_series(LineSeries::new(
            [(0.0, 0.0), (p_hi * 1.1, b * p_hi * 1.1)],
            RED,
        ))?
        .label(format!("β = {b:.3} ± {e:.3} cm/s"))
        .legend(|(x, y)| PathElement::new(vec![(x - 10, y), (x + 10, y)], RED));
        c.configure_series_labels()
            .border_style(BLACK)
            .background_style(WHITE)
            .position(SeriesLabelPosition::UpperLeft)
            .draw()?;
    }
    root.present()?;
    Ok(())
}
