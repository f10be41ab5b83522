//! The DDPG agent: actor, critic, their targets, Adam, the replay buffer, and the duration rule.

use candle_core::{Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::actor::Actor;
use super::config::{ConfigError, DdpgConfig};
use super::critic::Critic;
use super::nnfm::LaneBatch;
use super::ou_noise::OuNoise;
use super::params::{ParamError, Source};
use super::plain::PlainActor;
use super::replay::{ReplayBuffer, Transition};
use super::{Inference, MAX_PHASE_LANES, PhaseState, green_seconds};

/// ChaCha8 stream of the replay sampler of a fresh agent (streams of the weights are hashes of
/// the tensor names).
const SAMPLER_STREAM: u64 = 1;

/// What one training pass did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrainStats {
    /// Mean critic loss over the pass's update steps (NaN when `steps` is 0).
    pub critic_loss: f32,
    /// Mean actor loss `−mean Q(s, μ(s))` over the pass's update steps (NaN when `steps` is 0).
    pub actor_loss: f32,
    /// Update steps done: `updates_per_pass`, or 0 when the buffer holds less than a batch.
    pub steps: usize,
}

/// A FuzzyLight duration agent: owns the networks, the optimisers and the replay buffer.
///
/// One agent can serve many intersections ([`Agent::act_batch`]); transitions of all of them
/// go into the same buffer, as in the paper's experiments.
pub struct Agent {
    pub(crate) config: DdpgConfig,
    pub(crate) seed: u64,
    pub(crate) rounds_trained: u64,
    pub(crate) device: Device,
    pub(crate) actor: Actor,
    pub(crate) critic: Critic,
    pub(crate) target_actor: Actor,
    pub(crate) target_critic: Critic,
    actor_opt: AdamW,
    critic_opt: AdamW,
    replay: ReplayBuffer,
    pub(crate) sampler: ChaCha8Rng,
    /// The plain-Rust copy of the actor, when [`Inference::Plain`] is set (rebuilt after every
    /// training pass).
    plain: Option<PlainActor>,
}

impl std::fmt::Debug for Agent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Agent")
            .field("seed", &self.seed)
            .field("rounds_trained", &self.rounds_trained)
            .field("replay_len", &self.replay.len())
            .field("config", &self.config)
            .finish_non_exhaustive()
    }
}

/// A candle operation on tensors whose shapes this module fixes failed: a bug, not an input.
fn internal(what: &str, e: candle_core::Error) -> ! {
    panic!("duration agent: {what} failed on internally shaped tensors: {e}")
}

/// Adam as Keras has it (β 0.9 / 0.999, ε 1e-7), no weight decay.
fn adam(vars: Vec<candle_core::Var>, lr: f64) -> candle_core::Result<AdamW> {
    AdamW::new(
        vars,
        ParamsAdamW {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-7,
            weight_decay: 0.0,
        },
    )
}

/// The replay sampler of an agent with this seed after `rounds_trained` passes.
pub(crate) fn sampler(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng
}

/// One update batch as tensors.
struct Batch {
    s: LaneBatch,
    a: Tensor,
    r: Tensor,
    s_next: LaneBatch,
}

impl Batch {
    fn new(
        items: &[&Transition],
        config: &DdpgConfig,
        device: &Device,
    ) -> candle_core::Result<Self> {
        let n = items.len();
        let s: Vec<&[super::PhaseLane]> = items.iter().map(|t| t.s.as_slice()).collect();
        let s_next: Vec<&[super::PhaseLane]> = items.iter().map(|t| t.s_next.as_slice()).collect();
        let a: Vec<f32> = items.iter().map(|t| t.a).collect();
        let r: Vec<f32> = items.iter().map(|t| t.r * config.reward_scale).collect();
        Ok(Self {
            s: LaneBatch::new(&s, device)?,
            a: Tensor::from_vec(a, (n, 1), device)?,
            r: Tensor::from_vec(r, (n, 1), device)?,
            s_next: LaneBatch::new(&s_next, device)?,
        })
    }
}

