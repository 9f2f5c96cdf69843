//! The daemon: its loops, check-config, systemd, the control service and
//! telemetry over iceoryx2, the Python client, the safe state.

use super::*;

#[test]
fn run_on_the_simulator_holds_its_rates_and_tracks() {
    // configs/sim.toml under its own prefix and state dir (a developer's
    // daemon on the default ones must not be disturbed).
    let (cfg, _) = sim_config("run");
    let v = run_json(&["run", "--config", &cfg, "--duration", "6", "--json"]);
    let axes = v["axes"].as_array().expect("axes");
    assert_eq!(axes.len(), 2);
    for a in axes {
        let rate = f(a, "rate_hz");
        let ticks = f(a, "ticks");
        assert!((ticks - 6.0 * rate).abs() <= 1.0, "{a}");
        let t = &a["timing"];
        // Every deadline is either a tick or one skipped after an overrun.
        assert!(f(t, "periods") + f(t, "skipped") >= ticks - 1.0, "{t}");
        // Absolute deadlines: the median period error is small even on a busy CI box.
        assert!(f(t, "p50_us") < 500.0, "{t}");
    }
    let servo = &axes[0];
    assert_eq!(servo["name"], "servo");
    assert!((f(servo, "measurement") - 1.0).abs() < 0.3, "{servo}");
    let vtol = &axes[1];
    assert!(
        f(vtol, "measurement") > 5.0 && f(vtol, "measurement") < 12.0,
        "{vtol}"
    );
}

/// `[daemon] loop_threads = "per-core"` on sim.toml with three more copies
/// of the servo: the four 1 kHz servos on one thread per CPU, ticked in
/// order, the VTOL at its own rate on its own; every axis holds its rate
/// and tracks as on threads of its own, under load on every core.
#[test]
fn per_core_loop_threads_tick_every_axis_at_its_rate_and_track() {
    let (cfg, _) = sim_config("per-core");
    let text = std::fs::read_to_string(&cfg).expect("config");
    let servo_at = text.find("[[axis]]").expect("servo");
    let vtol_at = text[servo_at + 1..].find("[[axis]]").expect("vtol") + servo_at + 1;
    let servo = &text[servo_at..vtol_at];
    let copies: String = (2..=4)
        .map(|i| servo.replacen("name = \"servo\"", &format!("name = \"servo{i}\""), 1))
        .collect();
    let text = text.replacen("[daemon]\n", "[daemon]\nloop_threads = \"per-core\"\n", 1);
    std::fs::write(&cfg, format!("{text}\n{copies}")).expect("write");
    let _load = Load::on_every_core();
    let v = run_json(&["run", "--config", &cfg, "--duration", "5", "--json"]);
    let axes = v["axes"].as_array().expect("axes");
    assert_eq!(axes.len(), 5, "{v}");
    for a in axes {
        let rate = f(a, "rate_hz");
        let ticks = f(a, "ticks");
        assert!((ticks - 5.0 * rate).abs() <= 1.0, "{a}");
        let t = &a["timing"];
        assert!(f(t, "periods") + f(t, "skipped") >= ticks - 1.0, "{t}");
        assert!(f(t, "p50_us") < 500.0, "{t}");
        if a["name"].as_str().is_some_and(|n| n.starts_with("servo")) {
            assert!((f(a, "measurement") - 1.0).abs() < 0.3, "{a}");
        }
    }
}

#[test]
fn the_realtime_example_runs_with_or_without_privileges() {
    let dir = tempdir();
    let cfg = dir.join("rt.toml");
    let text = std::fs::read_to_string(workspace_root().join("configs/sim-realtime.toml"))
        .expect("sim-realtime.toml")
        .replace(
            "ipc_prefix = \"fractune-rt\"",
            &format!("ipc_prefix = \"fractune-e2e-rt-{}\"", std::process::id()),
        )
        .replace(
            "state_dir = \"/tmp/fractune-state\"",
            &format!("state_dir = \"{}\"", dir.join("state").display()),
        );
    std::fs::write(&cfg, text).expect("write");
    let v = run_json(&[
        "run",
        "--config",
        cfg.to_str().expect("utf8"),
        "--duration",
        "1",
        "--json",
    ]);
    let axes = v["axes"].as_array().expect("axes");
    assert_eq!(axes.len(), 2);
    assert!((f(&axes[0], "ticks") - 1000.0).abs() <= 1.0);
}

