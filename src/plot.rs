//! Training curves as images (feature `plot`): the objective, constraints and multipliers
//! of a [`History`], as PNG or SVG, with a bundled font (no system libraries).

use crate::solver::History;
use crate::{Error, Result};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;
use std::sync::Once;

static FONT: Once = Once::new();

/// Registers the bundled DejaVu Sans as plotters' `sans-serif`, once per process.
pub fn register_font() {
    FONT.call_once(|| {
        // A failure here only loses the text of the plots; the figures still draw.
        let _ = plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            include_bytes!("assets/DejaVuSans.ttf"),
        );
    });
}

/// How [`training_curve`] lays the curves out.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Style<'a> {
    /// One panel per series: the objective, then each constraint's value and its λ, raw
    /// (`suffice train`'s plot).
    Panels,
    /// One panel: the objective, the first constraint's slack `g − epsilon` and its λ,
    /// each scaled to at most 1 in magnitude, raw (light) and as a moving average over
    /// `1/windows` of the steps, under `caption` (the paper's Fig. 2).
    Overlay {
        /// The title.
        caption: &'a str,
        /// Subtracted from the constraint's value.
        epsilon: f64,
        /// The smoothing window is the number of steps over this, at least 1.
        windows: usize,
    },
}

/// Draws `h` into `path`: SVG when it ends in `.svg`, PNG otherwise.
pub fn training_curve(path: &Path, h: &History, style: Style) -> Result<()> {
    register_font();
    let err = |e: String| Error::invalid(format!("plot {}", path.display()), e);
    let size = match style {
        Style::Panels => (900, 260 * (1 + 2 * h.constraints.len()) as u32),
        Style::Overlay { .. } => (900, 500),
    };
    if path.extension().is_some_and(|e| e == "svg") {
        let root = SVGBackend::new(path, size).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
        draw_on(&root, h, style).map_err(err)?;
        root.present().map_err(|e| err(e.to_string()))
    } else {
        let root = BitMapBackend::new(path, size).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
        draw_on(&root, h, style).map_err(err)?;
        root.present().map_err(|e| err(e.to_string()))
    }
}

fn draw_on<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    h: &History,
    style: Style,
) -> std::result::Result<(), String> {
    match style {
        Style::Panels => panels(root, h),
        Style::Overlay {
            caption,
            epsilon,
            windows,
        } => overlay(root, h, caption, epsilon, windows),
    }
}

fn panels<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    h: &History,
) -> std::result::Result<(), String> {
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
            .map_err(|e| e.to_string())?;
        chart.configure_mesh().draw().map_err(|e| e.to_string())?;
        chart
            .draw_series(LineSeries::new(
                steps.iter().copied().zip(v.iter().copied()),
                BLUE,
            ))
            .map_err(|e| e.to_string())?;
    }
    Ok(())
}

fn smooth(v: &[f64], window: usize) -> Vec<f64> {
    let mut out = Vec::with_capacity(v.len());
    let mut acc = 0.0;
    for i in 0..v.len() {
        acc += v[i];
        if i >= window {
            acc -= v[i - window];
        }
        out.push(acc / (i + 1).min(window) as f64);
    }
    out
}

fn scaled(v: &[f64]) -> Vec<f64> {
    let m = v.iter().fold(0.0f64, |m, x| m.max(x.abs())).max(1e-12);
    v.iter().map(|x| x / m).collect()
}

/// The three scaled series of [`Style::Overlay`], with their names and colours.
fn overlay_series(h: &History, epsilon: f64) -> [(&'static str, Vec<f64>, RGBColor); 3] {
    let obj: Vec<f64> = h.records.iter().map(|r| r.objective).collect();
    let slack: Vec<f64> = h
        .records
        .iter()
        .map(|r| r.constraints.first().map_or(0.0, |c| c - epsilon))
        .collect();
    let lambda: Vec<f64> = h
        .records
        .iter()
        .map(|r| r.lambda.first().copied().unwrap_or(0.0))
        .collect();
    [
        ("objective l", scaled(&obj), RGBColor(255, 140, 0)),
        (
            "constraint g = E[h·I] − ε",
            scaled(&slack),
            RGBColor(0, 150, 150),
        ),
        ("dual variable λ", scaled(&lambda), RGBColor(20, 40, 140)),
    ]
}

fn overlay<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    h: &History,
    caption: &str,
    epsilon: f64,
    windows: usize,
) -> std::result::Result<(), String> {
    let steps: Vec<f64> = h.records.iter().map(|r| r.step as f64).collect();
    let w = (steps.len() / windows.max(1)).max(1);
    let series = overlay_series(h, epsilon);
    let x_max = steps.last().copied().unwrap_or(1.0);
    let mut chart = ChartBuilder::on(root)
        .caption(caption, ("sans-serif", 20))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(45)
        .build_cartesian_2d(0.0..x_max, -1.05..1.05)
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc("step")
        .draw()
        .map_err(|e| e.to_string())?;
    for (name, v, color) in &series {
        let light = color.mix(0.25);
        chart
            .draw_series(LineSeries::new(
                steps.iter().copied().zip(v.iter().copied()),
                light,
            ))
            .map_err(|e| e.to_string())?;
        let c = *color;
        chart
            .draw_series(LineSeries::new(
                steps.iter().copied().zip(smooth(v, w)),
                c.stroke_width(2),
            ))
            .map_err(|e| e.to_string())?
            .label(*name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c));
    }
    chart
        .draw_series(LineSeries::new(
            [(0.0, 0.0), (x_max, 0.0)],
            RED.stroke_width(1),
        ))
        .map_err(|e| e.to_string())?;
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::smooth;

    #[test]
    fn moving_average_over_the_window() {
        assert_eq!(smooth(&[2.0, 4.0, 6.0, 8.0], 2), vec![2.0, 3.0, 5.0, 7.0]);
    }
}
