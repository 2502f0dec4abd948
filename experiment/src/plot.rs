//! `path-costs.svg`: average path cost per regression number, sharing off
//! against on, one panel a map (top row estimated cost, the paper's figure;
//! bottom row actual cost). Estimators without a regression number are flat.

use std::path::Path;

use plotters::prelude::*;

use crate::report::Summary;
use crate::ExperimentError;

const COLOURS: [RGBColor; 5] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
];

pub(crate) fn path_costs(path: &Path, summary: &Summary) -> Result<(), ExperimentError> {
    let err = |e: &dyn std::fmt::Display| ExperimentError::Plot {
        path: path.display().to_string(),
        reason: e.to_string(),
    };
    let maps = &summary.maps;
    let width = 480 * maps.len().max(1) as u32;
    let root = SVGBackend::new(path, (width, 760)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let rows = root.split_evenly((2, maps.len().max(1)));
    let regs: Vec<usize> = {
        let mut r: Vec<usize> = summary.arms.iter().filter_map(|a| a.regression).collect();
        r.sort_unstable();
        r.dedup();
        if r.is_empty() {
            vec![4, 7]
        } else {
            r
        }
    };
    let (x0, x1) = (
        *regs.first().unwrap_or(&4) as f64 - 0.2,
        *regs.last().unwrap_or(&7) as f64 + 0.2,
    );
    let mut estimators: Vec<&str> = Vec::new();
    for a in &summary.arms {
        if !estimators.contains(&a.estimator) {
            estimators.push(a.estimator);
        }
    }
    for (row, actual) in [false, true].into_iter().enumerate() {
        for (col, map) in maps.iter().enumerate() {
            let area = &rows[row * maps.len() + col];
            let value = |a: &crate::report::ArmSummary| {
                if actual {
                    a.figures.mean_actual_cost
                } else {
                    a.figures.mean_estimated_cost
                }
            };
            let vals: Vec<f64> = summary
                .arms
                .iter()
                .filter(|a| &a.map == map)
                .filter_map(value)
                .collect();
            let lo = vals.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = vals.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let (lo, hi) = if lo.is_finite() && hi > lo {
                (lo, hi)
            } else {
                (0.0, lo.max(1.0) * 2.0)
            };
            let pad = 0.08 * (hi - lo);
            let title = format!(
                "{map}: {} path cost (s)",
                if actual { "actual" } else { "estimated" }
            );
            let mut chart = ChartBuilder::on(area)
                .caption(title, ("sans-serif", 16))
                .margin(8)
                .x_label_area_size(30)
                .y_label_area_size(50)
                .build_cartesian_2d(x0..x1, (lo - pad)..(hi + pad))
                .map_err(|e| err(&e))?;
            chart
                .configure_mesh()
                .x_desc("regression number")
                .x_labels(regs.len().max(2))
                .x_label_formatter(&|x| format!("{x:.0}"))
                .draw()
                .map_err(|e| err(&e))?;
            for (k, est) in estimators.iter().enumerate() {
                let colour = COLOURS[k % COLOURS.len()];
                for sharing in [false, true] {
                    let arms: Vec<_> = summary
                        .arms
                        .iter()
                        .filter(|a| &a.map == map && a.estimator == *est && a.sharing == sharing)
                        .collect();
                    let mut pts: Vec<(f64, f64)> = Vec::new();
                    for a in &arms {
                        let Some(v) = value(a) else { continue };
                        match a.regression {
                            Some(r) => pts.push((r as f64, v)),
                            None => {
                                pts.push((x0 + 0.2, v));
                                pts.push((x1 - 0.2, v));
                            }
                        }
                    }
                    if pts.is_empty() {
                        continue;
                    }
                    pts.sort_by(|a, b| a.0.total_cmp(&b.0));
                    let style = if sharing {
                        colour.stroke_width(2)
                    } else {
                        colour.mix(0.45).stroke_width(1)
                    };
                    let label = format!("{est} {}", if sharing { "on" } else { "off" });
                    chart
                        .draw_series(LineSeries::new(pts.clone(), style))
                        .map_err(|e| err(&e))?
                        .label(label)
                        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], style));
                    let marker =
                        move |p: (f64, f64)| -> DynElement<'static, SVGBackend, (f64, f64)> {
                            if sharing {
                                Circle::new(p, 3, colour.filled()).into_dyn()
                            } else {
                                Circle::new(p, 3, colour.stroke_width(1)).into_dyn()
                            }
                        };
                    chart
                        .draw_series(pts.into_iter().map(marker))
                        .map_err(|e| err(&e))?;
                }
            }
            if row != 0 || col != 0 {
                // One legend is enough: every panel has the same lines.
                continue;
            }
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .label_font(("sans-serif", 11))
                .draw()
                .map_err(|e| err(&e))?;
        }
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}
