//! The `fuzzylight` binary from the outside (one test binary; each module a command or a
//! concern): the golden benchmark cells, the CLI's output and errors, `certs`,
//! `bench --record` with `replay`, and the shipped City2 checkpoint. What runs in one process without the binary is tested in
//! fuzzylight-harness.

mod certs;
mod cityflow_config;
mod cli;
mod dashboard;
mod event_log;
mod golden;
mod hardening;
mod models;
mod paper;
mod python_package;
mod recording;
mod util;
mod viewer_replay;
