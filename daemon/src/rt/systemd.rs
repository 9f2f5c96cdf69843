//! systemd integration without a library: `sd_notify` datagrams to
//! `$NOTIFY_SOCKET` (path or abstract `@name`), and SIGTERM, SIGINT, SIGHUP
//! and SIGQUIT turned into an orderly stop (safe outputs, the report, exit 0):
//! no signal but SIGKILL leaves an output unsafe.

use std::os::unix::net::UnixDatagram;
use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};

/// Set by a stop signal; the loops and the supervisor poll it.
pub static SHUTDOWN: AtomicBool = AtomicBool::new(false);

/// The signal that asked for the stop (0: none yet).
static STOP_SIGNAL: AtomicI32 = AtomicI32::new(0);

/// The signals that stop the daemon the orderly way.
pub const STOP_SIGNALS: [libc::c_int; 4] =
    [libc::SIGTERM, libc::SIGINT, libc::SIGHUP, libc::SIGQUIT];

extern "C" fn on_signal(sig: libc::c_int) {
    // Only atomic stores: async-signal-safe.
    let _ = STOP_SIGNAL.compare_exchange(0, sig, Ordering::SeqCst, Ordering::SeqCst);
    SHUTDOWN.store(true, Ordering::SeqCst);
}

/// The name of the signal that stopped the daemon, if one did.
pub fn stop_signal() -> Option<&'static str> {
    match STOP_SIGNAL.load(Ordering::SeqCst) {
        0 => None,
        libc::SIGTERM => Some("SIGTERM"),
        libc::SIGINT => Some("SIGINT"),
        libc::SIGHUP => Some("SIGHUP"),
        libc::SIGQUIT => Some("SIGQUIT"),
        _ => Some("a signal"),
    }
}

/// Installs the handlers of [`STOP_SIGNALS`].
pub fn install_signal_handlers() {
    for sig in STOP_SIGNALS {
        // SAFETY: `action` is fully initialised (zeroed, then the handler and
        // an empty mask set) before the call; the handler only performs an
        // atomic store, which is async-signal-safe; `sigaction` does not keep
        // the pointer to `action` after returning.
        unsafe {
            let mut action: libc::sigaction = std::mem::zeroed();
            action.sa_sigaction = on_signal as extern "C" fn(libc::c_int) as usize;
            libc::sigemptyset(&mut action.sa_mask);
            action.sa_flags = libc::SA_RESTART;
            libc::sigaction(sig, &action, std::ptr::null_mut());
        }
    }
}

/// Sends one `sd_notify` message if the service manager asked for them.
pub fn notify(message: &str) {
    let Some(path) = std::env::var_os("NOTIFY_SOCKET") else {
        return;
    };
    let Ok(socket) = UnixDatagram::unbound() else {
        return;
    };
    let path = path.to_string_lossy().into_owned();
    let sent = if let Some(name) = path.strip_prefix('@') {
        use std::os::linux::net::SocketAddrExt;
        std::os::unix::net::SocketAddr::from_abstract_name(name.as_bytes())
            .and_then(|addr| socket.send_to_addr(message.as_bytes(), &addr))
    } else {
        socket.send_to(message.as_bytes(), &path)
    };
    // One warning, not one per watchdog beat.
    static WARNED: AtomicBool = AtomicBool::new(false);
    if let Err(e) = sent
        && !WARNED.swap(true, Ordering::Relaxed)
    {
        tracing::warn!("sd_notify to {path}: {e} (further failures are not logged)");
    }
}
