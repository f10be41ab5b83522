//! The controller-node process (with the `node` feature): for each of its intersections it
//! serves the handshake queryable, takes the sensor's data through the channel, and decides
//! with the [`ControllerPipeline`] — in lockstep when the world's status for a due step
//! arrives, in real time on its own timer.
//!
//! Fallback: when its sensor's data stops (liveliness lost; in lockstep, the step's data not
//! there within `fallback.data_wait_ms`; in real time, the newest data older than
//! `fallback.stale_after_s`), the controller decides by the fixed plan and says so in its
//! answer; it returns to adaptive control when data comes back. Entries and fixed-plan
//! decisions are counted and reported to the world in every answer.

use std::ffi::OsString;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use fuzzylight_proto::lockstep::{self, ControllerAck, Coordination, LayoutReply};
use fuzzylight_proto::topics::{Role, Stream, Topics};
use fuzzylight_proto::{
    Header, IntersectionId, Message, PhaseRequest, SignalStatus, StreamKind, TimeMode,
};
use fuzzylight_runtime::config::Override;
use fuzzylight_runtime::notify::ReadyGate;
use fuzzylight_runtime::presence::{Presence, announce};
use fuzzylight_runtime::query::ask_until;
use fuzzylight_runtime::{CommonArgs, RateLimited, Shutdown, ZenohConfig, ZenohMode};
use serde::{Deserialize, Serialize};
use tokio::time::Instant;
use tracing::{Instrument, debug, info, info_span, warn};
use zenoh::Wait;
use zenoh::qos::{CongestionControl, Priority};

use crate::baselines::{BaselineConfig, FallbackPlan};
use crate::duration::{Agent, DdpgConfig, OuNoise};
use crate::fuzzylight::{DurationContext, FuzzyConfig, Variant};
use crate::pipeline::{ControllerConfig, ControllerPipeline, MatrixConfig, StrategyConfig};

/// Fallback tunables.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FallbackConfig {
    /// Lockstep: how long to wait for a due step's sensor data while the sensor is present,
    /// ms of wall time (keep it below the world's step deadline).
    pub data_wait_ms: u64,
    /// Real time: data older than this (simulated seconds) counts as stopped.
    pub stale_after_s: f64,
    /// Lockstep: this many decisions in a row whose data the link did not deliver (the
    /// channel's gap notices) count as stopped; 0: never.
    pub gaps_to_fallback: u64,
}

impl Default for FallbackConfig {
    fn default() -> Self {
        Self {
            data_wait_ms: 1500,
            stale_after_s: 1.5,
            gaps_to_fallback: 3,
        }
    }
}

/// Real-time tunables.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RealtimeTiming {
    /// Wall time between decisions, ms (15 s at 1× for the 15 s protocol).
    pub decision_period_ms: u64,
    /// Wall time between fallback checks, ms.
    pub check_period_ms: u64,
}

impl Default for RealtimeTiming {
    fn default() -> Self {
        Self {
            decision_period_ms: 15_000,
            check_period_ms: 200,
        }
    }
}

/// On-board training of the DDPG agent (METHOD.md: the duration network is trained online).
///
/// Off by default: a deployment runs the checkpoint it was given. On, each intersection's
/// controller stores its own transitions, explores with OU noise seeded from `seed` and the
/// intersection, runs a training pass (`updates_per_pass` DDPG steps) after every
/// `train_every` new transitions, and writes its checkpoint to `save_dir/i<id>` after each pass
/// (atomically per file), so a restart can resume from it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OnlineLearning {
    /// Train on board.
    pub enabled: bool,
    /// Explore with OU noise while training.
    pub explore: bool,
    /// Seed of the exploration noise (and of a fresh agent when no model is given).
    pub seed: u64,
    /// New transitions between training passes.
    pub train_every: u64,
    /// Where to write the checkpoint after each pass (`None`: not written).
    pub save_dir: Option<PathBuf>,
}

impl Default for OnlineLearning {
    fn default() -> Self {
        Self {
            enabled: false,
            explore: true,
            seed: 0,
            train_every: 60,
            save_dir: None,
        }
    }
}

/// The strategy a node runs, parsed from its name.
pub use crate::pipeline::NamedStrategy as NodeStrategy;

