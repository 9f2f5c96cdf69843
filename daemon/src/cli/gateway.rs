//! The local clients' door when the daemon runs as the system service.
//!
//! iceoryx2 0.10 creates every file and shared-memory segment for its owner
//! only (0600; its `dev_permissions` feature makes them world-writable
//! instead), so no user other than `fractune` can talk to the daemon's
//! shared memory, and a group cannot be granted there. The group is granted
//! on a Unix socket instead: `fractune-ctl.socket` (0660, group `fractune`)
//! starts one `fractune gateway` per connection, as the user `fractune`,
//! which runs the client's `ctl` arguments against the daemon over iceoryx2
//! and streams the output back. A user outside the group gets `EACCES` from
//! the kernel, and [`relay`] says so in one line.
//!
//! The protocol (version [`VERSION`]), one JSON object per line:
//! client → `{"fractune_gateway": 1, "args": ["status", "--json"]}`;
//! gateway → `{"out": LINE}` / `{"err": LINE}` …, then `{"exit": CODE}`.

use anyhow::{Context, Result, anyhow, bail};
use clap::{Args, Parser};
use serde_json::{Value, json};
use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// The gateway protocol's version: a client and a gateway of different
/// versions refuse each other in one line.
pub const VERSION: u64 = 1;

/// The socket the Debian package's `fractune-ctl.socket` listens on.
pub const DEFAULT_SOCKET: &str = "/run/fractune-ctl.sock";

/// Longest request line (the arguments of one `ctl` call).
const MAX_REQUEST: u64 = 64 * 1024;

/// `fractune gateway`.
#[derive(Debug, Args)]
pub struct GatewayArgs {
    /// The daemon's configuration (its IPC prefix and axes): every request
    /// runs with it; a client cannot choose another.
    #[arg(long)]
    pub config: PathBuf,
}

/// How `ctl` reaches the daemon.
#[derive(Debug, PartialEq, Eq)]
pub enum Route {
    /// iceoryx2 shared memory, as the daemon's own user (or a daemon of
    /// one's own, named by `--prefix` / `--config`).
    Direct,
    /// The system service's socket.
    Gateway(PathBuf),
}

/// `--socket` wins; `--prefix` or `--config` mean a daemon reached
/// directly (the gateway's own `ctl` passes `--config`); otherwise the
/// system service's socket when it exists: the service's iceoryx2 files are
/// in its private `/tmp`, so even its own user reaches it there.
pub fn route(socket: Option<&Path>, explicit_daemon: bool) -> Route {
    if let Some(s) = socket {
        return Route::Gateway(s.to_path_buf());
    }
    let default = Path::new(DEFAULT_SOCKET);
    if explicit_daemon || std::fs::symlink_metadata(default).is_err() {
        Route::Direct
    } else {
        Route::Gateway(default.to_path_buf())
    }
}

/// The `ctl` arguments of this process (after `ctl`, without `--socket`).
pub fn own_ctl_args() -> Vec<String> {
    let mut out = Vec::new();
    let mut args = std::env::args().skip_while(|a| a != "ctl").skip(1);
    while let Some(a) = args.next() {
        if a == "--socket" {
            args.next();
        } else if !a.starts_with("--socket=") {
            out.push(a);
        }
    }
    out
}

/// The name of a user or group id from `/etc/passwd` / `/etc/group`.
fn name_of(file: &str, id: u32) -> Option<String> {
    std::fs::read_to_string(file).ok()?.lines().find_map(|l| {
        let mut f = l.split(':');
        let name = f.next()?;
        (f.nth(1)?.parse::<u32>().ok()? == id).then(|| name.to_string())
    })
}

/// Why the socket cannot be reached, in one line with what to do.
fn refusal(path: &Path, e: &std::io::Error) -> anyhow::Error {
    let p = path.display();
    match e.kind() {
        std::io::ErrorKind::PermissionDenied => {
            let group = std::fs::metadata(path)
                .ok()
                .and_then(|m| name_of("/etc/group", m.gid()))
                .unwrap_or_else(|| "fractune".into());
            // SAFETY: geteuid has no preconditions and cannot fail.
            let uid = unsafe { libc::geteuid() };
            let user = name_of("/etc/passwd", uid).unwrap_or_else(|| uid.to_string());
            anyhow!(
                "{p}: permission denied: only members of the group `{group}` may talk to the daemon, and {user} is not one (an administrator lets you in: `sudo usermod -aG {group} {user}`, then log in again)"
            )
        }
        std::io::ErrorKind::NotFound | std::io::ErrorKind::ConnectionRefused => anyhow!(
            "{p}: nothing listens there ({e}): is the service running? (`systemctl status fractune-ctl.socket fractune`)"
        ),
        _ => anyhow!("{p}: {e}"),
    }
}

