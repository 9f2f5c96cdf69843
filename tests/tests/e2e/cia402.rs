//! CiA 402 as integrators wire it, against python-canopen nodes on vcan: a
//! loop closed on an actual value other than the mode's own (a position
//! loop over cyclic synchronous velocity or torque), several nodes on one
//! bus sharing one SYNC, and nodes checked against their EDS.
//!
//! The node's motor (tests/python/canopen_node.py, `--motor-tau 0.6`)
//! answers a torque τ with a velocity 0.55 / (0.6 s + 1) τ, and in velocity
//! mode its own PI loop makes the velocity follow its target as
//! 1 / (0.6 s + 1). So a position loop over velocity mode with command_scale
//! 10⁻⁴ / 0.55 sees exactly the plant a position loop over torque mode sees
//! with command_scale 10⁻³: the relay paper's servo, 0.55 / (s (0.6 s + 1))
//! (known without computing it), and the relay finds its ωc = 2.3 rad/s.
//! (The slow servo rather than servo4: python nodes in an emulated guest
//! answer a period or more late, and the servo's loop tolerates that.)

use super::drives::{NODE_BOOT_S, canopen_node, node_report, python_with, vcan};
use super::*;

/// One axis of a CAN cell: its node and how its loop is wired.
struct CellAxis {
    name: &'static str,
    node: u8,
    mode: &'static str,
    feedback: &'static str,
    command_scale: f64,
    feedback_scale: f64,
    setpoint: f64,
    /// A model file's TOML (`kind = "tf"` …).
    model: String,
    /// `[axis.controller]` body and its discretisation frequency.
    controller: &'static str,
    wc: f64,
}

/// The relay paper's servo design (configs/canopen.toml's).
const SERVO_CONTROLLER: &str = "kind = \"pi-lambda-d-mu\"\nk_prime = 1.0\nx = 0.0069646\n\
    lambda1 = 0.434783\nlambda = 1.1648\nlambda2 = 3.612145\nmu = 1.192";

/// The cell's loop rate: python-canopen nodes in an emulated guest keep up
/// with 25 Hz (at 100 Hz they fell seconds behind their queues).
const RATE_HZ: f64 = 25.0;

/// The motor's time constant the nodes run with (`--motor-tau`).
const MOTOR_TAU: &str = "0.6";

/// A position loop closed through `mode` on position feedback: the servo.
fn position_over(name: &'static str, node: u8, mode: &'static str) -> CellAxis {
    CellAxis {
        name,
        node,
        mode,
        feedback: "position",
        command_scale: if mode == "velocity" {
            1e-4 / 0.55
        } else {
            1e-3
        },
        feedback_scale: 1e-4,
        setpoint: 1.0,
        model: "kind = \"tf\"\nnum = [0.55]\nden = [0.6, 1.0, 0.0]\ndelay = 0.05\n".into(),
        controller: SERVO_CONTROLLER,
        wc: 2.3,
    }
}

/// A velocity loop through `mode`: 0.55 / (0.6 s + 1), a PI whose
/// integral time is the lag (crossover 1.4 rad/s).
fn velocity_over(name: &'static str, node: u8, mode: &'static str) -> CellAxis {
    CellAxis {
        name,
        node,
        mode,
        feedback: "velocity",
        command_scale: if mode == "velocity" {
            1e-4 / 0.55
        } else {
            1e-3
        },
        feedback_scale: 1e-4,
        setpoint: 0.5,
        model: "kind = \"tf\"\nnum = [0.55]\nden = [0.6, 1.0]\ndelay = 0.05\n".into(),
        controller: "kind = \"pid\"\nkp = 1.5\nki = 2.5\nkd = 0.0\ntf = 0.0",
        wc: 1.4,
    }
}

/// A position loop over the drive's own position loop (cyclic synchronous
/// position): 0.41667 / (0.6 s² + s + 0.41667), a PI on it (crossover
/// 0.5 rad/s).
fn position_over_position(name: &'static str, node: u8) -> CellAxis {
    CellAxis {
        name,
        node,
        mode: "position",
        feedback: "position",
        command_scale: 1e-4,
        feedback_scale: 1e-4,
        setpoint: 1.0,
        model: "kind = \"tf\"\nnum = [0.41667]\nden = [0.6, 1.0, 0.41667]\ndelay = 0.05\n".into(),
        controller: "kind = \"pid\"\nkp = 1.0\nki = 0.4\nkd = 0.0\ntf = 0.0",
        wc: 0.5,
    }
}

