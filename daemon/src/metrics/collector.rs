//! What a scrape sees: each axis's last status and its live period
//! histogram, encoded with `prometheus-client` (names per the Prometheus
//! conventions: base units, `_total` counters, an `axis` label).

use std::fmt;
use std::sync::{Arc, Mutex, PoisonError};

use prometheus_client::collector::Collector;
use prometheus_client::encoding::{DescriptorEncoder, NoLabelSet};
use prometheus_client::metrics::MetricType;
use prometheus_client::registry::Unit;

use crate::ipc::control::{Mode, Response, RetuneState};
use crate::rt::stats::PeriodHistogram;

/// Upper bounds (µs) of the period-error histogram's buckets: a 1-2-5
/// series from 5 µs (the jitter of an idle core) to 5 ms (a missed period at
/// 200 Hz), each an exact edge of the loop's 1 µs bins.
pub const PERIOD_BUCKETS_US: [u64; 10] = [5, 10, 20, 50, 100, 200, 500, 1000, 2000, 5000];

/// One axis as the last refresh saw it.
#[derive(Debug, Clone)]
struct AxisEntry {
    name: String,
    status: Response,
    period: Arc<PeriodHistogram>,
}

/// The axes' state for the metrics thread: written by the supervisor, read
/// by scrapes.
#[derive(Debug, Default)]
pub struct Board {
    axes: Mutex<Vec<AxisEntry>>,
}

impl Board {
    /// Publishes axis `index`'s status (the supervisor's `status` reply) and
    /// the loop's period histogram.
    pub fn publish(
        &self,
        index: usize,
        name: &str,
        status: Response,
        period: &Arc<PeriodHistogram>,
    ) {
        let mut axes = self.axes.lock().unwrap_or_else(PoisonError::into_inner);
        let entry = AxisEntry {
            name: name.to_string(),
            status,
            period: Arc::clone(period),
        };
        match axes.get_mut(index) {
            Some(slot) => *slot = entry,
            None => axes.push(entry),
        }
    }

    fn axes(&self) -> Vec<AxisEntry> {
        self.axes
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone()
    }
}

/// The board as a `prometheus-client` collector.
#[derive(Debug)]
pub(super) struct BoardCollector(pub(super) Arc<Board>);

/// One metric family, one sample per axis.
struct Family<'a> {
    name: &'a str,
    help: &'a str,
    kind: MetricType,
}

const fn counter(name: &'static str, help: &'static str) -> Family<'static> {
    Family {
        name,
        help,
        kind: MetricType::Counter,
    }
}

const fn gauge(name: &'static str, help: &'static str) -> Family<'static> {
    Family {
        name,
        help,
        kind: MetricType::Gauge,
    }
}

/// A sample's value.
enum Value {
    Count(u64),
    Level(f64),
}

fn encode_family(
    enc: &mut DescriptorEncoder,
    f: &Family,
    samples: &[(Vec<(&str, &str)>, Value)],
) -> fmt::Result {
    if samples.is_empty() {
        return Ok(());
    }
    let mut m = enc.encode_descriptor(f.name, f.help, None, f.kind)?;
    for (labels, v) in samples {
        let mut s = m.encode_family(labels)?;
        match *v {
            Value::Count(c) => s.encode_counter::<NoLabelSet, u64, u64>(&c, None)?,
            Value::Level(x) => s.encode_gauge(&x)?,
        }
    }
    Ok(())
}

/// Reads one sample's value off an axis's status (`None`: no sample).
type Read = fn(&Response) -> Option<Value>;

/// A gauge's value when it is finite (NaN: not known, no sample).
fn finite(v: f64) -> Option<Value> {
    v.is_finite().then_some(Value::Level(v))
}

/// `1.0` for true.
fn flag(b: bool) -> f64 {
    if b { 1.0 } else { 0.0 }
}

