//! The sensor side of one intersection: detections → the sparse vehicle matrix X → y = A·X,
//! and the per-lane features the non-learning baselines read.
//!
//! Terminology:
//! - **detection**: one vehicle the detector sees (lane, distance to the stop line, speed).
//! - **cell**: a `cell`-metre slice of a lane, counted from the stop line; the effective range
//!   ER covers `m = ER / cell` cells.
//! - **X**: n entering lanes × m cells, the waiting vehicles per cell; **y = A·X**.
//! - **features**: waiting counts, pressures and running counts per entering lane.
//! - **pipeline**: the sensor as a state machine (handshake, then messages per observation).

pub mod features;
#[cfg(feature = "node")]
pub mod node;
pub mod pipeline;
pub mod sparse;

pub use features::{FeatureConfig, compute_features, compute_features_with, movement_shares};
pub use pipeline::{SensorConfig, SensorError, SensorPipeline, SensorStats, Streams};
