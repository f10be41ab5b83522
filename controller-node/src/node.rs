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
use std::process::ExitCode;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use fuzzylight_proto::lockstep::{self, ControllerAck, Coordination, LayoutReply};
use fuzzylight_proto::topics::{Role, Stream, Topics};
use fuzzylight_proto::{
    Features, Header, IntersectionId, Message, PhaseRequest, SensorLayout, SignalStatus,
};
use fuzzylight_runtime::config::Override;
use fuzzylight_runtime::presence::{Presence, announce};
use fuzzylight_runtime::query::ask_until;
use fuzzylight_runtime::{CommonArgs, RateLimited, Shutdown, ZenohConfig, ZenohMode};
use serde::{Deserialize, Serialize};
use tokio::time::Instant;
use tracing::{Instrument, debug, info, info_span, warn};
use zenoh::Wait;
use zenoh::qos::{CongestionControl, Priority};

use crate::baselines::{Baseline, BaselineConfig, BaselineKind};
use crate::pipeline::{ControllerConfig, ControllerPipeline, MatrixConfig, StrategyConfig};

/// When the controller decides.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ControllerMode {
    /// When the world's status for a due step arrives.
    Lockstep,
    /// On its own timer.
    Realtime,
}

/// Fallback tunables.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FallbackConfig {
    /// Lockstep: how long to wait for a due step's sensor data while the sensor is present,
    /// ms of wall time (keep it below the world's step deadline).
    pub data_wait_ms: u64,
    /// Real time: data older than this (simulated seconds) counts as stopped.
    pub stale_after_s: f64,
}

