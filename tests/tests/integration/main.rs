//! Every integration test of fuzzylight-tests, in one test binary (one link, one process):
//!
//! - `any_intersection`: every controller on the foreign roadnets, across processes;
//! - `e2e`: end-to-end runs across real node processes (world, channel, sensors, controllers);
//! - `recording`: `fuzzylight run --record` across processes, replayed to the same decisions;
//! - `spat`: the world node's SPaT on zenoh, as the in-process run derives it;
//! - `metrics`: every node's `/metrics`, `/healthz`, `/readyz` during a run;
//! - `notify`: the nodes' systemd notifications (READY, WATCHDOG, STOPPING);
//! - `operator`: the faults an operator met (waiting for a router, stopping, exit 2 on bad
//!   input, `--print-config`'s sources, an intersection the world does not have);
//! - `privacy`: the default run is closed to a second local user (socket, files, memory);
//! - `deploy_files`: the operators' files under `deploy/` parse, validate and verify;
//! - `common`: what they share (the node binary, launch options, waits, comparisons).
//!
//! Run one module with a filter, e.g. `cargo test --release --workspace --test integration
//! e2e::`. Tests run in parallel threads of this process: each deployment has a scope, a port
//! and a log directory of its own, each test's scratch directory is named after the test, and
//! no test sets an environment variable of this process (children get theirs on their
//! `Command`).

mod any_intersection;
mod common;
mod deploy_files;
mod e2e;
mod event_log;
mod metrics;
mod notify;
mod operator;
mod privacy;
mod recording;
mod spat;
