//! The live retune path as a commissioning engineer uses it, on the default
//! `configs/sim.toml` (both axes, non-zero operating points), with busy
//! processes on every core: tune → apply → validation, handover bounds from
//! the telemetry, checked persisted state, setpoint limits.

use super::*;
use std::io::BufRead as _;
use std::sync::{Arc, Mutex};

/// One telemetry sample as `ctl watch --json` prints it.
#[derive(Debug, Clone, Copy)]
struct Sample {
    seq: u64,
    y: f64,
    u: f64,
    e: f64,
    mode: u32,
    validating: bool,
}

/// `ctl watch AXIS --json` in the background, every sample kept.
struct Watch {
    child: std::process::Child,
    samples: Arc<Mutex<Vec<Sample>>>,
    reader: Option<std::thread::JoinHandle<()>>,
}

impl Watch {
    fn start(prefix: &str, axis: &str) -> Self {
        let mut child = std::process::Command::new(fractune_e2e::fractune_bin())
            .args(["ctl", "watch", axis, "--json", "--prefix", prefix])
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::null())
            .spawn()
            .expect("ctl watch");
        let out = child.stdout.take().expect("stdout");
        let samples = Arc::new(Mutex::new(Vec::new()));
        let sink = Arc::clone(&samples);
        let reader = std::thread::spawn(move || {
            for line in std::io::BufReader::new(out).lines() {
                let Ok(line) = line else { break };
                let Ok(v) = serde_json::from_str::<Value>(&line) else {
                    continue;
                };
                let mode = match v["mode"].as_str() {
                    Some("experiment") => 1,
                    Some("safe") => 2,
                    _ => v["mode"].as_u64().unwrap_or(0) as u32,
                };
                let flags = v["flags"].as_u64().unwrap_or(0);
                sink.lock().expect("samples").push(Sample {
                    seq: v["seq"].as_u64().unwrap_or(0),
                    y: v["measurement"].as_f64().unwrap_or(f64::NAN),
                    u: v["output"].as_f64().unwrap_or(f64::NAN),
                    e: v["error"].as_f64().unwrap_or(f64::NAN),
                    mode,
                    validating: flags & 4 != 0,
                });
            }
        });
        Watch {
            child,
            samples,
            reader: Some(reader),
        }
    }

    fn stop(mut self) -> Vec<Sample> {
        let _ = self.child.kill();
        let _ = self.child.wait();
        if let Some(r) = self.reader.take() {
            let _ = r.join();
        }
        std::mem::take(&mut *self.samples.lock().expect("samples"))
    }
}

