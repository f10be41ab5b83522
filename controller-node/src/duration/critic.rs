//! The critic Qw: NNFM(state) → 16 → 32 and action → 32, concatenated → 256 → 256 → 1.

use candle_core::{Device, Module, Tensor};
use candle_nn::Linear;

use super::config::DdpgConfig;
use super::nnfm::{LANE_DIM, LaneBatch, Nnfm};
use super::params::{ParamBuilder, ParamError, Params, Source};

const HIDDEN: usize = 256;
const BRANCH: usize = 32;

/// The critic network and its parameters.
pub(crate) struct Critic {
    nnfm: Nnfm,
    state1: Linear,
    state2: Linear,
    action1: Linear,
    hidden1: Linear,
    hidden2: Linear,
    out: Linear,
    pub(crate) params: Params,
}

impl Critic {
    /// A fresh critic (Glorot weights from the seed) or a copy of the tensors of `source`.
    pub(crate) fn build(
        config: &DdpgConfig,
        source: Source<'_>,
        device: &Device,
    ) -> Result<Self, ParamError> {
        let mut b = ParamBuilder::new(source, "critic", device);
        let nnfm = Nnfm::build(&mut b, "nnfm", config.no_attention)?;
        let state1 = b.dense("state1", LANE_DIM, LANE_DIM)?;
        let state2 = b.dense("state2", LANE_DIM, BRANCH)?;
        let action1 = b.dense("action1", 1, BRANCH)?;
        let hidden1 = b.dense("hidden1", 2 * BRANCH, HIDDEN)?;
        let hidden2 = b.dense("hidden2", HIDDEN, HIDDEN)?;
        let out = b.dense("out", HIDDEN, 1)?;
        Ok(Self {
            nnfm,
            state1,
            state2,
            action1,
            hidden1,
            hidden2,
            out,
            params: b.finish(),
        })
    }

    /// A new critic with the same structure and exactly the same values (a target network).
    pub(crate) fn duplicate(
        &self,
        config: &DdpgConfig,
        device: &Device,
    ) -> Result<Self, ParamError> {
        Self::build(config, Source::Tensors(&self.params.tensors()), device)
    }

    /// The chosen phases' lanes, action `[B, 1]` → Q `[B, 1]`.
    pub(crate) fn forward(
        &self,
        lanes: &LaneBatch,
        action: &Tensor,
    ) -> candle_core::Result<Tensor> {
        let s = self.nnfm.forward(lanes)?;
        let s = self.state1.forward(&s)?.relu()?;
        let s = self.state2.forward(&s)?.relu()?;
        let a = self.action1.forward(action)?.relu()?;
        let x = Tensor::cat(&[&s, &a], 1)?;
        let x = self.hidden1.forward(&x)?.relu()?;
        let x = self.hidden2.forward(&x)?.relu()?;
        self.out.forward(&x)
    }
}

#[cfg(test)]
mod tests {
    use super::super::config::PhaseLanes;
    use super::super::nnfm::benchmark_batch;
    use super::*;

    #[test]
    fn output_shape_and_action_matters() {
        let cfg = DdpgConfig::default();
        let critic = Critic::build(&cfg, Source::Init { seed: 1 }, &Device::Cpu).unwrap();
        for b in [1, 6] {
            let states = vec![[[1.0; 4]; 12]; b];
            let phases: Vec<usize> = (0..b).map(|i| i % 4).collect();
            let s = benchmark_batch(&states, &phases, &PhaseLanes::default(), &Device::Cpu);
            let q0 = critic.forward(
                &s,
                &Tensor::zeros((b, 1), candle_core::DType::F32, &Device::Cpu).unwrap(),
            );
            let q1 = critic.forward(
                &s,
                &Tensor::ones((b, 1), candle_core::DType::F32, &Device::Cpu).unwrap(),
            );
            let (q0, q1) = (q0.unwrap(), q1.unwrap());
            assert_eq!(q0.dims(), [b, 1]);
            let (v0, v1): (Vec<f32>, Vec<f32>) = (
                q0.flatten_all().unwrap().to_vec1().unwrap(),
                q1.flatten_all().unwrap().to_vec1().unwrap(),
            );
            assert_ne!(v0, v1);
        }
    }
}
