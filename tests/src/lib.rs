//! Helpers for the end-to-end tests: locate (and build) the real `fractune`
//! binary, run it, capture its output.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

/// The workspace root.
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ has a parent")
        .to_path_buf()
}

/// Path of the `fractune` binary, built once per test process with the
/// same cargo that runs the tests, so the binary is never stale.
pub fn fractune_bin() -> &'static Path {
    static BIN: OnceLock<PathBuf> = OnceLock::new();
    BIN.get_or_init(|| {
        // Set by tests/vcan/run: the binary built on the host, used as is in
        // the vcan guest (where a cargo build would be slow).
        if let Some(bin) = std::env::var_os("FRACTUNE_BIN") {
            return PathBuf::from(bin);
        }
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let root = workspace_root();
        let status = Command::new(cargo)
            .current_dir(&root)
            .args(["build", "--quiet", "-p", "fractune", "--bin", "fractune"])
            .status()
            .expect("run cargo build");
        assert!(status.success(), "cargo build -p fractune failed");
        let target = std::env::var_os("CARGO_TARGET_DIR")
            .map(PathBuf::from)
            .unwrap_or_else(|| root.join("target"));
        let bin = target.join("debug").join("fractune");
        assert!(bin.exists(), "{} missing after build", bin.display());
        bin
    })
}

/// Runs `fractune` with `args` from the workspace root.
pub fn run(args: &[&str]) -> Output {
    Command::new(fractune_bin())
        .current_dir(workspace_root())
        .args(args)
        .output()
        .expect("spawn fractune")
}

/// Runs `fractune … --json` expecting success; returns the parsed object.
pub fn run_json(args: &[&str]) -> serde_json::Value {
    let out = run(args);
    assert!(
        out.status.success(),
        "fractune {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(text.trim().lines().count(), 1, "not one JSON line: {text}");
    serde_json::from_str(text.trim()).expect("valid JSON")
}

/// Runs a helper (a Python script) expecting success; returns the JSON
/// object it printed.
pub fn command_json(c: &mut std::process::Command) -> serde_json::Value {
    let out = c.output().expect("the helper starts");
    assert!(
        out.status.success(),
        "{c:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("valid JSON")
}

/// Runs `fractune` expecting failure; returns (exit code, stderr).
pub fn run_err(args: &[&str]) -> (i32, String) {
    let out = run(args);
    assert!(!out.status.success(), "fractune {args:?} should fail");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Where skipped tests leave a note for `tests/summary`: one file per test
/// under `{target}/test-skips/`, named after the test.
pub fn skips_dir() -> PathBuf {
    std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| workspace_root().join("target"))
        .join("test-skips")
}

/// The running test's name (libtest names its thread after the test).
fn test_name() -> String {
    std::thread::current()
        .name()
        .unwrap_or("unnamed-test")
        .replace("::", ".")
}

/// This test cannot run here: says so in one line with the reason and the
/// fix, and leaves a note that `tests/summary` counts.
pub fn skip(reason: &str, fix: &str) {
    let name = test_name();
    let line = format!("skipped: {name}: {reason} — {fix}");
    eprintln!("{line}");
    let dir = skips_dir();
    let _ = std::fs::create_dir_all(&dir);
    let _ = std::fs::write(dir.join(&name), format!("{line}\n"));
}

/// This test runs here: clears a note an earlier skip left.
pub fn ran() {
    let _ = std::fs::remove_file(skips_dir().join(test_name()));
}

// ------------------------------------------------ fixtures shared by the e2e modules

use serde_json::Value;

/// The number at `key` of `v` (panics, naming both, when there is none).
pub fn f(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("no number at {key} in {v}"))
}

/// The relative difference `|a − b| / |b|`.
pub fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs()
}

