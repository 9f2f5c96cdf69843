//! The local clients' gateway (`fractune gateway`, started per connection by
//! fractune-ctl.socket) and `ctl --socket`, with this test in systemd's
//! place: a Unix listener that hands each accepted connection to a gateway
//! process as its stdin and stdout (systemd's `Accept=yes`). The group check
//! itself (the socket's mode) and the real units run under systemd in
//! tests/systemd/.

use super::*;
use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};

/// Serves gateways on a socket in `dir` for the daemon of `cfg`, until the
/// test process ends.
fn listen(dir: &Path, cfg: &str) -> PathBuf {
    let path = dir.join("ctl.sock");
    let listener = UnixListener::bind(&path).expect("bind");
    let cfg = cfg.to_string();
    std::thread::spawn(move || {
        for conn in listener.incoming() {
            let Ok(conn) = conn else { continue };
            let input = conn.try_clone().expect("clone");
            let _ = std::process::Command::new(fractune_bin())
                .args(["gateway", "--config", &cfg])
                .stdin(std::process::Stdio::from(std::os::fd::OwnedFd::from(input)))
                .stdout(std::process::Stdio::from(std::os::fd::OwnedFd::from(conn)))
                .spawn()
                .map(|mut c| std::thread::spawn(move || c.wait()));
        }
    });
    path
}

/// One raw exchange: the request line, then every reply line.
fn exchange(socket: &Path, request: &str) -> Vec<Value> {
    let mut s = UnixStream::connect(socket).expect("connect");
    writeln!(s, "{request}").expect("send");
    BufReader::new(s)
        .lines()
        .map(|l| serde_json::from_str(&l.expect("line")).expect("JSON line"))
        .collect()
}

