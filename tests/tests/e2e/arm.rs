//! The multilink paper's arm as one live, coupled plant (`configs/arm.toml`):
//! two axes, one per joint, the paper's move streamed to both by `ctl
//! follow`, and a client that drops, delays and garbles samples on purpose.

use super::*;

/// `configs/arm.toml` under a prefix and state directory of its own.
fn arm_config(tag: &str) -> (String, String) {
    arm_config_with(tag, |t| t)
}

/// [`arm_config`] with the text edited by `edit` first.
fn arm_config_with(tag: &str, edit: impl Fn(String) -> String) -> (String, String) {
    shipped_config("arm.toml", tag, edit)
}

/// `key = value` of the joint's `[axis.controller]` in `configs/FILE`.
fn configured_gain(file: &str, joint: usize, key: &str) -> f64 {
    let text = std::fs::read_to_string(workspace_root().join("configs").join(file)).expect("read");
    let section = text
        .split("[axis.controller]")
        .nth(joint + 1)
        .expect("the joint's controller");
    config_value(section, key)
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("{key} of joint {} in {file}", joint + 1))
}

/// Streams the paper's move to both joints (`ctl follow --arm --json`),
/// writing the run's trace to `trace` when given.
fn follow_move(cfg: &str, csv: &std::path::Path, trace: Option<&std::path::Path>) -> Value {
    let mut c = std::process::Command::new(fractune_bin());
    c.args([
        "ctl",
        "--config",
        cfg,
        "follow",
        "joint1,joint2",
        csv.to_str().expect("utf8"),
        "--arm",
        "--lead-ms",
        "100",
        "--json",
    ]);
    if let Some(t) = trace {
        c.arg("--trace").arg(t);
    }
    command_json(&mut c)
}

