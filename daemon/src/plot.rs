//! SVG plots (plotters): data against model, Bode of the exact against the
//! discrete controller, closed-loop steps.

use crate::csv::StepCsv;
use anyhow::{Result, anyhow};
use fractune_tuning::identify::Identification;
use plotters::coord::Shift;
use plotters::prelude::*;

/// One named curve.
pub struct Curve<'a> {
    /// Legend text.
    pub name: &'a str,
    /// Points `(x, y)`.
    pub points: Vec<(f64, f64)>,
}

/// Most points a curve is drawn with: a longer trace is thinned (the CSV
/// next to a plot keeps every sample).
pub const MAX_POINTS: usize = 5000;

/// At most `max` points of `points` (in order) that draw the same picture:
/// the first and last point and, per bucket of consecutive points, its
/// lowest and highest (so peaks, kicks and limit-cycle extremes survive).
pub fn thin(points: &[(f64, f64)], max: usize) -> Vec<(f64, f64)> {
    if points.len() <= max || max < 4 {
        return points.to_vec();
    }
    let buckets = (max - 2) / 2;
    let inner = &points[1..points.len() - 1];
    let size = inner.len().div_ceil(buckets);
    let mut out = Vec::with_capacity(max);
    out.push(points[0]);
    for chunk in inner.chunks(size) {
        let (mut lo, mut hi) = (0, 0);
        for (i, p) in chunk.iter().enumerate() {
            if p.1 < chunk[lo].1 {
                lo = i;
            }
            if p.1 > chunk[hi].1 {
                hi = i;
            }
        }
        let (a, b) = (lo.min(hi), lo.max(hi));
        out.push(chunk[a]);
        if b != a {
            out.push(chunk[b]);
        }
    }
    out.push(points[points.len() - 1]);
    out
}

const COLOURS: [RGBColor; 5] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
];

fn range(curves: &[Curve], axis: impl Fn(&(f64, f64)) -> f64) -> (f64, f64) {
    let (lo, hi) = curves
        .iter()
        .flat_map(|c| c.points.iter().map(&axis))
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let pad = if hi > lo {
        0.05 * (hi - lo)
    } else {
        0.5 * lo.abs().max(1.0)
    };
    (lo - pad, hi + pad)
}

fn panel(
    area: &DrawingArea<SVGBackend, Shift>,
    title: &str,
    x_desc: &str,
    y_desc: &str,
    curves: &[Curve],
    log_x: bool,
) -> Result<()> {
    let err = |e: &dyn std::fmt::Display| anyhow!("plot: {e}");
    let (x0, x1) = range(curves, |p| p.0);
    let (y0, y1) = range(curves, |p| p.1);
    let mut builder = ChartBuilder::on(area);
    builder
        .caption(title, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(64);
    macro_rules! draw {
        ($chart:expr) => {{
            let mut chart = $chart.map_err(|e| err(&e))?;
            chart
                .configure_mesh()
                .x_desc(x_desc)
                .y_desc(y_desc)
                .draw()
                .map_err(|e| err(&e))?;
            for (i, c) in curves.iter().enumerate() {
                let colour = COLOURS[i % COLOURS.len()];
                chart
                    .draw_series(LineSeries::new(
                        thin(&c.points, MAX_POINTS),
                        colour.stroke_width(2),
                    ))
                    .map_err(|e| err(&e))?
                    .label(c.name)
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], colour));
            }
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(|e| err(&e))?;
        }};
    }
    if log_x {
        let lo = curves
            .iter()
            .flat_map(|c| c.points.iter().map(|p| p.0))
            .filter(|v| *v > 0.0)
            .fold(f64::INFINITY, f64::min);
        let hi = x1.max(lo * 10.0);
        draw!(builder.build_cartesian_2d((lo..hi).log_scale(), y0..y1));
    } else {
        draw!(builder.build_cartesian_2d(x0..x1, y0..y1));
    }
    Ok(())
}

/// One chart of curves against a linear x axis.
pub fn lines(path: &str, title: &str, x_desc: &str, y_desc: &str, curves: &[Curve]) -> Result<()> {
    let root = SVGBackend::new(path, (960, 540)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("plot {path}: {e}"))?;
    panel(&root, title, x_desc, y_desc, curves, false)?;
    root.present().map_err(|e| anyhow!("plot {path}: {e}"))
}

/// Stacked charts sharing a linear x axis (e.g. output and control).
pub fn stacked(path: &str, panels: &[(&str, &str, &str, Vec<Curve>)]) -> Result<()> {
    let root = SVGBackend::new(path, (960, 360 * panels.len() as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("plot {path}: {e}"))?;
    for (area, (title, x, y, curves)) in root.split_evenly((panels.len(), 1)).iter().zip(panels) {
        panel(area, title, x, y, curves, false)?;
    }
    root.present().map_err(|e| anyhow!("plot {path}: {e}"))
}

/// Bode magnitude (dB) and phase (deg) panels over a log frequency axis;
/// `of` names the response (`C` for a controller, `L` for a loop).
pub fn bode(path: &str, title: &str, of: &str, magnitude: &[Curve], phase: &[Curve]) -> Result<()> {
    let root = SVGBackend::new(path, (960, 720)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("plot {path}: {e}"))?;
    let (top, bottom) = root.split_vertically(360);
    panel(
        &top,
        title,
        "ω (rad/s)",
        &format!("|{of}| (dB)"),
        magnitude,
        true,
    )?;
    panel(
        &bottom,
        "",
        "ω (rad/s)",
        &format!("arg {of} (deg)"),
        phase,
        true,
    )?;
    root.present().map_err(|e| anyhow!("plot {path}: {e}"))
}

/// Measured output against the identified model's response, in output units.
pub fn identification(path: &str, data: &StepCsv, id: &Identification) -> Result<()> {
    let s = &id.step;
    let measured: Vec<(f64, f64)> = data.t.iter().copied().zip(data.y.iter().copied()).collect();
    let model: Vec<(f64, f64)> = data
        .t
        .iter()
        .map(|&t| {
            let m = if t >= s.time {
                id.model.response(t - s.time)
            } else {
                0.0
            };
            (t, s.y0 + s.amplitude * m)
        })
        .collect();
    lines(
        path,
        &format!(
            "step identification: {:?}, R² = {:.4}",
            id.quality.order, id.r2
        ),
        "t (s)",
        "y",
        &[
            Curve {
                name: "measured",
                points: measured,
            },
            Curve {
                name: "model",
                points: model,
            },
        ],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thinning_keeps_the_extremes_and_the_bound() {
        // 100 000 samples of a fast oscillation with one spike.
        let mut pts: Vec<(f64, f64)> = (0..100_000)
            .map(|i| (i as f64 * 1e-3, (i as f64 * 0.7).sin()))
            .collect();
        pts[51_234].1 = 9.0;
        let t = thin(&pts, MAX_POINTS);
        assert!(t.len() <= MAX_POINTS, "{}", t.len());
        assert_eq!(t.first(), pts.first());
        assert_eq!(t.last(), pts.last());
        assert!(t.iter().any(|p| p.1 == 9.0), "the spike survives");
        let lo = t.iter().map(|p| p.1).fold(f64::INFINITY, f64::min);
        assert!(lo < -0.999, "the troughs survive: {lo}");
        assert!(t.windows(2).all(|w| w[0].0 < w[1].0), "in time order");
        let short = thin(&pts[..100], MAX_POINTS);
        assert_eq!(short.len(), 100);
    }
}
