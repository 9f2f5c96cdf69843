//! Applied controllers on disk, per axis under `{state_dir}/axes/{axis}/`:
//!
//! - `applied.json`: the controller running (what a restart loads);
//! - `history/{seq:06}.json`: every change (apply, rollback), append-only;
//! - `stages/{id}/`: each retune's report, samples and plots.
//!
//! Every file is written atomically (temp file, fsync, rename, fsync of the
//! directory), so a crash leaves the old file or the new one, never half of
//! one. Each stored controller records what it was checked for
//! ([`CheckedFor`]: axis, drive, rate, model, verdict). On a restart every
//! candidate goes through the caller's admission (the door); one that cannot
//! be read (corrupt, a FIFO, a dangling link) is kept aside as
//! `NAME.corrupt-UNIX`, one that reads but is refused as `NAME.refused-UNIX`,
//! each with a `.why` file beside it, and the newest history entry that is
//! admitted runs instead. Files are read by the one rule of
//! [`crate::inputs`]: nothing here blocks or reads without end.

use anyhow::{Context, Result, anyhow};
use fractune_tuning::Controller;
use fractune_tuning::discrete::Section;
use serde::{Deserialize, Serialize};
use std::io::Write as _;
use std::path::{Path, PathBuf};

/// What put a controller in place, as `applied.json` and the history record it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ControllerEvent {
    /// The configured controller (id 0, never stored by an event).
    Config,
    /// An apply of a staged design.
    Apply,
    /// A rollback asked for.
    Rollback,
    /// A rollback by the validation window.
    ValidationRollback,
}

impl ControllerEvent {
    /// Its name in files and logs.
    pub fn name(self) -> &'static str {
        match self {
            ControllerEvent::Config => "config",
            ControllerEvent::Apply => "apply",
            ControllerEvent::Rollback => "rollback",
            ControllerEvent::ValidationRollback => "validation-rollback",
        }
    }
}

impl std::fmt::Display for ControllerEvent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// One applied controller, as stored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AppliedController {
    /// Id (the stage it came from; 0: the configured controller).
    pub id: u64,
    /// Wall-clock time of the change (Unix seconds).
    pub applied_unix_s: f64,
    /// What put it there.
    pub event: ControllerEvent,
    /// The continuous controller.
    pub controller: Controller,
    /// Band centre used to discretise it (rad/s).
    pub wc_rad_s: f64,
    /// Sampling period of the sections (s).
    pub ts: f64,
    /// Discretisation method (files of earlier releases carry its Rust
    /// name, `RefinedOustaloup`, read as the same method).
    pub method: fractune_tuning::discrete::Method,
    /// Sections the loop runs.
    pub sections: Vec<Section>,
    /// FIR taps in parallel.
    #[serde(default)]
    pub fir: Vec<f64>,
    /// What it was checked for: absent in the files of releases before the
    /// door (those are re-checked on restore and rewritten with it once).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub checked_for: Option<CheckedFor>,
}

/// What a stored controller was checked for: a restore compares every field
/// with the running config and sets a file aside that was checked for
/// another axis, drive, rate or model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CheckedFor {
    /// The axis's name.
    pub axis: String,
    /// The drive (`DriveConfig::identity`: `sim`, `canopen can0 node 5`, …).
    pub drive: String,
    /// The loop rate (Hz).
    pub rate_hz: f64,
    /// The model it was checked on (none: the axis had none).
    pub model: Option<ModelRecord>,
    /// The door's verdict, in words (`passed the gate on the simulated plant`).
    pub verdict: String,
}

/// The model a stored controller was checked on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelRecord {
    /// `simulated plant`, `configured model` or `identified model`.
    pub source: String,
    /// [`fingerprint`] of its plant.
    pub fingerprint: String,
    /// The plant itself, for an identified model (the axis has none of its
    /// own to re-check the controller on after a restart).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spec: Option<fractune_tuning::PlantSpec>,
}

/// A short fingerprint of a plant (FNV-1a 64 of its plant-file form): equal
/// for the same model, different for any change of a coefficient.
pub fn fingerprint(plant: &fractune_tuning::Plant) -> String {
    let text = serde_json::to_string(plant.spec()).unwrap_or_default();
    let hash = text.bytes().fold(0xcbf2_9ce4_8422_2325_u64, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    });
    format!("{hash:016x}")
}

/// The largest stage id: ids are decimal directory names, and one past this
/// is refused rather than wrapped (id 0 is the configured controller).
pub const MAX_STAGE_ID: u64 = 999_999_999;

