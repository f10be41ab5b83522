//! One-process episodes: the world, and per intersection the same pipeline the distributed
//! nodes run (observation → detections → sensor → channel → controller → phase request).

use std::time::Instant;

use anyhow::{Context, Result, bail};
use fuzzylight_channel_sim::{LinkConfig, NoiseConfig, Relay};
use fuzzylight_controller_node::control::{Input, Poll, SensorView};
use fuzzylight_controller_node::duration::{Agent, OuNoise};
use fuzzylight_controller_node::fuzzylight::{DurationContext, FuzzyConfig};
use fuzzylight_controller_node::{
    BaselineConfig, Control, ControllerConfig, ControllerPipeline, FallbackConfig, FallbackPlan,
    MatrixConfig, Rejection, StrategyConfig,
};
use fuzzylight_proto::{
    Detections, Envelope, HandshakeReply, Header, IntersectionId, PhaseRequest, Seconds,
    SensorLayout, SignalStatus,
};
use fuzzylight_sensor_node::{SensorConfig, SensorPipeline, Streams};
use fuzzylight_sim_world::frame_ring::FrameRing;
use fuzzylight_sim_world::{
    IntersectionObservation, Metrics, SignalEvent, SignalSideConfig, SignalSides, World,
};
use serde::{Deserialize, Serialize};

pub use fuzzylight_controller_node::pipeline::NamedStrategy;

/// What sets an episode's signals: the roadnet's own plan, or a strategy on every signal.
/// Parsed from `roadnet-plan` or a strategy's name (`--controller`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SignalControl {
    /// Every signal runs the roadnet's own `lightphases` with their `time` (CityFlow's
    /// `rlTrafficLight: false`): no sensors, no channel, no controllers.
    RoadnetPlan,
    /// A sensor, the channel and a controller with this strategy on every signal.
    Strategy(NamedStrategy),
}

impl SignalControl {
    /// The name of the roadnet's own plan.
    pub const ROADNET_PLAN: &'static str = "roadnet-plan";

    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Self::RoadnetPlan => Self::ROADNET_PLAN,
            Self::Strategy(s) => s.name(),
        }
    }

    /// The strategy, if one controls the signals.
    pub fn strategy(self) -> Option<NamedStrategy> {
        match self {
            Self::RoadnetPlan => None,
            Self::Strategy(s) => Some(s),
        }
    }

    /// Every choice: the roadnet's plan, then every strategy.
    pub fn all() -> Vec<Self> {
        std::iter::once(Self::RoadnetPlan)
            .chain(NamedStrategy::ALL.map(Self::Strategy))
            .collect()
    }
}

impl From<NamedStrategy> for SignalControl {
    fn from(s: NamedStrategy) -> Self {
        Self::Strategy(s)
    }
}

impl std::fmt::Display for SignalControl {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for SignalControl {
    type Err = fuzzylight_controller_node::pipeline::UnknownStrategy;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s == Self::ROADNET_PLAN {
            return Ok(Self::RoadnetPlan);
        }
        NamedStrategy::from_name(s)
            .map(Self::Strategy)
            .map_err(|mut e| {
                e.known = format!("{}, {}", Self::ROADNET_PLAN, e.known);
                e
            })
    }
}

#[cfg(feature = "cli")]
impl clap::ValueEnum for SignalControl {
    fn value_variants<'a>() -> &'a [Self] {
        static ALL: std::sync::OnceLock<Vec<SignalControl>> = std::sync::OnceLock::new();
        ALL.get_or_init(SignalControl::all)
    }
    fn to_possible_value(&self) -> Option<clap::builder::PossibleValue> {
        Some(clap::builder::PossibleValue::new(self.name()))
    }
}

/// The benchmark protocol's decision grid, 15 s, in whole steps of `interval` seconds (at
/// least one).
pub fn decision_steps_for(interval: f64) -> u64 {
    (15.0 / interval).round().max(1.0) as u64
}

/// An episode under the roadnet's own plan: `world` must have been built with
/// `WorldOptions::roadnet_plan`; it runs `steps` steps and nothing else acts on it.
pub fn run_roadnet_plan(
    world: &mut World,
    scenario: &str,
    seed: u32,
    steps: u64,
) -> Result<EpisodeResult> {
    run_roadnet_plan_tapped(world, scenario, seed, steps, None)
}

