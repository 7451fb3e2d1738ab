//! The paper's figures, as PNG and SVG (plotters, with a bundled font).

use crate::table::Row;
use lab::ball_paddle::episodes::Episode;
use lab::ball_paddle::tasks::Task;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;
use suffice::plot::{Style, training_curve};
use suffice::solver::History;
use suffice::{Error, Result};

type Draw<'a> = dyn Fn(&DrawingArea<BitMapBackend, Shift>) -> std::result::Result<(), String> + 'a;
type DrawSvg<'a> = dyn Fn(&DrawingArea<SVGBackend, Shift>) -> std::result::Result<(), String> + 'a;

/// Draws a figure into `stem.png` and `stem.svg`.
fn both(stem: &Path, size: (u32, u32), png: &Draw, svg: &DrawSvg) -> Result<()> {
    suffice::plot::register_font();
    let err = |e: String| Error::invalid(format!("plot {}", stem.display()), e);
    let png_path = stem.with_extension("png");
    {
        let root = BitMapBackend::new(&png_path, size).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
        png(&root).map_err(err)?;
        root.present().map_err(|e| err(e.to_string()))?;
    }
    let svg_path = stem.with_extension("svg");
    let root = SVGBackend::new(&svg_path, size).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    svg(&root).map_err(err)?;
    root.present().map_err(|e| err(e.to_string()))?;
    Ok(())
}

macro_rules! figure {
    ($stem:expr, $size:expr, $body:expr) => {
        both($stem, $size, &|root| $body(root), &|root| $body(root))
    };
}

/// Fig. 2: objective, constraint slack and λ of the constrained full model, each scaled
/// to at most 1 in magnitude, raw and smoothed.
pub fn training_curves(stem: &Path, h: &History, epsilon: f64, caption: &str) -> Result<()> {
    let style = Style::Overlay {
        caption,
        epsilon,
        windows: 50,
    };
    training_curve(&stem.with_extension("png"), h, style)?;
    training_curve(&stem.with_extension("svg"), h, style)
}

/// Fig. 3: x, y and z of the ball over time for one task, two models.
pub fn trajectory(stem: &Path, runs: &[(&str, &Episode); 2], task: &Task) -> Result<()> {
    let t_max = runs
        .iter()
        .flat_map(|(_, e)| e.trajectory.last().map(|p| p.0))
        .fold(1.0, f64::max);
    figure!(
        stem,
        (900, 700),
        |root: &DrawingArea<_, Shift>| -> std::result::Result<(), String> {
            let parts = root.split_evenly((3, 1));
            let colors = [RGBColor(200, 60, 60), RGBColor(30, 90, 200)];
            for (k, (axis, area)) in ["x", "y", "z"].iter().zip(parts.iter()).enumerate() {
                let (lo, hi) = if k < 2 { (-1.6, 1.6) } else { (-0.1, 2.0) };
                let caption = if k == 0 {
                    "Fig. 3: ball trajectory, analytic vs constrained residual model"
                } else {
                    ""
                };
                let mut chart = ChartBuilder::on(area)
                    .caption(caption, ("sans-serif", 18))
                    .margin(6)
                    .x_label_area_size(25)
                    .y_label_area_size(45)
                    .build_cartesian_2d(-0.5..t_max, lo..hi)
                    .map_err(|e| e.to_string())?;
                chart
                    .configure_mesh()
                    .y_desc(*axis)
                    .draw()
                    .map_err(|e| e.to_string())?;
                if k < 2 {
                    let goal = if k == 0 { task.goal.x } else { task.goal.y };
                    chart
                        .draw_series(LineSeries::new(
                            [(-0.5, goal), (t_max, goal)],
                            BLACK.stroke_width(1),
                        ))
                        .map_err(|e| e.to_string())?
                        .label("goal")
                        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK));
                }
                for ((name, e), color) in runs.iter().zip(colors) {
                    let pts = e.trajectory.iter().map(|(t, p)| (*t, p[k]));
                    chart
                        .draw_series(LineSeries::new(pts, color.stroke_width(2)))
                        .map_err(|e| e.to_string())?
                        .label(*name)
                        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
                }
                if k == 0 {
                    chart
                        .configure_series_labels()
                        .background_style(WHITE.mix(0.8))
                        .draw()
                        .map_err(|e| e.to_string())?;
                }
            }
            Ok(())
        }
    )
}

