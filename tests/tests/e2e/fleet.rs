//! Fleet visibility as operators use it: the metrics endpoint scraped by a
//! real Prometheus (Debian's package) with busy processes on every core and
//! checked by `promtool`, the shipped Prometheus config and rules, and the
//! daemon's logs in a real `systemd-journald`.

use super::*;

/// The first of `candidates` that exists.
fn tool(candidates: &[&str]) -> Option<std::path::PathBuf> {
    candidates
        .iter()
        .map(std::path::PathBuf::from)
        .find(|p| p.exists())
}

/// A Prometheus instant query: each result's labels and value.
fn query(web: u16, q: &str) -> Vec<(Value, f64)> {
    let out = std::process::Command::new("curl")
        .args(["-sfG", &format!("http://127.0.0.1:{web}/api/v1/query")])
        .args(["--data-urlencode", &format!("query={q}")])
        .output()
        .expect("curl");
    let v: Value = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("query {q}: {e}: {}", String::from_utf8_lossy(&out.stdout)));
    assert_eq!(v["status"], "success", "{q}: {v}");
    v["data"]["result"]
        .as_array()
        .expect("vector")
        .iter()
        .map(|r| {
            let x = r["value"][1]
                .as_str()
                .expect("value")
                .parse::<f64>()
                .expect("number");
            (r["metric"].clone(), x)
        })
        .collect()
}

/// The value of `q` for `axis` (panics, naming it, when absent).
fn query_axis(web: u16, q: &str, axis: &str) -> f64 {
    let r = query(web, q);
    r.iter()
        .find(|(m, _)| m["axis"] == axis)
        .map(|(_, x)| *x)
        .unwrap_or_else(|| panic!("no {axis} in {q}: {r:?}"))
}