/// A torque loop over cyclic synchronous torque: the node's torque actual
/// is its target (an ideal current loop), a static plant; an integral
/// controller (crossover 2.5 rad/s).
fn torque_over_torque(name: &'static str, node: u8) -> CellAxis {
    CellAxis {
        name,
        node,
        mode: "torque",
        feedback: "torque",
        command_scale: 1e-3,
        feedback_scale: 1e-3,
        setpoint: 0.8,
        model: "kind = \"tf\"\nnum = [1.0]\nden = [1.0]\ndelay = 0.05\n".into(),
        controller: "kind = \"pid\"\nkp = 0.1\nki = 2.5\nkd = 0.0\ntf = 0.0",
        wc: 2.5,
    }
}

/// A daemon config for `axes` on `iface` at 100 Hz; `drive_extra` is added
/// to every `[axis.drive]` (an `eds = …`).
fn cell_config(
    dir: &std::path::Path,
    prefix: &str,
    iface: &str,
    axes: &[CellAxis],
    drive_extra: &dyn Fn(&CellAxis) -> String,
) -> String {
    let mut text = format!(
        "[daemon]\nstate_dir = \"{}\"\nipc_prefix = \"{prefix}\"\n\n",
        dir.join("state").display()
    );
    for a in axes {
        let model = dir.join(format!("{}-model.toml", a.name));
        std::fs::write(&model, &a.model).expect("model");
        text += &format!(
            r#"[[axis]]
name = "{name}"
rate_hz = {rate_hz:?}
output_min = -10.0
output_max = 10.0
setpoint = {setpoint}
setpoint_min = -5.0
setpoint_max = 5.0

[axis.drive]
kind = "canopen"
interface = "{iface}"
node_id = {node}
mode = "{mode}"
feedback = "{feedback}"
# Generous for five python-canopen nodes in one process in an emulated guest.
heartbeat_ms = 200
master_heartbeat_ms = 500
sdo_timeout_ms = 2000.0
command_scale = {command_scale:e}
feedback_scale = {feedback_scale:e}
model = "{model}"
{extra}

[axis.controller]
{controller}

[axis.discretization]
wc_rad_s = {wc}

[axis.safety]
comm_timeout_ms = 300.0
safe_output = 0.0
max_amplitude = 2.0
max_deviation = 1.0
max_duration_s = 150.0

[axis.tuning]
method = "relay"
wc_rad_s = {wc}
pm_deg = 72.0
amplitude = 1.0

[axis.apply]
min_pm_deg = 45.0
min_gm_db = 6.0

"#,
            name = a.name,
            rate_hz = RATE_HZ,
            setpoint = a.setpoint,
            node = a.node,
            mode = a.mode,
            feedback = a.feedback,
            command_scale = a.command_scale,
            feedback_scale = a.feedback_scale,
            model = model.display(),
            extra = drive_extra(a),
            controller = a.controller,
            wc = a.wc,
        );
    }
    let cfg = dir.join("cell.toml");
    std::fs::write(&cfg, text).expect("config");
    cfg.display().to_string()
}