/// A VTOL-like record (`wn` 2.346, `zeta` 0.17, K 4.27, 0.8 s dead time),
/// 6.3 V step, 5 ms sampling, 2 % noise, in the AFOPI `v,u` form.
pub fn vtol_record() -> String {
    let (k, wn, z, d) = (
        4.27f64,
        1.0 / 0.1817f64.sqrt(),
        0.1449 / (2.0 * 0.1817f64.sqrt()),
        0.8,
    );
    let mut state = 0x2545_F491_4F6C_DD1Du64;
    let mut uniform = move || {
        state ^= state >> 12;
        state ^= state << 25;
        state ^= state >> 27;
        ((state.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    };
    let mut text = String::from("v,u\n");
    for i in 0..8001 {
        let t = f64::from(i) * 0.005;
        let s = t - d;
        let y = if s > 0.0 {
            let (sg, wd) = (z * wn, wn * (1.0 - z * z).sqrt());
            k * (1.0 - (-sg * s).exp() * ((wd * s).cos() + sg / wd * (wd * s).sin()))
        } else {
            0.0
        };
        let noise = (-2.0 * uniform().ln()).sqrt() * (std::f64::consts::TAU * uniform()).cos();
        text.push_str(&format!("{:.6},6.3\n", 6.3 * y + 0.02 * 6.3 * k * noise));
    }
    text
}

/// A fresh scratch directory for one test (unique per process and call).
pub fn tempdir() -> std::path::PathBuf {
    use std::sync::atomic::{AtomicUsize, Ordering};
    static N: AtomicUsize = AtomicUsize::new(0);
    let d = std::env::temp_dir().join(format!(
        "fractune-e2e-{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    ));
    std::fs::create_dir_all(&d).expect("tempdir");
    d
}

// ---------------------------------------------------------------- autotune

/// Complex product of `(re, im)` pairs.
pub fn c_mul(a: (f64, f64), b: (f64, f64)) -> (f64, f64) {
    (a.0 * b.0 - a.1 * b.1, a.0 * b.1 + a.1 * b.0)
}
/// Complex quotient of `(re, im)` pairs.
pub fn c_div(a: (f64, f64), b: (f64, f64)) -> (f64, f64) {
    let d = b.0 * b.0 + b.1 * b.1;
    ((a.0 * b.0 + a.1 * b.1) / d, (a.1 * b.0 - a.0 * b.1) / d)
}
/// Relative distance `|a − b| / |b|` of complex `(re, im)` pairs.
pub fn c_rel(a: (f64, f64), b: (f64, f64)) -> f64 {
    ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt() / (b.0 * b.0 + b.1 * b.1).sqrt()
}
/// A JSON `[re, im]` as a pair.
pub fn pair(v: &Value) -> (f64, f64) {
    (v[0].as_f64().expect("re"), v[1].as_f64().expect("im"))
}

/// Runs the daemon under a fake `NOTIFY_SOCKET`, sends `signal` and checks
/// READY/STOPPING and a clean exit.
pub fn clean_stop_on(signal: &str) {
    use std::os::unix::net::UnixDatagram;
    let dir = tempdir();
    let socket_path = dir.join("notify.sock");
    let socket = UnixDatagram::bind(&socket_path).expect("bind notify socket");
    socket
        .set_read_timeout(Some(std::time::Duration::from_secs(10)))
        .expect("timeout");
    let (cfg, _prefix) = sim_config("sd");
    let daemon = std::process::Command::new(crate::fractune_bin())
        .args(["run", "--config", &cfg])
        .env("NOTIFY_SOCKET", &socket_path)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("start");
    let daemon = Daemon(Some(daemon), cfg.clone());
    let mut buf = [0u8; 256];
    let mut recv = || {
        let n = socket.recv(&mut buf).expect("a notify message");
        String::from_utf8_lossy(&buf[..n]).into_owned()
    };
    assert_eq!(recv(), "READY=1");
    assert_eq!(
        recv(),
        "WATCHDOG=1",
        "the loops tick, so the watchdog is fed"
    );
    let status = std::process::Command::new("kill")
        .args([signal, &daemon.id().to_string()])
        .status()
        .expect("kill");
    assert!(status.success());
    let mut last = recv();
    while last == "WATCHDOG=1" {
        last = recv();
    }
    assert_eq!(last, "STOPPING=1", "{signal}");
    let mut daemon = daemon;
    let out = daemon
        .0
        .take()
        .expect("running")
        .wait_with_output()
        .expect("exit");
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "{signal} exits 0: {:?}\n{log}",
        out.status
    );
    let name = &signal[1..];
    assert!(
        log.contains(&format!("stopped on SIG{name} at its safe output 0")),
        "a shutdown line per axis: {log}"
    );
    let report: Value = serde_json::from_str(
        String::from_utf8_lossy(&out.stdout)
            .lines()
            .last()
            .expect("a report line"),
    )
    .expect("JSON report");
    for axis in report["axes"].as_array().expect("axes") {
        assert_eq!(
            axis["output"].as_f64(),
            Some(0.0),
            "safe output on stop ({signal}): {axis}"
        );
    }
}

/// A copy of `configs/sim.toml` under a unique IPC prefix, in a fresh temp dir.
pub fn sim_config(tag: &str) -> (String, String) {
    let dir = tempdir();
    let prefix = format!("fractune-e2e-{tag}-{}", std::process::id());
    let config = dir.join("sim.toml");
    let text = std::fs::read_to_string(workspace_root().join("configs/sim.toml"))
        .expect("sim.toml")
        .replace(
            "ipc_prefix = \"fractune\"",
            &format!("ipc_prefix = \"{prefix}\""),
        )
        .replace(
            "state_dir = \"/tmp/fractune-state\"",
            &format!("state_dir = \"{}\"", dir.join("state").display()),
        );
    std::fs::write(&config, text).expect("write");
    (config.to_str().expect("utf8").to_string(), prefix)
}

/// Starts `fractune run --config CFG ARGS…` in the background.
pub fn spawn_daemon(cfg: &str, args: &[&str]) -> std::process::Child {
    std::process::Command::new(crate::fractune_bin())
        .args(["run", "--config", cfg])
        .args(args)
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("start the daemon")
}

// ---------------------------------------------------------------- retunes

/// A daemon config for retunes that finish in seconds: `servo`, the relay
/// paper's servo ten times faster (0.55 e^{-0.005 s}/(s(0.06 s + 1)), its
/// relay search takes ~17 s), and `fast`, a first-order lag with dead time
/// (1/(0.05 s + 1) e^{-0.01 s}, a step test takes ~1.2 s). Returns
/// (config path, IPC prefix, state dir).
pub fn retune_config(tag: &str) -> (String, String, std::path::PathBuf) {
    let dir = tempdir();
    let prefix = format!("fractune-e2e-{tag}-{}", std::process::id());
    let state = dir.join("state");
    std::fs::write(
        dir.join("servo10.toml"),
        "kind = \"tf\"\nnum = [0.55]\nden = [0.06, 1.0, 0.0]\ndelay = 0.005\n",
    )
    .expect("plant");
    write_fopdt(&dir);
    let text = format!(
        r#"[daemon]
state_dir = "{state}"
ipc_prefix = "{prefix}"

[[axis]]
name = "servo"
rate_hz = 1000.0
output_min = -10.0
output_max = 10.0
setpoint = 1.0

[axis.drive]
kind = "sim"
plant = "{dir}/servo10.toml"

# The servo design of configs/sim.toml, time-scaled for the 10x faster plant:
# with G10(s) = G(s/10)/10, C10(s) = 10 C(s/10) keeps L10(s) = L(s/10) (PM 72° at
# 23 rad/s): lambda1, lambda2 ÷ 10 and, as C = k'((λ1 s + 1)/s)^λ (…), k' × 10^(1+λ).
[axis.controller]
kind = "pi-lambda-d-mu"
k_prime = 146.148
x = 0.0069646
lambda1 = 0.0434783
lambda = 1.1648
lambda2 = 0.3612145
mu = 1.192

[axis.discretization]
wc_rad_s = 23.0

[axis.safety]
comm_timeout_ms = 20.0
safe_output = 0.0
max_amplitude = 2.0
max_deviation = 1.0
max_duration_s = 60.0

[axis.tuning]
method = "relay"
wc_rad_s = 23.0
pm_deg = 72.0
amplitude = 1.0

# Its lead (|C(j∞)| ≈ 1400) saturates ±10 on any unit step: the door's check
# step is one a 10x faster servo takes in its stride.
[axis.apply]
check_step = 0.1

[[axis]]
name = "fast"
rate_hz = 1000.0
output_min = -5.0
output_max = 5.0
setpoint = 1.0

[axis.drive]
kind = "sim"
plant = "{dir}/fopdt.toml"

# An integer PI in FO-PI form: with λ = 0.9 its step crept (97.8 % after 8
# periods of 2π/ωc) and the door refuses a step that does not settle.
[axis.controller]
kind = "fo-pi"
kp = 0.2
ki = 10.0
lambda = 1.0

[axis.safety]
comm_timeout_ms = 20.0
safe_output = 0.0
max_amplitude = 1.0
max_deviation = 2.0
max_duration_s = 10.0

[axis.tuning]
method = "step"
wc_rad_s = 20.0
pm_deg = 60.0
amplitude = 0.5
settle_window_s = 0.5

[axis.apply]
min_pm_deg = 45.0
min_gm_db = 6.0
validation_s = 2.0
max_error = 0.3
"#,
        state = state.display(),
        dir = dir.display(),
    );
    let config = dir.join("retune.toml");
    std::fs::write(&config, text).expect("write");
    (config.to_str().expect("utf8").to_string(), prefix, state)
}

/// `dir/fopdt.toml`: 1/(0.05 s + 1) e^{-0.01 s}.
pub fn write_fopdt(dir: &std::path::Path) {
    std::fs::write(
        dir.join("fopdt.toml"),
        "kind = \"tf\"\nnum = [1.0]\nden = [0.05, 1.0]\ndelay = 0.01\n",
    )
    .expect("plant");
}

/// `fractune run --config CFG` with stdout and stderr captured.
pub fn spawn_daemon_logged(cfg: &str) -> Daemon {
    Daemon(
        Some(
            std::process::Command::new(crate::fractune_bin())
                .args(["run", "--config", cfg, "--json"])
                .stdout(std::process::Stdio::piped())
                .stderr(std::process::Stdio::piped())
                .spawn()
                .expect("start the daemon"),
        ),
        cfg.to_string(),
    )
}

/// A running daemon (and its config file), killed if the test fails before
/// it stops it (a failed test must not leave loops running on the machine).
pub struct Daemon(pub Option<std::process::Child>, pub String);

/// The string value of `key = "…"` in a config's text.
pub fn config_value(text: &str, key: &str) -> Option<String> {
    text.lines().find_map(|l| {
        let (k, v) = l.split_once('=')?;
        (k.trim() == key).then(|| v.trim().trim_matches('"').to_string())
    })
}

/// Every `failed.json` under `dir` (the stages of failed retunes), newest last.
pub fn failed_reports(dir: &std::path::Path) -> Vec<(std::path::PathBuf, String)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&d) else {
            continue;
        };
        for e in entries.flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else if p.file_name().is_some_and(|n| n == "failed.json") {
                out.push((p.clone(), std::fs::read_to_string(&p).unwrap_or_default()));
            }
        }
    }
    out.sort();
    out
}