#[test]
fn both_joints_of_the_live_arm_track_the_papers_move_under_load_and_the_pid_run_matches_offline() {
    // The designs `optimize` finds: the config carries the two-zone FOPID,
    // the baseline run the integer PID of the same search.
    let offline = run_json(&["optimize", "robot2link", "--seed", "1", "--json"]);
    let fo = &offline["fopid_two_zone"];
    for joint in 0..2 {
        let g = &fo["joints"][joint];
        let kp = f(g, "kp");
        for (key, want) in [
            ("kp", kp),
            ("ki", f(g, "ki") / kp),
            ("kd", f(g, "kd") / kp),
            ("lambda", f(fo, "lambda")),
            ("mu", f(fo, "mu")),
        ] {
            let got = configured_gain("arm.toml", joint, key);
            assert!(
                rel(got, want) < 1e-5,
                "joint {}: {key} = {got} in configs/arm.toml, optimize finds {want}",
                joint + 1
            );
        }
    }
    // …run as `optimize` ran it (the same realisation of s^-λ and s^μ).
    let text = std::fs::read_to_string(workspace_root().join("configs/arm.toml")).expect("read");
    let pinned: Vec<&str> = text.split("[axis.discretization]").skip(1).collect();
    assert_eq!(pinned.len(), 2, "both joints pin their discretisation");
    let how = &fo["discretization"];
    for section in pinned {
        let section = section.split("\n[").next().expect("section");
        assert_eq!(
            config_value(section, "method").as_deref(),
            how["method"].as_str(),
            "{section}"
        );
        for key in ["order", "wc_rad_s"] {
            let got: f64 = config_value(section, key)
                .and_then(|v| v.parse().ok())
                .unwrap_or_else(|| panic!("{key} in {section}"));
            assert_eq!(got, f(how, key), "{key}: {section}");
        }
    }
    // configs/arm-pid.toml carries the integer PID of the same search (the
    // offline loop's: derivative filtered at 5 ms).
    let pid = &offline["pid"];
    for joint in 0..2 {
        let g = &pid["joints"][joint];
        for key in ["kp", "ki", "kd"] {
            let got = configured_gain("arm-pid.toml", joint, key);
            assert!(
                rel(got, f(g, key)) < 1e-12,
                "joint {}: {key} = {got} in configs/arm-pid.toml, optimize finds {}",
                joint + 1,
                f(g, key)
            );
        }
        assert_eq!(configured_gain("arm-pid.toml", joint, "tf"), 0.005);
    }
    let dir = tempdir();
    let csv = dir.join("move.csv");
    let out = run(&["optimize", "arm-move"]);
    assert!(out.status.success());
    std::fs::write(&csv, &out.stdout).expect("write the move");
    let rows = String::from_utf8_lossy(&out.stdout).lines().count() - 1;
    assert_eq!(rows, 1501, "1.5 s at 1 kHz, both ends");

    let _load = Load::on_every_core();
    let mut live = Vec::new();
    for (tag, file) in [("fopid", "arm.toml"), ("pid", "arm-pid.toml")] {
        let (cfg, prefix) = shipped_config(file, tag, |t| t);
        let daemon = spawn_daemon_ready(&cfg);
        // At rest at the start pose before the move (the controllers hold
        // the arm against gravity).
        for axis in ["joint1", "joint2"] {
            wait_status(&prefix, axis, 20.0, |s| {
                f(s, "ticks") > 2000.0 && (f(s, "setpoint") - f(s, "measurement")).abs() < 0.01
            });
        }
        let v = follow_move(&cfg, &csv, Some(&dir.join(format!("{tag}.csv"))));
        for a in v["axes"].as_array().expect("axes") {
            let s = &a["stream"];
            assert_eq!(a["sent"], 1501, "{a}");
            for key in ["lost", "out_of_order", "out_of_range", "held"] {
                assert_eq!(s[key], 0, "{tag} {}: {key} in {a}", a["axis"]);
            }
            // Two samples due within one tick leave one of them superseded
            // (a tick late on a loaded machine takes the newest): most are
            // taken one by one, none is lost.
            assert!(f(s, "applied") >= 1000.0, "{tag}: {a}");
            assert_eq!(s["received"], 1501, "{tag}: {a}");
            assert_eq!(a["state"], "stopped", "{a}");
            // Held at the end pose.
            assert!(
                (f(a, "setpoint") - f(a, "measurement")).abs() < 0.01,
                "{tag}: {a}"
            );
        }
        let task = &v["task_space"];
        assert!(f(task, "ticks") >= 1400.0, "{v}");
        // The daemon's own task-space figures (both joints read at one
        // instant every supervisor cycle) tell the same run's story.
        for axis in ["joint1", "joint2"] {
            let s = axis_status(&prefix, axis);
            let own = &s["stream"]["task_space"];
            assert!(f(own, "samples") >= 100.0, "{tag} {axis}: {s}");
            for key in ["mse_x", "mse_y"] {
                let ratio = f(own, key) / f(task, key);
                assert!(
                    (0.5..2.0).contains(&ratio),
                    "{tag} {axis}: daemon {key} {} vs follow's {}",
                    f(own, key),
                    f(task, key)
                );
            }
        }
        assert!(
            f(task, "max_error_m") < 0.01,
            "{tag}: within 1 cm all along: {v}"
        );
        let (status, log) = stop(daemon, "-TERM");
        assert!(status.success(), "{log}");
        eprintln!("{tag}: live task space {task}");
        live.push(task.clone());
    }
    let (fo_live, pid_live) = (&live[0], &live[1]);
    // The integer PID's run agrees with the offline simulation of the same
    // design (which starts with its integrators holding the arm exactly).
    // (Measured: within 0.3 % on a quiet run, 10 % under a loaded CI run: a
    // tick that comes late takes the newest due sample and skips one.)
    for (key, tol) in [("mse_x", 0.15), ("mse_y", 0.25)] {
        let (l, o) = (f(pid_live, key), f(pid, key));
        assert!(
            rel(l, o) < tol,
            "PID {key}: live {l:.3e}, offline {o:.3e} (tolerance {tol})"
        );
    }
    // So does the FOPID's, run as `optimize` ran it (integral action kept:
    // held at the start pose with no standing error, as offline).
    for (key, tol) in [("mse_x", 0.15), ("mse_y", 0.25)] {
        let (l, o) = (f(fo_live, key), f(fo, key));
        assert!(
            rel(l, o) < tol,
            "FOPID {key}: live {l:.3e}, offline {o:.3e} (tolerance {tol})"
        );
    }
    // The report page of both runs, from their traces: the same figures
    // as `ctl follow` gave, the ratio, the offline ones beside them.
    let offline_json = dir.join("optimize.json");
    std::fs::write(&offline_json, offline.to_string()).expect("write");
    let page = dir.join("arm.html");
    let r = run_json(&[
        "optimize",
        "arm-report",
        "--run",
        &format!("PID={}", dir.join("pid.csv").display()),
        "--run",
        &format!("FOPID={}", dir.join("fopid.csv").display()),
        "--offline",
        offline_json.to_str().expect("utf8"),
        "--out",
        page.to_str().expect("utf8"),
        "--json",
    ]);
    let shown = r["runs"].as_array().expect("runs");
    for (i, live) in [(0, pid_live), (1, fo_live)] {
        for key in ["mse_x", "mse_y", "max_error_m"] {
            assert!(
                rel(f(&shown[i], key), f(live, key)) < 1e-9,
                "{key}: {r} vs {live}"
            );
        }
        assert_eq!(shown[i]["ticks"], live["ticks"], "{r}");
    }
    assert!(
        rel(
            f(&shown[1], "ratio_x"),
            f(fo_live, "mse_x") / f(pid_live, "mse_x")
        ) < 1e-9
    );
    assert!(
        rel(f(&shown[1]["offline"], "mse_y"), f(fo, "mse_y")) < 1e-12,
        "{r}"
    );
    assert!(
        rel(f(&shown[0]["offline"], "mse_x"), f(pid, "mse_x")) < 1e-12,
        "{r}"
    );
    let html = std::fs::read_to_string(&page).expect("page");
    assert_eq!(html.matches("<svg").count(), 2, "the path and the traces");
    assert!(
        html.contains("FOPID") && html.contains("x / PID"),
        "{html:.2000}"
    );
    // Table 5's ordering in both axes: the FOPID tracks better in x and in y
    // (measured: MSE × 0.53 in x, × 0.69 in y quiet, × 0.76 under CI's load).
    for (key, factor) in [("mse_x", 0.7), ("mse_y", 0.9)] {
        assert!(
            f(fo_live, key) < factor * f(pid_live, key),
            "FOPID {key} {} vs PID {key} {}",
            f(fo_live, key),
            f(pid_live, key)
        );
    }
}

