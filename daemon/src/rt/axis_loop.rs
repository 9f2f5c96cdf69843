//! One axis's loop state and its tick: measure, run the controller or the
//! experiment, validate, slew-limit and clamp, apply. Commands from the
//! supervisor are taken at the start of a tick; nothing here allocates,
//! frees, locks or does I/O.
//!
//! # Phases
//!
//! What the loop does is one [`Phase`]; every transition is one method:
//!
//! | from | event | to | method |
//! |---|---|---|---|
//! | `WaitingForDrive` | first fresh feedback | `Controlling(Steady)` | [`AxisLoop::start_controlling`] |
//! | any but `Safe` | stale feedback / drive fault | `Safe` | [`AxisLoop::enter_safe`] |
//! | `Safe` | re-arm (or `auto_rearm`) while healthy | `Controlling(Steady)` | [`AxisLoop::leave_safe`] |
//! | `Controlling(Steady)` | `Command::Experiment` | `Experimenting` | [`AxisLoop::handle`] |
//! | `Experimenting` | done, aborted, `Command::Abort` | `Controlling(Steady)` | [`AxisLoop::end_experiment`] |
//! | `Controlling(Steady)` | `Command::Install` | `Controlling(WarmingUp)` | [`AxisLoop::handle`] |
//! | `Controlling(WarmingUp)` | warm-up over | `Controlling(Validating)` or `Steady` | [`AxisLoop::switch`] |
//! | `Controlling(Validating)` | window passed | `Controlling(Steady)` | [`AxisLoop::control`] |
//! | `Controlling(Validating / Steady)` | bound exceeded / `Command::Rollback` | `Controlling(Steady)` | [`AxisLoop::roll_back`] |
//!
//! # Invariants
//!
//! - **Bumpless.** Whenever a controller (re)starts driving the output — the
//!   switch of an apply, a rollback, the end of an experiment, a re-arm — its
//!   state is put at the steady state of the operating point: every section
//!   at its DC steady state for the current error (the fast modes carry `e`)
//!   and the integrating / slowest mode shifted so that the output equals the
//!   output in use (`settle_into`, and `shift_to` at a warm-up's switch). The output is continuous
//!   and the controller's own dynamics start from rest. An experiment run through
//!   the controller (`tuning.through_controller`) moves only its reference: the
//!   controller drives the output throughout and nothing restarts at its end.
//! - **Safe first.** A fault is handled before any command or control: the
//!   safe output is written in the tick that sees it.
//! - **Late ticks.** A tick that ends past the next deadline does not cause
//!   back-to-back catch-up ticks: the loop sleeps to the next deadline still
//!   ahead, the drive is told how many periods its command was held
//!   ([`Drive::hold`]), and the controller integrates over the elapsed
//!   periods with the error it last saw (a held input: no derivative kick,
//!   the integral correct for the time that passed). Experiments see the
//!   true elapsed time.

use super::command::{Active, Command, Event, FaultReason, RollbackReason, Validation};
use super::stats::TimingStats;
use super::window::SlidingMean;
use super::{AxisShared, Fault, Mode};
use crate::config::ReadyAxis;
use fractune_drivers::Drive;
use fractune_tuning::autotune::AnyExperiment;

use fractune_tuning::experiment::{Experiment, Step};
use std::sync::atomic::Ordering;
use std::sync::mpsc::{Receiver, SyncSender};

/// What the loop does.
#[derive(Debug)]
enum Phase {
    /// Until a drive's first fresh feedback: the safe output, nothing latched
    /// (a drive still being configured at start-up is not a fault).
    WaitingForDrive,
    /// The safe output until re-armed.
    Safe(FaultReason),
    /// An experiment drives the output in place of the controller (or,
    /// through the controller, its reference).
    Experimenting(Experimenting),
    /// The controller drives the output.
    Controlling(Handover),
}

/// Where an apply stands while the controller drives the output.
#[derive(Debug)]
enum Handover {
    /// Nothing in progress.
    Steady,
    /// The incoming controller tracks the loop from the operating point (its
    /// output unused) before it takes over.
    WarmingUp(Warming),
    /// The controller installed last runs inside its validation window.
    Validating(Validating),
}

/// A validation window in progress.
#[derive(Debug, Clone, Copy)]
struct Validating {
    id: u64,
    bounds: Validation,
    ticks_left: u64,
    crossings: u32,
    last_sign: f64,
}

