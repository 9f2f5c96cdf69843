//! Modbus TCP drive backend: its own thread runs a tokio current-thread
//! runtime that, every period, reads the feedback register(s) and writes the
//! latest command, meeting the loop in a [`ProcessImage`]. A dead link
//! (connect failure, timeout, transport error) reconnects with a doubling
//! backoff; a Modbus exception is counted and the link kept.

use super::map::{Register, Table};
use crate::drive::{ImageDrive, ProcessImage};
use crate::error::{DriverError, Result};
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;
use tokio_modbus::client::{Context, Reader, Writer};
use tokio_modbus::prelude::Slave;

/// Settings of one Modbus TCP drive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TcpSettings {
    /// The drive's address.
    pub address: SocketAddr,
    /// Modbus unit id.
    pub unit_id: u8,
    /// Exchange period (read feedback, write command).
    pub period: Duration,
    /// Per-request timeout.
    pub timeout: Duration,
    /// Where the feedback is.
    pub feedback: Register,
    /// Where the command goes (a holding register).
    pub command: Register,
}

/// The running backend; stops and joins its thread when dropped.
#[derive(Debug)]
pub struct TcpBackend {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Drop for TcpBackend {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Starts the backend; returns the loop's end of its process image.
pub fn start(settings: TcpSettings) -> Result<(ImageDrive, TcpBackend)> {
    settings.feedback.validate("feedback", false)?;
    settings.command.validate("command", true)?;
    if settings.period.is_zero() || settings.timeout.is_zero() {
        return Err(DriverError::Config {
            what: "Modbus TCP drive".into(),
            reason: "period and timeout must be positive".into(),
        });
    }
    let image = ProcessImage::new();
    let stop = Arc::new(AtomicBool::new(false));
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| DriverError::Config {
            what: "Modbus TCP drive".into(),
            reason: format!("cannot start its runtime: {e}"),
        })?;
    let (img, halt) = (Arc::clone(&image), Arc::clone(&stop));
    let thread = std::thread::Builder::new()
        .name(format!("modbus-{}", settings.address))
        .spawn(move || runtime.block_on(run(settings, &img, &halt)))
        .map_err(|e| DriverError::Config {
            what: "Modbus TCP drive".into(),
            reason: format!("cannot start its thread: {e}"),
        })?;
    Ok((
        ImageDrive::new(image),
        TcpBackend {
            stop,
            thread: Some(thread),
        },
    ))
}

/// What one exchange found.
enum Outcome {
    Ok,
    /// The drive answered with a Modbus exception: the link is fine.
    Exception,
    /// Timeout or transport error: reconnect.
    LinkDown,
}

async fn run(s: TcpSettings, image: &ProcessImage, stop: &AtomicBool) {
    let mut backoff = Duration::from_millis(10);
    while !stop.load(Ordering::Relaxed) {
        let connected = tokio::time::timeout(s.timeout * 10, connect(&s)).await;
        let Ok(Ok(mut ctx)) = connected else {
            image.set_connected(false);
            image.count_error();
            tokio::time::sleep(backoff).await;
            backoff = (backoff * 2).min(Duration::from_secs(1));
            continue;
        };
        image.set_connected(true);
        backoff = Duration::from_millis(10);
        let mut tick = tokio::time::interval(s.period);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        let mut last_command = 0;
        while !stop.load(Ordering::Relaxed) {
            tick.tick().await;
            let read = exchange_feedback(&s, &mut ctx, image).await;
            let (u, seq) = image.take_command();
            let write = if seq != last_command {
                last_command = seq;
                exchange_command(&s, &mut ctx, u).await
            } else {
                Outcome::Ok
            };
            for o in [&read, &write] {
                if !matches!(o, Outcome::Ok) {
                    image.count_error();
                }
            }
            if matches!(read, Outcome::LinkDown) || matches!(write, Outcome::LinkDown) {
                image.set_connected(false);
                break;
            }
        }
    }
    image.set_connected(false);
}

async fn connect(s: &TcpSettings) -> std::io::Result<Context> {
    let stream = tokio::net::TcpStream::connect(s.address).await?;
    stream.set_nodelay(true)?;
    Ok(tokio_modbus::client::tcp::attach_slave(
        stream,
        Slave(s.unit_id),
    ))
}

async fn exchange_feedback(s: &TcpSettings, ctx: &mut Context, image: &ProcessImage) -> Outcome {
    let r = &s.feedback;
    let reply = match r.table {
        Table::Input => {
            tokio::time::timeout(s.timeout, ctx.read_input_registers(r.address, r.words())).await
        }
        Table::Holding => {
            tokio::time::timeout(s.timeout, ctx.read_holding_registers(r.address, r.words())).await
        }
    };
    match reply {
        Ok(Ok(Ok(words))) => match r.decode(&words) {
            Ok(v) => {
                image.publish_feedback(v, false);
                Outcome::Ok
            }
            // A malformed reply: counted, the link kept.
            Err(_) => Outcome::Exception,
        },
        Ok(Ok(Err(_exception))) => Outcome::Exception,
        Ok(Err(_)) | Err(_) => Outcome::LinkDown,
    }
}

async fn exchange_command(s: &TcpSettings, ctx: &mut Context, u: f64) -> Outcome {
    let Ok(words) = s.command.encode(u) else {
        return Outcome::Exception;
    };
    match tokio::time::timeout(
        s.timeout,
        ctx.write_multiple_registers(s.command.address, &words),
    )
    .await
    {
        Ok(Ok(Ok(()))) => Outcome::Ok,
        Ok(Ok(Err(_exception))) => Outcome::Exception,
        Ok(Err(_)) | Err(_) => Outcome::LinkDown,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drive::Drive;
    use crate::modbus::map::{ValueType, WordOrder};
    use std::sync::atomic::AtomicU32;
    use tokio_modbus::prelude::{ExceptionCode, Request, Response, SlaveRequest};
    use tokio_modbus::server::tcp::{Server, accept_tcp_connection};

    /// A drive whose input registers 0-1 hold `value` (f32, high word first);
    /// holding registers 0-1 take the command; any other address is an exception.
    #[derive(Clone)]
    struct Peer {
        value: Arc<AtomicU32>,
        command: Arc<AtomicU32>,
    }

    impl tokio_modbus::server::Service for Peer {
        type Request = SlaveRequest<'static>;
        type Response = Response;
        type Exception = ExceptionCode;
        type Future = std::future::Ready<std::result::Result<Response, ExceptionCode>>;
        fn call(&self, req: Self::Request) -> Self::Future {
            std::future::ready(match req.request {
                Request::ReadInputRegisters(0, 2) => {
                    let b = self.value.load(Ordering::Relaxed);
                    Ok(Response::ReadInputRegisters(vec![
                        (b >> 16) as u16,
                        b as u16,
                    ]))
                }
                Request::WriteMultipleRegisters(0, words) if words.len() == 2 => {
                    let b = (u32::from(words[0]) << 16) | u32::from(words[1]);
                    self.command.store(b, Ordering::Relaxed);
                    Ok(Response::WriteMultipleRegisters(0, 2))
                }
                _ => Err(ExceptionCode::IllegalDataAddress),
            })
        }
    }

    fn f32_reg(table: Table, address: u16) -> Register {
        Register {
            table,
            address,
            kind: ValueType::F32,
            word_order: WordOrder::HighFirst,
            scale: 1.0,
            offset: 0.0,
        }
    }

    /// Serves `peer` on an ephemeral loopback port (its own runtime thread).
    fn serve(peer: Peer) -> SocketAddr {
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .expect("runtime");
            rt.block_on(async move {
                let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
                    .await
                    .expect("bind");
                tx.send(listener.local_addr().expect("addr")).expect("send");
                let server = Server::new(listener);
                let new_service = move |_| Ok(Some(peer.clone()));
                let on_connected = move |stream, addr| {
                    let new_service = new_service.clone();
                    async move { accept_tcp_connection(stream, addr, new_service) }
                };
                let _ = server.serve(&on_connected, |_| {}).await;
            });
        });
        rx.recv().expect("address")
    }