impl Collector for BoardCollector {
    fn encode(&self, mut enc: DescriptorEncoder) -> fmt::Result {
        let axes = self.0.axes();
        let per_axis = |f: &dyn Fn(&Response) -> Option<Value>| -> Vec<(Vec<(&str, &str)>, Value)> {
            axes.iter()
                .filter_map(|a| f(&a.status).map(|v| (vec![("axis", a.name.as_str())], v)))
                .collect()
        };
        let counters: [(Family, Read); 15] = [
            (
                counter(
                    "fractune_loop_ticks",
                    "Control loop ticks run since the start",
                ),
                |r| Some(Value::Count(r.ticks)),
            ),
            (
                counter(
                    "fractune_loop_overruns",
                    "Ticks whose work ended past the next deadline",
                ),
                |r| Some(Value::Count(r.timing.overruns)),
            ),
            (
                counter(
                    "fractune_loop_skipped_deadlines",
                    "Deadlines skipped after overruns (the output was held over them)",
                ),
                |r| Some(Value::Count(r.timing.skipped)),
            ),
            (
                counter(
                    "fractune_drive_samples",
                    "Feedback samples the drive link delivered",
                ),
                |r| Some(Value::Count(r.drive.samples)),
            ),
            (
                counter("fractune_drive_errors", "Failed exchanges with the drive"),
                |r| Some(Value::Count(r.drive.errors)),
            ),
            (
                counter(
                    "fractune_drive_exceptions",
                    "Of the failed exchanges: protocol exceptions and malformed replies",
                ),
                |r| Some(Value::Count(r.drive.exceptions)),
            ),
            (
                counter(
                    "fractune_drive_connects",
                    "Times the drive link was established (the first connect and each reconnect)",
                ),
                |r| Some(Value::Count(r.drive.connects)),
            ),
            (
                counter(
                    "fractune_drive_reconnects",
                    "Times the drive link was re-established after a loss",
                ),
                |r| Some(Value::Count(r.drive.connects.saturating_sub(1))),
            ),
            (
                counter(
                    "fractune_validations_passed",
                    "Applied controllers that passed their validation window",
                ),
                |r| Some(Value::Count(r.controller.validations_passed)),
            ),
            (
                counter(
                    "fractune_validation_rollbacks",
                    "Applied controllers the validation window rolled back",
                ),
                |r| Some(Value::Count(r.controller.validation_rollbacks)),
            ),
            (
                counter(
                    "fractune_stream_samples",
                    "Setpoint-stream samples received",
                ),
                |r| Some(Value::Count(r.stream.received)),
            ),
            (
                counter(
                    "fractune_stream_late_samples",
                    "Stream samples that arrived more than a period after they were due (used)",
                ),
                |r| Some(Value::Count(r.stream.late)),
            ),
            (
                counter(
                    "fractune_stream_lost_samples",
                    "Stream samples missing from the numbering",
                ),
                |r| Some(Value::Count(r.stream.lost)),
            ),
            (
                counter(
                    "fractune_stream_dropped_samples",
                    "Stream samples dropped: out of order, repeated, or outside the setpoint range",
                ),
                |r| Some(Value::Count(r.stream.out_of_order + r.stream.out_of_range)),
            ),
            (
                counter(
                    "fractune_stream_held_samples",
                    "Stream samples due while an experiment owned the output (not used)",
                ),
                |r| Some(Value::Count(r.stream.held)),
            ),
        ];
        for (f, get) in &counters {
            encode_family(&mut enc, f, &per_axis(get))?;
        }
        let gauges: [(Family, Read); 17] = [
            (
                gauge("fractune_loop_rate_hertz", "The loop's nominal rate"),
                |r| Some(Value::Level(r.rate_hz)),
            ),
            (
                gauge(
                    "fractune_axis_setpoint",
                    "Setpoint (the axis's measurement units)",
                ),
                |r| Some(Value::Level(r.setpoint)),
            ),
            (
                gauge(
                    "fractune_axis_measurement",
                    "Last measurement (the axis's measurement units)",
                ),
                |r| Some(Value::Level(r.measurement)),
            ),
            (
                gauge(
                    "fractune_axis_output",
                    "Last output to the drive (the axis's command units)",
                ),
                |r| Some(Value::Level(r.output)),
            ),
            (
                gauge("fractune_axis_error", "Setpoint minus measurement"),
                |r| Some(Value::Level(r.setpoint - r.measurement)),
            ),
            (
                gauge(
                    "fractune_axis_safe_state",
                    "1 while the axis holds its safe output (a fault, a lost drive, or waiting for the drive)",
                ),
                |r| Some(Value::Level(flag(r.mode() == Some(Mode::Safe)))),
            ),
            (
                gauge(
                    "fractune_controller_active_id",
                    "Id of the controller the loop runs (0: the configured one)",
                ),
                |r| Some(Value::Level(r.controller.active_id as f64)),
            ),
            (
                gauge(
                    "fractune_controller_staged_id",
                    "Id of the staged retune (absent: none staged)",
                ),
                |r| {
                    (r.retune() == Some(RetuneState::Staged))
                        .then_some(Value::Level(r.retune.stage_id as f64))
                },
            ),
            (
                gauge(
                    "fractune_staged_phase_margin_degrees",
                    "Phase margin of the staged design",
                ),
                |r| finite(r.retune.staged_pm_deg),
            ),
            (
                gauge(
                    "fractune_staged_gain_margin_decibels",
                    "Gain margin of the staged design (+Inf: no phase crossover limits it)",
                ),
                |r| {
                    (!r.retune.staged_gm_db.is_nan()).then_some(Value::Level(r.retune.staged_gm_db))
                },
            ),
            (
                gauge("fractune_drive_connected", "1 while the drive link is up"),
                |r| Some(Value::Level(flag(r.drive.connected != 0))),
            ),
            (
                gauge(
                    "fractune_drive_emcy_code",
                    "The drive's last CiA 301 EMCY error code (0: none)",
                ),
                |r| Some(Value::Level(f64::from(r.drive.emcy))),
            ),
            (
                gauge(
                    "fractune_retune_last_duration_seconds",
                    "How long the last retune took, from its request to its stage or failure",
                ),
                |r| finite(r.retune.last_retune_s),
            ),
            (
                gauge(
                    "fractune_stream_following",
                    "1 while the axis follows a setpoint stream (0: idle or stopped, holding)",
                ),
                |r| Some(Value::Level(flag(r.stream.state == 1))),
            ),
            (
                gauge(
                    "fractune_stream_tracking_mse",
                    "Mean squared tracking error since the setpoint stream started",
                ),
                |r| finite(r.stream.mse),
            ),
            (
                gauge(
                    "fractune_arm_task_mse_x",
                    "An arm joint: the gripper's mean squared x error since the arm's stream started (m²)",
                ),
                |r| finite(r.stream.task_mse_x),
            ),
            (
                gauge(
                    "fractune_arm_task_mse_y",
                    "An arm joint: the gripper's mean squared y error since the arm's stream started (m²)",
                ),
                |r| finite(r.stream.task_mse_y),
            ),
        ];
        for (f, get) in &gauges {
            encode_family(&mut enc, f, &per_axis(get))?;
        }
        // Enumerations as one gauge per state (1 for the current one), the
        // usual form for alerting on a state.
        let mode_samples: Vec<_> = axes
            .iter()
            .flat_map(|a| {
                Mode::ALL.iter().map(move |&m| {
                    (
                        vec![("axis", a.name.as_str()), ("mode", m.name())],
                        Value::Level(flag(a.status.mode() == Some(m))),
                    )
                })
            })
            .collect();
        encode_family(
            &mut enc,
            &gauge(
                "fractune_axis_mode",
                "The loop's mode: 1 for the current one",
            ),
            &mode_samples,
        )?;
        let retune_samples: Vec<_> = axes
            .iter()
            .flat_map(|a| {
                RetuneState::ALL.iter().map(move |&s| {
                    (
                        vec![("axis", a.name.as_str()), ("state", s.name())],
                        Value::Level(flag(a.status.retune() == Some(s))),
                    )
                })
            })
            .collect();
        encode_family(
            &mut enc,
            &gauge(
                "fractune_retune_state",
                "Where the axis's retune stands: 1 for the current state",
            ),
            &retune_samples,
        )?;
        // The loop's own histogram, read live.
        let mut m = enc.encode_descriptor(
            "fractune_loop_period_error",
            "|period - nominal| of each loop tick",
            Some(&Unit::Seconds),
            MetricType::Histogram,
        )?;
        for a in &axes {
            let s = a.period.snapshot();
            let cumulative = s.cumulative_below_us(&PERIOD_BUCKETS_US);
            let count = s.count();
            let mut previous = 0;
            let mut buckets: Vec<(f64, u64)> = PERIOD_BUCKETS_US
                .iter()
                .zip(&cumulative)
                .map(|(&le, &c)| {
                    let b = (le as f64 / 1e6, c - previous);
                    previous = c;
                    b
                })
                .collect();
            buckets.push((f64::INFINITY, count - previous));
            let labels = [("axis", a.name.as_str())];
            m.encode_family(&labels)?.encode_histogram::<NoLabelSet>(
                s.sum_ns as f64 * 1e-9,
                count,
                &buckets,
                None,
            )?;
        }
        Ok(())
    }
}
