//! Stage 2 of FuzzyLight: the green duration, inferred by an NNFM actor trained online by DDPG.
//!
//! The controller hands this module the recovered segment counts of its intersection and the
//! phase chosen by the fuzzy phase rule; the [`Agent`] answers with a green duration in seconds
//! and learns from the transitions the caller stores (METHOD.md, "Stage 2: duration").
//!
//! # Terms
//!
//! - **Segment state** ([`SegmentState`]): waiting vehicles per lane (12, in the order
//!   W, E, N, S approach × left, through, right) per segment (4 segments of 5 cells each,
//!   40 m per segment), taken from `X_defuzi` by the phase rule (see [`network_state`]).
//! - **Phase index**: `0..4` for the phases 1..4 of METHOD.md (phase 0, the clearance, is never
//!   given a learned duration).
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
mod replay;

#[cfg(test)]
mod ddpg_tests;

pub use checkpoint::{CHECKPOINT_FORMAT_VERSION, CheckpointError, CheckpointMeta};
pub use config::PhaseLanes;
pub use config::{ConfigError, DdpgConfig, OuConfig};
pub use ddpg::{Agent, TrainStats};
pub use ou_noise::OuNoise;
pub use replay::Transition;

/// Number of entering lanes of a benchmark intersection (W, E, N, S × left, through, right).
pub const NUM_LANES: usize = 12;
/// Number of segments per lane in the state (4 × 5 cells of 8 m).
pub const NUM_SEGMENTS: usize = 4;
/// Number of green phases that get a learned duration (phases 1..4 of METHOD.md).
pub const NUM_PHASES: usize = 4;

/// Waiting vehicles per lane (row, [`NUM_LANES`]) and segment (column, [`NUM_SEGMENTS`]);
/// segment 0 is the one at the stop line.
pub type SegmentState = [[f32; NUM_SEGMENTS]; NUM_LANES];

/// A phase-rule state that is not 12 lanes × 4 segments.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("segment state of {lanes} lanes × {segments} segments, the duration networks need 12 × 4")]
pub struct StateShapeError {
    /// Lanes of the given state.
    pub lanes: usize,
    /// Segments of the given state.
    pub segments: usize,
}

/// The network input for a [`phase_rule::SegmentState`](crate::phase_rule::SegmentState)
/// (the phase rule groups `X_defuzi` into segments).
pub fn network_state(
    state: &crate::phase_rule::SegmentState,
) -> Result<SegmentState, StateShapeError> {
    if state.lanes() != NUM_LANES || state.segments() != NUM_SEGMENTS {
        return Err(StateShapeError {
            lanes: state.lanes(),
            segments: state.segments(),
        });
    }
    let mut out = [[0.0; NUM_SEGMENTS]; NUM_LANES];
    for (row, counts) in out.iter_mut().zip(state.counts().chunks(NUM_SEGMENTS)) {
        for (x, &c) in row.iter_mut().zip(counts) {
            *x = c as f32;
        }
    }
    Ok(out)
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
    fn network_state_from_the_phase_rule() {
        use crate::phase_rule::segment_state;
        use crate::recovery::VehicleMatrix;
        let counts: Vec<u32> = (0..12 * 20).map(|i| (i % 3) as u32).collect();
        let x = VehicleMatrix::from_counts(12, 20, counts.clone()).unwrap();
        let s = network_state(&segment_state(&x, 4).unwrap()).unwrap();
        for lane in 0..12 {
            for seg in 0..4 {
                let want: u32 = counts[lane * 20 + seg * 5..lane * 20 + seg * 5 + 5]
                    .iter()
                    .sum();
                assert_eq!(s[lane][seg], want as f32, "lane {lane} segment {seg}");
            }
        }
        let x = VehicleMatrix::from_counts(12, 20, counts).unwrap();
        assert_eq!(
            network_state(&segment_state(&x, 5).unwrap()),
            Err(StateShapeError {
                lanes: 12,
                segments: 5
            })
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
