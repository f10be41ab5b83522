//! Stage 2 of FuzzyLight: the green duration, inferred by an NNFM actor trained online by DDPG.
//!
//! The controller hands this module the recovered segment counts of its intersection and the
//! phase chosen by the fuzzy phase rule; the [`Agent`] answers with a green duration in seconds
//! and learns from the transitions the caller stores (METHOD.md, "Stage 2: duration").
//!
//! # Terms
//!
//! - **Phase state** ([`PhaseState`]): waiting vehicles per segment (4 segments of 5 cells
//!   each, 40 m per segment) of each lane the chosen phase serves, any number of lanes, taken
//!   from `X_defuzi` by the phase rule ([`phase_state`]). On the benchmark a phase serves two
//!   lanes of the 12 (W, E, N, S approach × left, through, right; [`SegmentState`] is that
//!   full state, [`benchmark_phase_state`] picks a phase's two).
//! - **NNFM**: the neural-network fuzzy membership body shared in structure (not in weights) by
//!   the actor and the critic: lane embedding, per-phase lane attention, one-hot phase
//!   selection, two dense layers.
//! - **h** (`h_fuzzi`): the actor's output in `(0, 1)`; the action of the DDPG problem.
//! - **Green** (seconds): `clip(h · refer_duration + ε, low, high)` ([`green_seconds`]), with ε
//!   Ornstein–Uhlenbeck exploration noise ([`OuNoise`]) during training only.
//! - **Round**: one exploring episode, one training pass ([`Agent::train_pass`]), one
//!   evaluation episode. The agent counts the training passes that did update the networks.
//!
//! # Determinism
//!
//! Every weight is drawn from ChaCha8 streams derived from the agent's seed and the tensor's
//! name; replay sampling has its own seeded stream. With `RAYON_NUM_THREADS=1` the same seed
//! and the same calls give bit-identical weights.

mod actor;
mod checkpoint;
mod config;
mod critic;
mod ddpg;
mod nnfm;
mod ou_noise;
mod params;
mod plain;
mod replay;

#[cfg(test)]
mod ddpg_tests;

pub use checkpoint::{
    CHECKPOINT_FORMAT_VERSION, CHECKPOINT_FORMAT_VERSIONS_READ, CheckpointError, CheckpointMeta,
    Provenance, load_meta, set_provenance,
};
pub use config::PhaseLanes;
pub use config::{ConfigError, DdpgConfig, OuConfig};
pub use ddpg::{Agent, TrainStats};
pub use ou_noise::OuNoise;
pub use replay::Transition;

/// How the actor infers a green outside training updates.
///
/// Both read the same weights and compute the same function (`plain` follows candle's
/// structure op for op, so the two agree to float rounding); training always runs on candle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
pub enum Inference {
    /// candle's tensors (the training path; about 0.45 ms per decision on one core).
    Candle,
    /// A plain-Rust forward pass over candle's weights (tens of microseconds): the nodes' and
    /// `bench`'s default since issue 16 (the same greens as candle on the shipped checkpoints).
    #[default]
    Plain,
}

impl Inference {
    /// The name `meta.json` and `--inference` use.
    pub fn name(self) -> &'static str {
        match self {
            Self::Candle => "candle",
            Self::Plain => "plain",
        }
    }
}

/// Number of entering lanes of a benchmark intersection (W, E, N, S × left, through, right).
pub const NUM_LANES: usize = 12;
/// Number of segments per lane in the state (4 × 5 cells of 8 m).
pub const NUM_SEGMENTS: usize = 4;
/// Number of green phases that get a learned duration (phases 1..4 of METHOD.md).
pub const NUM_PHASES: usize = 4;

/// Waiting vehicles per lane (row, [`NUM_LANES`]) and segment (column, [`NUM_SEGMENTS`]);
/// segment 0 is the one at the stop line.
pub type SegmentState = [[f32; NUM_SEGMENTS]; NUM_LANES];

/// One lane of a phase state: its waiting vehicles per segment (segment 0 at the stop line).
pub type PhaseLane = [f32; NUM_SEGMENTS];

