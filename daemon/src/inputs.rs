//! One rule for every file the daemon and the tools read, and for every file
//! they write beside what they read.
//!
//! **Reading** ([`read_text`]): the file is opened with `O_NONBLOCK` (a FIFO
//! opens at once instead of waiting for a writer), checked on the open
//! descriptor to be a regular file (a FIFO, a device such as `/dev/zero`, a
//! socket or a directory is refused with what it is), bounded in size before
//! and while it is read, and decoded as UTF-8. A symlink is followed; a
//! dangling or looping one is an error that says so, never "nothing there"
//! ([`presence`] tells the two apart for callers that treat a missing file
//! as normal). Nothing here can block the start or make SIGTERM wait.
//!
//! **Writing** ([`guard_outputs`]): an output that is the same file as an
//! input (the same inode, or the same path through links), or as another
//! output, is refused with both paths named before anything is written.

use anyhow::{Result, anyhow};
use std::io::Read as _;
use std::path::{Path, PathBuf};

/// Upper bounds on what a file of each kind can reasonably be.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Limit {
    /// A plant or controller file (a few hundred bytes is usual): 1 MiB.
    Small,
    /// A daemon configuration: 1 MiB.
    Config,
    /// A stored controller or a stage report: 4 MiB.
    State,
    /// A step record (CSV): 256 MiB.
    Record,
}

impl Limit {
    /// The bound in bytes.
    pub fn bytes(self) -> u64 {
        match self {
            Limit::Small | Limit::Config => 1 << 20,
            Limit::State => 4 << 20,
            Limit::Record => 256 << 20,
        }
    }

    fn what(self) -> &'static str {
        match self {
            Limit::Small => "a plant or controller file",
            Limit::Config => "a configuration",
            Limit::State => "a stored controller or report",
            Limit::Record => "a step record",
        }
    }
}

/// What is at a path, without following a dangling link into "missing".
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Presence {
    /// Nothing: no file and no link.
    Missing,
    /// Something (a file, a directory, a FIFO, a link to one).
    Present,
    /// A symlink whose target does not exist (or a loop of links).
    Dangling(PathBuf),
}

/// What is at `path`: a dangling symlink is reported as such, never as
/// missing.
pub fn presence(path: &Path) -> Presence {
    match std::fs::symlink_metadata(path) {
        Err(_) => Presence::Missing,
        Ok(m) if m.file_type().is_symlink() => match std::fs::metadata(path) {
            Ok(_) => Presence::Present,
            Err(_) => Presence::Dangling(std::fs::read_link(path).unwrap_or_default()),
        },
        Ok(_) => Presence::Present,
    }
}

/// What a non-regular file is, for an error message.
fn kind_of(ft: std::fs::FileType) -> &'static str {
    use std::os::unix::fs::FileTypeExt as _;
    if ft.is_dir() {
        "a directory"
    } else if ft.is_fifo() {
        "a FIFO"
    } else if ft.is_char_device() {
        "a character device"
    } else if ft.is_block_device() {
        "a block device"
    } else if ft.is_socket() {
        "a socket"
    } else {
        "not a regular file"
    }
}

/// Reads the regular file at `path` as UTF-8 text of at most `limit` bytes,
/// without ever blocking (see the module doc); every refusal is one line
/// naming the path and what is wrong.
pub fn read_text(path: &Path, limit: Limit) -> Result<String> {
    String::from_utf8(read_bytes(path, limit)?)
        .map_err(|e| anyhow!("{} is not UTF-8 text ({e})", path.display()))
}

