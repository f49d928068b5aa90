//! SVG plots of a run, like the paper's Figs. 3–6: each figure a column of panels sharing the
//! time axis, each panel some series plus dashed horizontal bounds.

use anyhow::{anyhow, Result};
use plotters::prelude::*;
use std::path::Path;

/// One curve of a panel.
pub struct Series<'a> {
    /// Legend label.
    pub label: String,
    /// Values, one per time sample.
    pub values: &'a [f64],
}

/// One panel: a title, curves and bounds (drawn as dashed black lines).
pub struct Panel<'a> {
    /// Title (what and unit).
    pub title: String,
    /// The curves.
    pub series: Vec<Series<'a>>,
    /// Horizontal bound lines.
    pub bounds: Vec<f64>,
}

const COLORS: [RGBColor; 7] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
];

/// Writes a figure of `panels` stacked vertically over the time axis `t` (s) to `path`.
pub fn figure(path: &Path, t: &[f64], panels: &[Panel]) -> Result<()> {
    let height = 260 * panels.len() as u32;
    let root = SVGBackend::new(path, (1000, height)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let areas = root.split_evenly((panels.len(), 1));
    let (t0, t1) = (
        t.first().copied().unwrap_or(0.0),
        t.last().copied().unwrap_or(1.0).max(1e-9),
    );
    for (area, panel) in areas.iter().zip(panels) {
        let finite = panel
            .series
            .iter()
            .flat_map(|s| s.values.iter().copied())
            .chain(panel.bounds.iter().copied())
            .filter(|v| v.is_finite());
        let (mut lo, mut hi) = finite.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
        let mut pad = ((hi - lo) * 0.05).max(1e-9);
        // No finite value, or a range too wide for f64 (the axis' key points never end).
        if !(lo.is_finite() && (hi - lo + 2.0 * pad).is_finite()) {
            (lo, hi, pad) = (0.0, 1.0, 0.05);
        }
        let mut chart = ChartBuilder::on(area)
            .caption(&panel.title, ("sans-serif", 16))
            .margin(8)
            .x_label_area_size(28)
            .y_label_area_size(60)
            .build_cartesian_2d(t0..t1, (lo - pad)..(hi + pad))
            .map_err(|e| anyhow!("{e}"))?;
        chart
            .configure_mesh()
            .x_desc("t (s)")
            .light_line_style(WHITE)
            .draw()
            .map_err(|e| anyhow!("{e}"))?;
        for (k, s) in panel.series.iter().enumerate() {
            let color = COLORS[k % COLORS.len()];
            chart
                .draw_series(LineSeries::new(
                    t.iter()
                        .zip(s.values)
                        .filter(|(_, v)| v.is_finite())
                        .map(|(a, b)| (*a, *b)),
                    color.stroke_width(1),
                ))
                .map_err(|e| anyhow!("{e}"))?
                .label(s.label.clone())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], color));
        }
        for b in &panel.bounds {
            chart
                .draw_series(DashedLineSeries::new(
                    [(t0, *b), (t1, *b)],
                    6,
                    4,
                    BLACK.stroke_width(1),
                ))
                .map_err(|e| anyhow!("{e}"))?;
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(|e| anyhow!("{e}"))?;
    }
    root.present().map_err(|e| anyhow!("{e}"))?;
    Ok(())
}
