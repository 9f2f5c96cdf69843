//! The daemon against real drive protocols: `fractune sim-drive` served on
//! Modbus TCP (loopback) and Modbus RTU (a pty), third-party peers, faults.

use super::*;
use std::io::BufRead as _;

/// `dir/servo4.toml`: the relay paper's servo four times faster,
/// 0.55 e^{-0.0125 s}/(s(0.15 s + 1)).
fn write_servo4(dir: &std::path::Path) -> String {
    let path = dir.join("servo4.toml");
    std::fs::write(
        &path,
        "kind = \"tf\"\nnum = [0.55]\nden = [0.15, 1.0, 0.0]\ndelay = 0.0125\n",
    )
    .expect("plant");
    path.display().to_string()
}

/// A running `fractune sim-drive` and what it printed when it started serving.
pub(super) fn spawn_sim_drive(args: &[&str]) -> (Daemon, Value) {
    // A Modbus stand-in on this (loaded) host gets real-time priority, as a
    // drive's own hardware would not be slowed by it; the CAN peers run in
    // the emulated guest, where real-time threads would starve the rest.
    let modbus = args.iter().any(|a| a.starts_with("--modbus"));
    let mut child = std::process::Command::new(fractune_e2e::fractune_bin())
        .arg("sim-drive")
        .args(args)
        .args(if modbus {
            &["--realtime-priority", "70"][..]
        } else {
            &[][..]
        })
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::inherit())
        .spawn()
        .expect("start sim-drive");
    let stdout = child.stdout.take().expect("stdout");
    let guard = Daemon(Some(child), String::new());
    let mut line = String::new();
    std::io::BufReader::new(stdout)
        .read_line(&mut line)
        .expect("sim-drive's ready line");
    let ready: Value = serde_json::from_str(line.trim()).expect("ready JSON");
    (guard, ready)
}

/// A one-axis config for the servo4 plant behind a Modbus drive (`drive`:
/// the transport keys; `tables`: more `[axis.drive.*]` tables).
fn modbus_config(
    dir: &std::path::Path,
    prefix: &str,
    rate_hz: f64,
    drive: &str,
    tables: &str,
    max_duration_s: f64,
) -> String {
    let model = write_servo4(dir);
    let text = format!(
        r#"[daemon]
state_dir = "{state}"
ipc_prefix = "{prefix}"
metrics_listen = "127.0.0.1:{metrics}"

[[axis]]
name = "servo"
rate_hz = {rate_hz}
output_min = -10.0
output_max = 10.0
setpoint = 1.0
setpoint_min = -5.0
setpoint_max = 5.0

[axis.drive]
{drive}
# Generous for a loaded 2-core CI machine running every test at once.
timeout_ms = 50.0
model = "{model}"
enable_coil = 0

[axis.drive.feedback]
table = "input"
address = 0
type = "f32"

[axis.drive.command]
table = "holding"
address = 2
type = "i32"
scale = 0.0001

{tables}
# The relay paper's servo design, time-scaled for the 4x faster plant.
[axis.controller]
kind = "pi-lambda-d-mu"
k_prime = 5.0236
x = 0.0069646
lambda1 = 0.1086957
lambda = 1.1648
lambda2 = 0.9030363
mu = 1.192

[axis.discretization]
wc_rad_s = 9.2

[axis.safety]
comm_timeout_ms = 300.0
safe_output = 0.0
max_amplitude = 2.0
max_deviation = 1.0
max_duration_s = {max_duration_s}

[axis.tuning]
method = "relay"
wc_rad_s = 9.2
pm_deg = 72.0
amplitude = 1.0

[axis.apply]
min_pm_deg = 45.0
min_gm_db = 6.0
"#,
        state = dir.join("state").display(),
        metrics = free_port(),
    );
    let cfg = dir.join("modbus.toml");
    std::fs::write(&cfg, text).expect("config");
    cfg.display().to_string()
}

