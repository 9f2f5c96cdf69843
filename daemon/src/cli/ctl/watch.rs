//! `ctl watch`: live telemetry of an axis, one line (or JSON object) per sample.

use crate::ipc::{self, Telemetry};
use anyhow::{Result, anyhow, bail};
use clap::Args;
use serde_json::json;
use std::time::{Duration, Instant};

/// `ctl watch`.
#[derive(Debug, Args)]
pub struct WatchArgs {
    /// Axis name.
    pub axis: String,
    /// Stop after this many samples (default: until interrupted).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub count: Option<u64>,
    /// Give up if no sample arrives for this long (s).
    #[arg(long, default_value_t = 5.0)]
    pub timeout: f64,
    /// One JSON object per sample.
    #[arg(long)]
    pub json: bool,
}

pub(super) fn watch(prefix: &str, w: &WatchArgs) -> Result<()> {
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
                    json!({"axis": w.axis, "time_ns": s.time_ns, "seq": s.seq, "tick": s.tick, "setpoint": s.setpoint,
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
