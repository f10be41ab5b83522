//! The NNFM body: lane embedding, per-phase lane attention, one-hot phase selection, two dense layers.
//!
//! Shapes, batched over `B`: state `[B, 12, 4]` and phase one-hot `[B, 4]` in, `[B, 16]` out.
//! 1. Every segment count goes through one shared Dense(1 → 4, sigmoid); the 4 segments × 4
//!    units of a lane are laid side by side (segment-major) → `[B, 12, 16]`.
//! 2. For each phase its two lanes (`[B, 2, 16]`) pass self-attention (one layer shared by all
//!    phases: 4 heads of key size 8, projections 16 → 32 for Q, K, V and 32 → 16 for the
//!    output, as Keras' `MultiHeadAttention(num_heads=4, key_dim=8)`), and the two outputs are
//!    averaged → `[B, 4, 16]`. The `no_attention` ablation averages the two lane vectors.
//! 3. Multiplying by the one-hot and summing over phases selects the chosen phase → `[B, 16]`.
//! 4. Dense(16, relu) → Dense(16, relu).

use candle_core::{D, Device, Module, Tensor};
use candle_nn::Linear;
use candle_nn::ops::{sigmoid, softmax};
use serde::{Deserialize, Serialize};

use super::config::ConfigError;
use super::params::{ParamBuilder, ParamError};
use super::{NUM_LANES, NUM_PHASES, NUM_SEGMENTS, SegmentState};

/// Width of a lane vector: 4 segments × Dense(4).
pub(crate) const LANE_DIM: usize = NUM_SEGMENTS * EMBED_DIM;
const EMBED_DIM: usize = 4;
const HEADS: usize = 4;
const KEY_DIM: usize = 8;

/// The two entering lanes (indices into W, E, N, S × left, through, right) of each of the
/// phases 1..4.
///
/// The default is the benchmark roadnets': phase 1 = W and E through (lanes 1, 4), phase 2 =
/// N and S through (7, 10), phase 3 = W and E left (0, 3), phase 4 = N and S left (6, 9).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct PhaseLanes(pub [[usize; 2]; NUM_PHASES]);

impl Default for PhaseLanes {
    fn default() -> Self {
        Self([[1, 4], [7, 10], [0, 3], [6, 9]])
    }
}

impl PhaseLanes {
    /// From a sensor layout's `phase_lanes` (`[[u8; 2]]`, one pair per phase 1..4).
    pub fn from_layout(phase_lanes: &[[u8; 2]]) -> Result<Self, ConfigError> {
        let pairs: [[u8; 2]; NUM_PHASES] =
            phase_lanes
                .try_into()
                .map_err(|_| ConfigError::OutOfRange {
                    field: "phase_lanes",
                    value: format!("{phase_lanes:?}"),
                    reason: "exactly 4 phases are needed",
                })?;
        let lanes = Self(pairs.map(|p| p.map(usize::from)));
        lanes.validate()?;
        Ok(lanes)
    }

    /// Every lane index must be below [`NUM_LANES`].
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.0.iter().flatten().all(|&l| l < NUM_LANES) {
            Ok(())
        } else {
            Err(ConfigError::OutOfRange {
                field: "phase_lanes",
                value: format!("{:?}", self.0),
                reason: "lane indices must be < 12",
            })
        }
    }
}

/// The states as a `[B, 12, 4]` tensor.
pub(crate) fn state_tensor(
    states: &[SegmentState],
    device: &Device,
) -> candle_core::Result<Tensor> {
    let flat: Vec<f32> = states.iter().flatten().flatten().copied().collect();
    Tensor::from_vec(flat, (states.len(), NUM_LANES, NUM_SEGMENTS), device)
}

/// The phase indices as a `[B, 4]` one-hot tensor.
///
/// # Panics
///
/// If a phase index is not below [`NUM_PHASES`] (phases come from the phase rule).
pub(crate) fn phase_onehot(phases: &[usize], device: &Device) -> candle_core::Result<Tensor> {
    let mut v = vec![0.0f32; phases.len() * NUM_PHASES];
    for (i, &p) in phases.iter().enumerate() {
        assert!(
            p < NUM_PHASES,
            "phase index {p} out of range 0..{NUM_PHASES} (phases 1..4)"
        );
        v[i * NUM_PHASES + p] = 1.0;
    }
    Tensor::from_vec(v, (phases.len(), NUM_PHASES), device)
}

/// Keras-style multi-head self-attention over a short sequence.
struct SelfAttention {
    query: Linear,
    key: Linear,
    value: Linear,
    output: Linear,
}