#[test]
fn ctl_through_the_gateway_is_ctl_and_the_gateway_chooses_the_daemon() {
    let (cfg, prefix) = sim_config("gateway");
    let daemon = spawn_daemon_ready(&cfg);
    let dir = tempdir();
    let socket = listen(&dir, &cfg);
    let sock = socket.to_str().expect("utf8");

    // The same answer as iceoryx2 directly: status, then a setpoint that moves.
    let direct = axis_status(&prefix, "vtol");
    let out = run(&["ctl", "--socket", sock, "status", "vtol", "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let relayed: Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    assert_eq!(relayed["prefix"], prefix.as_str(), "{relayed}");
    assert_eq!(relayed["axes"][0]["axis"], "vtol");
    assert_eq!(relayed["axes"][0]["rate_hz"], direct["rate_hz"]);
    assert!(f(&relayed["axes"][0], "ticks") >= f(&direct, "ticks"));
    let out = run(&["ctl", "setpoint", "vtol", "7.5", "--socket", sock]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(f(&axis_status(&prefix, "vtol"), "setpoint"), 7.5);

    // The daemon's refusal comes back as ctl's: its exit status, one line.
    let out = run(&["ctl", "--socket", sock, "apply", "nosuch"]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(err.contains("nosuch"), "{err}");

    // A client cannot pick another daemon, nor another socket, nor a non-ctl command.
    for args in [
        vec!["--prefix", "elsewhere", "status"],
        vec!["--config", "/etc/passwd", "status"],
    ] {
        let mut full = vec!["ctl", "--socket", sock];
        full.extend(&args);
        let (code, err) = run_err(&full);
        assert_eq!(code, 2, "{args:?}: {err}");
        assert!(err.contains("the gateway's to choose"), "{args:?}: {err}");
    }
    let replies = exchange(
        &socket,
        r#"{"fractune_gateway": 1, "args": ["--socket", "/x", "status"]}"#,
    );
    assert!(
        replies[0]["err"]
            .as_str()
            .unwrap_or("")
            .contains("the gateway's to choose"),
        "{replies:?}"
    );
    let replies = exchange(
        &socket,
        r#"{"fractune_gateway": 1, "args": ["nosuchcommand"]}"#,
    );
    assert_eq!(replies.last().expect("exit")["exit"], 2, "{replies:?}");

    // Another protocol version, garbage, or nothing: one refusal and exit 2.
    for (request, says) in [
        (
            r#"{"fractune_gateway": 99, "args": ["status"]}"#,
            "protocol 99",
        ),
        ("{not json", "not a request"),
        (r#"{"args": ["status"]}"#, "no `fractune_gateway` version"),
        (
            r#"{"fractune_gateway": 1, "args": [1, 2]}"#,
            "array of strings",
        ),
    ] {
        let replies = exchange(&socket, request);
        assert_eq!(replies.len(), 2, "{request}: {replies:?}");
        let e = replies[0]["err"].as_str().unwrap_or("");
        assert!(e.contains(says), "{request}: {e}");
        assert_eq!(replies[1]["exit"], 2, "{request}");
    }

    // A watch through the gateway streams samples; the client leaving
    // stops the gateway's ctl (no process is left behind).
    let out = run(&[
        "ctl", "--socket", sock, "watch", "vtol", "--count", "5", "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let samples = String::from_utf8_lossy(&out.stdout);
    assert_eq!(samples.lines().count(), 5, "{samples}");
    for l in samples.lines() {
        let v: Value = serde_json::from_str(l).expect("a sample per line");
        assert_eq!(v["setpoint"], 7.5, "{v}");
    }
    let (status, log) = stop(daemon, "-TERM");
    assert!(status.success(), "{log}");
}

#[test]
fn a_socket_nobody_listens_on_is_one_line_with_what_to_check() {
    let dir = tempdir();
    let missing = dir.join("none.sock");
    let (code, err) = run_err(&["ctl", "--socket", missing.to_str().expect("utf8"), "status"]);
    assert_eq!(code, 1, "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(err.contains("nothing listens there"), "{err}");
    assert!(
        err.contains("systemctl status fractune-ctl.socket"),
        "{err}"
    );
    // A listener that closes at once: the reply's end is named.
    let path = dir.join("mute.sock");
    let listener = UnixListener::bind(&path).expect("bind");
    std::thread::spawn(move || {
        for c in listener.incoming() {
            drop(c);
        }
    });
    let (code, err) = run_err(&["ctl", "--socket", path.to_str().expect("utf8"), "status"]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("closed the connection"), "{err}");
}

#[test]
fn the_python_clients_layouts_are_the_rust_definitions() {
    // Every structure's fields (name, offset, size), the sizes, the
    // alignments, the constants and the codes: one field added or moved on
    // one side only fails here (the Rust list is itself checked to tile its
    // structs, daemon/src/ipc/wire.rs).
    let rust = run_json(&["ctl", "layouts"]);
    let python = command_json(&mut python_client(&["-m", "fractune_client", "layouts"]));
    assert_eq!(f(&rust, "wire_version"), 4.0, "{rust}");
    let sections = |v: &Value| {
        v.as_object()
            .expect("object")
            .keys()
            .cloned()
            .collect::<Vec<_>>()
    };
    assert_eq!(
        sections(&rust),
        sections(&python),
        "the same sections on both sides"
    );
    for key in [
        "wire_version",
        "constants",
        "codes",
        "kinds",
        "methods",
        "modes",
        "tick_flags",
        "flags",
        "events",
    ] {
        assert_eq!(python[key], rust[key], "{key} differs");
    }
    let (rt, pt) = (
        rust["types"].as_object().expect("types"),
        python["types"].as_object().expect("types"),
    );
    assert_eq!(
        rt.keys().collect::<Vec<_>>(),
        pt.keys().collect::<Vec<_>>(),
        "the same versioned type names"
    );
    for (name, r) in rt {
        let p = &pt[name];
        for (rf, pf) in r["fields"]
            .as_array()
            .expect("fields")
            .iter()
            .zip(p["fields"].as_array().expect("fields"))
        {
            assert_eq!(rf, pf, "{name}: field differs");
        }
        assert_eq!(r, p, "{name}: size, alignment or field count differs");
    }
}

#[test]
fn the_python_package_raises_typed_errors_on_both_transports_and_checks_the_wire() {
    if !python_with_iceoryx2() {
        return;
    }
    let (cfg, prefix) = sim_config("pypkg");
    let daemon = spawn_daemon_ready(&cfg);
    let dir = tempdir();
    let socket = listen(&dir, &cfg);
    let mismatch = format!("{prefix}-v1");
    let check = workspace_root().join("tests/python/client_check.py");
    let mut child = python_client(&[check.to_str().expect("utf8")])
        .args([
            "--prefix",
            &prefix,
            "--socket",
            socket.to_str().expect("utf8"),
        ])
        .args(["--mismatch-prefix", &mismatch])
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("python3");
    let mut line = String::new();
    BufReader::new(child.stdout.take().expect("stdout"))
        .read_line(&mut line)
        .expect("its report");
    // The v1 service the script holds open: `fractune ctl` names both versions.
    let (code, err) = run_err(&["ctl", "--prefix", &mismatch, "status"]);
    drop(child.stdin.take());
    let _ = child.wait();
    let v: Value = serde_json::from_str(&line).unwrap_or_else(|e| panic!("{e}: `{line}`"));
    assert_eq!(code, 1, "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    let ours = format!("version {}", run_json(&["ctl", "layouts"])["wire_version"]);
    assert!(
        err.contains("wire version 1 (FractuneRequest)") && err.contains(&format!("wire {ours}")),
        "{err}"
    );
    let old = &v["old_client"];
    assert_eq!(old["class"], "WireMismatch", "{v}");
    assert!(old["message"].as_str().unwrap_or("").contains(&ours), "{v}");

    assert_eq!(v["setpoint"], 3.25, "{v}");
    assert_eq!(v["status"], serde_json::json!(["servo", "vtol"]), "{v}");
    assert_eq!(v["watch"]["samples"], 200, "{v}");
    assert_eq!(v["watch"]["lost"], 0, "{v}");
    assert_eq!(v["gateway_status"], v["status"], "{v}");
    assert_eq!(v["gateway_setpoint"], 4.5, "{v}");
    assert_eq!(v["gateway_watch"]["samples"], 50, "{v}");
    assert_eq!(v["gateway_watch"]["setpoint"], 4.5, "{v}");
    // The same typed error, with the daemon's code, through either transport.
    for transport in ["shm", "gateway"] {
        let e = &v[transport];
        for (case, class, code) in [
            ("unknown_axis", "UnknownAxis", 1),
            ("out_of_range", "Invalid", 2),
            ("nothing_staged", "NothingStaged", 8),
            ("rollback", "Nothing", 4),
        ] {
            assert_eq!(e[case]["class"], class, "{transport} {case}: {e}");
            assert_eq!(e[case]["code"], code, "{transport} {case}: {e}");
        }
    }
    let (status, log) = stop(daemon, "-TERM");
    assert!(status.success(), "{log}");
}
