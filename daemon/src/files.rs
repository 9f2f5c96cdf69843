//! Loading plant and controller files, with errors that name file, line,
//! column and key.

use anyhow::{Result, anyhow};
use fractune_tuning::{Controller, Plant};
use serde::de::DeserializeOwned;
use std::path::Path;

/// Plants shipped in `configs/plants/`, usable by name.
pub const BUILTIN_PLANTS: &[(&str, &str)] = &[
    ("servo", include_str!("../../configs/plants/servo.toml")),
    ("vtol", include_str!("../../configs/plants/vtol.toml")),
    (
        "ur10-joint",
        include_str!("../../configs/plants/ur10-joint.toml"),
    ),
];

/// Parses TOML text into `T`, turning a failure into
/// `source:line:col: message` on one line.
pub fn parse_toml<T: DeserializeOwned>(text: &str, source: &str) -> Result<T> {
    toml::from_str::<T>(text).map_err(|e| {
        let msg = e.message().replace('\n', " ");
        match e.span() {
            Some(span) => {
                let (line, col) = line_col(text, span.start);
                // A wrong type inside a tagged table (`[axis.controller]`) is
                // spanned at its header: point at the key under it instead.
                match key_holding_value(text, &msg, line) {
                    Some((key, line, col)) if key_named_in(&msg).is_none() => {
                        anyhow!("{source}:{line}:{col}: `{key}`: {msg}")
                    }
                    _ => anyhow!("{source}:{line}:{col}: {msg}"),
                }
            }
            // Tagged enums buffer their input, so serde errors lose the span:
            // locate the key the message names instead.
            None => {
                if let Some((line, col)) = key_named_in(&msg).and_then(|k| find_key(text, k)) {
                    anyhow!("{source}:{line}:{col}: {msg}")
                } else if let Some((key, line, col)) = key_holding_value(text, &msg, 1) {
                    anyhow!("{source}:{line}:{col}: `{key}`: {msg}")
                } else {
                    anyhow!("{source}: {msg}")
                }
            }
        }
    })
}

/// The first backquoted name in an error message (`unknown field `x``, `parameter `x``).
fn key_named_in(msg: &str) -> Option<&str> {
    let start = msg.find('`')? + 1;
    let len = msg[start..].find('`')?;
    let key = &msg[start..start + len];
    // `standard.kp` lives as `kp` under `[standard]`: report its leaf.
    Some(key.rsplit('.').next().unwrap_or(key))
}

/// The key whose value a serde type error quotes
/// (`invalid type: string "two", expected f64`), with its line and column:
/// tagged enums lose the span and the message names no key.
fn key_holding_value(text: &str, msg: &str, from_line: usize) -> Option<(String, usize, usize)> {
    let rest = msg
        .strip_prefix("invalid type: ")
        .or_else(|| msg.strip_prefix("invalid value: "))?;
    let quoted = &rest[..rest.find(", expected")?];
    let table: toml::Table = text.parse().ok()?;
    let mut leaves = Vec::new();
    find_leaves(
        &toml::Value::Table(table),
        String::new(),
        quoted,
        &mut leaves,
    );
    // The first such key at or after the line serde pointed at.
    leaves.into_iter().find_map(|key| {
        let leaf = key.rsplit('.').next().unwrap_or(&key);
        let (line, col) = find_key_from(text, leaf, from_line)?;
        Some((key, line, col))
    })
}

/// Every leaf (by key path, `axis[0].controller.k_prime`) that serde would
/// describe as `quoted`, in document order.
fn find_leaves(v: &toml::Value, path: String, quoted: &str, out: &mut Vec<String>) {
    let described = match v {
        toml::Value::String(s) => format!("string {s:?}"),
        toml::Value::Integer(i) => format!("integer `{i}`"),
        toml::Value::Float(f) => format!("floating point `{f:?}`"),
        toml::Value::Boolean(b) => format!("boolean `{b}`"),
        toml::Value::Datetime(d) => format!("string \"{d}\""),
        toml::Value::Array(items) => {
            for (i, item) in items.iter().enumerate() {
                find_leaves(item, format!("{path}[{i}]"), quoted, out);
            }
            "sequence".to_string()
        }
        toml::Value::Table(t) => {
            for (k, item) in t {
                let p = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                find_leaves(item, p, quoted, out);
            }
            "map".to_string()
        }
    };
    if described == quoted && !path.is_empty() {
        out.push(path);
    }
}