/// The controller node's configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ControllerNodeConfig {
    /// Deployment scope.
    pub scope: String,
    /// The intersections this process controls.
    pub intersections: Vec<u32>,
    /// `lockstep` or `realtime`.
    pub mode: TimeMode,
    /// Strategy: `fixed-time`, `max-pressure`, `efficient-mp`, `advanced-mp`, or FuzzyLight:
    /// `fuzzylight`, `fuzzylight-cycle`, `fuzzylight-phase`, `fuzzylight-raw`,
    /// `fuzzylight-no-attention`.
    pub strategy: String,
    /// Tunables of the baselines.
    pub baselines: BaselineConfig,
    /// FuzzyLight: recovery (decoder, the link noise it assumes), clearance and segments.
    pub fuzzy: FuzzyConfig,
    /// FuzzyLight: the DDPG checkpoint directory (`fuzzylight train --out`); required by the
    /// variants with a learned green unless online learning starts from a fresh agent.
    pub model: Option<PathBuf>,
    /// FuzzyLight: on-board training.
    pub learning: OnlineLearning,
    /// Directory of the intersections' pre-shared keys (`<id>.key`, mode 600); the variable
    /// `FUZZYLIGHT_KEY_<id>` takes precedence. Neither: an unkeyed lab setup.
    pub key_dir: Option<PathBuf>,
    /// The sensing matrix of the handshake.
    pub matrix: MatrixConfig,
    /// Steps between decisions of the fixed-grid strategies; 0: as the world says.
    pub decision_steps: u64,
    /// Fallback tunables.
    pub fallback: FallbackConfig,
    /// Real-time tunables.
    pub realtime: RealtimeTiming,
    /// Layout query timing: each attempt waits `retry_ms`; give up after `timeout_ms`.
    pub layout_retry_ms: u64,
    /// See `layout_retry_ms`.
    pub layout_timeout_ms: u64,
    /// zenoh session (default: a client of `tcp/127.0.0.1:7447`).
    pub zenoh: ZenohConfig,
}

impl Default for ControllerNodeConfig {
    fn default() -> Self {
        Self {
            scope: "default".into(),
            intersections: vec![0],
            mode: TimeMode::Lockstep,
            strategy: "max-pressure".into(),
            baselines: BaselineConfig::default(),
            fuzzy: FuzzyConfig::default(),
            model: None,
            learning: OnlineLearning::default(),
            key_dir: None,
            matrix: MatrixConfig::default(),
            decision_steps: 0,
            fallback: FallbackConfig::default(),
            realtime: RealtimeTiming::default(),
            layout_retry_ms: 500,
            layout_timeout_ms: 60_000,
            zenoh: ZenohConfig::loopback(ZenohMode::Client, 7447),
        }
    }
}

impl ControllerNodeConfig {
    /// Checks what the types cannot.
    pub fn validate(&self) -> Result<()> {
        self.zenoh.check().context("zenoh")?;
        Topics::new(&self.scope).context("scope")?;
        if self.intersections.is_empty() {
            bail!("intersections is empty: a controller node serves at least one");
        }
        let strategy = self.strategy_kind()?;
        if strategy.needs_agent() && self.model.is_none() && !self.learning.enabled {
            bail!(
                "strategy {} takes its greens from a DDPG checkpoint: set `model` to a checkpoint \
                 directory (e.g. deploy/models/city1-gaussian1) or enable learning.enabled to \
                 train a fresh agent on board",
                self.strategy
            );
        }
        if self.learning.enabled && self.learning.train_every == 0 {
            bail!("learning.train_every must be positive");
        }
        if self.realtime.decision_period_ms == 0 || self.realtime.check_period_ms == 0 {
            bail!("realtime periods must be positive");
        }
        Ok(())
    }

    /// The strategy named by `strategy`.
    pub fn strategy_kind(&self) -> Result<NodeStrategy> {
        Ok(NodeStrategy::from_name(&self.strategy)?)
    }

    /// The agent of one intersection: the checkpoint in `model`, else (online learning) a
    /// fresh agent from `learning.seed`; `None` for strategies without a learned green.
    pub fn load_agent(&self, id: IntersectionId) -> Result<Option<Agent>> {
        let strategy = self.strategy_kind()?;
        if !strategy.needs_agent() {
            return Ok(None);
        }
        let agent = match &self.model {
            Some(dir) => {
                Agent::load(dir)
                    .with_context(|| format!("loading model {}", dir.display()))?
                    .0
            }
            None => {
                let cfg = DdpgConfig {
                    no_attention: strategy == NodeStrategy::FuzzyLight(Variant::NoAttention),
                    ..DdpgConfig::default()
                };
                Agent::new(cfg, self.learning.seed.wrapping_add(u64::from(id.0)))?
            }
        };
        Ok(Some(agent))
    }
}

