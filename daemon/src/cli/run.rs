//! `fractune run` and `fractune check-config`.

use super::output::{name_of, print_json};
use crate::config::load;
use anyhow::Result;
use clap::Args;
use serde_json::{Map, json};

/// `fractune run`.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// Daemon configuration (default: the embedded `configs/sim.toml`).
    #[arg(long)]
    pub config: Option<String>,
    /// Stop after this many seconds and print each loop's report (default: run until killed).
    #[arg(long, value_parser = super::parse_positive)]
    pub duration: Option<f64>,
    /// Print the reports as one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Serve OpenMetrics for Prometheus on ADDR (`host:port`; overrides
    /// `[daemon] metrics_listen`).
    #[arg(long, value_name = "ADDR", value_parser = parse_listen)]
    pub metrics: Option<std::net::SocketAddr>,
}

fn parse_listen(s: &str) -> std::result::Result<std::net::SocketAddr, String> {
    crate::config::metrics_address(s)
}

/// `fractune check-config`.
#[derive(Debug, Args)]
pub struct CheckConfigArgs {
    /// The configuration file.
    pub file: String,
}

fn read(config: Option<&str>) -> Result<(String, String)> {
    crate::config::source(config)
}

/// Runs `fractune check-config`.
pub fn check(a: CheckConfigArgs) -> Result<()> {
    let (text, source) = read(Some(&a.file))?;
    let checked = load(&text, &source).and_then(|l| {
        let standings = crate::gate::door::admit_configured_all(&l.axes, &text, &source)?;
        Ok((l, standings))
    });
    let (loaded, standings) = match checked {
        Ok(l) => l,
        // One error per line (the binary's edge folds a message to one line).
        Err(e) => {
            let text = format!("{e:#}");
            let mut lines = text.lines();
            eprintln!("error: {}", lines.next().unwrap_or_default());
            for line in lines {
                eprintln!("  {line}");
            }
            std::process::exit(1);
        }
    };
    let axes = &loaded.axes;
    println!(
        "{source}: ok, {} axis(es): {}",
        axes.len(),
        axes.iter()
            .map(|a| a.config.name.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    );
    // What each configured controller is, through the door.
    for (axis, (standing, gate)) in axes.iter().zip(&standings) {
        let figures = gate.as_ref().map_or(String::new(), |g| {
            format!(
                ": PM {}, GM {}",
                g.phase_margin_deg
                    .map_or("unknown".into(), |p| format!("{p:.1}°")),
                crate::report::margin_text(g.gain_margin_db)
            )
        });
        println!(
            "axis {}: controller {}{figures}",
            axis.config.name,
            standing.describe()
        );
    }
    for axis in axes {
        if let Some(structure) = axis.config.drive.structure() {
            println!("axis {}: {structure}", axis.config.name);
        }
    }
    for bus in &loaded.buses {
        println!("bus: {bus}");
    }
    for w in &loaded.warnings {
        println!("warning: {w}");
    }
    Ok(())
}

/// Logs to the journal with structured fields when systemd connected
/// stderr to it (`JOURNAL_STREAM` names stderr's device and inode), else to
/// stderr as text or JSON lines.
///
/// In the journal every event field is a journal field: `AXIS=servo`,
/// `RETUNE_ID=3`, `EVENT=applied`, with the level as `PRIORITY` (error 3,
/// warn 4, info 6, debug and trace 7), so `journalctl -u fractune
/// AXIS=servo EVENT=applied` finds one axis's applies.
fn init_logging(format: crate::config::LogFormat) {
    use std::io::IsTerminal;
    if stderr_is_journal()
        && let Some(journal) = journald_layer()
    {
        use tracing_subscriber::layer::SubscriberExt as _;
        use tracing_subscriber::util::SubscriberInitExt as _;
        if tracing_subscriber::registry()
            .with(journal)
            .try_init()
            .is_ok()
        {
            return;
        }
    }
    let builder = tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_target(false)
        .with_ansi(std::io::stderr().is_terminal());
    // A second initialisation (tests calling run twice) keeps the first.
    let _ = match format {
        crate::config::LogFormat::Text => builder.try_init(),
        crate::config::LogFormat::Json => builder.json().try_init(),
    };
}

/// Whether stderr is the journal's stream (systemd's `JOURNAL_STREAM` is
/// `device:inode` of it; a child that inherited the variable but not the
/// stream logs to stderr as usual).
fn stderr_is_journal() -> bool {
    use std::os::unix::fs::MetadataExt as _;
    let Some(stream) = std::env::var_os("JOURNAL_STREAM") else {
        return false;
    };
    let Some((dev, ino)) = stream.to_str().and_then(|s| s.split_once(':')) else {
        return false;
    };
    let (Ok(dev), Ok(ino)) = (dev.parse::<u64>(), ino.parse::<u64>()) else {
        return false;
    };
    std::fs::metadata("/proc/self/fd/2").is_ok_and(|m| m.dev() == dev && m.ino() == ino)
}

/// The journal's native protocol (structured fields, no prefix); `None`
/// when its socket is not there (then stderr, which the journal takes anyway).
fn journald_layer() -> Option<tracing_journald::Layer> {
    use tracing_journald::{Priority, PriorityMappings};
    let layer = tracing_journald::layer().ok()?;
    Some(
        layer
            .with_field_prefix(None)
            .with_syslog_identifier("fractune".into())
            .with_priority_mappings(PriorityMappings {
                info: Priority::Informational,
                debug: Priority::Debug,
                ..PriorityMappings::new()
            }),
    )
}

/// Runs `fractune run`.
pub fn run(a: RunArgs) -> Result<()> {
    let (text, source) = read(a.config.as_deref())?;
    let mut loaded = load(&text, &source)?;
    if let Some(addr) = a.metrics {
        loaded.daemon.metrics_addr = Some(addr);
    }
    // The door: every configured controller passes its axis's gate (or the
    // config says to run it unchecked) before anything starts.
    let standings: Vec<crate::gate::door::Standing> =
        crate::gate::door::admit_configured_all(&loaded.axes, &text, &source)?
            .into_iter()
            .map(|(s, _)| s)
            .collect();
    let axes = loaded.axes;
    let banner = || {
        if a.json {
            return;
        }
        println!(
            "state dir {}, IPC prefix `{}`, {} logs",
            loaded.daemon.state_dir.display(),
            loaded.daemon.ipc_prefix,
            name_of(&loaded.daemon.log_format)
        );
        for ax in &axes {
            println!(
                "axis {}: {} Hz, {} order {} ({} sections), setpoint {}",
                ax.config.name,
                ax.config.rate_hz,
                name_of(&ax.discrete.method),
                ax.discrete.order,
                ax.discrete.sections.len(),
                ax.config.setpoint
            );
        }
        if a.duration.is_none() {
            println!(
                "running; stop with Ctrl-C (or pass --duration S for a timed run with a report)"
            );
        }
    };
    init_logging(loaded.daemon.log_format);
    for w in &loaded.warnings {
        tracing::warn!("{w}");
    }
    crate::rt::systemd::install_signal_handlers();
    for (axis, standing) in axes.iter().zip(&standings) {
        if !standing.passed() {
            tracing::warn!(
                axis = axis.config.name.as_str(),
                "axis {}: the configured controller is {}",
                axis.config.name,
                standing.describe()
            );
        }
    }
    let reports = crate::supervisor::run(
        &axes,
        &standings,
        a.duration,
        &loaded.daemon.ipc_prefix,
        &loaded.daemon,
        banner,
    )?;
    let why = crate::rt::systemd::stop_signal().unwrap_or("the end of --duration");
    for r in &reports {
        tracing::info!(
            axis = r.name.as_str(),
            event = "stopped",
            "axis {}: stopped on {why} at its safe output {} after {} ticks",
            r.name,
            r.output,
            r.ticks
        );
    }
    if a.json || a.duration.is_none() {
        let mut obj = Map::new();
        obj.insert("config".into(), json!(source));
        obj.insert(
            "daemon".into(),
            json!({"state_dir": loaded.daemon.state_dir, "ipc_prefix": loaded.daemon.ipc_prefix}),
        );
        obj.insert("axes".into(), serde_json::to_value(&reports)?);
        return print_json(&obj);
    }
    for r in &reports {
        println!(
            "{}: {} ticks, period error p50 {} µs, p99 {} µs, max {:.1} µs, {} overruns; y = {:.5} (setpoint {}), u = {:.5}",
            r.name,
            r.ticks,
            r.timing.p50_us,
            r.timing.p99_us,
            r.timing.max_us,
            r.timing.overruns,
            r.measurement,
            r.setpoint,
            r.output
        );
    }
    Ok(())
}
