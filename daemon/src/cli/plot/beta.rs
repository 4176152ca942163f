//! `shaker front --plot`: β ± error against Γ, one colour per frequency; points without a β
//! are drawn as open circles at 0 (no front: the gas died or was never fitted).

use std::path::Path;

use plotters::prelude::*;
use shaker_protocols::front_velocity::FrontPointResult;

pub fn draw(path: &Path, name: &str, pts: &[FrontPointResult]) -> anyhow::Result<()> {
    let root = SVGBackend::new(path, (640, 460)).into_drawing_area();
    root.fill(&WHITE)?;
    let g_lo = pts.iter().map(|p| p.accel_g).fold(f64::INFINITY, f64::min);
    let g_hi = pts
        .iter()
        .map(|p| p.accel_g)
        .fold(f64::NEG_INFINITY, f64::max);
    let (g_lo, g_hi) = if g_lo.is_finite() && g_hi > g_lo {
        (g_lo - 0.01, g_hi + 0.01)
    } else {
        (0.8, 1.0)
    };
    let b_hi = pts
        .iter()
        .filter_map(|p| Some(p.beta_cm_per_s? + p.beta_err_cm_per_s?))
        .fold(0.1, f64::max);
    let b_lo = pts
        .iter()
        .filter_map(|p| Some(p.beta_cm_per_s? - p.beta_err_cm_per_s?))
        .fold(-0.05 * b_hi, f64::min);
    let mut c = ChartBuilder::on(&root)
        .caption(format!("Front velocity β ({name})"), ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(g_lo..g_hi, b_lo * 1.1..b_hi * 1.1)?;
    c.configure_mesh()
        .x_desc("Γ (g)")
        .y_desc("β (cm/s)")
        .draw()?;
    let mut freqs: Vec<f64> = pts.iter().map(|p| p.freq_hz).collect();
    freqs.sort_by(f64::total_cmp);
    freqs.dedup();
    for (k, f) in freqs.iter().enumerate() {
        let col = Palette99::pick(k).to_rgba();
        let mine: Vec<&FrontPointResult> = pts.iter().filter(|p| p.freq_hz == *f).collect();
        c.draw_series(mine.iter().filter_map(|p| {
            let (b, e) = (p.beta_cm_per_s?, p.beta_err_cm_per_s?);
            Some(ErrorBar::new_vertical(
                p.accel_g,
                b - e,
                b,
                b + e,
                col.filled(),
                8,
            ))
        }))?;
        c.draw_series(
            mine.iter()
                .filter_map(|p| Some(Circle::new((p.accel_g, p.beta_cm_per_s?), 4, col.filled()))),
        )?
        .label(format!("{f} Hz"))
        .legend(move |(x, y)| Circle::new((x, y), 4, col.filled()));
        c.draw_series(
            mine.iter()
                .filter(|p| p.beta_cm_per_s.is_none())
                .map(|p| Circle::new((p.accel_g, 0.0), 4, col.stroke_width(1))),
        )?;
    }
    c.configure_series_labels()
        .border_style(BLACK)
        .background_style(WHITE)
        .position(SeriesLabelPosition::UpperLeft)
        .draw()?;
    root.present()?;
    Ok(())
}
