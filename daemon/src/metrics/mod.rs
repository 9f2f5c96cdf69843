//! Fleet visibility: the daemon's state as OpenMetrics for Prometheus.
//!
//! The loops already publish their state in atomics ([`crate::rt::AxisShared`])
//! and the supervisor owns the retune state; every 100 ms the supervisor
//! copies each axis's status into a [`Board`]. A scrape reads the board and
//! the loops' period histograms on the metrics thread ([`serve`]), so the tick
//! path does no more work with a scraper than without one.

mod collector;
mod server;

pub use collector::{Board, PERIOD_BUCKETS_US};
pub use server::{Server, serve};
