//! The FuzzyLight strategy of one intersection (METHOD.md): recover X from the newest
//! measurement, pick the phase by the fuzzy rule, give it a green from the DDPG actor, and store
//! the transition when the green expires. Also the paper's ablations as variants.
//!
//! FuzzyLight is event-driven: it decides again when its green expires, not on the baselines'
//! 15 s grid (except the `phase` ablation). A change of phase costs the clearance first; the
//! signal runs it, this module only accounts for it when it schedules the next decision.

use fuzzylight_proto::{Measurement, PhaseIndex, SensingMatrix, SensorLayout, SignalStatus};
use serde::{Deserialize, Serialize};

use crate::baselines::argmax;
use crate::duration::{self, Agent, OuNoise, PhaseLane, PhaseState, Transition};
use crate::phase_rule::SegmentState;
use crate::phase_rule::{choose_phase_by_movement, queue_per_lane, segment_state};
use crate::recovery::{Method, Recovery, RecoveryConfig, RecoveryError};

/// Which FuzzyLight variant runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Variant {
    /// The method: CS recovery, fuzzy phase rule, DDPG duration.
    Full,
    /// Phases in fixed order (the layout's cycle: 1→2→3→4 on the benchmark), DDPG duration.
    Cycle,
    /// The fuzzy phase rule on the baselines' 15 s decision protocol (no duration learning).
    Phase,
    /// Decisions on the least-squares estimate of X, without sparsity or defuzzification.
    Raw,
    /// The full method with the attention replaced by the mean of the two lane vectors (the
    /// agent's `no_attention`; the strategy itself runs as `Full`).
    NoAttention,
    /// FuzzyLight-Plus (docs/FUZZYLIGHT_PLUS.md): the full method's controller, unchanged — the
    /// same recovery, fuzzy phase rule and DDPG actor for the green — whose agent is trained
    /// with an exploration wide enough to try the whole green range and a faster actor
    /// ([`Variant::training_config`]). It runs as `Full`.
    Plus,
}

impl Variant {
    /// The controller names of `fuzzylight bench --controller`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Full => "fuzzylight",
            Self::Cycle => "fuzzylight-cycle",
            Self::Phase => "fuzzylight-phase",
            Self::Raw => "fuzzylight-raw",
            Self::NoAttention => "fuzzylight-no-attention",
            Self::Plus => "fuzzylight-plus",
        }
    }

    /// All variants.
    pub const ALL: [Variant; 6] = [
        Self::Full,
        Self::Plus,
        Self::Cycle,
        Self::Phase,
        Self::Raw,
        Self::NoAttention,
    ];

    /// True when the variant learns green durations.
    pub fn learns(self) -> bool {
        !matches!(self, Self::Phase)
    }

    /// The agent a new training run of this variant starts from: METHOD.md's values
    /// ([`duration::DdpgConfig::default`]); `no_attention` for the no-attention ablation; for
    /// FuzzyLight-Plus, exploration noise of σ = [`PLUS_OU_SIGMA`] s instead of 2 s, an actor
    /// learning rate of [`PLUS_ACTOR_LR`] and batches of [`PLUS_BATCH_SIZE`] transitions.
    pub fn training_config(self) -> duration::DdpgConfig {
        let mut config = duration::DdpgConfig {
            no_attention: self == Self::NoAttention,
            ..duration::DdpgConfig::default()
        };
        if self == Self::Plus {
            config.ou.sigma = PLUS_OU_SIGMA;
            config.actor_lr = PLUS_ACTOR_LR;
            config.batch_size = PLUS_BATCH_SIZE;
        }
        config
    }
}

/// FuzzyLight-Plus's exploration: σ of the Ornstein–Uhlenbeck noise on the green, seconds.
/// With METHOD.md's θ = 0.15 and dt = 0.01 the paper's σ = 2 moves the green by about 0.2 s per
/// decision and rarely more than ±3 s over an episode, too little for DDPG's critic to see
/// what a green 10 s longer or shorter does in a 5–40 s range; σ = 20 spreads the explored
/// greens over about ±20 s (docs/FUZZYLIGHT_PLUS.md has the measurements).
pub const PLUS_OU_SIGMA: f64 = 20.0;

