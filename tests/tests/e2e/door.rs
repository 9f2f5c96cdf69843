//! The door: every controller that drives an axis passed that axis's gate
//! (or is marked unchecked by an explicit key), and every file the daemon
//! and the tools read is checked before it is trusted. Each test restarts or
//! runs the real binary and asserts what runs and what it says.

use super::*;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

const VTOL_FOPI: (f64, f64, f64) = (0.0025225, 38.3949, 0.932);

fn fo_pi_toml(kp: f64, ki: f64, lambda: f64) -> String {
    format!("kind = \"fo-pi\"\nkp = {kp}\nki = {ki}\nlambda = {lambda}\n")
}

/// A stored controller as the daemon writes it: `controller` (TOML keys)
/// discretised by `fractune discretize --method auto` at `ts` about `wc`,
/// with `checked_for` (none: a file of the release before the door).
fn stored(dir: &Path, id: u64, controller: &str, ts: f64, wc: f64, checked_for: Value) -> Value {
    let file = dir.join(format!("c{id}-{}.toml", std::process::id()));
    std::fs::write(&file, controller).expect("write");
    let d = run_json(&[
        "discretize",
        "--controller",
        file.to_str().expect("utf8"),
        "--ts",
        &ts.to_string(),
        "--wc",
        &wc.to_string(),
        "--method",
        "auto",
        "--json",
    ]);
    let sections: Vec<Value> = d["sos"]
        .as_array()
        .expect("sos")
        .iter()
        .map(|r| {
            json_of(&format!(
                "{{\"b\": [{}, {}, {}], \"a\": [{}, {}]}}",
                r[0], r[1], r[2], r[3], r[4]
            ))
        })
        .collect();
    let mut controller_json = serde_json::Map::new();
    for line in controller.lines() {
        let (k, v) = line.split_once(" = ").expect("key = value");
        controller_json.insert(k.to_string(), json_of(v));
    }
    let mut v = json_of(&format!(
        "{{\"id\": {id}, \"applied_unix_s\": 0.0, \"event\": \"apply\", \"wc_rad_s\": {wc}, \"ts\": {ts}, \"method\": \"{}\", \"fir\": []}}",
        d["method"].as_str().unwrap_or("tustin")
    ));
    v["controller"] = Value::Object(controller_json);
    v["sections"] = Value::Array(sections);
    if !checked_for.is_null() {
        v["checked_for"] = checked_for;
    }
    v
}

/// A shipped config's text (`configs/NAME`).
fn shipped(name: &str) -> String {
    std::fs::read_to_string(workspace_root().join("configs").join(name)).expect("read")
}

/// `text` with its first axis appended again under another name (`twin…`):
/// the same drive twice.
fn with_a_twin_axis(text: &str) -> String {
    let axis_start = text.find("[[axis]]").expect("an axis");
    let second = text[axis_start..].replacen("name = \"", "name = \"twin", 1);
    format!("{text}\n{second}")
}

fn json_of(text: &str) -> Value {
    serde_json::from_str(text).expect("json")
}

/// A daemon on sim.toml restarted over a VTOL `applied.json` of the release
/// before the door (#`id`, the paper's FO-PI, no `checked_for`): the file's
/// path, the VTOL's status, the log and the config with its prefix.
fn restart_over_a_legacy_vtol_file(id: u64) -> (PathBuf, Value, String, (String, String)) {
    let (cfg, prefix, state) = sim();
    let dir = state.parent().expect("dir").to_path_buf();
    let (kp, ki, l) = VTOL_FOPI;
    let legacy = stored(
        &dir,
        id,
        &fo_pi_toml(kp, ki, l),
        1.0 / 153.846,
        0.4,
        Value::Null,
    );
    let path = axis_dir(&state, "vtol").join("applied.json");
    write_json(&path, &legacy);
    let (_, vtol, log) = start_and_read(&cfg, &prefix);
    (path, vtol, log, (cfg, prefix))
}

/// What the VTOL axis of sim.toml is, as the daemon records it in a stored
/// controller: a file of the earlier release is migrated by a real restart
/// and its `checked_for` read back.
fn checked_for_vtol() -> Value {
    static ONCE: std::sync::OnceLock<Value> = std::sync::OnceLock::new();
    ONCE.get_or_init(|| {
        let (path, vtol, log, _) = restart_over_a_legacy_vtol_file(1);
        assert_eq!(vtol["active_id"], 1, "{log}");
        let bound: Value = json_of(&std::fs::read_to_string(&path).expect("read"));
        assert_eq!(bound["checked_for"]["axis"], "vtol", "{bound}");
        bound["checked_for"].clone()
    })
    .clone()
}