    fn wait(mut cond: impl FnMut() -> bool) -> bool {
        for _ in 0..400 {
            if cond() {
                return true;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        false
    }

    #[test]
    fn feedback_and_commands_cross_a_real_tcp_link() {
        let peer = Peer {
            value: Arc::new(AtomicU32::new(1.25f32.to_bits())),
            command: Arc::new(AtomicU32::new(0)),
        };
        let address = serve(peer.clone());
        let (mut drive, _backend) = start(TcpSettings {
            address,
            unit_id: 1,
            period: Duration::from_millis(2),
            timeout: Duration::from_millis(100),
            feedback: f32_reg(Table::Input, 0),
            command: f32_reg(Table::Holding, 0),
        })
        .expect("starts");
        assert!(wait(|| drive.read().value == 1.25), "feedback arrives");
        assert!(drive.health().connected);
        peer.value.store((-3.5f32).to_bits(), Ordering::Relaxed);
        assert!(wait(|| {
            let r = drive.read();
            r.fresh && r.value == -3.5
        }));
        drive.write(0.75);
        assert!(wait(|| f32::from_bits(
            peer.command.load(Ordering::Relaxed)
        ) == 0.75));
        assert_eq!(drive.health().errors, 0);
    }

    #[test]
    fn exceptions_are_counted_and_a_dead_peer_is_retried() {
        let peer = Peer {
            value: Arc::new(AtomicU32::new(0)),
            command: Arc::new(AtomicU32::new(0)),
        };
        let address = serve(peer);
        // Feedback from an address the peer refuses: exceptions, link kept.
        let (drive, backend) = start(TcpSettings {
            address,
            unit_id: 1,
            period: Duration::from_millis(2),
            timeout: Duration::from_millis(100),
            feedback: f32_reg(Table::Input, 40),
            command: f32_reg(Table::Holding, 0),
        })
        .expect("starts");
        assert!(wait(|| drive.health().errors >= 5));
        assert!(drive.health().connected, "an exception is not a dead link");
        drop(backend);
        // Nobody listens: not connected, errors counted, no panic.
        let closed = {
            let l = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
            l.local_addr().expect("addr")
        };
        let (mut drive, _backend) = start(TcpSettings {
            address: closed,
            unit_id: 1,
            period: Duration::from_millis(2),
            timeout: Duration::from_millis(20),
            feedback: f32_reg(Table::Input, 0),
            command: f32_reg(Table::Holding, 0),
        })
        .expect("starts");
        assert!(wait(|| drive.health().errors >= 2));
        assert!(!drive.health().connected);
        assert!(!drive.read().fresh);
    }

    #[test]
    fn a_bad_map_is_refused_up_front() {
        let e = start(TcpSettings {
            address: "127.0.0.1:1".parse().expect("addr"),
            unit_id: 1,
            period: Duration::from_millis(1),
            timeout: Duration::from_millis(1),
            feedback: f32_reg(Table::Input, 0),
            command: f32_reg(Table::Input, 0),
        })
        .expect_err("a command in the input registers")
        .to_string();
        assert!(e.contains("holding registers"), "{e}");
    }
}
