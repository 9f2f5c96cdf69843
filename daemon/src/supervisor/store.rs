//! Applied controllers on disk, per axis under `{state_dir}/axes/{axis}/`:
//!
//! - `applied.json`: the controller running (what a restart loads);
//! - `history/{seq:06}.json`: every change (apply, rollback), append-only;
//! - `stages/{id}/`: each retune's report, samples and plots.
//!
//! Every file is written atomically (temp file, fsync, rename, fsync of the
//! directory), so a crash leaves the old file or the new one, never half of
//! one. A corrupt `applied.json` is kept aside (`applied.json.corrupt-*`),
//! reported, and replaced by the newest readable history entry.

use anyhow::{Context, Result, anyhow};
use fractune_tuning::Controller;
use fractune_tuning::discrete::Section;
use serde::{Deserialize, Serialize};
use std::io::Write as _;
use std::path::{Path, PathBuf};

/// One applied controller, as stored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AppliedController {
    /// Id (the stage it came from; 0: the configured controller).
    pub id: u64,
    /// Wall-clock time of the change (Unix seconds).
    pub applied_unix_s: f64,
    /// `apply`, `rollback` or `validation-rollback`.
    pub event: String,
    /// The continuous controller.
    pub controller: Controller,
    /// Band centre used to discretise it (rad/s).
    pub wc_rad_s: f64,
    /// Sampling period of the sections (s).
    pub ts: f64,
    /// Discretisation method.
    pub method: String,
    /// Sections the loop runs.
    pub sections: Vec<Section>,
    /// FIR taps in parallel.
    #[serde(default)]
    pub fir: Vec<f64>,
}

/// The files of one axis.
#[derive(Debug, Clone)]
pub struct Store {
    dir: PathBuf,
}

/// Writes `bytes` to `path` atomically: temp file, fsync, rename, fsync of the directory.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = path
        .parent()
        .ok_or_else(|| anyhow!("{} has no directory", path.display()))?;
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let mut f =
        std::fs::File::create(&tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
    f.write_all(bytes)
        .and_then(|()| f.sync_all())
        .with_context(|| format!("cannot write {}", tmp.display()))?;
    drop(f);
    std::fs::rename(&tmp, path)
        .with_context(|| format!("cannot rename {} to {}", tmp.display(), path.display()))?;
    std::fs::File::open(dir)
        .and_then(|d| d.sync_all())
        .with_context(|| format!("cannot sync {}", dir.display()))?;
    Ok(())
}

/// An exclusive lock on `{state_dir}/daemon.lock`, held while the returned
/// file lives (released by the kernel when the process ends, even on kill -9).
pub fn lock_state_dir(state_dir: &Path) -> Result<std::fs::File> {
    use std::os::fd::AsRawFd;
    std::fs::create_dir_all(state_dir)
        .with_context(|| format!("cannot create the state dir {}", state_dir.display()))?;
    let path = state_dir.join("daemon.lock");
    let f = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .with_context(|| format!("cannot open {}", path.display()))?;
    // SAFETY: `f` is an open file for the duration of the call; flock only
    // changes the lock state of that descriptor and touches no memory.
    let rc = unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
    if rc != 0 {
        return Err(anyhow!(
            "the state dir {} is in use by another fractune daemon ({} is locked)",
            state_dir.display(),
            path.display()
        ));
    }
    Ok(f)
}

fn unix_now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// What a restart found on disk.
#[derive(Debug)]
pub struct Restored {
    /// The controller to run (none: the configured one).
    pub applied: Option<AppliedController>,
    /// Problems met (corrupt files), each naming the file.
    pub warnings: Vec<String>,
}

impl Store {
    /// The store of `axis` under `state_dir`.
    pub fn new(state_dir: &Path, axis: &str) -> Self {
        Store {
            dir: state_dir.join("axes").join(axis),
        }
    }

    fn applied_path(&self) -> PathBuf {
        self.dir.join("applied.json")
    }

    fn history_dir(&self) -> PathBuf {
        self.dir.join("history")
    }

    /// Directory of stage `id`.
    pub fn stage_dir(&self, id: u64) -> PathBuf {
        self.dir.join("stages").join(id.to_string())
    }

    /// Records a change: a new history entry, then `applied.json`.
    pub fn save(&self, mut a: AppliedController, event: &str) -> Result<AppliedController> {
        a.applied_unix_s = unix_now();
        a.event = event.to_string();
        let text = serde_json::to_vec_pretty(&a)?;
        let seq = self.history().last().map_or(1, |(n, _)| n + 1);
        write_atomic(&self.history_dir().join(format!("{seq:06}.json")), &text)?;
        write_atomic(&self.applied_path(), &text)?;
        Ok(a)
    }