fn axis_dir(state: &Path, axis: &str) -> PathBuf {
    state.join("axes").join(axis)
}

fn write_json(path: &Path, v: &Value) {
    std::fs::create_dir_all(path.parent().expect("dir")).expect("mkdir");
    std::fs::write(path, serde_json::to_string_pretty(v).expect("json")).expect("write");
}

/// The names in `dir` that start with `prefix`.
fn names_in(dir: &Path, prefix: &str) -> Vec<String> {
    std::fs::read_dir(dir)
        .map(|it| {
            it.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with(prefix))
                .collect()
        })
        .unwrap_or_default()
}

/// sim.toml in a fresh dir: (config, prefix, state dir).
fn sim() -> (String, String, PathBuf) {
    // One IPC prefix per daemon: the tests run in parallel.
    static NEXT: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let (cfg, prefix) = sim_config(&format!("door{n}"));
    let state = Path::new(&cfg).parent().expect("dir").join("state");
    (cfg, prefix, state)
}

/// Runs the daemon until READY, returns each axis's status and the log.
fn start_and_read(cfg: &str, prefix: &str) -> (Value, Value, String) {
    let d = spawn_daemon_ready(cfg);
    let servo = axis_status(prefix, "servo");
    let vtol = axis_status(prefix, "vtol");
    let (status, log) = stop(d, "-TERM");
    assert!(status.success(), "{log}");
    (servo, vtol, log)
}

/// Case 1: the VTOL's controller copied over the servo's applied.json —
/// bound to the VTOL, or as a file of the earlier release — never runs on the
/// servo: it is set aside with the field (or the gate's figure) named and the
/// configured controller runs, checked.
#[test]
fn a_controller_file_of_another_axis_is_set_aside_on_restart() {
    for bound in [true, false] {
        let (cfg, prefix, state) = sim();
        let dir = state.parent().expect("dir").to_path_buf();
        let (kp, ki, l) = VTOL_FOPI;
        let tag = if bound {
            checked_for_vtol()
        } else {
            Value::Null
        };
        let file = stored(&dir, 4, &fo_pi_toml(kp, ki, l), 0.0065, 0.4, tag);
        write_json(&axis_dir(&state, "servo").join("applied.json"), &file);
        let (servo, vtol, log) = start_and_read(&cfg, &prefix);
        assert_eq!(servo["active_id"], 0, "{servo}\n{log}");
        assert_eq!(servo["checked"], "passed", "{servo}");
        assert_eq!(vtol["active_id"], 0, "{vtol}");
        let expected = if bound {
            "was checked for axis vtol at 153.846 Hz with the simulated plant"
        } else {
            "fails the gate on the simulated plant"
        };
        assert!(log.contains(expected), "{expected}: {log}");
        if bound {
            assert!(
                log.contains(", this is servo at 1000 Hz with the simulated plant"),
                "{log}"
            );
        } else {
            assert!(log.contains("unstable (2 RHP poles)"), "{log}");
        }
        let message = servo["message"].as_str().unwrap_or_default();
        assert!(message.contains("applied.json"), "{message}");
        let aside = names_in(&axis_dir(&state, "servo"), "applied.json.refused-");
        assert_eq!(aside.len(), 2, "the file and its .why: {aside:?}");
        let why_name = aside
            .iter()
            .find(|n| n.ends_with(".why"))
            .expect("a .why file");
        let why = std::fs::read_to_string(axis_dir(&state, "servo").join(why_name)).expect("why");
        assert!(why.contains(expected), "{why}");
    }
}

