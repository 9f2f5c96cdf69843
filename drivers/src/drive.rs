//! The drive interface the loop uses, process-image style: each tick the loop
//! reads the latest feedback and writes one command, without waiting on any
//! bus. A backend that does I/O (Modbus, CAN) owns it on its own tasks and
//! meets the loop in a [`ProcessImage`] of atomics; the simulator is stepped
//! in place, in lock-step with the tick (it *is* the plant).

use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};

/// The largest `|scale|` and `|offset|` of a register or CAN field: any raw
/// value (at most 2³², or an f32's 3.4e38) then scales to a finite number.
pub const MAX_SCALE: f64 = 1e30;

/// Link health counters of a drive.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Health {
    /// The backend talks to its drive.
    pub connected: bool,
    /// Feedback samples delivered.
    pub samples: u64,
    /// Failed exchanges (timeouts, exceptions, malformed replies).
    pub errors: u64,
    /// Of those, answered by the drive with a protocol exception or a
    /// malformed reply: the link itself was up.
    pub exceptions: u64,
    /// Times the link was (re-)established.
    pub connects: u64,
    /// The latest failure.
    pub last_error: LinkError,
    /// The drive's own state word (a CiA 402 statusword; 0 where none).
    pub status: u32,
    /// The last EMCY error code (0: none).
    pub emcy: u16,
}

/// The latest failure of a link, kept as a small code in the process image.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum LinkError {
    /// None yet.
    #[default]
    None,
    /// A request got no reply within its timeout.
    Timeout,
    /// Connecting failed or the transport broke.
    Disconnected,
    /// The drive answered with this Modbus exception code.
    Exception(u8),
    /// A reply or frame that does not decode (wrong length, non-finite).
    Malformed,
    /// A value that cannot be encoded for the wire (out of range).
    Unencodable,
    /// A bus-level error (CAN error frame, error-passive, bus-off).
    Bus,
    /// The drive refused or did not keep its configuration: this object
    /// (index, sub-index) was aborted or reads back otherwise (the log has
    /// the values).
    Configuration(u16, u8),
}

impl LinkError {
    /// The code stored in the process image.
    pub fn code(self) -> u32 {
        match self {
            LinkError::None => 0,
            LinkError::Timeout => 1,
            LinkError::Disconnected => 2,
            LinkError::Exception(c) => 0x100 | u32::from(c),
            LinkError::Malformed => 4,
            LinkError::Unencodable => 5,
            LinkError::Bus => 6,
            LinkError::Configuration(index, sub) => {
                0x8000_0000 | (u32::from(index) << 8) | u32::from(sub)
            }
        }
    }

    /// The error of a stored code.
    pub fn from_code(code: u32) -> Self {
        match code {
            1 => LinkError::Timeout,
            2 => LinkError::Disconnected,
            4 => LinkError::Malformed,
            5 => LinkError::Unencodable,
            6 => LinkError::Bus,
            c if c & 0x8000_0000 != 0 => LinkError::Configuration((c >> 8) as u16, c as u8),
            c if c & 0x100 != 0 => LinkError::Exception(c as u8),
            _ => LinkError::None,
        }
    }

    /// A short name for status output (`exception 2` for an exception).
    pub fn describe(self) -> String {
        match self {
            LinkError::None => "none".into(),
            LinkError::Timeout => "timeout".into(),
            LinkError::Disconnected => "disconnected".into(),
            LinkError::Exception(c) => format!("exception {c}"),
            LinkError::Malformed => "malformed reply".into(),
            LinkError::Unencodable => "value out of range".into(),
            LinkError::Bus => "bus error".into(),
            LinkError::Configuration(index, sub) => {
                format!("configuration of object {index:#06x}:{sub} refused or not kept")
            }
        }
    }
}

/// What a drive's process image holds after a period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reading {
    /// The latest measurement delivered.
    pub value: f64,
    /// Whether it arrived this period (false during a communication loss).
    pub fresh: bool,
    /// Whether the drive reports a fault.
    pub fault: bool,
}

/// What the loop needs of a drive; called on the loop thread every tick, so
/// no implementation may block, allocate or do I/O.
pub trait Drive: Send {
    /// The latest feedback: value, whether it is new since the last read,
    /// whether the drive reports a fault.
    fn read(&mut self) -> Reading;
    /// The command for the coming period.
    fn write(&mut self, u: f64);
    /// The loop missed `periods` deadlines (an overrun): the command in force
    /// was held that long. A real drive needs nothing (it held it); the
    /// simulator advances its plant over those periods with the held output,
    /// so that simulated time stays wall-clock time.
    fn hold(&mut self, periods: u64) {
        let _ = periods;
    }
    /// Power stage off (the safe state), where the drive supports it.
    fn disable(&mut self) {}
    /// Power stage on again (after a re-arm).
    fn enable(&mut self) {}
    /// Clear a latched drive fault (a CiA 402 fault reset: one rising edge
    /// of controlword bit 7). An operator's decision: called on a re-arm
    /// (`ctl rearm`, or `auto_rearm`) only, never by a backend on its own.
    fn reset_fault(&mut self) {}
    /// Link health.
    fn health(&self) -> Health;
}

