//! Retunes through the daemon: stage, apply, validate, roll back, restart,
//! abort, kill -9.

use super::*;

#[test]
fn retune_step_stage_apply_validate_rollback_restart() {
    let (cfg, prefix, state) = retune_config("step");
    let daemon = spawn_daemon_logged(&cfg);
    let before = wait_status(&prefix, "fast", 10.0, settled);
    assert_eq!(before["retune"], "idle");
    // A second daemon on the same state dir and prefix is refused.
    let out = run(&["run", "--config", &cfg, "--duration", "1"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1));
    assert!(err.contains("in use by another fractune daemon"), "{err}");
    // ... without printing the banner of a daemon that never ran (issue #14).
    assert!(
        out.stdout.is_empty(),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
    assert_eq!(f(&before, "active_id"), 0.0);
    // Rejected requests get a clear error and change nothing.
    let (code, err) = run_err(&["ctl", "tune", "nosuch", "--prefix", &prefix]);
    assert_eq!(code, 1);
    assert!(err.contains("unknown axis `nosuch`"), "{err}");
    let (_, err) = run_err(&[
        "ctl",
        "tune",
        "fast",
        "--amplitude",
        "3",
        "--prefix",
        &prefix,
    ]);
    assert!(
        err.contains("amplitude 3 is above the envelope") && err.contains("max_amplitude 1"),
        "{err}"
    );
    let (_, err) = run_err(&["ctl", "apply", "fast", "--prefix", &prefix]);
    assert!(err.contains("nothing is staged"), "{err}");
    let same = axis_status(&prefix, "fast");
    assert_eq!(same["retune"], "idle");
    assert_eq!(f(&same, "stage_id"), 0.0);
    assert_eq!(f(&same, "setpoint"), 1.0);
    assert!(
        !state.join("axes/fast/stages").exists(),
        "no stage was made"
    );

    // Tune: a step test about the operating point, identified and designed.
    let staged = run_json(&[
        "ctl", "tune", "fast", "--method", "step", "--wait", "--json", "--prefix", &prefix,
    ]);
    assert_eq!(staged["retune"], "staged", "{staged}");
    assert_eq!(staged["gate_passed"], true, "{staged}");
    assert!((f(&staged, "staged_pm_deg") - 60.0).abs() < 1.0, "{staged}");
    let id = f(&staged, "stage_id");
    let dir = std::path::PathBuf::from(staged["report_dir"].as_str().expect("report dir"));
    for file in ["report.json", "experiment.csv", "experiment.svg"] {
        assert!(dir.join(file).exists(), "{file} in {}", dir.display());
    }
    let report = run_json(&["ctl", "report", "fast", "--json", "--prefix", &prefix]);
    assert_eq!(report["status"], "staged");
    assert_eq!(report["gate"]["passed"], true);
    assert_eq!(report["gate"]["basis"], "identified model");
    // The model identified from the live loop's record is the plant.
    let model = &report["experiment"]["estimates"]["model"];
    assert_eq!(model["kind"], "fopdt", "{model}");
    assert!(rel(f(model, "k"), 1.0) < 0.03, "{model}");
    assert!(rel(f(model, "tau"), 0.05) < 0.1, "{model}");
    assert!((f(model, "delay") - 0.01).abs() < 0.003, "{model}");
    let samples = std::fs::read_to_string(dir.join("experiment.csv")).expect("csv");
    assert!(samples.lines().count() > 1000);

    // Apply: bumpless, then the validation window passes.
    let watch = std::process::Command::new(fractune_e2e::fractune_bin())
        .args([
            "ctl", "watch", "fast", "--json", "--count", "3000", "--prefix", &prefix,
        ])
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("watch");
    std::thread::sleep(std::time::Duration::from_millis(300));
    let applied = run_json(&["ctl", "apply", "fast", "--json", "--prefix", &prefix]);
    assert_eq!(f(&applied, "active_id"), id, "{applied}");
    let samples = watch.wait_with_output().expect("watch ends");
    let rows: Vec<Value> = String::from_utf8_lossy(&samples.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("sample"))
        .collect();
    let warm = rows
        .iter()
        .position(|r| f(r, "flags") as u32 & 4 != 0)
        .expect("the warm-up shows in the flags");
    let worst_step = rows[warm..]
        .windows(2)
        .map(|w| (f(&w[1], "output") - f(&w[0], "output")).abs())
        .fold(0.0, f64::max);
    assert!(
        worst_step < 0.05,
        "output jumped by {worst_step} around the swap"
    );
    let validated = wait_status(&prefix, "fast", 6.0, |s| s["validating"] == false);
    assert_eq!(f(&validated, "active_id"), id);
    assert_eq!(validated["can_roll_back"], true);
    let applied_file: Value = serde_json::from_str(
        &std::fs::read_to_string(state.join("axes/fast/applied.json")).expect("applied.json"),
    )
    .expect("json");
    assert_eq!(applied_file["id"].as_f64(), Some(id));
    assert_eq!(applied_file["event"], "apply");

    // A second design, applied, then upset during validation: rolled back.
    wait_status(&prefix, "fast", 5.0, settled);
    let second = run_json(&[
        "ctl", "tune", "fast", "--wait", "--json", "--prefix", &prefix,
    ]);
    assert_eq!(second["retune"], "staged", "{second}");
    let id2 = f(&second, "stage_id");
    run_json(&["ctl", "apply", "fast", "--json", "--prefix", &prefix]);
    run_json(&[
        "ctl", "setpoint", "fast", "2", "--json", "--prefix", &prefix,
    ]);
    let back = wait_status(&prefix, "fast", 5.0, |s| f(s, "active_id") == id);
    assert_eq!(back["can_roll_back"], false);
    assert!(id2 > id);
    let applied_file: Value = serde_json::from_str(
        &std::fs::read_to_string(state.join("axes/fast/applied.json")).expect("applied.json"),
    )
    .expect("json");
    assert_eq!(applied_file["event"], "validation-rollback");
    let (_, err) = run_err(&["ctl", "rollback", "fast", "--prefix", &prefix]);
    assert!(err.contains("no previous controller"), "{err}");
    // The sine test → FO-KC path in the daemon too (one point: the gate
    // completes it on the simulated drive's plant).
    run_json(&[
        "ctl", "setpoint", "fast", "1", "--json", "--prefix", &prefix,
    ]);
    let sine = run_json(&[
        "ctl",
        "tune",
        "fast",
        "--method",
        "sine",
        "--wc",
        "20",
        "--pm",
        "60",
        "--amplitude",
        "0.3",
        "--wait",
        "--json",
        "--prefix",
        &prefix,
    ]);
    assert_eq!(sine["retune"], "staged", "{sine}");
    assert!((f(&sine, "staged_pm_deg") - 60.0).abs() < 0.5, "{sine}");
    assert_eq!(sine["gate_passed"], true, "{sine}");

    // SIGTERM: a clean exit; the restart loads the applied controller.
    let (status, _) = stop(daemon, "-TERM");
    assert!(status.success(), "SIGTERM exits 0");
    let daemon = spawn_daemon_logged(&cfg);
    let restarted = wait_status(&prefix, "fast", 5.0, |s| f(s, "ticks") > 100.0);
    assert_eq!(f(&restarted, "active_id"), id, "{restarted}");
    // A corrupt applied.json: reported, kept aside, the last good one used.
    let (status, _) = stop(daemon, "-TERM");
    assert!(status.success());
    std::fs::write(state.join("axes/fast/applied.json"), "{\"id\": 9, trunc").expect("corrupt");
    let daemon = spawn_daemon_logged(&cfg);
    let again = wait_status(&prefix, "fast", 5.0, |s| f(s, "ticks") > 100.0);
    assert_eq!(f(&again, "active_id"), id, "{again}");
    let (status, log) = stop(daemon, "-TERM");
    assert!(status.success());
    assert!(
        log.contains("applied.json is corrupt") && log.contains("using the last good one"),
        "{log}"
    );
    let kept = std::fs::read_dir(state.join("axes/fast"))
        .expect("dir")
        .flatten()
        .any(|e| {
            e.file_name()
                .to_string_lossy()
                .starts_with("applied.json.corrupt-")
        });
    assert!(kept, "the corrupt file is kept");
}

#[test]
fn retune_relay_on_the_servo_abort_and_kill_9() {
    let (cfg, prefix, state) = retune_config("relay");
    let daemon = spawn_daemon_logged(&cfg);
    wait_status(&prefix, "servo", 10.0, settled);
    let staged = run_json(&[
        "ctl", "tune", "servo", "--method", "relay", "--wc", "23", "--pm", "72", "--wait",
        "--json", "--prefix", &prefix,
    ]);
    assert_eq!(staged["retune"], "staged", "{staged}");
    assert!((f(&staged, "staged_pm_deg") - 72.0).abs() < 0.5, "{staged}");
    assert!(f(&staged, "staged_gm_db") > 6.0, "{staged}");
    assert_eq!(staged["gate_passed"], true);
    let id = f(&staged, "stage_id");
    let report = run_json(&["ctl", "report", "servo", "--json", "--prefix", &prefix]);
    // On the simulated drive's plant the design meets its spec.
    let pm = f(&report["verified"], "phase_margin_deg");
    assert!((pm - 72.0).abs() < 3.0, "verified PM {pm}");
    // The relay delays by whole samples (a 273-sample cycle here): the search
    // ends within 0.5 % of ωc or, once its bracket is below a sample, at the
    // nearest test within 4 % (G(jωc) is then interpolated to ωc).
    let omega = f(&report["experiment"]["estimates"], "omega");
    assert!((omega - 23.0).abs() < 0.04 * 23.0, "relay hit ω = {omega}");
    let applied = run_json(&["ctl", "apply", "servo", "--json", "--prefix", &prefix]);
    assert_eq!(f(&applied, "active_id"), id);

    // Abort: the controller is back at once, the retune is failed and recorded.
    // The settled flag can drop between a status and the request (the loop
    // is still absorbing the apply): ask again until the daemon takes it.
    let started = {
        let start = std::time::Instant::now();
        loop {
            wait_status(&prefix, "servo", 10.0, settled);
            let out = fractune_e2e::run(&["ctl", "tune", "servo", "--json", "--prefix", &prefix]);
            let err = String::from_utf8_lossy(&out.stderr).into_owned();
            if out.status.success() {
                break serde_json::from_slice::<Value>(&out.stdout).expect("JSON");
            }
            assert!(
                err.contains("not settled") && start.elapsed().as_secs() < 20,
                "{err}"
            );
        }
    };
    assert_eq!(started["retune"], "running", "{started}");
    let id2 = f(&started, "stage_id");
    // Issue #13: the status shows where the experiment is: its stage, test
    // k of n, elapsed of planned.
    let running = wait_status(&prefix, "servo", 3.0, |s| {
        s["mode"] == "experiment" && s["experiment"].is_object()
    });
    let x = &running["experiment"];
    assert_eq!(x["stage"], "relay-search", "{running}");
    assert_eq!(x["total"], 12, "{running}");
    assert!(
        x["text"]
            .as_str()
            .is_some_and(|t| t.starts_with("relay search, test ")),
        "{running}"
    );
    assert!(
        f(&running, "planned_s") > f(&running, "elapsed_s"),
        "{running}"
    );
    let (_, err) = run_err(&["ctl", "setpoint", "servo", "0.5", "--prefix", &prefix]);
    assert!(err.contains("an experiment runs"), "{err}");
    run_json(&["ctl", "abort", "servo", "--json", "--prefix", &prefix]);
    let after = wait_status(&prefix, "servo", 2.0, |s| s["mode"] == "controller");
    assert_eq!(after["retune"], "failed");
    assert!(
        after["message"]
            .as_str()
            .expect("message")
            .contains("aborted on request"),
        "{after}"
    );
    assert_eq!(f(&after, "active_id"), id);
    assert!(
        state
            .join(format!("axes/servo/stages/{id2}/failed.json"))
            .exists()
    );

    // kill -9, twice: each restart finds the dead daemon's IPC gone (it
    // refuses to start while another server holds the prefix), serves control
    // and telemetry, and reloads the applied controller.
    let (status, _) = stop(daemon, "-KILL");
    assert!(!status.success());
    let daemon = spawn_daemon_ready(&cfg);
    let (status, _) = stop(daemon, "-KILL");
    assert!(!status.success());
    let daemon = spawn_daemon_ready(&cfg);
    let back = wait_status(&prefix, "servo", 5.0, |s| f(s, "ticks") > 100.0);
    assert_eq!(f(&back, "active_id"), id);
    let out = fractune_e2e::run(&[
        "ctl", "watch", "servo", "--json", "--count", "50", "--prefix", &prefix,
    ]);
    let (status, log) = stop(daemon, "-TERM");
    assert!(
        out.status.success(),
        "telemetry after kill -9: {}\ndaemon: {log}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(status.success());
}
