//! `fractune ctl`: the client of a running daemon: status, setpoint, retunes
//! (tune, abort, apply, rollback, report) and live telemetry.

use super::gateway;
use super::progress::{ExperimentProgress, describe as describe_progress};
use crate::config::load;
use crate::ipc::{self, Telemetry, control};
use anyhow::{Context, Result, anyhow, bail};
use clap::{Args, Subcommand};
use fractune_tuning::experiment::{Progress, Stage};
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

const CALL_TIMEOUT: Duration = Duration::from_secs(3);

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

fn request(prefix: &str, kind: u32, axis: &str, value: f64) -> Result<control::Response> {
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

/// The running experiment's progress off the wire.
fn progress_of(r: &control::Response) -> Progress {
    Progress {
        stage: Stage::from_code(u8::try_from(r.experiment_stage).unwrap_or(0)),
        done: r.experiment_done,
        total: r.experiment_total,
    }
}

/// `{"stage", "done", "total", "text"}` of the running experiment, or `null`.
fn experiment_value(r: &control::Response) -> serde_json::Value {
    let p = progress_of(r);
    if r.retune != control::retune::RUNNING || p.stage == Stage::None {
        return serde_json::Value::Null;
    }
    json!({"stage": p.stage, "done": p.done, "total": p.total, "text": describe_progress(p)})
}

fn nan_null(v: f64) -> serde_json::Value {
    if v.is_finite() {
        json!(v)
    } else {
        serde_json::Value::Null
    }
}

/// A margin off the wire (NaN: unknown) as JSON: the number, `"infinite"`
/// or `null`.
fn margin_json(v: f64) -> serde_json::Value {
    crate::report::margin_value((!v.is_nan()).then_some(v))
}

/// A margin off the wire for people.
fn margin_words(v: f64) -> String {
    crate::report::margin_text((!v.is_nan()).then_some(v))
}

/// A margin in a JSON report (number, `"infinite"` or `null`) for people.
fn margin_of(v: &serde_json::Value) -> String {
    match v {
        serde_json::Value::Number(n) => format!("{:.2} dB", n.as_f64().unwrap_or(f64::NAN)),
        serde_json::Value::String(s) => s.clone(),
        _ => "unknown".into(),
    }
}

fn mode_name(m: u32) -> &'static str {
    match m {
        crate::rt::mode::CONTROLLER => "controller",
        crate::rt::mode::EXPERIMENT => "experiment",
        crate::rt::mode::SAFE => "safe",
        _ => "unknown",
    }
}

