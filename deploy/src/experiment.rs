//! One-process episodes: the world, and per intersection the same pipeline the distributed
//! nodes run (observation → detections → sensor → channel → controller → phase request).

use std::time::Instant;

use anyhow::{Context, Result, bail};
use fuzzylight_channel_sim::{Noise, NoiseConfig};
use fuzzylight_controller_node::duration::{Agent, OuNoise};
use fuzzylight_controller_node::fuzzylight::{DurationContext, FuzzyConfig, Variant};
use fuzzylight_controller_node::{
    BaselineConfig, BaselineKind, ControllerConfig, ControllerPipeline, MatrixConfig,
    StrategyConfig,
};
use fuzzylight_proto::{
    Detection, Header, IntersectionId, LaneGeometry, LaneIndex, PhaseIndex, Seconds, SensorLayout,
    SignalStatus,
};
use fuzzylight_sensor_node::{SensorConfig, SensorPipeline, Streams};
use fuzzylight_sim_world::{IntersectionLayout, IntersectionObservation, World};
use serde::Serialize;

/// The controller an episode runs at every intersection.
#[derive(Debug, Clone, PartialEq)]
pub enum ControllerSpec {
    /// A non-learning baseline on the 15 s protocol.
    Baseline(BaselineKind),
    /// FuzzyLight or one of its ablations.
    FuzzyLight(Variant),
}

impl ControllerSpec {
    /// The command-line name.
    pub fn name(&self) -> String {
        match self {
            Self::Baseline(kind) => kind.name().to_owned(),
            Self::FuzzyLight(v) => v.name().to_owned(),
        }
    }

    /// The streams its sensor must send.
    pub fn streams(&self) -> Streams {
        match self {
            Self::Baseline(_) => Streams::Features,
            Self::FuzzyLight(_) => Streams::Measurement,
        }
    }

    /// Parses a command-line name.
    pub fn from_name(name: &str) -> Result<Self> {
        if let Some(kind) = BaselineKind::from_name(name) {
            return Ok(Self::Baseline(kind));
        }
        if let Some(v) = Variant::from_name(name) {
            return Ok(Self::FuzzyLight(v));
        }
        let known: Vec<_> = BaselineKind::ALL
            .iter()
            .map(|k| k.name())
            .chain(Variant::ALL.iter().map(|v| v.name()))
            .collect();
        bail!("unknown controller {name:?} (known: {})", known.join(", "))
    }
}

/// How an episode runs.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeConfig {
    /// Engine steps to run.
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
    /// The FuzzyLight strategy (its recovery assumes the link's noise model).
    pub fuzzy: FuzzyConfig,
}

