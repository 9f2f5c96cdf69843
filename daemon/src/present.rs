//! Presentation: how numbers, margins and controllers read, for the CLI
//! and the reports alike (below both: `cli/` and `report/` import it, it
//! imports neither). JSON keeps every digit; text is rounded here, once.

use fractune_tuning::Controller;
use serde_json::{Value, json};

/// A value's name as the JSON and the CLI spell it (`nrtf`,
/// `refined-oustaloup`, `sopdt`), never the Rust variant name.
pub fn name_of<T: serde::Serialize + std::fmt::Debug>(v: &T) -> String {
    serde_json::to_value(v)
        .ok()
        .and_then(|j| j.as_str().map(str::to_string))
        .unwrap_or_else(|| format!("{v:?}"))
}

/// The controller as a formula, for humans.
pub fn describe(c: &Controller) -> String {
    match *c {
        Controller::FoPi { kp, ki, lambda } => {
            format!("C(s) = {kp:.6} (1 + {ki:.6} s^-{lambda:.4})")
        }
        Controller::FoPid {
            kp,
            ki,
            lambda,
            kd,
            mu,
        } => format!("C(s) = {kp:.6} (1 + {ki:.6} s^-{lambda:.4} + {kd:.6} s^{mu:.4})"),
        Controller::PiLambdaDMu {
            k_prime,
            x,
            lambda1,
            lambda,
            lambda2,
            mu,
        } => {
            let st = c.standard_form().map_or(String::new(), |s| {
                format!(
                    "\n  standard: kp = {:.6}, Ti = {:.6}, Td = {:.6}, N = {:.3}",
                    s.kp, s.ti, s.td, s.n
                )
            });
            format!(
                "C(s) = {k_prime} ((({lambda1:.6} s + 1)/s)^{lambda:.4}) (({lambda2:.6} s + 1)/({:.6} s + 1))^{mu:.4}{st}",
                x * lambda2
            )
        }
        // Only the terms it has: a PI is `kp + ki/s`, an ideal derivative `kd s`.
        Controller::Pid { kp, ki, kd, tf } => {
            let mut terms = vec![format!("{kp:.6}")];
            if ki != 0.0 {
                terms.push(format!("{ki:.6}/s"));
            }
            if kd != 0.0 {
                terms.push(if tf > 0.0 {
                    format!("{kd:.6} s/({tf:.6} s + 1)")
                } else {
                    format!("{kd:.6} s")
                });
            }
            format!("C(s) = {}", terms.join(" + "))
        }
    }
}

/// A scalar for people: numbers to 6 significant digits (`5.05273`,
/// `1.5e-9`), strings without JSON quotes. `--json` keeps every digit.
pub fn readable(v: &Value) -> String {
    match v {
        Value::Number(n) if n.is_f64() => n.as_f64().map_or(n.to_string(), significant),
        Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// `x` to 6 significant digits, trailing zeros dropped.
pub fn significant(x: f64) -> String {
    if x == 0.0 || !x.is_finite() {
        return x.to_string();
    }
    let magnitude = x.abs().log10().floor();
    let trim = |m: &str| -> String {
        if m.contains('.') {
            m.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            m.to_string()
        }
    };
    if !(-4.0..7.0).contains(&magnitude) {
        let e = format!("{x:.5e}");
        let (mantissa, exponent) = e.split_once('e').unwrap_or((&e, "0"));
        return format!("{}e{exponent}", trim(mantissa));
    }
    let decimals = (5.0 - magnitude).max(0.0) as usize;
    trim(&format!("{x:.decimals$}"))
}

/// A margin in dB as JSON: the number, `"infinite"` (no crossover of that
/// kind; never `null`), or `null` only when it is unknown.
pub fn margin_value(v: Option<f64>) -> Value {
    match v {
        Some(x) if x.is_finite() => json!(x),
        Some(x) if x > 0.0 => json!("infinite"),
        Some(_) => json!("-infinite"),
        None => Value::Null,
    }
}

/// A margin as a report carries it (a number, `"infinite"`, or `null`) for
/// people: the same words as [`margin_text`].
pub fn margin_value_text(v: &Value) -> String {
    match v {
        Value::Number(n) => margin_text(n.as_f64()),
        Value::String(s) => s.clone(),
        _ => margin_text(None),
    }
}

/// A margin for people: `21.35 dB`, `infinite`, or `unknown`.
pub fn margin_text(v: Option<f64>) -> String {
    v.map_or_else(|| "unknown".into(), fractune_tuning::margins::margin_text)
}

/// A value echoed back in a message, every digit kept: plain when moderate,
/// in exponent form when huge or tiny (a 300-digit number would crowd the
/// fixed-size reply out).
pub fn short(v: f64) -> String {
    if v != 0.0 && (v.abs() >= 1e6 || v.abs() < 1e-4) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}