impl SelfAttention {
    fn build(b: &mut ParamBuilder<'_>, name: &str) -> Result<Self, ParamError> {
        let proj = HEADS * KEY_DIM;
        // Keras' Glorot fans for the EinsumDense kernels [16, 4, 8] and [4, 8, 16].
        let qkv = |b: &mut ParamBuilder<'_>, n: &str| {
            b.dense_with_fans(
                &format!("{name}.{n}"),
                LANE_DIM,
                proj,
                HEADS * LANE_DIM,
                KEY_DIM * LANE_DIM,
            )
        };
        Ok(Self {
            query: qkv(b, "query")?,
            key: qkv(b, "key")?,
            value: qkv(b, "value")?,
            output: b.dense_with_fans(
                &format!("{name}.output"),
                proj,
                LANE_DIM,
                KEY_DIM * HEADS,
                LANE_DIM * HEADS,
            )?,
        })
    }

    /// `[N, T, 16]` → `[N, T, 16]`.
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let (n, t, _) = x.dims3()?;
        let heads = |l: &Linear| -> candle_core::Result<Tensor> {
            l.forward(x)?
                .reshape((n, t, HEADS, KEY_DIM))?
                .transpose(1, 2)?
                .contiguous()
        };
        let q = (heads(&self.query)? * (1.0 / (KEY_DIM as f64).sqrt()))?;
        let k = heads(&self.key)?;
        let v = heads(&self.value)?;
        let scores = q.matmul(&k.t()?.contiguous()?)?; // [N, H, T, T]
        let weights = softmax(&scores, D::Minus1)?;
        let mixed = weights
            .matmul(&v)? // [N, H, T, K]
            .transpose(1, 2)?
            .contiguous()?
            .reshape((n, t, HEADS * KEY_DIM))?;
        self.output.forward(&mixed)
    }
}

/// The NNFM network body (see the module docs).
pub(crate) struct Nnfm {
    embed: Linear,
    attention: Option<SelfAttention>,
    fuse1: Linear,
    fuse2: Linear,
    /// `[8]` u32: the two lanes of phase 1, then of phase 2, …
    lane_index: Tensor,
}

impl Nnfm {
    /// Creates (or, from [`Source::Tensors`](super::params::Source), restores) the parameters
    /// under `name.*`.
    pub(crate) fn build(
        b: &mut ParamBuilder<'_>,
        name: &str,
        lanes: &PhaseLanes,
        no_attention: bool,
        device: &Device,
    ) -> Result<Self, ParamError> {
        let embed = b.dense(&format!("{name}.embed"), 1, EMBED_DIM)?;
        let attention = if no_attention {
            None
        } else {
            Some(SelfAttention::build(b, &format!("{name}.attention"))?)
        };
        let fuse1 = b.dense(&format!("{name}.fuse1"), LANE_DIM, LANE_DIM)?;
        let fuse2 = b.dense(&format!("{name}.fuse2"), LANE_DIM, LANE_DIM)?;
        let index: Vec<u32> = lanes.0.iter().flatten().map(|&l| l as u32).collect();
        let lane_index = Tensor::from_vec(index, NUM_PHASES * 2, device)?;
        Ok(Self {
            embed,
            attention,
            fuse1,
            fuse2,
            lane_index,
        })
    }

    /// The fused vector of every phase before selection: `[B, 12, 4]` → `[B, 4, 16]`.
    pub(crate) fn phase_vectors(&self, state: &Tensor) -> candle_core::Result<Tensor> {
        let b = state.dim(0)?;
        let lanes = sigmoid(&self.embed.forward(&state.reshape((
            b,
            NUM_LANES,
            NUM_SEGMENTS,
            1,
        ))?)?)?
        .reshape((b, NUM_LANES, LANE_DIM))?;
        let pairs = lanes
            .index_select(&self.lane_index, 1)? // [B, 8, 16]
            .reshape((b * NUM_PHASES, 2, LANE_DIM))?;
        let mixed = match &self.attention {
            Some(att) => att.forward(&pairs)?,
            None => pairs,
        };
        mixed.mean(1)?.reshape((b, NUM_PHASES, LANE_DIM))
    }

    /// `[B, 12, 4]`, `[B, 4]` → `[B, 16]`.
    pub(crate) fn forward(
        &self,
        state: &Tensor,
        phase_onehot: &Tensor,
    ) -> candle_core::Result<Tensor> {
        let selected = self
            .phase_vectors(state)?
            .broadcast_mul(&phase_onehot.unsqueeze(2)?)?
            .sum(1)?;
        self.fuse2
            .forward(&self.fuse1.forward(&selected)?.relu()?)?
            .relu()
    }
}