fn status_value(axis: &str, r: &control::Response) -> serde_json::Value {
    json!({"axis": axis, "ticks": r.ticks, "rate_hz": r.rate_hz,
           "setpoint": r.setpoint, "measurement": r.measurement, "output": r.output,
           "mode": mode_name(r.mode),
           "retune": control::retune::name(r.retune),
           "stage_id": r.stage_id, "active_id": r.active_id,
           "checked": crate::gate::door::Standing::name_of(r.checked),
           "elapsed_s": r.elapsed_s, "planned_s": nan_null(r.planned_s),
           "experiment": experiment_value(r),
           "staged_pm_deg": nan_null(r.staged_pm_deg), "staged_gm_db": margin_json(r.staged_gm_db),
           "staged_gm_decrease_db": margin_json(r.staged_gm_decrease_db),
           "gate_passed": r.flags & control::flags::GATE_PASSED != 0,
           "validating": r.flags & control::flags::VALIDATING != 0,
           "can_roll_back": r.flags & control::flags::CAN_ROLL_BACK != 0,
           "settled": r.flags & control::flags::SETTLED != 0,
           "outcome": control::outcome::name(r.outcome), "outcome_id": r.outcome_id,
           "persisted": r.persisted != 0, "overruns": r.overruns,
           "timing": {"periods": r.periods, "p50_us": r.period_p50_us, "p99_us": r.period_p99_us,
                      "max_us": r.period_max_us, "overruns": r.overruns, "skipped": r.skipped},
           "validations": {"passed": r.validations_passed, "rolled_back": r.validation_rollbacks},
           "last_retune_s": nan_null(r.last_retune_s),
           "drive": {"connected": r.drive_connected != 0, "samples": r.drive_samples,
                     "errors": r.drive_errors, "exceptions": r.drive_exceptions,
                     "connects": r.drive_connects,
                     "status": r.drive_status,
                     "emcy": r.drive_emcy,
                     "last_error": fractune_drivers::LinkError::from_code(r.drive_last_error).describe()},
           "message": control::unpack(&r.message)})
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
        axes.push(status_value(
            n,
            &request(prefix, control::kind::STATUS, n, 0.0)?,
        ));
    }
    if s.json {
        println!("{}", json!({"prefix": prefix, "axes": axes}));
        return Ok(());
    }
    for a in &axes {
        println!(
            "{:<12} {:>10} ticks at {} Hz  setpoint {:>10.5}  y {:>10.5}  u {:>10.5}  {}  retune {}{}",
            a["axis"].as_str().unwrap_or("?"),
            a["ticks"],
            a["rate_hz"],
            a["setpoint"].as_f64().unwrap_or(f64::NAN),
            a["measurement"].as_f64().unwrap_or(f64::NAN),
            a["output"].as_f64().unwrap_or(f64::NAN),
            match a["mode"].as_str().unwrap_or("?") {
                "experiment" => format!(
                    "experiment of retune #{} (controller #{} waits)",
                    a["stage_id"], a["active_id"]
                ),
                "safe" => format!("safe (controller #{})", a["active_id"]),
                m => match a["checked"].as_str() {
                    Some("passed") | None => format!("{m} #{}", a["active_id"]),
                    Some(unchecked) => format!("{m} #{} ({unchecked})", a["active_id"]),
                },
            },
            match (a["retune"].as_str().unwrap_or("?"), a["stage_id"].as_u64()) {
                ("idle", _) | (_, Some(0) | None) =>
                    a["retune"].as_str().unwrap_or("?").to_string(),
                ("running", Some(id)) => format!(
                    "#{id} running {:.0} / ≈ {:.0} s planned{}",
                    a["elapsed_s"].as_f64().unwrap_or(0.0),
                    a["planned_s"].as_f64().unwrap_or(f64::NAN),
                    a["experiment"]["text"]
                        .as_str()
                        .map_or(String::new(), |t| format!(", {t}"))
                ),
                (r, Some(id)) => format!("#{id} {r}"),
            },
            if a["validating"].as_bool() == Some(true) {
                "  validating"
            } else {
                ""
            }
        );
    }
    Ok(())
}

type Listener = (
    iceoryx2::node::Node<iceoryx2::prelude::ipc::Service>,
    iceoryx2::service::port_factory::event::PortFactory<iceoryx2::prelude::ipc::Service>,
    iceoryx2::port::listener::Listener<iceoryx2::prelude::ipc::Service>,
);

/// A listener on the axis's events, created before the request it waits on.
fn listen(prefix: &str, axis: &str) -> Result<Listener> {
    let node = ipc::node(&format!("fractune-ctl-ev-{}", std::process::id()))?;
    let svc = ipc::events(&node, prefix, axis)?;
    let listener = svc
        .listener_builder()
        .create()
        .map_err(|e| anyhow!("event listener: {e:?}"))?;
    Ok((node, svc, listener))
}

/// Waits until `done(status)` holds, woken by events (and checking the status
/// at least every second, so a lost wakeup costs a second, not the wait).
fn wait_for(
    prefix: &str,
    axis: &str,
    listener: &Listener,
    timeout: Duration,
    done: impl Fn(&control::Response) -> bool,
) -> Result<control::Response> {
    let start = Instant::now();
    loop {
        let status = request(prefix, control::kind::STATUS, axis, 0.0)?;
        if done(&status) {
            return Ok(status);
        }
        if start.elapsed() > timeout {
            bail!(
                "still waiting on `{axis}` after {:.0} s (retune {}, message: {})",
                timeout.as_secs_f64(),
                control::retune::name(status.retune),
                control::unpack(&status.message)
            );
        }
        listener
            .2
            .timed_wait(|_| {}, Duration::from_secs(1))
            .map_err(|e| anyhow!("waiting for events: {e:?}"))?;
    }
}

