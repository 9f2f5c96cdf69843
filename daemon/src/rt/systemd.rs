//! systemd integration without a library: `sd_notify` datagrams to
//! `$NOTIFY_SOCKET` (path or abstract `@name`), and SIGTERM/SIGINT turned
//! into an orderly stop.

use std::os::unix::net::UnixDatagram;
use std::sync::atomic::{AtomicBool, Ordering};

/// Set by SIGTERM/SIGINT; the loops and the supervisor poll it.
pub static SHUTDOWN: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    // Only an atomic store: async-signal-safe.
    SHUTDOWN.store(true, Ordering::SeqCst);
}

/// Installs the SIGTERM/SIGINT handlers.
pub fn install_signal_handlers() {
    for sig in [libc::SIGTERM, libc::SIGINT] {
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