/// A child process killed when the test ends, however it ends.
struct Killed(std::process::Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The bucket (index into the 1-2-5 bounds, then +Inf) a period error of
/// `us` microseconds falls in.
fn bucket_of(us: f64) -> usize {
    const BOUNDS_US: [f64; 10] = [
        5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0, 1000.0, 2000.0, 5000.0,
    ];
    BOUNDS_US
        .iter()
        .position(|&b| us <= b + 1e-9)
        .unwrap_or(BOUNDS_US.len())
}

/// `sim.toml` (both axes) with `[daemon] metrics_listen` on a free port.
fn metrics_config(tag: &str) -> (String, String, u16) {
    let (cfg, prefix) = sim_config(tag);
    let port = free_port();
    let text = std::fs::read_to_string(&cfg).expect("config").replacen(
        "[daemon]\n",
        &format!("[daemon]\nmetrics_listen = \"127.0.0.1:{port}\"\n"),
        1,
    );
    std::fs::write(&cfg, text).expect("write config");
    (cfg, prefix, port)
}

/// The endpoint as Prometheus and promtool see it, while both axes run with
/// a busy process on every core: `promtool check metrics` passes (names,
/// units, `_total`, help), OpenMetrics is served when asked for, and a real
/// Prometheus scraping every second agrees with `ctl status` on each axis's
/// tick rate (within 3 %) and period-error p99 (the same or the next bucket:
/// Prometheus interpolates inside a bucket, `ctl status` has 1 µs bins).
#[test]
fn prometheus_scrapes_both_axes_under_load_and_agrees_with_ctl_status() {
    let (Some(prometheus), Some(promtool)) =
        (tool(&["/usr/bin/prometheus"]), tool(&["/usr/bin/promtool"]))
    else {
        fractune_e2e::skip(
            "Prometheus is not installed",
            "apt-get install prometheus (.ci/run installs it)",
        );
        return;
    };
    fractune_e2e::ran();
    let _load = Load::on_every_core();
    let (cfg, prefix, port) = metrics_config("metrics");
    let daemon = spawn_daemon_ready(&cfg);

    // The Prometheus text format by default, and it lints clean.
    let (head, body) = http_get(port, "/metrics", None);
    assert!(
        head.starts_with("HTTP/1.0 200") || head.starts_with("HTTP/1.1 200"),
        "{head}"
    );
    assert!(head.contains("text/plain; version=0.0.4"), "{head}");
    for name in [
        "fractune_loop_ticks_total{axis=\"servo\"}",
        "fractune_loop_period_error_seconds_bucket{axis=\"vtol\",le=\"+Inf\"}",
        "fractune_axis_mode{axis=\"servo\",mode=\"controller\"} 1",
        "fractune_drive_connected{axis=\"vtol\"} 1",
        "fractune_drive_reconnects_total{axis=\"servo\"} 0",
        "fractune_retune_state{axis=\"servo\",state=\"idle\"} 1",
    ] {
        assert!(body.contains(name), "{name} missing in:\n{body}");
    }
    let mut check = std::process::Command::new(&promtool)
        .args(["check", "metrics"])
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("promtool");
    {
        use std::io::Write as _;
        check
            .stdin
            .take()
            .expect("stdin")
            .write_all(body.as_bytes())
            .expect("feed promtool");
    }
    let out = check.wait_with_output().expect("promtool");
    assert!(
        out.status.success() && out.stdout.is_empty() && out.stderr.is_empty(),
        "promtool check metrics: {}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    // OpenMetrics when asked for, as Prometheus asks.
    let (head, om) = http_get(
        port,
        "/metrics",
        Some("application/openmetrics-text;version=1.0.0,text/plain;version=0.0.4;q=0.5"),
    );
    assert!(
        head.contains("application/openmetrics-text; version=1.0.0"),
        "{head}"
    );
    assert!(om.ends_with("# EOF\n"), "{om}");
    assert!(
        om.contains("# UNIT fractune_loop_period_error_seconds seconds"),
        "{om}"
    );
    let (head, _) = http_get(port, "/nothing", None);
    assert!(head.contains(" 404 "), "{head}");

    // A real Prometheus, scraping every second.
    let dir = tempdir();
    let web = free_port();
    std::fs::write(
        dir.join("prometheus.yml"),
        format!(
            "global:\n  scrape_interval: 1s\n  evaluation_interval: 1s\nscrape_configs:\n  - job_name: fractune\n    static_configs:\n      - targets: ['127.0.0.1:{port}']\n"
        ),
    )
    .expect("prometheus.yml");
    let _prom = Killed(
        std::process::Command::new(&prometheus)
            .arg(format!(
                "--config.file={}",
                dir.join("prometheus.yml").display()
            ))
            .arg(format!(
                "--storage.tsdb.path={}",
                dir.join("data").display()
            ))
            .arg(format!("--web.listen-address=127.0.0.1:{web}"))
            .arg("--log.level=warn")
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .expect("start prometheus"),
    );
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    let up_since = loop {
        let up = std::process::Command::new("curl")
            .args(["-sfG", &format!("http://127.0.0.1:{web}/api/v1/query")])
            .args(["--data-urlencode", "query=up{job=\"fractune\"}"])
            .output()
            .ok()
            .and_then(|o| serde_json::from_slice::<Value>(&o.stdout).ok())
            .and_then(|v| {
                v["data"]["result"][0]["value"][1]
                    .as_str()
                    .map(str::to_string)
            });
        if up.as_deref() == Some("1") {
            break std::time::Instant::now();
        }
        assert!(
            std::time::Instant::now() < deadline,
            "Prometheus never scraped the daemon"
        );
        std::thread::sleep(std::time::Duration::from_millis(300));
    };
    // Ten seconds of scrapes for a 10 s rate window.
    std::thread::sleep(std::time::Duration::from_secs(12).saturating_sub(up_since.elapsed()));
    for axis in ["servo", "vtol"] {
        let s = axis_status(&prefix, axis);
        let nominal = f(&s, "rate_hz");
        let rate = query_axis(web, "rate(fractune_loop_ticks_total[10s])", axis);
        assert!(
            rel(rate, nominal) < 0.03,
            "{axis}: Prometheus tick rate {rate:.2}/s, ctl status rate_hz {nominal}"
        );
        // The last scrape's tick count is at most ~1.2 s behind ctl status.
        let ticks = query_axis(web, "fractune_loop_ticks_total", axis);
        let lag = (f(&s, "ticks") - ticks) / nominal;
        assert!(
            (-0.1..1.5).contains(&lag),
            "{axis}: ticks {ticks} vs ctl {} ({lag:.2} s)",
            s["ticks"]
        );
        let p99_prom = 1e6
            * query_axis(
                web,
                "histogram_quantile(0.99, fractune_loop_period_error_seconds_bucket)",
                axis,
            );
        let p99_ctl = f(&s["timing"], "p99_us");
        assert!(
            bucket_of(p99_prom).abs_diff(bucket_of(p99_ctl)) <= 1,
            "{axis}: period-error p99 {p99_prom:.1} µs (Prometheus) vs {p99_ctl} µs (ctl status)"
        );
        assert!(f(&s["timing"], "periods") > 0.0, "{s}");
        eprintln!(
            "{axis}: ticks {rate:.2}/s (nominal {nominal}), period-error p99 {p99_prom:.1} µs (Prometheus) / {p99_ctl} µs (ctl status)"
        );
        let mode = query(web, "fractune_axis_mode == 1");
        assert!(
            mode.iter()
                .any(|(m, _)| m["axis"] == axis && m["mode"] == "controller"),
            "{axis}: {mode:?}"
        );
        assert_eq!(query_axis(web, "fractune_drive_connected", axis), 1.0);
        assert_eq!(query_axis(web, "fractune_axis_safe_state", axis), 0.0);
    }
    let (status, _) = stop(daemon, "-TERM");
    assert!(status.success(), "{status}");
}

/// The shipped scrape config and rules are what promtool accepts, and the
/// alert rules fire on the series that should fire them (and only then):
/// `configs/prometheus/rules.test.yml`.
#[test]
fn the_shipped_prometheus_config_and_rules_pass_promtool() {
    let Some(promtool) = tool(&["/usr/bin/promtool"]) else {
        fractune_e2e::skip(
            "promtool is not installed",
            "apt-get install prometheus (.ci/run installs it)",
        );
        return;
    };
    fractune_e2e::ran();
    let dir = workspace_root().join("configs/prometheus");
    for args in [
        vec!["check", "config", "prometheus.yml"],
        vec!["check", "rules", "rules.yml"],
        vec!["test", "rules", "rules.test.yml"],
    ] {
        let out = std::process::Command::new(&promtool)
            .args(&args)
            .current_dir(&dir)
            .output()
            .expect("promtool");
        let text = format!(
            "{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(
            out.status.success() && text.contains("SUCCESS"),
            "promtool {args:?}: {text}"
        );
    }
}

/// Under systemd (stderr is the journal stream named by `JOURNAL_STREAM`)
/// the daemon logs through the journal's native protocol: a real
/// `systemd-journald` (in a private mount namespace, its own `/run`) stores
/// entries with `AXIS`, `EVENT`, `RETUNE_ID` fields and a priority per
/// level, so `journalctl AXIS=servo` selects one axis.
#[test]
fn under_systemd_the_logs_are_journal_entries_with_axis_and_event_fields() {
    let journald = tool(&[
        "/lib/systemd/systemd-journald",
        "/usr/lib/systemd/systemd-journald",
    ]);
    let usable = journald.is_some()
        && tool(&["/usr/bin/journalctl", "/bin/journalctl"]).is_some()
        && tool(&["/usr/bin/systemd-cat", "/bin/systemd-cat"]).is_some()
        && std::process::Command::new("unshare")
            .args(["-m", "true"])
            .status()
            .is_ok_and(|s| s.success());
    if !usable {
        fractune_e2e::skip(
            "systemd-journald, journalctl or a private mount namespace (unshare -m, root) is missing",
            "run as root with Debian's systemd package (.ci/run does)",
        );
        return;
    }
    fractune_e2e::ran();
    let journald = journald.expect("journald");
    let (cfg, _prefix) = sim_config("journal");
    // The servo's simulated drive faults for 0.3 s after 1 s: a warning.
    let text = std::fs::read_to_string(&cfg).expect("config").replacen(
        "plant = \"servo\"\n",
        "plant = \"servo\"\nfault_s = [1.0, 0.3]\n",
        1,
    );
    std::fs::write(&cfg, text).expect("write config");
    let dir = tempdir();
    let out = dir.join("journal.json");
    let servo_only = dir.join("servo.json");
    let script = format!(
        r#"set -e
mount -t tmpfs tmpfs /run
mkdir -p /run/systemd/journal /run/log/journal
{journald} &
JP=$!
trap 'kill $JP 2>/dev/null || true' EXIT
for i in $(seq 100); do [ -S /run/systemd/journal/socket ] && [ -S /run/systemd/journal/stdout ] && break; sleep 0.05; done
systemd-cat -t fractune sh -c 'export JOURNAL_STREAM=$(stat -L -c %d:%i /proc/self/fd/2); exec "$0" run --config "$1" --duration 3' {bin} {cfg}
sleep 0.5
journalctl -D /run/log/journal -o json --no-pager > {out}
journalctl -D /run/log/journal -o json --no-pager AXIS=servo > {servo_only}
"#,
        journald = journald.display(),
        bin = fractune_bin().display(),
        cfg = cfg,
        out = out.display(),
        servo_only = servo_only.display(),
    );
    let run = std::process::Command::new("unshare")
        .args(["-m", "--propagation", "private", "sh", "-c", &script])
        .output()
        .expect("unshare");
    assert!(
        run.status.success(),
        "journal run: {}{}",
        String::from_utf8_lossy(&run.stdout),
        String::from_utf8_lossy(&run.stderr)
    );
    let entries = |p: &std::path::Path| -> Vec<Value> {
        std::fs::read_to_string(p)
            .expect("journal export")
            .lines()
            .map(|l| serde_json::from_str(l).expect("journal JSON"))
            .collect()
    };
    let all = entries(&out);
    let ours: Vec<&Value> = all
        .iter()
        .filter(|e| e["SYSLOG_IDENTIFIER"] == "fractune" && e["_TRANSPORT"] == "journal")
        .collect();
    let find = |axis: &str, event: &str| {
        ours.iter()
            .find(|e| e["AXIS"] == axis && e["EVENT"] == event)
            .unwrap_or_else(|| panic!("no {axis}/{event} entry in {ours:#?}"))
    };
    let fault = find("servo", "safe-state");
    assert_eq!(fault["PRIORITY"], "4", "a warning: {fault}");
    assert!(
        fault["MESSAGE"]
            .as_str()
            .is_some_and(|m| m.contains("safe state")),
        "{fault}"
    );
    for axis in ["servo", "vtol"] {
        let stopped = find(axis, "stopped");
        assert_eq!(stopped["PRIORITY"], "6", "info: {stopped}");
    }
    assert!(
        !ours
            .iter()
            .any(|e| e["AXIS"] == "vtol" && e["EVENT"] == "safe-state"),
        "only the servo faulted"
    );
    // The log lines went through the native protocol, not as stream text
    // (stdout, the banner and reports, is the journal's stream as usual).
    assert!(
        !all.iter().any(|e| e["_TRANSPORT"] == "stdout"
            && e["MESSAGE"]
                .as_str()
                .is_some_and(|m| m.contains("safe state"))),
        "a log line reached the journal as text: {all:#?}"
    );
    let servo = entries(&servo_only);
    assert!(servo.len() >= 2, "{servo:#?}");
    assert!(servo.iter().all(|e| e["AXIS"] == "servo"), "{servo:#?}");
}

/// Where the e2e tests keep what people look at after a run (screenshots).
fn artifacts_dir() -> std::path::PathBuf {
    let target = std::env::var_os("CARGO_TARGET_DIR")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| workspace_root().join("target"));
    let dir = target.join("e2e-artifacts");
    std::fs::create_dir_all(&dir).expect("artifacts dir");
    dir
}

/// A live retune, as an operator would review it: the stage's `report.html`
/// (found by `ctl report AXIS --html`) is one self-contained page that loads
/// in headless Chromium with no console errors and draws every plot, the
/// gate's checks one by one, and — after the apply, a setpoint step in the
/// validation window and its pass — the measured step over the predicted
/// one. Under a busy process on every core. The screenshot is kept in
/// `target/e2e-artifacts/retune-report.png`.
#[test]
fn a_retune_leaves_one_page_that_chromium_shows_with_the_measured_step() {
    let browser_ok = tool(&["/usr/bin/chromium"]).is_some()
        && tool(&["/usr/bin/chromedriver"]).is_some()
        && std::process::Command::new("python3")
            .args(["-c", "import selenium"])
            .output()
            .is_ok_and(|o| o.status.success());
    if !browser_ok {
        fractune_e2e::skip(
            "headless Chromium (chromium, chromium-driver) or Python's selenium is missing",
            "apt-get install chromium chromium-driver; pip install selenium (.ci/run does)",
        );
        return;
    }
    fractune_e2e::ran();
    let _load = Load::on_every_core();
    let (cfg, prefix, _state) = retune_config("html");
    let daemon = spawn_daemon_ready(&cfg);
    wait_status(&prefix, "fast", 20.0, settled);
    let staged = run_json(&[
        "ctl", "tune", "fast", "--method", "step", "--wait", "--json", "--prefix", &prefix,
    ]);
    assert_eq!(staged["gate_passed"], true, "{staged}");
    let dir = std::path::PathBuf::from(staged["report_dir"].as_str().expect("report dir"));
    let staged_page = std::fs::read_to_string(dir.join("report.html")).expect("a page per stage");
    assert!(
        staged_page.contains("staged; the gate passed it"),
        "{}",
        dir.display()
    );
    // Apply, then step the setpoint inside the 2 s validation window.
    run_json(&["ctl", "apply", "fast", "--json", "--prefix", &prefix]);
    run_json(&[
        "ctl", "setpoint", "fast", "1.2", "--json", "--prefix", &prefix,
    ]);
    let s = wait_status(&prefix, "fast", 30.0, |s| s["outcome"] == "validated");
    assert_eq!(f(&s["validations"], "passed"), 1.0, "{s}");
    // The page is rewritten off the supervisor thread: wait for it.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    while !dir.join("validation.json").exists() {
        assert!(
            std::time::Instant::now() < deadline,
            "no validation.json in {}",
            dir.display()
        );
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    std::thread::sleep(std::time::Duration::from_millis(300));
    let out = run(&["ctl", "report", "fast", "--html", "--prefix", &prefix]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let page = std::path::PathBuf::from(String::from_utf8_lossy(&out.stdout).trim());
    assert_eq!(page, dir.join("report.html"));
    let validation: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("validation.json")).expect("json"))
            .expect("validation.json");
    assert_eq!(validation["outcome"], "validated", "{validation}");
    assert!(
        (f(&validation, "setpoint_step") - 0.2).abs() < 1e-6,
        "the step the window saw: {validation}"
    );
    // The measured loop ends where the setpoint went.
    let csv = std::fs::read_to_string(dir.join("validation.csv")).expect("validation.csv");
    let last: Vec<f64> = csv
        .lines()
        .last()
        .expect("rows")
        .split(',')
        .map(|x| x.parse().expect("number"))
        .collect();
    assert!(
        (last[2] - 1.2).abs() < 0.05,
        "y at the window's end: {last:?}"
    );
    let text = std::fs::read_to_string(&page).expect("page");
    assert!(text.contains("applied and validated"), "status");
    assert!(
        text.contains("measured over predicted"),
        "the validation plot"
    );

    let shot = artifacts_dir().join("retune-report.png");
    let out = std::process::Command::new("python3")
        .arg(workspace_root().join("tests/python/page_check.py"))
        .arg(&page)
        .arg(&shot)
        .output()
        .expect("page_check.py");
    assert!(
        out.status.success(),
        "page_check: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let seen: Value = serde_json::from_slice(&out.stdout).expect("page_check JSON");
    eprintln!("page as Chromium saw it: {seen}");
    assert_eq!(seen["ready_state"], "complete", "{seen}");
    assert_eq!(
        seen["console"],
        serde_json::json!([]),
        "console errors: {seen}"
    );
    assert_eq!(
        seen["external"],
        serde_json::json!([]),
        "nothing fetched: {seen}"
    );
    // Experiment, Bode, Nyquist, predicted step, validation: all drawn.
    assert!(f(&seen, "svg_drawn") >= 5.0, "{seen}");
    assert!(
        f(&seen, "check_rows") >= 6.0,
        "a row per gate check: {seen}"
    );
    assert_eq!(f(&seen, "failed_checks"), 0.0, "{seen}");
    assert_eq!(seen["gate"], "passed");
    assert!(
        seen["validation"]
            .as_str()
            .is_some_and(|v| v.contains("setpoint step of 0.2")),
        "{seen}"
    );
    let sc = &seen["screenshot"];
    assert!(
        f(sc, "ink_share") > 0.05 && f(sc, "colors") > 50.0,
        "a blank screenshot: {sc}"
    );
    assert!(shot.exists());
    let (status, _) = stop(daemon, "-TERM");
    assert!(status.success(), "{status}");
}

/// A bad metrics address is a config error naming its key and line, a
/// malformed `--metrics` a usage error, a port already taken fails the start
/// (naming it, before READY), and a garbage request neither stops the
/// endpoint nor the daemon.
#[test]
fn metrics_addresses_are_checked_and_bad_requests_are_answered() {
    let (cfg, _prefix, _) = metrics_config("metrics-bad");
    let text = std::fs::read_to_string(&cfg).expect("config");
    for (bad, needle) in [
        ("localhost", "expected host:port"),
        ("127.0.0.1:99999", "expected host:port"),
        ("no.such.host.invalid:9464", "no.such.host.invalid:9464"),
    ] {
        let broken = text
            .lines()
            .map(|l| {
                if l.starts_with("metrics_listen") {
                    format!("metrics_listen = \"{bad}\"")
                } else {
                    l.to_string()
                }
            })
            .collect::<Vec<_>>()
            .join("\n");
        let path = tempdir().join("bad-metrics.toml");
        std::fs::write(&path, broken).expect("write");
        let (code, err) = run_err(&["check-config", path.to_str().expect("utf8")]);
        assert_eq!(code, 1, "{err}");
        assert!(
            err.contains(":1: daemon.metrics_listen:") && err.contains(needle),
            "{bad}: {err}"
        );
    }
    let (code, err) = run_err(&["run", "--metrics", "nonsense", "--duration", "1"]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("--metrics") && err.contains("host:port"),
        "{err}"
    );

    // A port already taken: the start fails, naming it.
    let taken = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
    let port = taken.local_addr().expect("addr").port();
    let (sim, _) = sim_config("metrics-taken");
    let (code, err) = run_err(&[
        "run",
        "--config",
        &sim,
        "--metrics",
        &format!("127.0.0.1:{port}"),
        "--duration",
        "2",
    ]);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains(&format!(
            "metrics endpoint: cannot listen on 127.0.0.1:{port}"
        )),
        "{err}"
    );
    drop(taken);

    // Garbage on the socket: an HTTP error, then a good scrape still works.
    let (cfg, prefix, port) = metrics_config("metrics-garbage");
    let daemon = spawn_daemon_ready(&cfg);
    {
        use std::io::{Read as _, Write as _};
        let mut s = std::net::TcpStream::connect(("127.0.0.1", port)).expect("connect");
        s.set_read_timeout(Some(std::time::Duration::from_secs(10)))
            .expect("timeout");
        s.write_all(b"\x00\xffNOT HTTP AT ALL\r\n\r\n")
            .expect("write");
        let mut reply = Vec::new();
        let _ = s.read_to_end(&mut reply);
        let reply = String::from_utf8_lossy(&reply);
        assert!(
            reply.is_empty() || reply.starts_with("HTTP/1.1 400"),
            "{reply}"
        );
    }
    let (head, _) = http_get(port, "/metrics", None);
    assert!(head.contains(" 200 "), "{head}");
    let (head, _) = {
        use std::io::{Read as _, Write as _};
        let mut s = std::net::TcpStream::connect(("127.0.0.1", port)).expect("connect");
        s.write_all(b"POST /metrics HTTP/1.0\r\n\r\n")
            .expect("write");
        let mut reply = String::new();
        s.read_to_string(&mut reply).expect("reply");
        let (h, b) = reply.split_once("\r\n\r\n").expect("headers");
        (h.to_string(), b.to_string())
    };
    assert!(head.contains(" 405 "), "{head}");
    assert!(axis_status(&prefix, "servo")["ticks"].as_u64() > Some(0));
    let (status, _) = stop(daemon, "-TERM");
    assert!(status.success(), "{status}");
}
