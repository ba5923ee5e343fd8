//! PNG plots of evaluation results (plotters, bitmap backend).

use super::CliError;
use dynibl::Error;
use dynibl::evaluation::{Budget, Row};
use plotters::prelude::*;
use std::path::Path;

/// Plots RMSE per frame (noise-corrected: the reference's own noise removed), one panel per
/// budget (equal shadow rays, equal time) and one line per method, log scale, with headroom
/// above the curves for the legend.
pub fn error_per_frame(path: &Path, title: &str, rows: &[Row]) -> Result<(), CliError> {
    let budgets: Vec<Budget> = [Budget::EqualRays, Budget::EqualTime]
        .into_iter()
        .filter(|b| rows.iter().any(|r| r.budget == *b))
        .collect();
    let err =
        |e: String| CliError::from(Error::invalid(path, format!("cannot draw the plot: {e}")));
    let panels = budgets.len().max(1);
    let root = BitMapBackend::new(path, (800 * panels as u32, 620)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    for (area, budget) in root.split_evenly((1, panels)).iter().zip(&budgets) {
        let rows: Vec<&Row> = rows.iter().filter(|r| r.budget == *budget).collect();
        draw_panel(area, *budget, title, &rows).map_err(err)?;
    }
    root.present().map_err(|e| err(e.to_string()))?;
    Ok(())
}

/// One budget's panel.
fn draw_panel(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    budget: Budget,
    title: &str,
    rows: &[&Row],
) -> Result<(), String> {
    let frames = rows
        .iter()
        .map(|r| r.rmse_per_frame.len())
        .max()
        .unwrap_or(0)
        .max(2);
    let values = rows
        .iter()
        .flat_map(|r| r.rmse_per_frame.iter().copied())
        .filter(|v| *v > 0.0);
    let (lo, hi) = values.fold((f64::INFINITY, 0.0f64), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    });
    let (lo, hi) = if lo.is_finite() {
        (lo * 0.8, hi * 1.25)
    } else {
        (1e-3, 1.0)
    };
    // The top third of the (log) range is left to the legend, so that it hides no curve.
    let top = hi * (hi / lo).powf(0.5);
    let name = match budget {
        Budget::EqualTime => "equal time",
        Budget::EqualRays => "equal shadow rays",
    };
    let mut chart = ChartBuilder::on(area)
        .caption(format!("RMSE per frame, {name}"), ("sans-serif", 24))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(0..frames - 1, (lo..top).log_scale())
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc(format!("frame — {title}"))
        .y_desc("RMSE (noise-corrected)")
        .y_label_formatter(&|v| tick_label(*v))
        .draw()
        .map_err(|e| e.to_string())?;
    for (k, r) in rows.iter().enumerate() {
        let colour = Palette99::pick(k).to_rgba();
        chart
            .draw_series(LineSeries::new(
                r.rmse_per_frame
                    .iter()
                    .enumerate()
                    .map(|(i, v)| (i, v.max(lo))),
                colour.stroke_width(2),
            ))
            .map_err(|e| e.to_string())?
            .label(format!("{} ({} spp)", r.method, r.spp))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(|e| e.to_string())?;
    Ok(())
}

/// A tick value with at most 4 significant digits and no trailing zeros: log-scale ticks carry
/// binary rounding (0.30000000000000004 reads 0.3).
fn tick_label(v: f64) -> String {
    if !(v.is_finite() && v > 0.0) {
        return format!("{v}");
    }
    let decimals = (3 - v.log10().floor() as i32).max(0) as usize;
    let s = format!("{v:.decimals$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_owned()
    } else {
        s
    }
}

#[cfg(test)]
mod tests {
    use super::tick_label;

    #[test]
    fn tick_labels_drop_binary_rounding() {
        assert_eq!(tick_label(0.30000000000000004), "0.3");
        assert_eq!(tick_label(0.2), "0.2");
        assert_eq!(tick_label(0.012345), "0.01235");
        assert_eq!(tick_label(2.0), "2");
        assert_eq!(tick_label(1500.0), "1500");
    }
}