/// A controller tracking the loop's error before it takes over.
#[derive(Debug)]
struct Warming {
    active: Box<Active>,
    validation: Option<Validation>,
    ticks_left: u64,
}

/// An experiment in progress.
#[derive(Debug)]
struct Experimenting {
    id: u64,
    running: Box<AnyExperiment>,
    start_tick: u64,
}

/// One axis's loop state. Everything the tick touches is allocated here.
pub(super) struct AxisLoop {
    pub(super) name: String,
    pub(super) period_ns: u64,
    pub(super) rate_hz: f64,
    ts: f64,
    phase: Phase,
    active: Box<Active>,
    previous: Option<Box<Active>>,
    /// Ticks a new controller tracks the error before the switch.
    warmup_ticks: u64,
    drive: Box<dyn Drive>,
    pub(super) setpoint: f64,
    /// Largest setpoint change per tick (`setpoint_rate_per_s`; infinite: a step).
    setpoint_step: f64,
    slew_per_tick: f64,
    output_min: f64,
    output_max: f64,
    pub(super) output: f64,
    pub(super) measurement: f64,
    /// The last error the controller saw (held over skipped periods).
    last_error: f64,
    /// The slew or output limit cut the output on the last tick.
    pub(super) clamped: bool,
    pub(super) stats: TimingStats,
    /// |e| over the last second.
    pub(super) abs_error: SlidingMean,
    /// |y(k) − y(k−1)| over the last second (the measurement noise of a
    /// settled loop: σ ≈ 0.886 · mean |Δy| for white Gaussian noise).
    pub(super) abs_dy: SlidingMean,
    /// Output over the last second (the operating point an experiment starts from).
    pub(super) mean_output: SlidingMean,
    /// Output applied when the loop stops.
    pub(super) safe_output: f64,
    /// Experiments move the controller's reference (`tuning.through_controller`):
    /// the controller keeps running through them.
    through_controller: bool,
    commands: Receiver<Command>,
    events: SyncSender<Event>,
    /// Feedback older than this many ticks is stale.
    comm_timeout_ticks: u64,
    /// Tick of the last fresh feedback.
    last_fresh: u64,
    auto_rearm: bool,
    /// A re-arm waits for the drive's fault reset to take until this tick.
    rearm_by: Option<u64>,
    /// Tick of the last fault reset `auto_rearm` asked for.
    last_auto_reset: Option<u64>,
    /// Ticks in one second.
    ticks_per_s: u64,
    /// The setpoints the axis accepts (a streamed sample outside is dropped).
    pub(super) setpoint_range: [f64; 2],
    /// A stream with nothing due this long is stopped (ns).
    pub(super) stream_timeout_ns: u64,
}

impl AxisLoop {
    /// The loop of `axis` on `drive` (opened by [`crate::config::Backend::open`]).
    pub(super) fn new(
        axis: &ReadyAxis,
        drive: Box<dyn Drive>,
        active: Box<Active>,
        previous: Option<Box<Active>>,
        commands: Receiver<Command>,
        events: SyncSender<Event>,
    ) -> anyhow::Result<Self> {
        let c = &axis.config;
        let ts = 1.0 / c.rate_hz;
        let output = c.safety.safe_output;
        Ok(AxisLoop {
            through_controller: c.tuning.through_controller,
            name: c.name.clone(),
            period_ns: (1e9 / c.rate_hz).round() as u64,
            rate_hz: c.rate_hz,
            ts,
            phase: Phase::WaitingForDrive,
            active,
            previous,
            warmup_ticks: (c.apply.warmup_s * c.rate_hz).round() as u64,
            drive,
            setpoint: c.setpoint,
            setpoint_step: c.setpoint_rate_per_s.map_or(f64::INFINITY, |r| r * ts),
            slew_per_tick: c.slew_per_s.map_or(f64::INFINITY, |s| s * ts),
            output_min: c.output_min,
            output_max: c.output_max,
            output,
            measurement: 0.0,
            last_error: 0.0,
            clamped: false,
            stats: TimingStats::default(),
            abs_error: SlidingMean::new(c.rate_hz.round() as usize),
            abs_dy: SlidingMean::new(c.rate_hz.round() as usize),
            mean_output: SlidingMean::new(c.rate_hz.round() as usize),
            safe_output: c.safety.safe_output,
            commands,
            events,
            comm_timeout_ticks: (c.safety.comm_timeout_ms * 1e-3 * c.rate_hz).ceil() as u64,
            last_fresh: 0,
            auto_rearm: c.safety.auto_rearm,
            rearm_by: None,
            last_auto_reset: None,
            ticks_per_s: c.rate_hz.round().max(1.0) as u64,
            setpoint_range: axis.setpoint_range,
            stream_timeout_ns: (c.stream_timeout_ms * 1e6).round() as u64,
        })
    }