/// [`run_roadnet_plan`] shown to a tap (only [`EpisodeTap::after_step`] applies).
pub fn run_roadnet_plan_tapped(
    world: &mut World,
    scenario: &str,
    seed: u32,
    steps: u64,
    mut tap: Option<&mut dyn EpisodeTap>,
) -> Result<EpisodeResult> {
    if !world.runs_roadnet_plan() {
        bail!("the world was not built to run the roadnet's own plan (WorldOptions::roadnet_plan)");
    }
    let started = Instant::now();
    while world.step_count() < steps {
        world.step();
        if let Some(tap) = tap.as_deref_mut() {
            tap.after_step(world, &[])?;
        }
    }
    Ok(EpisodeResult {
        scenario: scenario.to_owned(),
        controller: SignalControl::ROADNET_PLAN.to_owned(),
        seed,
        metrics: world.metrics(),
        decisions: 0,
        mean_green: f64::NAN,
        transitions: 0,
        rejected_messages: 0,
        rejections: std::collections::BTreeMap::new(),
        wall_seconds: started.elapsed().as_secs_f64(),
    })
}

/// The streams a strategy's sensor must send: y for FuzzyLight, the features for the baselines.
pub fn sensor_streams(strategy: NamedStrategy) -> Streams {
    if strategy.reads_measurements() {
        Streams::Measurement
    } else {
        Streams::Features
    }
}

/// How an episode runs.
///
/// Serialised (a recording's setup, [`crate::recording::RecordedSetup`]) it is what rebuilds the
/// sensors, the channel and the controllers; the steps (a recording's header holds them), the
/// keys (secrets never leave the process) and the fallback rules are left out.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeConfig {
    /// Engine steps to run.
    #[serde(skip)]
    pub steps: u64,
    /// Steps between decisions of the fixed-grid controllers (the reference protocol's 15).
    pub decision_steps: u64,
    /// Tunables of the baselines.
    pub baselines: BaselineConfig,
    /// The sensors (sparse matrix, feature definitions).
    pub sensor: SensorConfig,
    /// The controllers' side of the handshake.
    pub matrix: MatrixConfig,
    /// Value noise on the link.
    pub noise: NoiseConfig,
    /// Link faults (none by default), as the channel node applies them.
    pub link: LinkConfig,
    /// Pre-shared keys by intersection index (empty: an unkeyed lab setup). With keys, the
    /// handshakes derive A's seed from them and every sensor message is sealed; the channel
    /// checks and renews the tags.
    #[serde(skip)]
    pub keys: Vec<fuzzylight_proto::Key>,
    /// The FuzzyLight strategy (its recovery assumes the link's noise model).
    pub fuzzy: FuzzyConfig,
    /// The controllers' fallback rules (as the controller nodes run them).
    #[serde(skip)]
    pub fallback: FallbackConfig,
}

impl EpisodeConfig {
    /// The sensor configuration for a controller spec: the streams it reads.
    pub fn sensor_config(&self, controller: NamedStrategy) -> SensorConfig {
        SensorConfig {
            streams: sensor_streams(controller),
            ..self.sensor.clone()
        }
    }

    /// The controller configuration for a controller spec.
    pub fn controller_config(&self, controller: &NamedStrategy) -> ControllerConfig {
        let strategy = match controller {
            NamedStrategy::Baseline(kind) => {
                StrategyConfig::Baseline(*kind, self.baselines.clone())
            }
            NamedStrategy::FuzzyLight(v) => {
                let mut fuzzy = self.fuzzy.clone();
                fuzzy.recovery.noise = self.noise.model;
                fuzzy.decision_steps = self.decision_steps;
                StrategyConfig::FuzzyLight(*v, fuzzy)
            }
        };
        ControllerConfig {
            matrix: self.matrix.clone(),
            strategy,
            decision_steps: self.decision_steps,
        }
    }
}

impl Default for EpisodeConfig {
    fn default() -> Self {
        Self {
            steps: 3600,
            decision_steps: 15,
            baselines: BaselineConfig::default(),
            sensor: SensorConfig::default(),
            matrix: MatrixConfig::default(),
            noise: NoiseConfig::default(),
            link: LinkConfig::default(),
            keys: Vec::new(),
            fuzzy: FuzzyConfig::default(),
            fallback: FallbackConfig::default(),
        }
    }
}