/// The meeting point of the loop and an I/O backend: the backend's tasks
/// publish feedback and take commands, the loop never waits for them.
/// Values are f64 bits in atomics; a sequence number tells a new sample from
/// a repeated one.
#[derive(Debug, Default)]
pub struct ProcessImage {
    feedback: AtomicU64,
    feedback_seq: AtomicU64,
    fault: AtomicBool,
    command: AtomicU64,
    command_seq: AtomicU64,
    enabled: AtomicBool,
    connected: AtomicBool,
    errors: AtomicU64,
    exceptions: AtomicU64,
    connects: AtomicU64,
    last_error: AtomicU32,
    /// Backend-specific drive state (e.g. a CiA 402 statusword).
    state: AtomicU32,
    /// The backend, woken by each command (its exchange cycle follows the
    /// loop's tick instead of a free-running timer of its own).
    waker: OnceLock<Waker>,
    /// The last EMCY error code (0: none); kept until a fault reset.
    emcy: AtomicU32,
    /// Fault resets the loop asked for (a counter: the backend acts on each
    /// new value once).
    fault_resets: AtomicU64,
}

/// How a command wakes a backend: unparking its thread (a blocking cycle),
/// or a byte on a datagram socket its async task awaits. Either is one
/// syscall: no lock, no allocation on the loop thread.
#[derive(Debug)]
enum Waker {
    Thread(std::thread::Thread),
    Datagram(std::os::unix::net::UnixDatagram),
}

impl ProcessImage {
    /// A fresh image (disabled, not connected), shared by both sides.
    pub fn new() -> Arc<Self> {
        Arc::new(ProcessImage::default())
    }

    /// Backend side: a new feedback sample.
    pub fn publish_feedback(&self, value: f64, fault: bool) {
        self.feedback.store(value.to_bits(), Ordering::Relaxed);
        self.fault.store(fault, Ordering::Relaxed);
        // Release: a reader that sees the new sequence sees the value too.
        self.feedback_seq.fetch_add(1, Ordering::Release);
    }

    /// Backend side: wake the calling thread on every command from now on.
    pub fn register_waker(&self) {
        let _ = self.waker.set(Waker::Thread(std::thread::current()));
    }

    /// Backend side: a byte on the returned (non-blocking) socket for every
    /// command from now on; an async task awaits it.
    pub fn register_datagram_waker(&self) -> std::io::Result<std::os::unix::net::UnixDatagram> {
        let (tx, rx) = std::os::unix::net::UnixDatagram::pair()?;
        tx.set_nonblocking(true)?;
        rx.set_nonblocking(true)?;
        let _ = self.waker.set(Waker::Datagram(tx));
        Ok(rx)
    }

    /// Backend side: the last EMCY error code (0: none).
    pub fn set_emcy(&self, code: u16) {
        self.emcy.store(u32::from(code), Ordering::Relaxed);
    }

    /// Loop side: ask for one fault reset (see [`Drive::reset_fault`]).
    pub fn request_fault_reset(&self) {
        self.fault_resets.fetch_add(1, Ordering::Release);
    }

    /// Backend side: the number of fault resets asked for so far.
    pub fn fault_reset_requests(&self) -> u64 {
        self.fault_resets.load(Ordering::Acquire)
    }

    /// Backend side: waits (parked, woken by the loop's write) until a
    /// command newer than `seen` arrives or `timeout` passes; returns
    /// whether one did. Call from the thread that registered as the waker.
    pub fn wait_command(&self, seen: u64, timeout: Duration) -> bool {
        let deadline = Instant::now() + timeout;
        loop {
            if self.command_seq.load(Ordering::Acquire) != seen {
                return true;
            }
            let now = Instant::now();
            if now >= deadline {
                return false;
            }
            std::thread::park_timeout(deadline - now);
        }
    }

    /// The latest feedback value published.
    pub fn last_value(&self) -> f64 {
        f64::from_bits(self.feedback.load(Ordering::Relaxed))
    }

    /// Backend side: the latest command and its sequence number.
    pub fn take_command(&self) -> (f64, u64) {
        let seq = self.command_seq.load(Ordering::Acquire);
        (f64::from_bits(self.command.load(Ordering::Relaxed)), seq)
    }

