//! One axis's loop state and its tick: measure, run the controller or the
//! experiment, validate, slew-limit and clamp, apply. Commands from the
//! supervisor are taken at the start of a tick; nothing here allocates,
//! frees, locks or does I/O.

use super::command::{Active, Command, Event, FaultReason, RollbackReason, Validation};
use super::stats::TimingStats;
use super::window::SlidingMean;
use super::{AxisShared, mode};
use crate::autotune::Running;
use crate::config::ReadyAxis;
use fractune_drivers::Drive;
use fractune_drivers::sim::{SimOptions, SimulatedAxis};
use fractune_tuning::experiment::{Experiment, Step};
use std::sync::atomic::Ordering;
use std::sync::mpsc::{Receiver, SyncSender};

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

/// The offset that fades out after a controller change: the output stays
/// continuous and reaches the new controller's own within the transfer time.
#[derive(Debug, Clone, Copy)]
struct Blend {
    offset: f64,
    ticks_left: u64,
}

/// An experiment in progress.
#[derive(Debug)]
struct Experimenting {
    id: u64,
    running: Box<Running>,
    start_tick: u64,
}

/// One axis's loop state. Everything the tick touches is allocated here.
pub(super) struct AxisLoop {
    pub(super) name: String,
    pub(super) period_ns: u64,
    pub(super) rate_hz: f64,
    ts: f64,
    active: Box<Active>,
    previous: Option<Box<Active>>,
    experiment: Option<Experimenting>,
    validating: Option<Validating>,
    warming: Option<Warming>,
    /// Ticks a new controller tracks the error before the switch.
    warmup_ticks: u64,
    /// Output to continue from at the next controller tick (after a switch).
    blend_from: Option<f64>,
    blend: Option<Blend>,
    /// Ticks the offset takes to fade out.
    transfer_ticks: u64,
    drive: Box<dyn Drive>,
    pub(super) setpoint: f64,
    slew_per_tick: f64,
    output_min: f64,
    output_max: f64,
    pub(super) output: f64,
    pub(super) measurement: f64,
    pub(super) mode: u32,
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
    commands: Receiver<Command>,
    events: SyncSender<Event>,
    /// Feedback older than this many ticks is stale.
    comm_timeout_ticks: u64,
    /// Tick of the last fresh feedback.
    last_fresh: u64,
    /// A drive's first fresh feedback has arrived (until then the loop holds
    /// the safe output and waits: a drive still being configured at start-up
    /// is not a fault to latch).
    started: bool,
    /// Why the axis is in its safe state, if it is.
    safe: Option<FaultReason>,
    auto_rearm: bool,
}

impl AxisLoop {
    pub(super) fn new(
        axis: &ReadyAxis,
        active: Box<Active>,
        previous: Option<Box<Active>>,
        commands: Receiver<Command>,
        events: SyncSender<Event>,
    ) -> anyhow::Result<Self> {
        let c = &axis.config;
        let ts = 1.0 / c.rate_hz;
        let drive: Box<dyn Drive> = match (&c.drive, &axis.plant, &axis.link) {
            (
                &crate::config::DriveConfig::Sim {
                    noise_sigma,
                    seed,
                    dropout_s,
                    fault_s,
                    ..
                },
                Some(plant),
                _,
            ) => Box::new(SimulatedAxis::new(
                plant,
                ts,
                SimOptions {
                    noise_sigma,
                    seed,
                    u_min: c.output_min,
                    u_max: c.output_max,
                    dropout: dropout_s.map(|[a, d]| (a, d)),
                    fault: fault_s.map(|[a, d]| (a, d)),
                    ..SimOptions::default()
                },
            )?),
            (_, _, Some(crate::config::Backend::Modbus(link))) => {
                Box::new(fractune_drivers::modbus::start(link.clone())?)
            }
            (_, _, Some(crate::config::Backend::Cia402(link))) => {
                Box::new(fractune_drivers::can::master::start(link.clone())?)
            }
            (_, _, Some(crate::config::Backend::CanRaw(link))) => {
                Box::new(fractune_drivers::can::raw_drive::start(link.clone())?)
            }
            _ => anyhow::bail!("axis `{}`: its drive is not set up", c.name),
        };
        let output = c.safety.safe_output;
        let mut active = active;
        // From rest: the state that holds the safe output with zero error (a
        // bumpless state for the current error would hide a large offset).
        active
            .coefficients
            .bumpless_into(&mut active.state, output, 0.0);
        Ok(AxisLoop {
            name: c.name.clone(),
            period_ns: (1e9 / c.rate_hz).round() as u64,
            rate_hz: c.rate_hz,
            ts,
            active,
            previous,
            experiment: None,
            validating: None,
            warming: None,
            warmup_ticks: (c.apply.warmup_s * c.rate_hz).round() as u64,
            blend_from: None,
            blend: None,
            transfer_ticks: ((c.apply.transfer_s * c.rate_hz).round() as u64).max(1),
            drive,
            setpoint: c.setpoint,
            slew_per_tick: c.slew_per_s.map_or(f64::INFINITY, |s| s * ts),
            output_min: c.output_min,
            output_max: c.output_max,
            output,
            measurement: 0.0,
            mode: mode::CONTROLLER,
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
            started: false,
            safe: None,
            auto_rearm: c.safety.auto_rearm,
        })
    }