/// Why a stored file was not used: unreadable (corrupt, not a regular file,
/// a dangling link) or read and refused (another axis, failing the gate).
#[derive(Debug, Clone, PartialEq)]
pub enum SetAside {
    /// It cannot be read as a stored controller.
    Corrupt(String),
    /// It reads, but may not run here.
    Refused(String),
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
    // O_NONBLOCK: a FIFO put there opens at once (or fails) instead of
    // waiting for a reader; anything but a regular file is refused.
    let f = {
        use std::os::unix::fs::OpenOptionsExt as _;
        std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .custom_flags(libc::O_NONBLOCK | libc::O_NOCTTY)
            .open(&path)
            .with_context(|| format!("cannot open {}", path.display()))?
    };
    if !f.metadata().is_ok_and(|m| m.is_file()) {
        return Err(anyhow!(
            "{} is not a regular file: remove it (the daemon's lock file)",
            path.display()
        ));
    }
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

fn why_text(why: &SetAside) -> String {
    match why {
        SetAside::Corrupt(r) | SetAside::Refused(r) => r.clone(),
    }
}

/// What a restart found on disk.
#[derive(Debug)]
pub struct Restored<T> {
    /// The controller to run and what its admission returned (none: the
    /// configured one).
    pub applied: Option<(AppliedController, T)>,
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
    pub fn save(
        &self,
        mut a: AppliedController,
        event: ControllerEvent,
    ) -> Result<AppliedController> {
        a.applied_unix_s = unix_now();
        a.event = event;
        let text = serde_json::to_vec_pretty(&a)?;
        let seq = match self.history().last() {
            None => 1,
            Some((n, _)) => n
                .checked_add(1)
                .ok_or_else(|| anyhow!("the history's sequence number {n} cannot grow"))?,
        };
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

    /// Reads a stored controller (a FIFO, a device, a dangling link or a
    /// huge file is refused at once, see [`crate::inputs`]).
    fn read(path: &Path) -> Result<AppliedController> {
        let text = crate::inputs::read_text(path, crate::inputs::Limit::State)?;
        serde_json::from_str(&text).with_context(|| format!("{} is corrupt", path.display()))
    }

    /// Moves a file that was not used aside (`NAME.corrupt-UNIX` or
    /// `NAME.refused-UNIX`, with the reason in `… .why` beside it), noting
    /// what happened in `warnings`.
    fn set_aside(path: &Path, why: &SetAside, warnings: &mut Vec<String>) {
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let (tag, reason) = match why {
            SetAside::Corrupt(r) => ("corrupt", r),
            SetAside::Refused(r) => ("refused", r),
        };
        let aside = path.with_file_name(format!("{name}.{tag}-{}", unix_now() as u64));
        match std::fs::rename(path, &aside) {
            Ok(()) => {
                let why_file = aside.with_file_name(format!(
                    "{}.why",
                    aside
                        .file_name()
                        .map(|n| n.to_string_lossy())
                        .unwrap_or_default()
                ));
                let _ = write_atomic(&why_file, format!("{reason}\n").as_bytes());
                warnings.push(format!("kept it as {}", aside.display()));
            }
            Err(e) => warnings.push(format!("cannot move it aside: {e}")),
        }
    }

    /// Reads `path` and passes it through `admit`.
    fn read_admitted<T>(
        path: &Path,
        admit: &dyn Fn(&AppliedController) -> std::result::Result<T, SetAside>,
    ) -> std::result::Result<(AppliedController, T), SetAside> {
        let a = Self::read(path).map_err(|e| SetAside::Corrupt(format!("{e:#}")))?;
        let t = admit(&a).map_err(|why| match why {
            SetAside::Corrupt(e) => {
                SetAside::Corrupt(format!("{} does not check out: {e}", path.display()))
            }
            SetAside::Refused(e) => SetAside::Refused(format!("{} {e}", path.display())),
        })?;
        Ok((a, t))
    }

    /// The controller to run after a restart: `applied.json`, or, if it
    /// cannot be read or `admit` refuses it, the newest history entry that
    /// reads and is admitted (then written back as `applied.json`). Every
    /// file not used is moved aside (kept, never deleted) with its reason,
    /// and named in the warnings; a dangling link is such a file, not
    /// "nothing there".
    pub fn restore<T>(
        &self,
        admit: &dyn Fn(&AppliedController) -> std::result::Result<T, SetAside>,
    ) -> Restored<T> {
        let mut warnings = Vec::new();
        let path = self.applied_path();
        if crate::inputs::presence(&path) == crate::inputs::Presence::Missing {
            return Restored {
                applied: None,
                warnings,
            };
        }
        match Self::read_admitted(&path, admit) {
            Ok(a) => {
                return Restored {
                    applied: Some(a),
                    warnings,
                };
            }
            Err(why) => {
                warnings.push(why_text(&why));
                Self::set_aside(&path, &why, &mut warnings);
            }
        }
        for (_, entry) in self.history().into_iter().rev() {
            match Self::read_admitted(&entry, admit) {
                Ok(a) => {
                    warnings.push(format!("using the last good one, {}", entry.display()));
                    if let Ok(text) = serde_json::to_vec_pretty(&a.0)
                        && let Err(e) = write_atomic(&path, &text)
                    {
                        warnings.push(format!("cannot rewrite {}: {e:#}", path.display()));
                    }
                    return Restored {
                        applied: Some(a),
                        warnings,
                    };
                }
                Err(why) => {
                    warnings.push(why_text(&why));
                    Self::set_aside(&entry, &why, &mut warnings);
                }
            }
        }
        warnings.push("no usable history: running the configured controller".into());
        Restored {
            applied: None,
            warnings,
        }
    }

    /// Rewrites `applied.json` with `a` (a file of an earlier release,
    /// migrated once with what it was checked for).
    pub fn rewrite_applied(&self, a: &AppliedController) -> Result<()> {
        write_atomic(&self.applied_path(), &serde_json::to_vec_pretty(a)?)
    }

    /// The rollback target after a restart, as the loop had it: when the
    /// newest change was an apply, the controller that ran before it (`None`
    /// inside means the configured one); after a rollback, nothing.
    pub fn rollback_target(&self) -> Option<Option<AppliedController>> {
        let h = self.history();
        let (_, newest) = h.last()?;
        if Self::read(newest).ok()?.event != ControllerEvent::Apply {
            return None;
        }
        h.len()
            .checked_sub(2)
            .map(|i| Self::read(&h[i].1).ok())
            .or(Some(None))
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

    /// The next free stage id (1 + the largest used by stages or history),
    /// and the ids found beyond [`MAX_STAGE_ID`] (not ours: ignored, never
    /// wrapped to 0). `None` when every id up to the maximum is used.
    pub fn next_id(&self) -> (Option<u64>, Vec<u64>) {
        let stages = std::fs::read_dir(self.dir.join("stages"))
            .into_iter()
            .flatten()
            .flatten()
            .filter_map(|e| e.file_name().to_str()?.parse::<u64>().ok());
        let applied = self
            .history()
            .into_iter()
            .filter_map(|(_, p)| Self::read(&p).ok().map(|a| a.id));
        let (ours, beyond): (Vec<u64>, Vec<u64>) =
            stages.chain(applied).partition(|&id| id <= MAX_STAGE_ID);
        let next = ours.into_iter().max().unwrap_or(0) + 1;
        ((next <= MAX_STAGE_ID).then_some(next), beyond)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(id: u64) -> AppliedController {
        AppliedController {
            id,
            applied_unix_s: 0.0,
            event: ControllerEvent::Apply,
            controller: Controller::FoPi {
                kp: 1.0,
                ki: 2.0,
                lambda: 1.0,
            },
            wc_rad_s: 1.0,
            ts: 0.001,
            method: fractune_tuning::discrete::Method::Oustaloup,
            sections: vec![Section {
                b: [1.0, -0.5, 0.0],
                a: [-1.0, 0.0],
            }],
            fir: vec![],
            checked_for: None,
        }
    }

    fn temp_dir(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("fractune-store-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    fn ok(_: &AppliedController) -> std::result::Result<(), SetAside> {
        Ok(())
    }

    /// `applied.json` as the previous release wrote it (the method under its
    /// Rust name, the event as a string) loads with typed fields, and what
    /// this release writes reads back equal, with the method in kebab case.
    #[test]
    fn applied_files_of_the_previous_release_load_and_new_ones_round_trip() {
        use fractune_tuning::discrete::Method;
        for (text, method) in [
            (
                include_str!("../../../tests/fuzz/seeds/applied_json/vtol.json"),
                Method::RefinedOustaloup,
            ),
            (
                include_str!("../../../tests/fuzz/seeds/applied_json/servo.json"),
                Method::Nrtf,
            ),
        ] {
            let a: AppliedController =
                serde_json::from_str(text).expect("a file of the previous release");
            assert_eq!((a.method, a.event), (method, ControllerEvent::Apply));
            let written = serde_json::to_string(&a).expect("serialise");
            assert!(written.contains(&format!(
                    "\"method\":\"{}\"",
                    serde_json::to_value(method)
                        .expect("m")
                        .as_str()
                        .expect("str")
                )));
            assert_eq!(
                serde_json::from_str::<AppliedController>(&written).expect("reads back"),
                a
            );
        }
        let bad = include_str!("../../../tests/fuzz/seeds/applied_json/vtol.json")
            .replace("\"apply\"", "\"applied\"");
        let e = serde_json::from_str::<AppliedController>(&bad).expect_err("an unknown event");
        assert!(e.to_string().contains("unknown variant `applied`"), "{e}");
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
        assert_eq!(store.next_id().0, Some(7));
        let _ = std::fs::remove_dir_all(&root);
    }

    #[test]
    fn saves_restores_and_survives_a_corrupt_file() {
        let root = temp_dir("corrupt");
        let store = Store::new(&root, "x");
        assert!(store.restore(&ok).applied.is_none());
        store.save(sample(3), ControllerEvent::Apply).expect("save");
        store.save(sample(5), ControllerEvent::Apply).expect("save");
        let r = store.restore(&ok);
        assert_eq!(r.applied.as_ref().map(|(a, _)| a.id), Some(5));
        assert!(r.warnings.is_empty());
        assert_eq!(store.next_id().0, Some(6));
        // Corrupt the current file: the newest history entry (id 5) is used and
        // the corrupt file is kept aside.
        std::fs::write(root.join("axes/x/applied.json"), "{ half a file").expect("write");
        let r = store.restore(&ok);
        assert_eq!(r.applied.as_ref().map(|(a, _)| a.id), Some(5));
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
        assert_eq!(store.restore(&ok).applied.map(|(a, _)| a.id), Some(3));
        let _ = std::fs::remove_dir_all(&root);
    }

    /// Valid JSON whose sections do not match its controller (tampered) is
    /// refused like a corrupt file: set aside, the last entry that checks
    /// out is used, and a tampered history entry is set aside too.
    #[test]
    fn unverifiable_files_are_set_aside() {
        let root = temp_dir("tampered");
        let store = Store::new(&root, "x");
        store.save(sample(3), ControllerEvent::Apply).expect("save");
        store.save(sample(5), ControllerEvent::Apply).expect("save");
        let verify = |a: &AppliedController| {
            if a.id == 5 {
                Err(SetAside::Corrupt("sections do not match".to_string()))
            } else {
                Ok(())
            }
        };
        let r = store.restore(&verify);
        assert_eq!(
            r.applied.as_ref().map(|(a, _)| a.id),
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

    /// A FIFO or a dangling link at applied.json is set aside like a corrupt
    /// file (with its reason beside it) and the history's newest entry runs;
    /// nothing blocks.
    #[test]
    fn a_fifo_or_a_dangling_link_is_set_aside_without_blocking() {
        for special in ["fifo", "dangling"] {
            let root = temp_dir(special);
            let store = Store::new(&root, "x");
            store.save(sample(3), ControllerEvent::Apply).expect("save");
            let applied = root.join("axes/x/applied.json");
            std::fs::remove_file(&applied).expect("rm");
            if special == "fifo" {
                let ok = std::process::Command::new("mkfifo")
                    .arg(&applied)
                    .status()
                    .expect("mkfifo")
                    .success();
                assert!(ok);
            } else {
                std::os::unix::fs::symlink(root.join("nowhere"), &applied).expect("link");
            }
            let started = std::time::Instant::now();
            let r = store.restore(&ok);
            assert!(started.elapsed() < std::time::Duration::from_secs(2));
            assert_eq!(r.applied.map(|(a, _)| a.id), Some(3), "{:?}", r.warnings);
            let says = if special == "fifo" {
                "FIFO"
            } else {
                "dangling"
            };
            assert!(r.warnings[0].contains(says), "{:?}", r.warnings);
            let names: Vec<String> = std::fs::read_dir(root.join("axes/x"))
                .expect("dir")
                .flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect();
            assert!(
                names
                    .iter()
                    .any(|n| n.starts_with("applied.json.corrupt-") && n.ends_with(".why")),
                "{names:?}"
            );
            let _ = std::fs::remove_dir_all(&root);
        }
    }

    /// An id past the maximum is ignored, never wrapped to 0; a full range
    /// gives no next id.
    #[test]
    fn stage_ids_past_the_maximum_are_never_wrapped() {
        let root = temp_dir("ids");
        let store = Store::new(&root, "x");
        std::fs::create_dir_all(store.stage_dir(u64::MAX)).expect("dir");
        std::fs::create_dir_all(store.stage_dir(4)).expect("dir");
        assert_eq!(store.next_id(), (Some(5), vec![u64::MAX]));
        std::fs::create_dir_all(store.stage_dir(MAX_STAGE_ID)).expect("dir");
        assert_eq!(store.next_id().0, None);
        let _ = std::fs::remove_dir_all(&root);
    }
}
