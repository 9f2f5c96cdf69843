//! Serving a simulated drive ([`ModbusPeer`]) on a real TCP socket or serial
//! line, and the pty pair that stands in for an RS-485 line in tests.

use crate::error::{DriverError, Result};
use crate::sim::peer::ModbusPeer;
use tokio_modbus::server::tcp::{Server, accept_tcp_connection};
use tokio_serial::{SerialPort, SerialStream};

/// Serves `peer` on `listener` until the future is dropped (each connection
/// on its own task, `TCP_NODELAY` set). Runs within a tokio runtime.
pub async fn serve_tcp(listener: std::net::TcpListener, peer: ModbusPeer) -> std::io::Result<()> {
    listener.set_nonblocking(true)?;
    let server = Server::new(tokio::net::TcpListener::from_std(listener)?);
    let new_service = move |_| Ok(Some(peer.clone()));
    let on_connected = move |stream: tokio::net::TcpStream, addr| {
        let new_service = new_service.clone();
        async move {
            stream.set_nodelay(true)?;
            accept_tcp_connection(stream, addr, new_service)
        }
    };
    server.serve(&on_connected, |_| {}).await
}

/// Serves `peer` on the serial stream `port` until it fails.
pub async fn serve_rtu(port: SerialStream, peer: ModbusPeer) -> std::io::Result<()> {
    tokio_modbus::server::rtu::Server::new(port)
        .serve_forever(peer)
        .await
}

/// A pseudo-terminal pair: the master end to serve on, the slave end to keep
/// open (so the master never sees a hang-up between clients), and the slave's
/// path for clients to open as a serial port. Call it within a tokio runtime.
pub fn pty_pair() -> Result<(SerialStream, SerialStream, String)> {
    let bad = |reason: String| DriverError::Config {
        what: "pty pair".into(),
        reason,
    };
    let (master, slave) = SerialStream::pair().map_err(|e| bad(e.to_string()))?;
    let path = slave
        .name()
        .ok_or_else(|| bad("the slave end has no path".into()))?;
    Ok((master, slave, path))
}

/// Opens a real serial port (8N1 at `baud`) to serve on. Call it within a
/// tokio runtime.
pub fn open_port(path: &str, baud: u32) -> Result<SerialStream> {
    SerialStream::open(&tokio_serial::new(path, baud)).map_err(|e| DriverError::Config {
        what: format!("serial port {path}"),
        reason: e.to_string(),
    })
}
