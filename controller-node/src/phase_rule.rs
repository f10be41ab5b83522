//! The fuzzy phase rule (pick the phase with the most waiting vehicles in X_defuzi) and the
//! views of X_defuzi the later stages read: the segment-count state of Stage 2 and the queue
//! per lane for the reward (METHOD.md, Stage 1 "Fuzzy phase rule" and Stage 2 "State").

use fuzzylight_proto::{PhaseIndex, SensorLayout};

use crate::recovery::VehicleMatrix;

/// Segments per lane in the Stage 2 state (4 segments of 5 cells = 40 m on the benchmarks).
pub const SEGMENTS: usize = 4;

/// Why the rule or a view could not be computed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PhaseRuleError {
    /// No phases, or more than a [`PhaseIndex`] can number.
    #[error("phase rule: {0} phases given, expected 1..=255")]
    PhaseCount(usize),
    /// A phase refers to a lane X does not have.
    #[error("phase rule: phase {phase} serves lane {lane}, but X has {lanes} lanes")]
    BadLane {
        /// The phase (1-based).
        phase: usize,
        /// The lane.
        lane: u8,
        /// Lanes of X.
        lanes: usize,
    },
    /// The cells do not divide into the segments.
    #[error("segment state: {cells} cells per lane do not split into {segments} equal segments")]
    Segments {
        /// Cells per lane.
        cells: usize,
        /// Segments asked for.
        segments: usize,
    },
}

/// The rule's answer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PhaseDecision {
    /// The chosen green phase, 1-based (1..=phases).
    pub phase: PhaseIndex,
    /// `WV_p` per phase, index p − 1: waiting vehicles on the phase's lanes.
    pub wv: Vec<u32>,
}

/// `WV_p = Σ_{l ∈ lanes(p)} Σ_j X[l, j]` for each phase; the phase with the largest WV, ties to
/// the lower phase number. `phase_lanes[p − 1]` are phase p's lanes, any number of them (a
/// layout's [`SensorLayout::phase_lanes`], or [`SensorLayout::BENCHMARK_PHASE_LANES`]); the
/// answer's `phase` is that 1-based position, which is the roadnet phase index on the
/// benchmark and [`SensorLayout::phases`]`[p − 1].index` in general.
pub fn choose_phase<L: AsRef<[u8]>>(
    x: &VehicleMatrix,
    phase_lanes: &[L],
) -> Result<PhaseDecision, PhaseRuleError> {
    // No movement numbers: every lane is its own movement, and its queue counts.
    choose_phase_by_movement(x, phase_lanes, &[])
}

/// [`choose_phase`] counting each movement once: `WV_p = Σ_{m ∈ p} max_{l ∈ m} q(l)`, the
/// movements `p` serves by [`SensorLayout::lane_movements`] (`movement_of[l]`). A movement's
/// parallel lanes discharge side by side, so its longest queue is what its green must clear;
/// a phase is not preferred for having more lanes per movement (a three-way junction's
/// arterial green serves four through lanes, its side-street green one). Where every lane is
/// its own movement (the benchmark) this is [`choose_phase`] exactly.
pub fn choose_phase_by_movement<L: AsRef<[u8]>>(
    x: &VehicleMatrix,
    phase_lanes: &[L],
    movement_of: &[u8],
) -> Result<PhaseDecision, PhaseRuleError> {
    if phase_lanes.is_empty() || phase_lanes.len() > usize::from(u8::MAX) {
        return Err(PhaseRuleError::PhaseCount(phase_lanes.len()));
    }
    let queues = queue_per_lane(x);
    let mut wv = Vec::with_capacity(phase_lanes.len());
    let mut longest: Vec<(u8, u32)> = Vec::new();
    for (p, lanes) in phase_lanes.iter().enumerate() {
        longest.clear();
        for &lane in lanes.as_ref() {
            let q = *queues
                .get(usize::from(lane))
                .ok_or(PhaseRuleError::BadLane {
                    phase: p + 1,
                    lane,
                    lanes: x.lanes(),
                })?;
            // A lane without a movement number is its own movement.
            let m = movement_of.get(usize::from(lane)).copied();
            match m.and_then(|m| longest.iter_mut().find(|(k, _)| *k == m)) {
                Some((_, most)) => *most = (*most).max(q),
                None => longest.push((m.unwrap_or(u8::MAX), q)),
            }
        }
        wv.push(longest.iter().fold(0u32, |s, &(_, q)| s.saturating_add(q)));
    }
    let best = wv
        .iter()
        .enumerate()
        .fold(0, |best, (p, &v)| if v > wv[best] { p } else { best });
    Ok(PhaseDecision {
        phase: PhaseIndex(best as u8 + 1),
        wv,
    })
}

