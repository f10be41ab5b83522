//! The NNFM body: lane embedding, per-phase lane attention, phase selection, two dense layers.
//!
//! As METHOD.md states it, batched over `B` (state `[B, 12, 4]`, phase one-hot `[B, 4]`):
//! 1. every segment count goes through one shared Dense(1 → 4, sigmoid); a lane's 4 segments
//!    × 4 units side by side (segment-major) make its 16-vector → `[B, 12, 16]`;
//! 2. for each phase its two lanes (`[B, 2, 16]`) pass self-attention (one layer shared by all
//!    phases: 4 heads of key size 8, projections 16 → 32 for Q, K, V and 32 → 16 for the
//!    output, as Keras' `MultiHeadAttention(num_heads=4, key_dim=8)`), and the two outputs
//!    are averaged → `[B, 4, 16]`; the `no_attention` ablation averages the two lane vectors;
//! 3. multiplying by the one-hot and summing over phases selects the chosen phase → `[B, 16]`;
//! 4. Dense(16, relu) → Dense(16, relu).
//!
//! The implementation computes the same function with less work: the one-hot only keeps the
//! chosen phase (the others are multiplied by 0, so their values and gradients never matter),
//! so the networks read just the chosen phase's lanes ([`LaneBatch`]: the caller hands them
//! over as a [`super::PhaseState`]) and embed and attend those. That makes the networks
//! independent of the intersection's shape: a phase of any number of lanes attends over its
//! lanes (steps 2–3 with `K` tokens instead of two), so one model serves intersections of
//! different shapes. With two tokens (the benchmark) the attention is written with
//! element-wise products and `softmax([s₀, s₁]) = [σ(s₀ − s₁), σ(s₁ − s₀)]`, and the mean over
//! the two outputs is taken before the (linear) output projection; any other count, or a
//! batch mixing counts, takes the general path (multi-head attention with padded lanes masked
//! out of the keys and the mean). The test `fast_path_equals_the_literal_definition` checks
//! the fast path against a literal implementation of steps 1–4, and the agent's tests check
//! that the general path equals it on two lanes.

use candle_core::{Device, Module, Tensor};
use candle_nn::Linear;
use candle_nn::ops::sigmoid;

use super::params::{ParamBuilder, ParamError};
use super::{NUM_SEGMENTS, PhaseLane};

/// Width of a lane vector: 4 segments × Dense(4).
pub(crate) const LANE_DIM: usize = NUM_SEGMENTS * EMBED_DIM;
const EMBED_DIM: usize = 4;
const HEADS: usize = 4;
const KEY_DIM: usize = 8;

/// The states as a `[B, 12, 4]` tensor (the literal definition in the tests).
#[cfg(test)]
pub(crate) fn state_tensor(
    states: &[super::SegmentState],
    device: &Device,
) -> candle_core::Result<Tensor> {
    let flat: Vec<f32> = states.iter().flatten().flatten().copied().collect();
    Tensor::from_vec(flat, (states.len(), super::NUM_LANES, NUM_SEGMENTS), device)
}

/// The batch of benchmark states and phase indices under `lanes` (the tests).
#[cfg(test)]
pub(crate) fn benchmark_batch(
    states: &[super::SegmentState],
    phases: &[usize],
    lanes: &super::PhaseLanes,
    device: &Device,
) -> LaneBatch {
    let rows: Vec<Vec<PhaseLane>> = states
        .iter()
        .zip(phases)
        .map(|(s, &p)| lanes.0[p].iter().map(|&l| s[l]).collect())
        .collect();
    let refs: Vec<&[PhaseLane]> = rows.iter().map(Vec::as_slice).collect();
    LaneBatch::new(&refs, device).unwrap()
}

/// The lanes of each sample's chosen phase, each lane its segment counts: `[K·B, 4]`
/// slot-major (every sample's first lane, then every sample's second lane, …), `K` the most
/// lanes of any sample. A sample with fewer lanes is padded with zero rows that a mask keeps
/// out of the attention and the mean.
pub(crate) struct LaneBatch {
    counts: Tensor,
    b: usize,
    k: usize,
    /// `[B, K]` 1 for a lane, 0 for padding; `None` when no sample is padded.
    valid: Option<Tensor>,
}

