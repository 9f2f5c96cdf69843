//! The real-time threads that tick the loops: one thread per axis, or one
//! thread ticking several axes of one rate in a fixed order every period
//! (`[daemon] loop_threads = "per-core"`, as LinuxCNC's servo thread and
//! EtherCAT masters run all axes of one period in one cyclic task).
//!
//! Either way a thread's deadlines sit on multiples of the period of
//! CLOCK_MONOTONIC, and each axis keeps its own [`Member`]: its loop state,
//! its IPC ports, its stream, its statistics. In a group, an axis's tick
//! runs after the ticks before it in the order; no axis waits for another's
//! I/O (every drive's `read`/`write` is a process-image access, its link
//! runs on its own thread), so a drive whose link blocks delays nobody. An
//! axis whose own tick ends after the deadline counts the overrun; the
//! deadlines the thread missed are skipped by every axis of the group.

use super::LoopPorts;
use super::axis_loop::AxisLoop;
use super::{AxisShared, LoopReport, Mode, TickFlag, clock, realtime, stream, systemd};
use crate::ipc::Telemetry;
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex, OnceLock};

/// One axis ticked by a loop thread.
pub(super) struct Member {
    lp: AxisLoop,
    shared: Arc<AxisShared>,
    ports: LoopPorts,
    stream: stream::SetpointStream,
    /// Telemetry samples published (numbered consecutively).
    published: u64,
    /// When its last tick started (its own period error is measured on it).
    last_start: Option<u64>,
    /// Its tick ended after the deadline.
    late: bool,
}

impl Member {
    /// The member of `lp`: its ports are made here, on the thread that
    /// ticks it (iceoryx2 ports are `!Send`).
    pub(super) fn new(lp: AxisLoop, shared: Arc<AxisShared>, prefix: &str) -> Self {
        let ports = LoopPorts::of(prefix, &lp.name);
        let stream =
            stream::SetpointStream::new(lp.setpoint_range, lp.period_ns, lp.stream_timeout_ns);
        Member {
            lp,
            shared,
            ports,
            stream,
            published: 0,
            last_start: None,
            late: false,
        }
    }

    /// Tick `k` after `elapsed` periods, due by `deadline`: the stream's
    /// due sample, the loop's tick, its figures published.
    fn tick(&mut self, k: u64, elapsed: u64, deadline: u64) {
        let begun = clock::now_ns();
        if let Some(last) = self.last_start {
            self.lp
                .stats
                .record_period(begun.abs_diff(last + elapsed * self.lp.period_ns));
        }
        self.last_start = Some(begun);
        let shared = &*self.shared;
        if let Some((_, subscriber)) = &self.ports.setpoints {
            // Bounded: at most PENDING copies a tick; the rest waits in
            // the subscriber's buffer (no allocation: samples are copied).
            while self.stream.has_room() {
                match subscriber.receive() {
                    Ok(Some(sample)) => self.stream.offer(*sample, begun, &shared.stream),
                    _ => break,
                }
            }
            let hold = self.lp.mode() == Mode::Experiment;
            if let Some(v) = self.stream.due(begun, hold, &shared.stream) {
                shared.setpoint.store(v.to_bits(), Ordering::Relaxed);
            }
        }
        self.lp.follow_setpoint(shared.setpoint());
        self.lp.tick(k, elapsed, shared);
        self.stream
            .track(self.lp.setpoint - self.lp.measurement, &shared.stream);
        shared.publish(&self.lp);
        self.late = clock::now_ns() > deadline;
    }

    /// After the thread's tick `k`: the next is tick `next` (deadlines in
    /// between skipped); overruns counted, flags and telemetry published.
    fn close(&mut self, k: u64, next: u64) {
        let shared = &*self.shared;
        // Its own tick late: an overrun of this axis. The deadlines the
        // thread missed are skipped by every axis it ticks.
        let skipped = next - k - 1;
        if self.late {
            self.lp.stats.record_overrun(k + 1, skipped);
            shared.overruns.fetch_add(1, Ordering::Relaxed);
        } else {
            self.lp.stats.record_skipped(skipped);
        }
        shared.skipped.fetch_add(skipped, Ordering::Relaxed);
        let flags = TickFlag::Overrun.put(0, self.late);
        let flags = TickFlag::Clamped.put(flags, self.lp.clamped);
        let flags = TickFlag::Validating.put(flags, self.lp.validating());
        shared.flags.store(flags, Ordering::Relaxed);
        self.published += 1;
        if let Some((_, publisher)) = &self.ports.telemetry {
            let lp = &self.lp;
            let sample = Telemetry {
                time_ns: clock::now_ns(),
                seq: self.published,
                setpoint: lp.setpoint,
                measurement: lp.measurement,
                output: lp.output,
                error: lp.setpoint - lp.measurement,
                mode: lp.mode().wire(),
                flags,
                tick: next,
            };
            // A full or absent subscriber never blocks the loop.
            let _ = publisher.send_copy(sample);
        }
    }