/// Restarts the daemon on sim.toml with the VTOL's `applied.json` replaced
/// by `tampered` (a history of one good entry #1 then it, #2), and returns
/// the VTOL's status.
fn restart_with_tampered_vtol(tampered: Value) -> (Value, String, PathBuf) {
    let (cfg, prefix, state) = sim();
    let dir = state.parent().expect("dir").to_path_buf();
    let (kp, ki, l) = VTOL_FOPI;
    let good = stored(
        &dir,
        1,
        &fo_pi_toml(kp, ki, l),
        1.0 / 153.846,
        0.4,
        checked_for_vtol(),
    );
    let vdir = axis_dir(&state, "vtol");
    write_json(&vdir.join("history/000001.json"), &good);
    write_json(&vdir.join("history/000002.json"), &tampered);
    write_json(&vdir.join("applied.json"), &tampered);
    let (_, vtol, log) = start_and_read(&cfg, &prefix);
    (vtol, log, dir)
}

/// Case 2 and the property: a persisted controller tampered in many ways
/// (gains scaled both ways, negated, λ moved, another controller's sections,
/// another axis's binding, another rate), restarted: whatever runs passed
/// the door on this axis. The tampered #2 runs only if `fractune analyze`
/// finds it stable with the axis's margins; otherwise the good #1 runs.
#[test]
fn whatever_a_restart_runs_passed_the_door_however_the_file_was_tampered() {
    let (kp, ki, l) = VTOL_FOPI;
    let ts = 1.0 / 153.846;
    let scratch = tempdir();
    let variants: Vec<(&str, String, Value)> = vec![
        (
            "kp x 5",
            fo_pi_toml(5.0 * kp, 5.0 * ki, l),
            checked_for_vtol(),
        ),
        (
            "kp x 1000",
            fo_pi_toml(1000.0 * kp, ki, l),
            checked_for_vtol(),
        ),
        ("negated", fo_pi_toml(-kp, ki, l), checked_for_vtol()),
        ("lambda 1.6", fo_pi_toml(kp, ki, 1.6), checked_for_vtol()),
        ("lambda 0.4", fo_pi_toml(kp, ki, 0.4), checked_for_vtol()),
        ("kp x 0.8", fo_pi_toml(0.8 * kp, ki, l), checked_for_vtol()),
        (
            "legacy kp x 5",
            fo_pi_toml(5.0 * kp, 5.0 * ki, l),
            Value::Null,
        ),
    ];
    for (what, controller, tag) in variants {
        let tampered = stored(&scratch, 2, &controller, ts, 0.4, tag);
        let (vtol, log, _) = restart_with_tampered_vtol(tampered);
        assert_eq!(vtol["checked"], "passed", "{what}: {vtol}");
        let id = vtol["active_id"].as_u64().expect("id");
        // The independent judge: analyze on the VTOL plant.
        let file = scratch.join("judge.toml");
        std::fs::write(&file, &controller).expect("write");
        let out = run(&[
            "analyze",
            "--plant",
            "vtol",
            "--controller",
            file.to_str().expect("utf8"),
            "--json",
        ]);
        let a: Value = serde_json::from_slice(&out.stdout).unwrap_or(Value::Null);
        let good = a["stable"] == true
            && a["phase_margin_deg"].as_f64().is_some_and(|p| p >= 45.0)
            && (a["gain_margin_db"] == "infinite"
                || a["gain_margin_db"].as_f64().is_some_and(|g| g >= 3.0));
        if id == 2 {
            assert!(good, "{what}: #2 ran but analyze says {a}\n{log}");
        } else {
            assert_eq!(id, 1, "{what}: the newest good entry runs\n{log}");
            assert!(
                log.contains("fails the gate") || log.contains("does not check out"),
                "{what}: {log}"
            );
        }
    }
    // Another controller's sections (kp x 5 sections under the good controller).
    let good = stored(
        &scratch,
        2,
        &fo_pi_toml(kp, ki, l),
        ts,
        0.4,
        checked_for_vtol(),
    );
    let mut swapped = stored(
        &scratch,
        2,
        &fo_pi_toml(5.0 * kp, 5.0 * ki, l),
        ts,
        0.4,
        checked_for_vtol(),
    );
    swapped["controller"] = good["controller"].clone();
    let (vtol, log, _) = restart_with_tampered_vtol(swapped);
    assert_eq!(vtol["active_id"], 1, "{log}");
    assert!(log.contains("do not discretise its controller"), "{log}");
    // Checked for another rate: set aside, naming the rate.
    let mut other_rate = good.clone();
    other_rate["checked_for"]["rate_hz"] = serde_json::json!(100.0);
    let (vtol, log, _) = restart_with_tampered_vtol(other_rate);
    assert_eq!(vtol["active_id"], 1, "{log}");
    assert!(
        log.contains("at 100 Hz, this is vtol at 153.846 Hz"),
        "{log}"
    );
    // The good one itself runs (the test can fail the other way too).
    let (vtol, log, _) = restart_with_tampered_vtol(good);
    assert_eq!(vtol["active_id"], 2, "{log}");
}