impl LaneBatch {
    /// The batch of `states` (each a phase's lanes, at least one).
    pub(crate) fn new(states: &[&[PhaseLane]], device: &Device) -> candle_core::Result<Self> {
        let b = states.len();
        let k = states.iter().map(|s| s.len()).max().unwrap_or(0);
        if b == 0 || states.iter().any(|s| s.is_empty()) {
            return Err(candle_core::Error::Msg(
                "a duration state needs at least one lane per sample".into(),
            ));
        }
        let mut flat = Vec::with_capacity(k * b * NUM_SEGMENTS);
        for slot in 0..k {
            for s in states {
                flat.extend_from_slice(&s.get(slot).copied().unwrap_or([0.0; NUM_SEGMENTS]));
            }
        }
        let counts = Tensor::from_vec(flat, (k * b, NUM_SEGMENTS), device)?;
        let valid = if states.iter().all(|s| s.len() == k) {
            None
        } else {
            let mask: Vec<f32> = states
                .iter()
                .flat_map(|s| (0..k).map(move |slot| f32::from(u8::from(slot < s.len()))))
                .collect();
            Some(Tensor::from_vec(mask, (b, k), device)?)
        };
        Ok(Self {
            counts,
            b,
            k,
            valid,
        })
    }
}

/// Keras-style multi-head self-attention over the two lanes of a phase.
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

    /// Lanes `[2N, 16]` (all first lanes, then all second lanes) → the mean of the two
    /// attention outputs, `[N, 16]`.
    fn forward_pair_mean(&self, lanes: &Tensor, n: usize) -> candle_core::Result<Tensor> {
        let split = |l: &Linear| -> candle_core::Result<(Tensor, Tensor)> {
            let y = l.forward(lanes)?; // [2N, 32]
            Ok((y.narrow(0, 0, n)?, y.narrow(0, n, n)?))
        };
        let (q0, q1) = split(&self.query)?;
        let (k0, k1) = split(&self.key)?;
        let (v0, v1) = split(&self.value)?;
        let scale = 1.0 / (KEY_DIM as f64).sqrt();
        // Per head: s_ij = q_i · k_j / √8 → [N, 4, 1].
        let dot = |q: &Tensor, k: &Tensor| -> candle_core::Result<Tensor> {
            (q * k)?.reshape((n, HEADS, KEY_DIM))?.sum_keepdim(2)? * scale
        };
        // Softmax over j of two scores: weight of token 0 for query i is σ(s_i0 − s_i1).
        let w0 = sigmoid(&(dot(&q0, &k0)? - dot(&q0, &k1)?)?)?;
        let w1 = sigmoid(&(dot(&q1, &k0)? - dot(&q1, &k1)?)?)?;
        // mean_i (w_i0 v0 + (1 − w_i0) v1) = v1 + ω (v0 − v1), ω = (w00 + w10) / 2.
        let omega = ((w0 + w1)? * 0.5)?;
        let v1 = v1.reshape((n, HEADS, KEY_DIM))?;
        let diff = (v0.reshape((n, HEADS, KEY_DIM))? - &v1)?;
        let mixed = (v1 + diff.broadcast_mul(&omega)?)?.reshape((n, HEADS * KEY_DIM))?;
        self.output.forward(&mixed)
    }

    /// Lanes `[B, K, 16]` with `valid` `[B, K]` → the attention outputs `[B, K, 16]`, padded
    /// keys masked out (the general path: any number of lanes per phase).
    fn forward_masked(&self, x: &Tensor, valid: &Tensor) -> candle_core::Result<Tensor> {
        let (b, k, _) = x.dims3()?;
        let heads = |l: &Linear| -> candle_core::Result<Tensor> {
            l.forward(x)?
                .reshape((b, k, HEADS, KEY_DIM))?
                .transpose(1, 2)?
                .contiguous()
        };
        let (q, key, v) = (heads(&self.query)?, heads(&self.key)?, heads(&self.value)?);
        let scale = 1.0 / (KEY_DIM as f64).sqrt();
        let scores = (q.matmul(&key.t()?.contiguous()?)? * scale)?; // [B, 4, K, K]
        let bias = ((valid - 1.0)? * 1e9)?.reshape((b, 1, 1, k))?;
        let w = candle_nn::ops::softmax(&scores.broadcast_add(&bias)?, candle_core::D::Minus1)?;
        let o = w
            .matmul(&v)?
            .transpose(1, 2)?
            .contiguous()?
            .reshape((b, k, HEADS * KEY_DIM))?;
        self.output.forward(&o)
    }
}