    /// Stopping: the drive gets its safe output; the loop's report.
    fn stop(mut self, ticks: u64) -> LoopReport {
        let lp = &mut self.lp;
        lp.safe_stop();
        self.shared
            .output
            .store(lp.output.to_bits(), Ordering::Relaxed);
        self.shared.mode.store(Mode::Safe.wire(), Ordering::Relaxed);
        LoopReport {
            name: lp.name.clone(),
            ticks,
            rate_hz: lp.rate_hz,
            timing: lp.stats.summary(),
            setpoint: lp.setpoint,
            measurement: lp.measurement,
            output: lp.output,
            mean_abs_error_last_s: lp.abs_error.mean(),
        }
    }
}

/// Ticks `members` (one rate) in their order every period, `ticks` times
/// (forever if `None`) or until [`systemd::SHUTDOWN`]; their reports in
/// the same order. `who` names the axes in the thread's warnings.
pub(super) fn run_group(
    who: &str,
    make: impl FnOnce() -> Vec<Member>,
    ticks: Option<u64>,
    rt: realtime::ThreadSettings,
) -> Vec<LoopReport> {
    realtime::apply_to_current_thread(who, rt);
    let mut members = make();
    let Some(period) = members.first().map(|m| m.lp.period_ns) else {
        return Vec::new();
    };
    // Deadlines on multiples of the period of CLOCK_MONOTONIC: the axes of
    // one rate tick in phase whenever they started (the nodes of one CAN
    // bus then share one SYNC round per period, the joints of an arm step
    // together), whichever thread ticks them.
    let start = clock::now_ns().div_ceil(period) * period;
    // `k` is the index of the deadline this tick runs at (tick k runs at
    // `start + k·period`); after an overrun it jumps over the missed ones.
    let mut k = 0u64;
    let mut elapsed = 1u64;
    while ticks.is_none_or(|n| k < n) && !systemd::SHUTDOWN.load(Ordering::Relaxed) {
        let deadline = start + (k + 1) * period;
        for m in &mut members {
            m.tick(k, elapsed, deadline);
        }
        let done = clock::now_ns();
        // The next tick runs at the first deadline still ahead: no
        // back-to-back catch-up ticks after an overrun (see axis_loop).
        let next = if done > deadline {
            (done - start).div_ceil(period).max(k + 1)
        } else {
            k + 1
        };
        for m in &mut members {
            m.close(k, next);
        }
        elapsed = next - k;
        k = next;
        clock::sleep_until(start + k * period);
        for m in &members {
            m.shared.ticks.store(k, Ordering::Relaxed);
        }
    }
    members.into_iter().map(|m| m.stop(k)).collect()
}

/// The supervisor's end of the thread that ticks an axis (alone or in a
/// group): whether it has finished, and the axis's report once it has.
#[derive(Debug)]
pub struct LoopThread {
    group: Arc<GroupJoin>,
    index: usize,
}

#[derive(Debug)]
struct GroupJoin {
    handle: Mutex<Option<std::thread::JoinHandle<Vec<LoopReport>>>>,
    /// The reports once joined (`None`: the thread panicked).
    reports: OnceLock<Option<Vec<LoopReport>>>,
}

impl LoopThread {
    /// The handles of the axes `thread` ticks, in its order.
    pub(super) fn of(thread: std::thread::JoinHandle<Vec<LoopReport>>, axes: usize) -> Vec<Self> {
        let group = Arc::new(GroupJoin {
            handle: Mutex::new(Some(thread)),
            reports: OnceLock::new(),
        });
        (0..axes)
            .map(|index| LoopThread {
                group: Arc::clone(&group),
                index,
            })
            .collect()
    }

    /// Whether the thread has stopped.
    pub fn is_finished(&self) -> bool {
        self.group.reports.get().is_some()
            || self
                .group
                .handle
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner)
                .as_ref()
                .is_none_or(std::thread::JoinHandle::is_finished)
    }

    /// Waits for the thread; this axis's report (`Err`: it panicked).
    pub fn join(self) -> Result<LoopReport, &'static str> {
        let reports = self.group.reports.get_or_init(|| {
            let handle = self
                .group
                .handle
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner)
                .take();
            handle.and_then(|h| h.join().ok())
        });
        reports
            .as_ref()
            .and_then(|r| r.get(self.index).cloned())
            .ok_or("a loop thread panicked")
    }
}
