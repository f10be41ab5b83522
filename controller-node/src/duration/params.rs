//! Named network parameters in a fixed order: seeded Glorot initialisation, copies, soft updates.
//!
//! candle's `Device::set_seed` does not work on the CPU, so every weight is drawn here from
//! ChaCha8: one stream per tensor, keyed by the run's seed and the tensor's full name, so adding
//! or dropping a layer (the `no_attention` ablation) leaves every other layer's initial values
//! unchanged.

use std::collections::HashMap;

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::Linear;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Where the values of the parameters come from while a network is built.
pub(crate) enum Source<'a> {
    /// Fresh values: Glorot-uniform weights (as Keras' defaults), zero biases.
    Init {
        /// The run's seed.
        seed: u64,
    },
    /// Copies of existing tensors, by name (target networks, checkpoints).
    Tensors(&'a HashMap<String, Tensor>),
}

/// Why a network could not take its values from a [`Source::Tensors`] map.
#[derive(Debug, thiserror::Error)]
pub(crate) enum ParamError {
    #[error("tensor `{name}` is missing")]
    Missing { name: String },
    #[error("tensor `{name}` has shape {found:?}, expected {expected:?}")]
    Shape {
        name: String,
        expected: Vec<usize>,
        found: Vec<usize>,
    },
    #[error("tensor `{name}` has dtype {found:?}, expected F32")]
    DType { name: String, found: DType },
    #[error("tensor operation failed")]
    Candle(#[from] candle_core::Error),
}

/// Builds the parameters of one network, layer by layer.
pub(crate) struct ParamBuilder<'a> {
    source: Source<'a>,
    /// Distinguishes networks of the same run in the initialisation streams ("actor", "critic").
    network: &'static str,
    device: Device,
    entries: Vec<(String, Var)>,
}

/// The parameters of one network in creation order. The tensors inside the network's layers
/// share storage with these variables, so setting a variable changes the layer.
#[derive(Debug)]
pub(crate) struct Params {
    entries: Vec<(String, Var)>,
}

/// FNV-1a, a stable 64-bit hash (std's hashers are not guaranteed stable across releases).
fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// How a fresh tensor is initialised.
#[derive(Clone, Copy)]
enum Init {
    Zeros,
    GlorotUniform { fan_in: usize, fan_out: usize },
}

impl<'a> ParamBuilder<'a> {
    pub(crate) fn new(source: Source<'a>, network: &'static str, device: &Device) -> Self {
        Self {
            source,
            network,
            device: device.clone(),
            entries: Vec::new(),
        }
    }

    fn tensor(&mut self, name: &str, shape: &[usize], init: Init) -> Result<Tensor, ParamError> {
        let var = match &self.source {
            Source::Init { seed } => {
                let numel: usize = shape.iter().product();
                let data: Vec<f32> = match init {
                    Init::Zeros => vec![0.0; numel],
                    Init::GlorotUniform { fan_in, fan_out } => {
                        let limit = (6.0 / (fan_in + fan_out) as f64).sqrt() as f32;
                        let mut rng = ChaCha8Rng::seed_from_u64(*seed);
                        rng.set_stream(fnv1a64(format!("{}/{name}", self.network).as_bytes()));
                        (0..numel)
                            .map(|_| (2.0 * rng.random::<f32>() - 1.0) * limit)
                            .collect()
                    }
                };
                Var::from_vec(data, shape, &self.device)?
            }
            Source::Tensors(map) => {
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
                if t.dtype() != DType::F32 {
                    return Err(ParamError::DType {
                        name: name.to_owned(),
                        found: t.dtype(),
                    });
                }
                // `detach` drops the variable flag, so `from_tensor` copies into fresh storage.
                Var::from_tensor(&t.detach().to_device(&self.device)?)?
            }
        };
        let tensor = var.as_tensor().clone();
        self.entries.push((name.to_owned(), var));
        Ok(tensor)
    }

    /// A dense layer `in_dim → out_dim` (weight `[out, in]`, bias `[out]`) with the usual fans.
    pub(crate) fn dense(
        &mut self,
        name: &str,
        in_dim: usize,
        out_dim: usize,
    ) -> Result<Linear, ParamError> {
        self.dense_with_fans(name, in_dim, out_dim, in_dim, out_dim)
    }

    /// A dense layer whose Glorot limit uses the given fans (Keras computes other fans for the
    /// 3-d kernels of `MultiHeadAttention`).
    pub(crate) fn dense_with_fans(
        &mut self,
        name: &str,
        in_dim: usize,
        out_dim: usize,
        fan_in: usize,
        fan_out: usize,
    ) -> Result<Linear, ParamError> {
        let w = self.tensor(
            &format!("{name}.weight"),
            &[out_dim, in_dim],
            Init::GlorotUniform { fan_in, fan_out },
        )?;
        let b = self.tensor(&format!("{name}.bias"), &[out_dim], Init::Zeros)?;
        Ok(Linear::new(w, Some(b)))
    }