/// `controller-node`.
#[derive(Debug, clap::Parser)]
#[command(
    name = "controller-node",
    version,
    about = "Per intersection: the FuzzyLight controller or a baseline"
)]
pub struct Cli {
    /// Shared node flags.
    #[command(flatten)]
    pub common: CommonArgs,
    /// Deployment scope.
    #[arg(long)]
    pub scope: Option<String>,
    /// Intersections controlled, comma-separated.
    #[arg(long, value_delimiter = ',')]
    pub intersections: Vec<u32>,
    /// Strategy name.
    #[arg(long)]
    pub strategy: Option<String>,
    /// `lockstep` or `realtime`.
    #[arg(long)]
    pub mode: Option<TimeMode>,
    /// zenoh endpoint to connect to (repeatable).
    #[arg(long)]
    pub connect: Vec<String>,
}

/// The environment prefix of this node's settings.
pub const ENV_PREFIX: &str = "FUZZYLIGHT_CONTROLLER";

impl Cli {
    fn flags(&self) -> Vec<Override> {
        let mut out = Vec::new();
        if let Some(s) = &self.scope {
            out.push(Override::flag("scope", s.clone(), "--scope"));
        }
        if !self.intersections.is_empty() {
            let list: Vec<String> = self.intersections.iter().map(u32::to_string).collect();
            out.push(Override::flag(
                "intersections",
                format!("[{}]", list.join(",")),
                "--intersections",
            ));
        }
        if let Some(s) = &self.strategy {
            out.push(Override::flag("strategy", s.clone(), "--strategy"));
        }
        if let Some(m) = self.mode {
            out.push(Override::flag("mode", m.to_string(), "--mode"));
        }
        if !self.connect.is_empty() {
            out.push(Override::strings(
                "zenoh.connect",
                &self.connect,
                "--connect",
            ));
        }
        out
    }
}

/// The whole binary.
pub fn main_entry(args: impl IntoIterator<Item = OsString>) -> ExitCode {
    let cli: Cli = match fuzzylight_runtime::cli::parse_args(args) {
        Ok(cli) => cli,
        Err(code) => return code,
    };
    fuzzylight_runtime::cli::run_node(
        &cli.common,
        ENV_PREFIX,
        cli.flags(),
        ControllerNodeConfig::validate,
        |config, shutdown| async move {
            let session = fuzzylight_runtime::open_session(&config.zenoh).await?;
            let result = run(session.clone(), config, shutdown).await;
            let _ = session.close().await;
            result
        },
    )
}

/// Controls the configured intersections on an open session until `shutdown`.
pub async fn run(
    session: zenoh::Session,
    config: ControllerNodeConfig,
    shutdown: Shutdown,
) -> Result<()> {
    let topics = Topics::new(&config.scope)?;
    let presence = Arc::new(
        Presence::follow(&session, &topics)
            .await
            .map_err(anyhow::Error::from_boxed)?,
    );
    let gate = Arc::new(ReadyGate::new(
        config.intersections.len(),
        format!(
            "controller serving intersections {:?}",
            config.intersections
        ),
    ));
    let mut tasks = tokio::task::JoinSet::new();
    for &id in &config.intersections {
        let id = IntersectionId(id);
        let (session, topics, config, shutdown, presence, gate) = (
            session.clone(),
            topics.clone(),
            config.clone(),
            shutdown.clone(),
            presence.clone(),
            gate.clone(),
        );
        tasks.spawn(
            async move {
                control(session, topics, config, id, presence, gate, shutdown)
                    .await
                    .with_context(|| format!("controller of {id}"))
            }
            .instrument(info_span!("controller", intersection = id.0)),
        );
    }
    let mut result = Ok(());
    while let Some(joined) = tasks.join_next().await {
        if let Err(e) = joined.map_err(anyhow::Error::from).and_then(|r| r) {
            shutdown.trigger();
            if result.is_ok() {
                result = Err(e);
            }
        }
    }
    result
}

