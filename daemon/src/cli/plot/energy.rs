//! The paper's Fig. 7 (`shaker sim energy-curve --plot`): the single bead's mean energy against
//! the perturbation rate.

use plotters::prelude::*;
use shaker_sim::bead::{BeadParams, CurvePoint};

/// E against f_p on log–log axes, one line per acceleration, with E0 (per acceleration,
/// thin) and E1 (black) as horizontal lines.
pub fn draw(
    path: &std::path::Path,
    rows: &[CurvePoint],
    accels: &[f64],
    freq_hz: f64,
) -> anyhow::Result<()> {
    let positive = |x: f64| x.is_finite() && x > 0.0;
    let xs = rows.iter().map(|r| r.perturb_rate).filter(|&x| positive(x));
    let (x_lo, x_hi) = xs.fold((f64::MAX, f64::MIN), |(a, b), x| (a.min(x), b.max(x)));
    let ys = rows
        .iter()
        .flat_map(|r| [r.mean_energy, r.e0, r.e1])
        .filter(|&y| positive(y));
    let (y_lo, y_hi) = ys.fold((f64::MAX, f64::MIN), |(a, b), y| (a.min(y), b.max(y)));
    if !(x_lo < x_hi && y_lo <= y_hi) {
        anyhow::bail!("nothing to plot: need at least two positive perturbation rates");
    }
    let e1 = BeadParams {
        freq_hz,
        ..BeadParams::default()
    }
    .e1();
    let root = SVGBackend::new(path, (900, 600)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("Single bead: mean energy vs perturbation rate (f = {freq_hz} Hz)"),
            ("sans-serif", 22),
        )
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(75)
        .build_cartesian_2d(
            (x_lo..x_hi).log_scale(),
            (y_lo / 1.5..y_hi * 1.5).log_scale(),
        )?;
    chart
        .configure_mesh()
        .x_desc("perturbation rate f_p (Hz)")
        .y_desc("mean energy E (m²/s²)")
        .draw()?;
    let palette = [RED, BLUE, GREEN, MAGENTA, CYAN, BLACK];
    for (i, &a) in accels.iter().enumerate() {
        let color = palette[i % palette.len()];
        let pts: Vec<(f64, f64)> = rows
            .iter()
            .filter(|r| r.accel == a && positive(r.perturb_rate) && positive(r.mean_energy))
            .map(|r| (r.perturb_rate, r.mean_energy))
            .collect();
        chart
            .draw_series(LineSeries::new(pts.clone(), color.stroke_width(2)))?
            .label(format!("a = {a} g"))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
        chart.draw_series(pts.iter().map(|&p| Circle::new(p, 3, color.filled())))?;
        if let Some(e0) = rows
            .iter()
            .find(|r| r.accel == a)
            .map(|r| r.e0)
            .filter(|&e| positive(e))
        {
            chart
                .draw_series(LineSeries::new(
                    vec![(x_lo, e0), (x_hi, e0)],
                    color.mix(0.5).stroke_width(1),
                ))?
                .label(format!("E0 (a = {a} g)"))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.mix(0.5)));
        }
    }
    chart
        .draw_series(LineSeries::new(
            vec![(x_lo, e1), (x_hi, e1)],
            BLACK.stroke_width(2),
        ))?
        .label("E1 = g²/(8f²)")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(2)));
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerLeft)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}
