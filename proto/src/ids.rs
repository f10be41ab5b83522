//! Newtypes for identifiers and units, so a lane index cannot be passed where a phase is meant.

use serde::{Deserialize, Serialize};

/// A signalised intersection: its index in the scenario's signal order (file order of the
/// roadnet's non-virtual intersections).
#[derive(
    Debug, Clone, Copy, Default, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize,
)]
pub struct IntersectionId(pub u32);

/// A lane of one intersection as its layout numbers them: the `n` entering lanes `0..n`, then
/// the exiting lanes (the benchmark: 0..12 and 12..24; see the crate docs for the order).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct LaneIndex(pub u8);

/// A phase: an index into the roadnet's light phases. Phase 0 is the clearance (right turns
/// only); 1 = W+E through, 2 = N+S through, 3 = W+E left, 4 = N+S left on the benchmark nets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct PhaseIndex(pub u8);

/// Simulation or wall time in seconds.
#[derive(Debug, Clone, Copy, PartialEq, PartialOrd, Serialize, Deserialize, Default)]
pub struct Seconds(pub f64);

impl IntersectionId {
    /// The index as a `usize`, for indexing per-intersection tables.
    pub fn index(self) -> usize {
        self.0 as usize
    }
}

impl std::fmt::Display for IntersectionId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "intersection #{}", self.0)
    }
}