/// [`read_text`] without the UTF-8 decoding.
fn read_bytes(path: &Path, limit: Limit) -> Result<Vec<u8>> {
    use std::os::unix::fs::OpenOptionsExt as _;
    let shown = path.display();
    let file = std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NONBLOCK | libc::O_NOCTTY)
        .open(path)
        .map_err(|e| match presence(path) {
            Presence::Dangling(to) => anyhow!(
                "{shown} is a dangling symlink (to {}): its target does not exist",
                to.display()
            ),
            _ if e.raw_os_error() == Some(libc::ELOOP) => {
                anyhow!("{shown} is a loop of symlinks")
            }
            _ => anyhow!("cannot read {shown}: {e}"),
        })?;
    let meta = file
        .metadata()
        .map_err(|e| anyhow!("cannot read {shown}: {e}"))?;
    if !meta.is_file() {
        return Err(anyhow!(
            "{shown} is {}, not a regular file: give a file",
            kind_of(meta.file_type())
        ));
    }
    let max = limit.bytes();
    let too_large = |n: u64| {
        anyhow!(
            "{shown} is {n} bytes or more: larger than {} can be ({} MiB)",
            limit.what(),
            max >> 20
        )
    };
    if meta.len() > max {
        return Err(too_large(meta.len()));
    }
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    file.take(max + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| anyhow!("cannot read {shown}: {e}"))?;
    if bytes.len() as u64 > max {
        return Err(too_large(bytes.len() as u64));
    }
    Ok(bytes)
}

/// A file's identity: its device and inode when it exists, else its
/// canonical directory and name (what it will be once written).
#[derive(Debug, Clone, PartialEq, Eq)]
enum Identity {
    Inode(u64, u64),
    Path(PathBuf),
}

fn identity(path: &Path) -> Option<Identity> {
    use std::os::unix::fs::MetadataExt as _;
    if let Ok(m) = std::fs::metadata(path) {
        return Some(Identity::Inode(m.dev(), m.ino()));
    }
    // Not there yet (or a dangling link: writing follows it to its target).
    let target = match std::fs::read_link(path) {
        Ok(to) if to.is_absolute() => to,
        Ok(to) => path.parent().unwrap_or(Path::new(".")).join(to),
        Err(_) => path.to_path_buf(),
    };
    let name = target.file_name()?;
    let dir = match target.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    Some(Identity::Path(std::fs::canonicalize(dir).ok()?.join(name)))
}

