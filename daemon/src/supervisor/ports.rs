//! The supervisor's iceoryx2 ports: the control server and the per-axis
//! event notifiers.

use super::*;

pub(super) type IpcService = iceoryx2::prelude::ipc::Service;
pub(super) type Server =
    iceoryx2::port::server::Server<IpcService, control::Request, (), control::Response, ()>;
pub(super) type ServerPorts = (
    iceoryx2::node::Node<IpcService>,
    iceoryx2::service::port_factory::request_response::PortFactory<
        IpcService,
        control::Request,
        (),
        control::Response,
        (),
    >,
    Server,
);
pub(super) type Notifier = (
    iceoryx2::service::port_factory::event::PortFactory<IpcService>,
    iceoryx2::port::notifier::Notifier<IpcService>,
);

pub(super) fn control_server(prefix: &str) -> Option<ServerPorts> {
    let made = ipc::with_retry("control service", || -> Result<ServerPorts> {
        let node = ipc::node("fractune-daemon")?;
        let svc = control::service(&node, prefix)?;
        let server = svc
            .server_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("control server: {e:?}"))?;
        Ok((node, svc, server))
    });
    made.map_err(|e| tracing::warn!("no control service: {e:#}"))
        .ok()
}

pub(super) fn notifier(
    node: &iceoryx2::node::Node<IpcService>,
    prefix: &str,
    axis: &str,
) -> Option<Notifier> {
    let made = (|| -> Result<Notifier> {
        let svc = ipc::events(node, prefix, axis)?;
        let n = svc
            .notifier_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("notifier: {e:?}"))?;
        Ok((svc, n))
    })();
    made.map_err(|e| tracing::warn!("axis {axis}: no events: {e:#}"))
        .ok()
}