    /// Sends an event; the channel is sized so that it is never full, and if
    /// it were, the event is counted as lost rather than blocking the tick.
    fn tell(&self, shared: &AxisShared, event: Event) {
        if self.events.try_send(event).is_err() {
            shared.lost_events.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Ends the running experiment: the controller resumes at once at the
    /// experiment's operating point, and `event` (given the stage id and the
    /// spent state machine) goes to the supervisor.
    fn end_experiment(
        &mut self,
        e: f64,
        shared: &AxisShared,
        event: impl FnOnce(u64, Box<Running>) -> Event,
    ) {
        if let Some(x) = self.experiment.take() {
            self.resume_at(x.running.safe_output(), e);
            self.tell(shared, event(x.id, x.running));
        }
    }

    /// The controller resumes at output `u` for error `e`, keeping the
    /// dynamics its state carries.
    fn resume_at(&mut self, u: f64, e: f64) {
        let a = &mut *self.active;
        a.coefficients.shift_to(&mut a.state, u, e);
    }

    /// Safe state: the safe output at once (no slew), any experiment aborted,
    /// any apply in progress cancelled; the controller waits.
    fn enter_safe(&mut self, reason: FaultReason, shared: &AxisShared) {
        self.safe = Some(reason);
        self.drive.disable();
        if let Some(x) = self.experiment.take() {
            self.tell(
                shared,
                Event::ExperimentAborted {
                    id: x.id,
                    running: x.running,
                    abort: None,
                    fault: true,
                },
            );
        }
        if let Some(w) = self.warming.take() {
            self.tell(shared, Event::Retired(w.active));
        }
        self.validating = None;
        self.blend = None;
        self.blend_from = None;
        self.tell(shared, Event::Fault { reason });
    }

    /// Back from the safe state: the controller restarts from the safe output
    /// as at start-up (its state from before the fault is stale).
    fn leave_safe(&mut self, shared: &AxisShared) {
        self.safe = None;
        self.drive.enable();
        let a = &mut *self.active;
        a.coefficients
            .bumpless_into(&mut a.state, self.safe_output, 0.0);
        self.output = self.safe_output;
        self.tell(shared, Event::Rearmed);
    }

    fn handle(&mut self, command: Command, k: u64, e: f64, healthy: bool, shared: &AxisShared) {
        match command {
            Command::Experiment { id, running } => {
                if self.experiment.is_some() || self.validating.is_some() || self.warming.is_some()
                {
                    let why = if self.experiment.is_some() {
                        "an experiment is already running"
                    } else {
                        "an apply or its validation window is running"
                    };
                    let command = Command::Experiment { id, running };
                    self.tell(shared, Event::Refused { why, command });
                } else {
                    self.experiment = Some(Experimenting {
                        id,
                        running,
                        start_tick: k,
                    });
                }
            }
            Command::Abort => {
                self.end_experiment(e, shared, |id, running| Event::ExperimentAborted {
                    id,
                    running,
                    abort: None,
                    fault: false,
                })
            }
            Command::Install { active, validation } => {
                if self.experiment.is_some() || self.warming.is_some() {
                    let command = Command::Install { active, validation };
                    self.tell(
                        shared,
                        Event::Refused {
                            why: "an experiment or another apply is running",
                            command,
                        },
                    );
                    return;
                }
                // It tracks the real error first, from rest and linearly (its
                // output unused), so that at the switch its state carries the
                // loop's real recent history rather than an invented one.
                self.warming = Some(Warming {
                    active,
                    validation,
                    ticks_left: self.warmup_ticks,
                });
            }
            Command::Rearm => match self.safe {
                None => self.tell(
                    shared,
                    Event::Refused {
                        why: "the axis is not in its safe state",
                        command: Command::Rearm,
                    },
                ),
                Some(_) if !healthy => self.tell(
                    shared,
                    Event::Refused {
                        why: "the drive is not healthy yet",
                        command: Command::Rearm,
                    },
                ),
                Some(_) => self.leave_safe(shared),
            },
            Command::Rollback if self.warming.is_some() => self.tell(
                shared,
                Event::Refused {
                    why: "an apply is warming up",
                    command: Command::Rollback,
                },
            ),
            Command::Rollback => self.roll_back(RollbackReason::Requested, shared),
        }
    }

    /// The switch of a bumpless transfer: the warmed-up controller takes
    /// over, its output continued from the one in use (see [`Blend`]).
    fn switch(&mut self, w: Warming, shared: &AxisShared) {
        let Warming {
            active, validation, ..
        } = w;
        self.blend_from = Some(self.output);
        let old = std::mem::replace(&mut self.active, active);
        let id = self.active.id;
        if let Some(retired) = self.previous.replace(old) {
            self.tell(shared, Event::Retired(retired));
        }
        self.validating = validation.map(|bounds| Validating {
            id,
            bounds,
            ticks_left: bounds.ticks,
            crossings: 0,
            last_sign: 0.0,
        });
        self.tell(shared, Event::Installed { id });
    }

    fn roll_back(&mut self, reason: RollbackReason, shared: &AxisShared) {
        let Some(previous) = self.previous.take() else {
            self.tell(
                shared,
                Event::Refused {
                    why: "there is no previous controller",
                    command: Command::Rollback,
                },
            );
            return;
        };
        let removed = std::mem::replace(&mut self.active, previous);
        // Its state is from before the apply: continue from the output in use.
        self.blend_from = Some(self.output);
        self.validating = None;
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

    /// The validation verdict for this tick's error, if any.
    fn validate(&mut self, e: f64) -> Option<Result<u64, RollbackReason>> {
        let v = self.validating.as_mut()?;
        if e.abs() > v.bounds.max_error {
            return Some(Err(RollbackReason::Error { error: e }));
        }
        if e.abs() > v.bounds.band {
            let sign = e.signum();
            if v.last_sign != 0.0 && sign != v.last_sign {
                v.crossings += 1;
                if v.crossings > v.bounds.max_oscillations {
                    return Some(Err(RollbackReason::Oscillation {
                        crossings: v.crossings,
                    }));
                }
            }
            v.last_sign = sign;
        }
        v.ticks_left = v.ticks_left.saturating_sub(1);
        (v.ticks_left == 0).then_some(Ok(v.id))
    }

    /// One tick: measure, take commands, control (or experiment), validate,
    /// slew-limit, clamp, apply.
    #[inline]
    pub(super) fn tick(&mut self, k: u64, shared: &AxisShared) {
        let reading = self.drive.read();
        if reading.fresh {
            self.last_fresh = k;
        }
        if !self.started {
            if !reading.fresh {
                // Waiting for the drive: the safe output, nothing latched.
                shared
                    .fault
                    .store(super::WAITING_FOR_DRIVE, Ordering::Relaxed);
                self.mode = mode::SAFE;
                self.drive.write(self.safe_output);
                self.output = self.safe_output;
                return;
            }
            self.started = true;
        }
        let fault = if reading.fault {
            Some(FaultReason::DriveFault)
        } else if k - self.last_fresh > self.comm_timeout_ticks {
            Some(FaultReason::StaleFeedback)
        } else {
            None
        };
        shared.healthy.store(fault.is_none(), Ordering::Relaxed);
        let y = reading.value;
        let e = self.setpoint - y;
        if reading.fresh {
            self.abs_dy.push((y - self.measurement).abs());
        }
        while let Ok(command) = self.commands.try_recv() {
            self.handle(command, k, e, fault.is_none(), shared);
        }
        if let Some(reason) = fault
            && self.safe.is_none()
        {
            self.enter_safe(reason, shared);
        }
        if self.safe.is_some() && fault.is_none() && self.auto_rearm {
            self.leave_safe(shared);
        }
        shared
            .fault
            .store(self.safe.map_or(0, FaultReason::code), Ordering::Relaxed);
        if self.safe.is_some() {
            self.mode = mode::SAFE;
            self.clamped = false;
            self.drive.write(self.safe_output);
            self.output = self.safe_output;
            self.measurement = y;
            self.abs_error.push(e.abs());
            self.mean_output.push(self.safe_output);
            return;
        }
        let mut experiment_output = None;
        if let Some(x) = self.experiment.as_mut() {
            let t = (k - x.start_tick) as f64 * self.ts;
            match x.running.step(t, y) {
                Step::Output(u) => experiment_output = Some(u),
                Step::Done(result) => {
                    self.end_experiment(e, shared, |id, running| Event::ExperimentDone {
                        id,
                        running,
                        result,
                    })
                }
                Step::Aborted(abort) => {
                    self.end_experiment(e, shared, |id, running| Event::ExperimentAborted {
                        id,
                        running,
                        abort: Some(abort),
                        fault: false,
                    })
                }
            }
        }
        let u = match experiment_output {
            Some(u) => {
                self.mode = mode::EXPERIMENT;
                u
            }
            None => {
                self.mode = mode::CONTROLLER;
                match self.validate(e) {
                    Some(Ok(id)) => {
                        self.validating = None;
                        self.tell(shared, Event::Validated { id });
                    }
                    Some(Err(reason)) => self.roll_back(reason, shared),
                    None => {}
                }
                if let Some(w) = self.warming.as_mut() {
                    if w.ticks_left == 0 {
                        let w = self.warming.take().expect("checked above");
                        self.switch(w, shared);
                    } else {
                        w.ticks_left -= 1;
                        w.active.coefficients.process_linear(&mut w.active.state, e);
                    }
                }
                let a = &mut *self.active;
                let u = a.coefficients.process(&mut a.state, e);
                self.blended(u)
            }
        };
        let limited = u
            .clamp(
                self.output - self.slew_per_tick,
                self.output + self.slew_per_tick,
            )
            .clamp(self.output_min, self.output_max);
        // The controller clamps to the limits itself; the flag reports a cut
        // by the slew limit or of an experiment's output.
        self.clamped = limited != u;
        let u = limited;
        self.drive.write(u);
        self.output = u;
        self.measurement = y;
        self.abs_error.push(e.abs());
        self.mean_output.push(u);
    }

    /// The controller's output `u` with the fading offset of a recent change.
    #[inline]
    fn blended(&mut self, u: f64) -> f64 {
        if let Some(from) = self.blend_from.take() {
            self.blend = Some(Blend {
                offset: from - u,
                ticks_left: self.transfer_ticks,
            });
        }
        let Some(b) = self.blend.as_mut() else {
            return u;
        };
        let out = u + b.offset * b.ticks_left as f64 / self.transfer_ticks as f64;
        b.ticks_left -= 1;
        if b.ticks_left == 0 {
            self.blend = None;
        }
        out
    }

    /// Whether an apply (warm-up or validation window) runs.
    pub(super) fn validating(&self) -> bool {
        self.validating.is_some() || self.warming.is_some()
    }

    /// The drive's link health.
    pub(super) fn drive_health(&self) -> fractune_drivers::Health {
        self.drive.health()
    }

    /// Id of the controller running.
    pub(super) fn active_id(&self) -> u64 {
        self.active.id
    }

    /// Puts the drive in its safe output (on stop).
    /// Stopping: the safe output, then the power stage off.
    pub(super) fn safe_stop(&mut self) {
        self.drive.write(self.safe_output);
        self.drive.disable();
        self.output = self.safe_output;
    }
}
