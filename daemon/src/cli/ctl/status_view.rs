//! One axis's status as `ctl` shows it: [`StatusView`], built once from the
//! daemon's reply, serialised as the JSON scripts read (`--json`) and
//! printed as the one line people read; nothing is read back by key.

use super::super::progress::describe as describe_progress;
use crate::ipc::control::{self, Checked, Mode, RetuneState, StatusFlag};
use crate::present::{margin_value, margin_value_text};
use fractune_tuning::experiment::{Progress, Stage};
use serde::Serialize;
use serde_json::Value;

/// The running experiment's progress.
#[derive(Debug, Clone, Serialize)]
pub struct ExperimentView {
    /// Its stage.
    pub stage: Stage,
    /// Relay tests or sine periods done in that stage.
    pub done: u32,
    /// Of how many (0: no fixed count).
    pub total: u32,
    /// In words (`relay test 2 of 3`).
    pub text: String,
}

/// The loop's period timing since the start.
#[derive(Debug, Clone, Serialize)]
pub struct TimingView {
    /// Periods measured.
    pub periods: u64,
    /// Median |period − nominal| (µs).
    pub p50_us: f64,
    /// Its 99th percentile (µs).
    pub p99_us: f64,
    /// Its maximum (µs).
    pub max_us: f64,
    /// Ticks that overran their deadline.
    pub overruns: u64,
    /// Deadlines skipped after overruns.
    pub skipped: u64,
}

/// The setpoint stream (`ctl follow`, a client's `follow()`), counted by
/// the loop's rules (`rt::stream`).
#[derive(Debug, Clone, Serialize)]
pub struct StreamView {
    /// `idle`, `following` or `stopped` (holding the last setpoint).
    pub state: &'static str,
    /// Samples received.
    pub received: u64,
    /// Taken as the setpoint.
    pub applied: u64,
    /// Arrived more than a period after they were due.
    pub late: u64,
    /// Missing from the numbering.
    pub lost: u64,
    /// Dropped as out of order or repeated.
    pub out_of_order: u64,
    /// Dropped as not finite or outside the setpoint range.
    pub out_of_range: u64,
    /// Due while an experiment owned the output (not used).
    pub held: u64,
    /// Mean squared tracking error since the stream started (null: none).
    pub mse: Option<f64>,
    /// Largest |e| since then.
    pub max_error: Option<f64>,
    /// Ticks those cover.
    pub error_ticks: u64,
    /// An arm joint: the gripper's tracking since the arm's stream started.
    pub task_space: Option<TaskSpaceView>,
}

/// The gripper's tracking of an arm (both joints at one instant, sampled
/// every supervisor cycle).
#[derive(Debug, Clone, Serialize)]
pub struct TaskSpaceView {
    /// Mean squared x error (m²).
    pub mse_x: f64,
    /// Mean squared y error (m²).
    pub mse_y: f64,
    /// Samples.
    pub samples: u64,
}

impl StreamView {
    /// What was counted since `earlier` (the daemon counts since its
    /// start); the state and the tracking error are this view's.
    pub fn since(&self, earlier: &StreamView) -> StreamView {
        let d = |now: u64, then: u64| now.saturating_sub(then);
        StreamView {
            received: d(self.received, earlier.received),
            applied: d(self.applied, earlier.applied),
            late: d(self.late, earlier.late),
            lost: d(self.lost, earlier.lost),
            out_of_order: d(self.out_of_order, earlier.out_of_order),
            out_of_range: d(self.out_of_range, earlier.out_of_range),
            held: d(self.held, earlier.held),
            ..self.clone()
        }
    }
}

/// How the validation windows ended.
#[derive(Debug, Clone, Serialize)]
pub struct ValidationsView {
    /// Passed.
    pub passed: u64,
    /// Rolled back.
    pub rolled_back: u64,
}