async fn fetch_layout(
    session: &zenoh::Session,
    topics: &Topics,
    config: &ControllerNodeConfig,
    id: IntersectionId,
    shutdown: &Shutdown,
) -> Result<LayoutReply> {
    let key = topics.intersection(id, Stream::Layout);
    Ok(ask_until(
        session,
        &key,
        None,
        Duration::from_millis(config.layout_retry_ms),
        Duration::from_millis(config.layout_timeout_ms),
        shutdown,
        |bytes| match lockstep::decode(bytes) {
            Ok(Coordination::Layout(l)) if l.intersection == id => Ok(l),
            Ok(_) => Err("not a layout of this intersection".into()),
            Err(e) => Err(e.to_string()),
        },
    )
    .await?)
}

/// One intersection's decision state in the node.
struct Controller {
    id: IntersectionId,
    pipeline: ControllerPipeline,
    fixed: FallbackPlan,
    decision_steps: u64,
    /// The newest step whose sensor message the link announced as not delivered.
    gap_seq: Option<u64>,
    /// Decisions in a row taken on a gap.
    gaps_in_a_row: u64,
    /// The sensor's liveliness token has been seen at least once.
    sensor_seen: bool,
    in_fallback: bool,
    fallbacks: u64,
    fallback_decisions: u64,
    undecodable: u64,
    duplicates: u64,
    bad: RateLimited,
    /// FuzzyLight: the on-board agent, its exploration noise and the training schedule.
    agent: Option<Agent>,
    explore: Option<OuNoise>,
    learning: OnlineLearning,
    transitions_at_pass: u64,
}

impl Controller {
    fn rejected(&self) -> u64 {
        self.pipeline.stats().rejected_total() + self.undecodable
    }

    /// Takes a sensor message (through the channel).
    fn on_sensor_bytes(&mut self, bytes: &[u8]) {
        let message = match fuzzylight_proto::decode(bytes) {
            Ok(m) => m,
            Err(e) => {
                self.undecodable += 1;
                if let Some(n) = self.bad.hit() {
                    warn!(occurrences = n, "undecodable sensor message: {e}");
                }
                return;
            }
        };
        let (stream, seq) = match &message {
            Message::Features(f) => (Some(true), f.header.seq),
            Message::Measurement(m) => (Some(false), m.header.seq),
            Message::Sealed(s) if s.stream == StreamKind::Features => (Some(true), s.seq),
            Message::Sealed(s) if s.stream == StreamKind::Measurement => (Some(false), s.seq),
            Message::LinkGap(_) => (None, 0),
            Message::Sealed(s) if s.stream == StreamKind::LinkGap => (None, 0),
            _ => (Some(false), 0),
        };
        let Some(is_features) = stream else {
            match self.pipeline.link_gap(&message) {
                Ok(seq) => self.gap_seq = Some(self.gap_seq.map_or(seq, |g| g.max(seq))),
                Err(r) => {
                    if let Some(n) = self.bad.hit() {
                        warn!(occurrences = n, "gap notice rejected: {r}");
                    }
                }
            }
            return;
        };
        // A step sent again (a lockstep retransmission, a duplicate on the link) reaches us
        // again: not an attack, not a rejection.
        let newest = if is_features {
            self.features_seq()
        } else {
            self.y_seq()
        };
        if newest == Some(seq) && !matches!(message, Message::Sealed(_)) {
            self.duplicates += 1;
            return;
        }
        // A keyed pair's duplicate is indistinguishable from a replay: it is counted as one and
        // changes nothing.
        if let Err(r) = self.pipeline.on_message(&message)
            && let Some(n) = self.bad.hit()
        {
            warn!(occurrences = n, "sensor message rejected: {r}");
        }
    }

    fn features_seq(&self) -> Option<u64> {
        self.pipeline.features().map(|f| f.header.seq)
    }

    fn y_seq(&self) -> Option<u64> {
        self.pipeline.measurement().map(|m| m.header.seq)
    }

    /// True when the data a decision at `step` needs has arrived: the measurement y for
    /// FuzzyLight, the features for the baselines.
    fn has_data_for(&self, step: u64) -> bool {
        if self.pipeline.reads_measurements() {
            self.y_seq() == Some(step)
        } else {
            self.features_seq() == Some(step)
        }
    }

    /// Lockstep: whether to wait no longer for step `step`'s data and how to decide: `None`
    /// while it may still come; `Some(adaptive)` once it is there or announced as not
    /// delivered (then adaptive on the newest data, until `gaps_to_fallback` gaps in a row).
    fn ready_for(&mut self, step: u64, gaps_to_fallback: u64) -> Option<bool> {
        if self.has_data_for(step) {
            self.gaps_in_a_row = 0;
            return Some(true);
        }
        if self.gap_seq == Some(step) {
            self.gaps_in_a_row += 1;
            let stopped = gaps_to_fallback > 0 && self.gaps_in_a_row >= gaps_to_fallback;
            return Some(!stopped);
        }
        None
    }

