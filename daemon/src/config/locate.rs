//! Where a key is in the file, for `file:line:col` in every error.

use super::*;

pub(super) fn find_daemon_key(text: &str, key: &str) -> String {
    let mut offset = 0;
    for line in text.split_inclusive('\n') {
        let t = line.trim_start();
        if t.starts_with(key) && t[key.len()..].trim_start().starts_with('=') {
            let (l, c) = line_col(text, offset + line.len() - t.len());
            return format!("{l}:{c}:");
        }
        offset += line.len();
    }
    String::new()
}

/// Line and column of `key =` inside the `index`-th `[[axis]]` block.
pub(super) fn locate(text: &str, index: usize, key: &str) -> Option<(usize, usize)> {
    // `drive.plant` is `plant = …` under `[axis.drive]`.
    let key = key.rsplit('.').next().unwrap_or(key);
    let mut seen = None;
    let mut offset = 0;
    for line in text.split_inclusive('\n') {
        let t = line.trim_start();
        if t.starts_with("[[axis]]") {
            seen = Some(seen.map_or(0, |s: usize| s + 1));
        } else if seen == Some(index)
            && t.starts_with(key)
            && t[key.len()..].trim_start().starts_with('=')
        {
            let col = line.len() - t.len();
            return Some(line_col(text, offset + col));
        }
        offset += line.len();
    }
    None
}

/// Line and column of a key or a table (`controller` is the
/// `[axis.controller]` header) inside the `index`-th `[[axis]]` block: where
/// an error about it points.
pub fn key_position(text: &str, index: usize, key: &str) -> Option<(usize, usize)> {
    locate(text, index, key).or_else(|| {
        let header = format!("[axis.{key}]");
        let mut seen = None;
        let mut offset = 0;
        for line in text.split_inclusive('\n') {
            let t = line.trim_start();
            if t.starts_with("[[axis]]") {
                seen = Some(seen.map_or(0, |s: usize| s + 1));
            } else if seen == Some(index) && t.starts_with(&header) {
                return Some(line_col(text, offset + line.len() - t.len()));
            }
            offset += line.len();
        }
        None
    })
}
