//! The retune verbs of `ctl`: `tune` (optionally waiting for the stage,
//! with progress) and `apply` / `rollback` (waiting for the switch and,
//! with `--wait`, the validation verdict).

use super::super::progress::ExperimentProgress;
use super::status_view::{StatusView, progress_of};
use super::wait::{listen, wait_for};
use super::{CALL_TIMEOUT, SwapArgs, TuneArgs, call, check_name, request};
use crate::ipc::control::{self, Kind, Outcome, RetuneState, StatusFlag, TuneMethod};
use anyhow::{Result, bail};
use serde_json::json;
use std::time::{Duration, Instant};

pub(super) fn tune(prefix: &str, t: &TuneArgs) -> Result<()> {
    use crate::cli::autotune::MethodArg;
    check_name(&t.axis)?;
    let listener = if t.wait {
        Some(listen(prefix, &t.axis)?)
    } else {
        None
    };
    if let Some(l) = &listener {
        // An experiment starts from a settled loop: with --wait, wait for it.
        let status = request(prefix, Kind::Status, &t.axis, 0.0)?;
        if !status.has(StatusFlag::Settled) {
            if !t.json {
                eprintln!("waiting for {} to settle…", t.axis);
            }
            wait_for(
                prefix,
                &t.axis,
                l,
                Duration::from_secs_f64(t.timeout.max(0.1)),
                |s| s.has(StatusFlag::Settled),
            )?;
        }
    }
    let mut req = control::Request::new(Kind::Tune, &t.axis);
    req.method = match t.method {
        None => TuneMethod::Default,
        Some(MethodArg::Relay) => TuneMethod::Relay,
        Some(MethodArg::Sine) => TuneMethod::Sine,
        Some(MethodArg::Step) => TuneMethod::Step,
    }
    .wire();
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
                    s.has(StatusFlag::Settled)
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
    let id = started.retune.stage_id;
    let Some(listener) = listener else {
        if t.json {
            println!("{}", StatusView::of(&t.axis, &started).json());
        } else {
            println!("{}", control::unpack(&started.message));
        }
        return Ok(());
    };
    if !t.json {
        eprintln!("{}", control::unpack(&started.message));
    }
    let ended = |s: &control::Response| {
        s.retune.stage_id != id
            || matches!(
                s.retune(),
                Some(RetuneState::Staged | RetuneState::Failed | RetuneState::Idle)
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
                let s = request(prefix, Kind::Status, &t.axis, 0.0)?;
                if s.retune() == Some(RetuneState::Running) {
                    shown.update(s.retune.elapsed_s, s.retune.planned_s, progress_of(&s));
                } else if s.retune() == Some(RetuneState::Designing) && !designing {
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
    let report = request(prefix, Kind::Report, &t.axis, 0.0)
        .ok()
        .map(|r| control::unpack(&r.message));
    let failed = end.retune() != Some(RetuneState::Staged) || end.retune.stage_id != id;
    if t.json {
        let mut v = StatusView::of(&t.axis, &end).json();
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
            "retune #{id} of {} staged: {}; gate {}{}",
            t.axis,
            StatusView::of(&t.axis, &end).staged_margins(),
            if end.has(StatusFlag::GatePassed) {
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
pub(super) fn swap(prefix: &str, a: &SwapArgs, kind: Kind) -> Result<()> {
    check_name(&a.axis)?;
    let timeout = Duration::from_secs_f64(a.timeout.max(0.1));
    let listener = listen(prefix, &a.axis)?;
    let before = request(prefix, Kind::Status, &a.axis, 0.0)?;
    if kind == Kind::Apply && before.retune() != Some(RetuneState::Staged) {
        // Nothing staged: the daemon refuses at once (`nothing-staged`); no
        // wait may turn this apply into one of a design nobody has seen.
        call(prefix, control::Request::new(kind, &a.axis))?;
        bail!("{}: nothing is staged (nothing-staged)", a.axis);
    }
    if kind == Kind::Apply && !before.has(StatusFlag::Settled) {
        // A switch during a transient is bumpless but the validation window
        // would judge the transient: wait for the loop to settle.
        if !a.json {
            eprintln!("waiting for {} to settle…", a.axis);
        }
        wait_for(prefix, &a.axis, &listener, timeout, |s| {
            s.has(StatusFlag::Settled)
        })?;
    }
    let before = request(prefix, Kind::Status, &a.axis, 0.0)?;
    let mut req = control::Request::new(kind, &a.axis);
    if kind == Kind::Apply {
        // The stage this client saw staged, and no other, is applied.
        req.value = before.retune.stage_id as f64;
    }
    let sent = call(prefix, req)?;
    let message = control::unpack(&sent.message);
    let end = wait_for(prefix, &a.axis, &listener, timeout, |s| {
        s.controller.active_id != before.controller.active_id
            || matches!(s.outcome(), Some(Outcome::Refused | Outcome::NotPersisted))
                && s.controller.outcome_id != before.controller.outcome_id
    })?;
    let end = if a.wait && kind == Kind::Apply && end.outcome() == Some(Outcome::Applied) {
        let id = end.controller.outcome_id;
        wait_for(prefix, &a.axis, &listener, timeout, |s| {
            s.controller.outcome_id != id || s.outcome() != Some(Outcome::Applied)
        })?
    } else {
        end
    };
    let what = control::unpack(&end.message);
    if a.json {
        let mut v = StatusView::of(&a.axis, &end).json();
        v["request"] = json!(message);
        println!("{v}");
    } else {
        println!(
            "{}: {message}; now running #{}: {what}",
            a.axis, end.controller.active_id
        );
    }
    match end.outcome() {
        Some(o @ (Outcome::NotPersisted | Outcome::Refused)) => {
            bail!("{} ({}, axis {})", what, o.name(), a.axis)
        }
        Some(o @ Outcome::ValidationRollback) if kind == Kind::Apply => {
            bail!("{} ({}, axis {})", what, o.name(), a.axis)
        }
        _ => Ok(()),
    }
}