    /// Backend side: whether the loop wants the power stage on.
    pub fn enabled(&self) -> bool {
        self.enabled.load(Ordering::Relaxed)
    }

    /// Backend side: the link state (a change to connected counts a connect).
    pub fn set_connected(&self, connected: bool) {
        if connected && !self.connected.swap(true, Ordering::Relaxed) {
            self.connects.fetch_add(1, Ordering::Relaxed);
        } else if !connected {
            self.connected.store(false, Ordering::Relaxed);
        }
    }

    /// Backend side: one failed exchange and why.
    pub fn count_error(&self, why: LinkError) {
        self.errors.fetch_add(1, Ordering::Relaxed);
        if matches!(why, LinkError::Exception(_) | LinkError::Malformed) {
            self.exceptions.fetch_add(1, Ordering::Relaxed);
        }
        self.last_error.store(why.code(), Ordering::Relaxed);
    }

    /// Link health as the backend sees it.
    pub fn health(&self) -> Health {
        Health {
            connected: self.connected.load(Ordering::Relaxed),
            samples: self.feedback_seq.load(Ordering::Relaxed),
            errors: self.errors.load(Ordering::Relaxed),
            exceptions: self.exceptions.load(Ordering::Relaxed),
            connects: self.connects.load(Ordering::Relaxed),
            last_error: LinkError::from_code(self.last_error.load(Ordering::Relaxed)),
            status: self.state.load(Ordering::Relaxed),
            emcy: self.emcy.load(Ordering::Relaxed) as u16,
        }
    }

    /// Backend side: the drive's own state word.
    pub fn set_state(&self, state: u32) {
        self.state.store(state, Ordering::Relaxed);
    }

    /// The drive's own state word.
    pub fn state(&self) -> u32 {
        self.state.load(Ordering::Relaxed)
    }
}

/// The loop's end of a [`ProcessImage`].
#[derive(Debug)]
pub struct ImageDrive {
    image: Arc<ProcessImage>,
    last_seq: u64,
}

impl ImageDrive {
    /// The loop side of `image`; enables the drive.
    pub fn new(image: Arc<ProcessImage>) -> Self {
        image.enabled.store(true, Ordering::Relaxed);
        ImageDrive { image, last_seq: 0 }
    }
}

impl Drive for ImageDrive {
    fn read(&mut self) -> Reading {
        let seq = self.image.feedback_seq.load(Ordering::Acquire);
        let fresh = seq != self.last_seq;
        self.last_seq = seq;
        Reading {
            value: f64::from_bits(self.image.feedback.load(Ordering::Relaxed)),
            fresh,
            fault: self.image.fault.load(Ordering::Relaxed),
        }
    }
    fn write(&mut self, u: f64) {
        self.image.command.store(u.to_bits(), Ordering::Relaxed);
        self.image.command_seq.fetch_add(1, Ordering::Release);
        // A futex wake or one datagram: no lock, no allocation. A full
        // socket means a wake is pending already.
        match self.image.waker.get() {
            Some(Waker::Thread(t)) => t.unpark(),
            Some(Waker::Datagram(s)) => {
                let _ = s.send(&[1]);
            }
            None => {}
        }
    }
    fn disable(&mut self) {
        self.image.enabled.store(false, Ordering::Relaxed);
    }
    fn enable(&mut self) {
        self.image.enabled.store(true, Ordering::Relaxed);
    }
    fn reset_fault(&mut self) {
        self.image.request_fault_reset();
    }
    fn health(&self) -> Health {
        self.image.health()
    }
}