    /// The sim time of the newest accepted data the strategy reads.
    fn newest_data_time(&self) -> Option<f64> {
        if self.pipeline.reads_measurements() {
            self.pipeline.measurement().map(|m| m.header.sim_time.0)
        } else {
            self.pipeline.features().map(|f| f.header.sim_time.0)
        }
    }

    fn next_grid(&self, step: u64) -> u64 {
        (step / self.decision_steps + 1) * self.decision_steps
    }

    /// An adaptive decision (FuzzyLight with the on-board agent, exploring and storing
    /// transitions when learning online), then any training pass that is due.
    fn decide_adaptive(&mut self, step: u64, status: &SignalStatus) -> Option<PhaseRequest> {
        let sim_time = status.header.sim_time;
        let learn = self.learning.enabled;
        let ctx = self.agent.as_mut().map(|agent| DurationContext {
            agent,
            explore: if learn { self.explore.as_mut() } else { None },
            learn,
        });
        self.pipeline.decide_with(step, sim_time, status, ctx)
    }

    /// After an answer is sent: a training pass when one is due (learning online), so the
    /// pass never delays a decision.
    fn train_if_due(&mut self) {
        if !self.learning.enabled {
            return;
        }
        let Some(stats) = self.pipeline.fuzzylight().map(|f| f.stats()) else {
            return;
        };
        if stats.transitions < self.transitions_at_pass + self.learning.train_every {
            return;
        }
        let Some(agent) = self.agent.as_mut() else {
            return;
        };
        self.transitions_at_pass = stats.transitions;
        let t = agent.train_pass();
        info!(
            transitions = stats.transitions,
            updates = t.steps,
            critic_loss = t.critic_loss,
            actor_loss = t.actor_loss,
            "on-board training pass"
        );
        if let Some(dir) = &self.learning.save_dir {
            let dir = dir.join(format!("i{}", self.id.0));
            match agent.save(&dir, "online") {
                Ok(()) => debug!(dir = %dir.display(), "checkpoint written"),
                Err(e) => warn!(dir = %dir.display(), "could not write the checkpoint: {e}"),
            }
        }
    }

    /// A decision at `step`: adaptive when `adaptive`, else the fixed plan.
    fn decide(
        &mut self,
        step: u64,
        status: &SignalStatus,
        adaptive: bool,
    ) -> (Option<PhaseRequest>, u64) {
        if adaptive {
            if self.in_fallback {
                self.in_fallback = false;
                info!(step, "sensor data back: adaptive control");
            }
            let request = self.decide_adaptive(step, status);
            (request, self.pipeline.next_due(step))
        } else {
            if !self.in_fallback {
                self.in_fallback = true;
                self.fallbacks += 1;
                // A green whose successor state is not observed yields no transition, and
                // adaptive control restarts with a fresh decision.
                self.pipeline.end_episode();
                warn!(step, "sensor data stopped: fixed plan");
            }
            self.fallback_decisions += 1;
            (Some(self.fixed.request(step, status)), self.next_grid(step))
        }
    }

    fn ack(&self, step: u64, request: Option<PhaseRequest>, next_due: u64) -> ControllerAck {
        let keyed = self.pipeline.is_keyed();
        let command = match (keyed, request) {
            (true, Some(r)) => match self.pipeline.command_message(r) {
                Message::Sealed(sealed) => Some(sealed),
                _ => None,
            },
            _ => None,
        };
        ControllerAck {
            intersection: self.id,
            step,
            request: if keyed { None } else { request },
            command,
            next_due,
            fallback: self.in_fallback,
            fallbacks: self.fallbacks,
            fallback_decisions: self.fallback_decisions,
            rejected: self.rejected(),
        }
    }
}

type Fifo<T> = zenoh::handlers::FifoChannelHandler<T>;

