//! End-to-end tests of the real `fractune` binary.

use fractune_e2e::*;
use serde_json::Value;

#[path = "e2e/arm.rs"]
mod arm;
#[path = "e2e/cia402.rs"]
mod cia402;
#[path = "e2e/daemon.rs"]
mod daemon;
#[path = "e2e/door.rs"]
mod door;
#[path = "e2e/drives.rs"]
mod drives;
#[path = "e2e/edges.rs"]
mod edges;
#[path = "e2e/fleet.rs"]
mod fleet;
#[path = "e2e/gateway.rs"]
mod gateway;
#[path = "e2e/live.rs"]
mod live;
#[path = "e2e/offline.rs"]
mod offline;
#[path = "e2e/package.rs"]
mod package;
#[path = "e2e/readme.rs"]
mod readme;
#[path = "e2e/retune.rs"]
mod retune;