impl Default for FallbackConfig {
    fn default() -> Self {
        Self {
            data_wait_ms: 1500,
            stale_after_s: 1.5,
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

/// The controller node's configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ControllerNodeConfig {
    /// Deployment scope.
    pub scope: String,
    /// The intersections this process controls.
    pub intersections: Vec<u32>,
    /// `lockstep` or `realtime`.
    pub mode: ControllerMode,
    /// Strategy: `fixed-time`, `max-pressure`, `efficient-mp`, `advanced-mp`.
    pub strategy: String,
    /// Tunables of the baselines.
    pub baselines: BaselineConfig,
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
            mode: ControllerMode::Lockstep,
            strategy: "max-pressure".into(),
            baselines: BaselineConfig::default(),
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
        Topics::new(&self.scope).context("scope")?;
        if self.intersections.is_empty() {
            bail!("intersections is empty: a controller node serves at least one");
        }
        self.strategy_kind()?;
        if self.realtime.decision_period_ms == 0 || self.realtime.check_period_ms == 0 {
            bail!("realtime periods must be positive");
        }
        Ok(())
    }

    fn strategy_kind(&self) -> Result<BaselineKind> {
        BaselineKind::from_name(&self.strategy).with_context(|| {
            let known: Vec<_> = BaselineKind::ALL.iter().map(|k| k.name()).collect();
            format!(
                "unknown strategy {:?} (known: {})",
                self.strategy,
                known.join(", ")
            )
        })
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
    pub mode: Option<String>,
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
        if let Some(m) = &self.mode {
            out.push(Override::flag("mode", m.clone(), "--mode"));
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
    let mut tasks = tokio::task::JoinSet::new();
    for &id in &config.intersections {
        let id = IntersectionId(id);
        let (session, topics, config, shutdown, presence) = (
            session.clone(),
            topics.clone(),
            config.clone(),
            shutdown.clone(),
            presence.clone(),
        );
        tasks.spawn(
            async move {
                control(session, topics, config, id, presence, shutdown)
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
    fixed: Baseline,
    decision_steps: u64,
    /// Sequence number of the newest accepted features / measurement.
    features_seq: Option<u64>,
    y_seq: Option<u64>,
    newest_features: Option<Features>,
    in_fallback: bool,
    fallbacks: u64,
    fallback_decisions: u64,
    undecodable: u64,
    duplicates: u64,
    bad: RateLimited,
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
        // A step sent again reaches us again: not an attack, not a rejection.
        let (seq, newest) = match &message {
            Message::Features(f) => (f.header.seq, self.features_seq),
            Message::Measurement(m) => (m.header.seq, self.y_seq),
            _ => (0, None),
        };
        if newest == Some(seq) {
            self.duplicates += 1;
            return;
        }
        match self.pipeline.on_message(&message) {
            Ok(()) => match message {
                Message::Features(f) => {
                    self.features_seq = Some(f.header.seq);
                    self.newest_features = Some(f);
                }
                Message::Measurement(m) => self.y_seq = Some(m.header.seq),
                _ => {}
            },
            Err(r) => {
                if let Some(n) = self.bad.hit() {
                    warn!(occurrences = n, "sensor message rejected: {r}");
                }
            }
        }
    }

    /// True when the data a decision at `step` needs has arrived.
    fn has_data_for(&self, step: u64) -> bool {
        // The baselines decide on features.
        self.features_seq == Some(step)
    }

    fn next_grid(&self, step: u64) -> u64 {
        (step / self.decision_steps + 1) * self.decision_steps
    }

    /// The next step after `step` at which the pipeline is due (bounded scan).
    fn next_due(&self, step: u64, status: &SignalStatus) -> u64 {
        let limit = step + 10 * self.decision_steps.max(1) + 1;
        (step + 1..=limit)
            .find(|&t| self.pipeline.due(t, status))
            .unwrap_or_else(|| self.next_grid(step))
    }

    /// A decision at `step`: adaptive when `adaptive`, else the fixed plan.
    fn decide(
        &mut self,
        step: u64,
        status: &SignalStatus,
        adaptive: bool,
    ) -> (Option<PhaseRequest>, u64) {
        let sim_time = status.header.sim_time;
        if adaptive {
            if self.in_fallback {
                self.in_fallback = false;
                info!(step, "sensor data back: adaptive control");
            }
            let request = self.pipeline.decide(step, sim_time, status);
            (request, self.next_due(step, status))
        } else {
            if !self.in_fallback {
                self.in_fallback = true;
                self.fallbacks += 1;
                warn!(step, "sensor data stopped: fixed plan");
            }
            self.fallback_decisions += 1;
            let header = Header {
                intersection: self.id,
                seq: step,
                sim_time,
                epoch: 0,
            };
            let empty = Features {
                header,
                waiting: vec![0.0; SensorLayout::LANES],
                running: vec![0.0; SensorLayout::LANES],
                pressure: vec![0.0; SensorLayout::LANES],
                efficient_pressure: vec![0.0; SensorLayout::LANES],
            };
            let phase = self.fixed.decide(&empty, status);
            (
                Some(PhaseRequest {
                    header,
                    phase,
                    green: None,
                }),
                self.next_grid(step),
            )
        }
    }

    fn ack(&self, step: u64, request: Option<PhaseRequest>, next_due: u64) -> ControllerAck {
        ControllerAck {
            intersection: self.id,
            step,
            request,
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
    shutdown: Shutdown,
) -> Result<()> {
    let layout = fetch_layout(&session, &topics, &config, id, &shutdown).await?;
    let decision_steps = if config.decision_steps > 0 {
        config.decision_steps
    } else {
        layout.decision_steps.max(1)
    };
    let kind = config.strategy_kind()?;
    let pipeline_config = ControllerConfig {
        matrix: config.matrix.clone(),
        strategy: StrategyConfig::Baseline(kind, config.baselines.clone()),
        decision_steps,
    };
    let fixed = Baseline::new(
        BaselineKind::FixedTime,
        config.baselines.clone(),
        &layout.layout,
    );
    let pipeline = ControllerPipeline::new(id, layout.layout, pipeline_config)?;
    let mut c = Controller {
        id,
        pipeline,
        fixed,
        decision_steps,
        features_seq: None,
        y_seq: None,
        newest_features: None,
        in_fallback: false,
        fallbacks: 0,
        fallback_decisions: 0,
        undecodable: 0,
        duplicates: 0,
        bad: RateLimited::default(),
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
        .declare_publisher(topics.world_ack())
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
    let ports = Ports {
        handshakes,
        features,
        ys,
        statuses,
        ack_pub,
        command_pub,
    };
    match config.mode {
        ControllerMode::Lockstep => {
            lockstep_loop(&mut c, &ports, &config, &presence, &shutdown).await
        }
        ControllerMode::Realtime => {
            realtime_loop(&mut c, &ports, &config, &presence, &shutdown).await
        }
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
        Some(Ok(Message::HandshakeRequest(r))) => {
            c.pipeline.handshake(&r).map_err(|e| e.to_string())
        }
        Some(Ok(_)) => Err("not a handshake request".to_owned()),
        Some(Err(e)) => Err(e.to_string()),
        None => Err("empty handshake request".to_owned()),
    };
    let sent = match reply {
        Ok(reply) => {
            info!(epoch = reply.epoch, "handshake answered: new epoch");
            query
                .reply(
                    key,
                    fuzzylight_proto::encode(&Message::HandshakeReply(reply)),
                )
                .wait()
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
    match fuzzylight_proto::decode(bytes) {
        Ok(Message::SignalStatus(s)) if s.header.intersection == c.id => Some(s),
        Ok(_) => {
            c.undecodable += 1;
            None
        }
        Err(e) => {
            c.undecodable += 1;
            if let Some(n) = c.bad.hit() {
                warn!(occurrences = n, "undecodable status: {e}");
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
        let Some(status) = pending else { continue };
        let step = status.header.seq;
        let adaptive = if c.has_data_for(step) {
            Some(true)
        } else if !presence.contains(Role::Sensor, c.id.0) {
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
    let mut decide_timer =
        tokio::time::interval(Duration::from_millis(config.realtime.decision_period_ms));
    let mut check_timer =
        tokio::time::interval(Duration::from_millis(config.realtime.check_period_ms));
    decide_timer.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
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
            _ = decide_timer.tick() => decide_now = true,
            _ = check_timer.tick() => {}
            _ = shutdown.wait() => return Ok(()),
        }
        let Some(status) = latest else { continue };
        let fresh = presence.contains(Role::Sensor, c.id.0)
            && c.newest_features.as_ref().is_some_and(|f| {
                status.header.sim_time.0 - f.header.sim_time.0 <= config.fallback.stale_after_s
            });
        let changed_mode = fresh == c.in_fallback;
        if !decide_now && !changed_mode {
            continue;
        }
        let (request, ack_step) = if decide_now || (changed_mode && !fresh) {
            // The pipeline decides on its grid: number decisions on it, so each is due.
            decisions += 1;
            let grid_step = decisions * c.decision_steps;
            let (request, _) = c.decide(grid_step, &status, fresh);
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
                .put(fuzzylight_proto::encode(&Message::PhaseRequest(*r)))
                .await
                .map_err(anyhow::Error::from_boxed)?;
        }
        // Tell the world how we decide (it records mode changes and counts).
        let ack = c.ack(ack_step, None, 0);
        ports
            .ack_pub
            .put(lockstep::encode(&Coordination::Ack(ack)))
            .await
            .map_err(anyhow::Error::from_boxed)?;
    }
}