#[test]
fn a_client_that_drops_delays_and_garbles_samples_is_counted_by_rule_and_the_stopped_stream_holds()
{
    if !python_with_iceoryx2() {
        return;
    }
    let port = free_port();
    let (cfg, prefix) = arm_config_with("counting", |t| {
        t.replace(
            "log_format = \"text\"",
            &format!("log_format = \"text\"\nmetrics_listen = \"127.0.0.1:{port}\""),
        )
    });
    let daemon = spawn_daemon_ready(&cfg);
    let _load = Load::on_every_core();
    let out = python_client(&[
        workspace_root()
            .join("tests/python/follow_check.py")
            .to_str()
            .expect("utf8"),
        "--prefix",
        &prefix,
    ])
    .output()
    .expect("python3");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).expect("JSON");
    let (one, two) = (&v["joint1"], &v["joint2"]);
    let sent = |a: &Value| a["sent"].as_u64().expect("sent");
    // joint 1: its last 5 samples held back 300 ms (past the 200 ms lead: late), one
    // out of its joint limits, one sent twice (the repeat is out of order).
    assert_eq!(one["stream"]["late"], 5, "{one}");
    assert_eq!(one["stream"]["out_of_range"], 1, "{one}");
    assert_eq!(one["stream"]["out_of_order"], 1, "{one}");
    assert_eq!(one["stream"]["lost"], 0, "{one}");
    // joint 2: every 10th sample dropped, the last one sent.
    let dropped = v["samples"].as_u64().expect("n") - sent(two);
    assert!(dropped >= 20, "{v}");
    assert_eq!(two["stream"]["lost"].as_u64(), Some(dropped), "{two}");
    for key in ["late", "out_of_range", "out_of_order"] {
        assert_eq!(two["stream"][key], 0, "{key}: {two}");
    }
    // Tracked while it streamed: joint 2 over the whole second (its stream
    // never paused), joint 1 since its late samples restarted it (a pause
    // beyond stream_timeout_ms ends a stream).
    for a in [one, two] {
        let rms = f(&a["stream"], "mse").sqrt();
        assert!(rms < 0.005, "rms tracking error {rms} rad: {a}");
    }
    assert!(f(&two["stream"], "error_ticks") >= 1000.0, "{two}");
    // Stopped: each holds its last sample, and status says so.
    for (a, want) in [(one, f(&v, "last1")), (two, f(&v, "last2"))] {
        assert_eq!(a["stream"]["state"], "stopped", "{a}");
        assert!((f(a, "setpoint") - want).abs() < 1e-12, "{a}");
    }
    // The metrics say the same (the board is refreshed every 100 ms).
    let lost = two["stream"]["lost"].as_f64().expect("lost");
    wait_metric(
        port,
        "fractune_stream_lost_samples_total{axis=\"joint2\"}",
        5.0,
        |v| v == lost,
    );
    wait_metric(
        port,
        "fractune_stream_late_samples_total{axis=\"joint1\"}",
        5.0,
        |v| v == 5.0,
    );
    wait_metric(
        port,
        "fractune_stream_dropped_samples_total{axis=\"joint1\"}",
        5.0,
        |v| v == 2.0,
    );
    wait_metric(
        port,
        "fractune_stream_following{axis=\"joint1\"}",
        5.0,
        |v| v == 0.0,
    );
    let line =
        String::from_utf8_lossy(&run(&["ctl", "status", "joint2", "--prefix", &prefix]).stdout)
            .into_owned();
    assert!(line.contains("stream stopped (holding"), "{line}");
    let (status, log) = stop(daemon, "-TERM");
    assert!(status.success(), "{log}");
}