impl Agent {
    /// A fresh agent: Glorot-initialised actor and critic from `seed`, targets equal to them,
    /// empty buffer.
    pub fn new(config: DdpgConfig, seed: u64) -> Result<Self, ConfigError> {
        config.validate()?;
        let device = Device::Cpu;
        let init = |e: ParamError| -> ! {
            panic!("duration agent: initialising the networks failed: {e}")
        };
        let actor =
            Actor::build(&config, Source::Init { seed }, &device).unwrap_or_else(|e| init(e));
        let critic =
            Critic::build(&config, Source::Init { seed }, &device).unwrap_or_else(|e| init(e));
        let target_actor = actor
            .duplicate(&config, &device)
            .unwrap_or_else(|e| init(e));
        let target_critic = critic
            .duplicate(&config, &device)
            .unwrap_or_else(|e| init(e));
        Ok(Self::assemble(
            config,
            seed,
            0,
            [actor, target_actor],
            [critic, target_critic],
            sampler(seed, SAMPLER_STREAM),
        ))
    }

    /// Puts restored or fresh networks together with fresh optimisers and an empty buffer.
    pub(crate) fn assemble(
        config: DdpgConfig,
        seed: u64,
        rounds_trained: u64,
        [actor, target_actor]: [Actor; 2],
        [critic, target_critic]: [Critic; 2],
        sampler: ChaCha8Rng,
    ) -> Self {
        let actor_opt = adam(actor.params.vars(), config.actor_lr)
            .unwrap_or_else(|e| internal("Adam setup", e));
        let critic_opt = adam(critic.params.vars(), config.critic_lr)
            .unwrap_or_else(|e| internal("Adam setup", e));
        Self {
            replay: ReplayBuffer::new(config.replay_capacity),
            config,
            seed,
            rounds_trained,
            device: Device::Cpu,
            actor,
            critic,
            target_actor,
            target_critic,
            actor_opt,
            critic_opt,
            sampler,
            plain: None,
        }
    }

    /// Chooses how the actor infers ([`Inference`]); training passes keep a plain copy up to
    /// date.
    pub fn set_inference(&mut self, inference: Inference) {
        self.plain = match inference {
            Inference::Candle => None,
            Inference::Plain => Some(self.plain_actor()),
        };
    }

    /// How the actor infers.
    pub fn inference(&self) -> Inference {
        if self.plain.is_some() {
            Inference::Plain
        } else {
            Inference::Candle
        }
    }

    fn plain_actor(&self) -> PlainActor {
        PlainActor::from_tensors(&self.actor.params.tensors(), self.config.no_attention)
            .unwrap_or_else(|e| {
                panic!("duration agent: reading the actor's own weights failed: {e}")
            })
    }

    /// The configuration the agent was built with.
    pub fn config(&self) -> &DdpgConfig {
        &self.config
    }

    /// The seed the weights were initialised from.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// Training passes that updated the networks, including those before a checkpoint.
    pub fn rounds_trained(&self) -> u64 {
        self.rounds_trained
    }

    /// Transitions in the replay buffer.
    pub fn replay_len(&self) -> usize {
        self.replay.len()
    }

    /// A fresh exploration process with the agent's noise settings.
    pub fn noise(&self, seed: u64) -> OuNoise {
        OuNoise::new(self.config.ou, seed)
    }

    /// The green for one intersection: `(a, seconds)`.
    ///
    /// `a` is the action in the actor's units, to be stored as [`Transition::a`]: the actor's
    /// output `h` without exploration, `clamp(h + ε / refer_duration, 0, 1)` with it (ε is one
    /// step of `explore`). `seconds` = `clip(h · refer_duration + ε, low, high)`.
    ///
    /// `state` is the lanes of the chosen phase ([`super::phase_state`]); an empty one (a
    /// phase serving no lane) gets the minimum green.
    pub fn act(&self, state: &PhaseState, explore: Option<&mut OuNoise>) -> (f32, f32) {
        let h = self.actor_h(std::slice::from_ref(state))[0];
        let eps = explore.map_or(0.0, OuNoise::sample);
        self.decide(h, eps)
    }

    /// [`Agent::act`] for many intersections in one forward pass; `explore`, when given, holds
    /// one process per state.
    ///
    /// # Panics
    ///
    /// If `explore` does not hold one process per state.
    pub fn act_batch(
        &self,
        states: &[PhaseState],
        explore: Option<&mut [OuNoise]>,
    ) -> Vec<(f32, f32)> {
        if states.is_empty() {
            return Vec::new();
        }
        let hs = self.actor_h(states);
        match explore {
            None => hs.iter().map(|&h| self.decide(h, 0.0)).collect(),
            Some(noise) => {
                assert_eq!(
                    noise.len(),
                    states.len(),
                    "act_batch: one noise process per state"
                );
                hs.iter()
                    .zip(noise)
                    .map(|(&h, n)| self.decide(h, n.sample()))
                    .collect()
            }
        }
    }

