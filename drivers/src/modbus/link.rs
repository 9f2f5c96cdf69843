//! The exchange loop of a Modbus drive, the same over TCP and RTU: its own
//! thread runs a tokio current-thread runtime whose one task, woken by each
//! command the loop writes (or after a period without one), writes the
//! command and the enable coil, then reads the status word and the feedback
//! (every `feedback_every`-th cycle), meeting the loop in a [`ProcessImage`].
//! The cycle follows the loop's tick, so the feedback the loop reads is one
//! tick old with little jitter (a free-running timer would beat against the
//! tick and make the delay wander over a period). While it waits the thread
//! is parked: nothing else runs on its runtime, and replies wait in the
//! socket. A dead link (connect failure, timeout, transport error)
//! reconnects with a doubling backoff (10 ms to 1 s); a Modbus exception or a
//! malformed reply is counted and reported as such, and the link is kept.

use super::map::{Register, Table, ValueType};
use super::{rtu, tcp};
use crate::drive::{BackendDrive, LinkError, ProcessImage};
use crate::error::{DriverError, Result};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;
use tokio_modbus::client::{Client, Context};
use tokio_modbus::prelude::{Request, Response};

/// How the drive is reached.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Transport {
    /// Modbus TCP at this address.
    Tcp(SocketAddr),
    /// Modbus RTU on a serial port (8 data bits, no parity, 1 stop bit).
    Rtu {
        /// The serial device (`/dev/ttyUSB0`, a pty).
        path: PathBuf,
        /// Baud rate.
        baud: u32,
    },
}

impl std::fmt::Display for Transport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Transport::Tcp(a) => write!(f, "modbus-tcp {a}"),
            Transport::Rtu { path, baud } => write!(f, "modbus-rtu {} @ {baud}", path.display()),
        }
    }
}

/// A status register whose bits flag a drive fault.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StatusWord {
    /// Where it is (read raw: scale and offset are ignored).
    pub register: Register,
    /// Bits that mean "fault" when any is set.
    pub fault_mask: u32,
}

/// Settings of one Modbus drive.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkSettings {
    /// TCP or RTU.
    pub transport: Transport,
    /// Modbus unit (slave) id.
    pub unit_id: u8,
    /// Exchange period (the loop's).
    pub period: Duration,
    /// Per-request timeout.
    pub timeout: Duration,
    /// Read the feedback every this many periods (1: each).
    pub feedback_every: u32,
    /// Where the feedback is.
    pub feedback: Register,
    /// Where the command goes (holding registers).
    pub command: Register,
    /// The drive's status word, if it has one.
    pub status: Option<StatusWord>,
    /// Coil that switches the power stage (written on enable / disable).
    pub enable_coil: Option<u16>,
}

impl LinkSettings {
    /// Checks the map and the timing.
    pub fn validate(&self) -> Result<()> {
        self.feedback.validate("feedback", false)?;
        self.command.validate("command", true)?;
        let bad = |reason: String| DriverError::Config {
            what: format!("Modbus drive {}", self.transport),
            reason,
        };
        if let Some(s) = &self.status {
            s.register.validate("status", false)?;
            if matches!(s.register.kind, ValueType::F32) {
                return Err(bad("the status word must be an integer register".into()));
            }
        }
        if self.period.is_zero() || self.timeout.is_zero() {
            return Err(bad("period and timeout must be positive".into()));
        }
        if self.feedback_every == 0 {
            return Err(DriverError::Setting {
                what: format!("Modbus drive {}", self.transport),
                setting: "feedback_every",
                value: 0.0,
                rule: "at least 1",
            });
        }
        if self.unit_id == 0 || self.unit_id > 247 {
            return Err(DriverError::Setting {
                what: format!("Modbus drive {}", self.transport),
                setting: "unit id",
                value: f64::from(self.unit_id),
                rule: "in 1..=247 (0 is broadcast: no replies)",
            });
        }
        if let Transport::Rtu { baud, .. } = &self.transport
            && *baud == 0
        {
            return Err(bad("baud must be positive".into()));
        }
        Ok(())
    }
}

/// Starts the backend for `settings` (checked first).
pub fn start(settings: LinkSettings) -> Result<ModbusDrive> {
    settings.validate()?;
    if let Transport::Rtu { path, .. } = &settings.transport {
        super::rtu::probe(path)?;
    }
    let name = match &settings.transport {
        Transport::Tcp(a) => format!("modbus-{a}"),
        Transport::Rtu { path, .. } => format!("modbus-{}", path.display()),
    };
    let what = format!("Modbus drive {}", settings.transport);
    BackendDrive::spawn(&name, &what, move |image, stop| async move {
        run(settings, &image, &stop).await;
    })
}