/// What an episode measured; the keys of `fuzzylight bench --json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EpisodeResult {
    /// Scenario name.
    pub scenario: String,
    /// Controller name.
    pub controller: String,
    /// World seed.
    pub seed: u32,
    /// The world's metrics at the end (log ATT, engine ATT, ..., the state hash).
    #[serde(flatten)]
    pub metrics: Metrics,
    /// Controller decisions taken (all intersections).
    pub decisions: u64,
    /// Mean green duration of the decisions that set one (FuzzyLight), seconds; NaN otherwise.
    #[serde(serialize_with = "nan_as_null")]
    pub mean_green: f64,
    /// DDPG transitions stored during the episode.
    pub transitions: u64,
    /// Sensor messages the controllers rejected (all reasons).
    pub rejected_messages: u64,
    /// The rejections by reason (only reasons that occurred), e.g. `bad_tag`, `replayed`,
    /// `wrong_epoch`, `unauthenticated`, `stale`.
    pub rejections: std::collections::BTreeMap<String, u64>,
    /// Wall-clock time of the episode (s).
    pub wall_seconds: f64,
}

fn nan_as_null<S: serde::Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
    if v.is_finite() {
        s.serialize_f64(*v)
    } else {
        s.serialize_none()
    }
}

/// What a FuzzyLight episode borrows: the agent shared by all intersections, whether it explores
/// (with OU noise seeded from this seed) and whether it stores transitions.
pub struct Learning<'a> {
    /// The shared actor/critic pair.
    pub agent: &'a mut Agent,
    /// Explore with OU noise from this seed (one process per intersection); `None`: no noise.
    pub explore_seed: Option<u64>,
    /// Store transitions.
    pub learn: bool,
}

pub use fuzzylight_sim_world::convert::{
    detections_of, sensor_layout, sensor_layouts, signal_status,
};

/// Runs one episode of `config.steps` steps on `world` (fresh, at step 0): per intersection a
/// sensor and a controller pipeline, joined by the channel's value noise, exactly as the
/// distributed nodes are joined in lockstep mode.
pub fn run_episode(
    world: &mut World,
    scenario: &str,
    seed: u32,
    controller: &NamedStrategy,
    config: &EpisodeConfig,
) -> Result<EpisodeResult> {
    run_episode_with(world, scenario, seed, controller, config, None)
}

/// [`run_episode`] with a FuzzyLight agent lent to every intersection's controller. FuzzyLight
/// controllers without one decide phases by the rule and hold each green for the decision grid.
pub fn run_episode_with(
    world: &mut World,
    scenario: &str,
    seed: u32,
    controller: &NamedStrategy,
    config: &EpisodeConfig,
    learning: Option<Learning<'_>>,
) -> Result<EpisodeResult> {
    run_episode_tapped(world, scenario, seed, controller, config, learning, None)
}

/// What an observer of an episode is shown, in the order it happens (a recorder), and the
/// point between the channel and the controllers where extra messages enter (what an attacker
/// on the controller's side of the link could send). Every method does nothing by default.
pub trait EpisodeTap {
    /// After the handshakes, before the first step: each intersection's layout and the spec of
    /// its epoch (seed and nonces left out: they may be secrets of a keyed pair).
    fn start(&mut self, _layouts: &[SensorLayout], _handshakes: &[HandshakeReply]) -> Result<()> {
        Ok(())
    }
    /// The detections a due controller's sensor processes.
    fn detections(&mut self, _step: u64, _now: Seconds, _detections: &Detections) -> Result<()> {
        Ok(())
    }
    /// A message as the controller receives it (after the link).
    fn received(&mut self, _step: u64, _now: Seconds, _message: &Envelope) -> Result<()> {
        Ok(())
    }
    /// Messages to hand intersection `intersection`'s controller after `delivered` (a genuine
    /// message the channel delivered at `step`); they are rejected or accepted like any other.
    fn inject(&mut self, _step: u64, _intersection: usize, _delivered: &Envelope) -> Vec<Envelope> {
        Vec::new()
    }
    /// A decision and the signal status it was taken on; `fallback`: by the fixed plan (the
    /// sensor's data stopped).
    fn decision(
        &mut self,
        _step: u64,
        _now: Seconds,
        _status: &SignalStatus,
        _request: Option<&PhaseRequest>,
        _fallback: bool,
    ) -> Result<()> {
        Ok(())
    }
    /// After each world step: the world as the step left it, and the signal side's events
    /// of the step (the event log, [`fuzzylight_sim_world::event_log`]).
    fn after_step(&mut self, _world: &World, _events: &[SignalEvent]) -> Result<()> {
        Ok(())
    }
    /// After [`EpisodeTap::after_step`]: the signal side as the step left it (what each
    /// signal knows of its next change: the SPaT, [`fuzzylight_sim_world::spat`]).
    fn signal_side(&mut self, _world: &World, _signals: &SignalSides) -> Result<()> {
        Ok(())
    }
}