    fn decide(&self, h: f32, eps: f32) -> (f32, f32) {
        let a = (h + eps / self.config.refer_duration).clamp(0.0, 1.0);
        (a, green_seconds(h, eps, &self.config))
    }

    /// The actor's outputs `h`; a state with no lane (or more than [`MAX_PHASE_LANES`]) gets
    /// 0, the minimum green.
    pub(crate) fn actor_h(&self, states: &[PhaseState]) -> Vec<f32> {
        if let Some(plain) = &self.plain {
            return states.iter().map(|s| plain.h(s)).collect();
        }
        let usable = |s: &PhaseState| !s.is_empty() && s.len() <= MAX_PHASE_LANES;
        let kept: Vec<&[super::PhaseLane]> = states
            .iter()
            .filter(|s| usable(s))
            .map(Vec::as_slice)
            .collect();
        if kept.is_empty() {
            return vec![0.0; states.len()];
        }
        let run = || -> candle_core::Result<Vec<f32>> {
            let lanes = LaneBatch::new(&kept, &self.device)?;
            self.actor.forward(&lanes)?.flatten_all()?.to_vec1()
        };
        let mut hs = run()
            .unwrap_or_else(|e| internal("actor forward", e))
            .into_iter();
        states
            .iter()
            .map(|s| {
                if usable(s) {
                    hs.next().unwrap_or(0.0)
                } else {
                    0.0
                }
            })
            .collect()
    }

    /// Stores one transition (evicting the oldest when the buffer is full).
    ///
    /// A transition whose state holds no lane, or more than [`MAX_PHASE_LANES`], is not
    /// stored (the networks cannot read it).
    pub fn store(&mut self, transition: Transition) {
        let usable = |s: &PhaseState| !s.is_empty() && s.len() <= MAX_PHASE_LANES;
        if usable(&transition.s) && usable(&transition.s_next) {
            self.replay.push(transition);
        }
    }

    /// One training pass: `updates_per_pass` DDPG steps on uniform batches from the buffer,
    /// each followed by the soft target updates. Does nothing (`steps == 0`) while the buffer
    /// holds fewer than `batch_size` transitions.
    pub fn train_pass(&mut self) -> TrainStats {
        self.train_pass_until(&|| false)
    }

    /// [`Self::train_pass`], cut short before the next update once `stop()` says so (a node
    /// shutting down mid-pass): the updates done so far stay, `steps` says how many, and a pass
    /// with at least one update counts as trained.
    pub fn train_pass_until(&mut self, stop: &dyn Fn() -> bool) -> TrainStats {
        let batch_size = self.config.batch_size;
        if self.replay.len() < batch_size || self.config.updates_per_pass == 0 {
            return TrainStats {
                critic_loss: f32::NAN,
                actor_loss: f32::NAN,
                steps: 0,
            };
        }
        let (mut critic_sum, mut actor_sum) = (0.0f64, 0.0f64);
        let mut steps = 0;
        while steps < self.config.updates_per_pass && (steps == 0 || !stop()) {
            let (c, a) = self
                .update_step()
                .unwrap_or_else(|e| internal("DDPG update", e));
            critic_sum += f64::from(c);
            actor_sum += f64::from(a);
            steps += 1;
        }
        self.rounds_trained += 1;
        if self.plain.is_some() {
            self.plain = Some(self.plain_actor());
        }
        let n = steps as f64;
        TrainStats {
            critic_loss: (critic_sum / n) as f32,
            actor_loss: (actor_sum / n) as f32,
            steps,
        }
    }

    /// Critic step, actor step, soft updates; returns both losses.
    fn update_step(&mut self) -> candle_core::Result<(f32, f32)> {
        let batch = self.sample_batch()?;
        let critic_loss = self.critic_step(&batch)?;
        let actor_loss = self.actor_step(&batch)?;
        let tau = self.config.tau;
        self.target_actor
            .params
            .soft_update_from(&self.actor.params, tau)?;
        self.target_critic
            .params
            .soft_update_from(&self.critic.params, tau)?;
        Ok((critic_loss, actor_loss))
    }

    fn sample_batch(&mut self) -> candle_core::Result<Batch> {
        let items = self
            .replay
            .sample(&mut self.sampler, self.config.batch_size);
        Batch::new(&items, &self.config, &self.device)
    }