/// Fig. 4: error against label magnitude on held-out data, unconstrained | constrained.
pub fn errors_vs_magnitude(
    stem: &Path,
    unconstrained: &[(f64, f64)],
    constrained: &[(f64, f64)],
) -> Result<()> {
    let x_max = unconstrained.iter().map(|p| p.0).fold(0.0, f64::max) * 1.05 + 1e-9;
    let y_max = unconstrained
        .iter()
        .chain(constrained)
        .map(|p| p.1)
        .fold(0.0, f64::max)
        * 1.05
        + 1e-9;
    figure!(
        stem,
        (1000, 450),
        |root: &DrawingArea<_, Shift>| -> std::result::Result<(), String> {
            let halves = root.split_evenly((1, 2));
            for (area, (name, pts)) in halves.iter().zip([
                ("Eq. 1, unconstrained", unconstrained),
                ("Eq. 5 per component, constrained", constrained),
            ]) {
                let mut chart = ChartBuilder::on(area)
                    .caption(format!("Fig. 4: {name}"), ("sans-serif", 18))
                    .margin(8)
                    .x_label_area_size(35)
                    .y_label_area_size(50)
                    .build_cartesian_2d(0.0..x_max, 0.0..y_max)
                    .map_err(|e| e.to_string())?;
                chart
                    .configure_mesh()
                    .x_desc("|f_j(s, a)|, m/s (x, y, z components)")
                    .y_desc("|φ_j − f_j|, m/s")
                    .draw()
                    .map_err(|e| e.to_string())?;
                chart
                    .draw_series(
                        pts.iter()
                            .map(|&(x, y)| Circle::new((x, y), 2, BLUE.mix(0.5).filled())),
                    )
                    .map_err(|e| e.to_string())?;
            }
            Ok(())
        }
    )
}

/// Fig. 5: mean error against the analytic model's roll error, ± half a standard deviation.
pub fn sweep(stem: &Path, points: &[(f64, Row, Row)]) -> Result<()> {
    let x_max = points.iter().map(|p| p.0).fold(0.0, f64::max).max(0.01);
    let y_max = points
        .iter()
        .flat_map(|(_, a, r)| {
            [
                a.mean_error + a.error_sd / 2.0,
                r.mean_error + r.error_sd / 2.0,
            ]
        })
        .fold(0.0, f64::max)
        * 1.1
        + 1e-9;
    figure!(
        stem,
        (800, 500),
        |root: &DrawingArea<_, Shift>| -> std::result::Result<(), String> {
            let mut chart = ChartBuilder::on(root)
                .caption(
                    "Fig. 5: analytic vs constrained residual models (Eq. 5 per component, all seeds)",
                    ("sans-serif", 20),
                )
                .margin(10)
                .x_label_area_size(35)
                .y_label_area_size(50)
                .build_cartesian_2d(0.0..x_max, 0.0..y_max)
                .map_err(|e| e.to_string())?;
            chart
                .configure_mesh()
                .x_desc("roll error of the analytic model, rad")
                .y_desc("mean error, m")
                .draw()
                .map_err(|e| e.to_string())?;
            for (k, (name, color)) in [
                ("analytic", RGBColor(200, 60, 60)),
                ("constrained residual", RGBColor(30, 90, 200)),
            ]
            .into_iter()
            .enumerate()
            {
                let row = |p: &(f64, Row, Row)| if k == 0 { p.1.clone() } else { p.2.clone() };
                let upper: Vec<(f64, f64)> = points
                    .iter()
                    .map(|p| (p.0, row(p).mean_error + row(p).error_sd / 2.0))
                    .collect();
                let lower: Vec<(f64, f64)> = points
                    .iter()
                    .rev()
                    .map(|p| (p.0, (row(p).mean_error - row(p).error_sd / 2.0).max(0.0)))
                    .collect();
                let band: Vec<(f64, f64)> = upper.into_iter().chain(lower).collect();
                chart
                    .draw_series(std::iter::once(Polygon::new(band, color.mix(0.2))))
                    .map_err(|e| e.to_string())?;
                chart
                    .draw_series(LineSeries::new(
                        points.iter().map(|p| (p.0, row(p).mean_error)),
                        color.stroke_width(2),
                    ))
                    .map_err(|e| e.to_string())?
                    .label(name)
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
            }
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(|e| e.to_string())
        }
    )
}