/// [`choose_phase`] with the benchmark phase pairs.
pub fn choose_benchmark_phase(x: &VehicleMatrix) -> Result<PhaseDecision, PhaseRuleError> {
    choose_phase(x, &SensorLayout::BENCHMARK_PHASE_LANES)
}

/// Queue per lane `q(l) = Σ_j X[l, j]` (the reward is `−Σ_l q(l)`, scaled by configuration).
pub fn queue_per_lane(x: &VehicleMatrix) -> Vec<u32> {
    (0..x.lanes())
        .map(|l| {
            x.lane(l)
                .map_or(0, |row| row.iter().fold(0u32, |s, &c| s.saturating_add(c)))
        })
        .collect()
}

/// The Stage 2 state: waiting vehicles per lane and segment, lanes × segments row-major.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SegmentState {
    lanes: usize,
    segments: usize,
    counts: Vec<u32>,
}

impl SegmentState {
    /// Rows (lanes).
    pub fn lanes(&self) -> usize {
        self.lanes
    }

    /// Columns (segments).
    pub fn segments(&self) -> usize {
        self.segments
    }

    /// Count of lane `lane`, segment `segment`.
    pub fn get(&self, lane: usize, segment: usize) -> Option<u32> {
        (lane < self.lanes && segment < self.segments)
            .then(|| self.counts[lane * self.segments + segment])
    }

    /// All counts, row-major.
    pub fn counts(&self) -> &[u32] {
        &self.counts
    }

    /// The counts as `f32`, row-major (the network's input).
    pub fn to_f32(&self) -> Vec<f32> {
        self.counts.iter().map(|&c| c as f32).collect()
    }
}