/// The drive link.
#[derive(Debug, Clone, Serialize)]
pub struct DriveView {
    /// Connected now.
    pub connected: bool,
    /// Feedback samples delivered.
    pub samples: u64,
    /// Failed exchanges.
    pub errors: u64,
    /// Of those, protocol exceptions and malformed replies.
    pub exceptions: u64,
    /// Times the link was established.
    pub connects: u64,
    /// The drive's state word (a CiA 402 statusword; 0: none).
    pub status: u32,
    /// The drive's last EMCY code (0: none).
    pub emcy: u32,
    /// The latest failure, in words.
    pub last_error: String,
}

/// One axis's status (`ctl status --json` prints a list of these).
#[derive(Debug, Clone, Serialize)]
pub struct StatusView {
    /// Axis name.
    pub axis: String,
    /// Ticks run.
    pub ticks: u64,
    /// Loop rate (Hz).
    pub rate_hz: f64,
    /// Setpoint.
    pub setpoint: f64,
    /// Last measurement.
    pub measurement: f64,
    /// Last output.
    pub output: f64,
    /// `controller`, `experiment` or `safe`.
    pub mode: &'static str,
    /// `idle`, `running`, `designing`, `staged` or `failed`.
    pub retune: &'static str,
    /// The retune it is about (0: none).
    pub stage_id: u64,
    /// The controller running (0: the configured one).
    pub active_id: u64,
    /// How the running controller got through the door.
    pub checked: &'static str,
    /// Seconds the running experiment has run.
    pub elapsed_s: f64,
    /// Its planned duration (`null`: none running).
    pub planned_s: Option<f64>,
    /// Its progress (`null`: none running).
    pub experiment: Option<ExperimentView>,
    /// The staged design's phase margin (deg; `null`: none).
    pub staged_pm_deg: Option<f64>,
    /// Its gain margin (dB, `"infinite"`, or `null`).
    pub staged_gm_db: Value,
    /// Its gain decrease margin (dB, `"infinite"`, or `null`).
    pub staged_gm_decrease_db: Value,
    /// The staged design passes the gate.
    pub gate_passed: bool,
    /// A validation window runs.
    pub validating: bool,
    /// A previous controller exists.
    pub can_roll_back: bool,
    /// The loop is settled (a retune may start).
    pub settled: bool,
    /// What last happened to the controller.
    pub outcome: &'static str,
    /// Which controller that is about.
    pub outcome_id: u64,
    /// A restart runs the controller running now.
    pub persisted: bool,
    /// Ticks that overran (also in `timing`).
    pub overruns: u64,
    /// The loop's period timing.
    pub timing: TimingView,
    /// How validation windows ended.
    pub validations: ValidationsView,
    /// Seconds from the last retune's request to its stage or failure.
    pub last_retune_s: Option<f64>,
    /// The drive link.
    pub drive: DriveView,
    /// The setpoint stream.
    pub stream: StreamView,
    /// The daemon's message.
    pub message: String,
}

/// The running experiment's progress off the wire.
pub(super) fn progress_of(r: &control::Response) -> Progress {
    Progress {
        stage: Stage::from_code(u8::try_from(r.retune.experiment_stage).unwrap_or(0)),
        done: r.retune.experiment_done,
        total: r.retune.experiment_total,
    }
}

/// A figure off the wire: NaN is "none".
fn given(v: f64) -> Option<f64> {
    (!v.is_nan()).then_some(v)
}

