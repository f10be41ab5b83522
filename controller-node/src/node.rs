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
use std::time::Duration;

use anyhow::{Context, Result, bail};
use fuzzylight_proto::lockstep::{self, Coordination};
use fuzzylight_proto::topics::{Role, Stream, Topics};
use fuzzylight_proto::{Header, IntersectionId, PhaseRequest, SignalStatus, TimeMode};
use fuzzylight_runtime::cli::{Flags, NodeCli};
use fuzzylight_runtime::config::Override;
use fuzzylight_runtime::metrics;
use fuzzylight_runtime::ports::{self, Urgency};
use fuzzylight_runtime::presence::{Presence, announce};
use fuzzylight_runtime::serve::{Site, check_intersections, serve_each};
use fuzzylight_runtime::{CommonArgs, RateLimited, Shutdown, ZenohConfig, ZenohMode};
use serde::{Deserialize, Serialize};
use tokio::time::Instant;
use tracing::{debug, info, warn};
use zenoh::Wait;

use crate::baselines::{BaselineConfig, FallbackPlan};
use crate::control::{Control, Handled, Input, Poll, SensorView, TrainSchedule};
use crate::duration::{Agent, DdpgConfig, Inference};
use crate::fuzzylight::{FuzzyConfig, Variant};
use crate::pipeline::{ControllerConfig, ControllerPipeline, MatrixConfig, StrategyConfig};

pub use crate::control::FallbackConfig;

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
    pub strategy: NodeStrategy,
    /// Tunables of the baselines.
    pub baselines: BaselineConfig,
    /// FuzzyLight: recovery (decoder, the link noise it assumes), clearance and segments.
    pub fuzzy: FuzzyConfig,
    /// FuzzyLight: the DDPG checkpoint directory (`fuzzylight train --out`); required by the
    /// variants with a learned green unless online learning starts from a fresh agent.
    pub model: Option<PathBuf>,
    /// FuzzyLight: how the actor infers its greens, `plain` (the default: a plain-Rust forward
    /// pass over the candle weights, the same greens at a fraction of the CPU) or `candle`.
    /// Training passes run on candle either way.
    pub inference: Inference,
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
    /// `/metrics`, `/healthz` and `/readyz` (`listen` unset: off).
    pub metrics: fuzzylight_runtime::http::MetricsConfig,
}

impl Default for ControllerNodeConfig {
    fn default() -> Self {
        Self {
            scope: "default".into(),
            intersections: vec![0],
            mode: TimeMode::Lockstep,
            strategy: NodeStrategy::Baseline(crate::baselines::BaselineKind::MaxPressure),
            baselines: BaselineConfig::default(),
            fuzzy: FuzzyConfig::default(),
            model: None,
            inference: Inference::default(),
            learning: OnlineLearning::default(),
            key_dir: None,
            matrix: MatrixConfig::default(),
            decision_steps: 0,
            fallback: FallbackConfig::default(),
            realtime: RealtimeTiming::default(),
            layout_retry_ms: 500,
            layout_timeout_ms: 60_000,
            zenoh: ZenohConfig::loopback(ZenohMode::Client, 7447),
            metrics: Default::default(),
        }
    }
}

impl ControllerNodeConfig {
    /// Checks what the types cannot.
    pub fn validate(&self) -> Result<()> {
        self.zenoh.check().context("zenoh")?;
        Topics::new(&self.scope).context("scope")?;
        check_intersections(&self.intersections, "a controller node")?;
        let strategy = self.strategy;
        if strategy.needs_agent() && self.model.is_none() && !self.learning.enabled {
            bail!(
                "strategy {} takes its greens from a DDPG checkpoint: set `model` to a checkpoint \
                 directory (e.g. deploy/models/city1-gaussian1) or enable learning.enabled to \
                 train a fresh agent on board",
                self.strategy
            );
        }
        if strategy.reads_measurements() {
            self.fuzzy.recovery.validate().context("fuzzy.recovery")?;
        }
        if self.learning.enabled && self.learning.train_every == 0 {
            bail!("learning.train_every must be positive");
        }
        if self.realtime.decision_period_ms == 0 || self.realtime.check_period_ms == 0 {
            bail!("realtime periods must be positive");
        }
        Ok(())
    }

