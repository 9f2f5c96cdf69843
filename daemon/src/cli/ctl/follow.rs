//! `ctl follow AXIS[,AXIS…] FILE.csv`: streams a setpoint trajectory to one
//! or more axes over their iceoryx2 setpoint services, every axis's samples
//! stamped from one start time (so axes started together start on the same
//! tick), each published `--lead-ms` before it is due; then prints what each
//! loop made of it (the stream counters and the tracking error).

use super::status_view::StatusView;
use super::{check_name, request};
use crate::inputs::{Limit, read_text};
use crate::ipc::{self, SetpointSample, control::Kind};
use crate::rt::clock;
use anyhow::{Result, anyhow, bail};
use clap::Args;
use serde_json::json;
use std::path::PathBuf;

/// `ctl follow`.
#[derive(Debug, Args)]
pub struct FollowArgs {
    /// Axis name, or several separated by commas (one CSV column each).
    pub axes: String,
    /// The trajectory: `t,setpoint` rows (t in seconds from the start), or
    /// `t` and one column per axis. A header line is optional; one naming
    /// the axes maps its columns by name.
    pub file: PathBuf,
    /// Publish each sample this long before it is due (ms).
    #[arg(long, default_value_t = 50.0, value_parser = super::super::parse_finite)]
    pub lead_ms: f64,
    /// The two axes are joints 1 and 2 of the multilink paper's arm: also
    /// report the task-space tracking (x, y MSE of the gripper, eq. 3) over
    /// the trajectory, from both joints' telemetry.
    #[arg(long)]
    pub arm: bool,
    /// With `--arm`: write the run's task-space trace to this CSV (`t,x_ref,
    /// y_ref,x,y,joint1_ref,joint1,joint2_ref,joint2`: s from the start, m,
    /// rad; one row per paired tick), for `fractune optimize arm-report`.
    #[arg(long, requires = "arm")]
    pub trace: Option<PathBuf>,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// A trajectory: times (s from the start) and one column of setpoints per axis.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    /// Times (s), non-decreasing from ≥ 0.
    pub t: Vec<f64>,
    /// `columns[a][k]`: axis `a`'s setpoint at `t[k]`.
    pub columns: Vec<Vec<f64>>,
}

/// Parses a trajectory for `axes` (see [`FollowArgs::file`]); errors name
/// the file and line.
pub fn parse_trajectory(text: &str, source: &str, axes: &[String]) -> Result<Trajectory> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut rows = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'))
        .peekable();
    let want = axes.len() + 1;
    // Column of each axis: by header name, else in order.
    let mut order: Vec<usize> = (1..want).collect();
    if let Some(&(line, first)) = rows.peek() {
        let cells: Vec<&str> = first
            .split(',')
            .map(|c| c.trim().trim_matches('"'))
            .collect();
        if cells.iter().any(|c| c.parse::<f64>().is_err()) {
            rows.next();
            if cells.len() != want {
                bail!(
                    "{source}:{line}: header `{first}` has {} columns; {} axis(es) need {want} (t and one per axis)",
                    cells.len(),
                    axes.len()
                );
            }
            let named: Option<Vec<usize>> = axes
                .iter()
                .map(|a| cells.iter().position(|c| c == a))
                .collect();
            if let Some(named) = named {
                order = named;
            } else if axes.len() > 1 {
                bail!(
                    "{source}:{line}: header `{first}` does not name the axes {}: name them, or give no header (columns then in the order of the axes)",
                    axes.join(", ")
                );
            }
        }
    }
    let mut t = Vec::new();
    let mut columns = vec![Vec::new(); axes.len()];
    for (line, row) in rows {
        let cells: Vec<&str> = row.split(',').map(str::trim).collect();
        if cells.len() != want {
            bail!(
                "{source}:{line}: {} columns; expected {want} (t and one per axis)",
                cells.len()
            );
        }
        let value = |i: usize, what: &str| -> Result<f64> {
            let v: f64 = cells[i]
                .parse()
                .map_err(|_| anyhow!("{source}:{line}: {what} `{}` is not a number", cells[i]))?;
            if !v.is_finite() {
                bail!("{source}:{line}: {what} {v} is not finite");
            }
            Ok(v)
        };
        let ti = value(0, "t")?;
        if ti < 0.0 {
            bail!("{source}:{line}: t {ti} is negative (times count from the start)");
        }
        if t.last().is_some_and(|&last| ti < last) {
            bail!(
                "{source}:{line}: t {ti} goes back in time (the row before is at {})",
                t.last().copied().unwrap_or(0.0)
            );
        }
        if ti > 86_400.0 {
            bail!("{source}:{line}: t {ti} s is beyond a day");
        }
        t.push(ti);
        for (a, &col) in order.iter().enumerate() {
            columns[a].push(value(col, &format!("the setpoint of `{}`", axes[a]))?);
        }
    }
    if t.is_empty() {
        bail!("{source}: no samples");
    }
    Ok(Trajectory { t, columns })
}