async fn control(
    session: zenoh::Session,
    topics: Topics,
    config: ControllerNodeConfig,
    id: IntersectionId,
    presence: Arc<Presence>,
    gate: Arc<ReadyGate>,
    shutdown: Shutdown,
) -> Result<()> {
    let layout = fetch_layout(&session, &topics, &config, id, &shutdown).await?;
    let decision_steps = if config.decision_steps > 0 {
        config.decision_steps
    } else {
        layout.decision_steps.max(1)
    };
    let strategy = match config.strategy_kind()? {
        NodeStrategy::Baseline(kind) => StrategyConfig::Baseline(kind, config.baselines.clone()),
        NodeStrategy::FuzzyLight(variant) => StrategyConfig::FuzzyLight(
            variant,
            FuzzyConfig {
                decision_steps,
                ..config.fuzzy.clone()
            },
        ),
    };
    let pipeline_config = ControllerConfig {
        matrix: config.matrix.clone(),
        strategy,
        decision_steps,
    };
    let agent = config.load_agent(id)?;
    let explore = match (&agent, config.learning.enabled && config.learning.explore) {
        (Some(agent), true) => Some(
            agent.noise(
                config
                    .learning
                    .seed
                    .wrapping_mul(1_000_003)
                    .wrapping_add(u64::from(id.0)),
            ),
        ),
        _ => None,
    };
    let fixed = FallbackPlan::new(config.baselines.clone(), &layout.layout);
    let mut pipeline = ControllerPipeline::new(id, layout.layout, pipeline_config)?;
    if let Some(key) = fuzzylight_runtime::keys::load_key(config.key_dir.as_deref(), id)? {
        info!("keyed: sealed handshake and data required");
        pipeline = pipeline.with_key(key);
    }
    let mut c = Controller {
        id,
        pipeline,
        fixed,
        decision_steps,
        gap_seq: None,
        gaps_in_a_row: 0,
        sensor_seen: false,
        in_fallback: false,
        fallbacks: 0,
        fallback_decisions: 0,
        undecodable: 0,
        duplicates: 0,
        bad: RateLimited::default(),
        agent,
        explore,
        learning: config.learning.clone(),
        transitions_at_pass: 0,
    };
    let handshakes: zenoh::query::Queryable<Fifo<zenoh::query::Query>> = session
        .declare_queryable(topics.intersection(id, Stream::Handshake))
        .await
        .map_err(anyhow::Error::from_boxed)?;
    let sub = |stream| session.declare_subscriber(topics.intersection(id, stream));
    let features = sub(Stream::Features)
        .await
        .map_err(anyhow::Error::from_boxed)?;
    let ys = sub(Stream::Y).await.map_err(anyhow::Error::from_boxed)?;
    let statuses = sub(Stream::Status)
        .await
        .map_err(anyhow::Error::from_boxed)?;
    let ack_pub = session
        .declare_publisher(topics.intersection(id, Stream::Ack))
        .priority(Priority::RealTime)
        .congestion_control(CongestionControl::Block)
        .express(true)
        .await
        .map_err(anyhow::Error::from_boxed)?;
    let command_pub = session
        .declare_publisher(topics.intersection(id, Stream::Command))
        .priority(Priority::RealTime)
        .congestion_control(CongestionControl::Block)
        .express(true)
        .await
        .map_err(anyhow::Error::from_boxed)?;
    let _token = announce(&session, &topics, Role::Controller, id.0)
        .await
        .map_err(anyhow::Error::from_boxed)?;
    info!(strategy = %config.strategy, decision_steps, mode = ?config.mode, "controller ready");
    gate.arrive();
    let ports = Ports {
        handshakes,
        features,
        ys,
        statuses,
        ack_pub,
        command_pub,
    };
    match config.mode {
        TimeMode::Lockstep => lockstep_loop(&mut c, &ports, &config, &presence, &shutdown).await,
        TimeMode::Realtime => realtime_loop(&mut c, &ports, &config, &presence, &shutdown).await,
    }
}

struct Ports {
    handshakes: zenoh::query::Queryable<Fifo<zenoh::query::Query>>,
    features: zenoh::pubsub::Subscriber<Fifo<zenoh::sample::Sample>>,
    ys: zenoh::pubsub::Subscriber<Fifo<zenoh::sample::Sample>>,
    statuses: zenoh::pubsub::Subscriber<Fifo<zenoh::sample::Sample>>,
    ack_pub: zenoh::pubsub::Publisher<'static>,
    command_pub: zenoh::pubsub::Publisher<'static>,
}

