//! The `fuzzylight` CLI and launcher: one-process experiments (`bench`), scenario generation,
//! the multi-process deployment (`run`). Holds no logic the nodes need.
//!
//! Terminology:
//! - **episode**: one run of the world for a number of steps under one controller.
//! - **scenario**: a roadnet + flow pair; the embedded default is the paper's City1 layout.
//! - **pipeline**: world observation → detections → sensor (features or y) → channel →
//!   controller → phase request, the same path the distributed nodes take.

pub mod certs;
pub mod cli;
pub mod engine_bench;
pub mod experiment;
pub mod keys;
pub mod launcher;
pub mod models;
pub mod plot;
pub mod recording;
pub mod recovery_bench;
pub mod run_recorder;
pub mod scenario_source;
pub mod train;
