//! The actor μθ: NNFM → Dense(256, relu) → Dense(256, relu) → Dense(1) → sigmoid, giving h ∈ (0, 1).

use candle_core::{Device, Module, Tensor};
use candle_nn::Linear;
use candle_nn::ops::sigmoid;

use super::config::DdpgConfig;
use super::nnfm::{LANE_DIM, LaneBatch, Nnfm};
use super::params::{ParamBuilder, ParamError, Params, Source};

const HIDDEN: usize = 256;

/// The actor network and its parameters.
pub(crate) struct Actor {
    nnfm: Nnfm,
    hidden1: Linear,
    hidden2: Linear,
    out: Linear,
    pub(crate) params: Params,
}

impl Actor {
    /// A fresh actor (Glorot weights from the seed) or a copy of the tensors of `source`.
    pub(crate) fn build(
        config: &DdpgConfig,
        source: Source<'_>,
        device: &Device,
    ) -> Result<Self, ParamError> {
        let mut b = ParamBuilder::new(source, "actor", device);
        let nnfm = Nnfm::build(&mut b, "nnfm", config.no_attention)?;
        let hidden1 = b.dense("hidden1", LANE_DIM, HIDDEN)?;
        let hidden2 = b.dense("hidden2", HIDDEN, HIDDEN)?;
        let out = b.dense("out", HIDDEN, 1)?;
        Ok(Self {
            nnfm,
            hidden1,
            hidden2,
            out,
            params: b.finish(),
        })
    }

    /// A new actor with the same structure and exactly the same values (a target network).
    pub(crate) fn duplicate(
        &self,
        config: &DdpgConfig,
        device: &Device,
    ) -> Result<Self, ParamError> {
        Self::build(config, Source::Tensors(&self.params.tensors()), device)
    }

    /// The chosen phases' lanes → h `[B, 1]`.
    pub(crate) fn forward(&self, lanes: &LaneBatch) -> candle_core::Result<Tensor> {
        let x = self.nnfm.forward(lanes)?;
        let x = self.hidden1.forward(&x)?.relu()?;
        let x = self.hidden2.forward(&x)?.relu()?;
        sigmoid(&self.out.forward(&x)?)
    }
}

#[cfg(test)]
mod tests {
    use super::super::config::PhaseLanes;
    use super::super::nnfm::benchmark_batch;
    use super::*;

    #[test]
    fn output_shape_and_range() {
        let cfg = DdpgConfig::default();
        let actor = Actor::build(&cfg, Source::Init { seed: 1 }, &Device::Cpu).unwrap();
        for b in [1, 5] {
            let states = vec![[[2.0; 4]; 12]; b];
            let phases: Vec<usize> = (0..b).map(|i| i % 4).collect();
            let h = actor
                .forward(&benchmark_batch(
                    &states,
                    &phases,
                    &PhaseLanes::default(),
                    &Device::Cpu,
                ))
                .unwrap();
            assert_eq!(h.dims(), [b, 1]);
            let v: Vec<f32> = h.flatten_all().unwrap().to_vec1().unwrap();
            assert!(v.iter().all(|x| *x > 0.0 && *x < 1.0), "{v:?}");
        }
    }
}
