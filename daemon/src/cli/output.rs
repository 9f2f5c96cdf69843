//! Printing results: one JSON object with `--json`, readable text otherwise.

use fractune_tuning::Controller;
use serde_json::{Map, Value, json};

/// A value's name as the JSON and the CLI spell it (`nrtf`,
/// `refined-oustaloup`, `sopdt`), never the Rust variant name.
pub fn name_of<T: serde::Serialize + std::fmt::Debug>(v: &T) -> String {
    serde_json::to_value(v)
        .ok()
        .and_then(|j| j.as_str().map(str::to_string))
        .unwrap_or_else(|| format!("{v:?}"))
}

/// Writes `obj` as one JSON line.
pub fn print_json(obj: &Map<String, Value>) -> anyhow::Result<()> {
    println!("{}", serde_json::to_string(obj)?);
    Ok(())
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

/// Prints the readable form of a result object: the controller, then the
/// scalar keys in order.
pub fn print_human(obj: &Map<String, Value>, controller: &Controller) {
    println!("{}", describe(controller));
    for (k, v) in obj {
        let scalar = matches!(v, Value::Number(_) | Value::Bool(_) | Value::String(_));
        if scalar && k != "method" {
            println!("  {k} = {}", readable(v));
        }
    }
    // What a design relaxed to exist, one line each.
    for r in obj
        .get("relaxed")
        .and_then(Value::as_array)
        .into_iter()
        .flatten()
    {
        println!(
            "  relaxed {}: {}",
            r["what"].as_str().unwrap_or("?"),
            r["detail"].as_str().unwrap_or("")
        );
    }
}

/// `{"controller": …}` as a JSON value.
pub fn controller_value(c: &Controller) -> anyhow::Result<Value> {
    Ok(serde_json::to_value(c)?)
}

/// Convenience for building result objects.
pub fn obj(pairs: Vec<(&str, Value)>) -> Map<String, Value> {
    pairs.into_iter().map(|(k, v)| (k.to_string(), v)).collect()
}

pub use crate::report::{margin_text, margin_value as margin};

/// An optional number as JSON (`null` when absent or not finite).
pub fn num(v: Option<f64>) -> Value {
    match v {
        Some(x) if x.is_finite() => json!(x),
        _ => Value::Null,
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn readable_numbers_have_six_significant_digits() {
        use super::significant;
        assert_eq!(significant(5.05272788973786), "5.05273");
        assert_eq!(significant(58.349432901023434), "58.3494");
        assert_eq!(significant(0.000123456789), "0.000123457");
        assert_eq!(significant(1.5e-9), "1.5e-9");
        assert_eq!(significant(-2.5e12), "-2.5e12");
        assert_eq!(significant(1234567.0), "1234567");
        assert_eq!(significant(60.0), "60");
        assert_eq!(significant(0.0), "0");
    }

    use super::*;

    #[test]
    fn a_pid_is_described_by_the_terms_it_has() {
        let pi = Controller::Pid {
            kp: 1.0,
            ki: 0.5,
            kd: 0.0,
            tf: 0.0,
        };
        assert_eq!(describe(&pi), "C(s) = 1.000000 + 0.500000/s");
        let pd = Controller::Pid {
            kp: 2.0,
            ki: 0.0,
            kd: 0.1,
            tf: 0.0,
        };
        assert_eq!(describe(&pd), "C(s) = 2.000000 + 0.100000 s");
        assert_eq!(
            name_of(&fractune_tuning::discrete::Method::RefinedOustaloup),
            "refined-oustaloup"
        );
    }
}
