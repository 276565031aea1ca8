//! `label_efficiency.png`: success against labels, one line per algorithm,
//! with its 95 % interval as a band; town1 and town2 side by side.

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;

use super::summary::CurveSummary;
use crate::drive::render::{ensure_font, FONT_FAMILY};
use crate::report::Interval;
use crate::{Error, Result};

/// Twelve distinguishable colours (Tableau 10 plus two).
const PALETTE: [RGBColor; 12] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
    RGBColor(0, 0, 0),
    RGBColor(255, 215, 0),
];

fn panel(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    title: &str,
    curves: &[CurveSummary],
    budgets: &[usize],
    pick: fn(&super::PointSummary) -> &Interval,
) -> std::result::Result<(), String> {
    let lo = budgets.first().copied().unwrap_or(1).max(1) as f64;
    let hi = budgets.last().copied().unwrap_or(2).max(2) as f64;
    let (lo, hi) = if hi > lo {
        (lo / 1.15, hi * 1.15)
    } else {
        (lo / 2.0, lo * 2.0)
    };
    let mut chart = ChartBuilder::on(area)
        .caption(title, (FONT_FAMILY, 22))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(55)
        .build_cartesian_2d((lo..hi).log_scale(), 0.0..1.0)
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_label_formatter(&|x| format!("{x:.0}"))
        .x_desc("Expert labels beyond the starter set (log scale)")
        .y_desc("Success rate (95 % interval band)")
        .label_style((FONT_FAMILY, 14))
        .axis_desc_style((FONT_FAMILY, 16))
        .draw()
        .map_err(|e| e.to_string())?;
    for (i, curve) in curves.iter().enumerate() {
        let color = PALETTE[i % PALETTE.len()];
        let xs: Vec<f64> = curve.points.iter().map(|p| p.budget as f64).collect();
        let iv: Vec<&Interval> = curve.points.iter().map(pick).collect();
        let mut band: Vec<(f64, f64)> = xs.iter().zip(&iv).map(|(&x, i)| (x, i.hi)).collect();
        band.extend(xs.iter().zip(&iv).rev().map(|(&x, i)| (x, i.lo)));
        chart
            .draw_series(std::iter::once(Polygon::new(
                band,
                color.mix(0.12).filled(),
            )))
            .map_err(|e| e.to_string())?;
        let line: Vec<(f64, f64)> = xs.iter().zip(&iv).map(|(&x, i)| (x, i.estimate)).collect();
        chart
            .draw_series(LineSeries::new(line.clone(), color.stroke_width(2)))
            .map_err(|e| e.to_string())?
            .label(format!(
                "{} (AUC {:.2})",
                curve.algorithm,
                if title.contains("town1") {
                    curve.auc_town1.estimate
                } else {
                    curve.auc_town2.estimate
                }
            ))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], color.stroke_width(2)));
        chart
            .draw_series(line.into_iter().map(|p| Circle::new(p, 3, color.filled())))
            .map_err(|e| e.to_string())?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .label_font((FONT_FAMILY, 13))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(|e| e.to_string())
}

/// Draws the two panels into `path`.
pub(crate) fn efficiency_figure(
    path: &Path,
    curves: &[CurveSummary],
    budgets: &[usize],
) -> Result<()> {
    let fail = |e: String| Error::Figure {
        what: path.display().to_string(),
        source: e.into(),
    };
    ensure_font()?;
    let root = BitMapBackend::new(path, (1800, 800)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| fail(e.to_string()))?;
    let panels = root.split_evenly((1, 2));
    panel(
        &panels[0],
        "Success in town1 vs labels",
        curves,
        budgets,
        |p| &p.success_town1,
    )
    .map_err(fail)?;
    panel(
        &panels[1],
        "Success in held-out town2 vs labels",
        curves,
        budgets,
        |p| &p.success_town2,
    )
    .map_err(fail)?;
    root.present().map_err(|e| fail(e.to_string()))
}