/// A running Modbus drive (see [`BackendDrive`]: a stop writes the last
/// command and clears the enable coil).
pub type ModbusDrive = BackendDrive;

async fn connect(s: &LinkSettings) -> std::io::Result<Context> {
    match &s.transport {
        Transport::Tcp(address) => tcp::connect(*address, s.unit_id).await,
        Transport::Rtu { path, baud } => rtu::connect(path, *baud, s.unit_id),
    }
}

/// What one exchange found.
enum Outcome {
    Ok,
    /// Counted; the link is kept.
    Failed(LinkError),
    /// Timeout or transport error: reconnect.
    LinkDown(LinkError),
}

async fn run(s: LinkSettings, image: &ProcessImage, stop: &AtomicBool) {
    image.register_waker();
    let mut backoff = Duration::from_millis(10);
    let mut last_failure: Option<String> = None;
    while !stop.load(Ordering::Relaxed) {
        let connected = tokio::time::timeout(s.timeout * 10, connect(&s)).await;
        let why = match connected {
            Ok(Ok(ctx)) => Ok(ctx),
            Ok(Err(e)) => Err(match &s.transport {
                Transport::Rtu { path, .. } => super::rtu::open_error(path, &e).to_string(),
                Transport::Tcp(a) => format!("Modbus drive {a}: cannot connect: {e}"),
            }),
            Err(_) => Err(format!("Modbus drive {}: connect timed out", s.transport)),
        };
        let mut ctx = match why {
            Ok(ctx) => ctx,
            Err(why) => {
                // Said once per distinct failure, not once per retry.
                if last_failure.as_deref() != Some(why.as_str()) {
                    tracing::warn!("{why}; retrying");
                    last_failure = Some(why);
                }
                image.set_connected(false);
                image.count_error(LinkError::Disconnected);
                tokio::time::sleep(backoff).await;
                backoff = (backoff * 2).min(Duration::from_secs(1));
                continue;
            }
        };
        image.set_connected(true);
        if last_failure.take().is_some() {
            tracing::info!("Modbus drive {}: connected", s.transport);
        }
        backoff = Duration::from_millis(10);
        if exchange(&s, &mut ctx, image, stop).await {
            return;
        }
        image.set_connected(false);
    }
    image.set_connected(false);
}

/// Exchanges until the link drops (false) or a stop was asked and the last
/// command and coil state were written (true).
async fn exchange(
    s: &LinkSettings,
    ctx: &mut Context,
    image: &ProcessImage,
    stop: &AtomicBool,
) -> bool {
    let mut last_command = image.take_command().1;
    // The coil state the drive has (unknown after a connect).
    let mut coil: Option<bool> = None;
    let mut fault = false;
    let mut k: u64 = 0;
    loop {
        let mut stopping = stop.load(Ordering::Relaxed);
        if !stopping {
            // Two periods: a keep-alive when the loop stops writing, never an
            // extra exchange between two of its ticks.
            image.wait_command(last_command, 2 * s.period);
            stopping = stop.load(Ordering::Relaxed);
        }
        let mut outcomes = [Outcome::Ok, Outcome::Ok, Outcome::Ok, Outcome::Ok];
        let (u, seq) = image.take_command();
        if seq != last_command || stopping {
            last_command = seq;
            outcomes[2] = write_command(s, ctx, u).await;
        }
        if let Some(address) = s.enable_coil {
            let want = image.enabled() && !stopping;
            if coil != Some(want) {
                outcomes[3] = write_coil(s, ctx, address, want).await;
                if matches!(outcomes[3], Outcome::Ok) {
                    coil = Some(want);
                }
            }
        }
        if let Some(status) = &s.status {
            match read(s, ctx, &status.register).await {
                Ok(words) => match raw(&status.register, &words) {
                    Some(bits) => fault = bits & status.fault_mask != 0,
                    None => outcomes[0] = Outcome::Failed(LinkError::Malformed),
                },
                Err(o) => outcomes[0] = o,
            }
        }
        if k.is_multiple_of(u64::from(s.feedback_every)) {
            outcomes[1] = match read(s, ctx, &s.feedback).await {
                Ok(words) => match s.feedback.decode(&words) {
                    Ok(v) => {
                        image.publish_feedback(v, fault);
                        Outcome::Ok
                    }
                    Err(_) => Outcome::Failed(LinkError::Malformed),
                },
                Err(o) => o,
            };
        }
        k += 1;
        let mut down = false;
        for o in &outcomes {
            match o {
                Outcome::Ok => {}
                Outcome::Failed(e) => image.count_error(*e),
                Outcome::LinkDown(e) => {
                    image.count_error(*e);
                    down = true;
                }
            }
        }
        if stopping {
            return true;
        }
        if down {
            return false;
        }
    }
}

