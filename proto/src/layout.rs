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

/// One green phase a controller may request, and what it serves.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LayoutPhase {
    /// Its index in the roadnet's `lightphases` (what a [`crate::PhaseRequest`] names).
    pub index: u8,
    /// The entering lanes it serves (indices into [`SensorLayout::entering`]).
    pub lanes: Vec<u8>,
    /// Steps of clearance the signal runs when it leaves this green for another.
    pub clearance_steps: u32,
}

/// One intersection's layout, of any shape: its entering and exiting lanes, the downstream
/// lanes of every entering lane's movements, and the green phases a controller chooses among
/// (in cycle order) with the lanes each serves.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SensorLayout {
    /// Intersection name in the roadnet (e.g. `intersection_1_1`).
    pub name: String,
    /// Entering lanes (on the benchmark's shape: W, E, N, S × left, through, right).
    pub entering: Vec<LaneGeometry>,
    /// Exiting lanes (on the benchmark's shape: the roads heading E, W, S, N).
    pub exiting: Vec<LaneGeometry>,
    /// Per entering lane: the indices into `exiting` of the lanes of the roads it leads to.
    pub downstream: Vec<Vec<u8>>,
    /// The green phases a controller chooses among, in cycle order.
    pub phases: Vec<LayoutPhase>,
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
        /// Entries expected (a bound or an exact number, as `expected` says).
        expected: String,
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
    /// A phase is listed twice or serves no lane.
    #[error("layout of {name}: phase {index} {what}")]
    BadPhase {
        /// Intersection name.
        name: String,
        /// The phase's roadnet index.
        index: u8,
        /// What is wrong.
        what: &'static str,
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
    /// Entering lanes of the benchmark's shape.
    pub const LANES: usize = 12;
    /// Green phases of the benchmark's protocol (1..=4).
    pub const PHASES: usize = 4;
    /// Most lanes, entering plus exiting (a [`crate::LaneIndex`] is a byte).
    pub const MAX_LANES: usize = 255;
    /// Most green phases a layout lists.
    pub const MAX_PHASES: usize = 64;

    /// Checks the counts and indices, so later code can index without bounds surprises.
    pub fn validate(&self) -> Result<(), LayoutError> {
        let name = &self.name;
        let count = |what, found: usize, ok: bool, expected: String| {
            if ok {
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
        let (n, k) = (self.entering.len(), self.exiting.len());
        count("entering", n, n >= 1, "at least 1".into())?;
        count(
            "entering + exiting",
            n + k,
            n + k <= Self::MAX_LANES,
            format!("at most {}", Self::MAX_LANES),
        )?;
        count(
            "downstream",
            self.downstream.len(),
            self.downstream.len() == n,
            n.to_string(),
        )?;
        let p = self.phases.len();
        count(
            "phases",
            p,
            (2..=Self::MAX_PHASES).contains(&p),
            format!("2 to {}", Self::MAX_PHASES),
        )?;
        let bad = |what, index| LayoutError::BadIndex {
            name: name.clone(),
            what,
            index,
        };
        for down in &self.downstream {
            count(
                "a downstream list",
                down.len(),
                down.len() <= k,
                format!("at most {k}"),
            )?;
            if let Some(&i) = down.iter().find(|&&i| usize::from(i) >= k) {
                return Err(bad("downstream", i));
            }
        }
        for (j, phase) in self.phases.iter().enumerate() {
            let phase_error = |what| LayoutError::BadPhase {
                name: name.clone(),
                index: phase.index,
                what,
            };
            if self.phases[..j].iter().any(|q| q.index == phase.index) {
                return Err(phase_error("is listed twice"));
            }
            if phase.lanes.is_empty() {
                return Err(phase_error("serves no lane"));
            }
            count(
                "a phase's lanes",
                phase.lanes.len(),
                phase.lanes.len() <= n,
                format!("at most {n}"),
            )?;
            if let Some(&i) = phase.lanes.iter().find(|&&i| usize::from(i) >= n) {
                return Err(bad("phases", i));
            }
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

    /// Each green phase's lanes, in the layout's phase order.
    pub fn phase_lanes(&self) -> Vec<&[u8]> {
        self.phases.iter().map(|p| p.lanes.as_slice()).collect()
    }

    /// Per entering lane: the number of its movement. Lanes of one road (CityFlow's lane id
    /// is `{road}_{index}`) that lead to exactly the same downstream lanes carry one movement
    /// (a three-way junction's two through lanes, say); on the benchmark's shape every lane is
    /// its own movement. Movements are numbered in order of their first lane.
    pub fn lane_movements(&self) -> Vec<u8> {
        let road = |l: usize| {
            let id = self.entering.get(l).map_or("", |g| g.lane_id.as_str());
            id.rsplit_once('_').map_or(id, |(road, _)| road)
        };
        let mut movement = vec![0u8; self.downstream.len()];
        let mut first: Vec<usize> = Vec::new();
        for (l, m) in movement.iter_mut().enumerate() {
            let same = first
                .iter()
                .position(|&f| road(f) == road(l) && self.downstream[f] == self.downstream[l]);
            *m = match same {
                Some(m) => m as u8,
                None => {
                    first.push(l);
                    // At most MAX_LANES (255) lanes, so at most 255 movements.
                    (first.len() - 1).min(usize::from(u8::MAX)) as u8
                }
            };
        }
        movement
    }

    /// The roadnet index of every green phase, in the layout's phase order.
    pub fn phase_indices(&self) -> Vec<u8> {
        self.phases.iter().map(|p| p.index).collect()
    }

    /// True when this is the benchmark's shape: 12 entering and 12 exiting lanes, and phases
    /// 1–4 in order, each serving two lanes (the layout today's checkpoints were trained on).
    pub fn is_benchmark(&self) -> bool {
        self.entering.len() == Self::LANES
            && self.exiting.len() == Self::LANES
            && self.phase_indices() == [1, 2, 3, 4]
            && self.phases.iter().all(|p| p.lanes.len() == 2)
    }

    /// The benchmark phase pairs: phase 1 = W+E through, 2 = N+S through, 3 = W+E left,
    /// 4 = N+S left.
    pub const BENCHMARK_PHASE_LANES: [[u8; 2]; 4] = [[1, 4], [7, 10], [0, 3], [6, 9]];

    /// The benchmark's phases 1–4 over `pairs` (e.g. [`Self::BENCHMARK_PHASE_LANES`]), each
    /// with the benchmark's 5-step clearance.
    pub fn benchmark_phases(pairs: &[[u8; 2]]) -> Vec<LayoutPhase> {
        pairs
            .iter()
            .zip(1u8..)
            .map(|(lanes, index)| LayoutPhase {
                index,
                lanes: lanes.to_vec(),
                clearance_steps: 5,
            })
            .collect()
    }
}