fn answer_handshake(c: &mut Controller, query: &zenoh::query::Query) {
    let key = query.key_expr().as_str().to_owned();
    let request = query
        .payload()
        .map(|p| fuzzylight_proto::decode(&p.to_bytes()));
    let reply = match request {
        Some(Ok(message)) => c
            .pipeline
            .handshake_message(&message)
            .map_err(|e| e.to_string()),
        Some(Err(e)) => Err(e.to_string()),
        None => Err("empty handshake request".to_owned()),
    };
    let sent = match reply {
        Ok(reply) => {
            info!(
                epoch = c.pipeline.epoch(),
                keyed = c.pipeline.is_keyed(),
                "handshake answered: new epoch"
            );
            query.reply(key, fuzzylight_proto::encode(&reply)).wait()
        }
        Err(why) => {
            c.undecodable += 1;
            if let Some(n) = c.bad.hit() {
                warn!(occurrences = n, "handshake refused: {why}");
            }
            query.reply_err(why).wait()
        }
    };
    if let Err(e) = sent {
        warn!("could not answer a handshake: {e}");
    }
}

fn decode_status(c: &mut Controller, bytes: &[u8]) -> Option<SignalStatus> {
    let opened = match fuzzylight_proto::decode(bytes) {
        Ok(message) => c
            .pipeline
            .open_status(&message)
            .map_err(|r| format!("status rejected: {r}")),
        Err(e) => {
            c.undecodable += 1;
            Err(format!("undecodable status: {e}"))
        }
    };
    match opened {
        Ok(status) => Some(status),
        Err(why) => {
            if let Some(n) = c.bad.hit() {
                warn!(occurrences = n, "{why}");
            }
            None
        }
    }
}

async fn lockstep_loop(
    c: &mut Controller,
    ports: &Ports,
    config: &ControllerNodeConfig,
    presence: &Presence,
    shutdown: &Shutdown,
) -> Result<()> {
    let data_wait = Duration::from_millis(config.fallback.data_wait_ms);
    let mut presence_rx = presence.subscribe();
    let mut pending: Option<SignalStatus> = None;
    let mut wait_until: Option<Instant> = None;
    let mut last_ack: Option<(u64, Vec<u8>)> = None;
    loop {
        let sleep_to = wait_until.unwrap_or_else(|| Instant::now() + Duration::from_secs(3600));
        tokio::select! {
            q = ports.handshakes.recv_async() => {
                let Ok(q) = q else { bail!("handshake queryable closed") };
                answer_handshake(c, &q);
            }
            s = ports.features.recv_async() => {
                let Ok(s) = s else { bail!("features subscriber closed") };
                c.on_sensor_bytes(&s.payload().to_bytes());
            }
            s = ports.ys.recv_async() => {
                let Ok(s) = s else { bail!("y subscriber closed") };
                c.on_sensor_bytes(&s.payload().to_bytes());
            }
            s = ports.statuses.recv_async() => {
                let Ok(s) = s else { bail!("status subscriber closed") };
                let Some(status) = decode_status(c, &s.payload().to_bytes()) else { continue };
                let step = status.header.seq;
                match &last_ack {
                    Some((done, bytes)) if *done == step => {
                        // The world sent the step again: answer again, identically.
                        ports.ack_pub.put(bytes.clone()).await.map_err(anyhow::Error::from_boxed)?;
                        continue;
                    }
                    Some((done, _)) if *done > step => continue,
                    _ => {}
                }
                if pending.as_ref().is_none_or(|p| p.header.seq != step) {
                    pending = Some(status);
                    wait_until = None;
                }
            }
            changed = presence_rx.changed() => {
                if changed.is_err() {
                    bail!("presence tracking ended");
                }
            }
            _ = tokio::time::sleep_until(sleep_to) => {}
            _ = shutdown.wait() => return Ok(()),
        }
        c.sensor_seen |= presence.contains(Role::Sensor, c.id.0);
        let Some(status) = pending else { continue };
        let step = status.header.seq;
        let adaptive = if let Some(adaptive) = c.ready_for(step, config.fallback.gaps_to_fallback) {
            Some(adaptive)
        } else if !presence.contains(Role::Sensor, c.id.0)
            && (c.sensor_seen || c.pipeline.newest_seq().is_some())
        {
            // A sensor that was there and left: no wait. One not seen yet (its token may
            // still be on the way at the start) is waited for like a late message.
            Some(false)
        } else {
            match wait_until {
                None => {
                    wait_until = Some(Instant::now() + data_wait);
                    None
                }
                Some(t) if Instant::now() >= t => Some(false),
                Some(_) => None,
            }
        };
        let Some(adaptive) = adaptive else { continue };
        let (request, next_due) = c.decide(step, &status, adaptive);
        let ack = c.ack(step, request, next_due);
        let bytes = lockstep::encode(&Coordination::Ack(ack));
        ports
            .ack_pub
            .put(bytes.clone())
            .await
            .map_err(anyhow::Error::from_boxed)?;
        debug!(step, adaptive, next_due, "answered");
        c.train_if_due();
        last_ack = Some((step, bytes));
        pending = None;
        wait_until = None;
    }
}

