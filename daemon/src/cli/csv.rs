//! Step-record CSV: a header naming `t,u,y` (any order, extra columns
//! ignored) or the AFOPI toolbox form `v,u` with a sampling period. Errors
//! name the file, line and column.

use anyhow::{Result, anyhow, bail};

/// A parsed step record and the file line of each sample (for error reports).
#[derive(Debug, Clone, PartialEq)]
pub struct StepCsv {
    /// Sample times (s).
    pub t: Vec<f64>,
    /// Input.
    pub u: Vec<f64>,
    /// Output.
    pub y: Vec<f64>,
    /// 1-based file line of each sample.
    pub lines: Vec<usize>,
}

impl StepCsv {
    /// The file line of sample `index` (for a `TuningError::BadData`).
    pub fn line_of(&self, index: usize) -> usize {
        self.lines.get(index).copied().unwrap_or(0)
    }
}

/// Parses CSV text. `ts` is required for (and only allowed with) the `v,u` form.
/// Blank lines and lines starting with `#` are skipped.
pub fn parse_step_csv(text: &str, source: &str, ts: Option<f64>) -> Result<StepCsv> {
    // A spreadsheet's UTF-8 byte-order mark is not part of the header.
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut rows = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l))
        .filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'));
    let (header_line, header) = rows
        .next()
        .ok_or_else(|| anyhow!("{source}: empty file (expected a header `t,u,y` or `v,u`)"))?;
    let names: Vec<String> = header
        .split(',')
        .map(|h| h.trim().trim_matches('"').to_ascii_lowercase())
        .collect();
    let find = |n: &str| names.iter().position(|h| h == n);
    let (time, input, output) = match (find("t"), find("u"), find("y"), find("v")) {
        // With a `t` column, --ts may only confirm it (checked below).
        (Some(t), Some(u), Some(y), _) => (Some(t), u, y),
        (None, Some(u), _, Some(v)) => {
            if ts.is_none() {
                bail!(
                    "{source}:{header_line}: the `v,u` form has no time column: pass --ts (the sampling period)"
                );
            }
            (None, u, v)
        }
        _ => bail!(
            "{source}:{header_line}: header `{}` must name columns `t,u,y` (any order) or `v,u` with --ts",
            header.trim()
        ),
    };
    if let Some(h) = ts
        && !(h.is_finite() && h > 0.0)
    {
        bail!("--ts {h}: the sampling period must be a positive number");
    }
    let needed = [time, Some(input), Some(output)]
        .into_iter()
        .flatten()
        .max()
        .unwrap_or(0);
    let mut out = StepCsv {
        t: Vec::new(),
        u: Vec::new(),
        y: Vec::new(),
        lines: Vec::new(),
    };
    for (line, row) in rows {
        // Byte offsets of each field, for the column in error messages.
        let mut fields = Vec::new();
        let mut start = 0;
        for piece in row.split(',') {
            fields.push((start, piece));
            start += piece.len() + 1;
        }
        if fields.len() <= needed {
            bail!(
                "{source}:{line}: {} fields, but the header has {} (needs column {})",
                fields.len(),
                names.len(),
                needed + 1
            );
        }
        let value = |col: usize| -> Result<f64> {
            let (offset, raw) = fields[col];
            let trimmed = raw.trim();
            let column = offset + raw.len() - raw.trim_start().len() + 1;
            let v: f64 = trimmed.parse().map_err(|_| {
                anyhow!(
                    "{source}:{line}:{column}: `{trimmed}` in column `{}` is not a number",
                    names[col]
                )
            })?;
            if !v.is_finite() {
                bail!(
                    "{source}:{line}:{column}: `{trimmed}` in column `{}` is not finite",
                    names[col]
                );
            }
            Ok(v)
        };
        let t = match (time, ts) {
            (Some(c), _) => value(c)?,
            (None, Some(h)) => out.t.len() as f64 * h,
            (None, None) => unreachable!("checked with the header"),
        };
        out.t.push(t);
        out.u.push(value(input)?);
        out.y.push(value(output)?);
        out.lines.push(line);
    }
    if out.t.is_empty() {
        bail!("{source}: no data rows after the header");
    }
    // --ts with a `t` column: it must agree with the column's own spacing.
    if let (Some(h), Some(_)) = (ts, time)
        && out.t.len() > 1
    {
        let n = out.t.len();
        let spacing = (out.t[n - 1] - out.t[0]) / (n - 1) as f64;
        if ((spacing - h) / h).abs() > 1e-6 {
            bail!(
                "{source}: --ts {h} disagrees with the `t` column (mean spacing {spacing}); leave --ts out, the column gives the time"
            );
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_step_csv_is_read_in_both_column_forms() {
        let c = parse_step_csv(
            "# comment\ny, extra ,t,u\n1,x,0,0\n2,y,0.1,1\n",
            "s.csv",
            None,
        )
        .expect("valid");
        assert_eq!(c.t, vec![0.0, 0.1]);
        assert_eq!(c.u, vec![0.0, 1.0]);
        assert_eq!(c.y, vec![1.0, 2.0]);
        assert_eq!(c.lines, vec![3, 4]);
        let c = parse_step_csv("v,u\n0.5,6.3\n0.7,6.3\n", "s.csv", Some(0.005)).expect("valid");
        assert_eq!(c.t, vec![0.0, 0.005]);
        assert_eq!(c.y, vec![0.5, 0.7]);
    }

    #[test]
    fn errors_name_line_and_column() {
        let e = parse_step_csv("t,u,y\n0,0,0\n0.1, 1,abc\n", "s.csv", None)
            .expect_err("bad number")
            .to_string();
        assert!(e.starts_with("s.csv:3:8:") && e.contains("`y`"), "{e}");
        let e = parse_step_csv("t,u,y\n0,0\n", "s.csv", None)
            .expect_err("short row")
            .to_string();
        assert!(e.starts_with("s.csv:2:"), "{e}");
        let e = parse_step_csv("v,u\n1,2\n", "s.csv", None)
            .expect_err("needs ts")
            .to_string();
        assert!(e.contains("--ts"), "{e}");
        let e = parse_step_csv("a,b\n1,2\n", "s.csv", None)
            .expect_err("header")
            .to_string();
        assert!(e.contains("header"), "{e}");
        let e = parse_step_csv("t,u,y\n0,0,inf\n", "s.csv", None)
            .expect_err("inf")
            .to_string();
        assert!(e.contains("not finite"), "{e}");
    }
}
