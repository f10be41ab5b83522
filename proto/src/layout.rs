//! The static description of one intersection that a sensor and its controller share: lane
//! geometry, where each movement leads, which lanes each phase serves.

use serde::{Deserialize, Serialize};

/// Geometry of one lane as a detector calibration knows it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LaneGeometry {
    /// Lane id in the roadnet (e.g. `road_0_1_0_1`).
    pub lane_id: String,
    /// Length of the lane from its start to the stop line (the trimmed lane length), metres.
    pub length: f64,
    /// Length of the road between its end points (untrimmed), metres. The reference
    /// Advanced-MP code measures its running-vehicle range from this.
    pub road_length: f64,
}

/// One intersection's layout: 12 entering lanes, 12 exiting lanes, the downstream lanes of
/// every entering lane's movement and the lanes each phase serves.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SensorLayout {
    /// Intersection name in the roadnet (e.g. `intersection_1_1`).
    pub name: String,
    /// Entering lanes, W, E, N, S × left, through, right.
    pub entering: Vec<LaneGeometry>,
    /// Exiting lanes, in the same approach order.
    pub exiting: Vec<LaneGeometry>,
    /// Per entering lane: the indices into `exiting` of the lanes of the road it leads to.
    pub downstream: Vec<[u8; 3]>,
    /// Per controllable phase 1..=4: the two entering lanes it serves (through or left).
    pub phase_lanes: Vec<[u8; 2]>,
}

/// Why a layout is unusable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LayoutError {
    /// Wrong number of lanes, downstream entries or phases.
    #[error("layout of {name}: {what} has {found} entries, expected {expected}")]
    WrongCount {
        /// Intersection name.
        name: String,
        /// Which table.
        what: &'static str,
        /// Entries found.
        found: usize,
        /// Entries expected.
        expected: usize,
    },
    /// An index points outside its table.
    #[error("layout of {name}: {what} refers to lane {index}, out of range")]
    BadIndex {
        /// Intersection name.
        name: String,
        /// Which table.
        what: &'static str,
        /// The offending index.
        index: u8,
    },
    /// A length is not a positive finite number.
    #[error("layout of {name}: lane {lane_id} has a bad length")]
    BadLength {
        /// Intersection name.
        name: String,
        /// Lane id.
        lane_id: String,
    },
}

impl SensorLayout {
    /// Number of entering lanes every controller here expects.
    pub const LANES: usize = 12;
    /// Number of controllable phases (1..=4).
    pub const PHASES: usize = 4;

    /// Checks the counts and indices, so later code can index without bounds surprises.
    pub fn validate(&self) -> Result<(), LayoutError> {
        let name = &self.name;
        let count = |what, found, expected| {
            if found == expected {
                Ok(())
            } else {
                Err(LayoutError::WrongCount {
                    name: name.clone(),
                    what,
                    found,
                    expected,
                })
            }
        };
        count("entering", self.entering.len(), Self::LANES)?;
        count("exiting", self.exiting.len(), Self::LANES)?;
        count("downstream", self.downstream.len(), Self::LANES)?;
        count("phase_lanes", self.phase_lanes.len(), Self::PHASES)?;
        let downstream = self.downstream.iter().flatten().map(|&i| ("downstream", i));
        let phases = self
            .phase_lanes
            .iter()
            .flatten()
            .map(|&i| ("phase_lanes", i));
        if let Some((what, index)) = downstream
            .chain(phases)
            .find(|&(_, i)| usize::from(i) >= Self::LANES)
        {
            return Err(LayoutError::BadIndex {
                name: name.clone(),
                what,
                index,
            });
        }
        for lane in self.entering.iter().chain(&self.exiting) {
            let ok = |v: f64| v.is_finite() && v > 0.0;
            if !ok(lane.length) || !ok(lane.road_length) {
                return Err(LayoutError::BadLength {
                    name: name.clone(),
                    lane_id: lane.lane_id.clone(),
                });
            }
        }
        Ok(())
    }

    /// The benchmark phase pairs: phase 1 = W+E through, 2 = N+S through, 3 = W+E left,
    /// 4 = N+S left.
    pub const BENCHMARK_PHASE_LANES: [[u8; 2]; 4] = [[1, 4], [7, 10], [0, 3], [6, 9]];
}
