//! Printing results: one JSON object with `--json`, readable text otherwise.

use fractune_tuning::Controller;
use serde_json::{Map, Value, json};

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
        Controller::Pid { kp, ki, kd, tf } => {
            format!("C(s) = {kp:.6} + {ki:.6}/s + {kd:.6} s/({tf:.6} s + 1)")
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