impl Drop for Watch {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Indices where `edge(previous, sample)` holds.
fn edges(s: &[Sample], edge: impl Fn(&Sample, &Sample) -> bool) -> Vec<usize> {
    (1..s.len()).filter(|&i| edge(&s[i - 1], &s[i])).collect()
}

/// Mean of `y` over `s`.
fn mean_y(s: &[Sample]) -> f64 {
    s.iter().map(|p| p.y).sum::<f64>() / s.len().max(1) as f64
}

/// How far the swap pushed y away from the setpoint `sp`: the largest
/// `|block mean − sp| − |mean before − sp|` over `after` (blocks of `block`
/// samples: noise averaged out; a loop still converging towards the setpoint
/// is not a bump, a step away from it is), and the largest per-sample |Δu|
/// in `after` (consecutive samples only).
fn handover(before: &[Sample], after: &[Sample], block: usize, sp: f64) -> (f64, f64) {
    let off = (mean_y(before) - sp).abs();
    let dy = after
        .chunks(block)
        .filter(|c| c.len() == block)
        .map(|c| (mean_y(c) - sp).abs() - off)
        .fold(0.0, f64::max);
    let du = after
        .windows(2)
        .filter(|w| w[1].seq == w[0].seq + 1)
        .map(|w| (w[1].u - w[0].u).abs())
        .fold(0.0, f64::max);
    (dy, du)
}

/// `fractune ctl WHAT AXIS --wait --json --prefix P --timeout S`, expected to
/// succeed; its JSON.
fn ctl_wait(what: &str, axis: &str, prefix: &str, timeout: &str) -> Value {
    let out = run(&[
        "ctl",
        what,
        axis,
        "--wait",
        "--json",
        "--prefix",
        prefix,
        "--timeout",
        timeout,
    ]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "ctl {what} {axis} --wait: {text} {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_str(text.trim()).expect("one JSON object")
}

/// One axis's walk: `ctl tune --wait`, then `ctl apply --wait`; returns the
/// apply's final status (validated) and the retune id.
fn walk(prefix: &str, axis: &str) -> (Value, u64) {
    let staged = ctl_wait("tune", axis, prefix, "600");
    assert_eq!(staged["retune"], "staged", "{staged}");
    assert_eq!(staged["gate_passed"], true, "{staged}");
    let id = staged["stage_id"].as_u64().expect("stage id");
    (ctl_wait("apply", axis, prefix, "300"), id)
}

/// The README walk on both axes of the default config, three times in a row
/// each, with a busy process pinned to every core for the whole run: every
/// apply validated, the output continuous at every handover, y moved by at
/// most 2 % of the setpoint at each swap, |e| after each experiment within
/// the axis's max_deviation, retunes and controllers numbered apart.
#[test]
fn live_retunes_on_both_axes_under_load_are_bumpless_and_validated() {
    let _load = Load::on_every_core();
    let (cfg, prefix) = sim_config("live");
    let daemon = spawn_daemon_ready(&cfg);
    let watches = [
        Watch::start(&prefix, "servo"),
        Watch::start(&prefix, "vtol"),
    ];
    for round in 1..=3u64 {
        let walks: Vec<_> = ["servo", "vtol"]
            .map(|axis| {
                let prefix = prefix.clone();
                std::thread::spawn(move || walk(&prefix, axis))
            })
            .into_iter()
            .collect();
        for (axis, w) in ["servo", "vtol"].iter().zip(walks) {
            let (status, id) = w.join().expect("walk");
            assert_eq!(
                status["outcome"], "validated",
                "{axis} round {round}: {status}"
            );
            assert_eq!(status["persisted"], true, "{status}");
            assert_eq!(status["active_id"].as_u64(), Some(id), "{status}");
            let message = status["message"].as_str().unwrap_or("");
            assert!(
                message.contains(&format!("#{id} passed its validation window")),
                "status.message is the last event in words: {message}"
            );
        }
    }
    let traces: Vec<Vec<Sample>> = watches.into_iter().map(Watch::stop).collect();
    let (status, log) = stop(daemon, "-TERM");
    assert!(status.success(), "{log}");
    // (axis, rate, setpoint, 2 % of it, one tick's slew, max_deviation)
    let axes = [
        ("servo", 1000usize, 1.0, 0.02, 2.0, 1.0),
        ("vtol", 154, 10.0, 0.2, 0.05, 30.0),
    ];
    for ((axis, rate, sp, dy_bound, du_bound, max_dev), s) in axes.iter().zip(&traces) {
        assert!(s.len() > 10 * rate, "{axis}: {} samples seen", s.len());
        let ends = edges(s, |a, b| a.mode == 1 && b.mode == 0);
        assert_eq!(ends.len(), 3, "{axis}: three experiments ended");
        for &i in &ends {
            let after = &s[i..(i + 10 * rate).min(s.len())];
            let worst = after.iter().map(|p| p.e.abs()).fold(0.0, f64::max);
            assert!(
                worst < *max_dev,
                "{axis}: |e| reached {worst} after an experiment (max_deviation {max_dev})"
            );
            // The handover itself: the output moves by at most the change
            // from the experiment's last output to its operating point.
            let jump = (s[i].u - s[i - 1].u).abs();
            assert!(
                jump <= 2.0 * 1.0 + 1e-9,
                "{axis}: the output jumped {jump} at the end"
            );
        }
        // Each apply: the warm-up starts where VALIDATING rises; the switch
        // comes warmup_s (0.5 s) later.
        let applies = edges(s, |a, b| !a.validating && b.validating);
        assert_eq!(applies.len(), 3, "{axis}: three applies seen");
        for &i in &applies {
            let before = &s[i.saturating_sub(*rate)..i];
            let after = &s[i..(i + 10 * rate).min(s.len())];
            let (dy, du) = handover(before, after, rate / 10, *sp);
            assert!(
                dy <= *dy_bound,
                "{axis}: the apply moved y by {dy} (bound {dy_bound})"
            );
            assert!(
                du <= *du_bound,
                "{axis}: the apply moved u by {du} in one tick (bound {du_bound})"
            );
        }
    }
}

/// `ctl setpoint` refuses what the axis cannot reach: non-finite, beyond
/// `setpoint_min/max` (servo: ±5) or beyond what the plant reaches inside the
/// output limits (vtol: K · [0, 12]); nothing changes.
#[test]
fn setpoints_outside_the_axis_range_are_refused() {
    let (cfg, prefix) = sim_config("setpoint-range");
    let daemon = spawn_daemon_ready(&cfg);
    for (axis, value) in [
        ("servo", "1e300"),
        ("servo", "5.5"),
        ("vtol", "100"),
        ("vtol", "-1"),
    ] {
        let (code, err) = run_err(&["ctl", "setpoint", axis, value, "--prefix", &prefix]);
        assert_eq!(code, 1, "{axis} {value}: {err}");
        assert!(
            err.contains("is outside") && err.contains("(invalid"),
            "{axis} {value}: {err}"
        );
    }
    assert_eq!(f(&axis_status(&prefix, "servo"), "setpoint"), 1.0);
    assert_eq!(f(&axis_status(&prefix, "vtol"), "setpoint"), 10.0);
    let ok = run_json(&[
        "ctl", "setpoint", "servo", "-4.5", "--prefix", &prefix, "--json",
    ]);
    assert_eq!(f(&ok, "setpoint"), -4.5);
    drop(daemon);
}

/// Persisted state is checked: an apply that cannot be written is an error
/// (non-zero exit, status `persisted: false`, the loop keeps running it), and
/// a valid-JSON `applied.json` whose sections were edited is refused on
/// restart like a corrupt file (set aside; the last entry that checks out runs).
#[test]
fn persisted_state_is_checked_and_a_failed_persist_is_an_error() {
    let (cfg, prefix, state) = retune_config("persist");
    let daemon = spawn_daemon_logged(&cfg);
    wait_status(&prefix, "fast", 10.0, settled);
    let tune = |expect_id: u64| {
        let v = run_json(&[
            "ctl", "tune", "fast", "--method", "step", "--wait", "--json", "--prefix", &prefix,
        ]);
        assert_eq!(v["stage_id"].as_u64(), Some(expect_id), "{v}");
        assert_eq!(v["gate_passed"], true, "{v}");
    };
    tune(1);
    let v = run_json(&[
        "ctl", "apply", "fast", "--wait", "--json", "--prefix", &prefix,
    ]);
    assert_eq!(v["outcome"], "validated", "{v}");
    assert_eq!(v["persisted"], true, "{v}");
    // The history directory replaced by a file: nothing can be written.
    let axis_dir = state.join("axes/fast");
    std::fs::rename(axis_dir.join("history"), axis_dir.join("history.kept")).expect("move");
    std::fs::write(axis_dir.join("history"), "not a directory").expect("block");
    tune(2);
    let out = run(&["ctl", "apply", "fast", "--json", "--prefix", &prefix]);
    assert!(!out.status.success(), "an unpersisted apply is an error");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("NOT persisted"), "{err}");
    let s = axis_status(&prefix, "fast");
    assert_eq!(s["persisted"], false, "{s}");
    assert_eq!(s["outcome"], "not-persisted", "{s}");
    assert_eq!(s["active_id"].as_u64(), Some(2), "the loop runs it: {s}");
    std::fs::remove_file(axis_dir.join("history")).expect("unblock");
    std::fs::rename(axis_dir.join("history.kept"), axis_dir.join("history")).expect("back");
    let (status, _) = stop(daemon, "-TERM");
    assert!(status.success());
    // Tamper with the sections of applied.json (#1): still valid JSON.
    let path = axis_dir.join("applied.json");
    let mut applied: Value =
        serde_json::from_str(&std::fs::read_to_string(&path).expect("applied.json")).expect("json");
    assert_eq!(applied["id"], 1);
    let b = &mut applied["sections"][0]["b"];
    for i in 0..3 {
        b[i] = json_number(b[i].as_f64().expect("coefficient") * 50.0);
    }
    // …and put a tampered copy in the history too, as its newest entry.
    std::fs::write(&path, serde_json::to_string(&applied).expect("json")).expect("tamper");
    std::fs::write(
        axis_dir.join("history/000009.json"),
        serde_json::to_string(&applied).expect("json"),
    )
    .expect("tamper");
    let daemon = spawn_daemon_logged(&cfg);
    let s = wait_status(&prefix, "fast", 10.0, |s| f(s, "ticks") > 100.0);
    assert_eq!(
        s["active_id"].as_u64(),
        Some(1),
        "the untampered history entry of #1 runs: {s}"
    );
    let (status, log) = stop(daemon, "-TERM");
    assert!(status.success());
    assert!(log.contains("does not check out"), "{log}");
    let names: Vec<String> = std::fs::read_dir(&axis_dir)
        .expect("dir")
        .chain(std::fs::read_dir(axis_dir.join("history")).expect("history"))
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    assert!(
        names.iter().any(|n| n.starts_with("applied.json.corrupt-")),
        "{names:?}"
    );
    assert!(
        names.iter().any(|n| n.starts_with("000009.json.corrupt-")),
        "{names:?}"
    );
}

fn json_number(v: f64) -> Value {
    serde_json::Number::from_f64(v).map_or(Value::Null, Value::Number)
}