#[test]
fn a_retune_of_joint_1_is_aborted_when_joint_2_feels_more_than_its_envelope_and_names_it() {
    // Joint 2's envelope tight enough that joint 1's relay test pushes it out.
    // (Its own retune amplitude, a reference offset, must fit inside it.)
    let (cfg, prefix) = arm_config_with("coupled", |t| {
        let at = t.rfind("max_deviation = 0.3").expect("joint 2's envelope");
        let t = format!(
            "{}max_deviation = 0.0001{}",
            &t[..at],
            &t[at + "max_deviation = 0.3".len()..]
        );
        let at = t.rfind("amplitude = 0.02").expect("joint 2's amplitude");
        format!(
            "{}amplitude = 0.00005{}",
            &t[..at],
            &t[at + "amplitude = 0.02".len()..]
        )
    });
    let _load = Load::on_every_core();
    let daemon = spawn_daemon_ready(&cfg);
    let before = wait_status(&prefix, "joint2", 20.0, |s| f(s, "ticks") > 2000.0);
    let out = run(&[
        "ctl", "--prefix", &prefix, "tune", "joint1", "--method", "relay", "--wait",
    ]);
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(!out.status.success(), "{text}");
    let one = wait_status(&prefix, "joint1", 10.0, |s| s["retune"] == "failed");
    let message = one["message"].as_str().unwrap_or_default();
    assert!(
        message.contains("experiment aborted: coupled axis `joint2` (arm `arm`)")
            && message.contains("beyond its max_deviation 0.0001"),
        "{one}"
    );
    assert_eq!(one["mode"], "controller", "{one}");
    // Joint 2 never left its controller, and is back where it stood.
    let two = wait_status(&prefix, "joint2", 10.0, |s| {
        (f(s, "measurement") - f(&before, "measurement")).abs() < 0.002
    });
    assert_eq!(two["mode"], "controller", "{two}");
    assert_eq!(two["retune"], "idle", "{two}");
    let (status, log) = stop(daemon, "-TERM");
    assert!(status.success(), "{log}");
}