    /// The agent of one intersection: the checkpoint in `model`, else (online learning) a
    /// fresh agent from `learning.seed`; `None` for strategies without a learned green.
    pub fn load_agent(&self, id: IntersectionId) -> Result<Option<Agent>> {
        let strategy = self.strategy;
        if !strategy.needs_agent() {
            return Ok(None);
        }
        let mut agent = match &self.model {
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
        agent.set_inference(self.inference);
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
    /// Intersections controlled, comma-separated.
    #[arg(long, value_delimiter = ',')]
    pub intersections: Vec<u32>,
    /// Strategy name.
    #[arg(long)]
    pub strategy: Option<NodeStrategy>,
    /// `lockstep` or `realtime`.
    #[arg(long)]
    pub mode: Option<TimeMode>,
}

/// The environment prefix of this node's settings.
pub const ENV_PREFIX: &str = "FUZZYLIGHT_CONTROLLER";

impl NodeCli for Cli {
    fn common(&self) -> &CommonArgs {
        &self.common
    }

    fn flags(&self) -> Vec<Override> {
        Flags::default()
            .ids("intersections", &self.intersections, "--intersections")
            .value("strategy", self.strategy.as_ref(), "--strategy")
            .value("mode", self.mode, "--mode")
            .build()
    }
}

fuzzylight_runtime::impl_node_config!(ControllerNodeConfig, ENV_PREFIX);

/// The whole binary: serves each configured intersection until shutdown.
pub fn main_entry(args: impl IntoIterator<Item = OsString>) -> ExitCode {
    fuzzylight_runtime::cli::node_main::<Cli, ControllerNodeConfig, _, _>(
        args,
        |session, config, shutdown| {
            let (scope, ids) = (config.scope.clone(), config.intersections.clone());
            async move {
                serve_each(
                    session,
                    shutdown,
                    "controller",
                    (&scope, ids),
                    config,
                    control,
                )
                .await
            }
        },
    )
}

/// One intersection's ports.
struct Ports {
    handshakes: ports::Queryable,
    features: ports::Subscriber,
    ys: ports::Subscriber,
    statuses: ports::Subscriber,
    ack_pub: ports::Publisher,
    command_pub: ports::Publisher,
}

impl Ports {
    async fn declare(
        session: &zenoh::Session,
        topics: &Topics,
        id: IntersectionId,
    ) -> Result<Self> {
        let key = |stream| topics.intersection(id, stream);
        Ok(Self {
            handshakes: ports::queryable(session, key(Stream::Handshake)).await?,
            features: ports::subscriber(session, key(Stream::Features)).await?,
            ys: ports::subscriber(session, key(Stream::Y)).await?,
            statuses: ports::subscriber(session, key(Stream::Status)).await?,
            ack_pub: ports::publisher(session, key(Stream::Ack), Urgency::Control).await?,
            command_pub: ports::publisher(session, key(Stream::Command), Urgency::Control).await?,
        })
    }

    /// Publishes an answer ([`Control::answer_message`]: sealed whole for a keyed pair).
    async fn put_ack(&self, answer: &Coordination) -> Result<()> {
        self.ack_pub
            .put(lockstep::encode(answer))
            .await
            .map_err(anyhow::Error::from_boxed)
    }
}

async fn control(site: Site, config: ControllerNodeConfig) -> Result<()> {
    let layout = site
        .fetch_layout(config.layout_retry_ms, config.layout_timeout_ms)
        .await?;
    let Site {
        session,
        topics,
        id,
        presence,
        gate,
        shutdown,
    } = site;
    let decision_steps = if config.decision_steps > 0 {
        config.decision_steps
    } else {
        layout.decision_steps.max(1)
    };
    let strategy = match config.strategy {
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
    // A model directory it cannot load is the node's configuration: exit 2.
    let agent = config
        .load_agent(id)
        .map_err(|e| anyhow::Error::new(fuzzylight_runtime::cli::BadInput(e)))?;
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
    let schedule = TrainSchedule {
        enabled: config.learning.enabled,
        train_every: config.learning.train_every,
    };
    let mut c = Control::new(pipeline, fixed, decision_steps, config.fallback.clone())
        .with_agent(agent, explore, schedule);
    let ports = Ports::declare(&session, &topics, id).await?;
    let _token = announce(&session, &topics, Role::Controller, id.0)
        .await
        .map_err(anyhow::Error::from_boxed)?;
    info!(strategy = %config.strategy, decision_steps, mode = ?config.mode, "controller ready");
    gate.arrive();
    let mut node = Node {
        c: &mut c,
        ports: &ports,
        config: &config,
        presence: &presence,
        shutdown: &shutdown,
        bad: RateLimited::default(),
        last_status: None,
    };
    export(node.c, None);
    let mode = match config.mode {
        TimeMode::Lockstep => Mode::Lockstep { wait_until: None },
        TimeMode::Realtime => Mode::Realtime(RealtimeClock::new(&config, decision_steps)),
    };
    node.serve(mode).await
}

/// What woke the loop.
enum Event {
    Handshake(zenoh::query::Query),
    Sensor(Vec<u8>),
    Status(Vec<u8>),
    /// A presence change, a timer: nothing to feed, only to look again.
    Look,
    /// Real time: the decision timer fired.
    DecisionTimer,
    Shutdown,
}

/// How the node decides: on the world's due steps, or on its own clock.
enum Mode {
    /// Lockstep: the deadline of the wait for the pending step's data.
    Lockstep { wait_until: Option<Instant> },
    /// Real time.
    Realtime(RealtimeClock),
}

/// Real time: when the next decision is due, the newest status, the decision count.
struct RealtimeClock {
    period: Duration,
    /// Wall time of one simulated step (the decision period spans the grid).
    step_wall: Duration,
    next_decision_at: Instant,
    check: tokio::time::Interval,
    latest: Option<SignalStatus>,
    decisions: u64,
    last_decision_step: u64,
}

impl RealtimeClock {
    fn new(config: &ControllerNodeConfig, decision_steps: u64) -> Self {
        let period = Duration::from_millis(config.realtime.decision_period_ms);
        let mut check =
            tokio::time::interval(Duration::from_millis(config.realtime.check_period_ms));
        check.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        Self {
            period,
            step_wall: period / u32::try_from(decision_steps.max(1)).unwrap_or(u32::MAX),
            next_decision_at: Instant::now() + period,
            check,
            latest: None,
            decisions: 0,
            last_decision_step: 0,
        }
    }
}

/// One intersection's loop: decode, feed the [`Control`], send what it answers.
struct Node<'a> {
    c: &'a mut Control,
    ports: &'a Ports,
    config: &'a ControllerNodeConfig,
    presence: &'a Presence,
    shutdown: &'a Shutdown,
    bad: RateLimited,
    /// The newest status opened (the signal's phase on `/metrics`).
    last_status: Option<SignalStatus>,
}

impl Node<'_> {
    async fn serve(&mut self, mut mode: Mode) -> Result<()> {
        let mut presence_rx = self.presence.subscribe();
        loop {
            let far = Instant::now() + Duration::from_secs(3600);
            let ports = self.ports;
            let event = match &mut mode {
                Mode::Lockstep { wait_until } => {
                    let wake = wait_until.unwrap_or(far);
                    tokio::select! {
                        e = next_input(ports) => e?,
                        changed = presence_rx.changed() => {
                            if changed.is_err() {
                                bail!("presence tracking ended");
                            }
                            Event::Look
                        }
                        _ = tokio::time::sleep_until(wake) => Event::Look,
                        _ = self.shutdown.wait() => Event::Shutdown,
                    }
                }
                Mode::Realtime(clock) => {
                    let decide_at = clock.next_decision_at;
                    tokio::select! {
                        e = next_input(ports) => e?,
                        _ = tokio::time::sleep_until(decide_at) => Event::DecisionTimer,
                        _ = clock.check.tick() => Event::Look,
                        _ = self.shutdown.wait() => Event::Shutdown,
                    }
                }
            };
            let decide_now = match event {
                Event::Shutdown => return Ok(()),
                Event::Handshake(q) => {
                    self.answer_handshake(&q);
                    false
                }
                Event::Sensor(bytes) => {
                    self.on_sensor_bytes(&bytes);
                    false
                }
                Event::Status(bytes) => {
                    let Some(status) = self.open_status(&bytes) else {
                        continue;
                    };
                    if self
                        .last_status
                        .is_none_or(|l| status.header.seq >= l.header.seq)
                    {
                        self.last_status = Some(status);
                    }
                    match &mut mode {
                        Mode::Lockstep { wait_until } => {
                            let before = self.c.pending_step();
                            match self.c.handle(Input::Status(status)) {
                                Handled::AnswerAgain(ack) => {
                                    // The world sent the step again: answer again, identically.
                                    self.ports.put_ack(&self.c.answer_message(&ack)).await?;
                                    continue;
                                }
                                Handled::Stale => continue,
                                _ if self.c.pending_step() != before => *wait_until = None,
                                _ => {}
                            }
                        }
                        Mode::Realtime(clock) => {
                            if clock
                                .latest
                                .is_none_or(|l| status.header.seq > l.header.seq)
                            {
                                clock.latest = Some(status);
                            }
                        }
                    }
                    false
                }
                Event::Look => false,
                Event::DecisionTimer => true,
            };
            match &mut mode {
                Mode::Lockstep { wait_until } => self.lockstep_step(wait_until).await?,
                Mode::Realtime(clock) => self.realtime_step(clock, decide_now).await?,
            }
            export(self.c, self.last_status.as_ref());
        }
    }

    /// Lockstep: answers the pending step once it can be answered.
    async fn lockstep_step(&mut self, wait_until: &mut Option<Instant>) -> Result<()> {
        let view = SensorView {
            present: self.presence.contains(Role::Sensor, self.c.id().0),
            wait_over: wait_until.is_some_and(|t| Instant::now() >= t),
        };
        let started = std::time::Instant::now();
        match self.c.poll(view, None) {
            Poll::Idle => {}
            Poll::Wait => {
                if wait_until.is_none() {
                    *wait_until = Some(
                        Instant::now() + Duration::from_millis(self.config.fallback.data_wait_ms),
                    );
                }
            }
            Poll::Answer(decision) => {
                observe_latency(self.c.id(), started);
                *wait_until = None;
                let step = decision.ack.step;
                log_mode_change(step, decision.mode_change);
                self.ports
                    .put_ack(&self.c.answer_message(&decision.ack))
                    .await?;
                debug!(
                    step,
                    adaptive = decision.adaptive,
                    next_due = decision.ack.next_due,
                    "answered"
                );
                self.train_if_due();
            }
        }
        Ok(())
    }

    /// Real time: decides when the timer fires, and at once when the data stops; leaves the
    /// fallback when data returns between decisions.
    async fn realtime_step(&mut self, clock: &mut RealtimeClock, decide_now: bool) -> Result<()> {
        let Some(status) = clock.latest else {
            return Ok(());
        };
        let fresh = self.config.fallback.realtime_fresh(
            self.presence.contains(Role::Sensor, self.c.id().0),
            self.c.newest_data_time(),
            status.header.sim_time.0,
        );
        let changed_mode = fresh == self.c.in_fallback();
        if !decide_now && !changed_mode {
            return Ok(());
        }
        let (request, ack_step) = if decide_now || (changed_mode && !fresh) {
            // The fixed-grid strategies decide on their grid: number decisions on it, so each
            // is due. FuzzyLight decides on the world's steps and says when its green ends.
            clock.decisions += 1;
            let started = std::time::Instant::now();
            let event_driven = self.c.pipeline().reads_measurements() && fresh;
            let pipeline_step = if event_driven {
                status.header.seq
            } else {
                clock.decisions * self.c.decision_steps()
            };
            let (request, next_due, change) = self.c.decide(pipeline_step, &status, fresh, None);
            observe_latency(self.c.id(), started);
            log_mode_change(status.header.seq, change);
            clock.next_decision_at = if event_driven {
                let steps = next_due.saturating_sub(pipeline_step).max(1);
                Instant::now() + clock.step_wall * u32::try_from(steps).unwrap_or(u32::MAX)
            } else {
                Instant::now() + clock.period
            };
            clock.last_decision_step = status.header.seq;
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
            self.c.leave_fallback();
            info!("sensor data back: adaptive control from the next decision");
            (None, clock.last_decision_step)
        };
        if let Some(r) = request {
            self.ports
                .command_pub
                .put(fuzzylight_proto::encode(&self.c.command_message(r)))
                .await
                .map_err(anyhow::Error::from_boxed)?;
        }
        self.train_if_due();
        // Tell the world how we decide (it records mode changes and counts).
        self.ports
            .put_ack(&self.c.answer_message(&self.c.ack(ack_step, None, 0)))
            .await
    }

    fn answer_handshake(&mut self, query: &zenoh::query::Query) {
        let key = query.key_expr().as_str().to_owned();
        let request = query
            .payload()
            .and_then(|p| fuzzylight_proto::decode(&p.to_bytes()).ok());
        let sent = match self.c.handshake(request.as_ref()) {
            Ok(reply) => {
                info!(
                    epoch = self.c.pipeline().epoch(),
                    keyed = self.c.pipeline().is_keyed(),
                    "handshake answered: new epoch"
                );
                query.reply(key, fuzzylight_proto::encode(&reply)).wait()
            }
            Err(why) => {
                if let Some(n) = self.bad.hit() {
                    warn!(occurrences = n, "handshake refused: {why}");
                }
                query.reply_err(why).wait()
            }
        };
        if let Err(e) = sent {
            warn!("could not answer a handshake: {e}");
        }
    }

    fn on_sensor_bytes(&mut self, bytes: &[u8]) {
        let handled = match fuzzylight_proto::decode(bytes) {
            Ok(message) => self.c.handle(Input::Sensor(&message)),
            Err(e) => {
                self.c.handle(Input::Undecodable);
                if let Some(n) = self.bad.hit() {
                    warn!(occurrences = n, "undecodable sensor message: {e}");
                }
                return;
            }
        };
        if let Handled::Rejected(r) = handled
            && let Some(n) = self.bad.hit()
        {
            warn!(occurrences = n, "sensor message rejected: {r}");
        }
    }

    fn open_status(&mut self, bytes: &[u8]) -> Option<SignalStatus> {
        let opened = match fuzzylight_proto::decode(bytes) {
            Ok(message) => self
                .c
                .open_status(&message)
                .map_err(|r| format!("status rejected: {r}")),
            Err(e) => {
                self.c.handle(Input::Undecodable);
                Err(format!("undecodable status: {e}"))
            }
        };
        match opened {
            Ok(status) => Some(status),
            Err(why) => {
                if let Some(n) = self.bad.hit() {
                    warn!(occurrences = n, "{why}");
                }
                None
            }
        }
    }

    /// After an answer: a training pass when one is due (learning online), so the pass never
    /// delays a decision; cut short when the node is told to stop, and saved either way.
    fn train_if_due(&mut self) {
        let shutdown = self.shutdown.clone();
        let Some(pass) = self.c.train_if_due_until(&|| shutdown.is_triggered()) else {
            return;
        };
        let cut_short = pass.stats.steps < pass.planned;
        if cut_short {
            warn!(
                transitions = pass.transitions,
                updates = pass.stats.steps,
                planned = pass.planned,
                "on-board training pass cut short by shutdown"
            );
        } else {
            info!(
                transitions = pass.transitions,
                updates = pass.stats.steps,
                critic_loss = pass.stats.critic_loss,
                actor_loss = pass.stats.actor_loss,
                "on-board training pass"
            );
        }
        if let (Some(dir), Some(agent)) = (&self.config.learning.save_dir, self.c.agent()) {
            let dir = dir.join(format!("i{}", self.c.id().0));
            match agent.save(&dir, "online") {
                Ok(()) => {
                    info!(dir = %dir.display(), rounds = agent.rounds_trained(), cut_short, "checkpoint written")
                }
                Err(e) => warn!(dir = %dir.display(), "could not write the checkpoint: {e}"),
            }
        }
    }
}

/// The next input on the intersection's ports.
async fn next_input(ports: &Ports) -> Result<Event> {
    tokio::select! {
        q = ports.handshakes.recv_async() => {
            let Ok(q) = q else { bail!("handshake queryable closed") };
            Ok(Event::Handshake(q))
        }
        s = ports.features.recv_async() => {
            let Ok(s) = s else { bail!("features subscriber closed") };
            Ok(Event::Sensor(s.payload().to_bytes().into_owned()))
        }
        s = ports.ys.recv_async() => {
            let Ok(s) = s else { bail!("y subscriber closed") };
            Ok(Event::Sensor(s.payload().to_bytes().into_owned()))
        }
        s = ports.statuses.recv_async() => {
            let Ok(s) = s else { bail!("status subscriber closed") };
            Ok(Event::Status(s.payload().to_bytes().into_owned()))
        }
    }
}

/// The controller's `/metrics` families (names in the operator's guide).
struct Metrics {
    decisions: metrics::Counters,
    latency: metrics::Histograms,
    accepted: metrics::Counters,
    rejected: metrics::Counters,
    duplicates: metrics::Counters,
    fallback: metrics::Gauges,
    fallbacks: metrics::Counters,
    link_gaps: metrics::Counters,
    handshakes: metrics::Counters,
    epoch: metrics::Gauges,
    phase: metrics::Gauges,
    in_clearance: metrics::Gauges,
}

fn exported() -> &'static Metrics {
    static METRICS: std::sync::OnceLock<Metrics> = std::sync::OnceLock::new();
    METRICS.get_or_init(|| Metrics {
        decisions: metrics::counters(
            "fuzzylight_controller_decisions",
            "Decisions answered, by mode (adaptive: the strategy; fixed_plan: the fallback).",
        ),
        latency: metrics::latencies(
            "fuzzylight_controller_decision_seconds",
            "Wall time of a decision, from the step being answerable to the answer.",
        ),
        accepted: metrics::counters(
            "fuzzylight_controller_accepted",
            "Sensor messages (y, features) accepted.",
        ),
        rejected: metrics::counters(
            "fuzzylight_controller_rejected",
            "Sensor messages and handshakes refused, by reason.",
        ),
        duplicates: metrics::counters(
            "fuzzylight_controller_duplicates",
            "Duplicates of an accepted message (unkeyed pairs).",
        ),
        fallback: metrics::gauges(
            "fuzzylight_controller_fallback",
            "1 while the controller decides by its fixed plan.",
        ),
        fallbacks: metrics::counters(
            "fuzzylight_controller_fallbacks",
            "Entries into the fixed-plan fallback.",
        ),
        link_gaps: metrics::counters(
            "fuzzylight_controller_link_gaps",
            "Steps the channel announced as not delivered.",
        ),
        handshakes: metrics::counters(
            "fuzzylight_controller_handshakes",
            "Handshakes answered (each starts an epoch).",
        ),
        epoch: metrics::gauges(
            "fuzzylight_controller_handshake_epoch",
            "The current handshake epoch.",
        ),
        phase: metrics::gauges(
            "fuzzylight_controller_signal_phase",
            "The signal's current (or last) green, roadnet phase index, per its newest status.",
        ),
        in_clearance: metrics::gauges(
            "fuzzylight_controller_signal_in_clearance",
            "1 while the signal shows its clearance, per its newest status.",
        ),
    })
}

