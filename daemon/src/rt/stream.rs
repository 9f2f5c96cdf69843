//! A setpoint trajectory streamed by a local client over iceoryx2
//! (`{prefix}/{axis}/setpoints`, [`crate::ipc::SetpointSample`]): each tick
//! the loop takes the newest sample that is due. Every sample is judged by
//! rule, and counted:
//!
//! | sample | rule |
//! |---|---|
//! | `seq` beyond the last + 1 | the gap is counted `lost`; it is used |
//! | `seq` 1 | a new stream: numbering starts afresh |
//! | `seq` not above the last, or due before the last one taken | `out_of_order`, dropped |
//! | not finite, or outside `[setpoint_min, setpoint_max]` | `out_of_range`, dropped |
//! | due more than one period before it arrived | `late`; used at once unless a newer one is due |
//! | due while an experiment owns the output | `held`: not used (the experiment's operating point stays) |
//! | more than [`PENDING`] not yet due | the newest waits in the middleware; none is dropped |
//!
//! A stream from which nothing is due for `timeout` after its last sample
//! is `stopped`: the axis holds the last setpoint, and status says so. The
//! rate limit (`setpoint_rate_per_s`) applies downstream, in the loop's ramp,
//! as to `ctl setpoint`. Nothing here allocates, locks or does I/O: samples
//! are copied into a fixed array.

use crate::ipc::SetpointSample;
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};

/// Samples not yet due that the loop holds (at 1 kHz, 64 ms of lead).
pub const PENDING: usize = 64;

/// Where a stream stands, as the status reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StreamState {
    /// No sample ever received.
    Idle = 0,
    /// Samples arrive and are taken.
    Following = 1,
    /// Nothing due for the timeout: the last setpoint is held.
    Stopped = 2,
}

impl StreamState {
    /// Its wire value.
    pub fn wire(self) -> u32 {
        self as u32
    }
    /// The state of a wire value.
    pub fn from_wire(v: u32) -> Option<Self> {
        [Self::Idle, Self::Following, Self::Stopped]
            .into_iter()
            .find(|s| s.wire() == v)
    }
    /// Its name in status output.
    pub fn name(self) -> &'static str {
        match self {
            Self::Idle => "idle",
            Self::Following => "following",
            Self::Stopped => "stopped",
        }
    }
}

/// The stream's counters in atomics: the loop writes, status reads.
#[derive(Debug, Default)]
pub struct StreamShared {
    /// Samples received.
    pub received: AtomicU64,
    /// Samples taken as the setpoint.
    pub applied: AtomicU64,
    /// Samples that arrived more than a period after they were due.
    pub late: AtomicU64,
    /// Samples missing from the numbering.
    pub lost: AtomicU64,
    /// Samples dropped as out of order (or repeated).
    pub out_of_order: AtomicU64,
    /// Samples dropped as not finite or outside the setpoint range.
    pub out_of_range: AtomicU64,
    /// Samples due while an experiment owned the output (not used).
    pub held: AtomicU64,
    /// A [`StreamState`].
    pub state: AtomicU32,
    /// Σ e² over the ticks since the stream's first sample was taken (f64 bits).
    pub sq_error: AtomicU64,
    /// Ticks in that sum.
    pub error_ticks: AtomicU64,
    /// Largest |e| over them (f64 bits).
    pub max_error: AtomicU64,
    /// The arm's task-space tracking since its stream started, for an arm
    /// joint: mean squared x and y error of the gripper (f64 bits) and the
    /// samples they cover. Written by the supervisor's coupling watch (both
    /// joints at one instant, every cycle), never by the loop.
    pub task_mse_x: AtomicU64,
    /// See `task_mse_x`.
    pub task_mse_y: AtomicU64,
    /// Samples of `task_mse_x` / `task_mse_y` (0: none).
    pub task_samples: AtomicU64,
}

impl StreamShared {
    /// The mean squared tracking error since the stream started (NaN before).
    pub fn mse(&self) -> f64 {
        let n = self.error_ticks.load(Ordering::Relaxed);
        if n == 0 {
            return f64::NAN;
        }
        f64::from_bits(self.sq_error.load(Ordering::Relaxed)) / n as f64
    }
    /// The stream's state.
    pub fn state(&self) -> StreamState {
        StreamState::from_wire(self.state.load(Ordering::Relaxed)).unwrap_or(StreamState::Idle)
    }
    fn count(counter: &AtomicU64, n: u64) {
        counter.fetch_add(n, Ordering::Relaxed);
    }
}