/// FuzzyLight-Plus's actor learning rate (METHOD.md's is 1e-5): with the wider exploration the
/// critic's gradient is informative, and the actor follows it in 20 rounds.
pub const PLUS_ACTOR_LR: f64 = 1e-4;

/// FuzzyLight-Plus's batch (METHOD.md's is 20): with the faster actor, a batch of 20 makes
/// the policy gradient so noisy that the evaluation moves by up to 10 s of log-ATT from one
/// round to the next (HangZhou2: 296–306); 128 transitions per update step halve the spread
/// and lower the mean on every dataset it was tuned on (docs/FUZZYLIGHT_PLUS.md).
pub const PLUS_BATCH_SIZE: usize = 128;

/// Configuration of the strategy (the agent has its own, [`duration::DdpgConfig`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FuzzyConfig {
    /// Recovery (decoder, assumed noise). The `raw` variant forces least squares.
    pub recovery: RecoveryConfig,
    /// Clearance steps the signal runs before a new green (the benchmarks' 5), for a layout
    /// that does not give its own ([`fuzzylight_proto::LayoutPhase::clearance_steps`] wins).
    pub clearance_steps: u64,
    /// Decision grid of the `phase` variant (15 steps).
    pub decision_steps: u64,
    /// Segments per lane in the duration state (4).
    pub segments: usize,
}

impl Default for FuzzyConfig {
    fn default() -> Self {
        Self {
            recovery: RecoveryConfig::default(),
            clearance_steps: 5,
            decision_steps: 15,
            segments: 4,
        }
    }
}

/// What the caller lends a decision: the (possibly shared) agent, and whether this episode
/// explores and collects transitions.
pub struct DurationContext<'a> {
    /// The actor/critic pair.
    pub agent: &'a mut Agent,
    /// Exploration noise of this intersection, when exploring.
    pub explore: Option<&'a mut OuNoise>,
    /// Store transitions in the agent's replay buffer.
    pub learn: bool,
}

#[derive(Debug, Clone)]
struct Pending {
    s: PhaseState,
    a: f32,
}

/// Counters of the strategy.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FuzzyStats {
    /// Decisions taken on a recovered X.
    pub recovered: u64,
    /// Decisions taken without usable data (no measurement yet, or recovery failed).
    pub without_data: u64,
    /// Transitions stored.
    pub transitions: u64,
    /// Recoveries that failed (counted, never fatal).
    pub recovery_errors: u64,
}

/// Every lane's segment counts, when there are the networks' [`duration::NUM_SEGMENTS`].
fn lane_rows(seg: &SegmentState) -> Option<Vec<PhaseLane>> {
    if seg.segments() != duration::NUM_SEGMENTS {
        return None;
    }
    (0..seg.lanes())
        .map(|l| {
            let mut row = [0.0; duration::NUM_SEGMENTS];
            for (k, x) in row.iter_mut().enumerate() {
                *x = seg.get(l, k)? as f32;
            }
            Some(row)
        })
        .collect()
}

/// One intersection's FuzzyLight strategy.
pub struct FuzzyLight {
    variant: Variant,
    config: FuzzyConfig,
    phase_lanes: Vec<Vec<u8>>,
    /// Per entering lane: its movement ([`SensorLayout::lane_movements`]).
    movements: Vec<u8>,
    /// Per position in `phase_lanes`: the roadnet phase index and the clearance when leaving it.
    phases: Vec<(PhaseIndex, u64)>,
    recovery: Option<Recovery>,
    next_decision: u64,
    pending: Option<Pending>,
    stats: FuzzyStats,
}