/// A drive whose backend runs on its own thread (a tokio current-thread
/// runtime driving one future): the loop's end of the process image, and
/// the thread, stopped and joined when dropped (the backend sees `stop` and
/// leaves the drive safe before it returns).
#[derive(Debug)]
pub struct BackendDrive {
    drive: ImageDrive,
    image: Arc<ProcessImage>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

/// Called first on every backend thread, with its name: the daemon sets it
/// to give the drives' I/O threads real-time priority next to the loops
/// (a backend delayed by a busy machine is stale feedback, the safe state).
static ON_BACKEND_START: std::sync::OnceLock<fn(&str)> = std::sync::OnceLock::new();

/// Runs the backend-start hook (if set) on the calling thread `name`.
pub(crate) fn run_backend_start_hook(name: &str) {
    if let Some(hook) = ON_BACKEND_START.get() {
        hook(name);
    }
}

/// Sets the hook every backend thread runs first (once per process; later
/// calls are ignored).
pub fn on_backend_thread_start(hook: fn(&str)) {
    let _ = ON_BACKEND_START.set(hook);
}

impl BackendDrive {
    /// Runs `backend(image, stop)` on a new thread `name` (`what` names the
    /// drive in errors).
    pub fn spawn<F, Fut>(name: &str, what: &str, backend: F) -> crate::Result<Self>
    where
        F: FnOnce(Arc<ProcessImage>, Arc<AtomicBool>) -> Fut + Send + 'static,
        Fut: std::future::Future<Output = ()>,
    {
        let image = ProcessImage::new();
        let stop = Arc::new(AtomicBool::new(false));
        let runtime = crate::runtime::current_thread().map_err(|e| crate::DriverError::Config {
            what: what.into(),
            reason: format!("cannot start its runtime: {e}"),
        })?;
        let (img, halt) = (Arc::clone(&image), Arc::clone(&stop));
        let thread_name = name.to_string();
        let thread = std::thread::Builder::new()
            .name(name.into())
            .spawn(move || {
                run_backend_start_hook(&thread_name);
                let ran = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                    runtime.block_on(backend(Arc::clone(&img), halt))
                }));
                // A backend that panicked (a library's assertion on a peer's
                // reply) leaves a link that says so: the loop's feedback goes
                // stale and the axis to its safe state.
                if ran.is_err() {
                    img.set_connected(false);
                    img.count_error(LinkError::Disconnected);
                }
            })
            .map_err(|e| crate::DriverError::Config {
                what: what.into(),
                reason: format!("cannot start its thread: {e}"),
            })?;
        Ok(BackendDrive {
            drive: ImageDrive::new(Arc::clone(&image)),
            image,
            stop,
            thread: Some(thread),
        })
    }

    /// The shared image (diagnostics, tests).
    pub fn image(&self) -> &Arc<ProcessImage> {
        &self.image
    }
}

/// `impl Drive for $owner` by handing every call to its field `$inner`, a
/// [`Drive`] (a drive that is one with something kept alive beside it: a
/// backend thread, a shared plant).
macro_rules! delegate_drive {
    ($owner:ty, $inner:ident) => {
        impl $crate::drive::Drive for $owner {
            fn read(&mut self) -> $crate::drive::Reading {
                self.$inner.read()
            }
            fn write(&mut self, u: f64) {
                self.$inner.write(u);
            }
            fn disable(&mut self) {
                self.$inner.disable();
            }
            fn enable(&mut self) {
                self.$inner.enable();
            }
            fn reset_fault(&mut self) {
                self.$inner.reset_fault();
            }
            fn health(&self) -> $crate::drive::Health {
                self.$inner.health()
            }
        }
    };
}
pub(crate) use delegate_drive;

delegate_drive!(BackendDrive, drive);

impl Drop for BackendDrive {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        // Wake the backend however it waits.
        self.drive
            .write(f64::from_bits(self.image.command.load(Ordering::Relaxed)));
        if let Some(t) = self.thread.take() {
            t.thread().unpark();
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_image_tells_new_feedback_from_stale_and_carries_commands() {
        let image = ProcessImage::new();
        let mut drive = ImageDrive::new(Arc::clone(&image));
        assert!(image.enabled());
        // Nothing published yet: stale.
        assert!(!drive.read().fresh);
        image.publish_feedback(1.5, false);
        let r = drive.read();
        assert!(r.fresh && r.value == 1.5 && !r.fault);
        // The same sample again is not fresh.
        assert!(!drive.read().fresh);
        image.publish_feedback(2.0, true);
        let r = drive.read();
        assert!(r.fresh && r.fault);
        drive.write(0.25);
        let (u, seq) = image.take_command();
        assert_eq!((u, seq), (0.25, 1));
        drive.disable();
        assert!(!image.enabled());
        image.set_connected(true);
        image.set_connected(true);
        image.count_error(LinkError::Exception(2));
        image.count_error(LinkError::Timeout);
        assert_eq!(
            drive.health(),
            Health {
                connected: true,
                samples: 2,
                errors: 2,
                exceptions: 1,
                connects: 1,
                last_error: LinkError::Timeout,
                status: 0,
                emcy: 0,
            }
        );
        for e in [
            LinkError::None,
            LinkError::Timeout,
            LinkError::Disconnected,
            LinkError::Exception(4),
            LinkError::Malformed,
            LinkError::Unencodable,
            LinkError::Bus,
        ] {
            assert_eq!(LinkError::from_code(e.code()), e);
        }
    }

    #[test]
    fn a_backend_thread_feeds_the_loop_without_locks() {
        let image = ProcessImage::new();
        let mut drive = ImageDrive::new(Arc::clone(&image));
        let backend = {
            let image = Arc::clone(&image);
            std::thread::spawn(move || {
                for k in 1..=1000u32 {
                    image.publish_feedback(f64::from(k), false);
                }
            })
        };
        backend.join().expect("backend");
        let r = drive.read();
        assert!(r.fresh);
        assert_eq!(r.value, 1000.0);
    }
}
