//! Vigil's change-detection agent: the daemon library behind `vigil-agent` and the operator
//! CLI `vigil`.
//!
//! Organised by pipeline stage, data flowing one way: [`ingest`] (take and validate frames
//! from shared memory) → [`keyframe`] (drop redundant frames) → later stages. [`mission`]
//! wires the stages for a run and owns the loop; [`control`] answers the control service;
//! [`status`] holds the counters everyone reports. Stages never import `mission`, `control`
//! or the CLI.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))]

// The in-process mission tests include the loopback VLM servers of the multi-process harness
// (`tests/src/vlm_server.rs`), which name this crate `agent`.
#[cfg(test)]
extern crate self as agent;

pub mod api;
pub mod archive;
pub mod change;
pub mod client;
pub mod clock;
pub mod cluster;
pub mod codec;
pub mod config;
pub mod control;
pub mod doorbell;
pub mod fusion;
pub mod images;
pub mod ingest;
pub mod keyframe;
pub mod logging;
pub mod memory;
pub mod mission;
pub mod notify;
pub mod ratelog;
pub mod record;
pub mod registration;
pub mod report;
pub mod status;
pub mod verdicts;
pub mod vlm;

/// Agent software version (the crate version).
pub const VERSION: &str = env!("CARGO_PKG_VERSION");