    /// One critic step: mean((r + γ Q⁻(s', μ⁻(s')) − Q(s, a))²); the target is a constant.
    fn critic_step(&mut self, batch: &Batch) -> candle_core::Result<f32> {
        let a_next = self.target_actor.forward(&batch.s_next)?;
        let q_next = self.target_critic.forward(&batch.s_next, &a_next)?;
        let y = (&batch.r + (q_next * self.config.gamma)?)?.detach();
        let q = self.critic.forward(&batch.s, &batch.a)?;
        let critic_loss = (q - y)?.sqr()?.mean_all()?;
        self.critic_opt.step(&critic_loss.backward()?)?;
        critic_loss.to_scalar::<f32>()
    }

    /// One actor step: −mean(Q(s, μ(s))) with the current critic; only the actor's Adam steps.
    fn actor_step(&mut self, batch: &Batch) -> candle_core::Result<f32> {
        let pi = self.actor.forward(&batch.s)?;
        let actor_loss = self.critic.forward(&batch.s, &pi)?.mean_all()?.neg()?;
        self.actor_opt.step(&actor_loss.backward()?)?;
        actor_loss.to_scalar::<f32>()
    }

    /// Test hook: one actor step on a sampled batch.
    #[cfg(test)]
    pub(crate) fn test_actor_step(&mut self) -> f32 {
        let batch = self.sample_batch().unwrap();
        self.actor_step(&batch).unwrap()
    }

    /// Test hook: `steps` critic steps on one fixed batch; the losses in order.
    #[cfg(test)]
    pub(crate) fn test_critic_steps_on_fixed_batch(&mut self, steps: usize) -> Vec<f32> {
        let batch = self.sample_batch().unwrap();
        (0..steps)
            .map(|_| self.critic_step(&batch).unwrap())
            .collect()
    }

    /// Q of the online critic for each (state, action).
    #[cfg(test)]
    pub(crate) fn q_values(&self, states: &[PhaseState], actions: &[f32]) -> Vec<f32> {
        let refs: Vec<&[super::PhaseLane]> = states.iter().map(Vec::as_slice).collect();
        let s = LaneBatch::new(&refs, &self.device).unwrap();
        let a = Tensor::from_vec(actions.to_vec(), (actions.len(), 1), &self.device).unwrap();
        let q = self.critic.forward(&s, &a).unwrap();
        q.flatten_all().unwrap().to_vec1().unwrap()
    }

    /// Every weight of the four networks, in a fixed order.
    #[cfg(test)]
    pub(crate) fn all_weights(&self) -> Vec<(String, Vec<f32>)> {
        let mut out = Vec::new();
        for (net, params) in [
            ("actor", &self.actor.params),
            ("critic", &self.critic.params),
            ("target_actor", &self.target_actor.params),
            ("target_critic", &self.target_critic.params),
        ] {
            out.extend(
                params
                    .flat_values()
                    .into_iter()
                    .map(|(n, v)| (format!("{net}/{n}"), v)),
            );
        }
        out
    }

    /// [`Agent::act`] on a benchmark state and phase index (the tests).
    #[cfg(test)]
    pub(crate) fn act_at(
        &self,
        state: &super::SegmentState,
        phase: usize,
        explore: Option<&mut OuNoise>,
    ) -> (f32, f32) {
        self.act(&super::benchmark_phase_state(state, phase), explore)
    }

    /// [`Agent::act_batch`] on benchmark states and phase indices (the tests).
    #[cfg(test)]
    pub(crate) fn act_batch_at(
        &self,
        states: &[super::SegmentState],
        phases: &[usize],
        explore: Option<&mut [OuNoise]>,
    ) -> Vec<(f32, f32)> {
        self.act_batch(&super::benchmark_states(states, phases), explore)
    }

    /// [`Agent::actor_h`] on benchmark states and phase indices (the tests).
    #[cfg(test)]
    pub(crate) fn actor_h_at(&self, states: &[super::SegmentState], phases: &[usize]) -> Vec<f32> {
        self.actor_h(&super::benchmark_states(states, phases))
    }

    /// [`Agent::q_values`] on benchmark states and phase indices (the tests).
    #[cfg(test)]
    pub(crate) fn q_values_at(
        &self,
        states: &[super::SegmentState],
        phases: &[usize],
        actions: &[f32],
    ) -> Vec<f32> {
        self.q_values(&super::benchmark_states(states, phases), actions)
    }

    #[cfg(test)]
    pub(crate) fn replay_items(&self) -> Vec<Transition> {
        self.replay.iter().cloned().collect()
    }
}