    /// History entries `(seq, path)`, oldest first.
    fn history(&self) -> Vec<(u64, PathBuf)> {
        let mut v: Vec<(u64, PathBuf)> = std::fs::read_dir(self.history_dir())
            .into_iter()
            .flatten()
            .flatten()
            .filter_map(|e| {
                let p = e.path();
                let seq = p.file_stem()?.to_str()?.parse().ok()?;
                (p.extension()? == "json").then_some((seq, p))
            })
            .collect();
        v.sort();
        v
    }

    fn read(path: &Path) -> Result<AppliedController> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        serde_json::from_str(&text).with_context(|| format!("{} is corrupt", path.display()))
    }

    /// Moves a corrupt or unverifiable file aside (`NAME.corrupt-UNIX`),
    /// noting what happened in `warnings`.
    fn set_aside(path: &Path, warnings: &mut Vec<String>) {
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let aside = path.with_file_name(format!("{name}.corrupt-{}", unix_now() as u64));
        match std::fs::rename(path, &aside) {
            Ok(()) => warnings.push(format!("kept it as {}", aside.display())),
            Err(e) => warnings.push(format!("cannot move it aside: {e}")),
        }
    }

    /// Reads `path` and checks it with `verify` (the sections against the
    /// controller they claim to discretise).
    fn read_checked(
        path: &Path,
        verify: &dyn Fn(&AppliedController) -> std::result::Result<(), String>,
    ) -> Result<AppliedController> {
        let a = Self::read(path)?;
        verify(&a).map_err(|e| anyhow!("{} does not check out: {e}", path.display()))?;
        Ok(a)
    }

    /// The controller to run after a restart: `applied.json`, or, if it is
    /// corrupt or fails `verify`, the newest history entry that reads and
    /// verifies. Every corrupt or unverifiable file is moved aside (kept,
    /// never deleted) and named in the warnings.
    pub fn restore(
        &self,
        verify: &dyn Fn(&AppliedController) -> std::result::Result<(), String>,
    ) -> Restored {
        let mut warnings = Vec::new();
        let path = self.applied_path();
        if !path.exists() {
            return Restored {
                applied: None,
                warnings,
            };
        }
        match Self::read_checked(&path, verify) {
            Ok(a) => {
                return Restored {
                    applied: Some(a),
                    warnings,
                };
            }
            Err(e) => warnings.push(format!("{e:#}")),
        }
        Self::set_aside(&path, &mut warnings);
        for (_, entry) in self.history().into_iter().rev() {
            match Self::read_checked(&entry, verify) {
                Ok(a) => {
                    warnings.push(format!("using the last good one, {}", entry.display()));
                    if let Ok(text) = serde_json::to_vec_pretty(&a)
                        && let Err(e) = write_atomic(&path, &text)
                    {
                        warnings.push(format!("cannot rewrite {}: {e:#}", path.display()));
                    }
                    return Restored {
                        applied: Some(a),
                        warnings,
                    };
                }
                Err(e) => {
                    warnings.push(format!("{e:#}"));
                    Self::set_aside(&entry, &mut warnings);
                }
            }
        }
        warnings.push("no readable history: using the configured controller".into());
        Restored {
            applied: None,
            warnings,
        }
    }

    /// The rollback target after a restart, as the loop had it: when the
    /// newest change was an apply, the controller that ran before it (`None`
    /// inside means the configured one); after a rollback, nothing.
    pub fn rollback_target(&self) -> Option<Option<AppliedController>> {
        let h = self.history();
        let (_, newest) = h.last()?;
        if Self::read(newest).ok()?.event != "apply" {
            return None;
        }
        Some(
            h.len()
                .checked_sub(2)
                .and_then(|i| Self::read(&h[i].1).ok()),
        )
    }

    /// Removes the oldest stage directories so that at most `keep` remain,
    /// never one whose id is in `protect`; returns how many were removed.
    pub fn prune_stages(&self, keep: usize, protect: &[u64]) -> usize {
        let root = self.dir.join("stages");
        let mut ids: Vec<u64> = std::fs::read_dir(&root)
            .into_iter()
            .flatten()
            .flatten()
            .filter_map(|e| e.file_name().to_str()?.parse::<u64>().ok())
            .collect();
        ids.sort_unstable();
        let excess = ids.len().saturating_sub(keep);
        ids.into_iter()
            .filter(|id| !protect.contains(id))
            .take(excess)
            .filter(|id| std::fs::remove_dir_all(root.join(id.to_string())).is_ok())
            .count()
    }

    /// The next free stage id (1 + the largest used by stages or history).
    pub fn next_id(&self) -> u64 {
        let stages = std::fs::read_dir(self.dir.join("stages"))
            .into_iter()
            .flatten()
            .flatten()
            .filter_map(|e| e.file_name().to_str()?.parse::<u64>().ok());
        let applied = self
            .history()
            .into_iter()
            .filter_map(|(_, p)| Self::read(&p).ok().map(|a| a.id));
        stages.chain(applied).max().unwrap_or(0) + 1
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(id: u64) -> AppliedController {
        AppliedController {
            id,
            applied_unix_s: 0.0,
            event: String::new(),
            controller: Controller::FoPi {
                kp: 1.0,
                ki: 2.0,
                lambda: 1.0,
            },
            wc_rad_s: 1.0,
            ts: 0.001,
            method: "tustin".into(),
            sections: vec![Section {
                b: [1.0, -0.5, 0.0],
                a: [-1.0, 0.0],
            }],
            fir: vec![],
        }
    }

    fn temp_dir(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("fractune-store-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    fn ok(_: &AppliedController) -> std::result::Result<(), String> {
        Ok(())
    }

    #[test]
    fn old_stages_are_pruned_but_protected_ones_kept() {
        let root = temp_dir("prune");
        let store = Store::new(&root, "x");
        for id in 1..=6 {
            std::fs::create_dir_all(store.stage_dir(id)).expect("dir");
        }
        assert_eq!(store.prune_stages(3, &[2]), 3);
        let mut left: Vec<u64> = std::fs::read_dir(root.join("axes/x/stages"))
            .expect("dir")
            .flatten()
            .filter_map(|e| e.file_name().to_str()?.parse().ok())
            .collect();
        left.sort_unstable();
        assert_eq!(left, vec![2, 5, 6]);
        assert_eq!(store.next_id(), 7);
        let _ = std::fs::remove_dir_all(&root);
    }

    #[test]
    fn saves_restores_and_survives_a_corrupt_file() {
        let root = temp_dir("corrupt");
        let store = Store::new(&root, "x");
        assert!(store.restore(&ok).applied.is_none());
        store.save(sample(3), "apply").expect("save");
        store.save(sample(5), "apply").expect("save");
        let r = store.restore(&ok);
        assert_eq!(r.applied.as_ref().map(|a| a.id), Some(5));
        assert!(r.warnings.is_empty());
        assert_eq!(store.next_id(), 6);
        // Corrupt the current file: the newest history entry (id 5) is used and
        // the corrupt file is kept aside.
        std::fs::write(root.join("axes/x/applied.json"), "{ half a file").expect("write");
        let r = store.restore(&ok);
        assert_eq!(r.applied.as_ref().map(|a| a.id), Some(5));
        assert!(
            r.warnings[0].contains("applied.json is corrupt"),
            "{:?}",
            r.warnings
        );
        let kept = std::fs::read_dir(root.join("axes/x"))
            .expect("dir")
            .flatten()
            .any(|e| {
                e.file_name()
                    .to_string_lossy()
                    .starts_with("applied.json.corrupt-")
            });
        assert!(kept);
        // And applied.json is good again.
        assert!(store.restore(&ok).warnings.is_empty());
        // A corrupt newest history entry falls back to the one before.
        std::fs::write(root.join("axes/x/applied.json"), "x").expect("write");
        std::fs::write(root.join("axes/x/history/000002.json"), "y").expect("write");
        assert_eq!(store.restore(&ok).applied.map(|a| a.id), Some(3));
        let _ = std::fs::remove_dir_all(&root);
    }

    /// Valid JSON whose sections do not match its controller (tampered) is
    /// refused like a corrupt file: set aside, the last entry that checks
    /// out is used, and a tampered history entry is set aside too.
    #[test]
    fn unverifiable_files_are_set_aside() {
        let root = temp_dir("tampered");
        let store = Store::new(&root, "x");
        store.save(sample(3), "apply").expect("save");
        store.save(sample(5), "apply").expect("save");
        let verify = |a: &AppliedController| {
            if a.id == 5 {
                Err("sections do not match".to_string())
            } else {
                Ok(())
            }
        };
        let r = store.restore(&verify);
        assert_eq!(
            r.applied.as_ref().map(|a| a.id),
            Some(3),
            "{:?}",
            r.warnings
        );
        assert!(r.warnings[0].contains("does not check out: sections do not match"));
        let names: Vec<String> = std::fs::read_dir(root.join("axes/x/history"))
            .expect("dir")
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect();
        assert!(
            names.iter().any(|n| n.starts_with("000002.json.corrupt-")),
            "{names:?}"
        );
        assert!(!names.iter().any(|n| n == "000002.json"), "{names:?}");
        let _ = std::fs::remove_dir_all(&root);
    }
}