/// Waits up to 60 s for `axis` to settle; if it does not, fails with two
/// seconds of its (measurement, output) trace: oscillating, stuck at a
/// limit or drifting say different things.
fn settle(prefix: &str, axis: &str) {
    let t0 = std::time::Instant::now();
    while t0.elapsed().as_secs() < 60 {
        if settled(&axis_status(prefix, axis)) {
            return;
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    let trace: Vec<String> = (0..20)
        .map(|_| {
            let s = axis_status(prefix, axis);
            std::thread::sleep(std::time::Duration::from_millis(100));
            format!("({:.3}, {:.3})", f(&s, "measurement"), f(&s, "output"))
        })
        .collect();
    panic!(
        "{axis} did not settle in 60 s; (measurement, output) every 0.1 s: {}\n{}",
        trace.join(" "),
        axis_status(prefix, axis)
    );
}

/// The mean |measurement − setpoint| of `axis` over `n` statuses 100 ms apart.
fn tracking_error(prefix: &str, axis: &str, n: usize) -> f64 {
    let mut sum = 0.0;
    for _ in 0..n {
        let s = axis_status(prefix, axis);
        assert_eq!(s["mode"], "controller", "{axis}: {s}");
        sum += (f(&s, "measurement") - f(&s, "setpoint")).abs();
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    sum / n as f64
}

fn signal(child: &std::process::Child, sig: &str) {
    let ok = std::process::Command::new("kill")
        .args([sig, &child.id().to_string()])
        .status()
        .expect("kill");
    assert!(ok.success(), "kill {sig}");
}

/// A cell run on one bus: what to do besides tracking.
struct CellRun<'a> {
    tag: &'a str,
    axes: Vec<CellAxis>,
    /// Each node's EDS (its python-canopen node is built from it and the
    /// axis is checked against it), or none.
    eds: Option<Vec<std::path::PathBuf>>,
    /// The axis whose cascade is retuned (relay), if any.
    retune: Option<&'static str>,
    /// The axis whose node's heartbeat is stopped, if any.
    silence: Option<&'static str>,
}

/// Runs `run`: check-config states each structure and one SYNC for the bus;
/// the daemon and every node in one python-canopen process; each axis
/// tracks (mean |error| < 1 % of its setpoint); a third-party listener
/// counts one SYNC per period and each node's RPDO once per SYNC period;
/// then the retune and the silencing; at the end each node's own motor
/// (its position or velocity, the object its TPDO was mapped to) is at the
/// setpoint. The figures go to stderr.
fn run_cell(iface: &str, run: CellRun<'_>) {
    let dir = tempdir();
    let prefix = format!("fractune-e2e-{}-{}", run.tag, std::process::id());
    let axes = &run.axes;
    let eds = run.eds.clone();
    let cfg = cell_config(&dir, &prefix, iface, axes, &|a: &CellAxis| match &eds {
        Some(files) => {
            let i = axes.iter().position(|b| b.name == a.name).expect("axis");
            format!("eds = \"{}\"", files[i].display())
        }
        None => String::new(),
    });
    let out = run_ok(&["check-config", &cfg]);
    for a in axes {
        let structure = format!(
            "axis {}: canopen {iface} node {}: {} loop over cyclic synchronous {}",
            a.name, a.node, a.feedback, a.mode
        );
        assert!(out.contains(&structure), "{structure}: {out}");
    }
    let n = axes.len();
    assert!(
        out.contains(&format!("per period 1 SYNC, {n} RPDO, {n} TPDO")),
        "{out}"
    );
    let daemon = spawn_daemon_ready(&cfg);
    let ids: Vec<String> = axes.iter().map(|a| a.node.to_string()).collect();
    // One python-canopen process per node, as separate drives are; killed
    // if the test fails.
    let nodes: Vec<NodeProcess> = axes
        .iter()
        .enumerate()
        .map(|(i, a)| {
            let mut args = vec![
                "--mode".to_string(),
                a.mode.to_string(),
                "--motor-tau".to_string(),
                MOTOR_TAU.to_string(),
            ];
            if let Some(files) = &run.eds {
                args.extend(["--eds".to_string(), files[i].display().to_string()]);
            }
            let args: Vec<&str> = args.iter().map(String::as_str).collect();
            let report = dir.join(format!("node-{}.json", a.node));
            let child = canopen_node(iface, a.node, 400.0, &report, &args);
            NodeProcess(Some(child), report)
        })
        .collect();
    for a in axes {
        // Several imports of canopen at once in an emulated guest: twice
        // one node's boot time.
        wait_status(&prefix, a.name, 2.0 * NODE_BOOT_S, |s| {
            s["drive"]["connected"] == true && (f(&s["drive"], "status") as u32) & 0x6F == 0x27
        });
    }
    for a in axes {
        settle(&prefix, a.name);
    }
    for a in axes {
        let e = tracking_error(&prefix, a.name, 10);
        eprintln!(
            "{}: {} ({} loop over {}): mean tracking error {e:.5} at setpoint {}",
            run.tag, a.name, a.feedback, a.mode, a.setpoint
        );
        assert!(e < 0.01 * a.setpoint.abs(), "{}: mean error {e}", a.name);
    }

    // A third-party listener: one SYNC per period for all the nodes,
    // each node's RPDO once between two SYNCs, one master heartbeat.
    let bus = command_json(
        std::process::Command::new("python3")
            .arg(workspace_root().join("tests/python/bus_listen.py"))
            .args([iface, "3"])
            .args(&ids),
    );
    let intervals = f(&bus, "intervals");
    let gap = f(&bus, "sync_gap_median_ms");
    eprintln!("{}: bus over 3 s: {bus}", run.tag);
    let expected = 3.0 * RATE_HZ;
    assert!(
        intervals > 0.8 * expected && intervals < 1.03 * expected,
        "{intervals} SYNC intervals in 3 s at {RATE_HZ} Hz: {bus}"
    );
    let period_ms = 1e3 / RATE_HZ;
    assert!(
        (gap - period_ms).abs() < 0.1 * period_ms,
        "median SYNC gap {gap} ms, period {period_ms} ms: {bus}"
    );
    for id in &ids {
        let one = f(&bus["nodes"][id.as_str()], "one_rpdo_per_sync");
        assert!(
            one > 0.9 * intervals,
            "node {id}: one RPDO in {one} of {intervals} SYNC periods: {bus}"
        );
    }
    let beats = f(&bus["heartbeats"], "127");
    assert!(
        beats > 4.0 && beats < 8.0,
        "master heartbeat 127: {beats} in 3 s at 500 ms (one producer for {n} nodes): {bus}"
    );

    if let Some(axis) = run.retune {
        // The cascade's relay retune: the loop it sees is the servo's, so
        // the relay oscillates at its ωc = 2.3 rad/s (the paper's figure).
        let staged = run_json(&[
            "ctl", "tune", axis, "--method", "relay", "--wait", "--json", "--prefix", &prefix,
        ]);
        assert_eq!(staged["retune"], "staged", "{staged}");
        assert_eq!(staged["gate_passed"], true, "{staged}");
        let report = run_json(&["ctl", "report", axis, "--json", "--prefix", &prefix]);
        let omega = f(&report["experiment"]["estimates"], "omega");
        eprintln!(
            "{}: {axis} relay ω = {omega:.3} rad/s, staged PM {:.1}°",
            run.tag,
            f(&staged, "staged_pm_deg")
        );
        assert!(
            (omega - 2.3).abs() < 0.1 * 2.3,
            "relay ω = {omega}: {report}"
        );
        let id = f(&staged, "stage_id");
        let applied = run_json(&["ctl", "apply", axis, "--json", "--prefix", &prefix]);
        assert_eq!(f(&applied, "active_id"), id, "{applied}");
        wait_status(&prefix, axis, 30.0, settled);
    }
    if let Some(axis) = run.silence {
        // Its node's heartbeat stops (its PDOs go on): the axis goes safe
        // within three heartbeat periods (600 ms) and a loaded tick; the
        // others keep tracking.
        let t0 = std::time::Instant::now();
        let silenced = axes.iter().position(|a| a.name == axis).expect("axis");
        signal(nodes[silenced].child(), "-USR1");
        let safe = wait_status(&prefix, axis, 5.0, |s| s["mode"] == "safe");
        let to_safe = t0.elapsed().as_secs_f64();
        eprintln!(
            "{}: {axis} safe {to_safe:.3} s after its node's heartbeat stopped",
            run.tag
        );
        assert!(to_safe < 1.5, "safe after {to_safe} s: {safe}");
        assert!(
            safe["message"]
                .as_str()
                .is_some_and(|m| m.contains("reports a fault")),
            "{safe}"
        );
        for a in axes.iter().filter(|a| a.name != axis) {
            let e = tracking_error(&prefix, a.name, 10);
            assert!(
                e < 0.01 * a.setpoint.abs(),
                "{} after {axis}'s loss: {e}",
                a.name
            );
        }
    }
    let reports: Vec<Value> = nodes
        .into_iter()
        .map(|mut n| {
            signal(n.child(), "-TERM");
            let child = n.0.take().expect("running");
            node_report(child, &n.1)
        })
        .collect();
    let (status, log) = stop(daemon, "-TERM");
    assert!(status.success(), "{log}");
    for (a, r) in axes.iter().zip(&reports) {
        let own = f(r, a.feedback);
        eprintln!(
            "{}: node {} ended at its {} {own:.4}",
            run.tag, a.node, a.feedback
        );
        let object = match a.feedback {
            "position" => 0x6064_0020u32,
            "velocity" => 0x606C_0020,
            _ => 0x6077_0010,
        };
        assert_eq!(
            r["tpdo_mapping"],
            serde_json::json!([0x6041_0010u32, object]),
            "{r}"
        );
        if Some(a.name) != run.silence {
            assert!(
                (own - a.setpoint).abs() < 0.02 * a.setpoint.abs(),
                "node {}: {} {own}, setpoint {}: {r}",
                a.node,
                a.feedback,
                a.setpoint
            );
        }
    }
}

/// A python-canopen node's process and its report file; killed when
/// dropped before its report was taken (a failed test leaves no node on
/// the bus for the next one).
struct NodeProcess(Option<std::process::Child>, std::path::PathBuf);

impl NodeProcess {
    fn child(&self) -> &std::process::Child {
        self.0.as_ref().expect("running")
    }
}

impl Drop for NodeProcess {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// `fractune ARGS`, which must succeed: its stdout.
fn run_ok(args: &[&str]) -> String {
    let out = run(args);
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{args:?}: {text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    text
}

/// A position loop over a drive in cyclic synchronous velocity and one over
/// torque, and a velocity loop over velocity, three nodes on one bus: each
/// tracks and its node's motor follows; one SYNC per period for all; a relay
/// retune of the velocity cascade stages and applies; one node's heartbeat
/// stops and only its axis goes safe.
#[test]
fn vcan_cascades_on_one_bus_track_share_one_sync_retune_and_lose_one_node_alone() {
    let Some(iface) = vcan() else { return };
    if !python_with("canopen") {
        return;
    }
    run_cell(
        &iface,
        CellRun {
            tag: "cell",
            axes: vec![
                position_over("vp", 21, "velocity"),
                position_over("tp", 22, "torque"),
                velocity_over("vv", 24, "velocity"),
            ],
            eds: None,
            retune: Some("vp"),
            silence: Some("vv"),
        },
    );
}

/// The other sensible pairings (position over position, velocity over
/// torque, torque over torque) and the velocity cascade again, on nodes
/// python-canopen builds
/// from the shipped EDS files, the axes checked against the same files.
#[test]
fn vcan_nodes_built_from_their_eds_run_the_remaining_pairings_on_one_bus() {
    let Some(iface) = vcan() else { return };
    if !python_with("canopen") {
        return;
    }
    let eds = |name: &str| workspace_root().join("configs/eds").join(name);
    run_cell(
        &iface,
        CellRun {
            tag: "eds-cell",
            axes: vec![
                position_over_position("pp", 23),
                velocity_over("tv", 25, "torque"),
                position_over("vp", 26, "velocity"),
                torque_over_torque("tt", 27),
            ],
            eds: Some(vec![
                eds("csx-drive-without-torque.eds"),
                eds("fractune-csx-drive.eds"),
                eds("two-object-pdo-drive.eds"),
                eds("fractune-csx-drive.eds"),
            ]),
            retune: None,
            silence: None,
        },
    );
}

/// `check-config` reads each axis's EDS and refuses what its node cannot
/// do, naming the EDS line and the object, before any node is touched (no
/// CAN interface is needed: this runs everywhere).
#[test]
fn check_config_refuses_what_the_nodes_eds_does_not_offer_naming_the_line() {
    let dir = tempdir();
    let eds = |name: &str| workspace_root().join("configs/eds").join(name);
    let line_of = |file: &std::path::Path, header: &str| {
        std::fs::read_to_string(file)
            .expect("eds")
            .lines()
            .position(|l| l.trim() == header)
            .expect(header)
            + 1
    };
    let full = eds("fractune-csx-drive.eds");
    let no_torque = eds("csx-drive-without-torque.eds");
    let two = eds("two-object-pdo-drive.eds");
    let with_eds = |axes: &[CellAxis], files: &[&std::path::Path]| {
        let files: Vec<String> = files.iter().map(|p| p.display().to_string()).collect();
        let names: Vec<&str> = axes.iter().map(|a| a.name).collect();
        cell_config(&dir, "fractune-e2e-eds", "can0", axes, &|a: &CellAxis| {
            let i = names.iter().position(|n| *n == a.name).expect("axis");
            format!("eds = \"{}\"", files[i])
        })
    };
    // Every sensible structure on the full drive; the cascades on the
    // others (position and velocity modes, two objects per PDO).
    let ok = with_eds(
        &[
            position_over("vp", 21, "velocity"),
            position_over("tp", 22, "torque"),
            position_over_position("pp", 23),
            velocity_over("vv", 24, "velocity"),
            velocity_over("tv", 25, "torque"),
        ],
        &[&two, &full, &no_torque, &no_torque, &full],
    );
    let out = run(&["check-config", &ok]);
    assert!(
        out.status.success(),
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    // Torque mode on the drive without it: 0x6502 and the missing 0x6071.
    let cfg = with_eds(&[position_over("tp", 22, "torque")], &[&no_torque]);
    let (rc, err) = run_err(&["check-config", &cfg]);
    assert_ne!(rc, 0, "{err}");
    let at = line_of(&no_torque, "[6502]");
    assert!(
        err.contains(&format!(
            "axis[0].drive.eds: {}:{at}: object 0x6502: supported drive modes 0x00000180 lack \
             cyclic synchronous torque (bit 9)",
            no_torque.display()
        )),
        "{err}"
    );
    assert!(
        err.contains("object 0x6071: the target is not in the EDS"),
        "{err}"
    );
    // A command scale ten times finer than the compact drive's target
    // velocity limit allows (±1 000 000 counts; the outputs ±10 over
    // 10⁻⁴/0.55 are ±55 000 counts, over a tenth of that ±550 000: fine;
    // over a hundredth ±5 500 000: refused at 0x60FF's line).
    let mut fine = position_over("vp", 21, "velocity");
    fine.command_scale /= 100.0;
    let cfg = with_eds(&[fine], &[&two]);
    let (rc, err) = run_err(&["check-config", &cfg]);
    assert_ne!(rc, 0, "{err}");
    let at = line_of(&two, "[60FF]");
    assert!(
        err.contains(&format!(
            "{}:{at}: object 0x60ff: the outputs are",
            two.display()
        )) && err.contains("holds [-1000000, 1000000]"),
        "{err}"
    );
    let mut tenth = position_over("vp", 21, "velocity");
    tenth.command_scale /= 10.0;
    let cfg = with_eds(&[tenth], &[&two]);
    let out = run(&["check-config", &cfg]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // A file that is not an EDS: its line; a missing file: its path.
    let broken = dir.join("broken.eds");
    std::fs::write(&broken, "[1000]\nDataType=0x0007\nnot a key\n").expect("write");
    let cfg = with_eds(&[velocity_over("vv", 24, "velocity")], &[&broken]);
    let (_, err) = run_err(&["check-config", &cfg]);
    assert!(
        err.contains(&format!("{}:3: `not a key` is neither", broken.display())),
        "{err}"
    );
    let missing = dir.join("missing.eds");
    let cfg = with_eds(&[velocity_over("vv", 24, "velocity")], &[&missing]);
    let (_, err) = run_err(&["check-config", &cfg]);
    assert!(err.contains(&missing.display().to_string()), "{err}");
}

/// The structures that make no sense are refused by `check-config` naming
/// `drive.feedback`; a position loop over velocity mode is accepted and
/// said in words.
#[test]
fn check_config_states_the_loop_structure_and_refuses_nonsense_pairings() {
    let dir = tempdir();
    for (mode, feedback) in [
        ("position", "velocity"),
        ("position", "torque"),
        ("velocity", "torque"),
    ] {
        let mut a = velocity_over("x", 30, "velocity");
        a.mode = mode;
        a.feedback = feedback;
        let cfg = cell_config(&dir, "fractune-e2e-pairs", "can0", &[a], &|_| String::new());
        let (rc, err) = run_err(&["check-config", &cfg]);
        assert_ne!(rc, 0, "{mode} × {feedback}: {err}");
        assert!(
            err.contains(&format!(
                "axis[0].drive.feedback: \"{feedback}\" under mode = \"{mode}\" closes no loop"
            )),
            "{mode} × {feedback}: {err}"
        );
    }
    // Two axes on one bus at different rates cannot share its SYNC.
    let cfg = cell_config(
        &dir,
        "fractune-e2e-pairs",
        "can0",
        &[
            velocity_over("a", 31, "velocity"),
            velocity_over("b", 32, "torque"),
        ],
        &|_| String::new(),
    );
    let text = std::fs::read_to_string(&cfg).expect("config");
    let second = text.rfind("rate_hz = 25.0").expect("rate");
    let text = format!("{}rate_hz = 50.0{}", &text[..second], &text[second + 14..]);
    std::fs::write(&cfg, text).expect("write");
    let (rc, err) = run_err(&["check-config", &cfg]);
    assert_ne!(rc, 0, "{err}");
    assert!(
        err.contains("CAN can0: axes a (25 Hz), b (50 Hz) share the bus's one SYNC"),
        "{err}"
    );
}