type Publisher =
    iceoryx2::port::publisher::Publisher<iceoryx2::prelude::ipc::Service, SetpointSample, ()>;

pub(super) fn follow(prefix: &str, f: &FollowArgs) -> Result<()> {
    let axes: Vec<String> = f.axes.split(',').map(|a| a.trim().to_string()).collect();
    for a in &axes {
        check_name(a)?;
    }
    if let Some(d) = axes
        .iter()
        .enumerate()
        .find_map(|(i, a)| axes[..i].contains(a).then_some(a))
    {
        bail!("axis `{d}` is named twice");
    }
    if !(f.lead_ms.is_finite() && (0.0..=10_000.0).contains(&f.lead_ms)) {
        bail!("--lead-ms {} must be in [0, 10000]", f.lead_ms);
    }
    let source = f.file.display().to_string();
    let trajectory = parse_trajectory(&read_text(&f.file, Limit::Record)?, &source, &axes)?;
    // Each axis exists and its daemon answers (an unknown axis is one line).
    for a in &axes {
        request(prefix, Kind::Status, a, 0.0)?;
    }
    let node = ipc::node(&format!("fractune-follow-{}", std::process::id()))?;
    let mut services = Vec::new();
    let mut publishers: Vec<Publisher> = Vec::new();
    for a in &axes {
        let service = ipc::setpoints(&node, prefix, a)?;
        let publisher = service.publisher_builder().create().map_err(|e| {
            anyhow!(
                "setpoint publisher of `{a}`: {e:?} (at most {} at once)",
                ipc::SETPOINT_PUBLISHERS
            )
        })?;
        services.push(service);
        publishers.push(publisher);
    }
    if f.arm && axes.len() != 2 {
        bail!("--arm needs two axes: joint 1's and joint 2's");
    }
    // Telemetry is kept only for `--arm`'s task-space figures (it grows
    // with the trajectory).
    let mut recorders = Vec::new();
    if f.arm {
        for a in &axes {
            recorders.push(Recorder::new(&node, prefix, a)?);
        }
    }
    let before: Vec<StatusView> = axes
        .iter()
        .map(|a| Ok(StatusView::of(a, &request(prefix, Kind::Status, a, 0.0)?)))
        .collect::<Result<_>>()?;
    let lead_ns = (f.lead_ms * 1e6) as u64;
    let start_ns = clock::now_ns() + lead_ns.max(20_000_000);
    for (k, &t) in trajectory.t.iter().enumerate() {
        let due = start_ns + (t * 1e9).round() as u64;
        clock::sleep_until(due.saturating_sub(lead_ns));
        for (a, publisher) in publishers.iter().enumerate() {
            let sample = SetpointSample {
                time_ns: due,
                seq: k as u64 + 1,
                value: trajectory.columns[a][k],
            };
            publisher
                .send_copy(sample)
                .map_err(|e| anyhow!("sending to `{}`: {e:?}", axes[a]))?;
        }
        for r in &mut recorders {
            r.drain()?;
        }
    }
    // Every sample is sent: wait for each loop to take the last and call
    // the stream stopped (its stream_timeout_ms), at most 10 s.
    let last_due = start_ns + (trajectory.t.last().copied().unwrap_or(0.0) * 1e9).round() as u64;
    let mut views = Vec::new();
    for a in &axes {
        let give_up = clock::now_ns() + 10_000_000_000;
        loop {
            for r in &mut recorders {
                r.drain()?;
            }
            let v = StatusView::of(a, &request(prefix, Kind::Status, a, 0.0)?);
            if (v.stream.state != "following" && clock::now_ns() > last_due)
                || clock::now_ns() > give_up
            {
                views.push(v);
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
    }
    let duration_s = trajectory.t.last().copied().unwrap_or(0.0);
    // The daemon counts since its start: this run's is the difference.
    let counts: Vec<_> = views
        .iter()
        .zip(&before)
        .map(|(v, b)| v.stream.since(&b.stream))
        .collect();
    let task = if f.arm {
        let (task, rows) = task_space(&recorders, start_ns, last_due)?;
        if let Some(path) = &f.trace {
            write_trace(path, &rows)?;
        }
        Some(task)
    } else {
        None
    };
    if f.json {
        let out: Vec<_> = views
            .iter()
            .zip(&counts)
            .map(|(v, c)| {
                json!({"axis": v.axis, "sent": trajectory.t.len(), "setpoint": v.setpoint,
                            "measurement": v.measurement, "stream": c, "state": v.stream.state})
            })
            .collect();
        println!(
            "{}",
            json!({"prefix": prefix, "samples": trajectory.t.len(), "duration_s": duration_s,
                   "axes": out, "task_space": task})
        );
    } else {
        for (v, c) in views.iter().zip(&counts) {
            println!(
                "{}: {} samples over {duration_s:.3} s sent; {} taken, {} late, {} lost, {} out of order, {} out of range, {} held; tracking rms {:.4e}, max {:.4e}; {}",
                v.axis,
                trajectory.t.len(),
                c.applied,
                c.late,
                c.lost,
                c.out_of_order,
                c.out_of_range,
                c.held,
                c.mse.map_or(f64::NAN, f64::sqrt),
                c.max_error.unwrap_or(f64::NAN),
                v.stream.state
            );
        }
        if let Some(t) = &task {
            println!(
                "task space over {} paired ticks: MSE x {:.4e} m², y {:.4e} m², max |error| {:.4e} m",
                t.ticks, t.mse_x, t.mse_y, t.max_error_m
            );
        }
    }
    drop(publishers);
    drop(services);
    Ok(())
}

/// One axis's telemetry over the run: `(time_ns, setpoint, measurement)`.
struct Recorder {
    subscriber:
        iceoryx2::port::subscriber::Subscriber<iceoryx2::prelude::ipc::Service, ipc::Telemetry, ()>,
    _service: iceoryx2::service::port_factory::publish_subscribe::PortFactory<
        iceoryx2::prelude::ipc::Service,
        ipc::Telemetry,
        (),
    >,
    samples: Vec<(u64, f64, f64)>,
}

impl Recorder {
    fn new(
        node: &iceoryx2::node::Node<iceoryx2::prelude::ipc::Service>,
        prefix: &str,
        axis: &str,
    ) -> Result<Self> {
        let service = ipc::telemetry(node, prefix, axis)?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(ipc::TELEMETRY_BUFFER)
            .create()
            .map_err(|e| anyhow!("telemetry subscriber of `{axis}`: {e:?}"))?;
        Ok(Recorder {
            subscriber,
            _service: service,
            samples: Vec::new(),
        })
    }

    fn drain(&mut self) -> Result<()> {
        while let Some(s) = self
            .subscriber
            .receive()
            .map_err(|e| anyhow!("telemetry: {e:?}"))?
        {
            self.samples.push((s.time_ns, s.setpoint, s.measurement));
        }
        Ok(())
    }
}

/// Task-space tracking of the paper's arm over `[from_ns, to_ns]`.
#[derive(Debug, Clone, serde::Serialize)]
pub struct TaskSpace {
    /// Mean squared x error of the gripper (m²).
    pub mse_x: f64,
    /// Mean squared y error (m²).
    pub mse_y: f64,
    /// Largest |error| (m).
    pub max_error_m: f64,
    /// Ticks of joint 1 paired with joint 2's nearest.
    pub ticks: usize,
}

/// Pairs each joint-1 tick with joint 2's nearest in time and compares the
/// gripper at the measured angles with the gripper at the setpoints (eq. 3);
/// also returns the paired trace.
fn task_space(
    recorders: &[Recorder],
    from_ns: u64,
    to_ns: u64,
) -> Result<(TaskSpace, Vec<TraceRow>)> {
    let p = fractune_drivers::sim::arm::ArmParameters::default();
    let (one, two) = (&recorders[0].samples, &recorders[1].samples);
    let (mut sx, mut sy, mut worst, mut n) = (0.0, 0.0, 0.0f64, 0usize);
    let mut rows = Vec::with_capacity(one.len());
    let mut j = 0;
    for &(t, sp1, y1) in one.iter().filter(|s| s.0 >= from_ns && s.0 <= to_ns) {
        while j + 1 < two.len() && two[j + 1].0.abs_diff(t) <= two[j].0.abs_diff(t) {
            j += 1;
        }
        let Some(&(t2, sp2, y2)) = two.get(j) else {
            break;
        };
        if t2.abs_diff(t) > 5_000_000 {
            continue;
        }
        let e = crate::cli::robot::task_error(&p, [sp1, sp2], [y1, y2]);
        rows.push(TraceRow {
            t: (t - from_ns) as f64 * 1e-9,
            reference: p.forward([sp1, sp2]),
            at: p.forward([y1, y2]),
            joints: [[sp1, y1], [sp2, y2]],
        });
        sx += e[0] * e[0];
        sy += e[1] * e[1];
        worst = worst.max(e[0].hypot(e[1]));
        n += 1;
    }
    if n == 0 {
        bail!("no telemetry of both joints over the trajectory: is the daemon publishing it?");
    }
    Ok((
        TaskSpace {
            mse_x: sx / n as f64,
            mse_y: sy / n as f64,
            max_error_m: worst,
            ticks: n,
        },
        rows,
    ))
}

/// One paired tick of the arm's run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TraceRow {
    /// Seconds from the trajectory's start.
    pub t: f64,
    /// The gripper at the setpoints (m).
    pub reference: [f64; 2],
    /// The gripper at the measured angles (m).
    pub at: [f64; 2],
    /// `[setpoint, measurement]` of joints 1 and 2 (rad).
    pub joints: [[f64; 2]; 2],
}

/// The header of a trace CSV.
pub const TRACE_HEADER: &str = "t,x_ref,y_ref,x,y,joint1_ref,joint1,joint2_ref,joint2";

fn write_trace(path: &std::path::Path, rows: &[TraceRow]) -> Result<()> {
    use std::fmt::Write as _;
    let mut text = String::with_capacity(rows.len() * 160);
    text.push_str(TRACE_HEADER);
    text.push('\n');
    for r in rows {
        // Full precision: the figures recomputed from the file are the run's.
        let _ = writeln!(
            text,
            "{},{},{},{},{},{},{},{},{}",
            r.t,
            r.reference[0],
            r.reference[1],
            r.at[0],
            r.at[1],
            r.joints[0][0],
            r.joints[0][1],
            r.joints[1][0],
            r.joints[1][1]
        );
    }
    std::fs::write(path, text)
        .map_err(|e| anyhow!("cannot write the trace {}: {e}", path.display()))
}

/// Reads a trace CSV written by `--trace`; errors name the file and line.
pub fn parse_trace(text: &str, source: &str) -> Result<Vec<TraceRow>> {
    let mut rows = Vec::new();
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty());
    match lines.next() {
        Some((_, h)) if h == TRACE_HEADER => {}
        Some((line, h)) => bail!(
            "{source}:{line}: header `{h}` is not a trace's (`{TRACE_HEADER}`, written by `ctl follow --arm --trace`)"
        ),
        None => bail!("{source}: empty"),
    }
    for (line, row) in lines {
        let cells: Vec<&str> = row.split(',').map(str::trim).collect();
        if cells.len() != 9 {
            bail!("{source}:{line}: {} columns; a trace has 9", cells.len());
        }
        let mut v = [0.0; 9];
        for (i, c) in cells.iter().enumerate() {
            v[i] = c
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| {
                    anyhow!(
                        "{source}:{line}: column {} `{c}` is not a finite number",
                        i + 1
                    )
                })?;
        }
        if rows.last().is_some_and(|r: &TraceRow| v[0] < r.t) {
            bail!("{source}:{line}: t {} goes back in time", v[0]);
        }
        rows.push(TraceRow {
            t: v[0],
            reference: [v[1], v[2]],
            at: [v[3], v[4]],
            joints: [[v[5], v[6]], [v[7], v[8]]],
        });
    }
    if rows.is_empty() {
        bail!("{source}: no rows");
    }
    Ok(rows)
}