fn tune(prefix: &str, t: &TuneArgs) -> Result<()> {
    use super::autotune::MethodArg;
    check_name(&t.axis)?;
    let listener = if t.wait {
        Some(listen(prefix, &t.axis)?)
    } else {
        None
    };
    if let Some(l) = &listener {
        // An experiment starts from a settled loop: with --wait, wait for it.
        let status = request(prefix, control::kind::STATUS, &t.axis, 0.0)?;
        if status.flags & control::flags::SETTLED == 0 {
            if !t.json {
                eprintln!("waiting for {} to settle…", t.axis);
            }
            wait_for(
                prefix,
                &t.axis,
                l,
                Duration::from_secs_f64(t.timeout.max(0.1)),
                |s| s.flags & control::flags::SETTLED != 0,
            )?;
        }
    }
    let mut req = control::Request::new(control::kind::TUNE, &t.axis);
    req.method = match t.method {
        None => control::method::DEFAULT,
        Some(MethodArg::Relay) => control::method::RELAY,
        Some(MethodArg::Sine) => control::method::SINE,
        Some(MethodArg::Step) => control::method::STEP,
    };
    req.wc_rad_s = t.wc.unwrap_or(f64::NAN);
    req.pm_deg = t.pm.unwrap_or(f64::NAN);
    req.amplitude = t.amplitude.unwrap_or(f64::NAN);
    // With --wait, a loop that stopped being settled between our status and
    // the daemon's check is waited for again rather than reported.
    let deadline = Instant::now() + Duration::from_secs_f64(t.timeout.max(0.1));
    let started = loop {
        let reply = control::call(prefix, req, CALL_TIMEOUT)?;
        let message = control::unpack(&reply.message);
        let unsettled = reply.code() == Some(control::Code::NotSettled);
        match &listener {
            Some(l) if unsettled && Instant::now() < deadline => {
                wait_for(prefix, &t.axis, l, deadline - Instant::now(), |s| {
                    s.flags & control::flags::SETTLED != 0
                })?;
            }
            _ if reply.code() != Some(control::Code::Ok) => bail!(
                "{message} ({}, axis {})",
                control::Code::name_of(reply.code),
                t.axis
            ),
            _ => break reply,
        }
    };
    let id = started.stage_id;
    let Some(listener) = listener else {
        if t.json {
            println!("{}", status_value(&t.axis, &started));
        } else {
            println!("{}", control::unpack(&started.message));
        }
        return Ok(());
    };
    if !t.json {
        eprintln!("{}", control::unpack(&started.message));
    }
    let ended = |s: &control::Response| {
        s.stage_id != id
            || matches!(
                s.retune,
                control::retune::STAGED | control::retune::FAILED | control::retune::IDLE
            )
    };
    // Progress on stderr: a bar on a terminal, a line every 10 s otherwise
    // (elapsed against the experiment's plan, the stage, test k of n).
    let mut shown = ExperimentProgress::new(format!("retune #{id} of {}", t.axis), t.json);
    let poll = if shown.is_bar() {
        Duration::from_millis(250)
    } else {
        Duration::from_secs(1)
    };
    let mut designing = false;
    let deadline = Instant::now() + Duration::from_secs_f64(t.timeout.max(0.1));
    let end = loop {
        let slice = deadline.saturating_duration_since(Instant::now()).min(poll);
        match wait_for(prefix, &t.axis, &listener, slice, ended) {
            Ok(s) => break s,
            Err(_) if Instant::now() < deadline => {
                let s = request(prefix, control::kind::STATUS, &t.axis, 0.0)?;
                if s.retune == control::retune::RUNNING {
                    shown.update(s.elapsed_s, s.planned_s, progress_of(&s));
                } else if s.retune == control::retune::DESIGNING && !designing {
                    designing = true;
                    shown.finish();
                    if !t.json {
                        eprintln!("retune #{id} of {}: designing", t.axis);
                    }
                }
            }
            Err(e) => return Err(e),
        }
    };
    shown.finish();
    let report = request(prefix, control::kind::REPORT, &t.axis, 0.0)
        .ok()
        .map(|r| control::unpack(&r.message));
    let failed = end.retune != control::retune::STAGED || end.stage_id != id;
    if t.json {
        let mut v = status_value(&t.axis, &end);
        v["report_dir"] = json!(report);
        println!("{v}");
    } else if failed {
        println!(
            "retune #{id} of {} failed: {}",
            t.axis,
            control::unpack(&end.message)
        );
    } else {
        println!(
            "retune #{id} of {} staged: predicted PM {:.2}°, GM {}, gain decrease margin {}; gate {}{}",
            t.axis,
            end.staged_pm_deg,
            margin_words(end.staged_gm_db),
            margin_words(end.staged_gm_decrease_db),
            if end.flags & control::flags::GATE_PASSED != 0 {
                "passed: `fractune ctl apply ".to_string() + &t.axis + "` installs it"
            } else {
                "refused: ".to_string() + &control::unpack(&end.message)
            },
            report.map_or(String::new(), |d| format!("\n  report: {d}"))
        );
    }
    if failed {
        bail!("retune #{id} of {} did not stage a design", t.axis);
    }
    Ok(())
}