/// The raw integer of a status register (its scale and offset ignored).
fn raw(r: &Register, words: &[u16]) -> Option<u32> {
    let kind = match r.kind {
        ValueType::U16 | ValueType::I16 => ValueType::U16,
        _ => ValueType::U32,
    };
    let unit = Register {
        scale: 1.0,
        offset: 0.0,
        kind,
        ..*r
    };
    unit.decode(words).ok().map(|v| v as u32)
}

fn classify<T>(
    reply: std::result::Result<tokio_modbus::Result<T>, tokio::time::error::Elapsed>,
) -> std::result::Result<T, Outcome> {
    match reply {
        Ok(Ok(Ok(v))) => Ok(v),
        Ok(Ok(Err(exception))) => Err(Outcome::Failed(LinkError::Exception(exception.into()))),
        Ok(Err(_)) => Err(Outcome::LinkDown(LinkError::Disconnected)),
        Err(_) => Err(Outcome::LinkDown(LinkError::Timeout)),
    }
}

/// Reads `r`'s registers. Through `Client::call`, not the `Reader`
/// helpers: those assert the reply's register count (a panic in a debug
/// build on a drive's short reply); here any count comes back, and a wrong
/// one is a malformed reply when decoded.
async fn read(
    s: &LinkSettings,
    ctx: &mut Context,
    r: &Register,
) -> std::result::Result<Vec<u16>, Outcome> {
    let request = match r.table {
        Table::Input => Request::ReadInputRegisters(r.address, r.words()),
        Table::Holding => Request::ReadHoldingRegisters(r.address, r.words()),
    };
    match classify(tokio::time::timeout(s.timeout, ctx.call(request)).await)? {
        Response::ReadInputRegisters(words) | Response::ReadHoldingRegisters(words) => Ok(words),
        _ => Err(Outcome::Failed(LinkError::Malformed)),
    }
}

async fn write_command(s: &LinkSettings, ctx: &mut Context, u: f64) -> Outcome {
    let Ok(words) = s.command.encode(u) else {
        return Outcome::Failed(LinkError::Unencodable);
    };
    let (at, n) = (s.command.address, words.len() as u16);
    let request = Request::WriteMultipleRegisters(at, words.into());
    echoed(
        s,
        ctx,
        request,
        |r| matches!(r, Response::WriteMultipleRegisters(a, c) if *a == at && *c == n),
    )
    .await
}

async fn write_coil(s: &LinkSettings, ctx: &mut Context, address: u16, on: bool) -> Outcome {
    echoed(
        s,
        ctx,
        Request::WriteSingleCoil(address, on),
        |r| matches!(r, Response::WriteSingleCoil(a, v) if *a == address && *v == on),
    )
    .await
}

