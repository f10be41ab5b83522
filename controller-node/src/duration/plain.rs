//! The actor's forward pass in plain Rust, for inference: the same function as
//! [`super::actor::Actor::forward`] read from the same weights, without candle's per-operation
//! overhead (a tensor per layer, a dispatch per op: about 0.45 ms for one state, where the
//! arithmetic — one 256 × 256 layer and a few small ones, about 75 000 multiply-adds — takes a
//! few tens of microseconds).
//!
//! Training stays on candle (gradients, Adam); this module only reads the weights. It follows
//! the structure of the candle code exactly — the fast two-lane attention (mean taken before
//! the output projection), the general masked attention (output projection per lane, then the
//! mean) for any other number of lanes, the no-attention mean — so the two agree to float
//! rounding (the tests: within 1e-6 on random inputs; identical greens over whole episodes on
//! the shipped checkpoints, `deploy/tests/integration/models.rs`).
//!
//! IO-free and allocation-light: one forward uses a few stack buffers and one `Vec` per lane.

use std::collections::HashMap;

use candle_core::Tensor;

use super::PhaseLane;
use super::nnfm::LANE_DIM;
use super::params::ParamError;
use super::{MAX_PHASE_LANES, NUM_SEGMENTS};

const EMBED_DIM: usize = 4;
const HEADS: usize = 4;
const KEY_DIM: usize = 8;
const PROJ: usize = HEADS * KEY_DIM;
const HIDDEN: usize = 256;

/// One dense layer `y = W x + b`, `W` row-major `[out, in]` as candle's `Linear` keeps it.
#[derive(Debug, Clone)]
struct Dense {
    w: Vec<f32>,
    b: Vec<f32>,
    inputs: usize,
}

impl Dense {
    fn load(
        map: &HashMap<String, Tensor>,
        name: &str,
        inputs: usize,
        outputs: usize,
    ) -> Result<Self, ParamError> {
        Ok(Self {
            w: values(map, &format!("{name}.weight"), &[outputs, inputs])?,
            b: values(map, &format!("{name}.bias"), &[outputs])?,
            inputs,
        })
    }

    /// `y ← W x + b`.
    fn forward(&self, x: &[f32], y: &mut [f32]) {
        debug_assert_eq!(x.len(), self.inputs);
        for ((out, row), b) in y
            .iter_mut()
            .zip(self.w.chunks_exact(self.inputs))
            .zip(&self.b)
        {
            *out = dot(row, x) + b;
        }
    }
}

/// A dot product in eight independent lanes (the compiler vectorises it).
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            acc[k] += x[k] * y[k];
        }
    }
    let mut s = acc.iter().sum::<f32>();
    for (x, y) in ra.iter().zip(rb) {
        s += x * y;
    }
    s
}

fn values(
    map: &HashMap<String, Tensor>,
    name: &str,
    shape: &[usize],
) -> Result<Vec<f32>, ParamError> {
    let t = map.get(name).ok_or_else(|| ParamError::Missing {
        name: name.to_owned(),
    })?;
    if t.dims() != shape {
        return Err(ParamError::Shape {
            name: name.to_owned(),
            expected: shape.to_vec(),
            found: t.dims().to_vec(),
        });
    }
    Ok(t.flatten_all()?.to_vec1::<f32>()?)
}