/// Sends an apply or rollback and reports what happened: the loop runs the
/// new controller (and, for `apply --wait`, its validation window passed),
/// or why not. Anything but a persisted, running controller is an error.
fn swap(prefix: &str, a: &SwapArgs, kind: u32) -> Result<()> {
    use control::outcome;
    check_name(&a.axis)?;
    let timeout = Duration::from_secs_f64(a.timeout.max(0.1));
    let listener = listen(prefix, &a.axis)?;
    let before = request(prefix, control::kind::STATUS, &a.axis, 0.0)?;
    if kind == control::kind::APPLY && before.retune != control::retune::STAGED {
        // Nothing staged: the daemon refuses at once (`nothing-staged`); no
        // wait may turn this apply into one of a design nobody has seen.
        call(prefix, control::Request::new(kind, &a.axis))?;
        bail!("{}: nothing is staged (nothing-staged)", a.axis);
    }
    if kind == control::kind::APPLY && before.flags & control::flags::SETTLED == 0 {
        // A switch during a transient is bumpless but the validation window
        // would judge the transient: wait for the loop to settle.
        if !a.json {
            eprintln!("waiting for {} to settle…", a.axis);
        }
        wait_for(prefix, &a.axis, &listener, timeout, |s| {
            s.flags & control::flags::SETTLED != 0
        })?;
    }
    let before = request(prefix, control::kind::STATUS, &a.axis, 0.0)?;
    let mut req = control::Request::new(kind, &a.axis);
    if kind == control::kind::APPLY {
        // The stage this client saw staged, and no other, is applied.
        req.value = before.stage_id as f64;
    }
    let sent = call(prefix, req)?;
    let message = control::unpack(&sent.message);
    let end = wait_for(prefix, &a.axis, &listener, timeout, |s| {
        s.active_id != before.active_id
            || matches!(s.outcome, outcome::REFUSED | outcome::NOT_PERSISTED)
                && s.outcome_id != before.outcome_id
    })?;
    let end = if a.wait && kind == control::kind::APPLY && end.outcome == outcome::APPLIED {
        let id = end.outcome_id;
        wait_for(prefix, &a.axis, &listener, timeout, |s| {
            s.outcome_id != id || s.outcome != outcome::APPLIED
        })?
    } else {
        end
    };
    let what = control::unpack(&end.message);
    if a.json {
        let mut v = status_value(&a.axis, &end);
        v["request"] = json!(message);
        println!("{v}");
    } else {
        println!(
            "{}: {message}; now running #{}: {what}",
            a.axis, end.active_id
        );
    }
    match end.outcome {
        outcome::NOT_PERSISTED => {
            bail!("{} ({}, axis {})", what, outcome::name(end.outcome), a.axis)
        }
        outcome::REFUSED => bail!("{} (refused, axis {})", what, a.axis),
        outcome::VALIDATION_ROLLBACK if kind == control::kind::APPLY => {
            bail!("{} (validation-rollback, axis {})", what, a.axis)
        }
        _ => Ok(()),
    }
}