/// A write whose reply must echo it (checked here: the `Writer` helpers
/// assert the echo, a panic in a debug build on a drive's wrong one).
async fn echoed(
    s: &LinkSettings,
    ctx: &mut Context,
    request: Request<'static>,
    matches: impl Fn(&Response) -> bool,
) -> Outcome {
    match classify(tokio::time::timeout(s.timeout, ctx.call(request)).await) {
        Ok(r) if matches(&r) => Outcome::Ok,
        Ok(_) => Outcome::Failed(LinkError::Malformed),
        Err(o) => o,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drive::Drive;
    use crate::modbus::server;
    use crate::sim::peer::{Faults, ModbusPeer, PeerState, address, status};
    use std::sync::Arc;

    fn f32_reg(table: Table, address: u16) -> Register {
        Register::f32(table, address)
    }

    fn settings(transport: Transport) -> LinkSettings {
        LinkSettings {
            transport,
            unit_id: 1,
            period: Duration::from_millis(2),
            timeout: Duration::from_millis(100),
            feedback_every: 1,
            feedback: f32_reg(Table::Input, address::FEEDBACK_F32),
            command: f32_reg(Table::Holding, address::COMMAND_F32),
            status: Some(StatusWord {
                register: Register {
                    kind: ValueType::U16,
                    ..f32_reg(Table::Input, address::STATUS)
                },
                fault_mask: u32::from(status::FAULT),
            }),
            enable_coil: Some(address::ENABLE_COIL),
        }
    }

    /// Runs `serve` on its own runtime thread.
    fn on_thread<F: Future<Output = std::io::Result<()>> + Send + 'static>(
        serve: impl FnOnce() -> F + Send + 'static,
    ) {
        crate::runtime::spawn_on_own_thread("modbus-peer", serve).expect("thread");
    }

    /// Serves a peer over TCP on an ephemeral loopback port.
    fn serve_tcp(state: &Arc<PeerState>) -> SocketAddr {
        let listener = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
        let address = listener.local_addr().expect("address");
        let peer = ModbusPeer::new(Arc::clone(state), 1);
        on_thread(move || server::serve_tcp(listener, peer));
        address
    }

    fn wait(mut cond: impl FnMut() -> bool) -> bool {
        for _ in 0..600 {
            if cond() {
                return true;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        false
    }

    /// Feedback, fault bit, command and enable coil both ways on `drive`.
    fn exercise(mut drive: ModbusDrive, state: &Arc<PeerState>) {
        state.set_y(1.25);
        assert!(wait(|| drive.read().value == 1.25), "feedback arrives");
        assert!(drive.health().connected);
        assert!(wait(|| state.enabled()), "the enable coil is written");
        state.set_y(-3.5);
        assert!(wait(|| {
            let r = drive.read();
            r.fresh && r.value == -3.5 && !r.fault
        }));
        drive.write(0.75);
        assert!(wait(|| state.command() == 0.75), "command arrives");
        state.set_fault(true);
        assert!(wait(|| drive.read().fault), "the status word's fault bit");
        state.set_fault(false);
        assert!(wait(|| !drive.read().fault));
        drive.disable();
        assert!(wait(|| !state.enabled()), "disable clears the coil");
        drive.enable();
        assert!(wait(|| state.enabled()));
        let h = drive.health();
        assert_eq!((h.errors, h.connects), (0, 1), "{h:?}");
        // A stop writes the last command and switches the power stage off.
        drive.write(-0.5);
        drop(drive);
        assert_eq!(state.command(), -0.5);
        assert!(!state.enabled());
    }

    #[test]
    fn feedback_status_command_and_coil_cross_a_real_tcp_link() {
        let state = PeerState::new(Faults::default());
        let address = serve_tcp(&state);
        let drive = start(settings(Transport::Tcp(address))).expect("starts");
        exercise(drive, &state);
    }

    #[test]
    fn feedback_status_command_and_coil_cross_a_real_rtu_line() {
        let state = PeerState::new(Faults::default());
        let peer = ModbusPeer::new(Arc::clone(&state), 1);
        let (tx, rx) = std::sync::mpsc::channel();
        on_thread(move || async move {
            let (master, _slave, path) = server::pty_pair().expect("pty");
            tx.send(path).expect("path");
            server::serve_rtu(master, peer).await
        });
        let path = rx.recv().expect("the pty's path");
        let drive = start(settings(Transport::Rtu {
            path: path.into(),
            baud: 115_200,
        }))
        .expect("starts");
        exercise(drive, &state);
    }

    #[test]
    fn exceptions_are_counted_as_such_and_keep_the_link() {
        let state = PeerState::new(Faults::default());
        let address = serve_tcp(&state);
        let drive = start(LinkSettings {
            feedback: f32_reg(Table::Input, 40),
            ..settings(Transport::Tcp(address))
        })
        .expect("starts");
        assert!(wait(|| drive.health().errors >= 5));
        let h = drive.health();
        assert!(h.connected, "an exception is not a dead link");
        assert_eq!(h.last_error, LinkError::Exception(2), "{h:?}");
        assert_eq!(h.exceptions, h.errors);
        assert_eq!(h.connects, 1);
    }

    /// A peer whose input-register replies are one register short and whose
    /// write echoes name the wrong address.
    #[derive(Clone)]
    struct ShortReplies;

    impl tokio_modbus::server::Service for ShortReplies {
        type Request = tokio_modbus::prelude::SlaveRequest<'static>;
        type Response = tokio_modbus::prelude::Response;
        type Exception = tokio_modbus::prelude::ExceptionCode;
        type Future = std::future::Ready<std::result::Result<Self::Response, Self::Exception>>;
        fn call(&self, req: Self::Request) -> Self::Future {
            use tokio_modbus::prelude::{Request, Response};
            std::future::ready(Ok(match req.request {
                Request::ReadInputRegisters(_, n) => {
                    Response::ReadInputRegisters(vec![0x3F80; usize::from(n.saturating_sub(1))])
                }
                // A wrong echo of the write, too.
                Request::WriteMultipleRegisters(a, w) => {
                    Response::WriteMultipleRegisters(a.wrapping_add(1), w.len() as u16)
                }
                Request::WriteSingleCoil(a, on) => Response::WriteSingleCoil(a, on),
                _ => {
                    return std::future::ready(Err(
                        tokio_modbus::prelude::ExceptionCode::IllegalFunction,
                    ));
                }
            }))
        }
    }

    #[test]
    fn malformed_replies_are_counted_and_never_published() {
        let listener = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
        let address = listener.local_addr().expect("address");
        on_thread(move || async move {
            listener.set_nonblocking(true)?;
            let server = tokio_modbus::server::tcp::Server::new(tokio::net::TcpListener::from_std(
                listener,
            )?);
            let new_service = |_| Ok(Some(ShortReplies));
            let on_connected = move |stream, addr| async move {
                tokio_modbus::server::tcp::accept_tcp_connection(stream, addr, new_service)
            };
            server.serve(&on_connected, |_| {}).await
        });
        let mut drive = start(LinkSettings {
            status: None,
            ..settings(Transport::Tcp(address))
        })
        .expect("starts");
        assert!(
            wait(|| {
                drive.write(0.5);
                drive.health().errors >= 10
            }),
            "{:?}",
            drive.health()
        );
        let h = drive.health();
        // Counted as what it is, the link kept; no sample ever published.
        assert_eq!(h.last_error, LinkError::Malformed, "{h:?}");
        assert_eq!((h.exceptions, h.connects), (h.errors, 1), "{h:?}");
        assert!(!drive.read().fresh, "a short reply is never published");
    }

    #[test]
    fn dropped_replies_time_out_and_the_link_reconnects() {
        let state = PeerState::new(Faults {
            drop_every: 7,
            ..Faults::default()
        });
        let address = serve_tcp(&state);
        let mut drive = start(LinkSettings {
            timeout: Duration::from_millis(20),
            ..settings(Transport::Tcp(address))
        })
        .expect("starts");
        assert!(
            wait(|| drive.health().connects >= 3),
            "{:?}",
            drive.health()
        );
        let h = drive.health();
        assert_eq!(h.last_error, LinkError::Timeout, "{h:?}");
        assert_eq!(h.exceptions, 0);
        state.set_y(2.0);
        assert!(wait(|| drive.read().value == 2.0), "samples still flow");
    }

    #[test]
    fn a_dead_peer_is_retried_and_reported_disconnected() {
        let closed = {
            let l = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
            l.local_addr().expect("addr")
        };
        let mut drive = start(LinkSettings {
            timeout: Duration::from_millis(20),
            ..settings(Transport::Tcp(closed))
        })
        .expect("starts");
        assert!(wait(|| drive.health().errors >= 2));
        let h = drive.health();
        assert!(!h.connected);
        assert_eq!(h.last_error, LinkError::Disconnected);
        assert!(!drive.read().fresh);
        // Retrying a dead peer backs off: no reconnect loop that spins (a
        // busy backend would take a whole core, 1 s of CPU in 1 s).
        let cpu = crate::cpu_time::cpu_over(1.0, || drive.write(0.1));
        assert!(cpu < 0.3, "{cpu:.2} s of CPU in 1 s with the peer gone");
    }

    #[test]
    fn bad_settings_are_refused_up_front() {
        let base = settings(Transport::Tcp("127.0.0.1:1".parse().expect("addr")));
        let e = start(LinkSettings {
            command: f32_reg(Table::Input, 0),
            ..base.clone()
        })
        .expect_err("a command in the input registers")
        .to_string();
        assert!(e.contains("holding registers"), "{e}");
        let e = start(LinkSettings {
            unit_id: 0,
            ..base.clone()
        })
        .expect_err("broadcast")
        .to_string();
        assert!(e.contains("unit id 0"), "{e}");
        let e = start(LinkSettings {
            feedback_every: 0,
            ..base
        })
        .expect_err("never read")
        .to_string();
        assert!(e.contains("feedback_every"), "{e}");
    }
}