/// The loop's end of a stream: validation, the pending samples, the choice.
#[derive(Debug)]
pub struct SetpointStream {
    pending: [SetpointSample; PENDING],
    len: usize,
    last_seq: u64,
    /// Due time of the last sample accepted (ns, CLOCK_MONOTONIC).
    last_due: u64,
    /// When the last sample was taken (ns): a late one counts from then.
    last_taken: u64,
    range: [f64; 2],
    period_ns: u64,
    timeout_ns: u64,
    state: StreamState,
    sq_error: f64,
    max_error: f64,
    error_ticks: u64,
}

impl SetpointStream {
    /// A stream for an axis accepting `range`, ticking every `period_ns`,
    /// stopped after `timeout_ns` with nothing due.
    pub fn new(range: [f64; 2], period_ns: u64, timeout_ns: u64) -> Self {
        SetpointStream {
            pending: [SetpointSample::default(); PENDING],
            len: 0,
            last_seq: 0,
            last_due: 0,
            last_taken: 0,
            range,
            period_ns,
            timeout_ns,
            state: StreamState::Idle,
            sq_error: 0.0,
            max_error: 0.0,
            error_ticks: 0,
        }
    }

    /// Whether another sample fits (else it waits in the middleware).
    pub fn has_room(&self) -> bool {
        self.len < PENDING
    }

    /// Judges one received sample at time `now` (ns).
    pub fn offer(&mut self, s: SetpointSample, now: u64, c: &StreamShared) {
        StreamShared::count(&c.received, 1);
        if s.seq == 1 && self.last_seq != 0 {
            // A new stream (a client restarted): numbering and times start afresh.
            self.last_seq = 0;
            self.last_due = 0;
            self.len = 0;
        }
        if s.seq <= self.last_seq {
            StreamShared::count(&c.out_of_order, 1);
            return;
        }
        if s.seq > self.last_seq + 1 {
            StreamShared::count(&c.lost, s.seq - self.last_seq - 1);
        }
        self.last_seq = s.seq;
        if s.time_ns < self.last_due {
            StreamShared::count(&c.out_of_order, 1);
            return;
        }
        if !(s.value.is_finite() && s.value >= self.range[0] && s.value <= self.range[1]) {
            StreamShared::count(&c.out_of_range, 1);
            return;
        }
        if s.time_ns.saturating_add(self.period_ns) < now {
            StreamShared::count(&c.late, 1);
        }
        self.last_due = s.time_ns;
        if self.len < PENDING {
            self.pending[self.len] = s;
            self.len += 1;
        }
    }

    /// The setpoint this tick at `now`, if a sample is due: the newest due
    /// one (older due ones are superseded). While `hold` (an experiment owns
    /// the output) due samples are counted held and not used.
    pub fn due(&mut self, now: u64, hold: bool, c: &StreamShared) -> Option<f64> {
        let n = self.pending[..self.len]
            .iter()
            .take_while(|s| s.time_ns <= now)
            .count();
        let taken = n.checked_sub(1).map(|i| self.pending[i].value);
        if n > 0 {
            self.pending.copy_within(n..self.len, 0);
            self.len -= n;
        }
        let taken = match taken {
            Some(_) if hold => {
                StreamShared::count(&c.held, n as u64);
                None
            }
            Some(v) => {
                StreamShared::count(&c.applied, 1);
                if self.state != StreamState::Following {
                    // A stream (re)starts: its tracking error is counted afresh.
                    self.sq_error = 0.0;
                    self.max_error = 0.0;
                    self.error_ticks = 0;
                }
                self.state = StreamState::Following;
                self.last_taken = now;
                Some(v)
            }
            None => None,
        };
        if self.state == StreamState::Following
            && self.len == 0
            && now
                > self
                    .last_due
                    .max(self.last_taken)
                    .saturating_add(self.timeout_ns)
        {
            self.state = StreamState::Stopped;
        }
        c.state.store(self.state.wire(), Ordering::Relaxed);
        taken
    }