#[test]
fn check_config_reports_every_error() {
    let dir = tempdir();
    let bad = dir.join("bad.toml");
    let text = std::fs::read_to_string(workspace_root().join("configs/sim.toml"))
        .expect("sim.toml")
        .replace("output_max = 10.0", "output_max = -20.0")
        .replace("comm_timeout_ms = 50.0", "comm_timeout_ms = 0.0");
    std::fs::write(&bad, &text).expect("write");
    let (code, err) = run_err(&["check-config", bad.to_str().expect("utf8")]);
    assert_eq!(code, 1);
    assert!(err.contains("2 error(s)"), "one error per cause: {err}");
    assert!(
        err.contains("axis[0].output_max") && err.contains("axis[1].safety.comm_timeout_ms"),
        "{err}"
    );
    // One error per line (issue #14).
    assert_eq!(err.trim().lines().count(), 3, "{err}");
    // Names and prefixes that would only fail at `run`, and an empty state_dir.
    let text = std::fs::read_to_string(workspace_root().join("configs/sim.toml"))
        .expect("sim.toml")
        .replace("name = \"servo\"", "name = \"ser/vo\"")
        .replace("name = \"vtol\"", "name = \"\"")
        .replace("state_dir = \"/tmp/fractune-state\"", "state_dir = \"\"")
        .replace(
            "ipc_prefix = \"fractune\"",
            &format!("ipc_prefix = \"{}\"", "p".repeat(300)),
        );
    std::fs::write(&bad, &text).expect("write");
    let (code, err) = run_err(&["check-config", bad.to_str().expect("utf8")]);
    assert_eq!(code, 1);
    for needle in [
        "axis[0].name: `ser/vo` contains '/'",
        "axis[1].name: `` must not be empty",
        "daemon.state_dir: must not be empty",
        "daemon.ipc_prefix:",
        "300 bytes long; at most 64",
    ] {
        assert!(err.contains(needle), "{needle}: {err}");
    }
    // A prefix no daemon can have is refused at once, not waited for.
    let start = std::time::Instant::now();
    let (code, err) = run_err(&["ctl", "status", "--prefix", "a/b c"]);
    assert_eq!(code, 1);
    assert!(err.contains("--prefix `a/b c` contains '/'"), "{err}");
    assert!(start.elapsed().as_secs_f64() < 2.0);
    let out = run(&["check-config", "configs/sim.toml"]);
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stdout).contains("servo, vtol"));
}

