//! The `fractune` daemon and tools as a library: the binary's modules, so
//! that fuzz targets and benchmarks reach the decoders of outside input
//! (configuration, step CSV, persisted state, IPC requests).

pub mod autotune;
pub mod cli;
pub mod config;
pub mod csv;
pub mod files;
pub mod ipc;
pub mod plot;
pub mod robot;
pub mod rt;
pub mod supervisor;