#[cfg(test)]
mod tests {
    use super::super::params::{Params, Source};
    use super::*;

    fn nnfm(seed: u64, no_attention: bool) -> (Nnfm, Params) {
        let mut b = ParamBuilder::new(Source::Init { seed }, "test", &Device::Cpu);
        let n = Nnfm::build(
            &mut b,
            "nnfm",
            &PhaseLanes::default(),
            no_attention,
            &Device::Cpu,
        )
        .unwrap();
        (n, b.finish())
    }

    fn state_tensor(states: &[SegmentState]) -> Tensor {
        super::state_tensor(states, &Device::Cpu).unwrap()
    }

    fn onehot(phases: &[usize]) -> Tensor {
        phase_onehot(phases, &Device::Cpu).unwrap()
    }

    /// Seeded counts in 0..5 (a periodic pattern would give different lanes equal counts).
    fn sample_state(k: f32) -> SegmentState {
        crate::duration::ddpg_tests::random_state((k * 1000.0) as u64)
    }

    fn out(n: &Nnfm, s: &SegmentState, phase: usize) -> Vec<f32> {
        n.forward(&state_tensor(&[*s]), &onehot(&[phase]))
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap()
    }

    #[test]
    fn shapes_and_parameter_count() {
        for no_att in [false, true] {
            let (n, p) = nnfm(3, no_att);
            for b in [1, 7] {
                let states: Vec<_> = (0..b).map(|i| sample_state(i as f32 + 1.0)).collect();
                let phases: Vec<_> = (0..b).map(|i| i % 4).collect();
                let s = state_tensor(&states);
                assert_eq!(n.phase_vectors(&s).unwrap().dims(), [b, 4, 16]);
                assert_eq!(n.forward(&s, &onehot(&phases)).unwrap().dims(), [b, 16]);
            }
            // embed 8, attention 3·(16·32+32) + 32·16+16 = 2160, fuse 2·272.
            let expected = 8 + 2 * 272 + if no_att { 0 } else { 2160 };
            assert_eq!(p.numel(), expected);
        }
    }

    #[test]
    fn onehot_selects_only_the_chosen_phase() {
        let (n, _) = nnfm(5, false);
        let base = sample_state(1.0);
        let lanes = PhaseLanes::default().0;
        for phase in 0..NUM_PHASES {
            let reference = out(&n, &base, phase);
            // Lanes of other phases and right-turn lanes do not matter …
            let mut other = base;
            for (p, pair) in lanes.iter().enumerate() {
                if p != phase {
                    for &l in pair {
                        other[l] = [9.0, 8.0, 7.0, 6.0];
                    }
                }
            }
            for l in [2, 5, 8, 11] {
                other[l] = [3.0; 4];
            }
            assert_eq!(out(&n, &other, phase), reference, "phase {phase}");
            // … but this phase's lanes do, and so does the phase.
            let mut own = base;
            own[lanes[phase][1]][0] += 4.0;
            assert_ne!(out(&n, &own, phase), reference, "phase {phase}");
            assert_ne!(out(&n, &base, (phase + 1) % 4), reference, "phase {phase}");
        }
    }

    #[test]
    fn default_lanes_are_the_layouts_benchmark_lanes() {
        let layout = fuzzylight_proto::SensorLayout::BENCHMARK_PHASE_LANES;
        assert_eq!(
            PhaseLanes::from_layout(&layout).unwrap(),
            PhaseLanes::default()
        );
        assert!(PhaseLanes::from_layout(&layout[..3]).is_err());
        assert!(PhaseLanes::from_layout(&[[1, 4], [7, 10], [0, 3], [6, 12]]).is_err());
    }

    #[test]
    fn lane_pairs_are_a_parameter() {
        let mut b = ParamBuilder::new(Source::Init { seed: 5 }, "test", &Device::Cpu);
        let lanes = PhaseLanes([[2, 5], [7, 10], [0, 3], [6, 9]]);
        let n = Nnfm::build(&mut b, "nnfm", &lanes, false, &Device::Cpu).unwrap();
        let base = sample_state(1.0);
        let mut s = base;
        s[1] = [9.0; 4]; // the default phase-1 lane, not used by this layout
        assert_eq!(out(&n, &s, 0), out(&n, &base, 0));
        s[5] = [9.0; 4];
        assert_ne!(out(&n, &s, 0), out(&n, &base, 0));
    }