/// The NNFM network body (see the module docs).
pub(crate) struct Nnfm {
    embed: Linear,
    attention: Option<SelfAttention>,
    fuse1: Linear,
    fuse2: Linear,
}

impl Nnfm {
    /// Creates (or, from [`Source::Tensors`](super::params::Source), restores) the parameters
    /// under `name.*`.
    pub(crate) fn build(
        b: &mut ParamBuilder<'_>,
        name: &str,
        no_attention: bool,
    ) -> Result<Self, ParamError> {
        let embed = b.dense(&format!("{name}.embed"), 1, EMBED_DIM)?;
        let attention = if no_attention {
            None
        } else {
            Some(SelfAttention::build(b, &format!("{name}.attention"))?)
        };
        let fuse1 = b.dense(&format!("{name}.fuse1"), LANE_DIM, LANE_DIM)?;
        let fuse2 = b.dense(&format!("{name}.fuse2"), LANE_DIM, LANE_DIM)?;
        Ok(Self {
            embed,
            attention,
            fuse1,
            fuse2,
        })
    }

    /// The chosen phase's fused lane vector (steps 1–3) → `[B, 16]`. Two lanes per sample
    /// (the benchmark) take the fast path of the module docs; any other number takes the
    /// general masked attention and mean, the same function.
    pub(crate) fn phase_vector(&self, lanes: &LaneBatch) -> candle_core::Result<Tensor> {
        let (b, k) = (lanes.b, lanes.k);
        let emb = sigmoid(
            &self
                .embed
                .forward(&lanes.counts.reshape((k * b * NUM_SEGMENTS, 1))?)?,
        )?
        .reshape((k * b, LANE_DIM))?;
        if k == 2 && lanes.valid.is_none() {
            return match &self.attention {
                Some(att) => att.forward_pair_mean(&emb, b),
                None => (emb.narrow(0, 0, b)? + emb.narrow(0, b, b)?)? * 0.5,
            };
        }
        let x = emb
            .reshape((k, b, LANE_DIM))?
            .transpose(0, 1)?
            .contiguous()?; // [B, K, 16]
        let valid = match &lanes.valid {
            Some(v) => v.clone(),
            None => Tensor::ones((b, k), candle_core::DType::F32, x.device())?,
        };
        let mixed = match &self.attention {
            Some(att) => att.forward_masked(&x, &valid)?,
            None => x,
        };
        let sum = mixed.broadcast_mul(&valid.unsqueeze(2)?)?.sum(1)?; // [B, 16]
        sum.broadcast_div(&valid.sum_keepdim(1)?)
    }

    /// The chosen phases' lanes → `[B, 16]`.
    pub(crate) fn forward(&self, lanes: &LaneBatch) -> candle_core::Result<Tensor> {
        let x = self.phase_vector(lanes)?;
        self.fuse2.forward(&self.fuse1.forward(&x)?.relu()?)?.relu()
    }
}

#[cfg(test)]
mod tests {
    use candle_nn::ops::softmax;

    use super::super::params::{Params, Source};
    use super::super::{NUM_PHASES, PhaseLanes, SegmentState};
    use super::*;

    const CPU: Device = Device::Cpu;

    fn nnfm(seed: u64, no_attention: bool) -> (Nnfm, Params) {
        let mut b = ParamBuilder::new(Source::Init { seed }, "test", &CPU);
        let n = Nnfm::build(&mut b, "nnfm", no_attention).unwrap();
        (n, b.finish())
    }

    /// Seeded counts in 0..5 (a periodic pattern would give different lanes equal counts).
    fn sample_state(seed: u64) -> SegmentState {
        crate::duration::ddpg_tests::random_state(seed)
    }

    fn run(
        n: &Nnfm,
        states: &[SegmentState],
        phases: &[usize],
        lanes: &PhaseLanes,
    ) -> Vec<Vec<f32>> {
        n.forward(&benchmark_batch(states, phases, lanes, &CPU))
            .unwrap()
            .to_vec2()
            .unwrap()
    }