/// The whole story over one transport: the loop tracks through the drive,
/// a relay autotune completes, passes the gate on the model and applies; the
/// drive dies → the safe state within the comm timeout; it comes back → the
/// link reconnects, a re-arm resumes control.
fn relay_tune_and_drive_loss(prefix: &str, cfg: &str, restart: impl Fn() -> Daemon) {
    // Where the config serves metrics, the drive's health shows there too.
    let metrics_port = config_value(
        &std::fs::read_to_string(cfg).expect("config"),
        "metrics_listen",
    )
    .and_then(|a| a.rsplit_once(':').and_then(|(_, p)| p.parse::<u16>().ok()));
    let sim = restart();
    let daemon = spawn_daemon_ready(cfg);
    let s = wait_status(prefix, "servo", 20.0, settled);
    assert_eq!(s["drive"]["connected"], true, "{s}");
    // On a loaded machine the simulated peer may miss a first timeout while
    // the link comes up: what counts is that it is up and delivering.
    assert!(f(&s["drive"], "samples") > 0.0, "{s}");
    let staged = run_json(&[
        "ctl", "tune", "servo", "--method", "relay", "--wait", "--json", "--prefix", prefix,
    ]);
    assert_eq!(staged["retune"], "staged", "{staged}");
    assert!((f(&staged, "staged_pm_deg") - 72.0).abs() < 1.0, "{staged}");
    assert_eq!(staged["gate_passed"], true, "{staged}");
    let report = run_json(&["ctl", "report", "servo", "--json", "--prefix", prefix]);
    assert_eq!(report["checked_on"], "configured model", "{report}");
    // The relay saw the plant through the link: its frequency is ωc within
    // the sample resolution, and the design checks out on the model.
    let omega = f(&report["experiment"]["estimates"], "omega");
    assert!((omega - 9.2).abs() < 0.06 * 9.2, "relay hit ω = {omega}");
    // The relay measured the loop through the link, a tick or so of extra
    // delay (≤ 20 ms: ≤ 10.5° at 9.2 rad/s) that the delay-free model lacks:
    // on the model the design has that much more phase margin.
    let pm = f(&report["verified"], "phase_margin_deg");
    assert!(pm > 70.0 && pm < 72.0 + 12.0, "PM on the model {pm}");
    let id = f(&staged, "stage_id");
    let applied = run_json(&["ctl", "apply", "servo", "--json", "--prefix", prefix]);
    assert_eq!(f(&applied, "active_id"), id);
    wait_status(prefix, "servo", 20.0, settled);

    // The drive dies: safe state (the link reports it), no panic.
    drop(sim);
    let t0 = std::time::Instant::now();
    let safe = wait_status(prefix, "servo", 2.0, |s| s["mode"] == "safe");
    assert!(
        t0.elapsed().as_secs_f64() < 1.5,
        "safe after {:?}",
        t0.elapsed()
    );
    // Stale feedback, or (CAN) the node's heartbeat lost first.
    let message = safe["message"].as_str().expect("message");
    assert!(
        message.contains("no fresh feedback") || message.contains("reports a fault"),
        "{safe}"
    );
    let down = wait_status(prefix, "servo", 2.0, |s| s["drive"]["connected"] == false);
    assert!(f(&down["drive"], "errors") > 0.0, "{down}");
    if let Some(port) = metrics_port {
        // What FractuneDriveDisconnected and FractuneAxisInSafeState alert on.
        wait_metric(port, "fractune_drive_connected{axis=\"servo\"}", 2.0, |v| {
            v == 0.0
        });
        wait_metric(port, "fractune_axis_safe_state{axis=\"servo\"}", 2.0, |v| {
            v == 1.0
        });
        wait_metric(
            port,
            "fractune_axis_mode{axis=\"servo\",mode=\"safe\"}",
            2.0,
            |v| v == 1.0,
        );
        wait_metric(
            port,
            "fractune_drive_errors_total{axis=\"servo\"}",
            2.0,
            |v| v > 0.0,
        );
    }
    let (_, err) = run_err(&["ctl", "rearm", "servo", "--prefix", prefix]);
    assert!(err.contains("not healthy"), "{err}");

    // It comes back: the link reconnects by itself, a re-arm resumes control.
    let _sim = restart();
    let reconnected =
        |s: &Value| s["drive"]["connected"] == true && f(&s["drive"], "connects") >= 2.0;
    let t0 = std::time::Instant::now();
    let up = loop {
        let s = axis_status(prefix, "servo");
        if reconnected(&s) {
            break s;
        }
        if t0.elapsed().as_secs() > 10 {
            let (_, log) = stop(daemon, "-TERM");
            panic!("no reconnect within 10 s: {s}\ndaemon log:\n{log}");
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    };
    assert_eq!(up["mode"], "safe", "no re-arm by itself: {up}");
    if let Some(port) = metrics_port {
        wait_metric(port, "fractune_drive_connected{axis=\"servo\"}", 2.0, |v| {
            v == 1.0
        });
        wait_metric(
            port,
            "fractune_drive_reconnects_total{axis=\"servo\"}",
            2.0,
            |v| v >= 1.0,
        );
    }
    run_json(&["ctl", "rearm", "servo", "--json", "--prefix", prefix]);
    let back = wait_status(prefix, "servo", 20.0, settled);
    assert_eq!(back["mode"], "controller");
    assert_eq!(
        f(&back, "active_id"),
        id,
        "the applied controller runs again"
    );
    let (status, log) = stop(daemon, "-TERM");
    assert!(status.success(), "{log}");
}

#[test]
fn modbus_tcp_drive_relay_tune_and_drive_loss() {
    let dir = tempdir();
    let prefix = format!("fractune-e2e-mbtcp-{}", std::process::id());
    let plant = write_servo4(&dir);
    // An ephemeral port, then the same one for the restarted drive.
    let port = {
        let l = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
        l.local_addr().expect("addr").port()
    };
    let address = format!("127.0.0.1:{port}");
    let cfg = modbus_config(
        &dir,
        &prefix,
        200.0,
        &format!("kind = \"modbus-tcp\"\naddress = \"{address}\""),
        "[axis.drive.status]\ntable = \"input\"\naddress = 2\nfault_mask = 8\n",
        // Room for a slow search when every test runs at once on 2 cores.
        150.0,
    );
    relay_tune_and_drive_loss(&prefix, &cfg, || {
        let (sim, ready) = spawn_sim_drive(&["--plant", &plant, "--modbus-tcp", &address]);
        assert_eq!(ready["modbus_tcp"], address.as_str(), "{ready}");
        sim
    });
}

#[test]
fn modbus_rtu_drive_relay_tune_and_drive_loss() {
    let dir = tempdir();
    let prefix = format!("fractune-e2e-mbrtu-{}", std::process::id());
    let plant = write_servo4(&dir);
    let link = dir.join("tty");
    let link = link.to_str().expect("utf8").to_string();
    let cfg = modbus_config(
        &dir,
        &prefix,
        100.0,
        &format!("kind = \"modbus-rtu\"\nport = \"{link}\"\nbaud = 921600"),
        "",
        // Half the samples a relay period of TCP's, and a loaded CI machine:
        // the search may need many tests.
        250.0,
    );
    // 100 Hz is allowed at 921 600 baud but close to the line's limit.
    let out = run(&["check-config", &cfg]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}");
    assert!(
        text.contains("warning: axis `servo`: the RTU line"),
        "{text}"
    );
    relay_tune_and_drive_loss(&prefix, &cfg, || {
        let (sim, ready) =
            spawn_sim_drive(&["--plant", &plant, "--modbus-rtu", &format!("pty:{link}")]);
        assert!(
            ready["modbus_rtu"]
                .as_str()
                .expect("path")
                .starts_with("/dev/pts/"),
            "{ready}"
        );
        sim
    });
    // 200 Hz is more than an RTU line carries (1.75 ms of silence after each
    // of the four frames of a tick): refused with the figure.
    let text = std::fs::read_to_string(&cfg).expect("config");
    std::fs::write(&cfg, text.replace("rate_hz = 100", "rate_hz = 200")).expect("write");
    let (_, err) = run_err(&["check-config", &cfg]);
    assert!(
        err.contains("axis[0].rate_hz: 200 Hz needs") && err.contains("at most 134 Hz"),
        "{err}"
    );
}

/// Whether `python3` has pymodbus; without it the interop test is skipped
/// with a notice unless `FRACTUNE_REQUIRE_PYTHON=1` (set by `.ci/run`,
/// which installs it) makes it fail.
pub(super) fn python_with(module: &str) -> bool {
    let ok = std::process::Command::new("python3")
        .args(["-c", &format!("import {module}")])
        .status()
        .is_ok_and(|s| s.success());
    if !ok {
        assert!(
            std::env::var("FRACTUNE_REQUIRE_PYTHON").is_err(),
            "FRACTUNE_REQUIRE_PYTHON is set but python3 cannot import {module}"
        );
        fractune_e2e::skip(
            &format!("python3 cannot import {module}"),
            "pip install pymodbus[serial]==3.16.1 python-can==4.6.1 canopen==2.3.0",
        );
    } else {
        fractune_e2e::ran();
    }
    ok
}

#[test]
fn pymodbus_reads_and_writes_the_sim_drive_over_tcp_and_rtu() {
    if !python_with("pymodbus") {
        return;
    }
    let (_sim, ready) = spawn_sim_drive(&[
        "--plant",
        "servo",
        "--modbus-tcp",
        "127.0.0.1:0",
        "--modbus-rtu",
        "pty",
    ]);
    let script = workspace_root().join("tests/python/modbus_peer_check.py");
    for (flag, at) in [
        ("--tcp", ready["modbus_tcp"].as_str().expect("tcp")),
        ("--rtu", ready["modbus_rtu"].as_str().expect("rtu")),
    ] {
        let out = std::process::Command::new("python3")
            .arg(&script)
            .args([flag, at])
            .output()
            .expect("python3");
        assert!(
            out.status.success(),
            "{flag}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: Value = serde_json::from_slice(&out.stdout).expect("JSON");
        // At rest (or back at rest after the previous transport's check):
        // disabled, no fault; the plant clock runs.
        assert_eq!(v["status0"], 0, "{flag}: {v}");
        assert_eq!(v["command"], 0.5, "{flag}: {v}");
        assert_eq!(v["coil"], true, "{flag}: {v}");
        assert_eq!(v["status1"], 1, "{flag}: enabled, {v}");
        let dt = (f(&v, "time1_ms") - f(&v, "time0_ms")) * 1e-3;
        assert!(dt > 0.25 && dt < 1.0, "{flag}: plant time moved {dt} s");
        // The servo integrates: 0.5 in for ~0.3 s moves y by about 0.55·0.5·(dt − 0.6·(1 − e^{−dt/0.6})).
        let dy = f(&v, "y1") - f(&v, "y0");
        assert!(dy > 0.005 && dy < 0.1, "{flag}: y moved {dy}");
        assert!((f(&v, "y1_i32") - f(&v, "y1")).abs() < 2e-4, "{flag}: {v}");
        assert_eq!(v["exception"], 2, "{flag}: illegal data address, {v}");
    }
}

/// The CAN interface of the vcan suite (`tests/vcan/run`), or `None`:
/// skipped outside it.
pub(super) fn vcan() -> Option<String> {
    let iface = std::env::var("FRACTUNE_CAN_IFACE").ok();
    if iface.is_none() {
        fractune_e2e::skip(
            "no vcan interface (FRACTUNE_CAN_IFACE is not set)",
            "run tests/vcan/run",
        );
    } else {
        fractune_e2e::ran();
    }
    iface
}

/// A CiA 402 axis for the servo4 plant behind node `node` on `iface`.
fn canopen_config(dir: &std::path::Path, prefix: &str, iface: &str, node: u8) -> String {
    let cfg = modbus_config(dir, prefix, 100.0, "", "", 150.0);
    let text = std::fs::read_to_string(&cfg).expect("config");
    // The same axis, its drive swapped for the CANopen one.
    let start = text.find("[axis.drive]").expect("drive");
    let end = text.find("# The relay paper's servo").expect("controller");
    let model = dir.join("servo4.toml");
    let drive = format!(
        "[axis.drive]\nkind = \"canopen\"\ninterface = \"{iface}\"\nnode_id = {node}\n\
         mode = \"torque\"\nheartbeat_ms = 100\nmaster_heartbeat_ms = 100\n\
         command_scale = 0.001\nfeedback_scale = 0.001\nmodel = \"{}\"\n\n",
        model.display()
    );
    let text = format!("{}{drive}{}", &text[..start], &text[end..]);
    std::fs::write(&cfg, text).expect("write");
    cfg
}

#[test]
fn vcan_cia402_drive_relay_tune_drive_loss_and_emcy() {
    let Some(iface) = vcan() else { return };
    let dir = tempdir();
    let prefix = format!("fractune-e2e-can-{}", std::process::id());
    let plant = write_servo4(&dir);
    let cfg = canopen_config(&dir, &prefix, &iface, 7);
    let node = |extra: &[&str]| {
        let mut args = vec![
            "--plant",
            plant.as_str(),
            "--can",
            iface.as_str(),
            "--node-id",
            "7",
        ];
        args.extend_from_slice(extra);
        let (sim, ready) = spawn_sim_drive(&args);
        assert_eq!(ready["can"], iface.as_str(), "{ready}");
        sim
    };
    // Tune, apply, lose the drive, get it back (as over Modbus).
    relay_tune_and_drive_loss(&prefix, &cfg, || node(&[]));

    // A drive fault 3 s after the node starts, 1 s long: EMCY 0x2310 in the
    // report, the safe state. The fault is latched: long after the node's
    // own condition cleared the axis is still safe, the drive still in
    // Fault and the EMCY code still shown (no automatic fault reset); the
    // operator's re-arm resets it and the axis runs its controller again.
    let daemon = spawn_daemon_ready(&cfg);
    let _sim = node(&["--fault", "3:1"]);
    wait_status(&prefix, "servo", 20.0, |s| s["drive"]["connected"] == true);
    let safe = wait_status(&prefix, "servo", 20.0, |s| s["mode"] == "safe");
    let message = safe["message"].as_str().expect("message");
    assert!(message.contains("EMCY 0x2310: current"), "{safe}");
    assert_eq!(f(&safe["drive"], "emcy"), f64::from(0x2310));
    // 3 s after the fault was seen (never timed from the spawn: a loaded
    // guest starts the node late), its 1 s cause is long gone.
    std::thread::sleep(std::time::Duration::from_secs(3));
    let held = axis_status(&prefix, "servo");
    assert_eq!(held["mode"], "safe", "held until a re-arm: {held}");
    assert_eq!(
        (f(&held["drive"], "status") as u32) & 0x4F,
        0x08,
        "the drive is still in Fault: {held}"
    );
    assert_eq!(f(&held["drive"], "emcy"), f64::from(0x2310), "{held}");
    let out = run(&["ctl", "rearm", "servo", "--json", "--prefix", &prefix]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s = wait_status(&prefix, "servo", 5.0, |s| s["mode"] == "controller");
    // Fault reset: statusword back to operation enabled (0x27 in bits 0-6).
    wait_status(&prefix, "servo", 10.0, |s| {
        (f(&s["drive"], "status") as u32) & 0x6F == 0x27
    });
    let s2 = axis_status(&prefix, "servo");
    assert_eq!(
        f(&s2["drive"], "emcy"),
        0.0,
        "EMCY cleared by the reset: {s} {s2}"
    );
    let (status, log) = stop(daemon, "-TERM");
    assert!(status.success(), "{log}");
}

/// CPU seconds a process has used (utime + stime of /proc/PID/stat).
fn cpu_seconds_of(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    let rest = stat.rfind(')').map_or("", |i| &stat[i + 2..]);
    let f: Vec<f64> = rest
        .split_whitespace()
        .map(|x| x.parse().unwrap_or(0.0))
        .collect();
    (f.get(11).copied().unwrap_or(0.0) + f.get(12).copied().unwrap_or(0.0)) / 100.0
}

/// The daemon's CPU share over `secs` (CPU seconds per second).
fn cpu_share(daemon: &Daemon, secs: f64) -> f64 {
    let pid = daemon.0.as_ref().expect("running").id();
    let (c0, t0) = (cpu_seconds_of(pid), std::time::Instant::now());
    std::thread::sleep(std::time::Duration::from_secs_f64(secs));
    (cpu_seconds_of(pid) - c0) / t0.elapsed().as_secs_f64()
}

/// A CiA 402 node on the Python `canopen` stack (tests/python/canopen_node.py)
/// for `seconds`, or several in one process (`node` = `21,22`); its report
/// lands in `report`.
pub(super) fn canopen_node(
    iface: &str,
    node: impl std::fmt::Display,
    seconds: f64,
    report: &std::path::Path,
    extra: &[&str],
) -> std::process::Child {
    std::process::Command::new("python3")
        .arg(workspace_root().join("tests/python/canopen_node.py"))
        .args([iface, &node.to_string(), &seconds.to_string()])
        .arg(report)
        .args(extra)
        .stderr(std::process::Stdio::inherit())
        .spawn()
        .expect("python3")
}

/// How long a python-canopen node may take to come up: its `import canopen`
/// alone took 3-20 s in the emulated guest with the other vcan tests
/// running. Every later wait is timed from an event the test saw.
pub(super) const NODE_BOOT_S: f64 = 90.0;

pub(super) fn node_report(mut node: std::process::Child, report: &std::path::Path) -> Value {
    let status = node.wait().expect("the node ends");
    assert!(status.success(), "the canopen node failed: {status}");
    serde_json::from_str(&std::fs::read_to_string(report).expect("report")).expect("JSON")
}

#[test]
fn vcan_a_third_party_node_is_mapped_held_in_fault_until_rearm_and_its_loss_costs_no_cpu() {
    let Some(iface) = vcan() else { return };
    if !python_with("canopen") {
        return;
    }
    let dir = tempdir();
    let prefix = format!("fractune-e2e-canopen-{}", std::process::id());
    let cfg = canopen_config(&dir, &prefix, &iface, 11);
    let daemon = spawn_daemon_ready(&cfg);
    let report = dir.join("node.json");
    // Predefined mapping (controlword / statusword only): the master must map it.
    let node = canopen_node(
        &iface,
        11,
        40.0,
        &report,
        &["--fault", "9:1", "--stop-heartbeat", "30"],
    );
    wait_status(&prefix, "servo", NODE_BOOT_S, |s| {
        s["drive"]["connected"] == true && (f(&s["drive"], "status") as u32) & 0x6F == 0x27
    });
    let normal = cpu_share(&daemon, 2.0);
    // The fault at 9 s of the node's clock (which starts when its Python has
    // imported canopen: seconds after the spawn in an emulated guest): safe
    // with its EMCY; held after its cause cleared 1 s later. The timing is
    // taken from the fault seen, never from the spawn.
    let safe = wait_status(&prefix, "servo", 15.0, |s| s["mode"] == "safe");
    assert_eq!(f(&safe["drive"], "emcy"), f64::from(0x2310), "{safe}");
    std::thread::sleep(std::time::Duration::from_secs(3));
    let held = axis_status(&prefix, "servo");
    assert_eq!(held["mode"], "safe", "{held}");
    assert_eq!((f(&held["drive"], "status") as u32) & 0x4F, 0x08, "{held}");
    assert_eq!(f(&held["drive"], "emcy"), f64::from(0x2310), "{held}");
    let out = run(&["ctl", "rearm", "servo", "--json", "--prefix", &prefix]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    wait_status(&prefix, "servo", 10.0, |s| {
        s["mode"] == "controller" && (f(&s["drive"], "status") as u32) & 0x6F == 0x27
    });
    // Its heartbeat stops at 30 s (21 s after its fault: the re-arm's ctl
    // calls and state walk take seconds in an emulated guest): the daemon
    // goes safe and its CPU share stays at most twice the normal one + 10 %.
    let lost = wait_status(&prefix, "servo", 30.0, |s| s["drive"]["connected"] == false);
    assert_eq!(lost["mode"], "safe", "{lost}");
    let share = cpu_share(&daemon, 2.0);
    assert!(
        share <= 2.0 * normal + 0.10,
        "CPU share {share:.3} with the node's heartbeat lost, {normal:.3} normally"
    );
    let r = node_report(node, &report);
    let (status, log) = stop(daemon, "-TERM");
    assert!(status.success(), "{log}");
    assert_eq!(
        r["rpdo_mapping"],
        serde_json::json!([0x6040_0010, 0x6071_0010]),
        "{r}"
    );
    assert_eq!(
        r["tpdo_mapping"],
        serde_json::json!([0x6041_0010, 0x6077_0010]),
        "{r}"
    );
    assert_eq!(
        (f(&r, "rpdo_transmission"), f(&r, "tpdo_transmission")),
        (1.0, 1.0),
        "{r}"
    );
    assert_eq!(f(&r, "length_errors"), 0.0, "{r}");
    assert!(f(&r, "rpdos") > 100.0 && f(&r, "tpdos") > 100.0, "{r}");
    // One fault reset: the re-arm's. No false heartbeat-consumer faults.
    assert_eq!(f(&r, "resets"), 1.0, "{r}");
    assert_eq!(r["emcy"], serde_json::json!([0x2310]), "{r}");
    // The master heartbeat (100 ms) as the node's kernel stamped it.
    let mut gaps: Vec<f64> = r["master_heartbeat_gaps_ms"]
        .as_array()
        .expect("gaps")
        .iter()
        .filter_map(Value::as_f64)
        .collect();
    assert!(gaps.len() > 100, "{} master heartbeats", gaps.len());
    gaps.sort_by(f64::total_cmp);
    let p99 = gaps[(gaps.len() - 1) * 99 / 100];
    assert!(
        p99 <= 150.0,
        "master heartbeat p99 gap {p99:.1} ms (period 100 ms)"
    );
}

#[test]
fn vcan_third_party_nodes_in_position_and_velocity_mode_run_at_cia_402_sizes() {
    let Some(iface) = vcan() else { return };
    if !python_with("canopen") {
        return;
    }
    for (mode, node, code, target, actual) in [
        ("position", 12u8, 8.0, 0x607A_0020u32, 0x6064_0020u32),
        ("velocity", 13, 9.0, 0x60FF_0020, 0x606C_0020),
    ] {
        let dir = tempdir();
        let prefix = format!("fractune-e2e-canopen-{mode}-{}", std::process::id());
        let cfg = canopen_config(&dir, &prefix, &iface, node);
        let text = std::fs::read_to_string(&cfg)
            .expect("config")
            .replace("mode = \"torque\"", &format!("mode = \"{mode}\""))
            .replace("command_scale = 0.001", "command_scale = 0.0001")
            .replace("feedback_scale = 0.001", "feedback_scale = 0.0001");
        std::fs::write(&cfg, text).expect("write");
        let daemon = spawn_daemon_ready(&cfg);
        let report = dir.join("node.json");
        // The node boots with its mode's standard mapping: the master reads
        // it back, finds it right and leaves it.
        let node_child = canopen_node(
            &iface,
            node,
            12.0,
            &report,
            &["--mode", mode, "--mapping", "standard"],
        );
        wait_status(&prefix, "servo", NODE_BOOT_S, |s| {
            s["drive"]["connected"] == true && (f(&s["drive"], "status") as u32) & 0x6F == 0x27
        });
        let r = node_report(node_child, &report);
        let (status, log) = stop(daemon, "-TERM");
        assert!(status.success(), "{log}");
        assert_eq!(f(&r, "mode"), code, "{mode}: {r}");
        assert_eq!(
            r["rpdo_mapping"],
            serde_json::json!([0x6040_0010u32, target]),
            "{r}"
        );
        assert_eq!(
            r["tpdo_mapping"],
            serde_json::json!([0x6041_0010u32, actual]),
            "{r}"
        );
        assert_eq!(f(&r, "length_errors"), 0.0, "{mode}: {r}");
        assert!(f(&r, "tpdos") > 50.0, "{mode}: {r}");
    }
}

#[test]
fn vcan_python_can_sees_the_daemons_sync_and_rpdo() {
    let Some(iface) = vcan() else { return };
    if !python_with("can") {
        return;
    }
    let dir = tempdir();
    let prefix = format!("fractune-e2e-cansee-{}", std::process::id());
    let plant = write_servo4(&dir);
    let cfg = canopen_config(&dir, &prefix, &iface, 9);
    let (_sim, _) = spawn_sim_drive(&["--plant", &plant, "--can", &iface, "--node-id", "9"]);
    let daemon = spawn_daemon_ready(&cfg);
    wait_status(&prefix, "servo", 30.0, settled);
    let script = workspace_root().join("tests/python/can_observe.py");
    let v = command_json(std::process::Command::new("python3").arg(&script).args([
        iface.as_str(),
        "9",
        "2",
    ]));
    let s = axis_status(&prefix, "servo");
    // 100 Hz: ~200 SYNC and RPDO in 2 s (a slow guest may lose some), each
    // RPDO answered by a TPDO, one heartbeat per 100 ms.
    for key in ["sync", "rpdo", "tpdo"] {
        let n = f(&v, key);
        assert!(n > 120.0 && n < 230.0, "{key}: {n} in 2 s: {v}");
    }
    // heartbeat_ms = 100: ~20 in the 2 s window (a slow guest may lose one or two).
    assert!(f(&v, "heartbeat") >= 16.0, "{v}");
    assert_eq!(f(&v, "bad_length"), 0.0, "{v}");
    assert_eq!(
        f(&v, "controlword"),
        f64::from(0x000F),
        "enable operation: {v}"
    );
    assert_eq!(
        (f(&v, "statusword") as u32) & 0x6F,
        0x27,
        "operation enabled: {v}"
    );
    // The target torque is the loop's output in 10⁻³ units (INTEGER16); the
    // actual value its measurement.
    // (The last RPDO seen and the status's output are a few ticks apart:
    // at the setpoint the output moves by a few hundredths between ticks.)
    let target = f(&v, "target") * 1e-3;
    assert!(
        (target - f(&s, "output")).abs() < 0.15,
        "target {target}: {s}"
    );
    let actual = f(&v, "actual") * 1e-3;
    assert!(
        (actual - 1.0).abs() < 0.02,
        "actual {actual} at setpoint 1: {v}"
    );
    let (status, _) = stop(daemon, "-TERM");
    assert!(status.success());
}

#[test]
fn bench_drive_measures_a_modbus_tcp_loop() {
    let v = run_json(&[
        "bench",
        "drive",
        "--transport",
        "modbus-tcp",
        "--rate",
        "200",
        "--seconds",
        "1",
        "--json",
    ]);
    let a = &v["axes"][0];
    assert_eq!(f(a, "ticks"), 200.0, "{v}");
    // Each tick's exchange lands well inside the 5 ms period (loopback TCP:
    // tens of µs; a loaded CI machine: still milliseconds at worst).
    assert!(f(a, "missed") <= 10.0, "{v}");
    let (p50, p99) = (f(a, "round_trip_p50_us"), f(a, "round_trip_p99_us"));
    assert!(p50 > 0.0 && p50 < 4000.0 && p99 >= p50, "{v}");
    assert!(f(&a["period_error"], "p50_us") < 1000.0, "{v}");
    let (code, err) = run_err(&["bench", "drive", "--transport", "modbus-tcp", "--axes", "0"]);
    assert_eq!(code, 1);
    assert!(err.contains("--axes 0 must be in 1..=8"), "{err}");
}

#[test]
fn vcan_bench_drive_measures_two_cia402_axes() {
    let Some(iface) = vcan() else { return };
    let v = run_json(&[
        "bench",
        "drive",
        "--transport",
        "can",
        "--interface",
        &iface,
        "--rate",
        "200",
        "--axes",
        "2",
        "--seconds",
        "2",
        "--json",
    ]);
    for a in v["axes"].as_array().expect("axes") {
        assert_eq!(f(a, "ticks"), 400.0, "{v}");
        // RPDO + SYNC → TPDO inside the 5 ms period, even in an emulated
        // guest: 10 % may miss, plus every tick that overran its own period
        // (the measured timing of this run, not a fixed guess).
        let overran = f(&a["period_error"], "overruns");
        assert!(f(a, "missed") <= 40.0 + overran, "{v}");
        assert!(f(a, "round_trip_p50_us") < 4000.0, "{v}");
    }
}

#[test]
fn vcan_raw_frame_drive_runs_the_loop() {
    let Some(iface) = vcan() else { return };
    let dir = tempdir();
    let prefix = format!("fractune-e2e-canraw-{}", std::process::id());
    let plant = write_servo4(&dir);
    let cfg = modbus_config(&dir, &prefix, 100.0, "", "", 60.0);
    let text = std::fs::read_to_string(&cfg).expect("config");
    let start = text.find("[axis.drive]").expect("drive");
    let end = text.find("# The relay paper's servo").expect("controller");
    let field = |id: u32| {
        format!(
            "id = {id}\noffset = 0\nlength = 4\nendian = \"little\"\nsigned = true\nscale = 0.0001\n"
        )
    };
    let drive = format!(
        "[axis.drive]\nkind = \"can-raw\"\ninterface = \"{iface}\"\nmodel = \"{plant}\"\n\n[axis.drive.command]\n{}\n[axis.drive.feedback]\n{}\n",
        field(0x201),
        field(0x181)
    );
    std::fs::write(&cfg, format!("{}{drive}{}", &text[..start], &text[end..])).expect("write");
    let (_sim, ready) = spawn_sim_drive(&["--plant", &plant, "--can-raw", &iface]);
    assert_eq!(ready["can_raw"], iface.as_str());
    let daemon = spawn_daemon_ready(&cfg);
    let s = wait_status(&prefix, "servo", 30.0, settled);
    assert_eq!(s["drive"]["connected"], true, "{s}");
    // A setpoint step is followed through the raw frames.
    run_json(&[
        "ctl", "setpoint", "servo", "1.5", "--json", "--prefix", &prefix,
    ]);
    let s = wait_status(&prefix, "servo", 30.0, |s| {
        (f(s, "measurement") - 1.5).abs() < 0.02
    });
    assert_eq!(s["mode"], "controller");
    let (status, _) = stop(daemon, "-TERM");
    assert!(status.success());
}
