//! SVG plots (plotters): data against model, Bode of the exact against the
//! discrete controller, closed-loop steps.

use anyhow::{Result, anyhow};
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
const GREY: RGBColor = RGBColor(120, 120, 120);

/// How a curve is drawn, from what it shows (its legend), so that the same
/// quantity looks the same on every plot: measured data and the loop in
/// blue, models and discrete responses in red, continuous references in
/// green, control signals in purple; reference lines and markers (0 dB,
/// −180°, ωc, −1, the unit circle) grey and dashed, the forbidden region
/// orange and dashed.
fn style_of(name: &str, index: usize) -> (RGBColor, bool) {
    let reference = [
        "0 dB",
        "−180°",
        "ωc",
        "−1",
        "unit circle",
        "setpoint",
        "± 2σ",
    ];
    if reference.iter().any(|r| name.starts_with(r)) {
        return (GREY, true);
    }
    if name.starts_with("forbidden") {
        return (COLOURS[4], true);
    }
    let role = [
        (
            0,
            &[
                "measured", "y", "|L|", "arg L", "L(jω)", "exact", "residual",
            ][..],
        ),
        (1, &["model", "discrete", "FO"][..]),
        (2, &["continuous", "baseline", "PID"][..]),
        (3, &["u"][..]),
    ];
    role.iter()
        .find(|(_, names)| {
            names
                .iter()
                .any(|n| name == *n || name.starts_with(&format!("{n} ")))
        })
        .map_or((COLOURS[index % COLOURS.len()], false), |(i, _)| {
            (COLOURS[*i], false)
        })
}

/// The y range of a linear panel: the data's, unless a few samples (a
/// derivative kick, a spike) reach more than 4× beyond where 99 % of them
/// lie; then the 0.5-99.5 % range, and the caption says what was cut.
fn robust_range(curves: &[Curve]) -> ((f64, f64), Option<(f64, f64)>) {
    let full = range(curves, |p| p.1);
    let mut ys: Vec<f64> = curves
        .iter()
        .filter(|c| !style_of(c.name, 0).1)
        .flat_map(|c| c.points.iter().map(|p| p.1))
        .filter(|v| v.is_finite())
        .collect();
    if ys.len() < 200 {
        return (full, None);
    }
    ys.sort_by(f64::total_cmp);
    let at = |q: f64| ys[((ys.len() - 1) as f64 * q).round() as usize];
    let (lo, hi, min, max) = (at(0.005), at(0.995), ys[0], ys[ys.len() - 1]);
    let spread = hi - lo;
    if spread <= 0.0 || (max - min) <= 4.0 * spread {
        return (full, None);
    }
    let pad = 0.25 * spread;
    ((lo - pad, hi + pad), Some((min, max)))
}

