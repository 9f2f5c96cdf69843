//! The simulated drive as a real peer: a plant stepped on its own clock
//! thread (wall-clock periods, not the client's), whose state lives in
//! atomics that protocol servers (the Modbus service here, the CiA 402 node)
//! read and write. Fault injection (silence, dropped or delayed replies, a
//! drive fault) is part of the state, so every transport sees the same.
//!
//! Modbus register map (0-based addresses, 32-bit values high word first):
//!
//! | table | address | type | content |
//! |---|---|---|---|
//! | input | 0-1 | f32 | measurement y |
//! | input | 2 | u16 | status: bit 0 enabled, bit 3 fault ([`status`]) |
//! | input | 3-4 | u32 | plant time (ms) |
//! | input | 5-6 | i32 | y × 10 000 |
//! | holding | 0-1 | f32 | command u |
//! | holding | 2-3 | i32 | command u × 10 000 (the last written of the two wins) |
//! | coil | 0 | bit | enable (power stage on) |
//!
//! Any other address is answered with exception 2 (illegal data address);
//! a request for another unit id gets no reply (as on a shared RTU bus).

use super::{SimOptions, SimulatedAxis, Window};
use crate::error::{DriverError, Result};
use fractune_tuning::Plant;
use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::time::{Duration, Instant};
use tokio_modbus::prelude::{ExceptionCode, Request, Response, SlaveRequest};

/// Status word bits.
pub mod status {
    /// The power stage is on.
    pub const ENABLED: u16 = 1 << 0;
    /// The drive is in fault.
    pub const FAULT: u16 = 1 << 3;
}

/// Register addresses of the map in the module docs.
pub mod address {
    /// Input registers 0-1: y (f32).
    pub const FEEDBACK_F32: u16 = 0;
    /// Input register 2: status word.
    pub const STATUS: u16 = 2;
    /// Input registers 3-4: plant time (ms, u32).
    pub const TIME_MS: u16 = 3;
    /// Input registers 5-6: y × 10 000 (i32).
    pub const FEEDBACK_I32: u16 = 5;
    /// Holding registers 0-1: u (f32).
    pub const COMMAND_F32: u16 = 0;
    /// Holding registers 2-3: u × 10 000 (i32).
    pub const COMMAND_I32: u16 = 2;
    /// Coil 0: enable.
    pub const ENABLE_COIL: u16 = 0;
}

/// Faults the peer injects, on the plant's clock (seconds since start).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Faults {
    /// No replies at all (and no heartbeat, no PDOs) during `(start, duration)`.
    pub silent: Option<Window>,
    /// The drive is in fault during `(start, duration)`: status bit, EMCY on
    /// CAN, plant input zero.
    pub fault: Option<Window>,
    /// Drop every n-th request unanswered (0: none).
    pub drop_every: u32,
    /// Delay every reply by this much.
    pub delay: Duration,
    /// Stop the CANopen heartbeat from this time on.
    pub heartbeat_stop: Option<f64>,
}

/// The peer's live state, shared by the plant thread and the servers.
#[derive(Debug)]
pub struct PeerState {
    y: AtomicU64,
    u: AtomicU64,
    time_ms: AtomicU32,
    enabled: AtomicBool,
    fault: AtomicBool,
    silent: AtomicBool,
    heartbeat: AtomicBool,
    requests: AtomicU64,
    /// Faults to inject.
    pub faults: Faults,
}