impl StatusView {
    /// The view of `axis` in the reply `r`.
    pub fn of(axis: &str, r: &control::Response) -> Self {
        let retune = r.retune();
        let progress = progress_of(r);
        let experiment = (retune == Some(RetuneState::Running) && progress.stage != Stage::None)
            .then(|| ExperimentView {
                stage: progress.stage,
                done: progress.done,
                total: progress.total,
                text: describe_progress(progress),
            });
        StatusView {
            axis: axis.to_string(),
            ticks: r.ticks,
            rate_hz: r.rate_hz,
            setpoint: r.setpoint,
            measurement: r.measurement,
            output: r.output,
            mode: Mode::name_of(r.mode),
            retune: RetuneState::name_of(r.retune.state),
            stage_id: r.retune.stage_id,
            active_id: r.controller.active_id,
            checked: Checked::name_of(r.controller.checked),
            elapsed_s: r.retune.elapsed_s,
            planned_s: given(r.retune.planned_s).filter(|v| v.is_finite()),
            experiment,
            staged_pm_deg: given(r.retune.staged_pm_deg).filter(|v| v.is_finite()),
            staged_gm_db: margin_value(given(r.retune.staged_gm_db)),
            staged_gm_decrease_db: margin_value(given(r.retune.staged_gm_decrease_db)),
            gate_passed: r.has(StatusFlag::GatePassed),
            validating: r.has(StatusFlag::Validating),
            can_roll_back: r.has(StatusFlag::CanRollBack),
            settled: r.has(StatusFlag::Settled),
            outcome: control::Outcome::name_of(r.controller.outcome),
            outcome_id: r.controller.outcome_id,
            persisted: r.controller.persisted != 0,
            overruns: r.timing.overruns,
            timing: TimingView {
                periods: r.timing.periods,
                p50_us: r.timing.p50_us,
                p99_us: r.timing.p99_us,
                max_us: r.timing.max_us,
                overruns: r.timing.overruns,
                skipped: r.timing.skipped,
            },
            validations: ValidationsView {
                passed: r.controller.validations_passed,
                rolled_back: r.controller.validation_rollbacks,
            },
            last_retune_s: given(r.retune.last_retune_s).filter(|v| v.is_finite()),
            drive: DriveView {
                connected: r.drive.connected != 0,
                samples: r.drive.samples,
                errors: r.drive.errors,
                exceptions: r.drive.exceptions,
                connects: r.drive.connects,
                status: r.drive.status,
                emcy: r.drive.emcy,
                last_error: fractune_drivers::LinkError::from_code(r.drive.last_error).describe(),
            },
            stream: StreamView {
                state: crate::rt::stream::StreamState::from_wire(r.stream.state)
                    .map_or("unknown", |s| s.name()),
                received: r.stream.received,
                applied: r.stream.applied,
                late: r.stream.late,
                lost: r.stream.lost,
                out_of_order: r.stream.out_of_order,
                out_of_range: r.stream.out_of_range,
                held: r.stream.held,
                mse: given(r.stream.mse),
                max_error: (r.stream.error_ticks > 0).then_some(r.stream.max_error),
                error_ticks: r.stream.error_ticks,
                task_space: (r.stream.task_samples > 0).then_some(TaskSpaceView {
                    mse_x: r.stream.task_mse_x,
                    mse_y: r.stream.task_mse_y,
                    samples: r.stream.task_samples,
                }),
            },
            message: control::unpack(&r.message),
        }
    }

    /// The stream's words for the status line (empty if none was received).
    fn stream_words(&self) -> String {
        let s = &self.stream;
        if s.received == 0 {
            return String::new();
        }
        let holding = if s.state == "stopped" {
            format!(" (holding {:.5})", self.setpoint)
        } else {
            String::new()
        };
        format!(
            "  stream {}{holding}: {} taken, {} late, {} lost, {} out of order, {} out of range, rms error {:.3e}",
            s.state,
            s.applied,
            s.late,
            s.lost,
            s.out_of_order,
            s.out_of_range,
            s.mse.map_or(f64::NAN, f64::sqrt)
        ) + &s.task_space.as_ref().map_or(String::new(), |t| {
            format!(", gripper MSE x {:.3e} y {:.3e} m²", t.mse_x, t.mse_y)
        })
    }

    /// As JSON (the keys `--json` has always printed).
    pub fn json(&self) -> Value {
        serde_json::to_value(self).unwrap_or(Value::Null)
    }

    /// The staged design's margins for people: `GM …, gain decrease margin …`.
    pub fn staged_margins(&self) -> String {
        format!(
            "predicted PM {:.2}°, GM {}, gain decrease margin {}",
            self.staged_pm_deg.unwrap_or(f64::NAN),
            margin_value_text(&self.staged_gm_db),
            margin_value_text(&self.staged_gm_decrease_db)
        )
    }