/// [`run_episode_with`] shown to a tap (e.g. `bench --record`, or an attacker in the tests).
pub fn run_episode_tapped(
    world: &mut World,
    scenario: &str,
    seed: u32,
    controller: &NamedStrategy,
    config: &EpisodeConfig,
    mut learning: Option<Learning<'_>>,
    mut tap: Option<&mut dyn EpisodeTap>,
) -> Result<EpisodeResult> {
    let started = Instant::now();
    let layouts = sensor_layouts(world)?;
    if !config.keys.is_empty() && config.keys.len() != layouts.len() {
        bail!(
            "{} keys for {} intersections: give one per intersection or none",
            config.keys.len(),
            layouts.len()
        );
    }
    let mut relay = Relay::new(config.noise, config.link.clone())
        .context("channel configuration")?
        .with_keys(
            config
                .keys
                .iter()
                .enumerate()
                .map(|(i, k)| (IntersectionId(i as u32), k.clone()))
                .collect(),
        );
    let sensor_config = config.sensor_config(*controller);
    let mut sensors = Vec::with_capacity(layouts.len());
    let mut controls = Vec::with_capacity(layouts.len());
    for (i, layout) in layouts.iter().enumerate() {
        let id = IntersectionId(i as u32);
        let mut sensor = SensorPipeline::new(id, layout.clone(), sensor_config.clone())
            .with_context(|| format!("sensor of {}", layout.name))?;
        let mut ctrl =
            ControllerPipeline::new(id, layout.clone(), config.controller_config(controller))
                .with_context(|| format!("controller of {}", layout.name))?;
        if let Some(key) = config.keys.get(i) {
            sensor = sensor.with_key(key.clone());
            ctrl = ctrl.with_key(key.clone());
        }
        let request = sensor.handshake_message();
        let reply = ctrl
            .handshake_message(&request)
            .with_context(|| format!("handshake of {}", layout.name))?;
        sensor
            .accept_handshake_message(&reply)
            .with_context(|| format!("handshake of {}", layout.name))?;
        sensors.push(sensor);
        let fixed = FallbackPlan::new(config.baselines.clone(), layout);
        controls.push(Control::new(
            ctrl,
            fixed,
            config.decision_steps,
            config.fallback.clone(),
        ));
    }
    if let Some(tap) = tap.as_deref_mut() {
        let specs = controls
            .iter()
            .filter_map(|c| {
                let a = c.pipeline().matrix()?;
                let spec = a.spec();
                Some(HandshakeReply {
                    intersection: c.id(),
                    z: spec.z,
                    n: spec.n,
                    m: spec.m,
                    epoch: spec.epoch,
                    seed: None,
                    controller_nonce: [0; 16],
                    fingerprint: a.fingerprint(),
                })
            })
            .collect::<Vec<_>>();
        tap.start(&layouts, &specs)?;
    }
    let mut obs = IntersectionObservation::default();
    let mut detections = Vec::new();
    let mut noises: Vec<OuNoise> = match &learning {
        Some(Learning {
            agent,
            explore_seed: Some(seed),
            ..
        }) => (0..layouts.len() as u64)
            .map(|i| agent.noise(seed.wrapping_mul(1_000_003).wrapping_add(i)))
            .collect(),
        _ => Vec::new(),
    };
    let (mut green_sum, mut greens) = (0.0f64, 0u64);
    // The signals' side, as the world node runs it: the step each controller next owes a
    // decision at, and the checks of its commands.
    let keys: Vec<Option<fuzzylight_proto::Key>> = config.keys.iter().cloned().map(Some).collect();
    let side_config = SignalSideConfig {
        decision_steps: config.decision_steps,
        ..SignalSideConfig::default()
    };
    let mut signals = SignalSides::new(world, side_config, &keys);
    let mut step_events = Vec::new();
    // A controller that fuses F measurements gets, with each decision round, the frames of up
    // to F − 1 steps before it (since its last round) and then the round's own: the world
    // keeps them ([`FrameRing`]), as the world node does in lockstep.
    let mut rings: Vec<FrameRing> = controls
        .iter()
        .map(|c| FrameRing::new(c.pipeline().fuzzylight().map_or(1, |f| f.fuse_steps())))
        .collect();
    for _ in 0..config.steps {
        let step = world.step_count();
        let now = Seconds(world.time());
        signals.begin_step(step);
        let due = signals.due(step);
        for (i, ring) in rings.iter_mut().enumerate() {
            if ring.keeps() && !due.contains(&i) {
                world.observe(i, &mut obs);
                detections_of(&obs, &mut detections);
                ring.keep(Detections {
                    header: Header {
                        intersection: IntersectionId(i as u32),
                        seq: step,
                        sim_time: now,
                        epoch: 0,
                    },
                    vehicles: detections.clone(),
                });
            }
        }
        for i in due {
            let (sensor, control) = (&mut sensors[i], &mut controls[i]);
            let header = Header {
                intersection: control.id(),
                seq: step,
                sim_time: now,
                epoch: 0,
            };
            let status = signal_status(world, i, header);
            control.handle(Input::Status(status));
            world.observe(i, &mut obs);
            detections_of(&obs, &mut detections);
            // The round's frames: those kept since the last round, then this step's.
            let kept = rings[i].take();
            let mut frames: Vec<&Detections> = kept.iter().collect();
            let current = Detections {
                header,
                vehicles: std::mem::take(&mut detections),
            };
            frames.push(&current);
            for frame in frames {
                let (step, now) = (frame.header.seq, frame.header.sim_time);
                if let Some(tap) = tap.as_deref_mut() {
                    tap.detections(step, now, frame)?;
                }
                for message in sensor.process(step, now, &frame.vehicles) {
                    let relayed = relay.relay(message).context("relaying a sensor message")?;
                    for delivered in &relayed.delivered {
                        if let Some(tap) = tap.as_deref_mut() {
                            tap.received(step, now, delivered)?;
                        }
                        // A rejection is counted by the controller; the decision uses what it has.
                        control.handle(Input::Sensor(delivered));
                        if let Some(tap) = tap.as_deref_mut() {
                            for extra in tap.inject(step, i, delivered) {
                                control.handle(Input::Sensor(&extra));
                            }
                        }
                    }
                    // In lockstep the channel announces a message it did not deliver.
                    if !relayed.arrived {
                        control.handle(Input::Sensor(&relayed.gap));
                    }
                }
            }
            let (step, now) = (current.header.seq, current.header.sim_time);
            detections = current.vehicles;
            let lent = learning.as_mut().map(|l| DurationContext {
                agent: &mut *l.agent,
                explore: noises.get_mut(i),
                learn: l.learn,
            });
            // Everything the channel delivers for this step is here: nothing more to wait for.
            let sensor_view = SensorView {
                present: true,
                wait_over: true,
            };
            let Poll::Answer(decision) = control.poll(sensor_view, lent) else {
                bail!(
                    "intersection {}: no answer for step {step}",
                    layouts[i].name
                );
            };
            if let Some(tap) = tap.as_deref_mut() {
                tap.decision(
                    step,
                    now,
                    &status,
                    decision.request.as_ref(),
                    !decision.adaptive,
                )?;
            }
            if let Some(g) = decision.request.and_then(|r| r.green) {
                green_sum += g.0;
                greens += 1;
            }
            signals.answer(world, i, &decision.ack);
            let events = signals.take_events();
            if let Some(refused) = events.iter().find_map(|e| match e {
                SignalEvent::Refused { reason, .. } => Some(reason),
                _ => None,
            }) {
                bail!(
                    "intersection {}: command refused: {refused}",
                    layouts[i].name
                );
            }
            step_events.extend(events);
        }
        signals.run_local_plans(world);
        step_events.extend(signals.take_events());
        world.step();
        if let Some(tap) = tap.as_deref_mut() {
            tap.after_step(world, &step_events)?;
            tap.signal_side(world, &signals)?;
        }
        step_events.clear();
    }
    let decisions = signals.counts().decisions;
    Ok(EpisodeResult {
        scenario: scenario.to_owned(),
        controller: controller.name().to_owned(),
        seed,
        metrics: world.metrics(),
        decisions,
        mean_green: if greens > 0 {
            green_sum / greens as f64
        } else {
            f64::NAN
        },
        transitions: controls
            .iter()
            .filter_map(|c| c.pipeline().fuzzylight())
            .map(|f| f.stats().transitions)
            .sum(),
        rejected_messages: controls.iter().map(Control::rejected).sum(),
        rejections: {
            let mut by_reason = std::collections::BTreeMap::new();
            for c in &controls {
                for (name, &n) in Rejection::NAMES.iter().zip(&c.pipeline().stats().rejected) {
                    if n > 0 {
                        *by_reason.entry((*name).to_owned()).or_insert(0) += n;
                    }
                }
            }
            by_reason
        },
        wall_seconds: started.elapsed().as_secs_f64(),
    })
}