    fn out(n: &Nnfm, s: &SegmentState, phase: usize) -> Vec<f32> {
        run(n, &[*s], &[phase], &PhaseLanes::default()).remove(0)
    }

    /// Steps 1–4 of METHOD.md written out literally: embed all 12 lanes, general multi-head
    /// attention (matmul + softmax) over each phase's pair, mean, stack the 4 phases, multiply
    /// by the one-hot, sum, two dense layers.
    fn literal(
        n: &Nnfm,
        states: &[SegmentState],
        phases: &[usize],
        lanes: &PhaseLanes,
    ) -> Vec<Vec<f32>> {
        let b = states.len();
        let s = state_tensor(states, &CPU).unwrap();
        let all = sigmoid(&n.embed.forward(&s.reshape((b, 12, 4, 1)).unwrap()).unwrap())
            .unwrap()
            .reshape((b, 12, 16))
            .unwrap();
        let mut per_phase = Vec::new();
        for pair in lanes.0 {
            let idx = Tensor::from_vec(vec![pair[0] as u32, pair[1] as u32], 2, &CPU).unwrap();
            let x = all.index_select(&idx, 1).unwrap(); // [B, 2, 16]
            let mixed = match &n.attention {
                None => x,
                Some(att) => {
                    let heads = |l: &Linear| {
                        l.forward(&x)
                            .unwrap()
                            .reshape((b, 2, HEADS, KEY_DIM))
                            .unwrap()
                            .transpose(1, 2)
                            .unwrap()
                            .contiguous()
                            .unwrap()
                    };
                    let (q, k, v) = (heads(&att.query), heads(&att.key), heads(&att.value));
                    let scores = (q.matmul(&k.t().unwrap().contiguous().unwrap()).unwrap()
                        / (KEY_DIM as f64).sqrt())
                    .unwrap();
                    let w = softmax(&scores, 3).unwrap();
                    let o = w
                        .matmul(&v)
                        .unwrap()
                        .transpose(1, 2)
                        .unwrap()
                        .contiguous()
                        .unwrap();
                    att.output.forward(&o.reshape((b, 2, 32)).unwrap()).unwrap()
                }
            };
            per_phase.push(mixed.mean(1).unwrap()); // [B, 16]
        }
        let stacked = Tensor::stack(&per_phase, 1).unwrap(); // [B, 4, 16]
        let mut onehot = vec![0f32; b * 4];
        for (i, &p) in phases.iter().enumerate() {
            onehot[i * 4 + p] = 1.0;
        }
        let onehot = Tensor::from_vec(onehot, (b, 4, 1), &CPU).unwrap();
        let selected = stacked.broadcast_mul(&onehot).unwrap().sum(1).unwrap();
        let h = n.fuse1.forward(&selected).unwrap().relu().unwrap();
        n.fuse2
            .forward(&h)
            .unwrap()
            .relu()
            .unwrap()
            .to_vec2()
            .unwrap()
    }

    fn max_diff(a: &[Vec<f32>], b: &[Vec<f32>]) -> f32 {
        a.iter()
            .flatten()
            .zip(b.iter().flatten())
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    }

    #[test]
    fn fast_path_equals_the_literal_definition() {
        let states: Vec<_> = (0..9).map(|i| sample_state(i + 40)).collect();
        let phases = [0, 1, 2, 3, 3, 2, 1, 0, 2];
        for (no_att, seed) in [(false, 3), (false, 8), (true, 3)] {
            let (n, _) = nnfm(seed, no_att);
            for lanes in [
                PhaseLanes::default(),
                PhaseLanes([[2, 5], [7, 10], [11, 3], [6, 6]]),
            ] {
                let fast = run(&n, &states, &phases, &lanes);
                let lit = literal(&n, &states, &phases, &lanes);
                assert!(
                    max_diff(&fast, &lit) < 1e-5,
                    "no_attention {no_att}: {fast:?} vs {lit:?}"
                );
                assert!(
                    fast.iter().flatten().any(|x| *x > 0.0),
                    "all outputs are 0: the test would be empty"
                );
            }
        }
    }

