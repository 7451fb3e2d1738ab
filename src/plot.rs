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
    /// One panel per series: the objective, then each constraint's value (with its ε
    /// dashed across) and its λ, raw, each on a log axis where its positive values span
    /// more than two decades (`suffice train`'s plot).
    Panels {
        /// Each constraint's ε, in the order of the history's constraints.
        epsilons: &'a [f64],
    },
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
        Style::Panels { .. } => (900, 260 * (1 + 2 * h.constraints.len()) as u32),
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
        Style::Panels { epsilons } => panels(root, h, epsilons),
        Style::Overlay {
            caption,
            epsilon,
            windows,
        } => overlay(root, h, caption, epsilon, windows),
    }
}

/// Positive values whose largest is more than this many times their smallest (one and a
/// half decades) are drawn on a log axis.
const DECADES_FOR_LOG: f64 = 30.0;

/// One panel's series, the level drawn across it (a constraint's ε), and whether it may
/// take a log axis (not λ's, which grows from 0 and is read on a linear one).
struct Panel {
    name: String,
    values: Vec<f64>,
    level: Option<f64>,
    log: bool,
}

fn panels<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    h: &History,
    epsilons: &[f64],
) -> std::result::Result<(), String> {
    let steps: Vec<f64> = h.records.iter().map(|r| r.step as f64).collect();
    let mut panels = vec![Panel {
        name: "objective".into(),
        values: h.records.iter().map(|r| r.objective).collect(),
        level: None,
        log: true,
    }];
    for (i, name) in h.constraints.iter().enumerate() {
        panels.push(Panel {
            name: format!("constraint {name}"),
            values: h.records.iter().map(|r| r.constraints[i]).collect(),
            level: epsilons.get(i).copied().filter(|e| e.is_finite()),
            log: true,
        });
        panels.push(Panel {
            name: format!("λ {name}"),
            values: h.records.iter().map(|r| r.lambda[i]).collect(),
            level: None,
            log: false,
        });
    }
    let x_max = steps.last().copied().unwrap_or(1.0).max(1.0);
    for (p, area) in panels
        .iter()
        .zip(root.split_evenly((panels.len(), 1)).iter())
    {
        let caption = match p.level {
            Some(e) => format!("{} (dashed: ε = {})", p.name, crate::problem::sig(e)),
            None => p.name.clone(),
        };
        match y_axis(&p.values, p.level, p.log) {
            Axis::Log(lo, hi) => {
                panel(area, &caption, x_max, (lo..hi).log_scale(), &steps, p, true)?
            }
            Axis::Linear(lo, hi) => panel(area, &caption, x_max, lo..hi, &steps, p, false)?,
        }
    }
    Ok(())
}

/// A panel's `y` axis: its range covers the finite values and the level.
#[derive(Debug, PartialEq)]
enum Axis {
    Linear(f64, f64),
    Log(f64, f64),
}

fn y_axis(values: &[f64], level: Option<f64>, log: bool) -> Axis {
    let finite = || {
        values
            .iter()
            .copied()
            .chain(level)
            .filter(|v| v.is_finite())
    };
    let lo = finite().fold(f64::INFINITY, f64::min);
    let hi = finite().fold(f64::NEG_INFINITY, f64::max);
    if log && lo > 0.0 && hi / lo > DECADES_FOR_LOG {
        Axis::Log(lo / 1.2, hi * 1.2)
    } else if lo.is_finite() && hi > lo {
        Axis::Linear(lo, hi)
    } else {
        Axis::Linear(lo.min(0.0) - 1.0, hi.max(0.0) + 1.0)
    }
}

/// One panel on a linear or a log `y` axis; non-finite values are left out of the line.
fn panel<DB: DrawingBackend, Y>(
    area: &DrawingArea<DB, Shift>,
    caption: &str,
    x_max: f64,
    y: Y,
    steps: &[f64],
    p: &Panel,
    log: bool,
) -> std::result::Result<(), String>
where
    Y: plotters::coord::ranged1d::AsRangedCoord<Value = f64>,
    Y::CoordDescType: plotters::coord::ranged1d::ValueFormatter<f64>,
{
    let mut chart = ChartBuilder::on(area)
        .caption(caption, ("sans-serif", 16))
        .margin(8)
        .x_label_area_size(25)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..x_max, y)
        .map_err(|e| e.to_string())?;
    let mut mesh = chart.configure_mesh();
    if log {
        // plotters' own log labels print float noise (`9.999999e-5`) and crowd a decade.
        mesh.y_labels(8)
            .y_label_formatter(&|v| format!("{v:.0e}"))
            .light_line_style(TRANSPARENT);
    }
    mesh.draw().map_err(|e| e.to_string())?;
    chart
        .draw_series(LineSeries::new(
            steps
                .iter()
                .copied()
                .zip(p.values.iter().copied())
                .filter(|(_, v)| v.is_finite()),
            BLUE,
        ))
        .map_err(|e| e.to_string())?;
    if let Some(e) = p.level {
        chart
            .draw_series(DashedLineSeries::new(
                [(0.0, e), (x_max, e)],
                8,
                6,
                RED.stroke_width(2),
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
    use super::{Axis, smooth, y_axis};

    #[test]
    fn the_axis_is_logarithmic_where_positive_values_span_decades_and_covers_the_level() {
        assert_eq!(y_axis(&[1.0, 2.0], None, true), Axis::Linear(1.0, 2.0));
        assert_eq!(y_axis(&[0.01, 2.0], None, false), Axis::Linear(0.01, 2.0));
        // ε below every value still shows, and takes the span past 30×.
        assert_eq!(
            y_axis(&[0.1, 0.2], Some(0.002), true),
            Axis::Log(0.002 / 1.2, 0.2 * 1.2)
        );
        // A zero (λ at its start) or a negative value keeps the axis linear.
        assert_eq!(y_axis(&[0.0, 100.0], None, true), Axis::Linear(0.0, 100.0));
        assert_eq!(
            y_axis(&[-1.0, 100.0], None, true),
            Axis::Linear(-1.0, 100.0)
        );
        // NaN and infinities are left out; nothing finite gives a unit range round zero.
        assert_eq!(
            y_axis(&[f64::NAN, 1.0, f64::INFINITY, 3.0], None, true),
            Axis::Linear(1.0, 3.0)
        );
        assert_eq!(y_axis(&[f64::NAN], None, true), Axis::Linear(-1.0, 1.0));
    }

    #[test]
    fn moving_average_over_the_window() {
        assert_eq!(smooth(&[2.0, 4.0, 6.0, 8.0], 2), vec![2.0, 3.0, 5.0, 7.0]);
    }
}
