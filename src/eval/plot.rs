//! Success and Precision curves as SVG: one line per class, thresholds on x, fraction of frames
//! on y, the AUC in the legend.

use std::path::Path;

use plotters::prelude::*;

use crate::error::{Error, Result};

/// One line of a curve plot.
pub struct Series<'a> {
    pub name: &'a str,
    pub values: &'a [f64],
    pub auc: f64,
}

const COLOURS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(40, 40, 40),
];

/// Draws the curves and writes them to `path`.
pub fn write_curves(
    path: &Path,
    title: &str,
    x_label: &str,
    thresholds: &[f64],
    series: &[Series<'_>],
) -> Result<()> {
    let mut svg = String::new();
    draw(&mut svg, title, x_label, thresholds, series)
        .map_err(|e| Error::invalid_file(path, format!("cannot draw the plot: {e}")))?;
    std::fs::write(path, svg).map_err(|e| Error::io(path, e))
}

fn draw(
    svg: &mut String,
    title: &str,
    x_label: &str,
    thresholds: &[f64],
    series: &[Series<'_>],
) -> std::result::Result<(), Box<dyn std::error::Error>> {
    let x_max = thresholds.last().copied().unwrap_or(1.0);
    let root = SVGBackend::with_string(svg, (640, 480)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..x_max, 0.0..1.0)?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc("fraction of frames")
        .draw()?;
    for (i, s) in series.iter().enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        let points = thresholds.iter().copied().zip(s.values.iter().copied());
        chart
            .draw_series(LineSeries::new(points, colour.stroke_width(2)))?
            .label(format!("{} (AUC {:.2})", s.name, s.auc))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}