async fn realtime_loop(
    c: &mut Controller,
    ports: &Ports,
    config: &ControllerNodeConfig,
    presence: &Presence,
    shutdown: &Shutdown,
) -> Result<()> {
    let period = Duration::from_millis(config.realtime.decision_period_ms);
    // Wall time of one simulated step at this speed (the decision period spans the grid).
    let step_wall = period / u32::try_from(c.decision_steps.max(1)).unwrap_or(u32::MAX);
    let mut next_decision_at = Instant::now() + period;
    let mut check_timer =
        tokio::time::interval(Duration::from_millis(config.realtime.check_period_ms));
    check_timer.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut latest: Option<SignalStatus> = None;
    let mut decisions = 0u64;
    let mut last_decision_step = 0u64;
    loop {
        let mut decide_now = false;
        tokio::select! {
            q = ports.handshakes.recv_async() => {
                let Ok(q) = q else { bail!("handshake queryable closed") };
                answer_handshake(c, &q);
            }
            s = ports.features.recv_async() => {
                let Ok(s) = s else { bail!("features subscriber closed") };
                c.on_sensor_bytes(&s.payload().to_bytes());
            }
            s = ports.ys.recv_async() => {
                let Ok(s) = s else { bail!("y subscriber closed") };
                c.on_sensor_bytes(&s.payload().to_bytes());
            }
            s = ports.statuses.recv_async() => {
                let Ok(s) = s else { bail!("status subscriber closed") };
                if let Some(status) = decode_status(c, &s.payload().to_bytes())
                    && latest.is_none_or(|l| status.header.seq > l.header.seq)
                {
                    latest = Some(status);
                }
            }
            _ = tokio::time::sleep_until(next_decision_at) => decide_now = true,
            _ = check_timer.tick() => {}
            _ = shutdown.wait() => return Ok(()),
        }
        let Some(status) = latest else { continue };
        let fresh = presence.contains(Role::Sensor, c.id.0)
            && c.newest_data_time()
                .is_some_and(|t| status.header.sim_time.0 - t <= config.fallback.stale_after_s);
        let changed_mode = fresh == c.in_fallback;
        if !decide_now && !changed_mode {
            continue;
        }
        let (request, ack_step) = if decide_now || (changed_mode && !fresh) {
            // The fixed-grid strategies decide on their grid: number decisions on it, so each
            // is due. FuzzyLight decides on the world's steps and says when its green ends.
            decisions += 1;
            let event_driven = c.pipeline.reads_measurements() && fresh;
            let pipeline_step = if event_driven {
                status.header.seq
            } else {
                decisions * c.decision_steps
            };
            let (request, next_due) = c.decide(pipeline_step, &status, fresh);
            next_decision_at = if event_driven {
                let steps = next_due.saturating_sub(pipeline_step).max(1);
                Instant::now() + step_wall * u32::try_from(steps).unwrap_or(u32::MAX)
            } else {
                Instant::now() + period
            };
            last_decision_step = status.header.seq;
            (
                request.map(|r| PhaseRequest {
                    header: Header {
                        seq: status.header.seq,
                        ..r.header
                    },
                    ..r
                }),
                status.header.seq,
            )
        } else {
            // Data came back between decisions: adaptive from the next decision on.
            c.in_fallback = false;
            info!("sensor data back: adaptive control from the next decision");
            (None, last_decision_step)
        };
        if let Some(r) = &request {
            ports
                .command_pub
                .put(fuzzylight_proto::encode(&c.pipeline.command_message(*r)))
                .await
                .map_err(anyhow::Error::from_boxed)?;
        }
        c.train_if_due();
        // Tell the world how we decide (it records mode changes and counts).
        let ack = c.ack(ack_step, None, 0);
        ports
            .ack_pub
            .put(lockstep::encode(&Coordination::Ack(ack)))
            .await
            .map_err(anyhow::Error::from_boxed)?;
    }
}