/// The corner of the plot where the legend hides the least: the one with the
/// fewest points near it (a marker named `−1`, the Nyquist critical point,
/// counts as many).
fn legend_corner(curves: &[Curve], x: (f64, f64), y: (f64, f64)) -> SeriesLabelPosition {
    let (dx, dy) = (x.1 - x.0, y.1 - y.0);
    let corners = [
        (SeriesLabelPosition::UpperRight, 1.0, 1.0),
        (SeriesLabelPosition::UpperLeft, 0.0, 1.0),
        (SeriesLabelPosition::LowerRight, 1.0, 0.0),
        (SeriesLabelPosition::LowerLeft, 0.0, 0.0),
    ];
    let crowd = |cx: f64, cy: f64| -> f64 {
        curves
            .iter()
            .map(|c| {
                let weight = if c.name.starts_with("−1") { 1e6 } else { 1.0 };
                let near = c.points.iter().filter(|p| {
                    let (u, v) = ((p.0 - x.0) / dx, (p.1 - y.0) / dy);
                    (u - cx).abs() < 0.4 && (v - cy).abs() < 0.35
                });
                weight * near.count() as f64 / c.points.len().max(1) as f64
            })
            .sum()
    };
    corners
        .into_iter()
        .map(|(pos, cx, cy)| (crowd(cx, cy), pos))
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map_or(SeriesLabelPosition::UpperRight, |(_, pos)| pos)
}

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
    let ((y0, y1), cut) = if log_x {
        (range(curves, |p| p.1), None)
    } else {
        robust_range(curves)
    };
    let y_desc = match cut {
        Some((min, max)) => format!("{y_desc} (peaks {min:.3} … {max:.3} cut)"),
        None => y_desc.to_string(),
    };
    let corner = legend_corner(curves, (x0, x1), (y0, y1));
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
                .y_desc(y_desc.as_str())
                .draw()
                .map_err(|e| err(&e))?;
            for (i, c) in curves.iter().enumerate() {
                let (colour, dashed) = style_of(c.name, i);
                // A cut peak is drawn at the panel's edge.
                let points: Vec<(f64, f64)> = thin(&c.points, MAX_POINTS)
                    .into_iter()
                    .map(|(x, y)| (x, y.clamp(y0, y1)))
                    .collect();
                let legend =
                    move |(x, y): (i32, i32)| PathElement::new(vec![(x, y), (x + 18, y)], colour);
                // A one-point curve is a marker: a cross for the critical
                // point `−1`, a ring otherwise (ωc on a Nyquist plot).
                if let [at] = points[..] {
                    let marker_colour = if c.name.starts_with("−1") {
                        COLOURS[1]
                    } else {
                        BLACK
                    };
                    let style = marker_colour.stroke_width(2);
                    if c.name.starts_with("−1") {
                        chart
                            .draw_series(std::iter::once(Cross::new(at, 7, style)))
                            .map_err(|e| err(&e))?
                            .label(c.name)
                            .legend(move |(x, y)| Cross::new((x + 9, y), 5, style));
                    } else {
                        chart
                            .draw_series(std::iter::once(Circle::new(at, 6, style)))
                            .map_err(|e| err(&e))?
                            .label(c.name)
                            .legend(move |(x, y)| Circle::new((x + 9, y), 5, style));
                    }
                    continue;
                }
                if dashed {
                    chart
                        .draw_series(DashedLineSeries::new(points, 6, 4, colour.stroke_width(1)))
                        .map_err(|e| err(&e))?
                        .label(c.name)
                        .legend(legend);
                } else {
                    chart
                        .draw_series(LineSeries::new(points, colour.stroke_width(2)))
                        .map_err(|e| err(&e))?
                        .label(c.name)
                        .legend(legend);
                }
            }
            chart
                .configure_series_labels()
                .position(corner.clone())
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_kick_does_not_flatten_the_control_trace() {
        // 2 000 samples of a settling control signal with a 140× kick.
        let mut u: Vec<(f64, f64)> = (0..2000)
            .map(|i| (i as f64 * 1e-2, -0.4 * (-(i as f64) / 300.0).exp()))
            .collect();
        u[3].1 = 138.0;
        let curves = [Curve {
            name: "u",
            points: u.clone(),
        }];
        let ((lo, hi), cut) = robust_range(&curves);
        assert!(hi < 1.0 && lo > -1.0, "[{lo}, {hi}]");
        assert_eq!(cut.map(|c| c.1), Some(138.0));
        // Without a kick the range is the data's.
        u[3].1 = -0.4;
        let plain = [Curve {
            name: "u",
            points: u,
        }];
        assert!(robust_range(&plain).1.is_none());
    }

    #[test]
    fn the_legend_stays_off_the_critical_point_and_colours_follow_the_quantity() {
        // A Nyquist-like picture: −1 in the upper left quarter, curve on the right.
        let curves = [
            Curve {
                name: "L(jω) on the true plant",
                points: (0..100).map(|i| (0.5, -4.0 + 0.04 * i as f64)).collect(),
            },
            Curve {
                name: "−1",
                points: vec![(-1.0, 0.0)],
            },
        ];
        let corner = legend_corner(&curves, (-1.2, 1.0), (-4.0, 0.2));
        assert!(
            !matches!(corner, SeriesLabelPosition::UpperLeft),
            "{corner:?}"
        );
        assert!(
            !matches!(corner, SeriesLabelPosition::LowerRight),
            "{corner:?}"
        );
        assert_eq!(style_of("measured", 3), style_of("y", 0));
        assert_eq!(style_of("model", 0).0, style_of("discrete", 2).0);
        assert!(style_of("0 dB", 0).1 && style_of("ωc", 1).1);
        assert!(!style_of("u", 0).1);
    }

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