/// 1-based line and column of `key = …` in TOML text.
fn find_key(text: &str, key: &str) -> Option<(usize, usize)> {
    find_key_from(text, key, 1)
}

/// [`find_key`] from 1-based line `from` on.
fn find_key_from(text: &str, key: &str, from: usize) -> Option<(usize, usize)> {
    text.lines().enumerate().skip(from - 1).find_map(|(i, l)| {
        let trimmed = l.trim_start();
        let rest = trimmed.strip_prefix(key)?;
        rest.trim_start()
            .starts_with('=')
            .then(|| (i + 1, l.len() - trimmed.len() + 1))
    })
}

/// 1-based line and column of a byte offset.
pub fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let col = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, col)
}

/// Reads a small regular file (a plant or a controller) by the one rule of
/// [`crate::inputs`]: a FIFO, a device, a directory, a dangling link or a
/// huge file named by mistake is refused at once.
pub fn read(path: &Path) -> Result<String> {
    crate::inputs::read_text(path, crate::inputs::Limit::Small)
}

/// A plant from a file path, or a built-in name (`servo`, `vtol`,
/// `ur10-joint`), for the CLI's `--plant`.
pub fn load_plant(arg: &str) -> Result<Plant> {
    find_plant(arg)?.ok_or_else(|| anyhow!("--plant {arg}: {}", not_a_plant()))
}

/// A plant named in a configuration file (`plant = "…"`, `model = "…"`):
/// the same lookup as [`load_plant`], with an error that names no CLI flag.
pub fn config_plant(arg: &str) -> Result<Plant> {
    find_plant(arg)?.ok_or_else(|| anyhow!("\"{arg}\": {}", not_a_plant()))
}

/// `Ok(None)` when `arg` is neither a file nor a built-in name.
fn find_plant(arg: &str) -> Result<Option<Plant>> {
    let path = Path::new(arg);
    // A dangling link is a file named by mistake, not a built-in name.
    if crate::inputs::presence(path) != crate::inputs::Presence::Missing {
        return parse_toml(&read(path)?, arg).map(Some);
    }
    match BUILTIN_PLANTS.iter().find(|(n, _)| *n == arg) {
        Some((_, text)) => parse_toml(text, &format!("built-in plant `{arg}`")).map(Some),
        None => Ok(None),
    }
}

fn not_a_plant() -> String {
    let names: Vec<&str> = BUILTIN_PLANTS.iter().map(|(n, _)| *n).collect();
    format!(
        "no such file, and not a built-in plant (built-ins: {})",
        names.join(", ")
    )
}

/// A controller from a TOML file with the keys of the `controller` JSON object.
pub fn load_controller(path: &str) -> Result<Controller> {
    parse_toml(&read(Path::new(path))?, path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_built_in_plant_and_controller_parses() {
        for (name, _) in BUILTIN_PLANTS {
            load_plant(name).expect(name);
        }
    }

    #[test]
    fn errors_name_line_and_key() {
        let e = parse_toml::<Plant>("kind = \"fopdt\"\nk = 1.0\ntau = 2.0\ntua = 3\n", "p.toml")
            .expect_err("must be rejected")
            .to_string();
        assert!(e.starts_with("p.toml:4:1:"), "{e}");
        assert!(e.contains("tua"), "{e}");
        let e = parse_toml::<Plant>("kind = \"fopdt\"\nk = 1.0\ntau = -2.0\n", "p.toml")
            .expect_err("must be rejected")
            .to_string();
        assert!(e.contains("`tau`") && e.starts_with("p.toml:"), "{e}");
        assert!(!e.contains('\n'));
        // A wrong type names no key in serde's message: the file's key is found.
        let e = parse_toml::<Plant>("kind = \"fopdt\"\ntau = 2.0\nk = \"two\"\n", "p.toml")
            .expect_err("must be rejected")
            .to_string();
        assert!(e.starts_with("p.toml:3:1: `k`: invalid type"), "{e}");
        let e = parse_toml::<Controller>(
            "kind = \"fo-pi\"\nkp = 1\nki = true\nlambda = 0.5\n",
            "c.toml",
        )
        .expect_err("must be rejected")
        .to_string();
        assert!(
            e.starts_with("c.toml:3:1: `ki`: invalid type: boolean"),
            "{e}"
        );
    }
}