    /// Records the tick's tracking error `e` while the stream is followed.
    pub fn track(&mut self, e: f64, c: &StreamShared) {
        if self.state != StreamState::Following || !e.is_finite() {
            return;
        }
        self.sq_error += e * e;
        self.max_error = self.max_error.max(e.abs());
        self.error_ticks += 1;
        c.sq_error.store(self.sq_error.to_bits(), Ordering::Relaxed);
        c.max_error
            .store(self.max_error.to_bits(), Ordering::Relaxed);
        c.error_ticks.store(self.error_ticks, Ordering::Relaxed);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn sample(seq: u64, t_ms: u64, value: f64) -> SetpointSample {
        SetpointSample {
            time_ns: t_ms * MS,
            seq,
            value,
        }
    }

    fn stream() -> (SetpointStream, StreamShared) {
        (
            SetpointStream::new([-1.0, 1.0], MS, 100 * MS),
            StreamShared::default(),
        )
    }

    #[test]
    fn the_newest_due_sample_is_taken_and_later_ones_wait() {
        let (mut s, c) = stream();
        for k in 1..=5 {
            s.offer(sample(k, 10 + k, k as f64 / 8.0), 10 * MS, &c);
        }
        assert_eq!(s.due(10 * MS, false, &c), None, "none due yet");
        assert_eq!(
            s.due(13 * MS, false, &c),
            Some(3.0 / 8.0),
            "11, 12, 13 due: 13 wins"
        );
        assert_eq!(s.due(14 * MS, false, &c), Some(4.0 / 8.0));
        assert_eq!(c.applied.load(Ordering::Relaxed), 2);
        assert_eq!(c.state(), StreamState::Following);
        for k in [c.late, c.lost, c.out_of_order, c.out_of_range] {
            assert_eq!(k.load(Ordering::Relaxed), 0);
        }
    }

    #[test]
    fn lost_late_out_of_order_and_out_of_range_are_counted_by_rule() {
        let (mut s, c) = stream();
        s.offer(sample(1, 10, 0.1), 5 * MS, &c);
        s.offer(sample(4, 11, 0.2), 5 * MS, &c); // 2 and 3 lost
        s.offer(sample(3, 12, 0.3), 5 * MS, &c); // out of order
        s.offer(sample(5, 13, 7.0), 5 * MS, &c); // out of range
        s.offer(sample(6, 14, f64::NAN), 5 * MS, &c); // not finite
        s.offer(sample(7, 2, 0.4), 20 * MS, &c); // due before the last taken
        s.offer(sample(8, 15, 0.5), 20 * MS, &c); // late by 5 ms: still used
        assert_eq!(c.lost.load(Ordering::Relaxed), 2);
        assert_eq!(c.out_of_order.load(Ordering::Relaxed), 2);
        assert_eq!(c.out_of_range.load(Ordering::Relaxed), 2);
        assert_eq!(c.late.load(Ordering::Relaxed), 1);
        assert_eq!(c.received.load(Ordering::Relaxed), 7);
        assert_eq!(s.due(20 * MS, false, &c), Some(0.5));
    }

    #[test]
    fn a_stream_that_stops_is_stopped_after_its_timeout_and_a_new_one_restarts() {
        let (mut s, c) = stream();
        s.offer(sample(1, 10, 0.5), 0, &c);
        assert_eq!(s.due(10 * MS, false, &c), Some(0.5));
        assert_eq!(s.due(100 * MS, false, &c), None);
        assert_eq!(c.state(), StreamState::Following, "within the timeout");
        assert_eq!(s.due(111 * MS, false, &c), None);
        assert_eq!(c.state(), StreamState::Stopped);
        // A client restarted: seq 1 again, at an earlier time than before.
        s.offer(sample(1, 5, 0.2), 120 * MS, &c);
        assert_eq!(c.out_of_order.load(Ordering::Relaxed), 0);
        assert_eq!(s.due(120 * MS, false, &c), Some(0.2));
        assert_eq!(c.state(), StreamState::Following);
    }

    #[test]
    fn samples_due_during_an_experiment_are_held_not_used() {
        let (mut s, c) = stream();
        for k in 1..=3 {
            s.offer(sample(k, k, 0.1), 0, &c);
        }
        assert_eq!(s.due(3 * MS, true, &c), None);
        assert_eq!(c.held.load(Ordering::Relaxed), 3);
        assert_eq!(c.applied.load(Ordering::Relaxed), 0);
    }

    #[test]
    fn the_tracking_error_is_summed_while_following() {
        let (mut s, c) = stream();
        s.track(1.0, &c);
        assert!(c.mse().is_nan(), "not following yet");
        s.offer(sample(1, 1, 0.0), 0, &c);
        s.due(MS, false, &c);
        s.track(0.1, &c);
        s.track(-0.3, &c);
        assert!((c.mse() - 0.05).abs() < 1e-15);
        assert_eq!(f64::from_bits(c.max_error.load(Ordering::Relaxed)), 0.3);
    }
}