/// What the duration networks read: the lanes the chosen phase serves, any number of them (two
/// on the benchmark), each its [`PhaseLane`]. The networks attend over these lanes only (the
/// one-hot phase selection of METHOD.md keeps nothing else), so one model serves
/// intersections of any shape.
pub type PhaseState = Vec<PhaseLane>;

/// Most lanes a phase state may hold.
pub const MAX_PHASE_LANES: usize = 64;

/// The phase state of a phase serving `lanes`, from the phase rule's segment counts; `None`
/// when the segments are not [`NUM_SEGMENTS`], a lane is out of range, or there is no lane
/// (or more than [`MAX_PHASE_LANES`]).
pub fn phase_state(state: &crate::phase_rule::SegmentState, lanes: &[u8]) -> Option<PhaseState> {
    if state.segments() != NUM_SEGMENTS || lanes.is_empty() || lanes.len() > MAX_PHASE_LANES {
        return None;
    }
    lanes
        .iter()
        .map(|&l| {
            let mut row = [0.0; NUM_SEGMENTS];
            for (k, x) in row.iter_mut().enumerate() {
                *x = state.get(usize::from(l), k)? as f32;
            }
            Some(row)
        })
        .collect()
}

/// The phase state of benchmark phase index `phase` (0..4) of a full benchmark state, by the
/// benchmark's phase pairs.
pub fn benchmark_phase_state(state: &SegmentState, phase: usize) -> PhaseState {
    PhaseLanes::default().0[phase % NUM_PHASES]
        .iter()
        .map(|&l| state[l])
        .collect()
}

/// [`benchmark_phase_state`] of each state and phase index.
pub fn benchmark_states(states: &[SegmentState], phases: &[usize]) -> Vec<PhaseState> {
    states
        .iter()
        .zip(phases)
        .map(|(s, &p)| benchmark_phase_state(s, p))
        .collect()
}

/// The green duration in seconds: `clip(h · refer_duration + epsilon, low, high)`.
///
/// A NaN `h` (a diverged actor) gives `low`, the safe minimum.
pub fn green_seconds(h: f32, epsilon: f32, config: &DdpgConfig) -> f32 {
    let t = h * config.refer_duration + epsilon;
    if t.is_nan() {
        config.low
    } else {
        t.clamp(config.low, config.high)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn phase_state_from_the_phase_rule() {
        use crate::phase_rule::segment_state;
        use crate::recovery::VehicleMatrix;
        // Seven lanes (any shape): a phase of three lanes reads exactly their segment sums.
        let counts: Vec<u32> = (0..7 * 20).map(|i| (i % 3) as u32).collect();
        let x = VehicleMatrix::from_counts(7, 20, counts.clone()).unwrap();
        let seg = segment_state(&x, 4).unwrap();
        let s = phase_state(&seg, &[6, 0, 3]).unwrap();
        assert_eq!(s.len(), 3);
        for (row, lane) in s.iter().zip([6, 0, 3]) {
            for (k, &v) in row.iter().enumerate() {
                let want: u32 = counts[lane * 20 + k * 5..lane * 20 + k * 5 + 5]
                    .iter()
                    .sum();
                assert_eq!(v, want as f32, "lane {lane} segment {k}");
            }
        }
        assert_eq!(phase_state(&seg, &[7]), None, "a lane X does not have");
        assert_eq!(phase_state(&seg, &[]), None, "no lane");
        let five = segment_state(&x, 5).unwrap();
        assert_eq!(
            phase_state(&five, &[0]),
            None,
            "not the networks' 4 segments"
        );
    }

    #[test]
    fn green_seconds_clips_and_handles_nan() {
        let cfg = DdpgConfig::default();
        assert_eq!(green_seconds(0.5, 0.0, &cfg), 20.0);
        assert_eq!(green_seconds(0.5, 3.0, &cfg), 23.0);
        assert_eq!(green_seconds(0.01, 0.0, &cfg), 5.0);
        assert_eq!(green_seconds(0.99, 5.0, &cfg), 40.0);
        assert_eq!(green_seconds(f32::NAN, 0.0, &cfg), 5.0);
    }
}
