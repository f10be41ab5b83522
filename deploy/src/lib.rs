//! The `fuzzylight` CLI (`cli`), the multi-process launcher (`launcher`, with `run_recorder`
//! for `run --record`), provisioning (`keys`, `certs`), the shipped checkpoint (`models`) and the paper's tables
//! (`paper`, which runs `fuzzylight train` and `bench` as processes).
//! Holds no logic the nodes need: what runs in one process is `fuzzylight_harness`, what runs in
//! the node processes the node crates.

pub mod certs;
pub mod cli;
pub mod isolation;
pub mod keys;
pub mod launcher;
pub mod models;
pub mod node_replay;
pub mod paper;
pub mod run_recorder;