impl PeerState {
    /// A state at rest (disabled) with `faults` to inject.
    pub fn new(faults: Faults) -> Arc<Self> {
        Arc::new(PeerState {
            y: AtomicU64::new(0f64.to_bits()),
            u: AtomicU64::new(0f64.to_bits()),
            time_ms: AtomicU32::new(0),
            enabled: AtomicBool::new(false),
            fault: AtomicBool::new(false),
            silent: AtomicBool::new(false),
            heartbeat: AtomicBool::new(true),
            requests: AtomicU64::new(0),
            faults,
        })
    }
    /// Publishes a measurement (the plant thread does, every period).
    pub fn set_y(&self, y: f64) {
        self.y.store(y.to_bits(), Ordering::Relaxed);
    }
    /// Puts the drive in or out of fault (overridden by a fault window of
    /// [`Faults`] when the plant thread runs one).
    pub fn set_fault(&self, on: bool) {
        self.fault.store(on, Ordering::Relaxed);
    }
    /// The latest measurement.
    pub fn y(&self) -> f64 {
        f64::from_bits(self.y.load(Ordering::Relaxed))
    }
    /// The command the plant receives while enabled.
    pub fn command(&self) -> f64 {
        f64::from_bits(self.u.load(Ordering::Relaxed))
    }
    /// Sets the command.
    pub fn set_command(&self, u: f64) {
        if u.is_finite() {
            self.u.store(u.to_bits(), Ordering::Relaxed);
        }
    }
    /// Whether the power stage is on.
    pub fn enabled(&self) -> bool {
        self.enabled.load(Ordering::Relaxed)
    }
    /// Switches the power stage.
    pub fn set_enabled(&self, on: bool) {
        self.enabled.store(on, Ordering::Relaxed);
    }
    /// Whether the drive is in fault.
    pub fn fault(&self) -> bool {
        self.fault.load(Ordering::Relaxed)
    }
    /// Whether it answers nothing now.
    pub fn silent(&self) -> bool {
        self.silent.load(Ordering::Relaxed)
    }
    /// Whether the CANopen heartbeat is produced now.
    pub fn heartbeat(&self) -> bool {
        self.heartbeat.load(Ordering::Relaxed) && !self.silent()
    }
    /// Plant time (ms).
    pub fn time_ms(&self) -> u32 {
        self.time_ms.load(Ordering::Relaxed)
    }
    /// The status word ([`status`] bits).
    pub fn status_word(&self) -> u16 {
        let mut s = 0;
        if self.enabled() {
            s |= status::ENABLED;
        }
        if self.fault() {
            s |= status::FAULT;
        }
        s
    }
    /// Plays the injected fault windows at plant time `t` (s): fault,
    /// silence, the heartbeat's stop.
    pub fn follow_faults(&self, t: f64) {
        let within = |w: Option<Window>| w.is_some_and(|w| w.contains(t));
        if self.faults.fault.is_some() {
            self.set_fault(within(self.faults.fault));
        }
        if self.faults.silent.is_some() {
            self.silent
                .store(within(self.faults.silent), Ordering::Relaxed);
        }
        self.heartbeat.store(
            self.faults.heartbeat_stop.is_none_or(|s| t < s),
            Ordering::Relaxed,
        );
    }
    /// Publishes the plant time (s).
    pub fn set_time(&self, t: f64) {
        self.time_ms.store((t * 1e3) as u32, Ordering::Relaxed);
    }
    /// Counts a request; whether the injected faults drop it.
    pub fn drops_request(&self) -> bool {
        let n = self.requests.fetch_add(1, Ordering::Relaxed) + 1;
        self.silent()
            || (self.faults.drop_every > 0 && n.is_multiple_of(u64::from(self.faults.drop_every)))
    }
}

/// The plant thread: steps `plant` every `period` of wall-clock time with
/// the command (zero while disabled or in fault); stops when dropped.
#[derive(Debug)]
pub struct PlantThread {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Drop for PlantThread {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl PlantThread {
    /// Starts stepping `plant` into `state`.
    pub fn spawn(
        plant: &Plant,
        period: Duration,
        options: SimOptions,
        state: Arc<PeerState>,
    ) -> Result<Self> {
        let mut axis = SimulatedAxis::new(plant, period.as_secs_f64(), options)?;
        let stop = Arc::new(AtomicBool::new(false));
        let halt = Arc::clone(&stop);
        let thread = std::thread::Builder::new()
            .name("sim-plant".into())
            .spawn(move || {
                let start = Instant::now();
                let mut next = start;
                while !halt.load(Ordering::Relaxed) {
                    let t = axis.time();
                    state.follow_faults(t);
                    state.set_y(axis.measure());
                    state.set_time(t);
                    let u = if state.enabled() && !state.fault() {
                        state.command()
                    } else {
                        0.0
                    };
                    axis.apply(u);
                    next += period;
                    let now = Instant::now();
                    if next > now {
                        std::thread::sleep(next - now);
                    } else if now - next > period * 100 {
                        // Far behind (the machine stalled): resume from now, do not race.
                        next = now;
                    }
                }
            })
            .map_err(|e| DriverError::Config {
                what: "simulated plant thread".into(),
                reason: e.to_string(),
            })?;
        Ok(PlantThread {
            stop,
            thread: Some(thread),
        })
    }
}

/// The Modbus server side of a simulated drive (one per connection; clones
/// share the state).
#[derive(Debug, Clone)]
pub struct ModbusPeer {
    state: Arc<PeerState>,
    unit_id: u8,
    holding_i32: Arc<AtomicU32>,
    /// The other units on the same server or bus (an arm's joints).
    also: Arc<Vec<ModbusPeer>>,
}

impl ModbusPeer {
    /// A peer answering for `unit_id`.
    pub fn new(state: Arc<PeerState>, unit_id: u8) -> Self {
        ModbusPeer {
            state,
            unit_id,
            holding_i32: Arc::new(AtomicU32::new(0)),
            also: Arc::new(Vec::new()),
        }
    }

