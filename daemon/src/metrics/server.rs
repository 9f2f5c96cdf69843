//! The HTTP side: `GET /metrics` on the daemon's own tokio (a current-thread
//! runtime on a thread of its own, below the loops' priority), hyper for
//! HTTP/1.1, content negotiated as Prometheus does: OpenMetrics 1.0 when the
//! scraper accepts it, else the Prometheus text format 0.0.4.

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use anyhow::{Context, Result};
use http_body_util::Full;
use hyper::body::{Bytes, Incoming};
use hyper::header::{ACCEPT, CONTENT_TYPE, HeaderValue};
use hyper::server::conn::http1;
use hyper::service::service_fn;
use hyper::{Method, Request, Response, StatusCode};
use hyper_util::rt::{TokioIo, TokioTimer};
use prometheus_client::encoding::{prometheus_text, text};
use prometheus_client::metrics::info::Info;
use prometheus_client::registry::Registry;

use super::collector::{Board, BoardCollector};

/// Connections served at once; more are closed at accept (a scraper opens one).
const MAX_CONNECTIONS: usize = 32;
/// A client must send its request headers within this.
const HEADER_TIMEOUT: Duration = Duration::from_secs(5);

const OPENMETRICS: &str = "application/openmetrics-text; version=1.0.0; charset=utf-8";
const PROMETHEUS_TEXT: &str = "text/plain; version=0.0.4; charset=utf-8";

/// A running metrics endpoint.
#[derive(Debug)]
pub struct Server {
    /// The address it listens on (the port resolved when `:0` was asked).
    pub addr: SocketAddr,
}

/// Binds `addr` now (so that a taken port fails the start, naming it) and
/// serves `/metrics` from `board` on a thread of its own.
pub fn serve(addr: SocketAddr, board: Arc<Board>) -> Result<Server> {
    let listener = std::net::TcpListener::bind(addr)
        .with_context(|| format!("metrics endpoint: cannot listen on {addr}"))?;
    listener
        .set_nonblocking(true)
        .context("metrics endpoint: non-blocking socket")?;
    let bound = listener.local_addr().context("metrics endpoint: address")?;
    let mut registry = Registry::default();
    registry.register(
        "fractune_build",
        "The daemon's version",
        Info::new(vec![("version", env!("CARGO_PKG_VERSION"))]),
    );
    registry.register_collector(Box::new(BoardCollector(board)));
    let registry = Arc::new(registry);
    fractune_drivers::runtime::spawn_on_own_thread("metrics", move || {
        accept_loop(listener, registry)
    })
    .context("metrics endpoint: thread")?;
    tracing::info!(
        event = "metrics-listening",
        "metrics: serving http://{bound}/metrics"
    );
    Ok(Server { addr: bound })
}

async fn accept_loop(listener: std::net::TcpListener, registry: Arc<Registry>) {
    let listener = match tokio::net::TcpListener::from_std(listener) {
        Ok(l) => l,
        Err(e) => {
            tracing::error!("metrics endpoint: {e}");
            return;
        }
    };
    let open = Arc::new(AtomicUsize::new(0));
    loop {
        let stream = match listener.accept().await {
            Ok((stream, _)) => stream,
            Err(e) => {
                // EMFILE and the like: wait rather than spin.
                tracing::warn!("metrics endpoint: accept: {e}");
                tokio::time::sleep(Duration::from_millis(100)).await;
                continue;
            }
        };
        if open.load(Ordering::Relaxed) >= MAX_CONNECTIONS {
            continue; // dropped: closed
        }
        open.fetch_add(1, Ordering::Relaxed);
        let registry = Arc::clone(&registry);
        let open = Arc::clone(&open);
        tokio::spawn(async move {
            let service = service_fn(move |req| {
                let registry = Arc::clone(&registry);
                async move { Ok::<_, std::convert::Infallible>(respond(&req, &registry)) }
            });
            let _ = http1::Builder::new()
                .timer(TokioTimer::new())
                .header_read_timeout(HEADER_TIMEOUT)
                .serve_connection(TokioIo::new(stream), service)
                .await;
            open.fetch_sub(1, Ordering::Relaxed);
        });
    }
}

/// Whether the scraper prefers OpenMetrics (Prometheus sends
/// `application/openmetrics-text;version=1.0.0,…;q=…`).
fn wants_openmetrics(accept: Option<&HeaderValue>) -> bool {
    accept
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.contains("application/openmetrics-text"))
}

fn respond(req: &Request<Incoming>, registry: &Registry) -> Response<Full<Bytes>> {
    let reply = |status: StatusCode, kind: &'static str, body: String| {
        let mut r = Response::new(Full::new(Bytes::from(body)));
        *r.status_mut() = status;
        r.headers_mut()
            .insert(CONTENT_TYPE, HeaderValue::from_static(kind));
        r
    };
    let plain = "text/plain; charset=utf-8";
    if req.method() != Method::GET && req.method() != Method::HEAD {
        return reply(
            StatusCode::METHOD_NOT_ALLOWED,
            plain,
            "only GET /metrics\n".into(),
        );
    }
    match req.uri().path() {
        "/metrics" => {
            let mut body = String::with_capacity(16 * 1024);
            let (kind, encoded) = if wants_openmetrics(req.headers().get(ACCEPT)) {
                (OPENMETRICS, text::encode(&mut body, registry))
            } else {
                (
                    PROMETHEUS_TEXT,
                    prometheus_text::encode(&mut body, registry),
                )
            };
            match encoded {
                Ok(()) => reply(StatusCode::OK, kind, body),
                Err(_) => reply(
                    StatusCode::INTERNAL_SERVER_ERROR,
                    plain,
                    "encoding failed\n".into(),
                ),
            }
        }
        "/" => reply(
            StatusCode::OK,
            plain,
            "fractune: metrics at /metrics\n".into(),
        ),
        _ => reply(
            StatusCode::NOT_FOUND,
            plain,
            "not found; try /metrics\n".into(),
        ),
    }
}