/// A legacy file (no `checked_for`) that passes is run and migrated once:
/// the rewritten applied.json says what it was checked for.
#[test]
fn a_file_of_the_earlier_release_is_rechecked_and_migrated_once() {
    let (path, vtol, log, (cfg, prefix)) = restart_over_a_legacy_vtol_file(3);
    assert_eq!(vtol["active_id"], 3, "{log}");
    assert!(log.contains("migrated applied.json (#3)"), "{log}");
    let now: Value = json_of(&std::fs::read_to_string(&path).expect("read"));
    assert_eq!(now["checked_for"]["axis"], "vtol", "{now}");
    assert_eq!(
        now["checked_for"]["model"]["source"], "simulated plant",
        "{now}"
    );
    let (_, vtol, log) = start_and_read(&cfg, &prefix);
    assert_eq!(vtol["active_id"], 3);
    assert!(!log.contains("migrated"), "once: {log}");
}

/// Case 3: the configured controller goes through the door: `check-config`
/// and `run` refuse an unstable or negated VTOL FO-PI with the figure, run
/// it only when forced (marked), and an axis without a model needs the opt-in.
#[test]
fn the_configured_controller_is_checked_by_check_config_and_run() {
    let (cfg, prefix, _) = sim();
    let text = std::fs::read_to_string(&cfg).expect("read");
    let bad = |replacement: &str| {
        let t = text.replace("kp = 0.0025225", replacement);
        std::fs::write(&cfg, &t).expect("write");
        t
    };
    bad("kp = 5.0");
    let (rc, err) = run_err(&["check-config", &cfg]);
    assert_eq!(rc, 1, "{err}");
    assert!(
        err.contains("axis[1].controller: fails the gate on the simulated plant")
            && err.contains("unstable ("),
        "{err}"
    );
    let (rc, err) = run_err(&["run", "--config", &cfg, "--duration", "1"]);
    assert_eq!(rc, 1, "run refuses too: {err}");
    bad("kp = -0.0025225");
    let (rc, err) = run_err(&["check-config", &cfg]);
    assert_eq!(rc, 1, "{err}");
    assert!(err.contains("axis[1].controller"), "{err}");
    // Forced: it runs, marked.
    let forced = bad("kp = 5.0").replace(
        "min_gm_db = 3.0",
        "min_gm_db = 3.0\nforce_configured_controller = true",
    );
    std::fs::write(&cfg, forced).expect("write");
    let out = run(&["check-config", &cfg]);
    assert!(out.status.success());
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(
        said.contains("axis vtol: controller unchecked: forced"),
        "{said}"
    );
    let d = spawn_daemon_ready(&cfg);
    let vtol = axis_status(&prefix, "vtol");
    assert_eq!(vtol["checked"], "unchecked: forced", "{vtol}");
    assert_eq!(axis_status(&prefix, "servo")["checked"], "passed");
    let (status, log) = stop(d, "-TERM");
    assert!(status.success());
    assert!(log.contains("unchecked: forced"), "{log}");
    // The shipped config passes and says so with its figures.
    let out = run(&["check-config", "configs/sim.toml"]);
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(
        said.contains("axis vtol: controller passed the gate on the simulated plant: PM"),
        "{said}"
    );
}

/// An axis on a real drive without a model: refused unless
/// `apply.allow_unchecked_start`, then `unchecked: no model`.
#[test]
fn an_axis_without_a_model_starts_only_with_the_opt_in() {
    let dir = tempdir();
    let text = shipped("modbus-tcp.toml");
    let no_model: String = text
        .lines()
        .filter(|l| !l.trim_start().starts_with("model ="))
        .collect::<Vec<_>>()
        .join("\n");
    let cfg = dir.join("m.toml");
    std::fs::write(&cfg, &no_model).expect("write");
    let cfg = cfg.to_str().expect("utf8");
    let (rc, err) = run_err(&["check-config", cfg]);
    assert_eq!(rc, 1, "{err}");
    assert!(
        err.contains("axis[0].controller: cannot be checked: the axis has no model"),
        "{err}"
    );
    let allowed = if no_model.contains("[axis.apply]") {
        no_model.replace("[axis.apply]", "[axis.apply]\nallow_unchecked_start = true")
    } else {
        format!("{no_model}\n[axis.apply]\nallow_unchecked_start = true\n")
    };
    std::fs::write(cfg, allowed).expect("write");
    let out = run(&["check-config", cfg]);
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{said}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(said.contains("controller unchecked: no model"), "{said}");
}

