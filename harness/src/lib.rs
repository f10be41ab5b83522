//! What researchers run in one process: episodes through the same pipelines the distributed
//! nodes run (`experiment`), the training protocol and its plot (`train`, `plot`), recording
//! an episode and replaying a recording (`recording`), and the engine and recovery benchmarks
//! (`engine_bench`, `recovery_bench`), the event log and the SPaT of an episode (`event_log`,
//! `spat`). No network: everything here is library code of the crates
//! below, driven in one process.
//!
//! Terminology:
//! - **episode**: one run of the world for a number of steps under one controller.
//! - **scenario**: a roadnet + flow pair ([`fuzzylight_sim_world::Scenario`]); the embedded
//!   default is the paper's City1 layout.
//! - **pipeline**: world observation → detections → sensor (features or y) → channel →
//!   controller → phase request, the same path the distributed nodes take.

pub mod engine_bench;
pub mod event_log;
pub mod experiment;
pub mod plot;
pub mod recording;
pub mod recovery_bench;
pub mod spat;
pub mod train;
