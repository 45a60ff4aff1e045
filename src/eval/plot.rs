//! SVG line charts: the Success and Precision curves of an evaluation (thresholds on x, fraction
//! of frames on y, AUC in the legend) and the experiment report's score-vs-candidates charts.

use std::path::Path;

pub use plotters::chart::SeriesLabelPosition;
use plotters::prelude::*;

use crate::error::{Error, Result};

/// One line of a curve plot.
pub struct Series<'a> {
    pub name: &'a str,
    pub values: &'a [f64],
    pub auc: f64,
}

/// One line of a chart: `(x, y)` points in order; dashed lines pair with the solid line of the
/// same colour index (e.g. an upper bound drawn under its method).
pub struct Line {
    pub name: String,
    pub points: Vec<(f64, f64)>,
    pub dashed: bool,
    /// Index into the palette, so related lines share a colour.
    pub colour: usize,
}

/// Axes of a chart.
pub struct Axes<'a> {
    pub title: &'a str,
    pub x_label: &'a str,
    pub y_label: &'a str,
    pub x_range: (f64, f64),
    pub y_range: (f64, f64),
    /// Where the legend goes: the corner the lines leave free.
    pub legend: SeriesLabelPosition,
}

const COLOURS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(40, 40, 40),
];

/// Draws the Success or Precision curves (one line per class) and writes them to `path`.
pub fn write_curves(
    path: &Path,
    title: &str,
    x_label: &str,
    thresholds: &[f64],
    series: &[Series<'_>],
) -> Result<()> {
    let lines: Vec<Line> = series
        .iter()
        .enumerate()
        .map(|(i, s)| Line {
            name: format!("{} (AUC {:.2})", s.name, s.auc),
            points: thresholds
                .iter()
                .copied()
                .zip(s.values.iter().copied())
                .collect(),
            dashed: false,
            colour: i,
        })
        .collect();
    let axes = Axes {
        title,
        x_label,
        y_label: "fraction of frames",
        x_range: (0.0, thresholds.last().copied().unwrap_or(1.0)),
        y_range: (0.0, 1.0),
        // Both curves fall from the top left, leaving the upper right free.
        legend: SeriesLabelPosition::UpperRight,
    };
    write_lines(path, &axes, &lines)
}

/// Draws `lines` on `axes` and writes the SVG to `path`.
pub fn write_lines(path: &Path, axes: &Axes<'_>, lines: &[Line]) -> Result<()> {
    let mut svg = String::new();
    draw(&mut svg, axes, lines)
        .map_err(|e| Error::invalid_file(path, format!("cannot draw the plot: {e}")))?;
    std::fs::write(path, svg).map_err(|e| Error::io(path, e))
}

fn draw(
    svg: &mut String,
    axes: &Axes<'_>,
    lines: &[Line],
) -> std::result::Result<(), Box<dyn std::error::Error>> {
    let root = SVGBackend::with_string(svg, (640, 480)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(axes.title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(
            axes.x_range.0..axes.x_range.1,
            axes.y_range.0..axes.y_range.1,
        )?;
    chart
        .configure_mesh()
        .x_desc(axes.x_label)
        .y_desc(axes.y_label)
        .draw()?;
    for line in lines {
        let colour = COLOURS[line.colour % COLOURS.len()];
        let style = colour.stroke_width(2);
        let points = line.points.iter().copied();
        let drawn = if line.dashed {
            chart.draw_series(DashedLineSeries::new(points, 6, 4, style))?
        } else {
            chart.draw_series(LineSeries::new(points, style))?
        };
        let dashed = line.dashed;
        drawn.label(line.name.clone()).legend(move |(x, y)| {
            let end = if dashed { x + 10 } else { x + 20 };
            PathElement::new(vec![(x, y), (end, y)], style)
        });
    }
    chart
        .configure_series_labels()
        .position(axes.legend.clone())
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}