/// One decision.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FuzzyDecision {
    /// The green phase requested.
    pub phase: PhaseIndex,
    /// The green wanted after any clearance, seconds (`None` for the `phase` variant).
    pub green: Option<f32>,
    /// The step at which the next decision is due.
    pub next_decision: u64,
}

impl FuzzyLight {
    /// A strategy for an intersection with this layout.
    pub fn new(variant: Variant, mut config: FuzzyConfig, layout: &SensorLayout) -> Self {
        if variant == Variant::Raw {
            config.recovery.method = Method::LeastSquares;
        }
        Self {
            variant,
            config,
            phase_lanes: layout.phases.iter().map(|p| p.lanes.clone()).collect(),
            movements: layout.lane_movements(),
            phases: layout
                .phases
                .iter()
                .map(|p| (PhaseIndex(p.index), u64::from(p.clearance_steps)))
                .collect(),
            recovery: None,
            next_decision: 0,
            pending: None,
            stats: FuzzyStats::default(),
        }
    }

    /// The variant.
    pub fn variant(&self) -> Variant {
        self.variant
    }

    /// Counters.
    pub fn stats(&self) -> FuzzyStats {
        self.stats
    }

    /// A new sensing matrix (a new epoch): rebuild the decoder.
    pub fn set_matrix(
        &mut self,
        id: fuzzylight_proto::IntersectionId,
        a: &SensingMatrix,
    ) -> Result<(), RecoveryError> {
        self.recovery = Some(Recovery::new(id, a, &self.config.recovery)?);
        Ok(())
    }

    /// Adds an accepted measurement to the decoder's fusion window (a sensor measures
    /// between decisions); before the first matrix, nothing happens. A decision re-pushing
    /// the same measurement replaces it, so with one fused step this changes nothing.
    pub fn push_measurement(&mut self, m: &Measurement) -> Result<(), RecoveryError> {
        match self.recovery.as_mut() {
            Some(r) => r.push(m),
            None => Ok(()),
        }
    }

    /// How many successive measurements a decision fuses (1 = single-shot).
    pub fn fuse_steps(&self) -> u32 {
        self.config.recovery.fuse.steps
    }

    /// The step of the next event-driven decision (`None` for the `phase` variant, which
    /// decides on its grid).
    pub fn next_decision(&self) -> Option<u64> {
        (self.variant != Variant::Phase).then_some(self.next_decision)
    }

    /// The decision grid of the `phase` variant (and of a fallback), steps.
    pub fn decision_steps(&self) -> u64 {
        self.config.decision_steps.max(1)
    }

    /// True when a decision is due at `step`.
    pub fn due(&self, step: u64) -> bool {
        match self.variant {
            Variant::Phase => step.is_multiple_of(self.config.decision_steps.max(1)),
            _ => step >= self.next_decision,
        }
    }

    /// Decides from the newest measurement (if any). Without usable data the phase is kept
    /// (the signal's current green) with the minimum green, and no transition is stored.
    pub fn decide(
        &mut self,
        step: u64,
        measurement: Option<&Measurement>,
        signal: &SignalStatus,
        ctx: Option<DurationContext<'_>>,
    ) -> FuzzyDecision {
        let observed = measurement.and_then(|m| self.observe(m));
        let Some((wv, state, queue)) = observed else {
            self.stats.without_data += 1;
            let green = ctx.as_ref().map(|c| c.agent.config().low);
            return self.schedule(step, signal.current_green, signal, green);
        };
        self.stats.recovered += 1;
        let position = match self.variant {
            Variant::Cycle => self
                .position(signal.current_green)
                .map_or(0, |k| (k + 1) % self.phases.len()),
            _ => usize::from(argmax(&wv).0 - 1),
        };
        let phase = self.phases[position].0;
        if self.variant == Variant::Phase {
            return self.schedule(step, phase, signal, None);
        }
        let state: Option<PhaseState> = state.and_then(|rows| {
            self.phase_lanes[position]
                .iter()
                .map(|&l| rows.get(usize::from(l)).copied())
                .collect()
        });
        let (Some(ctx), Some(state)) = (ctx, state) else {
            // No agent, or no segment state (cells that do not split into the networks'
            // segments): the phase rule's choice on the decision grid.
            return self.schedule(step, phase, signal, None);
        };
        if let Some(p) = self.pending.take()
            && ctx.learn
        {
            ctx.agent.store(Transition {
                s: p.s,
                a: p.a,
                r: -queue,
                s_next: state.clone(),
            });
            self.stats.transitions += 1;
        }
        let (a, green) = ctx.agent.act(&state, ctx.explore);
        self.pending = Some(Pending { s: state, a });
        self.schedule(step, phase, signal, Some(green))
    }