fn relu(x: &mut [f32]) {
    for v in x {
        *v = v.max(0.0);
    }
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

#[derive(Debug, Clone)]
struct Attention {
    query: Dense,
    key: Dense,
    value: Dense,
    output: Dense,
}

/// The actor μθ in plain Rust (see the module docs).
#[derive(Debug, Clone)]
pub(crate) struct PlainActor {
    embed_w: [f32; EMBED_DIM],
    embed_b: [f32; EMBED_DIM],
    attention: Option<Attention>,
    fuse1: Dense,
    fuse2: Dense,
    hidden1: Dense,
    hidden2: Dense,
    out: Dense,
}

impl PlainActor {
    /// Reads the actor's tensors (as [`super::params::Params::tensors`] names them).
    pub(crate) fn from_tensors(
        map: &HashMap<String, Tensor>,
        no_attention: bool,
    ) -> Result<Self, ParamError> {
        let four = |name: &str| -> Result<[f32; EMBED_DIM], ParamError> {
            let shape: &[usize] = if name.ends_with("weight") {
                &[EMBED_DIM, 1]
            } else {
                &[EMBED_DIM]
            };
            let v = values(map, name, shape)?;
            let mut a = [0f32; EMBED_DIM];
            a.copy_from_slice(&v);
            Ok(a)
        };
        let attention = if no_attention {
            None
        } else {
            let n = "nnfm.attention";
            Some(Attention {
                query: Dense::load(map, &format!("{n}.query"), LANE_DIM, PROJ)?,
                key: Dense::load(map, &format!("{n}.key"), LANE_DIM, PROJ)?,
                value: Dense::load(map, &format!("{n}.value"), LANE_DIM, PROJ)?,
                output: Dense::load(map, &format!("{n}.output"), PROJ, LANE_DIM)?,
            })
        };
        Ok(Self {
            embed_w: four("nnfm.embed.weight")?,
            embed_b: four("nnfm.embed.bias")?,
            attention,
            fuse1: Dense::load(map, "nnfm.fuse1", LANE_DIM, LANE_DIM)?,
            fuse2: Dense::load(map, "nnfm.fuse2", LANE_DIM, LANE_DIM)?,
            hidden1: Dense::load(map, "hidden1", LANE_DIM, HIDDEN)?,
            hidden2: Dense::load(map, "hidden2", HIDDEN, HIDDEN)?,
            out: Dense::load(map, "out", HIDDEN, 1)?,
        })
    }

    /// h ∈ (0, 1) for the chosen phase's lanes; 0 (the minimum green) for a state with no lane
    /// or more than [`MAX_PHASE_LANES`], as the candle path.
    pub(crate) fn h(&self, lanes: &[PhaseLane]) -> f32 {
        if lanes.is_empty() || lanes.len() > MAX_PHASE_LANES {
            return 0.0;
        }
        let x = self.phase_vector(lanes);
        let mut f1 = [0f32; LANE_DIM];
        self.fuse1.forward(&x, &mut f1);
        relu(&mut f1);
        let mut f2 = [0f32; LANE_DIM];
        self.fuse2.forward(&f1, &mut f2);
        relu(&mut f2);
        let mut h1 = [0f32; HIDDEN];
        self.hidden1.forward(&f2, &mut h1);
        relu(&mut h1);
        let mut h2 = [0f32; HIDDEN];
        self.hidden2.forward(&h1, &mut h2);
        relu(&mut h2);
        let mut o = [0f32; 1];
        self.out.forward(&h2, &mut o);
        sigmoid(o[0])
    }

    /// A lane's 16-vector: every segment count through the shared Dense(1 → 4, sigmoid),
    /// segment-major.
    fn embed(&self, lane: &PhaseLane) -> [f32; LANE_DIM] {
        let mut e = [0f32; LANE_DIM];
        for (s, &count) in lane.iter().enumerate().take(NUM_SEGMENTS) {
            for u in 0..EMBED_DIM {
                e[s * EMBED_DIM + u] = sigmoid(count * self.embed_w[u] + self.embed_b[u]);
            }
        }
        e
    }

    /// Steps 1–3 of the NNFM: the chosen phase's fused lane vector.
    fn phase_vector(&self, lanes: &[PhaseLane]) -> [f32; LANE_DIM] {
        let emb: Vec<[f32; LANE_DIM]> = lanes.iter().map(|l| self.embed(l)).collect();
        let mut out = [0f32; LANE_DIM];
        match (&self.attention, emb.len()) {
            (None, 2) => {
                for (o, (a, b)) in out.iter_mut().zip(emb[0].iter().zip(&emb[1])) {
                    *o = (a + b) * 0.5;
                }
            }
            (None, k) => {
                for e in &emb {
                    for (o, v) in out.iter_mut().zip(e) {
                        *o += v;
                    }
                }
                for o in &mut out {
                    *o /= k as f32;
                }
            }
            (Some(att), 2) => att.pair_mean(&emb[0], &emb[1], &mut out),
            (Some(att), k) => {
                let outputs = att.general(&emb);
                for v in &outputs {
                    for (o, x) in out.iter_mut().zip(v) {
                        *o += x;
                    }
                }
                for o in &mut out {
                    *o /= k as f32;
                }
            }
        }
        out
    }
}

impl Attention {
    fn project(&self, e: &[f32; LANE_DIM]) -> ([f32; PROJ], [f32; PROJ], [f32; PROJ]) {
        let (mut q, mut k, mut v) = ([0f32; PROJ], [0f32; PROJ], [0f32; PROJ]);
        self.query.forward(e, &mut q);
        self.key.forward(e, &mut k);
        self.value.forward(e, &mut v);
        (q, k, v)
    }

    /// Per head, `q · k / √8`.
    fn score(q: &[f32; PROJ], k: &[f32; PROJ], head: usize) -> f32 {
        let r = head * KEY_DIM..(head + 1) * KEY_DIM;
        let s: f32 = q[r.clone()].iter().zip(&k[r]).map(|(a, b)| a * b).sum();
        s * (1.0 / (KEY_DIM as f64).sqrt()) as f32
    }

    /// Two lanes: the mean of the two attention outputs (the candle fast path:
    /// `v1 + ω (v0 − v1)` per head, ω the mean of the two queries' weights of lane 0, then the
    /// output projection).
    fn pair_mean(&self, e0: &[f32; LANE_DIM], e1: &[f32; LANE_DIM], out: &mut [f32; LANE_DIM]) {
        let (q0, k0, v0) = self.project(e0);
        let (q1, k1, v1) = self.project(e1);
        let mut mixed = [0f32; PROJ];
        for h in 0..HEADS {
            let w0 = sigmoid(Self::score(&q0, &k0, h) - Self::score(&q0, &k1, h));
            let w1 = sigmoid(Self::score(&q1, &k0, h) - Self::score(&q1, &k1, h));
            let omega = (w0 + w1) * 0.5;
            for d in h * KEY_DIM..(h + 1) * KEY_DIM {
                mixed[d] = v1[d] + (v0[d] - v1[d]) * omega;
            }
        }
        self.output.forward(&mixed, out);
    }

    /// Any number of lanes: each lane's attention output (softmax over every lane's key per
    /// head, then the output projection).
    fn general(&self, emb: &[[f32; LANE_DIM]]) -> Vec<[f32; LANE_DIM]> {
        let proj: Vec<_> = emb.iter().map(|e| self.project(e)).collect();
        proj.iter()
            .map(|(q, _, _)| {
                let mut o = [0f32; PROJ];
                for h in 0..HEADS {
                    let scores: Vec<f32> =
                        proj.iter().map(|(_, k, _)| Self::score(q, k, h)).collect();
                    let max = scores.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                    let exp: Vec<f32> = scores.iter().map(|s| (s - max).exp()).collect();
                    let sum: f32 = exp.iter().sum();
                    for (w, (_, _, v)) in exp.iter().zip(&proj) {
                        for d in h * KEY_DIM..(h + 1) * KEY_DIM {
                            o[d] += w / sum * v[d];
                        }
                    }
                }
                let mut y = [0f32; LANE_DIM];
                self.output.forward(&o, &mut y);
                y
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use candle_core::Device;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::super::actor::Actor;
    use super::super::config::DdpgConfig;
    use super::super::nnfm::LaneBatch;
    use super::super::params::Source;
    use super::*;

    /// An actor of Glorot weights (as a fresh one) and random biases (a fresh one has zero
    /// biases), both at the scale training leaves them.
    fn random_actor(seed: u64, no_attention: bool) -> Actor {
        let config = DdpgConfig {
            no_attention,
            ..DdpgConfig::default()
        };
        let fresh = Actor::build(&config, Source::Init { seed }, &Device::Cpu).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
        let map: HashMap<String, Tensor> = fresh
            .params
            .tensors()
            .into_iter()
            .map(|(name, t)| {
                if !name.ends_with("bias") {
                    return (name, t);
                }
                let n = t.elem_count();
                let v: Vec<f32> = (0..n).map(|_| rng.random_range(-0.2f32..0.2)).collect();
                (name, Tensor::from_vec(v, t.dims(), &Device::Cpu).unwrap())
            })
            .collect();
        Actor::build(&config, Source::Tensors(&map), &Device::Cpu).unwrap()
    }

    fn candle_h(actor: &Actor, lanes: &[PhaseLane]) -> f32 {
        let batch = LaneBatch::new(&[lanes], &Device::Cpu).unwrap();
        actor
            .forward(&batch)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap()[0]
    }

    fn random_lanes(rng: &mut ChaCha8Rng, k: usize) -> Vec<PhaseLane> {
        (0..k)
            .map(|_| std::array::from_fn(|_| f32::from(rng.random_range(0..6u8))))
            .collect()
    }

    #[test]
    fn plain_equals_candle_within_1e_6_on_random_weights_and_states() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut worst = 0f32;
        for seed in 0..6 {
            for no_attention in [false, true] {
                let actor = random_actor(seed, no_attention);
                let plain =
                    PlainActor::from_tensors(&actor.params.tensors(), no_attention).unwrap();
                // Two lanes (the benchmark, candle's fast path) and other counts (its general
                // masked path), every lane count from 1 to 5.
                for k in [2, 2, 2, 1, 3, 4, 5] {
                    for _ in 0..20 {
                        let lanes = random_lanes(&mut rng, k);
                        let (c, p) = (candle_h(&actor, &lanes), plain.h(&lanes));
                        assert!(
                            (c - p).abs() <= 1e-6,
                            "seed {seed} no_attention {no_attention} k {k}: candle {c} plain {p} on {lanes:?}"
                        );
                        worst = worst.max((c - p).abs());
                    }
                }
            }
        }
        // The comparison is not vacuous: the outputs are not all saturated at 0 or 1.
        let actor = random_actor(1, false);
        let plain = PlainActor::from_tensors(&actor.params.tensors(), false).unwrap();
        let hs: Vec<f32> = (0..50)
            .map(|_| plain.h(&random_lanes(&mut rng, 2)))
            .collect();
        assert!(hs.iter().any(|h| (0.01..0.99).contains(h)), "{hs:?}");
        assert!(worst <= 1e-6);
        eprintln!("largest |candle − plain|: {worst:e}");
    }

    #[test]
    fn an_empty_or_oversized_state_gets_h_0_as_on_candle() {
        let actor = random_actor(3, false);
        let plain = PlainActor::from_tensors(&actor.params.tensors(), false).unwrap();
        assert_eq!(plain.h(&[]), 0.0);
        assert_eq!(
            plain.h(&vec![[1.0; NUM_SEGMENTS]; MAX_PHASE_LANES + 1]),
            0.0
        );
    }

    #[test]
    fn a_missing_or_misshapen_tensor_is_named() {
        let actor = random_actor(4, false);
        let mut map = actor.params.tensors();
        map.remove("hidden2.weight");
        let e = PlainActor::from_tensors(&map, false).unwrap_err();
        assert!(e.to_string().contains("hidden2.weight"), "{e}");
        // An attention-free checkpoint read as one with attention: the attention is missing.
        let free = random_actor(4, true);
        let e = PlainActor::from_tensors(&free.params.tensors(), false).unwrap_err();
        assert!(e.to_string().contains("nnfm.attention"), "{e}");
    }
}