impl Daemon {
    fn id(&self) -> u32 {
        self.0.as_ref().map_or(0, std::process::Child::id)
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        if let Some(mut child) = self.0.take() {
            // A failing test shows the axes' status while the daemon still
            // runs, and every failed retune's reason (failed.json).
            if std::thread::panicking() && !self.1.is_empty() {
                let text = std::fs::read_to_string(&self.1).unwrap_or_default();
                if let Some(prefix) = config_value(&text, "ipc_prefix") {
                    let out = crate::run(&["ctl", "status", "--prefix", &prefix, "--json"]);
                    eprintln!(
                        "---- ctl status ----\n{}{}",
                        String::from_utf8_lossy(&out.stdout),
                        String::from_utf8_lossy(&out.stderr)
                    );
                }
                if let Some(state) = config_value(&text, "state_dir") {
                    for (path, json) in failed_reports(std::path::Path::new(&state)) {
                        eprintln!("---- {} ----\n{json}", path.display());
                    }
                }
            }
            let _ = child.kill();
            if std::thread::panicking() {
                // A failing test shows what the daemon knew: its log (every
                // retune's failure reason, faults, refusals) and its report.
                let out = child.wait_with_output();
                if let Ok(out) = out {
                    let log = String::from_utf8_lossy(&out.stderr);
                    let lines: Vec<&str> = log.lines().collect();
                    let tail = &lines[lines.len().saturating_sub(60)..];
                    eprintln!(
                        "---- the daemon's log (last {} lines) ----\n{}\n---- its stdout ----\n{}",
                        tail.len(),
                        tail.join("\n"),
                        String::from_utf8_lossy(&out.stdout)
                    );
                }
            } else {
                let _ = child.wait();
            }
        }
    }
}

