//! Modbus TCP transport: a connected client context (`TCP_NODELAY` set, so
//! a request never waits for the previous reply's ACK). The exchange loop is
//! [`super::link`].

use std::net::SocketAddr;
use tokio_modbus::client::Context;
use tokio_modbus::prelude::Slave;

/// A client context for unit `unit_id` at `address`.
pub(super) async fn connect(address: SocketAddr, unit_id: u8) -> std::io::Result<Context> {
    let stream = tokio::net::TcpStream::connect(address).await?;
    stream.set_nodelay(true)?;
    Ok(tokio_modbus::client::tcp::attach_slave(
        stream,
        Slave(unit_id),
    ))
}