/// Brings intersection `id`'s metrics up to its controller's counters.
fn export(c: &Control, status: Option<&SignalStatus>) {
    let m = exported();
    let id = c.id().0;
    let n = c.counters();
    let raise = |family: &metrics::Counters, labels: metrics::Labels, total: u64| {
        metrics::raise_to(&family.get_or_create(&labels), total);
    };
    raise(
        &m.decisions,
        metrics::of_with(id, "mode", "adaptive"),
        n.adaptive_decisions,
    );
    raise(
        &m.decisions,
        metrics::of_with(id, "mode", "fixed_plan"),
        n.fallback_decisions,
    );
    raise(&m.accepted, metrics::of(id), n.accepted);
    for (name, total) in crate::pipeline::Rejection::NAMES.iter().zip(n.rejected) {
        raise(&m.rejected, metrics::of_with(id, "reason", *name), total);
    }
    raise(
        &m.rejected,
        metrics::of_with(id, "reason", "undecodable"),
        n.undecodable,
    );
    raise(&m.duplicates, metrics::of(id), n.duplicates);
    raise(&m.fallbacks, metrics::of(id), n.fallbacks);
    raise(&m.link_gaps, metrics::of(id), n.link_gaps);
    raise(&m.handshakes, metrics::of(id), n.handshakes);
    m.fallback
        .get_or_create(&metrics::of(id))
        .set(i64::from(n.in_fallback));
    m.epoch
        .get_or_create(&metrics::of(id))
        .set(i64::try_from(n.epoch).unwrap_or(i64::MAX));
    if let Some(s) = status {
        m.phase
            .get_or_create(&metrics::of(id))
            .set(i64::from(s.current_green.0));
        m.in_clearance
            .get_or_create(&metrics::of(id))
            .set(i64::from(s.in_clearance));
    }
}

/// Records the wall time of one decision of intersection `id`.
fn observe_latency(id: IntersectionId, started: std::time::Instant) {
    exported()
        .latency
        .get_or_create(&metrics::of(id.0))
        .observe(started.elapsed().as_secs_f64());
}

fn log_mode_change(step: u64, change: Option<bool>) {
    match change {
        Some(true) => warn!(step, "sensor data stopped: fixed plan"),
        Some(false) => info!(step, "sensor data back: adaptive control"),
        None => {}
    }
}