    #[test]
    fn shapes_and_parameter_count() {
        for no_att in [false, true] {
            let (n, p) = nnfm(3, no_att);
            for b in [1, 7] {
                let states: Vec<_> = (0..b).map(|i| sample_state(i as u64 + 1)).collect();
                let phases: Vec<_> = (0..b).map(|i| i % 4).collect();
                let s = state_tensor(&states, &CPU).unwrap();
                assert_eq!(s.dims(), [b, 12, 4]);
                let g = benchmark_batch(&states, &phases, &PhaseLanes::default(), &CPU);
                assert_eq!(n.phase_vector(&g).unwrap().dims(), [b, 16]);
                assert_eq!(n.forward(&g).unwrap().dims(), [b, 16]);
            }
            // embed 8, attention 3·(16·32+32) + 32·16+16 = 2160, fuse 2·272.
            let expected = 8 + 2 * 272 + if no_att { 0 } else { 2160 };
            assert_eq!(p.numel(), expected);
        }
    }

    #[test]
    fn onehot_selects_only_the_chosen_phase() {
        let (n, _) = nnfm(5, false);
        let base = sample_state(1);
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
            for slot in 0..2 {
                let mut own = base;
                own[lanes[phase][slot]][0] += 4.0;
                assert_ne!(
                    out(&n, &own, phase),
                    reference,
                    "phase {phase}, lane slot {slot}"
                );
            }
            assert_ne!(out(&n, &base, (phase + 1) % 4), reference, "phase {phase}");
        }
    }

    #[test]
    fn batch_rows_are_independent() {
        let (n, _) = nnfm(6, false);
        let states: Vec<_> = (0..5).map(|i| sample_state(i + 7)).collect();
        let phases = [3, 0, 2, 1, 0];
        let batch = run(&n, &states, &phases, &PhaseLanes::default());
        for i in 0..5 {
            let single = out(&n, &states[i], phases[i]);
            assert!(max_diff(&[single], &batch[i..=i]) < 1e-6, "row {i}");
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
        let (n, _) = nnfm(5, false);
        let lanes = PhaseLanes([[2, 5], [7, 10], [0, 3], [6, 9]]);
        let base = sample_state(1);
        let mut s = base;
        s[1] = [9.0; 4]; // the default phase-1 lane, not used by this layout
        assert_eq!(run(&n, &[s], &[0], &lanes), run(&n, &[base], &[0], &lanes));
        s[5] = [9.0; 4];
        assert_ne!(run(&n, &[s], &[0], &lanes), run(&n, &[base], &[0], &lanes));
    }

    #[test]
    fn no_attention_differs_from_attention_but_shares_other_weights() {
        let (att, pa) = nnfm(11, false);
        let (mean, pm) = nnfm(11, true);
        let s = sample_state(1);
        assert_ne!(out(&att, &s, 0), out(&mean, &s, 0));
        // Per-tensor seeding: the layers both variants have start equal.
        let va = pa.flat_values();
        for (name, v) in pm.flat_values() {
            let (_, w) = va.iter().find(|(n, _)| *n == name).unwrap();
            assert_eq!(&v, w, "{name}");
        }
    }

    #[test]
    fn attention_matches_a_hand_computed_reference() {
        // Recompute phase 1's fused vector with plain loops from the layer weights.
        let (n, _) = nnfm(4, false);
        let s = sample_state(13);
        let att = n.attention.as_ref().unwrap();
        let w_embed: Vec<Vec<f32>> = n.embed.weight().to_vec2().unwrap();
        let b_embed: Vec<f32> = n.embed.bias().unwrap().to_vec1().unwrap();
        let lane_vec = |l: usize| -> Vec<f32> {
            let mut v = Vec::new();
            for &count in &s[l] {
                for (w, b) in w_embed.iter().zip(&b_embed) {
                    let z = w[0] * count + b;
                    v.push(1.0 / (1.0 + (-z).exp()));
                }
            }
            v
        };
        let x = [lane_vec(1), lane_vec(4)];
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
                    for idx in r.clone() {
                        mixed[i][idx] += e[j] / z * vv[j][idx];
                    }
                }
            }
        }
        let o: Vec<_> = mixed.iter().map(|m| dense(&att.output, m)).collect();
        let want: Vec<f32> = (0..16).map(|d| (o[0][d] + o[1][d]) / 2.0).collect();
        let g = benchmark_batch(&[s], &[0], &PhaseLanes::default(), &CPU);
        let got: Vec<f32> = n
            .phase_vector(&g)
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