/// Refuses outputs that are an input or another output: each pair is
/// `(flag, path)` (`("--save", "x.csv")`), and the error names both.
pub fn guard_outputs(inputs: &[(&str, &Path)], outputs: &[(&str, &Path)]) -> Result<()> {
    let inputs: Vec<_> = inputs
        .iter()
        .filter(|(_, p)| presence(p) == Presence::Present)
        .filter_map(|&(flag, p)| Some((flag, p, identity(p)?)))
        .collect();
    let mut seen: Vec<(&str, &Path, Identity)> = Vec::new();
    for &(flag, out) in outputs {
        let Some(id) = identity(out) else { continue };
        if let Some((in_flag, input, _)) = inputs.iter().find(|(_, _, i)| *i == id) {
            return Err(anyhow!(
                "{flag} {} is the input {in_flag} {}: writing it would destroy what is read; give another path",
                out.display(),
                input.display()
            ));
        }
        if let Some((other_flag, other, _)) = seen.iter().find(|(_, _, i)| *i == id) {
            return Err(anyhow!(
                "{flag} {} is the same file as {other_flag} {}: give each output its own path",
                out.display(),
                other.display()
            ));
        }
        seen.push((flag, out, id));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("fractune-inputs-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).expect("dir");
        d
    }

    fn mkfifo(path: &Path) {
        use std::os::unix::ffi::OsStrExt as _;
        let c = std::ffi::CString::new(path.as_os_str().as_bytes()).expect("path");
        // SAFETY: `c` is a NUL-terminated path that outlives the call; mkfifo
        // reads it and touches no other memory.
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
    }

    /// A FIFO (no writer), `/dev/zero`, a directory and a dangling link are
    /// each refused at once with what they are; a regular file and a link
    /// to one are read.
    #[test]
    fn special_files_are_refused_at_once_and_named() {
        let d = scratch("special");
        let fifo = d.join("fifo");
        mkfifo(&fifo);
        let start = std::time::Instant::now();
        let e = read_text(&fifo, Limit::Config)
            .expect_err("fifo")
            .to_string();
        assert!(e.contains("is a FIFO, not a regular file"), "{e}");
        let e = read_text(Path::new("/dev/zero"), Limit::Record)
            .expect_err("device")
            .to_string();
        assert!(e.contains("a character device"), "{e}");
        let e = read_text(&d, Limit::State).expect_err("dir").to_string();
        assert!(e.contains("is a directory"), "{e}");
        let dangling = d.join("dangling");
        std::os::unix::fs::symlink(d.join("nowhere"), &dangling).expect("link");
        let e = read_text(&dangling, Limit::State)
            .expect_err("dangling")
            .to_string();
        assert!(e.contains("dangling symlink"), "{e}");
        assert_eq!(presence(&dangling), Presence::Dangling(d.join("nowhere")));
        let looped = d.join("loop");
        std::os::unix::fs::symlink(&looped, &looped).expect("loop");
        let e = read_text(&looped, Limit::State)
            .expect_err("loop")
            .to_string();
        assert!(e.contains("symlink"), "{e}");
        assert!(start.elapsed() < std::time::Duration::from_secs(2));
        let file = d.join("f.toml");
        std::fs::write(&file, "k = 1\n").expect("write");
        let link = d.join("link.toml");
        std::os::unix::fs::symlink(&file, &link).expect("link");
        assert_eq!(read_text(&link, Limit::Small).expect("read"), "k = 1\n");
        assert_eq!(presence(&d.join("none")), Presence::Missing);
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn a_file_over_its_limit_is_refused_with_the_limit() {
        let d = scratch("large");
        let big = d.join("big.toml");
        std::fs::write(&big, vec![b'#'; (1 << 20) + 1]).expect("write");
        let e = read_text(&big, Limit::Small).expect_err("big").to_string();
        assert!(
            e.contains("larger than a plant or controller file can be (1 MiB)"),
            "{e}"
        );
        assert!(read_text(&big, Limit::State).is_ok());
        let _ = std::fs::remove_dir_all(&d);
    }

    /// The same file through a link, a `./` path or a hard link is the input;
    /// a new file beside it is not; two outputs on one path are refused.
    #[test]
    fn outputs_never_overwrite_inputs() {
        let d = scratch("guard");
        let input = d.join("x.csv");
        std::fs::write(&input, "t,u,y\n").expect("write");
        let via_link = d.join("alias.csv");
        std::os::unix::fs::symlink(&input, &via_link).expect("link");
        let hard = d.join("hard.csv");
        std::fs::hard_link(&input, &hard).expect("hard link");
        let dotted = d.join(".").join("x.csv");
        for out in [&input, &via_link, &hard, &dotted] {
            let e = guard_outputs(&[("CSV", &input)], &[("--plot", out)])
                .expect_err("same file")
                .to_string();
            assert!(e.contains("--plot") && e.contains("the input CSV"), "{e}");
        }
        let new = d.join("fit.svg");
        guard_outputs(
            &[("CSV", &input)],
            &[("--plot", &new), ("--save", &d.join("m.toml"))],
        )
        .expect("distinct");
        let e = guard_outputs(&[("CSV", &input)], &[("--plot", &new), ("--save", &new)])
            .expect_err("one path twice")
            .to_string();
        assert!(e.contains("same file as --plot"), "{e}");
        // A dangling link as the output writes its target: an input there is caught.
        let to_input = d.join("to-input");
        std::os::unix::fs::symlink(&input, &to_input).expect("link");
        let e = guard_outputs(&[("CSV", &input)], &[("--csv", &to_input)])
            .expect_err("the link's target is the input")
            .to_string();
        assert!(e.contains("--csv") && e.contains("CSV"), "{e}");
        let _ = std::fs::remove_dir_all(&d);
    }
}