/// Case 4: `ctl apply` while an experiment runs (nothing staged) is refused
/// at once with its own code, and what the experiment stages is not applied.
#[test]
fn apply_with_nothing_staged_is_refused_at_once() {
    let (cfg, prefix, _) = retune_config("door-apply");
    let d = spawn_daemon_ready(&cfg);
    wait_status(&prefix, "fast", 30.0, settled);
    let out = run(&["ctl", "apply", "fast", "--prefix", &prefix]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("nothing-staged"));
    let out = run(&[
        "ctl", "tune", "fast", "--prefix", &prefix, "--method", "step",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let started = Instant::now();
    let out = run(&["ctl", "apply", "fast", "--prefix", &prefix]);
    let took = started.elapsed();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "refused: {err}");
    assert!(
        err.contains("nothing-staged") && err.contains("still running"),
        "{err}"
    );
    assert!(
        took < Duration::from_secs(5),
        "at once, not after the experiment: {took:?}"
    );
    let s = wait_status(&prefix, "fast", 60.0, |s| {
        s["retune"] == "staged" || s["retune"] == "failed"
    });
    assert_eq!(s["active_id"], 0, "the staged design was not applied: {s}");
    assert_eq!(s["outcome"], "none", "{s}");
    drop(d);
}

fn mkfifo(path: &Path) {
    let ok = std::process::Command::new("mkfifo")
        .arg(path)
        .status()
        .expect("mkfifo")
        .success();
    assert!(ok);
}

/// Case 5: FIFOs, `/dev/zero`, directories and dangling links as the files
/// the tools and the daemon read: each refused at once, naming what it is;
/// nothing blocks.
#[test]
fn special_files_are_refused_at_once_wherever_they_are_read() {
    let dir = tempdir();
    let fifo = dir.join("fifo");
    mkfifo(&fifo);
    let dangling = dir.join("dangling");
    std::os::unix::fs::symlink(dir.join("nowhere"), &dangling).expect("link");
    let places: [&[&str]; 5] = [
        &["check-config"],
        &["run", "--duration", "1", "--config"],
        &["identify"],
        &["ctl", "status", "--config"],
        &["analyze", "--plant", "vtol", "--controller"],
    ];
    for args in places {
        for (what, path, says) in [
            ("FIFO", fifo.to_str().expect("utf8"), "is a FIFO"),
            ("device", "/dev/zero", "is a character device"),
            ("directory", dir.to_str().expect("utf8"), "is a directory"),
            (
                "dangling link",
                dangling.to_str().expect("utf8"),
                "dangling symlink",
            ),
        ] {
            let mut full: Vec<&str> = args.to_vec();
            full.push(path);
            let started = Instant::now();
            let (rc, err) = run_err(&full);
            assert!(
                started.elapsed() < Duration::from_secs(10),
                "{full:?} took too long"
            );
            assert_ne!(rc, 0, "{full:?}: {err}");
            assert!(err.contains(says), "{full:?} ({what}): {err}");
        }
    }
}

/// Case 5 in the state dir: a FIFO or a dangling link at applied.json is set
/// aside like a corrupt file and the history's newest good entry runs; the
/// start does not block and SIGTERM stops the daemon.
#[test]
fn a_fifo_or_dangling_link_in_the_state_dir_is_set_aside_and_the_history_used() {
    let (kp, ki, l) = VTOL_FOPI;
    for special in ["fifo", "dangling", "directory", "device"] {
        let (cfg, prefix, state) = sim();
        let dir = state.parent().expect("dir").to_path_buf();
        let good = stored(
            &dir,
            1,
            &fo_pi_toml(kp, ki, l),
            1.0 / 153.846,
            0.4,
            checked_for_vtol(),
        );
        let vdir = axis_dir(&state, "vtol");
        write_json(&vdir.join("history/000001.json"), &good);
        let applied = vdir.join("applied.json");
        match special {
            "fifo" => mkfifo(&applied),
            "dangling" => {
                std::os::unix::fs::symlink(vdir.join("gone.json"), &applied).expect("link")
            }
            "directory" => std::fs::create_dir_all(&applied).expect("dir"),
            _ => std::os::unix::fs::symlink("/dev/zero", &applied).expect("link"),
        }
        let started = Instant::now();
        let (_, vtol, log) = start_and_read(&cfg, &prefix);
        assert!(started.elapsed() < Duration::from_secs(60));
        assert_eq!(vtol["active_id"], 1, "{special}: {log}");
        let says = match special {
            "fifo" => "is a FIFO",
            "dangling" => "dangling symlink",
            "directory" => "is a directory",
            _ => "is a character device",
        };
        assert!(log.contains(says), "{special}: {log}");
        assert_eq!(
            names_in(&vdir, "applied.json.corrupt-").len(),
            2,
            "{special}"
        );
    }
    // A FIFO as the state dir's lock: refused at once, naming it.
    let (cfg, _, state) = sim();
    std::fs::create_dir_all(&state).expect("dir");
    mkfifo(&state.join("daemon.lock"));
    let started = Instant::now();
    let (rc, err) = run_err(&["run", "--config", &cfg, "--duration", "1"]);
    assert!(started.elapsed() < Duration::from_secs(30));
    assert_ne!(rc, 0);
    assert!(err.contains("daemon.lock"), "{err}");
}

/// Case 6: an output that is an input (same path, through a link, a hard
/// link) is refused with both named, and the input is unchanged.
#[test]
fn outputs_never_overwrite_inputs() {
    let dir = tempdir();
    let csv = workspace_root().join("configs/examples/step.csv");
    let x = dir.join("x.csv");
    std::fs::copy(&csv, &x).expect("copy");
    let before = std::fs::read(&x).expect("read");
    let xs = x.to_str().expect("utf8");
    let link = dir.join("alias.csv");
    std::os::unix::fs::symlink(&x, &link).expect("link");
    let ls = link.to_str().expect("utf8");
    for args in [
        vec!["identify", xs, "--plot", xs],
        vec!["identify", xs, "--save", ls],
        vec!["identify", xs, "--save", "m.toml", "--plot", "m.toml"],
    ] {
        let (rc, err) = run_err(&args);
        assert_ne!(rc, 0, "{args:?}");
        assert!(
            err.contains("--") && (err.contains("the input") || err.contains("same file")),
            "{args:?}: {err}"
        );
    }
    assert_eq!(std::fs::read(&x).expect("read"), before);
    let p = dir.join("p.toml");
    std::fs::copy(workspace_root().join("configs/plants/vtol.toml"), &p).expect("copy");
    let ps = p.to_str().expect("utf8");
    let (rc, err) = run_err(&[
        "design", "afopi", "--plant", ps, "--wc", "0.4", "--pm", "75", "--save", ps,
    ]);
    assert_ne!(rc, 0);
    assert!(err.contains("--save") && err.contains("--plant"), "{err}");
    let c = dir.join("c.toml");
    let (kp, ki, l) = VTOL_FOPI;
    std::fs::write(&c, fo_pi_toml(kp, ki, l)).expect("write");
    let cs = c.to_str().expect("utf8");
    let (rc, err) = run_err(&[
        "simulate",
        "--plant",
        "vtol",
        "--controller",
        cs,
        "--ts",
        "0.0065",
        "--csv",
        cs,
    ]);
    assert_ne!(rc, 0);
    assert!(
        err.contains("--csv") && err.contains("--controller"),
        "{err}"
    );
    assert_eq!(
        std::fs::read_to_string(&c).expect("read"),
        fo_pi_toml(kp, ki, l)
    );
    let (rc, err) = run_err(&[
        "discretize",
        "--controller",
        cs,
        "--ts",
        "0.0065",
        "--wc",
        "0.4",
        "--plot",
        cs,
    ]);
    assert_ne!(rc, 0, "{err}");
}

/// Case 7: a stage directory named past the largest id does not make the
/// next retune #0 (the configured controller's id).
#[test]
fn a_stage_id_past_the_maximum_is_never_wrapped_to_zero() {
    let (cfg, prefix, state) = retune_config("door-ids");
    std::fs::create_dir_all(axis_dir(&state, "fast").join("stages/18446744073709551615"))
        .expect("mkdir");
    let d = spawn_daemon_ready(&cfg);
    wait_status(&prefix, "fast", 30.0, settled);
    let out = run(&[
        "ctl", "tune", "fast", "--prefix", &prefix, "--method", "step", "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s = wait_status(&prefix, "fast", 60.0, |s| {
        s["retune"] == "staged" || s["retune"] == "failed"
    });
    assert_eq!(s["stage_id"], 1, "{s}");
    let (_, log) = stop(d, "-TERM");
    assert!(
        log.contains("18446744073709551615 is beyond the largest stage id"),
        "{log}"
    );
}

/// Case 8: one drive per axis, and every value the daemon would send checked.
#[test]
fn two_axes_on_one_drive_and_unsendable_values_are_refused_by_check_config() {
    let dir = tempdir();
    let tcp = shipped("modbus-tcp.toml");
    let twice = with_a_twin_axis(&tcp);
    let cfg = dir.join("twice.toml");
    std::fs::write(&cfg, &twice).expect("write");
    let (rc, err) = run_err(&["check-config", cfg.to_str().expect("utf8")]);
    assert_eq!(rc, 1, "{err}");
    assert!(
        err.contains("axis[1].drive: axis `") && err.contains("both drive modbus-tcp"),
        "{err}"
    );
    let can = shipped("canopen.toml");
    std::fs::write(&cfg, with_a_twin_axis(&can)).expect("write");
    let (rc, err) = run_err(&["check-config", cfg.to_str().expect("utf8")]);
    assert_eq!(rc, 1, "{err}");
    assert!(
        err.contains("both drive CAN") && err.contains("node"),
        "{err}"
    );
    // The simulator's noise and limits, the envelope's bounds.
    let (sim_cfg, _, _) = sim();
    let text = std::fs::read_to_string(&sim_cfg).expect("read");
    for (from, to, key) in [
        (
            "noise_sigma = 0.01",
            "noise_sigma = nan",
            "axis[1].drive.noise_sigma",
        ),
        (
            "noise_sigma = 0.01",
            "noise_sigma = -1.0",
            "axis[1].drive.noise_sigma",
        ),
        (
            "output_max = 12.0",
            "output_max = inf",
            "axis[1].output_max",
        ),
        (
            "comm_timeout_ms = 50.0",
            "comm_timeout_ms = 1e9",
            "axis[1].safety.comm_timeout_ms",
        ),
        (
            "validation_s = 20.0",
            "validation_s = 1e9",
            "axis[1].apply.validation_s",
        ),
        ("rate_hz = 153.846", "rate_hz = 1e-300", "axis[1].rate_hz"),
    ] {
        std::fs::write(&sim_cfg, text.replace(from, to)).expect("write");
        let (rc, err) = run_err(&["check-config", &sim_cfg]);
        assert_eq!(rc, 1, "{to}: {err}");
        assert!(err.contains(key), "{to}: {err}");
    }
}

/// Values that a drive's settings are built from (the loop rate, request
/// and SDO timeouts) are refused by name at their edges on every drive
/// kind; nothing panics and nothing cascades from a bad rate.
#[test]
fn a_drives_periods_and_timeouts_are_checked_without_a_panic() {
    let dir = tempdir();
    let cfg = dir.join("x.toml");
    let cfg_s = cfg.to_str().expect("utf8");
    for file in ["modbus-tcp.toml", "modbus-rtu.toml", "canopen.toml"] {
        let text = shipped(file);
        let rate = text
            .lines()
            .find(|l| l.starts_with("rate_hz ="))
            .expect("a rate")
            .to_string();
        for bad in ["0.0", "-1.0", "nan", "1e-300", "1e300"] {
            std::fs::write(&cfg, text.replace(&rate, &format!("rate_hz = {bad}"))).expect("write");
            let (rc, err) = run_err(&["check-config", cfg_s]);
            assert_eq!(rc, 1, "{file} rate {bad}: {err}");
            assert!(!err.contains("panicked"), "{file} rate {bad}: {err}");
            assert!(
                err.starts_with("error: 1 error(s)") && err.contains("axis[0].rate_hz"),
                "{file} rate {bad}: {err}"
            );
        }
    }
    let tcp = shipped("modbus-tcp.toml");
    std::fs::write(&cfg, tcp.replace("timeout_ms = 20.0", "timeout_ms = 1e300")).expect("write");
    let (rc, err) = run_err(&["check-config", cfg_s]);
    assert!(
        rc == 1 && err.contains("axis[0].drive.timeout_ms: 1e300 must be in (0, 10000] ms"),
        "{err}"
    );
    let can = shipped("canopen.toml");
    let can = can.replace("[axis.drive]\n", "[axis.drive]\nsdo_timeout_ms = 1e300\n");
    std::fs::write(&cfg, can).expect("write");
    let (rc, err) = run_err(&["check-config", cfg_s]);
    assert!(
        rc == 1 && err.contains("axis[0].drive.sdo_timeout_ms: 1e300 must be in (0, 60000] ms"),
        "{err}"
    );
}

/// A Modbus RTU port that does not exist: `check-config` warns, `run`
/// refuses to start naming the port and the fix.
#[test]
fn a_missing_rtu_port_is_named_with_the_fix() {
    let dir = tempdir();
    let text = shipped("modbus-rtu.toml");
    let port = dir.join("ttyNONE");
    let port_line = text
        .lines()
        .find(|l| l.trim_start().starts_with("port ="))
        .expect("a port")
        .to_string();
    let text = text
        .replace(&port_line, &format!("port = \"{}\"", port.display()))
        .replace(
            "state_dir = ",
            &format!("state_dir = \"{}\"\n# ", dir.join("state").display()),
        );
    let cfg = dir.join("rtu.toml");
    std::fs::write(&cfg, text).expect("write");
    let cfg = cfg.to_str().expect("utf8");
    let out = run(&["check-config", cfg]);
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(
        said.contains("does not exist now"),
        "{said}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (rc, err) = run_err(&["run", "--config", cfg, "--duration", "1"]);
    assert_ne!(rc, 0, "{err}");
    assert!(
        err.contains(&format!("Modbus RTU port {}", port.display()))
            && err.contains("plug the adapter in"),
        "{err}"
    );
}

/// Case 7: every "a restart would run #N" is what a restart runs. With the
/// history blocked, an apply of #2 and the rollback to #1 both say #1, and
/// the restarted daemon runs #1.
#[test]
fn a_restart_runs_what_the_not_persisted_messages_say() {
    let (cfg, prefix, state) = retune_config("door-restart");
    let d = spawn_daemon_ready(&cfg);
    wait_status(&prefix, "fast", 30.0, settled);
    let tune = |id: u64| {
        let v = run_json(&[
            "ctl", "tune", "fast", "--method", "step", "--wait", "--json", "--prefix", &prefix,
        ]);
        assert_eq!(v["stage_id"].as_u64(), Some(id), "{v}");
        assert_eq!(v["gate_passed"], true, "{v}");
    };
    tune(1);
    let v = run_json(&[
        "ctl", "apply", "fast", "--wait", "--json", "--prefix", &prefix,
    ]);
    assert_eq!(v["outcome"], "validated", "{v}");
    let dir = axis_dir(&state, "fast");
    std::fs::rename(dir.join("history"), dir.join("history.kept")).expect("move");
    std::fs::write(dir.join("history"), "not a directory").expect("block");
    tune(2);
    let out = run(&["ctl", "apply", "fast", "--json", "--prefix", &prefix]);
    assert!(!out.status.success());
    let said = |s: &Value| s["message"].as_str().unwrap_or_default().to_string();
    let s = wait_status(&prefix, "fast", 10.0, |s| s["active_id"] == 2);
    assert!(said(&s).contains("a restart would run #1"), "{s}");
    wait_status(&prefix, "fast", 10.0, settled);
    let out = run(&["ctl", "rollback", "fast", "--json", "--prefix", &prefix]);
    let s = wait_status(&prefix, "fast", 10.0, |s| s["active_id"] == 1);
    assert!(
        said(&s).contains("a restart would run #1"),
        "{s} {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (status, _) = stop(d, "-TERM");
    assert!(status.success());
    let d = spawn_daemon_ready(&cfg);
    assert_eq!(axis_status(&prefix, "fast")["active_id"], 1);
    drop(d);
}