/// λ of each constrained model over its training steps, every seed (thin lines), with
/// the threshold a step must clear to count as one where the constraint acted; under it
/// the penalty's share of the gradient at every probe. Each panel's caption gives the
/// mean over seeds of the share of such steps and of the largest penalty share.
pub fn lambda_activity(
    stem: &Path,
    acting: &[crate::table1::Acting],
    threshold: f64,
) -> Result<()> {
    let cols = 2;
    let panels = acting.len().max(1);
    let grid = (panels.div_ceil(cols), cols);
    let mean = |v: &[f64]| lab::stats::mean(v).unwrap_or(f64::NAN);
    let blue = RGBColor(30, 90, 200);
    let red = RGBColor(200, 60, 60);
    figure!(
        stem,
        (1400, 420 * grid.0 as u32),
        |root: &DrawingArea<_, Shift>| -> std::result::Result<(), String> {
            for (a, area) in acting.iter().zip(root.split_evenly(grid).iter()) {
                let steps = a.lambdas.iter().map(Vec::len).max().unwrap_or(1).max(1) as f64;
                let top = a
                    .lambdas
                    .iter()
                    .flatten()
                    .copied()
                    .filter(|l| l.is_finite())
                    .fold(threshold * 2.0, f64::max)
                    * 1.05;
                let caption = format!(
                    "{}: λ > {threshold} in {:.0} % of steps; penalty up to {:.0} % of the gradient",
                    a.name,
                    100.0 * mean(&a.active_share),
                    100.0 * mean(&a.peak_share)
                );
                let (upper, lower) = area.split_vertically(area.dim_in_pixel().1 * 3 / 5);
                let mut chart = ChartBuilder::on(&upper)
                    .caption(caption, ("sans-serif", 14))
                    .margin(6)
                    .x_label_area_size(0)
                    .y_label_area_size(50)
                    .build_cartesian_2d(0.0..steps, 0.0..top)
                    .map_err(|e| e.to_string())?;
                chart
                    .configure_mesh()
                    .y_desc("λ")
                    .draw()
                    .map_err(|e| e.to_string())?;
                chart
                    .draw_series(LineSeries::new(
                        [(0.0, threshold), (steps, threshold)],
                        BLACK.stroke_width(1),
                    ))
                    .map_err(|e| e.to_string())?;
                for l in &a.lambdas {
                    // Every 10th step: the curves are smooth at that scale and the SVG small.
                    let pts = l
                        .iter()
                        .enumerate()
                        .step_by(10)
                        .map(|(k, v)| (k as f64, *v));
                    chart
                        .draw_series(LineSeries::new(pts, blue.mix(0.5)))
                        .map_err(|e| e.to_string())?;
                }
                let mut share = ChartBuilder::on(&lower)
                    .margin(6)
                    .x_label_area_size(25)
                    .y_label_area_size(50)
                    .build_cartesian_2d(0.0..steps, 0.0..1.0)
                    .map_err(|e| e.to_string())?;
                share
                    .configure_mesh()
                    .x_desc("training step")
                    .y_desc("penalty share")
                    .draw()
                    .map_err(|e| e.to_string())?;
                for seed in &a.shares {
                    let pts = seed.iter().map(|(k, v)| (*k as f64, *v));
                    share
                        .draw_series(LineSeries::new(pts, red.mix(0.6)))
                        .map_err(|e| e.to_string())?;
                }
            }
            Ok(())
        }
    )
}