/// Runs `args` through the gateway at `path`: its output goes to this
/// process's stdout/stderr; returns the remote exit code.
pub fn relay(path: &Path, args: &[String]) -> Result<i32> {
    let stream = std::os::unix::net::UnixStream::connect(path).map_err(|e| refusal(path, &e))?;
    let closed = || {
        anyhow!(
            "{}: the gateway closed the connection before its exit status (see `journalctl -u 'fractune-ctl@*'`)",
            path.display()
        )
    };
    let mut w = stream.try_clone().context("gateway socket")?;
    writeln!(w, "{}", json!({"fractune_gateway": VERSION, "args": args})).map_err(|e| {
        if matches!(
            e.kind(),
            std::io::ErrorKind::BrokenPipe | std::io::ErrorKind::ConnectionReset
        ) {
            closed()
        } else {
            anyhow!("{}: sending the request: {e}", path.display())
        }
    })?;
    let mut lines = BufReader::new(stream);
    let mut line = Vec::new();
    loop {
        line.clear();
        match lines.read_until(b'\n', &mut line) {
            Ok(0) => return Err(closed()),
            Ok(_) => {}
            Err(e) if e.kind() == std::io::ErrorKind::ConnectionReset => return Err(closed()),
            Err(e) => bail!("{}: reading the reply: {e}", path.display()),
        }
        let v: Value = serde_json::from_slice(&line).map_err(|e| {
            anyhow!(
                "{}: not a gateway reply ({e}): `{}`",
                path.display(),
                String::from_utf8_lossy(&line).trim_end()
            )
        })?;
        if let Some(s) = v["out"].as_str() {
            println!("{s}");
        } else if let Some(s) = v["err"].as_str() {
            eprintln!("{s}");
        } else if let Some(c) = v["exit"].as_i64() {
            std::io::stdout().flush().ok();
            return Ok(i32::try_from(c).unwrap_or(1));
        } else {
            bail!(
                "{}: a gateway reply without out, err or exit: {v}",
                path.display()
            );
        }
    }
}

/// The connection's write side: one line at a time from either pipe's thread.
type Sink = Arc<Mutex<std::io::Stdout>>;

fn send(sink: &Sink, v: &Value) -> std::io::Result<()> {
    let mut w = sink
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    writeln!(w, "{v}")?;
    w.flush()
}

/// Checks one request: the version, and arguments that are a `ctl` call
/// choosing neither the daemon (`--prefix`, `--config`) nor a socket.
fn check_request(line: &[u8]) -> Result<Vec<String>> {
    let v: Value = serde_json::from_slice(line).map_err(|e| anyhow!("not a request: {e}"))?;
    match v["fractune_gateway"].as_u64() {
        Some(VERSION) => {}
        Some(other) => bail!(
            "the client speaks gateway protocol {other}, this gateway {VERSION}: use the fractune of the installed package (/usr/bin/fractune)"
        ),
        None => bail!("not a request: no `fractune_gateway` version"),
    }
    let args: Vec<String> = v["args"]
        .as_array()
        .ok_or_else(|| anyhow!("request: `args` must be an array of strings"))?
        .iter()
        .map(|a| a.as_str().map(str::to_string))
        .collect::<Option<_>>()
        .ok_or_else(|| anyhow!("request: `args` must be an array of strings"))?;
    let parsed = super::Cli::try_parse_from(
        ["fractune".to_string(), "ctl".to_string()]
            .into_iter()
            .chain(args.iter().cloned()),
    )
    .map_err(|e| anyhow!("{}", super::one_line_clap_error(&e)))?;
    let Some(super::Command::Ctl(c)) = parsed.command else {
        bail!("only `ctl` requests are served");
    };
    if c.prefix.is_some() || c.config.is_some() || c.socket.is_some() {
        bail!(
            "--prefix, --config and --socket are the gateway's to choose: it serves the daemon of the system service"
        );
    }
    Ok(args)
}