impl TaskSpace {
    /// The figures of a trace (as `ctl follow` computes them over the run).
    pub fn of(rows: &[TraceRow]) -> TaskSpace {
        let (mut sx, mut sy, mut worst) = (0.0, 0.0, 0.0f64);
        for r in rows {
            let (ex, ey) = (r.at[0] - r.reference[0], r.at[1] - r.reference[1]);
            sx += ex * ex;
            sy += ey * ey;
            worst = worst.max(ex.hypot(ey));
        }
        let n = rows.len().max(1) as f64;
        TaskSpace {
            mse_x: sx / n,
            mse_y: sy / n,
            max_error_m: worst,
            ticks: rows.len(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn axes(names: &[&str]) -> Vec<String> {
        names.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn columns_map_by_header_name_or_by_order() {
        let t = parse_trajectory("t,b,a\n0,1,2\n0.5,3,4\n", "m.csv", &axes(&["a", "b"]))
            .expect("parses");
        assert_eq!(t.t, vec![0.0, 0.5]);
        assert_eq!(t.columns, vec![vec![2.0, 4.0], vec![1.0, 3.0]]);
        let t = parse_trajectory("# move\n0,1,2\n1,3,4\n", "m.csv", &axes(&["a", "b"]))
            .expect("no header");
        assert_eq!(t.columns, vec![vec![1.0, 3.0], vec![2.0, 4.0]]);
        let t = parse_trajectory("t,setpoint\n0,1\n", "m.csv", &axes(&["servo"])).expect("one");
        assert_eq!(t.columns, vec![vec![1.0]]);
    }

    #[test]
    fn bad_rows_are_named_by_file_and_line() {
        let a = axes(&["a", "b"]);
        for (text, want) in [
            ("t,a,b\n0,1\n", "m.csv:2: 2 columns"),
            (
                "t,a,b\n0,1,x\n",
                "m.csv:2: the setpoint of `b` `x` is not a number",
            ),
            (
                "t,a,b\n1,1,1\n0.5,1,1\n",
                "m.csv:3: t 0.5 goes back in time",
            ),
            ("t,a,b\n-1,1,1\n", "m.csv:2: t -1 is negative"),
            (
                "t,a,b\n0,inf,1\n",
                "m.csv:2: the setpoint of `a` inf is not finite",
            ),
            (
                "t,x,y\n0,1,1\n",
                "m.csv:1: header `t,x,y` does not name the axes a, b",
            ),
            ("t,a\n0,1\n", "m.csv:1: header `t,a` has 2 columns"),
            ("t,a,b\n", "m.csv: no samples"),
        ] {
            let e = parse_trajectory(text, "m.csv", &a)
                .expect_err(text)
                .to_string();
            assert!(e.starts_with(want), "{text:?}: {e}");
        }
    }
}
