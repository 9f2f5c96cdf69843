//! `fractune ctl`: the client of a running daemon: status, setpoint, live telemetry.

use crate::config::{DEFAULT_CONFIG, load};
use crate::ipc::{self, Telemetry, control};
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
    /// Status of every axis (or one).
    Status(StatusArgs),
    /// Set an axis's setpoint.
    Setpoint(SetpointArgs),
    /// Live telemetry of an axis: one line per sample.
    Watch(WatchArgs),
}

/// `ctl status`.
#[derive(Debug, Args)]
pub struct StatusArgs {
    /// Only this axis.
    pub axis: Option<String>,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// `ctl setpoint`.
#[derive(Debug, Args)]
pub struct SetpointArgs {
    /// Axis name.
    pub axis: String,
    /// New setpoint.
    #[arg(allow_negative_numbers = true, value_parser = super::parse_finite)]
    pub value: f64,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

const CALL_TIMEOUT: Duration = Duration::from_secs(3);

fn request(prefix: &str, kind: u32, axis: &str, value: f64) -> Result<control::Response> {
    if axis.len() > control::NAME_LEN {
        bail!(
            "axis name `{axis}` is longer than {} bytes",
            control::NAME_LEN
        );
    }
    let reply = control::call(
        prefix,
        control::Request {
            kind,
            reserved: 0,
            axis: control::pack(axis),
            value,
        },
        CALL_TIMEOUT,
    )?;
    if reply.code != control::code::OK {
        bail!("{}", control::unpack(&reply.message));
    }
    Ok(reply)
}

fn status_value(r: &control::Response) -> serde_json::Value {
    json!({"axis": control::unpack(&r.message), "ticks": r.ticks, "rate_hz": r.rate_hz,
           "setpoint": r.setpoint, "measurement": r.measurement, "output": r.output,
           "mode": if r.mode == 0 { "controller" } else { "experiment" }})
}

fn status(prefix: &str, s: &StatusArgs) -> Result<()> {
    let names: Vec<String> = match &s.axis {
        Some(a) => vec![a.clone()],
        None => control::unpack(&request(prefix, control::kind::LIST, "", 0.0)?.message)
            .split(',')
            .filter(|n| !n.is_empty())
            .map(str::to_string)
            .collect(),
    };
    let mut axes = Vec::new();
    for n in &names {
        axes.push(status_value(&request(
            prefix,
            control::kind::STATUS,
            n,
            0.0,
        )?));
    }
    if s.json {
        println!("{}", json!({"prefix": prefix, "axes": axes}));
        return Ok(());
    }
    for a in &axes {
        println!(
            "{:<12} {:>10} ticks at {} Hz  setpoint {:>10.5}  y {:>10.5}  u {:>10.5}  {}",
            a["axis"].as_str().unwrap_or("?"),
            a["ticks"],
            a["rate_hz"],
            a["setpoint"].as_f64().unwrap_or(f64::NAN),
            a["measurement"].as_f64().unwrap_or(f64::NAN),
            a["output"].as_f64().unwrap_or(f64::NAN),
            a["mode"].as_str().unwrap_or("?")
        );
    }
    Ok(())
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
        CtlCommand::Status(s) => status(&prefix, &s),
        CtlCommand::Setpoint(s) => {
            let r = request(&prefix, control::kind::SETPOINT, &s.axis, s.value)?;
            if s.json {
                println!("{}", status_value(&r));
            } else {
                println!("{}: setpoint {}", s.axis, r.setpoint);
            }
            Ok(())
        }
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