    /// One server for several units (each `(state, unit id)`, ids
    /// distinct): each request is answered by the unit it names, as
    /// several drives on one RTU bus or behind one gateway. `None` when
    /// `units` is empty or two share an id.
    pub fn units(units: Vec<(Arc<PeerState>, u8)>) -> Option<Self> {
        let mut peers: Vec<ModbusPeer> = units
            .into_iter()
            .map(|(state, unit)| ModbusPeer::new(state, unit))
            .collect();
        let mut ids: Vec<u8> = peers.iter().map(|p| p.unit_id).collect();
        ids.sort_unstable();
        ids.dedup();
        if peers.is_empty() || ids.len() != peers.len() {
            return None;
        }
        let mut first = peers.remove(0);
        first.also = Arc::new(peers);
        Some(first)
    }

    fn input_registers(&self) -> [u16; 7] {
        let y = self.state.y();
        let f = (y as f32).to_bits();
        let t = self.state.time_ms();
        let i = ((y * 1e4)
            .round()
            .clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32) as u32;
        [
            (f >> 16) as u16,
            f as u16,
            self.state.status_word(),
            (t >> 16) as u16,
            t as u16,
            (i >> 16) as u16,
            i as u16,
        ]
    }

    fn holding_registers(&self) -> [u16; 4] {
        let f = (self.state.command() as f32).to_bits();
        let i = self.holding_i32.load(Ordering::Relaxed);
        [(f >> 16) as u16, f as u16, (i >> 16) as u16, i as u16]
    }

    /// Writes `words` from holding register `at`; the command follows the
    /// value whose last register was written.
    fn write_holding(&self, at: u16, words: &[u16]) -> std::result::Result<(), ExceptionCode> {
        let mut regs = self.holding_registers();
        let end = usize::from(at) + words.len();
        if words.is_empty() || end > regs.len() {
            return Err(ExceptionCode::IllegalDataAddress);
        }
        regs[usize::from(at)..end].copy_from_slice(words);
        let pair = |k: usize| (u32::from(regs[k]) << 16) | u32::from(regs[k + 1]);
        self.holding_i32.store(pair(2), Ordering::Relaxed);
        if (usize::from(at)..end).contains(&1) {
            self.state.set_command(f64::from(f32::from_bits(pair(0))));
        }
        if (usize::from(at)..end).contains(&3) {
            self.state.set_command(f64::from(pair(2) as i32) * 1e-4);
        }
        Ok(())
    }

    /// Answers one request (`None`: no reply at all).
    pub fn answer(
        &self,
        req: &SlaveRequest<'_>,
    ) -> std::result::Result<Option<Response>, ExceptionCode> {
        if req.slave != self.unit_id {
            return match self.also.iter().find(|p| p.unit_id == req.slave) {
                Some(other) => other.answer(req),
                None => Ok(None),
            };
        }
        if self.state.drops_request() {
            return Ok(None);
        }
        let slice = |regs: &[u16], at: u16, n: u16| {
            let (a, n) = (usize::from(at), usize::from(n));
            if n == 0 || a + n > regs.len() {
                Err(ExceptionCode::IllegalDataAddress)
            } else {
                Ok(regs[a..a + n].to_vec())
            }
        };
        Ok(Some(match &req.request {
            Request::ReadInputRegisters(at, n) => {
                Response::ReadInputRegisters(slice(&self.input_registers(), *at, *n)?)
            }
            Request::ReadHoldingRegisters(at, n) => {
                Response::ReadHoldingRegisters(slice(&self.holding_registers(), *at, *n)?)
            }
            Request::WriteMultipleRegisters(at, words) => {
                self.write_holding(*at, words)?;
                Response::WriteMultipleRegisters(*at, words.len() as u16)
            }
            Request::WriteSingleRegister(at, w) => {
                self.write_holding(*at, &[*w])?;
                Response::WriteSingleRegister(*at, *w)
            }
            Request::ReadCoils(at, n) => {
                if *at != address::ENABLE_COIL || *n != 1 {
                    return Err(ExceptionCode::IllegalDataAddress);
                }
                Response::ReadCoils(vec![self.state.enabled()])
            }
            Request::WriteSingleCoil(at, on) => {
                if *at != address::ENABLE_COIL {
                    return Err(ExceptionCode::IllegalDataAddress);
                }
                self.state.set_enabled(*on);
                Response::WriteSingleCoil(*at, *on)
            }
            _ => return Err(ExceptionCode::IllegalFunction),
        }))
    }
}

type Answer = std::result::Result<Option<Response>, ExceptionCode>;

impl tokio_modbus::server::Service for ModbusPeer {
    type Request = SlaveRequest<'static>;
    type Response = Option<Response>;
    type Exception = ExceptionCode;
    type Future = Pin<Box<dyn Future<Output = Answer> + Send>>;

