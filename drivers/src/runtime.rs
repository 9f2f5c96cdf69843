//! The one way this project starts a tokio runtime: current-thread, with I/O
//! and time, each backend (or peer, or test server) on its own OS thread.

use std::future::Future;

/// A current-thread runtime with I/O and time drivers.
pub fn current_thread() -> std::io::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
}

/// Runs the future `make` returns on its own current-thread runtime on a new
/// thread named `name`; the handle yields its output (`None`: the runtime
/// could not start).
pub fn spawn_on_own_thread<F, Fut>(
    name: &str,
    make: F,
) -> std::io::Result<std::thread::JoinHandle<Option<Fut::Output>>>
where
    F: FnOnce() -> Fut + Send + 'static,
    Fut: Future,
    Fut::Output: Send + 'static,
{
    std::thread::Builder::new()
        .name(name.to_string())
        .spawn(move || current_thread().ok().map(|rt| rt.block_on(make())))
}