/// Joint 2's trajectory for the retune test: a 0.1 rad, 0.25 Hz sine about
/// its setpoint for `secs`, at 100 Hz (`t,joint2`).
fn joint2_sway(setpoint: f64, secs: f64) -> String {
    let mut csv = String::from("t,joint2\n");
    for k in 0..=(secs * 100.0) as usize {
        let t = k as f64 * 0.01;
        let y = setpoint + 0.1 * (std::f64::consts::TAU * 0.25 * t).sin();
        csv.push_str(&format!("{t:.2},{y:.6}\n"));
    }
    csv
}

/// `configs/{file}` under a prefix and state directory of its own, with
/// `edit` applied.
fn shipped_config(file: &str, tag: &str, edit: impl Fn(String) -> String) -> (String, String) {
    let dir = tempdir();
    let prefix = format!("fractune-e2e-arm-{tag}-{}", std::process::id());
    let text =
        edit(std::fs::read_to_string(workspace_root().join("configs").join(file)).expect(file));
    let text: String = text
        .lines()
        .map(|l| {
            if l.starts_with("ipc_prefix = ") {
                format!("ipc_prefix = \"{prefix}\"\n")
            } else if l.starts_with("state_dir = ") {
                format!("state_dir = \"{}\"\n", dir.join("state").display())
            } else {
                format!("{l}\n")
            }
        })
        .collect();
    let path = dir.join(file);
    std::fs::write(&path, text).expect("write");
    (path.to_str().expect("utf8").to_string(), prefix)
}

/// The live case: joint 1 retuned (`configs/arm.toml`'s sine,
/// through its controller) while joint 2 follows a trajectory, under load on
/// every core. The experiment completes with joint 1 held throughout (the
/// measured joint response agrees with the model at the pose: the answer
/// known without the experiment), the gate names the pose it checked,
/// joint 2 tracks inside its envelope the whole time, and the apply
/// validates without a bump on either joint.
#[test]
fn a_retune_of_joint_1_while_joint_2_follows_a_trajectory_completes_and_the_apply_validates() {
    let (cfg, prefix) = arm_config("retune");
    let _load = Load::on_every_core();
    let daemon = spawn_daemon_ready(&cfg);
    retune_joint_1_while_joint_2_sways(&cfg, &prefix, 35.0, 0.05);
    let (status, log) = stop(daemon, "-TERM");
    assert!(status.success(), "{log}");
}

/// The arm over Modbus TCP on loopback: `sim-drive --plant arm2` serves
/// its two joints as units 1 and 2 of one server (`configs/arm-modbus.toml`,
/// 100 Hz), both joints hold the arm, and the same retune of joint 1 while
/// joint 2 sways completes and validates, under load on every core. The
/// measured joint response carries the link's delay (a transport tick at
/// 100 Hz is ~6° at 10 rad/s): within 20 % of the model.
#[test]
fn the_arm_over_modbus_tcp_as_two_units_holds_and_retunes_joint_1_while_joint_2_sways() {
    let _load = Load::on_every_core();
    let (_peer, ready) =
        super::drives::spawn_sim_drive(&["--plant", "arm2", "--modbus-tcp", "127.0.0.1:0"]);
    assert_eq!(ready["unit_ids"], serde_json::json!([1, 2]), "{ready}");
    let address = ready["modbus_tcp"].as_str().expect("address").to_string();
    let (cfg, prefix) = shipped_config("arm-modbus.toml", "modbus", |t| {
        t.replace("127.0.0.1:5021", &address)
    });
    let daemon = spawn_daemon_ready(&cfg);
    retune_joint_1_while_joint_2_sways(&cfg, &prefix, 45.0, 0.2);
    let (status, log) = stop(daemon, "-TERM");
    assert!(status.success(), "{log}");
}