#[test]
fn ctl_watch_receives_every_tick_over_iceoryx2() {
    let (cfg, _prefix) = sim_config("t1");
    let daemon = spawn_daemon(&cfg, &["--duration", "4", "--json"]);
    let out = run(&[
        "ctl", "watch", "servo", "--config", &cfg, "--count", "1000", "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let samples: Vec<Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("JSON line"))
        .collect();
    assert_eq!(samples.len(), 1000);
    // 1 kHz telemetry with the shared QoS: no sample lost between the first and the last.
    let seq: Vec<u64> = samples
        .iter()
        .map(|s| s["seq"].as_u64().expect("seq"))
        .collect();
    assert!(
        seq.windows(2).all(|w| w[1] == w[0] + 1),
        "gap in {:?}…",
        &seq[..10]
    );
    assert!(samples.iter().all(|s| s["setpoint"].as_f64() == Some(1.0)));
    let first = samples[0]["measurement"].as_f64().expect("y");
    assert!(first.is_finite());
    let report = daemon.wait_with_output().expect("daemon exits");
    assert!(report.status.success());
    // A wrong prefix is a clear error, not a hang.
    let (_, err) = run_err(&[
        "ctl",
        "watch",
        "servo",
        "--prefix",
        "nobody-here",
        "--timeout",
        "0.5",
    ]);
    assert!(
        err.contains("no telemetry") && err.contains("nobody-here"),
        "{err}"
    );
}

#[test]
fn sd_notify_ready_watchdog_and_a_clean_sigterm() {
    // SIGTERM, and SIGHUP / SIGQUIT (which killed the daemon with rc 129 /
    // 131 before): every one is the same orderly stop with safe outputs.
    for signal in ["-TERM", "-HUP", "-QUIT"] {
        clean_stop_on(signal);
    }
}

#[test]
fn ctl_status_and_setpoint_over_the_control_service() {
    let (cfg, prefix) = sim_config("t3");
    let daemon = spawn_daemon(&cfg, &["--duration", "6", "--json"]);
    let status = run_json(&["ctl", "status", "--prefix", &prefix, "--json"]);
    let axes = status["axes"].as_array().expect("axes");
    assert_eq!(axes.len(), 2);
    assert_eq!(axes[0]["axis"], "servo");
    assert_eq!(axes[1]["axis"], "vtol");
    assert!(f(&axes[0], "ticks") > 0.0 && f(&axes[0], "setpoint") == 1.0);
    // A bad request is the error, whether or not the axis has settled yet.
    let (_, err) = run_err(&["ctl", "tune", "servo", "--wc", "-2", "--prefix", &prefix]);
    assert!(err.contains("wc -2 rad/s must be positive"), "{err}");
    let set = run_json(&[
        "ctl", "setpoint", "servo", "-0.5", "--prefix", &prefix, "--json",
    ]);
    assert_eq!(f(&set, "setpoint"), -0.5);
    // A rejected request changes nothing.
    let (code, err) = run_err(&["ctl", "setpoint", "nosuch", "3", "--prefix", &prefix]);
    assert_eq!(code, 1);
    assert!(
        err.contains("unknown axis `nosuch`") && err.contains("servo, vtol"),
        "{err}"
    );
    let (code, _) = run_err(&["ctl", "setpoint", "servo", "nan", "--prefix", &prefix]);
    assert_eq!(code, 2, "refused at the command line");
    let after = run_json(&["ctl", "status", "servo", "--prefix", &prefix, "--json"]);
    assert_eq!(f(&after["axes"][0], "setpoint"), -0.5);
    // The loop follows the new setpoint.
    let report = daemon.wait_with_output().expect("daemon exits");
    let v: Value = serde_json::from_slice(&report.stdout).expect("report");
    let servo = &v["axes"][0];
    assert_eq!(f(servo, "setpoint"), -0.5);
    assert!(
        f(servo, "measurement") < 0.5,
        "moving towards −0.5: {servo}"
    );
}

#[test]
fn python_client_reads_telemetry_and_requests_a_retune() {
    if !python_with_iceoryx2() {
        return;
    }
    let (cfg, prefix, _) = retune_config("py");
    let daemon = spawn_daemon_logged(&cfg);
    wait_status(&prefix, "fast", 10.0, settled);
    let out = python_client(&["-m", "fractune_client", "probe"])
        .args(["--prefix", &prefix, "--axis", "fast", "--samples", "2000"])
        .args(["--tune", "step", "--timeout", "60", "--json"])
        .output()
        .expect("python3");
    let (status, _) = stop(daemon, "-TERM");
    assert!(status.success());
    assert!(
        out.status.success(),
        "client failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    let t = &v["telemetry"];
    assert_eq!(f(t, "samples"), 2000.0);
    assert_eq!(
        f(t, "lost"),
        0.0,
        "a 1 kHz Python reader loses nothing: {t}"
    );
    assert!(f(t, "mean_abs_error") < 0.05, "{t}");
    let tune = &v["tune"];
    assert_eq!(tune["retune"], "staged", "{tune}");
    assert_eq!(tune["gate_passed"], true, "{tune}");
    assert!((f(tune, "staged_pm_deg") - 60.0).abs() < 1.0, "{tune}");
    let woken: Vec<f64> = tune["events"]
        .as_array()
        .expect("events")
        .iter()
        .filter_map(Value::as_f64)
        .collect();
    assert!(woken.contains(&1.0), "woken by the STAGED event: {tune}");
}

#[test]
fn safe_state_on_stale_feedback_and_drive_fault_then_rearm() {
    let dir = tempdir();
    let prefix = format!("fractune-e2e-safe-{}", std::process::id());
    write_fopdt(&dir);
    let axis = |name: &str, drive_extra: &str, rearm: bool| {
        format!(
            r#"
[[axis]]
name = "{name}"
rate_hz = 1000.0
output_min = -5.0
output_max = 5.0
setpoint = 1.0

[axis.drive]
kind = "sim"
plant = "{dir}/fopdt.toml"
{drive_extra}

[axis.controller]
kind = "fo-pi"
kp = 0.44
ki = 43.7
lambda = 0.906

[axis.safety]
comm_timeout_ms = 20.0
safe_output = 0.25
max_amplitude = 1.0
max_deviation = 2.0
max_duration_s = 10.0
auto_rearm = {rearm}
"#,
            dir = dir.display()
        )
    };
    let text = format!(
        "[daemon]\nstate_dir = \"{}\"\nipc_prefix = \"{prefix}\"\n{}{}",
        dir.join("state").display(),
        axis("drop", "dropout_s = [2.0, 0.5]", false),
        axis("flt", "fault_s = [4.5, 0.5]", true),
    );
    let cfg = dir.join("safe.toml");
    std::fs::write(&cfg, text).expect("config");
    let cfg = cfg.to_str().expect("utf8").to_string();
    let daemon = spawn_daemon_ready(&cfg);
    let watch = |axis: &str, count: u32| {
        std::process::Command::new(fractune_e2e::fractune_bin())
            .args(["ctl", "watch", axis, "--json", "--prefix", &prefix])
            .args(["--count", &count.to_string()])
            .stdout(std::process::Stdio::piped())
            .spawn()
            .expect("watch")
    };
    // Both watchers from the start (a watcher started after the first ended
    // can begin past the fault on a loaded machine); each samples the whole
    // window it needs, and a sample lost to a busy watcher is only missing.
    let drop_watch = watch("drop", 3500);
    let flt_watch = watch("flt", 6000);
    let rows = |child: std::process::Child| -> Vec<Value> {
        let out = child.wait_with_output().expect("watch ends");
        String::from_utf8_lossy(&out.stdout)
            .lines()
            .map(|l| serde_json::from_str(l).expect("sample"))
            .collect()
    };
    let drop_rows = rows(drop_watch);
    let flt_rows = rows(flt_watch);
    // Stale feedback from t = 2.0 s: the safe output within the 20 ms timeout.
    // Every sample seen (a busy watcher may miss some) agrees: controller up
    // to tick 2018, safe from tick 2025 on (the timeout ends at 2020-2021).
    let mode_of = |rows: &[Value], lo: f64, hi: f64| -> Vec<f64> {
        rows.iter()
            .filter(|r| (lo..=hi).contains(&f(r, "tick")))
            .map(|r| f(r, "mode"))
            .collect()
    };
    let before = mode_of(&drop_rows, 0.0, 2018.0);
    let during = mode_of(&drop_rows, 2025.0, 3500.0);
    assert!(
        !before.is_empty() && !during.is_empty(),
        "samples on both sides"
    );
    assert!(
        before.iter().all(|&m| m == 0.0),
        "controller before the timeout"
    );
    assert!(during.iter().all(|&m| m == 2.0), "safe from the timeout on");
    assert!(
        drop_rows
            .iter()
            .filter(|r| f(r, "mode") == 2.0)
            .all(|r| f(r, "output") == 0.25),
        "the safe output throughout"
    );
    // Without auto_rearm it stays safe after the dropout ends, until re-armed.
    let still = axis_status(&prefix, "drop");
    assert_eq!(still["mode"], "safe", "{still}");
    assert!(
        still["message"]
            .as_str()
            .expect("message")
            .contains("no fresh feedback"),
        "{still}"
    );
    let (_, err) = run_err(&["ctl", "tune", "drop", "--prefix", &prefix]);
    assert!(err.contains("not running its controller"), "{err}");
    run_json(&["ctl", "rearm", "drop", "--json", "--prefix", &prefix]);
    let back = wait_status(&prefix, "drop", 3.0, |s| s["mode"] == "controller");
    assert!(f(&back, "ticks") > 3500.0);
    let (_, err) = run_err(&["ctl", "rearm", "drop", "--prefix", &prefix]);
    assert!(err.contains("not in its safe state"), "{err}");
    // A drive fault from 4.5 s to 5.0 s with auto_rearm: safe at once, then back.
    let ahead = mode_of(&flt_rows, 0.0, 4499.0);
    let faulted = mode_of(&flt_rows, 4503.0, 4998.0);
    let after = mode_of(&flt_rows, 5004.0, 9000.0);
    assert!(
        !faulted.is_empty() && !after.is_empty(),
        "the fault is seen: {} rows, ticks {:?}..{:?}",
        flt_rows.len(),
        flt_rows.first().map(|r| f(r, "tick")),
        flt_rows.last().map(|r| f(r, "tick"))
    );
    assert!(
        ahead.iter().all(|&m| m == 0.0),
        "controller before the fault"
    );
    assert!(faulted.iter().all(|&m| m == 2.0), "safe during the fault");
    assert!(
        after.iter().all(|&m| m == 0.0),
        "re-armed by itself after it"
    );
    let (status, _) = stop(daemon, "-TERM");
    assert!(status.success());
}
