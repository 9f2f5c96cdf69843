//! The `fractune` daemon and tools as a library: the binary's modules, so
//! that fuzz targets and benchmarks reach the decoders of outside input
//! (configuration, step CSV, persisted state, IPC requests).
//!
//! The service: `rt` (the loops), `supervisor` (retunes, gate, persistence),
//! `ipc`, `config`; what a retune leaves behind, shared by the service and
//! the tools: `report` (stage files, JSON forms, plots; the pipeline itself
//! is `fractune_tuning::autotune`); the tools: `cli` (with `csv` and `robot`
//! under the commands that use them); `files` (plant and controller files).

pub mod cli;
pub mod config;
pub mod files;
pub mod gate;
pub mod inputs;
pub mod ipc;
pub mod metrics;
pub mod present;
pub mod report;
pub mod rt;
pub mod supervisor;