/// The uid and pid of the peer on standard input (a connected Unix socket).
fn peer() -> Option<(u32, i32)> {
    let mut cred = libc::ucred {
        pid: 0,
        uid: 0,
        gid: 0,
    };
    let mut len = std::mem::size_of::<libc::ucred>() as libc::socklen_t;
    // SAFETY: `cred` and `len` are valid for writes of the sizes passed;
    // getsockopt on a descriptor that is not a socket fails with ENOTSOCK
    // and writes nothing.
    let rc = unsafe {
        libc::getsockopt(
            0,
            libc::SOL_SOCKET,
            libc::SO_PEERCRED,
            (&raw mut cred).cast(),
            &raw mut len,
        )
    };
    (rc == 0).then_some((cred.uid, cred.pid))
}

/// Serves one connection on stdin/stdout (as systemd's `Accept=yes` hands it).
pub fn serve(a: GatewayArgs) -> Result<()> {
    let sink: Sink = Arc::new(Mutex::new(std::io::stdout()));
    let mut line = Vec::new();
    std::io::stdin()
        .lock()
        .take(MAX_REQUEST)
        .read_until(b'\n', &mut line)
        .context("reading the request")?;
    let who = peer().map_or_else(
        || "a client".to_string(),
        |(u, p)| format!("uid {u} (pid {p})"),
    );
    let args = match check_request(&line) {
        Ok(args) => args,
        Err(e) => {
            eprintln!("fractune gateway: refused {who}: {e:#}");
            let _ = send(&sink, &json!({"err": format!("error: {e:#}")}));
            let _ = send(&sink, &json!({"exit": 2}));
            return Ok(());
        }
    };
    eprintln!("fractune gateway: {who}: ctl {}", args.join(" "));
    let exe = std::env::current_exe().context("the gateway's own binary")?;
    let mut child = std::process::Command::new(exe)
        .arg("ctl")
        .arg("--config")
        .arg(&a.config)
        .args(&args)
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .context("starting ctl")?;
    let (out, err) = (child.stdout.take(), child.stderr.take());
    let pid = libc::pid_t::try_from(child.id()).context("ctl's pid")?;
    let forward = |pipe: Box<dyn Read + Send>, key: &'static str, sink: Sink| {
        std::thread::spawn(move || {
            let mut r = BufReader::new(pipe);
            let mut buf = Vec::new();
            loop {
                buf.clear();
                match r.read_until(b'\n', &mut buf) {
                    Ok(0) | Err(_) => return true,
                    Ok(_) => {
                        let text = String::from_utf8_lossy(&buf);
                        if send(&sink, &json!({key: text.trim_end_matches('\n')})).is_err() {
                            // The client left (a `watch` interrupted): stop
                            // its request, which closes the other pipe too.
                            // SAFETY: kill has no memory preconditions; `pid`
                            // is our child, not reaped before both threads
                            // end, so it names no other process.
                            unsafe { libc::kill(pid, libc::SIGTERM) };
                            return false;
                        }
                    }
                }
            }
        })
    };
    let threads = [
        out.map(|p| forward(Box::new(p), "out", sink.clone())),
        err.map(|p| forward(Box::new(p), "err", sink.clone())),
    ];
    for t in threads.into_iter().flatten() {
        let _ = t.join();
    }
    let status = child.wait().context("waiting for ctl")?;
    let code = status.code().unwrap_or(1);
    let _ = send(&sink, &json!({"exit": code}));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_named_socket_wins_and_a_named_daemon_is_reached_directly() {
        let s = Path::new("/tmp/x.sock");
        assert_eq!(route(Some(s), true), Route::Gateway(s.to_path_buf()));
        assert_eq!(route(None, true), Route::Direct);
    }

    #[test]
    fn requests_are_ctl_calls_of_this_version_that_choose_no_daemon() {
        let ok = check_request(br#"{"fractune_gateway": 1, "args": ["status", "--json"]}"#);
        assert_eq!(ok.expect("a status"), ["status", "--json"]);
        for (line, says) in [
            (&br#"{"fractune_gateway": 2, "args": []}"#[..], "protocol 2"),
            (
                br#"{"fractune_gateway": 1, "args": ["--prefix", "p", "status"]}"#,
                "the gateway's to choose",
            ),
            (
                br#"{"fractune_gateway": 1, "args": ["status", "--config=/etc/shadow"]}"#,
                "the gateway's to choose",
            ),
            (
                br#"{"fractune_gateway": 1, "args": ["run"]}"#,
                "unrecognized subcommand",
            ),
            (br#"{"fractune_gateway": 1}"#, "array of strings"),
            (b"", "not a request"),
        ] {
            let e = check_request(line).expect_err("refused").to_string();
            assert!(e.contains(says), "{}: {e}", String::from_utf8_lossy(line));
        }
    }
}
