//! `fractune ctl`: the client of a running daemon (today: live telemetry).

use crate::config::{DEFAULT_CONFIG, load};
use crate::ipc::{self, Telemetry};
use anyhow::{Context, Result, anyhow, bail};
use clap::{Args, Subcommand};
use serde_json::json;
use std::time::{Duration, Instant};

/// `fractune ctl`.
#[derive(Debug, Args)]
pub struct CtlArgs {
    /// What to ask.
    #[command(subcommand)]
    pub command: CtlCommand,
    /// IPC prefix of the daemon (default: the one in --config, or the built-in config's).
    #[arg(long, global = true)]
    pub prefix: Option<String>,
    /// The daemon's configuration (to read its IPC prefix).
    #[arg(long, global = true)]
    pub config: Option<String>,
}

/// Client commands.
#[derive(Debug, Subcommand)]
pub enum CtlCommand {
    /// Live telemetry of an axis: one line per sample.
    Watch(WatchArgs),
}

/// `ctl watch`.
#[derive(Debug, Args)]
pub struct WatchArgs {
    /// Axis name.
    pub axis: String,
    /// Stop after this many samples (default: until interrupted).
    #[arg(long)]
    pub count: Option<u64>,
    /// Give up if no sample arrives for this long (s).
    #[arg(long, default_value_t = 5.0)]
    pub timeout: f64,
    /// One JSON object per sample.
    #[arg(long)]
    pub json: bool,
}

fn prefix(a: &CtlArgs) -> Result<String> {
    if let Some(p) = &a.prefix {
        return Ok(p.clone());
    }
    let (text, source) = match &a.config {
        Some(path) => (
            std::fs::read_to_string(path).with_context(|| format!("cannot read {path}"))?,
            path.clone(),
        ),
        None => (DEFAULT_CONFIG.to_string(), "built-in sim.toml".into()),
    };
    Ok(load(&text, &source)?.daemon.ipc_prefix)
}

/// Runs `fractune ctl`.
pub fn run(a: CtlArgs) -> Result<()> {
    let prefix = prefix(&a)?;
    match a.command {
        CtlCommand::Watch(w) => watch(&prefix, &w),
    }
}

fn watch(prefix: &str, w: &WatchArgs) -> Result<()> {
    let node = ipc::node(&format!("fractune-ctl-{}", std::process::id()))?;
    let service = ipc::telemetry(&node, prefix, &w.axis)?;
    let sub = service
        .subscriber_builder()
        .buffer_size(ipc::TELEMETRY_BUFFER)
        .create()
        .map_err(|e| anyhow!("telemetry subscriber: {e:?}"))?;
    let mut seen = 0u64;
    let mut last = Instant::now();
    let timeout = Duration::from_secs_f64(w.timeout.max(0.001));
    loop {
        let mut got = false;
        while let Some(sample) = sub.receive().map_err(|e| anyhow!("receive: {e:?}"))? {
            let s: &Telemetry = &sample;
            got = true;
            if w.json {
                println!(
                    "{}",
                    json!({"axis": w.axis, "time_ns": s.time_ns, "seq": s.seq, "setpoint": s.setpoint,
                           "measurement": s.measurement, "output": s.output, "error": s.error,
                           "mode": s.mode, "flags": s.flags})
                );
            } else {
                println!(
                    "{} #{:>8}  setpoint {:>10.5}  y {:>10.5}  u {:>10.5}  e {:>10.5}",
                    w.axis, s.seq, s.setpoint, s.measurement, s.output, s.error
                );
            }
            seen += 1;
            if w.count.is_some_and(|n| seen >= n) {
                return Ok(());
            }
        }
        if got {
            last = Instant::now();
        } else if last.elapsed() > timeout {
            if seen == 0 {
                bail!(
                    "no telemetry from axis `{}` under prefix `{prefix}` within {} s: is the daemon running with this prefix?",
                    w.axis,
                    w.timeout
                );
            }
            bail!("telemetry from `{}` stopped after {seen} samples", w.axis);
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}