    /// Forgets the pending transition (at the end of an episode: its green has no successor).
    pub fn end_episode(&mut self) {
        self.pending = None;
        self.next_decision = 0;
    }

    fn schedule(
        &mut self,
        step: u64,
        phase: PhaseIndex,
        signal: &SignalStatus,
        green: Option<f32>,
    ) -> FuzzyDecision {
        let changes = if signal.in_clearance {
            signal.requested != phase
        } else {
            signal.current_green != phase
        };
        let green_steps = green.map_or(self.config.decision_steps, |g| (g.round() as u64).max(1));
        // The signal runs the clearance of the green it leaves (during a clearance, the
        // green it is leaving still).
        let clearance = if changes {
            self.position(signal.current_green)
                .map_or(self.config.clearance_steps, |k| self.phases[k].1)
        } else {
            0
        };
        self.next_decision = step + clearance + green_steps;
        FuzzyDecision {
            phase,
            green,
            next_decision: self.next_decision,
        }
    }

    /// The position of roadnet phase `phase` among the layout's greens.
    fn position(&self, phase: PhaseIndex) -> Option<usize> {
        self.phases.iter().position(|&(p, _)| p == phase)
    }

    /// Recovers X: the phase scores, every entering lane's segment counts (when the cells
    /// split into the networks' segments) and the total queue (for the reward).
    fn observe(&mut self, m: &Measurement) -> Option<(Vec<f64>, Option<Vec<PhaseLane>>, f32)> {
        let recovery = self.recovery.as_mut()?;
        let recovered = match recovery.push(m).and_then(|()| recovery.recover_fused()) {
            Ok(r) => r,
            Err(_) => {
                self.stats.recovery_errors += 1;
                return None;
            }
        };
        if self.variant == Variant::Raw {
            // No sparsity prior, no defuzzification: the raw estimate decides.
            let x = &recovered.x_hat;
            let lane_sum = |l: usize| (0..x.cells()).filter_map(|j| x.get(l, j)).sum::<f64>();
            let wv = self
                .phase_lanes
                .iter()
                .map(|lanes| lanes.iter().map(|&l| lane_sum(l.into())).sum())
                .collect();
            let per = x.cells() / self.config.segments.max(1);
            let mut state = vec![[0f32; duration::NUM_SEGMENTS]; x.lanes()];
            for (l, row) in state.iter_mut().enumerate() {
                for (k, v) in row.iter_mut().enumerate() {
                    *v = (k * per..(k + 1) * per)
                        .filter_map(|j| x.get(l, j))
                        .sum::<f64>() as f32;
                }
            }
            let queue = (0..x.lanes()).map(lane_sum).sum::<f64>() as f32;
            let state = (self.config.segments == duration::NUM_SEGMENTS).then_some(state);
            return Some((wv, state, queue));
        }
        let x = &recovered.x_defuzi;
        let decision = choose_phase_by_movement(x, &self.phase_lanes, &self.movements).ok()?;
        let seg = segment_state(x, self.config.segments).ok()?;
        let state = lane_rows(&seg);
        let queue = queue_per_lane(x).iter().map(|&q| q as f32).sum();
        Some((
            decision.wv.iter().map(|&w| f64::from(w)).collect(),
            state,
            queue,
        ))
    }
}
