//! Printing results: one JSON object with `--json`, readable text otherwise.

pub use crate::present::{describe, name_of, readable, significant};
use fractune_tuning::Controller;
use serde_json::{Map, Value, json};

/// Writes `obj` as one JSON line.
pub fn print_json(obj: &Map<String, Value>) -> anyhow::Result<()> {
    println!("{}", serde_json::to_string(obj)?);
    Ok(())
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
