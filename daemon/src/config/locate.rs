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

/// The lines of the `index`-th `[[axis]]` block, each with its byte offset.
fn axis_block(text: &str, index: usize) -> impl Iterator<Item = (usize, &str)> {
    let mut seen: Option<usize> = None;
    let mut offset = 0;
    text.split_inclusive('\n').filter_map(move |line| {
        let at = offset;
        offset += line.len();
        if line.trim_start().starts_with("[[axis]]") {
            seen = Some(seen.map_or(0, |s| s + 1));
            return None;
        }
        (seen == Some(index)).then_some((at, line))
    })
}

/// Line and column of `key =` inside the `index`-th `[[axis]]` block.
pub(super) fn locate(text: &str, index: usize, key: &str) -> Option<(usize, usize)> {
    // `drive.plant` is `plant = …` under `[axis.drive]`.
    let key = key.rsplit('.').next().unwrap_or(key);
    axis_block(text, index).find_map(|(at, line)| {
        let t = line.trim_start();
        (t.starts_with(key) && t[key.len()..].trim_start().starts_with('='))
            .then(|| line_col(text, at + line.len() - t.len()))
    })
}

/// Line and column of a key or a table (`controller` is the
/// `[axis.controller]` header) inside the `index`-th `[[axis]]` block: where
/// an error about it points.
pub fn key_position(text: &str, index: usize, key: &str) -> Option<(usize, usize)> {
    locate(text, index, key).or_else(|| {
        let header = format!("[axis.{key}]");
        axis_block(text, index).find_map(|(at, line)| {
            let t = line.trim_start();
            t.starts_with(&header)
                .then(|| line_col(text, at + line.len() - t.len()))
        })
    })
}
