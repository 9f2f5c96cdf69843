//! The setpoints an axis accepts.

use super::*;

/// The setpoints an axis accepts: `setpoint_min/max` where given, else what
/// a stable plant reaches inside the output limits (`K·[u_min, u_max]`, the
/// DC gain `K` of the simulated plant or the real drive's model). A plant
/// whose output the limits do not bound (an integrator) needs the keys on a
/// real drive; on the simulator it gets the setpoint ± 10 × max_deviation,
/// with a warning. The initial setpoint must lie inside.
pub(super) fn setpoint_range(
    a: &AxisConfig,
    plant: Option<&Plant>,
    bad: &mut dyn FnMut(&str, String),
    warnings: &mut Vec<String>,
) -> Option<[f64; 2]> {
    let sim = matches!(a.drive, DriveConfig::Sim { .. });
    let reach = plant
        .map(Plant::dc_gain)
        .filter(|k| k.is_finite())
        .map(|k| {
            let (p, q) = (k * a.output_min, k * a.output_max);
            [p.min(q), p.max(q)]
        });
    let mut ok = true;
    for (key, v) in [
        ("setpoint_min", a.setpoint_min),
        ("setpoint_max", a.setpoint_max),
    ] {
        if let Some(v) = v
            && !v.is_finite()
        {
            bad(key, format!("{v} must be finite"));
            ok = false;
        }
    }
    if let Some(r) = a.setpoint_rate_per_s
        && !(r.is_finite() && r > 0.0)
    {
        bad("setpoint_rate_per_s", format!("{r} must be positive"));
        ok = false;
    }
    let fallback = || {
        let d = 10.0 * a.safety.max_deviation;
        [a.setpoint - d, a.setpoint + d]
    };
    let range = match (a.setpoint_min, a.setpoint_max, reach) {
        (Some(lo), Some(hi), _) => [lo, hi],
        (lo, hi, Some(r)) => [lo.unwrap_or(r[0]), hi.unwrap_or(r[1])],
        (lo, hi, None) if sim => {
            let f = fallback();
            warnings.push(format!(
                "axis `{}`: its plant integrates, so the output limits do not bound the setpoint; ctl setpoint accepts [{}, {}] (set setpoint_min / setpoint_max)",
                a.name,
                lo.unwrap_or(f[0]),
                hi.unwrap_or(f[1])
            ));
            [lo.unwrap_or(f[0]), hi.unwrap_or(f[1])]
        }
        (lo, _, None) => {
            let key = if lo.is_none() {
                "setpoint_min"
            } else {
                "setpoint_max"
            };
            bad(
                key,
                "required for a real drive whose model does not bound its output (set setpoint_min and setpoint_max)".into(),
            );
            return None;
        }
    };
    if !ok {
        return None;
    }
    if range[0] >= range[1] {
        bad(
            "setpoint_max",
            format!("{} must exceed setpoint_min {}", range[1], range[0]),
        );
        return None;
    }
    if a.setpoint.is_finite() && !(range[0]..=range[1]).contains(&a.setpoint) {
        bad(
            "setpoint",
            format!(
                "{} is outside the accepted setpoints [{}, {}]",
                a.setpoint, range[0], range[1]
            ),
        );
        return None;
    }
    Some(range)
}