    pub(crate) fn finish(self) -> Params {
        Params {
            entries: self.entries,
        }
    }
}

impl Params {
    /// The variables, for an optimiser.
    pub(crate) fn vars(&self) -> Vec<Var> {
        self.entries.iter().map(|(_, v)| v.clone()).collect()
    }

    /// Name → current value, sharing storage with the variables (copy before mutating).
    pub(crate) fn tensors(&self) -> HashMap<String, Tensor> {
        self.entries
            .iter()
            .map(|(n, v)| (n.clone(), v.as_tensor().clone()))
            .collect()
    }

    /// Whether a tensor of this name belongs to the network.
    pub(crate) fn contains(&self, name: &str) -> bool {
        self.entries.iter().any(|(n, _)| n == name)
    }

    /// `self ← τ · online + (1 − τ) · self`, tensor by tensor.
    pub(crate) fn soft_update_from(&self, online: &Params, tau: f64) -> candle_core::Result<()> {
        assert_eq!(
            self.entries.len(),
            online.entries.len(),
            "soft update between networks of different structure"
        );
        for ((name, target), (online_name, src)) in self.entries.iter().zip(&online.entries) {
            assert_eq!(
                name, online_name,
                "soft update between networks of different structure"
            );
            let next = ((src.as_tensor() * tau)? + (target.as_tensor() * (1.0 - tau))?)?;
            target.set(&next)?;
        }
        Ok(())
    }

    /// Every value as raw f32s, in order: for exact comparisons.
    #[cfg(test)]
    pub(crate) fn flat_values(&self) -> Vec<(String, Vec<f32>)> {
        self.entries
            .iter()
            .map(|(n, v)| {
                let data = v.as_tensor().flatten_all().and_then(|t| t.to_vec1::<f32>());
                (n.clone(), data.expect("f32 parameter"))
            })
            .collect()
    }

    /// Number of scalar parameters.
    #[cfg(test)]
    pub(crate) fn numel(&self) -> usize {
        self.entries.iter().map(|(_, v)| v.elem_count()).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn build(source: Source<'_>) -> Params {
        let mut b = ParamBuilder::new(source, "test", &Device::Cpu);
        b.dense("a", 3, 5).unwrap();
        b.dense("b", 5, 2).unwrap();
        b.finish()
    }

    #[test]
    fn glorot_limits_and_zero_biases() {
        let p = build(Source::Init { seed: 7 });
        let values = p.flat_values();
        let limit = (6.0f32 / 8.0).sqrt();
        let (name, w) = &values[0];
        assert_eq!(name, "a.weight");
        assert_eq!(w.len(), 15);
        assert!(w.iter().all(|x| x.abs() <= limit));
        assert!(
            w.iter().any(|x| x.abs() > limit / 2.0),
            "weights suspiciously small: {w:?}"
        );
        assert_eq!(values[1].1, vec![0.0; 5]);
    }

    #[test]
    fn copy_is_exact_and_independent() {
        let online = build(Source::Init { seed: 1 });
        let map = online.tensors();
        let target = build(Source::Tensors(&map));
        assert_eq!(online.flat_values(), target.flat_values());
        // The copy owns its storage: a soft update of the copy leaves the original alone.
        let other = build(Source::Init { seed: 2 });
        target.soft_update_from(&other, 0.5).unwrap();
        assert_ne!(online.flat_values(), target.flat_values());
        assert_eq!(
            online.flat_values(),
            build(Source::Init { seed: 1 }).flat_values()
        );
    }

    #[test]
    fn soft_update_is_the_convex_combination() {
        let a = build(Source::Init { seed: 1 });
        let b = build(Source::Init { seed: 2 });
        let (before_a, vb) = (a.flat_values(), b.flat_values());
        a.soft_update_from(&b, 0.1).unwrap();
        for ((_, after), ((_, old), (_, src))) in
            a.flat_values().iter().zip(before_a.iter().zip(&vb))
        {
            for ((x, o), s) in after.iter().zip(old).zip(src) {
                assert!((x - (0.1 * s + 0.9 * o)).abs() < 1e-6);
            }
        }
    }

    #[test]
    fn tensors_source_rejects_missing_and_misshapen() {
        let p = build(Source::Init { seed: 1 });
        let mut map = p.tensors();
        map.remove("b.bias");
        let mut b = ParamBuilder::new(Source::Tensors(&map), "test", &Device::Cpu);
        b.dense("a", 3, 5).unwrap();
        assert!(
            matches!(b.dense("b", 5, 2), Err(ParamError::Missing { name }) if name == "b.bias")
        );
        let mut b = ParamBuilder::new(Source::Tensors(&map), "test", &Device::Cpu);
        assert!(matches!(
            b.dense("a", 5, 3),
            Err(ParamError::Shape { name, expected, found }) if name == "a.weight" && expected == [3, 5] && found == [5, 3]
        ));
    }
}