fn report(prefix: &str, a: &ReportArgs) -> Result<()> {
    let dir = std::path::PathBuf::from(control::unpack(
        &request(prefix, control::kind::REPORT, &a.axis, 0.0)?.message,
    ));
    if a.html {
        let page = dir.join(crate::report::html::FILE);
        // A stage from before pages existed gets one now.
        let page = if page.exists() {
            page
        } else {
            crate::report::html::write(&dir)?
        };
        println!("{}", page.display());
        return Ok(());
    }
    let staged = dir.join("report.json");
    let path = if staged.exists() {
        staged
    } else {
        dir.join("failed.json")
    };
    let text = crate::inputs::read_text(&path, crate::inputs::Limit::State)
        .with_context(|| format!("cannot read the report {}", path.display()))?;
    let v: serde_json::Value = serde_json::from_str(&text)
        .with_context(|| format!("{} is not valid JSON", path.display()))?;
    if a.json {
        println!("{v}");
        return Ok(());
    }
    println!(
        "retune #{} of {}: {}",
        v["id"],
        a.axis,
        v["status"].as_str().unwrap_or("?")
    );
    if let Some(e) = v["error"].as_str() {
        println!("  error: {e}");
    }
    if v["controller"].is_object() {
        println!("  controller: {}", v["controller"]);
        let p = &v["predicted"];
        println!(
            "  predicted: PM {} deg at {} rad/s, GM {}, gain decrease margin {}",
            p["phase_margin_deg"],
            p["gain_crossover"],
            margin_of(&p["gain_margin_db"]),
            margin_of(&p["gain_decrease_margin_db"])
        );
        let g = &v["gate"];
        println!(
            "  gate: {} on the {}: PM {} deg, GM {}, gain decrease margin {}, stable {}{}",
            if g["passed"].as_bool() == Some(true) {
                "passed"
            } else {
                "refused"
            },
            g["basis"].as_str().unwrap_or("?"),
            g["phase_margin_deg"],
            margin_of(&g["gain_margin_db"]),
            margin_of(&g["gain_decrease_margin_db"]),
            g["stable"],
            match g["reasons"].as_array() {
                Some(r) if !r.is_empty() => format!("; {}", g["reasons"]),
                _ => String::new(),
            }
        );
        if let Some(s) = g["saturated"].as_object() {
            println!(
                "  with the output limited to {}: a step of {} overshoots {:.2} %",
                s["u_limits"],
                s["step"],
                s["metrics"]["overshoot_pct"].as_f64().unwrap_or(f64::NAN)
            );
        }
    }
    println!("  files: {}", dir.display());
    Ok(())
}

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
fn act(prefix: &str, kind: u32, x: &AxisArgs) -> Result<()> {
    let r = request(prefix, kind, &x.axis, 0.0)?;
    if x.json {
        println!("{}", status_value(&x.axis, &r));
    } else {
        println!("{}: {}", x.axis, control::unpack(&r.message));
    }
    Ok(())
}

/// Runs `fractune ctl`.
pub fn run(a: CtlArgs) -> Result<()> {
    if matches!(a.command, CtlCommand::Layouts) {
        println!("{}", ipc::wire::describe());
        return Ok(());
    }
    let explicit = a.prefix.is_some() || a.config.is_some();
    if let gateway::Route::Gateway(socket) = gateway::route(a.socket.as_deref(), explicit) {
        let code = gateway::relay(&socket, &gateway::own_ctl_args())?;
        if code != 0 {
            // The remote ctl printed its error (relayed to stderr).
            std::process::exit(code);
        }
        return Ok(());
    }
    let prefix = prefix(&a)?;
    match a.command {
        CtlCommand::Status(s) => status(&prefix, &s),
        CtlCommand::Setpoint(s) => {
            let r = request(&prefix, control::kind::SETPOINT, &s.axis, s.value)?;
            if s.json {
                println!("{}", status_value(&s.axis, &r));
            } else {
                println!("{}: setpoint {}", s.axis, r.setpoint);
            }
            Ok(())
        }
        CtlCommand::Tune(t) => tune(&prefix, &t),
        CtlCommand::Abort(x) => act(&prefix, control::kind::ABORT, &x),
        CtlCommand::Apply(x) => swap(&prefix, &x, control::kind::APPLY),
        CtlCommand::Rollback(x) => swap(&prefix, &x, control::kind::ROLLBACK),
        CtlCommand::Report(x) => report(&prefix, &x),
        CtlCommand::Rearm(x) => act(&prefix, control::kind::REARM, &x),
        CtlCommand::Watch(w) => watch(&prefix, &w),
        CtlCommand::Layouts => unreachable!("answered above"),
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
