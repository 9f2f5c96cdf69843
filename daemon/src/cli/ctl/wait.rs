//! Waiting on a daemon: a listener on an axis's events, and a wait for a
//! status to hold that wakes on them.

use super::request;
use crate::ipc;
use crate::ipc::control::{self, Kind, RetuneState};
use anyhow::{Result, anyhow, bail};
use std::time::{Duration, Instant};

pub(super) type Listener = (
    iceoryx2::node::Node<iceoryx2::prelude::ipc::Service>,
    iceoryx2::service::port_factory::event::PortFactory<iceoryx2::prelude::ipc::Service>,
    iceoryx2::port::listener::Listener<iceoryx2::prelude::ipc::Service>,
);

/// A listener on the axis's events, created before the request it waits on.
pub(super) fn listen(prefix: &str, axis: &str) -> Result<Listener> {
    let node = ipc::node(&format!("fractune-ctl-ev-{}", std::process::id()))?;
    let svc = ipc::events(&node, prefix, axis)?;
    let listener = svc
        .listener_builder()
        .create()
        .map_err(|e| anyhow!("event listener: {e:?}"))?;
    Ok((node, svc, listener))
}

/// Waits until `done(status)` holds, woken by events (and checking the status
/// at least every second, so a lost wakeup costs a second, not the wait).
pub(super) fn wait_for(
    prefix: &str,
    axis: &str,
    listener: &Listener,
    timeout: Duration,
    done: impl Fn(&control::Response) -> bool,
) -> Result<control::Response> {
    let start = Instant::now();
    loop {
        let status = request(prefix, Kind::Status, axis, 0.0)?;
        if done(&status) {
            return Ok(status);
        }
        if start.elapsed() > timeout {
            bail!(
                "still waiting on `{axis}` after {:.0} s (retune {}, message: {})",
                timeout.as_secs_f64(),
                RetuneState::name_of(status.retune.state),
                control::unpack(&status.message)
            );
        }
        listener
            .2
            .timed_wait(|_| {}, Duration::from_secs(1))
            .map_err(|e| anyhow!("waiting for events: {e:?}"))?;
    }
}
