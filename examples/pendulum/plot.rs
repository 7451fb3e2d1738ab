//! One trajectory per kind of model: `θ(t)` on the first task, first seed.

use crate::experiment::{Kind, Outcome, Settings};
use lab::pendulum::system::DT;
use plotters::prelude::*;
use std::path::Path;
use suffice::{Error, Result};

/// Draws `stem.png` and `stem.svg`.
pub fn trajectories(stem: &Path, outcomes: &[Outcome], s: &Settings) -> Result<()> {
    suffice::plot::register_font();
    let lines: Vec<(Kind, &[f64])> = Kind::ALL
        .into_iter()
        .filter_map(|k| {
            let o = outcomes.iter().find(|o| o.kind == k)?;
            Some((k, o.episodes.first()?.angles.as_slice()))
        })
        .collect();
    let err = |e: String| Error::invalid(format!("plot {}", stem.display()), e);
    let png = stem.with_extension("png");
    draw(
        &BitMapBackend::new(&png, (800, 420)).into_drawing_area(),
        &lines,
        s,
    )
    .map_err(err)?;
    let svg = stem.with_extension("svg");
    draw(
        &SVGBackend::new(&svg, (800, 420)).into_drawing_area(),
        &lines,
        s,
    )
    .map_err(err)
}

fn draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, plotters::coord::Shift>,
    lines: &[(Kind, &[f64])],
    s: &Settings,
) -> std::result::Result<(), String> {
    let e = |x: &dyn std::fmt::Display| x.to_string();
    root.fill(&WHITE).map_err(|x| e(&x))?;
    let t_end = s.task_steps as f64 * DT;
    let top = lines
        .iter()
        .flat_map(|(_, a)| a.iter())
        .fold(0.1f64, |m, a| m.max(a.abs()))
        * 1.1;
    let mut chart = ChartBuilder::on(root)
        .caption(
            "Pendulum, first task: angle from upright",
            ("sans-serif", 20),
        )
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..t_end, -top..top)
        .map_err(|x| e(&x))?;
    chart
        .configure_mesh()
        .x_desc("t (s)")
        .y_desc("θ (rad)")
        .draw()
        .map_err(|x| e(&x))?;
    for band in [s.hold_angle, -s.hold_angle] {
        chart
            .draw_series(LineSeries::new(
                [(0.0, band), (t_end, band)],
                BLACK.mix(0.3),
            ))
            .map_err(|x| e(&x))?;
    }
    for ((kind, angles), colour) in lines.iter().zip([RED, BLUE, GREEN]) {
        chart
            .draw_series(LineSeries::new(
                angles.iter().enumerate().map(|(i, a)| (i as f64 * DT, *a)),
                colour.stroke_width(2),
            ))
            .map_err(|x| e(&x))?
            .label(kind.name())
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], colour));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|x| e(&x))?;
    root.present().map_err(|x| e(&x))
}