    /// What the axis runs, for the status line.
    fn running(&self) -> String {
        match self.mode {
            "experiment" => format!(
                "experiment of retune #{} (controller #{} waits)",
                self.stage_id, self.active_id
            ),
            "safe" => format!("safe (controller #{})", self.active_id),
            m if self.checked == Checked::Passed.name() => format!("{m} #{}", self.active_id),
            m => format!("{m} #{} ({})", self.active_id, self.checked),
        }
    }

    /// Where the retune stands, for the status line.
    fn retune_words(&self) -> String {
        match (self.retune, self.stage_id) {
            ("idle", _) | (_, 0) => self.retune.to_string(),
            ("running", id) => format!(
                "#{id} running {:.0} / ≈ {:.0} s planned{}",
                self.elapsed_s,
                self.planned_s.unwrap_or(f64::NAN),
                self.experiment
                    .as_ref()
                    .map_or(String::new(), |e| format!(", {}", e.text))
            ),
            (r, id) => format!("#{id} {r}"),
        }
    }
}

impl std::fmt::Display for StatusView {
    /// The status line.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{:<12} {:>10} ticks at {} Hz  setpoint {:>10.5}  y {:>10.5}  u {:>10.5}  {}  retune {}{}{}",
            self.axis,
            self.ticks,
            self.rate_hz,
            self.setpoint,
            self.measurement,
            self.output,
            self.running(),
            self.retune_words(),
            if self.validating { "  validating" } else { "" },
            self.stream_words()
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The JSON keeps the keys and types scripts read, NaN figures are
    /// `null`, an infinite margin is `"infinite"`, and the line names the
    /// running experiment.
    #[test]
    fn a_reply_is_viewed_once_as_json_and_as_a_line() {
        let mut r = control::Response {
            ticks: 1200,
            rate_hz: 1000.0,
            setpoint: 0.5,
            mode: Mode::Experiment.wire(),
            retune: crate::ipc::wire::RetuneStatus {
                state: RetuneState::Running.wire(),
                stage_id: 3,
                elapsed_s: 4.2,
                planned_s: 30.0,
                staged_gm_db: f64::INFINITY,
                ..Default::default()
            },
            controller: crate::ipc::wire::ControllerStatus {
                active_id: 1,
                outcome: control::Outcome::Validated.wire(),
                ..Default::default()
            },
            flags: StatusFlag::Settled.wire() | StatusFlag::CanRollBack.wire(),
            message: control::pack("retune #3 of `servo` started"),
            ..control::Response::default()
        };
        let v = StatusView::of("servo", &r);
        let j = v.json();
        assert_eq!(j["mode"], "experiment");
        assert_eq!(j["retune"], "running");
        assert_eq!(j["planned_s"], 30.0);
        assert_eq!(j["staged_pm_deg"], Value::Null);
        assert_eq!(j["staged_gm_db"], "infinite");
        assert_eq!(j["staged_gm_decrease_db"], Value::Null);
        assert!(
            v.staged_margins()
                .ends_with("GM infinite, gain decrease margin unknown"),
            "{}",
            v.staged_margins()
        );
        assert_eq!(j["last_retune_s"], Value::Null);
        assert_eq!(j["experiment"], Value::Null, "no stage reported yet");
        assert_eq!(
            (j["settled"].as_bool(), j["can_roll_back"].as_bool()),
            (Some(true), Some(true))
        );
        assert_eq!(j["gate_passed"], false);
        assert_eq!(j["outcome"], "validated");
        assert_eq!(j["checked"], "passed");
        assert_eq!(j["timing"]["periods"], 0);
        assert_eq!(j["drive"]["connected"], false);
        let line = v.to_string();
        assert!(
            line.starts_with("servo              1200 ticks at 1000 Hz"),
            "{line}"
        );
        assert!(
            line.contains("experiment of retune #3 (controller #1 waits)  retune #3 running 4 / ≈ 30 s planned"),
            "{line}"
        );
        r.controller.checked = Checked::Forced.wire();
        r.mode = Mode::Controller.wire();
        r.retune.state = RetuneState::Idle.wire();
        let line = StatusView::of("servo", &r).to_string();
        assert!(
            line.contains("controller #1 (unchecked: forced)  retune idle"),
            "{line}"
        );
    }
}
