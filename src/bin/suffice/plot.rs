//! The training-curve plot of `suffice train`.

use plotters::prelude::*;
use std::path::Path;
use suffice::solver::History;
use suffice::{Error, Result};

/// Objective, each constraint value and each λ over the steps, one panel each.
pub fn training_curve(path: &Path, h: &History) -> Result<()> {
    let _ = plotters::style::register_font(
        "sans-serif",
        FontStyle::Normal,
        include_bytes!("../../assets/DejaVuSans.ttf"),
    );
    let err = |e: String| Error::invalid(format!("plot {}", path.display()), e);
    let steps: Vec<f64> = h.records.iter().map(|r| r.step as f64).collect();
    let mut panels: Vec<(String, Vec<f64>)> = vec![(
        "objective".into(),
        h.records.iter().map(|r| r.objective).collect(),
    )];
    for (i, name) in h.constraints.iter().enumerate() {
        panels.push((
            format!("constraint {name}"),
            h.records.iter().map(|r| r.constraints[i]).collect(),
        ));
        panels.push((
            format!("λ {name}"),
            h.records.iter().map(|r| r.lambda[i]).collect(),
        ));
    }
    let root = BitMapBackend::new(path, (900, 260 * panels.len() as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    let x_max = steps.last().copied().unwrap_or(1.0).max(1.0);
    for ((name, v), area) in panels
        .iter()
        .zip(root.split_evenly((panels.len(), 1)).iter())
    {
        let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let (lo, hi) = if lo.is_finite() && hi > lo {
            (lo, hi)
        } else {
            (lo.min(0.0) - 1.0, hi.max(0.0) + 1.0)
        };
        let mut chart = ChartBuilder::on(area)
            .caption(name, ("sans-serif", 16))
            .margin(8)
            .x_label_area_size(25)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..x_max, lo..hi)
            .map_err(|e| err(e.to_string()))?;
        chart
            .configure_mesh()
            .draw()
            .map_err(|e| err(e.to_string()))?;
        chart
            .draw_series(LineSeries::new(
                steps.iter().copied().zip(v.iter().copied()),
                BLUE,
            ))
            .map_err(|e| err(e.to_string()))?;
    }
    root.present().map_err(|e| err(e.to_string()))
}
