//! The figures: Fig. 3's ROC curves, the learning curves, Fig. 4-style map views.

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;

use super::map_trace::MapTrace;
use super::study::COMMANDS;
use super::{Curve, RocResult};
use crate::drive::geometry::Vec2;
use crate::drive::render::{ensure_font, MapView, MarkerKind, FONT_FAMILY};
use crate::drive::Town;
use crate::{Error, Result};

const PALETTE: [RGBColor; 5] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
];

fn plot_error(path: &Path, e: impl Into<crate::error::BoxError>) -> Error {
    Error::Figure {
        what: path.display().to_string(),
        source: e.into(),
    }
}

/// One ROC panel: the curves of `rocs` with their AUC in the legend.
fn roc_panel(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    title: &str,
    rocs: &[(String, &RocResult)],
) -> std::result::Result<(), String> {
    let mut chart = ChartBuilder::on(area)
        .caption(title, (FONT_FAMILY, 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..1.0, 0.0..1.0)
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc("False positive rate")
        .y_desc("True positive rate")
        .label_style((FONT_FAMILY, 14))
        .axis_desc_style((FONT_FAMILY, 16))
        .draw()
        .map_err(|e| e.to_string())?;
    chart
        .draw_series(LineSeries::new([(0.0, 0.0), (1.0, 1.0)], BLACK.mix(0.3)))
        .map_err(|e| e.to_string())?;
    for (i, (name, result)) in rocs.iter().enumerate() {
        let color = PALETTE[i % PALETTE.len()];
        let points: Vec<(f64, f64)> = result
            .roc
            .fpr
            .iter()
            .copied()
            .zip(result.roc.tpr.iter().copied())
            .collect();
        chart
            .draw_series(LineSeries::new(points, color.stroke_width(2)))
            .map_err(|e| e.to_string())?
            .label(format!("{name} (AUC {:.3})", result.roc.auc))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], color.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .label_font((FONT_FAMILY, 14))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(|e| e.to_string())
}

/// Fig. 3: (a)–(c) the three signals with 3-, 5- and 10-step buffers, (d)
/// total U by command with the 5-step buffer.
pub(crate) fn roc_figure(path: &Path, rocs: &[RocResult]) -> Result<()> {
    ensure_font()?;
    let root = BitMapBackend::new(path, (1400, 1200)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_error(path, e))?;
    let panels = root.split_evenly((2, 2));
    let signal_name = |s: &str| match s {
        "sd_steer" => "Steer error SD_steer",
        "sd_throttle" => "Throttle error SD_throttle",
        _ => "Total uncertainty U",
    };
    for (panel, buffer) in panels.iter().zip([3usize, 5, 10]) {
        let curves: Vec<(String, &RocResult)> = rocs
            .iter()
            .filter(|r| r.buffer == buffer && r.command.is_none())
            .map(|r| (signal_name(&r.signal).to_string(), r))
            .collect();
        roc_panel(panel, &format!("{buffer}-step buffer"), &curves)
            .map_err(|e| plot_error(path, e))?;
    }
    let by_command: Vec<(String, &RocResult)> = COMMANDS
        .iter()
        .filter_map(|c| {
            rocs.iter()
                .find(|r| r.command.as_deref() == Some(c))
                .map(|r| (format!("U, {c}"), r))
        })
        .collect();
    roc_panel(&panels[3], "Total U by command, 5-step buffer", &by_command)
        .map_err(|e| plot_error(path, e))?;
    root.present().map_err(|e| plot_error(path, e))
}

/// Success rate against expert labels, one line per algorithm.
pub(crate) fn curve_figure(path: &Path, curves: &[Curve]) -> Result<()> {
    ensure_font()?;
    let root = BitMapBackend::new(path, (1000, 700)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_error(path, e))?;
    let max_labels = curves
        .iter()
        .flat_map(|c| c.points.iter().map(|p| p.expert_labels))
        .max()
        .unwrap_or(1)
        .max(1) as f64;
    let draw = || -> std::result::Result<(), String> {
        let mut chart = ChartBuilder::on(&root)
            .caption(
                "Success on town1 intersections vs expert labels",
                (FONT_FAMILY, 24),
            )
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(55)
            .build_cartesian_2d(0.0..max_labels * 1.05, 0.0..1.0)
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_label_formatter(&|x| format!("{x:.0}"))
            .x_desc("Expert labels collected (beyond the starter set)")
            .y_desc("Success rate")
            .label_style((FONT_FAMILY, 14))
            .axis_desc_style((FONT_FAMILY, 16))
            .draw()
            .map_err(|e| e.to_string())?;
        for (i, curve) in curves.iter().enumerate() {
            let color = PALETTE[i % PALETTE.len()];
            let points: Vec<(f64, f64)> = curve
                .points
                .iter()
                .map(|p| (p.expert_labels as f64, p.success_town1))
                .collect();
            chart
                .draw_series(LineSeries::new(points.clone(), color.stroke_width(2)))
                .map_err(|e| e.to_string())?
                .label(curve.algorithm.clone())
                .legend(move |(x, y)| {
                    PathElement::new([(x, y), (x + 20, y)], color.stroke_width(2))
                });
            chart
                .draw_series(
                    points
                        .into_iter()
                        .map(|p| Circle::new(p, 4, color.filled())),
                )
                .map_err(|e| e.to_string())?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .label_font((FONT_FAMILY, 16))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(|e| e.to_string())
    };
    draw().map_err(|e| plot_error(path, e))?;
    root.present().map_err(|e| plot_error(path, e))
}

/// Fig. 4: trajectories of turning episodes, red where the windowed
/// uncertainty reached `eta`, blue at infractions (with the town's
/// crosswalks, and its lights where `lights`).
pub(crate) fn map_view(
    path: &Path,
    town: &Town,
    trace: &MapTrace,
    window: usize,
    eta: f64,
    lights: bool,
) -> Result<()> {
    // The lights as they stand at 0 s, where the run's preset runs them.
    let mut view = MapView::new(town)
        .scale(4.0)?
        .lights_at(lights.then_some(0.0))
        .title(format!(
            "{}: starter model at turns, red: windowed U >= {eta:.1}",
            town.name
        ));
    // Infractions go on top of the uncertainty markers, so they stay visible.
    let mut infractions = Vec::new();
    for (i, episode) in trace.episodes.iter().enumerate() {
        let points: Vec<Vec2> = episode.iter().map(|f| Vec2::new(f.east, f.north)).collect();
        let shade = 90 + (i as u8 % 4) * 30;
        view.add_trajectory(points, [0, shade, 0]);
        let mut windowed = std::collections::VecDeque::with_capacity(window);
        for frame in episode {
            if windowed.len() == window {
                windowed.pop_front();
            }
            windowed.push_back(frame.total_u);
            let at = Vec2::new(frame.east, frame.north);
            if eta.is_finite() && windowed.iter().sum::<f64>() >= eta {
                view.add_marker(at, MarkerKind::Uncertain);
            }
            if frame.infraction {
                infractions.push(at);
            }
        }
    }
    for at in infractions {
        view.add_marker(at, MarkerKind::Infraction);
    }
    view.save_png(path)
}
