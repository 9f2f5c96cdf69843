//! `fractune ctl`: the client of a running daemon: status, setpoint, retunes
//! (tune, abort, apply, rollback, report) and live telemetry.

pub(crate) mod follow;
mod report;
mod retune;
mod status_view;
mod wait;
mod watch;

use super::gateway;
use crate::config::load;
use crate::ipc::{self, control, control::Kind};
use anyhow::{Result, bail};
use clap::{Args, Subcommand};
use status_view::StatusView;
use std::time::Duration;
pub use watch::WatchArgs;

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
    /// Reach the daemon through this gateway socket (default: the system
    /// service's /run/fractune-ctl.sock when it exists and neither --prefix
    /// nor --config is given).
    #[arg(long, global = true)]
    pub socket: Option<std::path::PathBuf>,
}

/// Client commands.
#[derive(Debug, Subcommand)]
pub enum CtlCommand {
    /// Status of every axis (or one).
    Status(StatusArgs),
    /// Set an axis's setpoint.
    Setpoint(SetpointArgs),
    /// Run a retune experiment in place of the controller; the design is staged.
    Tune(TuneArgs),
    /// Abort the running experiment (the controller resumes at once).
    Abort(AxisArgs),
    /// Install the staged design, if it passes the gate (bumpless).
    Apply(SwapArgs),
    /// Return to the previous controller (bumpless).
    Rollback(SwapArgs),
    /// The latest retune's report (summary, the JSON with --json, or the path
    /// of its page with --html).
    Report(ReportArgs),
    /// Leave the safe state once the drive is healthy again.
    Rearm(AxisArgs),
    /// Live telemetry of an axis: one line per sample.
    Watch(WatchArgs),
    /// Stream a setpoint trajectory from a CSV file (`t,setpoint`, or `t`
    /// and one column per axis) to one or more axes, started on one tick.
    Follow(follow::FollowArgs),
    /// The wire's version, every structure's fields (name, offset, size) and
    /// the constants, as JSON: what a client in another language mirrors.
    /// Needs no daemon.
    Layouts,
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

/// An axis and --json.
#[derive(Debug, Args)]
pub struct AxisArgs {
    /// Axis name.
    pub axis: String,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// `ctl report`.
#[derive(Debug, Args)]
pub struct ReportArgs {
    /// Axis name.
    pub axis: String,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Print the path of the stage's `report.html` (one page: spec,
    /// experiment, estimate, design, Bode, Nyquist, steps, the gate's checks).
    #[arg(long, conflicts_with = "json")]
    pub html: bool,
}

/// `ctl apply` / `ctl rollback`.
#[derive(Debug, Args)]
pub struct SwapArgs {
    /// Axis name.
    pub axis: String,
    /// Apply: also wait for the validation window's verdict (validated, or
    /// rolled back: a non-zero exit with the figure and the limit).
    #[arg(long)]
    pub wait: bool,
    /// Longest wait (s) for the loop to settle, the switch and, with --wait, the validation.
    #[arg(long, default_value_t = 120.0, value_parser = super::parse_finite)]
    pub timeout: f64,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// `ctl tune`.
#[derive(Debug, Args)]
pub struct TuneArgs {
    /// Axis name.
    pub axis: String,
    /// Experiment and design method (default: the axis's tuning.method).
    #[arg(long, value_enum)]
    pub method: Option<super::autotune::MethodArg>,
    /// Gain crossover ωc (rad/s; default: the axis's tuning.wc_rad_s).
    #[arg(long, value_parser = super::parse_finite)]
    pub wc: Option<f64>,
    /// Phase margin (deg; default: the axis's tuning.pm_deg).
    #[arg(long, value_parser = super::parse_finite)]
    pub pm: Option<f64>,
    /// Excitation amplitude (default: the axis's tuning.amplitude).
    #[arg(long, value_parser = super::parse_finite, allow_negative_numbers = true)]
    pub amplitude: Option<f64>,
    /// Wait for the loop to settle if needed, then until the design is staged
    /// (or the retune fails).
    #[arg(long)]
    pub wait: bool,
    /// Longest wait (s).
    #[arg(long, default_value_t = 900.0)]
    pub timeout: f64,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

pub(super) const CALL_TIMEOUT: Duration = Duration::from_secs(3);

fn call(prefix: &str, req: control::Request) -> Result<control::Response> {
    let axis = control::unpack(&req.axis);
    let reply = control::call(prefix, req, CALL_TIMEOUT)?;
    if reply.code() != Some(control::Code::Ok) {
        bail!(
            "{} ({}{})",
            control::unpack(&reply.message),
            control::Code::name_of(reply.code),
            if axis.is_empty() {
                String::new()
            } else {
                format!(", axis {axis}")
            }
        );
    }
    Ok(reply)
}

fn request(prefix: &str, kind: Kind, axis: &str, value: f64) -> Result<control::Response> {
    check_name(axis)?;
    let mut req = control::Request::new(kind, axis);
    req.value = value;
    call(prefix, req)
}

fn check_name(axis: &str) -> Result<()> {
    // Empty: every axis (`ctl status` without one).
    if axis.is_empty() {
        return Ok(());
    }
    if let Some(why) = crate::ipc::invalid_name(axis, control::NAME_LEN) {
        bail!("axis name `{axis}` {why}");
    }
    Ok(())
}

/// Status of every axis (or one): one line each, or one JSON object.
fn status(prefix: &str, s: &StatusArgs) -> Result<()> {
    let names: Vec<String> = match &s.axis {
        Some(a) => vec![a.clone()],
        None => control::unpack(&request(prefix, Kind::List, "", 0.0)?.message)
            .split(',')
            .filter(|n| !n.is_empty())
            .map(str::to_string)
            .collect(),
    };
    let mut axes = Vec::new();
    for n in &names {
        axes.push(StatusView::of(n, &request(prefix, Kind::Status, n, 0.0)?));
    }
    if s.json {
        let axes: Vec<_> = axes.iter().map(StatusView::json).collect();
        println!("{}", serde_json::json!({"prefix": prefix, "axes": axes}));
    } else {
        for a in &axes {
            println!("{a}");
        }
    }
    Ok(())
}

fn prefix(a: &CtlArgs) -> Result<String> {
    if let Some(p) = &a.prefix {
        // An invalid prefix names no daemon: say so rather than wait for one.
        if let Some(why) = crate::ipc::invalid_name(p, crate::ipc::MAX_PREFIX_LEN) {
            bail!("--prefix `{p}` {why}");
        }
        return Ok(p.clone());
    }
    let (text, source) = crate::config::source(a.config.as_deref())?;
    Ok(load(&text, &source)?.daemon.ipc_prefix)
}

/// A request that only acts (abort, rearm): prints the daemon's message or the status JSON.
fn act(prefix: &str, kind: Kind, x: &AxisArgs) -> Result<()> {
    let r = request(prefix, kind, &x.axis, 0.0)?;
    if x.json {
        println!("{}", StatusView::of(&x.axis, &r).json());
    } else {
        println!("{}: {}", x.axis, control::unpack(&r.message));
    }
    Ok(())
}

impl CtlCommand {
    /// Whether it talks to a daemon (`layouts` describes the wire only).
    fn needs_daemon(&self) -> bool {
        !matches!(self, CtlCommand::Layouts)
    }
}

/// Runs `fractune ctl`.
pub fn run(a: CtlArgs) -> Result<()> {
    let prefix = if a.command.needs_daemon() {
        let explicit = a.prefix.is_some() || a.config.is_some();
        if let gateway::Route::Gateway(socket) = gateway::route(a.socket.as_deref(), explicit) {
            let code = gateway::relay(&socket, &gateway::own_ctl_args())?;
            if code != 0 {
                // The remote ctl printed its error (relayed to stderr).
                std::process::exit(code);
            }
            return Ok(());
        }
        prefix(&a)?
    } else {
        String::new()
    };
    match a.command {
        CtlCommand::Status(s) => status(&prefix, &s),
        CtlCommand::Setpoint(s) => {
            let r = request(&prefix, Kind::Setpoint, &s.axis, s.value)?;
            if s.json {
                println!("{}", StatusView::of(&s.axis, &r).json());
            } else {
                println!("{}: setpoint {}", s.axis, r.setpoint);
            }
            Ok(())
        }
        CtlCommand::Tune(t) => retune::tune(&prefix, &t),
        CtlCommand::Abort(x) => act(&prefix, Kind::Abort, &x),
        CtlCommand::Apply(x) => retune::swap(&prefix, &x, Kind::Apply),
        CtlCommand::Rollback(x) => retune::swap(&prefix, &x, Kind::Rollback),
        CtlCommand::Report(x) => report::report(&prefix, &x),
        CtlCommand::Rearm(x) => act(&prefix, Kind::Rearm, &x),
        CtlCommand::Watch(w) => watch::watch(&prefix, &w),
        CtlCommand::Follow(f) => follow::follow(&prefix, &f),
        CtlCommand::Layouts => {
            println!("{}", ipc::wire::describe());
            Ok(())
        }
    }
}
