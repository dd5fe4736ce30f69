//! The training curves: a training log's return and success rate against steps, as SVG.

use pachs::train::LogRow;
use plotters::prelude::*;
use std::path::Path;

/// Two panels: the mean return of the last 100 episodes, and their success rate, against steps.
pub fn plot(path: &Path, rows: &[LogRow], title: &str) -> std::io::Result<()> {
    let err = |e: String| std::io::Error::other(e);
    let root = SVGBackend::new(path, (900, 420)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    let (left, right) = root.split_horizontally(450);
    let max_step = rows.iter().map(|r| r.step).max().unwrap_or(1).max(1) as f64;
    let returns: Vec<(f64, f64)> = rows
        .iter()
        .filter(|r| r.episodes > 0)
        .map(|r| (r.step as f64, r.recent_return))
        .collect();
    let (lo, hi) = returns.iter().fold((f64::MAX, f64::MIN), |(lo, hi), p| {
        (lo.min(p.1), hi.max(p.1))
    });
    let (lo, hi) = if lo <= hi {
        (lo, hi + 1e-6)
    } else {
        (-1.0, 0.0)
    };
    let pad = 0.05 * (hi - lo);
    let mut c = ChartBuilder::on(&left)
        .caption(
            format!("{title}: return (last 100 episodes)"),
            ("sans-serif", 16),
        )
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..max_step, (lo - pad)..(hi + pad))
        .map_err(|e| err(e.to_string()))?;
    c.configure_mesh()
        .x_labels(6)
        .x_label_formatter(&|x| format!("{:.0}k", x / 1000.0))
        .x_desc("environment steps")
        .y_desc("return (-cost)")
        .draw()
        .map_err(|e| err(e.to_string()))?;
    c.draw_series(LineSeries::new(returns, &BLUE))
        .map_err(|e| err(e.to_string()))?;
    let mut c = ChartBuilder::on(&right)
        .caption(
            format!("{title}: success rate (last 100 episodes)"),
            ("sans-serif", 16),
        )
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..max_step, 0.0..1.0)
        .map_err(|e| err(e.to_string()))?;
    c.configure_mesh()
        .x_labels(6)
        .x_label_formatter(&|x| format!("{:.0}k", x / 1000.0))
        .x_desc("environment steps")
        .y_desc("success")
        .draw()
        .map_err(|e| err(e.to_string()))?;
    c.draw_series(LineSeries::new(
        rows.iter()
            .filter(|r| r.episodes > 0)
            .map(|r| (r.step as f64, r.recent_success)),
        &RED,
    ))
    .map_err(|e| err(e.to_string()))?;
    root.present().map_err(|e| err(e.to_string()))?;
    Ok(())
}