    #[test]
    fn no_attention_differs_from_attention_but_shares_other_weights() {
        let (att, pa) = nnfm(11, false);
        let (mean, pm) = nnfm(11, true);
        let s = sample_state(1.0);
        assert_ne!(out(&att, &s, 0), out(&mean, &s, 0));
        // Per-tensor seeding: the layers both variants have start equal.
        let va = pa.flat_values();
        for (name, v) in pm.flat_values() {
            let (_, w) = va.iter().find(|(n, _)| *n == name).unwrap();
            assert_eq!(&v, w, "{name}");
        }
    }

    #[test]
    fn no_attention_is_the_mean_of_the_two_lane_vectors() {
        let (n, _) = nnfm(2, true);
        let s = sample_state(1.0);
        let v = n.phase_vectors(&state_tensor(&[s])).unwrap();
        let lanes = sigmoid(
            &n.embed
                .forward(&state_tensor(&[s]).reshape((1, 12, 4, 1)).unwrap())
                .unwrap(),
        )
        .unwrap()
        .reshape((12, 16))
        .unwrap();
        let l1: Vec<f32> = lanes.get(1).unwrap().to_vec1().unwrap();
        let l4: Vec<f32> = lanes.get(4).unwrap().to_vec1().unwrap();
        let got: Vec<f32> = v.get(0).unwrap().get(0).unwrap().to_vec1().unwrap();
        for ((g, a), b) in got.iter().zip(&l1).zip(&l4) {
            assert!((g - (a + b) / 2.0).abs() < 1e-6);
        }
    }

    #[test]
    fn attention_matches_a_hand_computed_reference() {
        // Recompute the attention of phase 1 with plain loops from the layer weights.
        let (n, _) = nnfm(4, false);
        let s = sample_state(1.3);
        let att = n.attention.as_ref().unwrap();
        let lanes = sigmoid(
            &n.embed
                .forward(&state_tensor(&[s]).reshape((1, 12, 4, 1)).unwrap())
                .unwrap(),
        )
        .unwrap()
        .reshape((12, 16))
        .unwrap();
        let x: Vec<Vec<f32>> = [1, 4]
            .iter()
            .map(|&l| lanes.get(l).unwrap().to_vec1().unwrap())
            .collect();
        let dense = |l: &Linear, v: &[f32]| -> Vec<f32> {
            let w: Vec<Vec<f32>> = l.weight().to_vec2().unwrap();
            let b: Vec<f32> = l.bias().unwrap().to_vec1().unwrap();
            w.iter()
                .zip(&b)
                .map(|(row, bi)| row.iter().zip(v).map(|(a, c)| a * c).sum::<f32>() + bi)
                .collect()
        };
        let q: Vec<_> = x.iter().map(|v| dense(&att.query, v)).collect();
        let k: Vec<_> = x.iter().map(|v| dense(&att.key, v)).collect();
        let vv: Vec<_> = x.iter().map(|v| dense(&att.value, v)).collect();
        let mut mixed = vec![vec![0.0f32; 32]; 2];
        for h in 0..HEADS {
            let r = h * KEY_DIM..(h + 1) * KEY_DIM;
            for i in 0..2 {
                let scores: Vec<f32> = (0..2)
                    .map(|j| {
                        q[i][r.clone()]
                            .iter()
                            .zip(&k[j][r.clone()])
                            .map(|(a, b)| a * b)
                            .sum::<f32>()
                            / (KEY_DIM as f32).sqrt()
                    })
                    .collect();
                let m = scores[0].max(scores[1]);
                let e: Vec<f32> = scores.iter().map(|s| (s - m).exp()).collect();
                let z: f32 = e.iter().sum();
                for j in 0..2 {
                    for (d, idx) in r.clone().enumerate() {
                        mixed[i][idx] += e[j] / z * vv[j][h * KEY_DIM + d];
                    }
                }
            }
        }
        let o: Vec<_> = mixed.iter().map(|m| dense(&att.output, m)).collect();
        let want: Vec<f32> = (0..16).map(|d| (o[0][d] + o[1][d]) / 2.0).collect();
        let got: Vec<f32> = n
            .phase_vectors(&state_tensor(&[s]))
            .unwrap()
            .get(0)
            .unwrap()
            .get(0)
            .unwrap()
            .to_vec1()
            .unwrap();
        for (g, w) in got.iter().zip(&want) {
            assert!((g - w).abs() < 1e-5, "{got:?} vs {want:?}");
        }
    }
}
