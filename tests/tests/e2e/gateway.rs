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
