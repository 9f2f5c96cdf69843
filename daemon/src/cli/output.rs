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

/// Prints the readable form of a result object: the controller, then the
/// scalar keys in order.
pub fn print_human(obj: &Map<String, Value>, controller: &Controller) {
    println!("{}", describe(controller));
    for (k, v) in obj {
        let scalar = matches!(v, Value::Number(_) | Value::Bool(_) | Value::String(_));
        if scalar && k != "method" {
            println!("  {k} = {v}");
        }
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

pub use crate::autotune::{margin_text, margin_value as margin};

/// An optional number as JSON (`null` when absent or not finite).
pub fn num(v: Option<f64>) -> Value {
    match v {
        Some(x) if x.is_finite() => json!(x),
        _ => Value::Null,
    }
}

#[cfg(test)]
mod tests {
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