/// The same over vcan in the guest: the arm as two CiA 402 nodes of one bus
/// (`configs/arm-canopen.toml`, one SYNC per period for both).
#[test]
fn vcan_the_arm_as_two_cia402_nodes_holds_and_retunes_joint_1_while_joint_2_sways() {
    let Some(iface) = super::drives::vcan() else {
        return;
    };
    let (_peer, ready) =
        super::drives::spawn_sim_drive(&["--plant", "arm2", "--can", &iface, "--node-id", "1"]);
    assert_eq!(ready["node_ids"], serde_json::json!([1, 2]), "{ready}");
    let (cfg, prefix) = shipped_config("arm-canopen.toml", "can", |t| {
        t.replace("interface = \"vcan0\"", &format!("interface = \"{iface}\""))
    });
    let daemon = spawn_daemon_ready(&cfg);
    retune_joint_1_while_joint_2_sways(&cfg, &prefix, 60.0, 0.2);
    let (status, log) = stop(daemon, "-TERM");
    assert!(status.success(), "{log}");
}

/// Joint 2 follows a sway of `secs` while joint 1 is retuned (its config's
/// method, through the controller) and the design applied: the measured
/// joint response within `tolerance` of the model at the pose the gate
/// names, the gate passes, the apply validates, joint 2 inside its
/// envelope throughout.
fn retune_joint_1_while_joint_2_sways(cfg: &str, prefix: &str, secs: f64, tolerance: f64) {
    let one = wait_status(prefix, "joint1", 60.0, |s| {
        f(s, "ticks") > 200.0 && settled(s)
    });
    wait_status(prefix, "joint2", 30.0, settled);
    let sp2 = f(&axis_status(prefix, "joint2"), "setpoint");
    let dir = tempdir();
    let csv = dir.join("sway.csv");
    std::fs::write(&csv, joint2_sway(sp2, secs)).expect("write the trajectory");
    let follow = std::process::Command::new(fractune_bin())
        .args(["ctl", "--config", cfg, "follow", "joint2"])
        .arg(&csv)
        .args(["--lead-ms", "100", "--json"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("ctl follow");
    wait_status(prefix, "joint2", 10.0, |s| {
        s["stream"]["state"] == "following"
    });
    let tune = run(&[
        "ctl", "--prefix", prefix, "tune", "joint1", "--wait", "--json",
    ]);
    let text = String::from_utf8_lossy(&tune.stdout).into_owned();
    assert!(
        tune.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&tune.stderr)
    );
    let staged: Value = serde_json::from_str(&text).expect("json");
    assert_eq!(staged["retune"], "staged", "{staged}");
    assert_eq!(staged["gate_passed"], true, "{staged}");
    // The report: the joint's response measured through the controller
    // against the model at the pose the gate names.
    let report: Value = serde_json::from_str(
        &std::fs::read_to_string(
            std::path::Path::new(staged["report_dir"].as_str().expect("dir")).join("report.json"),
        )
        .expect("report"),
    )
    .expect("report json");
    let checked_on = report["checked_on"]
        .as_str()
        .unwrap_or_default()
        .to_string();
    assert!(
        checked_on.starts_with("joint 1 of arm `arm` linearised at its pose")
            && checked_on.contains("β1 = "),
        "{checked_on}"
    );
    let beta: f64 = checked_on
        .rsplit("β1 = ")
        .next()
        .and_then(|t| t.split(' ').next())
        .and_then(|t| t.parse().ok())
        .expect("the pose");
    assert!((beta - f(&one, "setpoint")).abs() < 0.01, "{checked_on}");
    // 1/(D11 s² + c s + ∂G1/∂β1) at ωc, D11 = (7/12 m1 + m2 + m3) l1²,
    // ∂G1/∂β1 = −(m1/2 + m2 + m3) g l1 sin β1 (eq. 13a, 13c, the paper's arm).
    let (l1, w) = (0.425, f(&report["request"], "wc_rad_s"));
    let d11 = (7.0 / 12.0 * 10.0 + 6.0 + 2.0) * l1 * l1;
    let k1 = -(5.0 + 6.0 + 2.0) * 9.81 * l1 * beta.sin();
    let (re, im) = (k1 - d11 * w * w, 0.5 * w);
    let model = [re / (re * re + im * im), -im / (re * re + im * im)];
    let p = &report["experiment"]["estimates"]["plant_response"];
    let measured = [p[0].as_f64().expect("re"), p[1].as_f64().expect("im")];
    let err = ((measured[0] - model[0]).powi(2) + (measured[1] - model[1]).powi(2)).sqrt()
        / (model[0].powi(2) + model[1].powi(2)).sqrt();
    eprintln!("joint 1 at {w} rad/s: measured {measured:?}, model {model:?}, error {err:.4}");
    assert!(err < tolerance, "measured {measured:?} vs model {model:?}");
    assert_eq!(report["request"]["through_controller"], true, "{report}");
    assert_eq!(report["gate"]["stable"], true, "{}", report["gate"]);
    // Also checked on the coupled arm (both joints, the off-diagonal
    // inertia) at the pose, joint 2 under its running controller: named.
    let coupled = report["gate"]["checks"]
        .as_array()
        .and_then(|c| {
            c.iter().find(|c| {
                c["name"]
                    .as_str()
                    .is_some_and(|n| n.starts_with("stability of arm `arm` at its pose (β1 = "))
            })
        })
        .unwrap_or_else(|| panic!("the coupled check: {}", report["gate"]));
    assert_eq!(coupled["passed"], true, "{coupled}");
    assert!(
        coupled["name"]
            .as_str()
            .is_some_and(|n| n.contains("`joint2` under its running controller")),
        "{coupled}"
    );
    // Joint 2 kept tracking through the experiment, inside its envelope.
    let two = axis_status(prefix, "joint2");
    assert_eq!(two["mode"], "controller", "{two}");
    assert_eq!(two["stream"]["state"], "following", "{two}");
    let max2 = f(&two["stream"], "max_error");
    assert!(
        max2 < 0.3,
        "joint 2's error reached {max2} (max_deviation 0.3)"
    );
    // The apply: validated, joint 1 without a bump, joint 2 undisturbed.
    let apply = run(&[
        "ctl", "--prefix", prefix, "apply", "joint1", "--wait", "--json",
    ]);
    let text = String::from_utf8_lossy(&apply.stdout).into_owned();
    assert!(
        apply.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&apply.stderr)
    );
    let after = wait_status(prefix, "joint1", 20.0, |s| s["outcome"] == "validated");
    assert_eq!(f(&after, "active_id"), f(&staged, "stage_id"), "{after}");
    let two = axis_status(prefix, "joint2");
    let max2_after = f(&two["stream"], "max_error");
    eprintln!("joint 2 max |e| while following: {max2:.5} before the apply, {max2_after:.5} after");
    // (Its envelope is 0.3; a bump of the switch on either joint would
    // raise joint 2's largest error over what the sway alone gave it.)
    assert!(
        max2_after <= 1.5 * max2 + 0.002,
        "joint 2's error reached {max2_after} after the apply ({max2} before)"
    );
    assert_eq!(two["mode"], "controller", "{two}");
    let out = follow.wait_with_output().expect("follow ends");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let followed: Value = serde_json::from_slice(&out.stdout).expect("follow json");
    eprintln!("follow: {followed}");
}