    /// Moves the setpoint towards `target`, at most `setpoint_rate_per_s` per second.
    #[inline]
    pub(super) fn follow_setpoint(&mut self, target: f64) {
        let d = (target - self.setpoint).clamp(-self.setpoint_step, self.setpoint_step);
        self.setpoint = if d.abs() < self.setpoint_step {
            target
        } else {
            self.setpoint + d
        };
    }

    /// Sends an event; the channel is sized so that it is never full, and if
    /// it were, the event is counted as lost rather than blocking the tick.
    fn tell(&self, shared: &AxisShared, event: Event) {
        if self.events.try_send(event).is_err() {
            shared.lost_events.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Puts `a` at the steady state of the operating point: output `u` for
    /// error `e` (see the module's bumpless invariant).
    fn settle_at(a: &mut Active, u: f64, e: f64) {
        a.coefficients.settle_into(&mut a.state, u, e);
    }

    /// `WaitingForDrive → Controlling`: the controller starts from rest at
    /// the safe output with zero error (a bumpless state for the current
    /// error would hide a large offset).
    fn start_controlling(&mut self) {
        Self::settle_at(&mut self.active, self.safe_output, 0.0);
        self.output = self.safe_output;
        self.phase = Phase::Controlling(Handover::Steady);
    }

    /// `Experimenting → Controlling`: the controller resumes at once at the
    /// experiment's operating point, bumplessly for the current error, and
    /// `event` (given the stage id and the spent state machine) goes to the
    /// supervisor.
    fn end_experiment(
        &mut self,
        e: f64,
        shared: &AxisShared,
        event: impl FnOnce(u64, Box<AnyExperiment>) -> Event,
    ) {
        let phase = std::mem::replace(&mut self.phase, Phase::Controlling(Handover::Steady));
        let Phase::Experimenting(x) = phase else {
            self.phase = phase;
            return;
        };
        // Through the controller there is nothing to hand back: it ran all along.
        if !self.through_controller {
            Self::settle_at(&mut self.active, x.running.safe_output(), e);
        }
        self.tell(shared, event(x.id, x.running));
    }

    /// `any → Safe`: the safe output at once (no slew), any experiment
    /// aborted, any apply in progress cancelled; the controller waits.
    fn enter_safe(&mut self, reason: FaultReason, shared: &AxisShared) {
        self.drive.disable();
        match std::mem::replace(&mut self.phase, Phase::Safe(reason)) {
            Phase::Experimenting(x) => self.tell(
                shared,
                Event::ExperimentAborted {
                    id: x.id,
                    running: x.running,
                    abort: None,
                    fault: true,
                },
            ),
            Phase::Controlling(Handover::WarmingUp(w)) => {
                self.tell(shared, Event::Retired(w.active))
            }
            _ => {}
        }
        self.tell(shared, Event::Fault { reason });
    }

    /// `Safe → Controlling`: the controller restarts from the safe output as
    /// at start-up (its state from before the fault is stale).
    fn leave_safe(&mut self, shared: &AxisShared) {
        self.drive.enable();
        self.start_controlling();
        self.tell(shared, Event::Rearmed);
    }

    fn refuse(&self, shared: &AxisShared, why: &'static str, command: Command) {
        self.tell(shared, Event::Refused { why, command });
    }

    fn handle(
        &mut self,
        command: Command,
        k: u64,
        e: f64,
        fault: Option<FaultReason>,
        shared: &AxisShared,
    ) {
        let healthy = fault.is_none();
        match (command, &self.phase) {
            (Command::Experiment { id, running }, Phase::Controlling(Handover::Steady)) => {
                self.phase = Phase::Experimenting(Experimenting {
                    id,
                    running,
                    start_tick: k,
                });
            }
            (command @ Command::Experiment { .. }, phase) => {
                let why = match phase {
                    Phase::Experimenting(_) => "an experiment is already running",
                    Phase::Controlling(_) => "an apply or its validation window is running",
                    _ => "the axis is in its safe state",
                };
                self.refuse(shared, why, command);
            }
            (Command::Abort, Phase::Experimenting(_)) => {
                self.end_experiment(e, shared, |id, running| Event::ExperimentAborted {
                    id,
                    running,
                    abort: None,
                    fault: false,
                })
            }
            (Command::Abort, _) => {}
            (
                Command::Install { active, validation },
                Phase::Controlling(Handover::Steady | Handover::Validating(_)),
            ) => {
                // It tracks the real error first, from the steady state of the
                // operating point, so that at the switch its state carries the
                // loop's real recent history and the output in use.
                let mut active = active;
                Self::settle_at(&mut active, self.output, e);
                self.phase = Phase::Controlling(Handover::WarmingUp(Warming {
                    active,
                    validation,
                    ticks_left: self.warmup_ticks,
                }));
            }
            (command @ Command::Install { .. }, _) => self.refuse(
                shared,
                "an experiment, another apply or the safe state is in the way",
                command,
            ),
            // A latched drive fault: the operator's re-arm resets it (the
            // only place a fault reset comes from), then re-arms once the
            // drive reports healthy, within a second.
            (Command::Rearm, Phase::Safe(_)) if fault == Some(FaultReason::DriveFault) => {
                self.drive.reset_fault();
                self.rearm_by = Some(k + self.ticks_per_s);
            }
            (Command::Rearm, Phase::Safe(_)) if !healthy => {
                self.refuse(shared, "the drive is not healthy yet", Command::Rearm)
            }
            (Command::Rearm, Phase::Safe(_)) => self.leave_safe(shared),
            (Command::Rearm, _) => {
                self.refuse(shared, "the axis is not in its safe state", Command::Rearm)
            }
            (Command::Rollback, Phase::Controlling(Handover::Steady | Handover::Validating(_))) => {
                self.roll_back(RollbackReason::Requested, e, shared)
            }
            (Command::Rollback, Phase::Controlling(Handover::WarmingUp(_))) => {
                self.refuse(shared, "an apply is warming up", Command::Rollback)
            }
            (Command::Rollback, _) => self.refuse(
                shared,
                "the controller is not running (an experiment or the safe state)",
                Command::Rollback,
            ),
        }
    }

    /// `WarmingUp → Validating | Steady`: the warmed-up controller takes
    /// over, shifted so that its output for this tick's error is the one the
    /// outgoing controller gives (`u_out`): no step in the output.
    fn switch(&mut self, w: Warming, u_out: f64, e: f64, shared: &AxisShared) {
        let Warming {
            mut active,
            validation,
            ..
        } = w;
        active.coefficients.shift_to(&mut active.state, u_out, e);
        let old = std::mem::replace(&mut self.active, active);
        let id = self.active.id;
        if let Some(retired) = self.previous.replace(old) {
            self.tell(shared, Event::Retired(retired));
        }
        self.phase = Phase::Controlling(match validation {
            Some(bounds) => Handover::Validating(Validating {
                id,
                bounds,
                ticks_left: bounds.ticks,
                crossings: 0,
                last_sign: 0.0,
            }),
            None => Handover::Steady,
        });
        self.tell(shared, Event::Installed { id });
    }

    /// `Controlling → Controlling(Steady)` with the previous controller,
    /// restarted bumplessly at the output in use for error `e`.
    fn roll_back(&mut self, reason: RollbackReason, e: f64, shared: &AxisShared) {
        let Some(mut previous) = self.previous.take() else {
            self.refuse(shared, "there is no previous controller", Command::Rollback);
            return;
        };
        Self::settle_at(&mut previous, self.output, e);
        let removed = std::mem::replace(&mut self.active, previous);
        self.phase = Phase::Controlling(Handover::Steady);
        self.tell(
            shared,
            Event::RolledBack {
                from: removed.id,
                to: self.active.id,
                reason,
            },
        );
        self.tell(shared, Event::Retired(removed));
    }

    /// One tick: measure, take commands, control (or experiment), validate,
    /// slew-limit, clamp, apply. `elapsed` is the number of periods since
    /// the previous tick (1, or more after an overrun skipped deadlines).
    #[inline]
    pub(super) fn tick(&mut self, k: u64, elapsed: u64, shared: &AxisShared) {
        if elapsed > 1 {
            self.drive.hold(elapsed - 1);
        }
        let reading = self.drive.read();
        if reading.fresh {
            self.last_fresh = k;
        }
        if let Phase::WaitingForDrive = self.phase {
            if !reading.fresh {
                shared
                    .fault
                    .store(Fault::WaitingForDrive.wire(), Ordering::Relaxed);
                self.hold_safe(reading.value, 0.0);
                return;
            }
            self.start_controlling();
        }
        let fault = if reading.fault {
            Some(FaultReason::DriveFault)
        } else if k - self.last_fresh > self.comm_timeout_ticks {
            Some(FaultReason::StaleFeedback)
        } else {
            None
        };
        shared.healthy.store(fault.is_none(), Ordering::Relaxed);
        shared
            .drive_faulted
            .store(fault == Some(FaultReason::DriveFault), Ordering::Relaxed);
        let y = reading.value;
        let e = self.setpoint - y;
        if reading.fresh {
            self.abs_dy.push((y - self.measurement).abs());
        }
        while let Ok(command) = self.commands.try_recv() {
            self.handle(command, k, e, fault, shared);
        }
        match (fault, &self.phase) {
            (Some(reason), phase) if !matches!(phase, Phase::Safe(_)) => {
                self.enter_safe(reason, shared)
            }
            (None, Phase::Safe(_)) if self.auto_rearm || self.rearm_by.is_some() => {
                self.rearm_by = None;
                self.leave_safe(shared)
            }
            (Some(FaultReason::DriveFault), Phase::Safe(_))
                if self.auto_rearm
                    && self
                        .last_auto_reset
                        .is_none_or(|t| k >= t + self.ticks_per_s) =>
            {
                // `auto_rearm` is the operator's standing decision: a reset
                // a second while the drive reports a fault.
                self.drive.reset_fault();
                self.last_auto_reset = Some(k);
            }
            _ => {}
        }
        if let Some(by) = self.rearm_by
            && k > by
        {
            self.rearm_by = None;
            self.refuse(
                shared,
                "the drive stays faulted after a fault reset",
                Command::Rearm,
            );
        }
        let safe_code = match self.phase {
            Phase::Safe(reason) => reason.fault(),
            _ => Fault::None,
        };
        shared.fault.store(safe_code.wire(), Ordering::Relaxed);
        if safe_code != Fault::None {
            self.hold_safe(y, e);
            return;
        }
        // The controller's input: the setpoint error, or through the
        // controller the error to the experiment's reference.
        let (u, seen) = match self.experiment_step(k, y, e, shared) {
            Some(r) if self.through_controller => (self.control(r - y, elapsed, shared), r - y),
            Some(u) => (u, e),
            None => (self.control(e, elapsed, shared), e),
        };
        let limited = u
            .clamp(
                self.output - self.slew_per_tick * elapsed as f64,
                self.output + self.slew_per_tick * elapsed as f64,
            )
            .clamp(self.output_min, self.output_max);
        // The controller clamps to the limits itself; the flag reports a cut
        // by the slew limit or of an experiment's output.
        self.clamped = limited != u;
        self.apply(limited, y, e);
        self.last_error = seen;
    }

    /// Writes `u` and records the tick's means.
    #[inline]
    fn apply(&mut self, u: f64, y: f64, e: f64) {
        self.drive.write(u);
        self.output = u;
        self.measurement = y;
        self.last_error = e;
        self.abs_error.push(e.abs());
        self.mean_output.push(u);
    }

    /// The safe output (waiting for the drive, or in the safe state).
    fn hold_safe(&mut self, y: f64, e: f64) {
        self.clamped = false;
        self.apply(self.safe_output, y, e);
    }

    /// The running experiment's output for this sample (through the
    /// controller: its reference), or `None` when no experiment runs (or it
    /// ended in this sample: the controller takes over, or carries on).
    fn experiment_step(&mut self, k: u64, y: f64, e: f64, shared: &AxisShared) -> Option<f64> {
        let Phase::Experimenting(x) = &mut self.phase else {
            return None;
        };
        let t = (k - x.start_tick) as f64 * self.ts;
        let step = x.running.step(t, y);
        shared
            .experiment_progress
            .store(x.running.progress().pack(), Ordering::Relaxed);
        match step {
            Step::Output(u) => Some(u),
            Step::Done(result) => {
                self.end_experiment(e, shared, |id, running| Event::ExperimentDone {
                    id,
                    running,
                    result,
                });
                None
            }
            Step::Aborted(abort) => {
                self.end_experiment(e, shared, |id, running| Event::ExperimentAborted {
                    id,
                    running,
                    abort: Some(abort),
                    fault: false,
                });
                None
            }
        }
    }

    /// The controller's output for error `e` after `elapsed` periods: the
    /// skipped ones integrate the error last seen (a held input), then this
    /// one; the warm-up, switch and validation of an apply.
    #[inline]
    fn control(&mut self, e: f64, elapsed: u64, shared: &AxisShared) -> f64 {
        for _ in 1..elapsed {
            let a = &mut *self.active;
            a.coefficients.process(&mut a.state, self.last_error);
            if let Phase::Controlling(Handover::WarmingUp(w)) = &mut self.phase {
                w.active
                    .coefficients
                    .process_linear(&mut w.active.state, self.last_error);
            }
        }
        let a = &mut *self.active;
        let mut u = a.coefficients.process(&mut a.state, e);
        let Phase::Controlling(handover) = &mut self.phase else {
            return u;
        };
        match handover {
            Handover::Steady => {}
            Handover::WarmingUp(w) if w.ticks_left > elapsed => {
                w.ticks_left -= elapsed;
                w.active.coefficients.process_linear(&mut w.active.state, e);
            }
            Handover::WarmingUp(_) => {
                let Phase::Controlling(Handover::WarmingUp(w)) =
                    std::mem::replace(&mut self.phase, Phase::Controlling(Handover::Steady))
                else {
                    unreachable!("matched above")
                };
                self.switch(w, u, e, shared);
                let a = &mut *self.active;
                u = a.coefficients.process(&mut a.state, e);
            }
            Handover::Validating(v) => match validate(v, e, elapsed) {
                None => {}
                Some(Ok(id)) => {
                    self.phase = Phase::Controlling(Handover::Steady);
                    self.tell(shared, Event::Validated { id });
                }
                Some(Err(reason)) => {
                    self.roll_back(reason, e, shared);
                    let a = &mut *self.active;
                    u = a.coefficients.process(&mut a.state, e);
                }
            },
        }
        u
    }

    /// Whether an apply (warm-up or validation window) runs.
    pub(super) fn validating(&self) -> bool {
        matches!(
            self.phase,
            Phase::Controlling(Handover::WarmingUp(_) | Handover::Validating(_))
        )
    }

    /// The drive's link health.
    pub(super) fn drive_health(&self) -> fractune_drivers::Health {
        self.drive.health()
    }

    /// What the axis is doing, from its phase: the safe output until the
    /// drive's first feedback and in the safe state, else the experiment or
    /// the controller.
    pub(super) fn mode(&self) -> Mode {
        match self.phase {
            Phase::WaitingForDrive | Phase::Safe(_) => Mode::Safe,
            Phase::Experimenting(_) => Mode::Experiment,
            Phase::Controlling(_) => Mode::Controller,
        }
    }

    /// Id of the controller running.
    pub(super) fn active_id(&self) -> u64 {
        self.active.id
    }

    /// Stopping: the safe output, then the power stage off.
    pub(super) fn safe_stop(&mut self) {
        self.drive.write(self.safe_output);
        self.drive.disable();
        self.output = self.safe_output;
    }
}

/// The validation verdict for this tick's error, if any: `Ok(id)` when the
/// window has passed, `Err` with the reason when a bound is exceeded.
fn validate(v: &mut Validating, e: f64, elapsed: u64) -> Option<Result<u64, RollbackReason>> {
    if e.abs() > v.bounds.max_error {
        return Some(Err(RollbackReason::Error {
            error: e,
            limit: v.bounds.max_error,
        }));
    }
    if e.abs() > v.bounds.band {
        let sign = e.signum();
        if v.last_sign != 0.0 && sign != v.last_sign {
            v.crossings += 1;
            if v.crossings > v.bounds.max_oscillations {
                return Some(Err(RollbackReason::Oscillation {
                    crossings: v.crossings,
                    limit: v.bounds.max_oscillations,
                }));
            }
        }
        v.last_sign = sign;
    }
    v.ticks_left = v.ticks_left.saturating_sub(elapsed);
    (v.ticks_left == 0).then_some(Ok(v.id))
}

#[cfg(test)]
mod tests {
    //! The loop's phase transitions on the default configuration's axes,
    //! ticked by hand (deterministic: the simulator is stepped per tick).
    use super::*;
    use crate::config::{DEFAULT_CONFIG, load};
    use std::sync::mpsc::sync_channel;

    struct Harness {
        lp: AxisLoop,
        shared: AxisShared,
        commands: SyncSender<Command>,
        events: Receiver<Event>,
        k: u64,
    }

    impl Harness {
        fn new(axis: &str) -> Self {
            let loaded = load(DEFAULT_CONFIG, "sim.toml").expect("default config");
            let ready = loaded
                .axes
                .into_iter()
                .find(|a| a.config.name == axis)
                .expect("axis");
            let coefficients = DiscreteCoefficients::with_fir(
                ready.discrete.sections.clone(),
                ready.discrete.fir.clone(),
                ready.discrete.ts,
                ready.config.output_min,
                ready.config.output_max,
            )
            .expect("coefficients");
            let (ctx, crx) = sync_channel(CHANNEL_DEPTH);
            let (etx, erx) = sync_channel(CHANNEL_DEPTH);
            let lp = AxisLoop::new(
                &ready,
                ready.backend.open().expect("drive"),
                Active::new(0, coefficients),
                None,
                crx,
                etx,
            )
            .expect("loop");
            let shared = AxisShared::new(&ready, 0, lp.stats.histogram());
            Harness {
                lp,
                shared,
                commands: ctx,
                events: erx,
                k: 0,
            }
        }

        /// Runs `n` ticks of one period; returns `(y, u)` of each.
        fn run(&mut self, n: u64) -> Vec<(f64, f64)> {
            (0..n).map(|_| self.tick(1)).collect()
        }

        fn tick(&mut self, elapsed: u64) -> (f64, f64) {
            self.k += elapsed;
            self.lp.tick(self.k, elapsed, &self.shared);
            (self.lp.measurement, self.lp.output)
        }

        fn events(&self) -> Vec<Event> {
            self.events.try_iter().collect()
        }
    }

    use super::super::command::CHANNEL_DEPTH;
    use fractune_tuning::discrete::DiscreteCoefficients;

    fn max_step(v: &[(f64, f64)], pick: impl Fn(&(f64, f64)) -> f64) -> f64 {
        v.windows(2)
            .map(|w| (pick(&w[1]) - pick(&w[0])).abs())
            .fold(0.0, f64::max)
    }

    /// The VTOL at its operating point (y = 10, u ≈ 2.3): installing a
    /// controller with other gains moves neither y nor u (the bug: u fell to
    /// ≈ 0 and y to −5.3 as the new controller's own output took over).
    #[test]
    fn apply_and_rollback_are_bumpless_at_a_nonzero_operating_point() {
        // The same axis, same noise, untouched: what y does anyway.
        let mut reference = Harness::new("vtol");
        let mut h = Harness::new("vtol");
        reference.run(154 * 120);
        let settle = h.run(154 * 120);
        let (y0, u0) = *settle.last().expect("ran");
        assert!(
            (y0 - 10.0).abs() < 0.1 && u0 > 2.0,
            "settled at y {y0}, u {u0}"
        );
        // A faster FO-PI (the AFOPI design at other gains), discretised here.
        let c = fractune_tuning::Controller::FoPi {
            kp: 0.004,
            ki: 30.0,
            lambda: 0.95,
        };
        let ts = h.lp.ts;
        let d = fractune_tuning::auto_discrete::select(&c, ts, 0.4, None)
            .expect("discretise")
            .chosen;
        let k = DiscreteCoefficients::with_fir(d.sections, d.fir, ts, 0.0, 12.0).expect("ok");
        h.commands
            .send(Command::Install {
                active: Active::new(7, k),
                validation: None,
            })
            .expect("send");
        let around = h.run(154 * 20);
        let untouched = reference.run(154 * 20);

        assert!(
            h.events()
                .iter()
                .any(|e| matches!(e, Event::Installed { id: 7 }))
        );
        let dy = around
            .iter()
            .zip(&untouched)
            .map(|((y, _), (r, _))| (y - r).abs())
            .fold(0.0, f64::max);
        assert!(dy <= 0.2, "apply moved y by {dy} (bound 2 % of 10)");
        let du = max_step(&around, |p| p.1);
        assert!(du < 0.01, "apply moved u by {du} in one tick");
        h.commands.send(Command::Rollback).expect("send");
        let back = h.run(154 * 20);
        let untouched = reference.run(154 * 20);
        let dy = back
            .iter()
            .zip(&untouched)
            .map(|((y, _), (r, _))| (y - r).abs())
            .fold(0.0, f64::max);
        assert!(dy <= 0.2, "rollback moved y by {dy}");
        assert!(max_step(&back, |p| p.1) < 0.01);
        assert_eq!(h.lp.active_id(), 0);
    }

    /// A tick that overran by 20 periods (the loop's CPU taken away): the
    /// plant ran on with the held output, the controller integrates the
    /// elapsed time with the error it last saw, and nothing kicks.
    #[test]
    fn a_late_tick_skips_to_the_next_deadline_without_a_kick() {
        let mut reference = Harness::new("servo");
        let mut h = Harness::new("servo");
        reference.run(20_021);
        let before = h.run(20_000);
        let (y0, u0) = *before.last().expect("ran");
        let samples = h.lp.drive_health().samples;
        let (y1, u1) = h.tick(21);
        assert_eq!(
            h.lp.drive_health().samples,
            samples + 21,
            "the simulated plant advanced over the skipped periods"
        );
        assert!((y1 - y0).abs() < 0.01, "y {y0} → {y1}");
        assert!((u1 - u0).abs() < 0.05, "u {u0} → {u1}: a kick");
        let after = h.run(2000);
        let untouched = reference.run(2000);
        let dy = after
            .iter()
            .zip(&untouched)
            .map(|((y, _), (r, _))| (y - r).abs())
            .fold(0.0, f64::max);
        assert!(
            dy < 0.02,
            "the late tick moved y by {dy} (2 % of the setpoint 1)"
        );
    }

    /// The end of an experiment hands the plant back at the operating point:
    /// the controller starts from rest at the experiment's output, and the
    /// output moves by no more than one tick's slew.
    #[test]
    fn the_end_of_an_experiment_is_bumpless() {
        use fractune_tuning::autotune::{AnyExperiment, Method, Request};
        use fractune_tuning::experiment::Envelope;
        let mut h = Harness::new("vtol");
        let settle = h.run(154 * 120);
        let (y0, _) = *settle.last().expect("ran");
        let u0 = h.lp.mean_output.mean();
        let req = Request {
            method: Method::Step,
            wc: 0.4,
            pm: 75.0,
            ts: h.lp.ts,
            amplitude: 1.0,
            hysteresis: 0.0,
            envelope: Envelope {
                u_min: 0.0,
                u_max: 12.0,
                max_deviation: 30.0,
                max_duration: 200.0,
            },
            sine_kp: None,
            through_controller: false,
            sine_periods: 20,
            settle_window: 5.0,
            noise_sigma: 0.01,
            output_span: 12.0,
        };
        let mut running = AnyExperiment::start(&req, u0, y0).expect("start");
        running.reserve(40_000);
        h.commands
            .send(Command::Experiment {
                id: 1,
                running: Box::new(running),
            })
            .expect("send");
        let mut trace = Vec::new();
        let ended = loop {
            trace.push(h.tick(1));
            if h.lp.mode() == Mode::Controller && trace.len() > 10 {
                break trace.len() - 1;
            }
            assert!(trace.len() < 40_000, "the experiment did not end");
        };
        assert!(
            h.events()
                .iter()
                .any(|e| matches!(e, Event::ExperimentDone { id: 1, .. }))
        );
        let (y_end, _) = trace[ended - 1];
        assert!(
            (y_end - y0).abs() < 0.3,
            "handed back at y {y_end} (y0 {y0})"
        );
        let after = h.run(154 * 20);
        let dy = after
            .iter()
            .map(|(y, _)| (y - y_end).abs())
            .fold(0.0, f64::max);
        assert!(dy <= 0.2, "the handover moved y by {dy}");
        let du = (after[0].1 - trace[ended - 1].1).abs();
        assert!(
            du <= 1.0 + 1e-9,
            "the output jumped by {du} (the step of 1 ends)"
        );
        assert!(max_step(&after, |p| p.1) < 0.01);
    }
}