/// Groups each lane's m cells into `segments` consecutive segments of m / segments cells
/// (segment 0 nearest the stop line); m must be a multiple of `segments`.
pub fn segment_state(x: &VehicleMatrix, segments: usize) -> Result<SegmentState, PhaseRuleError> {
    let cells = x.cells();
    if segments == 0 || cells == 0 || !cells.is_multiple_of(segments) {
        return Err(PhaseRuleError::Segments { cells, segments });
    }
    let per = cells / segments;
    let mut counts = Vec::with_capacity(x.lanes() * segments);
    for l in 0..x.lanes() {
        let row = x.lane(l).unwrap_or(&[]);
        for chunk in row.chunks(per) {
            counts.push(chunk.iter().fold(0u32, |s, &c| s.saturating_add(c)));
        }
    }
    Ok(SegmentState {
        lanes: x.lanes(),
        segments,
        counts,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_movement_counts_its_longest_lane_once() {
        // Lanes 0, 1: one movement (a three-way junction's through lanes); lane 2 alone.
        let mut counts = vec![0; 3 * 4];
        for (lane, n) in [(0, 3), (1, 2), (2, 4)] {
            counts[lane * 4..lane * 4 + n].fill(1);
        }
        let x = VehicleMatrix::from_counts(3, 4, counts).unwrap();
        let phases: [&[u8]; 2] = [&[0, 1], &[2]];
        let by_lane = choose_phase(&x, &phases).unwrap();
        assert_eq!(
            (by_lane.wv.clone(), by_lane.phase),
            (vec![5, 4], PhaseIndex(1))
        );
        let by_movement = choose_phase_by_movement(&x, &phases, &[0, 0, 1]).unwrap();
        assert_eq!(
            (by_movement.wv, by_movement.phase),
            (vec![3, 4], PhaseIndex(2))
        );
        // Every lane its own movement: the per-lane rule exactly.
        let own = choose_phase_by_movement(&x, &phases, &[0, 1, 2]).unwrap();
        assert_eq!(own, by_lane);
        assert!(matches!(
            choose_phase_by_movement(&x, &[&[7u8][..]], &[0, 1, 2]),
            Err(PhaseRuleError::BadLane { lane: 7, .. })
        ));
    }

    fn x_with(entries: &[(usize, usize, u32)]) -> VehicleMatrix {
        let mut counts = vec![0; 12 * 20];
        for &(l, j, c) in entries {
            counts[l * 20 + j] = c;
        }
        VehicleMatrix::from_counts(12, 20, counts).unwrap()
    }

    #[test]
    fn picks_the_phase_with_most_waiting() {
        // Phase 2 = lanes 7 and 10 (N, S through): 3 + 2; phase 1 = lanes 1, 4: 4.
        let x = x_with(&[
            (1, 0, 1),
            (1, 1, 1),
            (4, 0, 2),
            (7, 0, 1),
            (7, 5, 2),
            (10, 3, 2),
            (0, 0, 1),
            (2, 0, 9),
        ]);
        let d = choose_benchmark_phase(&x).unwrap();
        assert_eq!(d.wv, vec![4, 5, 1, 0]);
        assert_eq!(d.phase, PhaseIndex(2));
    }

    #[test]
    fn right_turn_lanes_do_not_count() {
        // Lanes 2, 5, 8, 11 are right turns: in no phase.
        let x = x_with(&[(2, 0, 5), (5, 0, 5), (8, 0, 5), (11, 0, 5), (9, 0, 1)]);
        let d = choose_benchmark_phase(&x).unwrap();
        assert_eq!(d.wv, vec![0, 0, 0, 1]);
        assert_eq!(d.phase, PhaseIndex(4));
    }

    #[test]
    fn ties_go_to_the_lower_phase() {
        let empty = x_with(&[]);
        assert_eq!(choose_benchmark_phase(&empty).unwrap().phase, PhaseIndex(1));
        let x = x_with(&[(0, 0, 2), (6, 0, 1), (9, 1, 1)]);
        let d = choose_benchmark_phase(&x).unwrap();
        assert_eq!(d.wv, vec![0, 0, 2, 2]);
        assert_eq!(d.phase, PhaseIndex(3));
    }

    #[test]
    fn custom_phase_lanes_and_errors() {
        let x = x_with(&[(11, 0, 3), (0, 0, 1)]);
        let d = choose_phase(&x, &[[0, 1], [11, 11]]).unwrap();
        assert_eq!(d.wv, vec![1, 6]);
        assert_eq!(d.phase, PhaseIndex(2));
        assert_eq!(
            choose_phase::<[u8; 2]>(&x, &[]),
            Err(PhaseRuleError::PhaseCount(0))
        );
        assert_eq!(
            choose_phase(&x, &[[0, 12]]),
            Err(PhaseRuleError::BadLane {
                phase: 1,
                lane: 12,
                lanes: 12
            })
        );
    }

    #[test]
    fn saturating_sums_do_not_panic() {
        let x = x_with(&[(1, 0, u32::MAX), (1, 1, u32::MAX), (4, 0, 1)]);
        let d = choose_benchmark_phase(&x).unwrap();
        assert_eq!(d.wv[0], u32::MAX);
        assert_eq!(queue_per_lane(&x)[1], u32::MAX);
    }

    #[test]
    fn queues_and_segments() {
        let x = x_with(&[
            (0, 0, 1),
            (0, 4, 1),
            (0, 5, 1),
            (0, 19, 2),
            (3, 10, 1),
            (11, 14, 1),
            (11, 15, 1),
        ]);
        let q = queue_per_lane(&x);
        assert_eq!(q.len(), 12);
        assert_eq!((q[0], q[3], q[11], q[5]), (5, 1, 2, 0));
        let s = segment_state(&x, SEGMENTS).unwrap();
        assert_eq!((s.lanes(), s.segments()), (12, 4));
        assert_eq!(&s.counts()[0..4], &[2, 1, 0, 2]);
        assert_eq!(&s.counts()[12..16], &[0, 0, 1, 0]);
        assert_eq!(&s.counts()[44..48], &[0, 0, 1, 1]);
        assert_eq!(s.get(0, 3), Some(2));
        assert_eq!(s.get(12, 0), None);
        assert_eq!(s.to_f32()[3], 2.0);
        // Every segment sum adds up to the lane's queue.
        for (l, &ql) in q.iter().enumerate() {
            assert_eq!((0..4).map(|k| s.get(l, k).unwrap()).sum::<u32>(), ql);
        }
        let s5 = segment_state(&x, 5).unwrap();
        assert_eq!(&s5.counts()[0..5], &[1, 2, 0, 0, 2]);
        assert_eq!(
            segment_state(&x, 3),
            Err(PhaseRuleError::Segments {
                cells: 20,
                segments: 3
            })
        );
        assert_eq!(
            segment_state(&x, 0),
            Err(PhaseRuleError::Segments {
                cells: 20,
                segments: 0
            })
        );
    }
}