    fn call(&self, req: Self::Request) -> Self::Future {
        let answer = self.answer(&req);
        let delay = self.state.faults.delay;
        Box::pin(async move {
            if !delay.is_zero() {
                tokio::time::sleep(delay).await;
            }
            answer
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn req(request: Request<'static>) -> SlaveRequest<'static> {
        SlaveRequest { slave: 1, request }
    }

    /// Two units on one server: each request reaches the unit it names,
    /// another id gets no reply, and two units of one id are refused.
    #[test]
    fn a_server_of_two_units_answers_each_by_its_id() {
        let (a, b) = (
            PeerState::new(Faults::default()),
            PeerState::new(Faults::default()),
        );
        a.set_y(1.0);
        b.set_y(2.0);
        let peer = ModbusPeer::units(vec![(Arc::clone(&a), 3), (Arc::clone(&b), 4)]).expect("two");
        let read = |slave: u8| {
            peer.answer(&SlaveRequest {
                slave,
                request: Request::ReadInputRegisters(5, 2),
            })
        };
        let Ok(Some(Response::ReadInputRegisters(r))) = read(4) else {
            panic!("unit 4");
        };
        assert_eq!((u32::from(r[0]) << 16) | u32::from(r[1]), 20_000);
        let Ok(Some(Response::ReadInputRegisters(r))) = read(3) else {
            panic!("unit 3");
        };
        assert_eq!((u32::from(r[0]) << 16) | u32::from(r[1]), 10_000);
        assert_eq!(read(5), Ok(None));
        let write = SlaveRequest {
            slave: 4,
            request: Request::WriteSingleCoil(0, true),
        };
        peer.answer(&write).expect("enable");
        assert!(b.enabled() && !a.enabled());
        assert!(ModbusPeer::units(vec![(Arc::clone(&a), 3), (b, 3)]).is_none());
        assert!(ModbusPeer::units(Vec::new()).is_none());
    }

    #[test]
    fn the_map_reads_and_writes_as_documented() {
        let state = PeerState::new(Faults::default());
        state.set_y(1.5);
        let peer = ModbusPeer::new(Arc::clone(&state), 1);
        let Ok(Some(Response::ReadInputRegisters(r))) =
            peer.answer(&req(Request::ReadInputRegisters(0, 7)))
        else {
            panic!("input registers");
        };
        assert_eq!(&r[..2], &[0x3FC0, 0x0000]);
        assert_eq!(r[2], 0, "disabled, no fault");
        assert_eq!((u32::from(r[5]) << 16) | u32::from(r[6]), 15_000);
        peer.answer(&req(Request::WriteSingleCoil(0, true)))
            .expect("coil");
        assert!(state.enabled());
        peer.answer(&req(Request::WriteMultipleRegisters(
            0,
            vec![0xBF80, 0].into(),
        )))
        .expect("f32 command");
        assert_eq!(state.command(), -1.0);
        peer.answer(&req(Request::WriteMultipleRegisters(
            2,
            vec![0, 25_000].into(),
        )))
        .expect("i32 command");
        assert_eq!(state.command(), 2.5);
        assert_eq!(
            peer.answer(&req(Request::ReadInputRegisters(6, 2))),
            Err(ExceptionCode::IllegalDataAddress)
        );
        assert_eq!(
            peer.answer(&SlaveRequest {
                slave: 9,
                request: Request::ReadInputRegisters(0, 1)
            }),
            Ok(None),
            "another unit's request is not answered"
        );
    }

    #[test]
    fn injected_drops_skip_every_nth_request() {
        let state = PeerState::new(Faults {
            drop_every: 3,
            ..Faults::default()
        });
        let peer = ModbusPeer::new(state, 1);
        let answered: Vec<bool> = (0..6)
            .map(|_| {
                peer.answer(&req(Request::ReadInputRegisters(0, 2)))
                    .expect("no exception")
                    .is_some()
            })
            .collect();
        assert_eq!(answered, [true, true, false, true, true, false]);
    }

    #[test]
    fn the_plant_thread_follows_the_command_only_while_enabled() {
        let plant = Plant::fopdt(2.0, 0.01, 0.0).expect("plant");
        let state = PeerState::new(Faults::default());
        let _thread = PlantThread::spawn(
            &plant,
            Duration::from_millis(1),
            SimOptions::default(),
            Arc::clone(&state),
        )
        .expect("spawns");
        state.set_command(1.0);
        std::thread::sleep(Duration::from_millis(100));
        assert_eq!(state.y(), 0.0, "disabled: no input");
        state.set_enabled(true);
        let t0 = Instant::now();
        while (state.y() - 2.0).abs() > 0.01 && t0.elapsed() < Duration::from_secs(5) {
            std::thread::sleep(Duration::from_millis(5));
        }
        assert!((state.y() - 2.0).abs() <= 0.01, "y = {}", state.y());
        assert!(state.time_ms() > 0);
    }
}