impl EpisodeConfig {
    /// The controller configuration for a controller spec.
    pub fn controller_config(&self, controller: &ControllerSpec) -> ControllerConfig {
        let strategy = match controller {
            ControllerSpec::Baseline(kind) => {
                StrategyConfig::Baseline(*kind, self.baselines.clone())
            }
            ControllerSpec::FuzzyLight(v) => {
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
            fuzzy: FuzzyConfig::default(),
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
    /// The benchmark's per-lane log ATT (s).
    pub log_att: f64,
    /// CityFlow's engine ATT (s).
    pub engine_att: f64,
    /// Vehicles that finished their route.
    pub throughput: u64,
    /// Vehicles generated.
    pub vehicles: u64,
    /// Stops per vehicle that entered the network.
    pub stops_per_vehicle: f64,
    /// Waiting vehicles on the entering lanes, averaged over steps and intersections.
    pub mean_queue: f64,
    /// Conflicting greens started without a full clearance (must be 0).
    pub clearance_violations: u64,
    /// Engine steps run.
    pub sim_steps: u64,
    /// Controller decisions taken (all intersections).
    pub decisions: u64,
    /// Mean green duration of the decisions that set one (FuzzyLight), seconds; NaN otherwise.
    #[serde(serialize_with = "nan_as_null")]
    pub mean_green: f64,
    /// DDPG transitions stored during the episode.
    pub transitions: u64,
    /// Sensor messages the controllers rejected (all reasons).
    pub rejected_messages: u64,
    /// The world's state hash at the end (hex), for determinism checks.
    pub state_hash: String,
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

/// Converts the world's layout of one intersection into the layout sensors and controllers
/// share; fails when the intersection is not a 4-approach, 3-lane, 4-phase one.
pub fn sensor_layout(layout: &IntersectionLayout) -> Result<SensorLayout> {
    let lanes = |infos: &[fuzzylight_sim_world::LaneInfo]| {
        infos
            .iter()
            .map(|l| LaneGeometry {
                lane_id: l.lane_id.clone(),
                length: l.length,
                road_length: l.road_length,
            })
            .collect::<Vec<_>>()
    };
    let to_u8 = |v: usize| u8::try_from(v).context("lane index out of range");
    let downstream = layout
        .downstream
        .iter()
        .map(|d| Ok([to_u8(d[0])?, to_u8(d[1])?, to_u8(d[2])?]))
        .collect::<Result<Vec<_>>>()?;
    let mut phase_lanes = Vec::new();
    for phase in 1..=SensorLayout::PHASES {
        let lanes = layout
            .phase_lanes
            .get(phase)
            .with_context(|| format!("intersection {} has no phase {phase}", layout.id))?;
        match lanes.as_slice() {
            &[a, b] => phase_lanes.push([to_u8(a)?, to_u8(b)?]),
            other => bail!(
                "intersection {}: phase {phase} serves {} controlled lanes, expected 2",
                layout.id,
                other.len()
            ),
        }
    }
    let out = SensorLayout {
        name: layout.id.clone(),
        entering: lanes(&layout.entering),
        exiting: lanes(&layout.exiting),
        downstream,
        phase_lanes,
    };
    out.validate()?;
    Ok(out)
}

/// The detections a detector at this intersection reports for an observation: every vehicle on
/// the entering lanes (indices 0..12) and exiting lanes (12..24), front first.
pub fn detections_of(obs: &IntersectionObservation, out: &mut Vec<Detection>) {
    out.clear();
    let lanes = obs.entering.iter().chain(&obs.exiting);
    for (index, lane) in lanes.enumerate() {
        for v in &lane.vehicles {
            out.push(Detection {
                lane: LaneIndex(index as u8),
                to_stop_line: v.to_stop_line,
                speed: v.speed,
            });
        }
    }
}

/// The signal's status as the controller sees it.
pub fn signal_status(world: &World, i: usize, header: Header) -> SignalStatus {
    let s = world.signal_state(i);
    SignalStatus {
        header,
        current_green: PhaseIndex(s.current_green as u8),
        in_clearance: s.in_clearance,
        requested: PhaseIndex(s.requested as u8),
        elapsed_steps: s.elapsed_steps,
    }
}

/// Runs one episode of `config.steps` steps on `world` (fresh, at step 0): per intersection a
/// sensor and a controller pipeline, joined by the channel's value noise, exactly as the
/// distributed nodes are joined in lockstep mode.
pub fn run_episode(
    world: &mut World,
    scenario: &str,
    seed: u32,
    controller: &ControllerSpec,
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
    controller: &ControllerSpec,
    config: &EpisodeConfig,
    mut learning: Option<Learning<'_>>,
) -> Result<EpisodeResult> {
    let started = Instant::now();
    let layouts = world
        .signals()
        .iter()
        .map(sensor_layout)
        .collect::<Result<Vec<_>>>()
        .context("building the intersection layouts")?;
    let noise = Noise::new(config.noise).context("noise configuration")?;
    let sensor_config = SensorConfig {
        streams: controller.streams(),
        ..config.sensor.clone()
    };
    let mut sensors = Vec::with_capacity(layouts.len());
    let mut controllers = Vec::with_capacity(layouts.len());
    for (i, layout) in layouts.iter().enumerate() {
        let id = IntersectionId(i as u32);
        let mut sensor = SensorPipeline::new(id, layout.clone(), sensor_config.clone())
            .with_context(|| format!("sensor of {}", layout.name))?;
        let mut ctrl =
            ControllerPipeline::new(id, layout.clone(), config.controller_config(controller))
                .with_context(|| format!("controller of {}", layout.name))?;
        let request = sensor.handshake_request();
        let reply = ctrl
            .handshake(&request)
            .with_context(|| format!("handshake of {}", layout.name))?;
        sensor
            .accept_handshake(&reply)
            .with_context(|| format!("handshake of {}", layout.name))?;
        sensors.push(sensor);
        controllers.push(ctrl);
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
    for _ in 0..config.steps {
        let step = world.step_count();
        let now = Seconds(world.time());
        for (i, (sensor, ctrl)) in sensors.iter_mut().zip(controllers.iter_mut()).enumerate() {
            let header = Header {
                intersection: ctrl.id(),
                seq: step,
                sim_time: now,
                epoch: 0,
            };
            let status = signal_status(world, i, header);
            if !ctrl.due(step, &status) {
                continue;
            }
            world.observe(i, &mut obs);
            detections_of(&obs, &mut detections);
            for mut message in sensor.process(step, now, &detections) {
                noise.corrupt(&mut message);
                // A rejection is counted by the controller; the decision uses what it has.
                let _ = ctrl.on_message(&message);
            }
            let ctx = learning.as_mut().map(|l| DurationContext {
                agent: &mut *l.agent,
                explore: noises.get_mut(i),
                learn: l.learn,
            });
            if let Some(request) = ctrl.decide_with(step, now, &status, ctx) {
                if let Some(g) = request.green {
                    green_sum += g.0;
                    greens += 1;
                }
                world
                    .request_phase(i, usize::from(request.phase.0))
                    .with_context(|| format!("intersection {}", layouts[i].name))?;
            }
        }
        world.step();
    }
    let m = world.metrics();
    Ok(EpisodeResult {
        scenario: scenario.to_owned(),
        controller: controller.name(),
        seed,
        log_att: m.log_att,
        engine_att: m.engine_att,
        throughput: m.throughput,
        vehicles: m.vehicles,
        stops_per_vehicle: m.stops_per_vehicle,
        mean_queue: m.mean_queue,
        clearance_violations: m.clearance_violations,
        sim_steps: m.sim_steps,
        decisions: controllers.iter().map(|c| c.stats().decisions).sum(),
        mean_green: if greens > 0 {
            green_sum / greens as f64
        } else {
            f64::NAN
        },
        transitions: controllers
            .iter()
            .filter_map(|c| c.fuzzylight())
            .map(|f| f.stats().transitions)
            .sum(),
        rejected_messages: controllers.iter().map(|c| c.stats().rejected_total()).sum(),
        state_hash: format!("{:016x}", world.state_hash()),
        wall_seconds: started.elapsed().as_secs_f64(),
    })
}