/// [`spawn_daemon_logged`], returning once the daemon told systemd READY
/// (its loops run; nothing else touched the IPC before its start-up cleanup).
pub fn spawn_daemon_ready(cfg: &str) -> Daemon {
    use std::os::unix::net::UnixDatagram;
    let socket_path = tempdir().join("notify.sock");
    let socket = UnixDatagram::bind(&socket_path).expect("bind notify socket");
    socket
        .set_read_timeout(Some(std::time::Duration::from_secs(30)))
        .expect("timeout");
    let child = std::process::Command::new(crate::fractune_bin())
        .args(["run", "--config", cfg, "--json"])
        .env("NOTIFY_SOCKET", &socket_path)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("start the daemon");
    let child = Daemon(Some(child), cfg.to_string());
    let mut buf = [0u8; 256];
    let n = socket.recv(&mut buf).expect("READY within 30 s");
    assert_eq!(&buf[..n], b"READY=1");
    child
}

/// `ctl status AXIS --json`'s object for `axis`.
pub fn axis_status(prefix: &str, axis: &str) -> Value {
    run_json(&["ctl", "status", axis, "--prefix", prefix, "--json"])["axes"][0].clone()
}

/// Sends `signal` to the daemon and waits for it: its exit status and log.
pub fn stop(mut daemon: Daemon, signal: &str) -> (std::process::ExitStatus, String) {
    let status = std::process::Command::new("kill")
        .args([signal, &daemon.id().to_string()])
        .status()
        .expect("kill");
    assert!(status.success());
    let out = daemon
        .0
        .take()
        .expect("running")
        .wait_with_output()
        .expect("exit");
    (
        out.status,
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Waits (up to `secs`) until `cond` holds on the axis's status.
pub fn wait_status(prefix: &str, axis: &str, secs: f64, cond: impl Fn(&Value) -> bool) -> Value {
    let start = std::time::Instant::now();
    loop {
        // A daemon still starting (restoring and checking its stored state on
        // a loaded machine) does not answer yet: that is waited for too.
        let out = run(&["ctl", "status", axis, "--prefix", prefix, "--json"]);
        let s = if out.status.success() {
            serde_json::from_slice::<Value>(&out.stdout)
                .map_or(Value::Null, |v| v["axes"][0].clone())
        } else {
            Value::Null
        };
        if !s.is_null() && cond(&s) {
            return s;
        }
        assert!(
            start.elapsed().as_secs_f64() < secs,
            "condition not met within {secs} s: {s} {}",
            String::from_utf8_lossy(&out.stderr)
        );
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
}

/// The daemon says the loop is settled (an experiment may start) and it sits
/// at its setpoint.
pub fn settled(s: &Value) -> bool {
    s["settled"] == true && (f(s, "setpoint") - f(s, "measurement")).abs() < 0.01
}

/// `python3 ARGS…` with the client package of this checkout
/// (`clients/python/src`) first on its path: the tests run the package, not
/// a copy of it (`.ci/run` also installs it with pip).
pub fn python_client(args: &[&str]) -> std::process::Command {
    let mut c = std::process::Command::new("python3");
    let src = workspace_root().join("clients/python/src");
    let path = match std::env::var_os("PYTHONPATH") {
        Some(p) => format!("{}:{}", src.display(), p.to_string_lossy()),
        None => src.display().to_string(),
    };
    c.env("PYTHONPATH", path).args(args);
    c
}

/// Whether `python3` can import the iceoryx2 package; without it the Python
/// client test is skipped with a notice, unless `FRACTUNE_REQUIRE_PYTHON=1`
/// (set by `.ci/run`, which installs `iceoryx2==0.10.0`) makes it fail.
pub fn python_with_iceoryx2() -> bool {
    let ok = std::process::Command::new("python3")
        .args(["-c", "import iceoryx2"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok {
        assert!(
            std::env::var("FRACTUNE_REQUIRE_PYTHON").as_deref() != Ok("1"),
            "python3 with iceoryx2 is required: pip install iceoryx2==0.10.0"
        );
        crate::skip(
            "python3 cannot import iceoryx2",
            "pip install iceoryx2==0.10.0",
        );
    } else {
        crate::ran();
    }
    ok
}

/// Busy processes, one pinned to each CPU, for as long as this lives (a cell
/// controller is never idle).
pub struct Load(Vec<std::process::Child>);

impl Load {
    /// Starts them.
    pub fn on_every_core() -> Self {
        let cpus = std::thread::available_parallelism().map_or(2, usize::from);
        Load(
            (0..cpus)
                .map(|cpu| {
                    std::process::Command::new("taskset")
                        .args(["-c", &cpu.to_string(), "sh", "-c", "while :; do :; done"])
                        .spawn()
                        .expect("start a busy process (taskset)")
                })
                .collect(),
        )
    }
}

impl Drop for Load {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// A free TCP port on loopback (bound and released).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free port")
        .port()
}

/// `GET path` over HTTP/1.0: the status line and headers, and the body.
pub fn http_get(port: u16, path: &str, accept: Option<&str>) -> (String, String) {
    use std::io::{Read as _, Write as _};
    let mut s = std::net::TcpStream::connect(("127.0.0.1", port)).expect("connect to /metrics");
    s.set_read_timeout(Some(std::time::Duration::from_secs(10)))
        .expect("timeout");
    let accept = accept.map_or(String::new(), |a| format!("Accept: {a}\r\n"));
    write!(s, "GET {path} HTTP/1.0\r\nHost: 127.0.0.1\r\n{accept}\r\n").expect("request");
    let mut reply = String::new();
    s.read_to_string(&mut reply).expect("reply");
    let (head, body) = reply.split_once("\r\n\r\n").expect("headers end");
    (head.to_string(), body.to_string())
}

/// The value of one sample (`name{labels}` exactly as the endpoint writes
/// it) in the daemon's Prometheus text on `port`; `None` when absent.
pub fn metric(port: u16, sample: &str) -> Option<f64> {
    let (_, body) = http_get(port, "/metrics", None);
    body.lines()
        .find_map(|l| l.strip_prefix(sample)?.strip_prefix(' ')?.parse().ok())
}

/// Polls [`metric`] until `cond` holds on it (the board is refreshed every
/// 100 ms), or panics after `secs` naming the sample and its last value.
pub fn wait_metric(port: u16, sample: &str, secs: f64, cond: impl Fn(f64) -> bool) -> f64 {
    let start = std::time::Instant::now();
    loop {
        let v = metric(port, sample);
        if let Some(v) = v.filter(|&v| cond(v)) {
            return v;
        }
        assert!(
            start.elapsed().as_secs_f64() < secs,
            "{sample} is {v:?} after {secs} s"
        );
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
}
