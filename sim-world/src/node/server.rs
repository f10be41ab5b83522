//! The world node's state shared by both time modes: the world, its zenoh ports and iceoryx2
//! feeds, the per-signal fallback state, the counters, and the event lines on stdout.

use std::collections::BTreeSet;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use fuzzylight_proto::TimeMode;
use fuzzylight_proto::auth::{self, MessageKey};
use fuzzylight_proto::lockstep::{
    self, ControllerAck, Coordination, EpisodeEnd, LayoutReply, WorldTick,
};
use fuzzylight_proto::topics::{Role, Stream, Topics};
use fuzzylight_proto::{
    Detections, Envelope, Header, IntersectionId, Message, Seconds, SensorLayout,
};
use fuzzylight_runtime::RateLimited;
use fuzzylight_runtime::detector::DetectorFeed;
use fuzzylight_runtime::metrics;
use fuzzylight_runtime::ports::{self, Urgency};
use fuzzylight_runtime::presence::{Member, Presence, announce};
use serde::Serialize;
use tracing::{info, warn};
use zenoh::Wait;

use super::WorldNodeConfig;
use crate::convert;
use crate::frame_ring::FrameRing;
use crate::{
    IntersectionObservation, SignalCounts, SignalEvent, SignalSideConfig, SignalSides, World,
    WorldReport,
};

/// One line of the world's stdout (JSON, `event` names the kind).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum WorldEvent {
    /// The world's session, layout service and feeds are up; nodes may start.
    Serving {
        /// Deployment scope.
        scope: String,
        /// Signalised intersections.
        intersections: u32,
    },
    /// Every node is present; step 0 follows.
    Started {
        /// Signalised intersections.
        intersections: u32,
        /// Steps to run.
        steps: u64,
    },
    /// Every `progress_every` steps.
    Progress {
        /// Steps run.
        step: u64,
        /// Steps to run.
        steps: u64,
    },
    /// A node appeared or vanished.
    Presence {
        /// Its role.
        role: String,
        /// Its id.
        id: u32,
        /// Present now.
        present: bool,
        /// World step at which the world saw it.
        step: u64,
    },
    /// The final report.
    Report(Box<WorldReport>),
    /// A controller's decisions switched between adaptive and its fixed plan, or a signal
    /// between its controller and its own plan (`controller_mode`, `signal_plan`: the signal
    /// side's own events, [`SignalEvent`]).
    #[serde(untagged)]
    Signal(SignalEvent),
}

/// Prints an event line on stdout.
pub fn emit(event: &WorldEvent) {
    match serde_json::to_string(event) {
        Ok(line) => println!("{line}"),
        Err(e) => warn!("could not serialise an event: {e}"),
    }
}

/// The intersections' indices with their roadnet ids, `0 = intersection_1_1, 1 = ...` (what
/// `%i` of the units and `intersections` of the node configs count).
pub fn index_map(layouts: &[SensorLayout]) -> String {
    let pairs: Vec<String> = layouts
        .iter()
        .enumerate()
        .map(|(i, l)| format!("{i} = {}", l.name))
        .collect();
    pairs.join(", ")
}

/// The world's `/metrics` families (names in the operator's guide).
struct Metrics {
    step: metrics::Gauges,
    vehicles: metrics::Gauges,
    waiting: metrics::Gauges,
    phase: metrics::Gauges,
    signal_plan: metrics::Gauges,
    applied: metrics::Counters,
    refused: metrics::Counters,
    missed: metrics::Counters,
    signal_fallbacks: metrics::Counters,
}

fn exported() -> &'static Metrics {
    static METRICS: std::sync::OnceLock<Metrics> = std::sync::OnceLock::new();
    METRICS.get_or_init(|| Metrics {
        step: metrics::gauges("fuzzylight_world_step", "Steps simulated."),
        vehicles: metrics::gauges("fuzzylight_world_vehicles", "Vehicles running."),
        waiting: metrics::gauges(
            "fuzzylight_world_waiting_vehicles",
            "Waiting vehicles (speed below 0.1 m/s) on all lanes.",
        ),
        phase: metrics::gauges(
            "fuzzylight_world_signal_phase",
            "The roadnet phase each signal shows.",
        ),
        signal_plan: metrics::gauges(
            "fuzzylight_world_signal_own_plan",
            "1 while a signal runs its own fixed plan (its controller gone, late or silent).",
        ),
        applied: metrics::counters(
            "fuzzylight_world_phase_requests_applied",
            "Phase requests applied (controllers' and the signals' own plans').",
        ),
        refused: metrics::counters(
            "fuzzylight_world_phase_requests_refused",
            "Commands refused (wrong intersection, bad seal, replayed, refused by the signal).",
        ),
        missed: metrics::counters(
            "fuzzylight_world_missed_deadlines",
            "Lockstep deadlines controllers missed.",
        ),
        signal_fallbacks: metrics::counters(
            "fuzzylight_world_signal_fallbacks",
            "Times a signal switched to its own plan.",
        ),
    })
}

fn export(world: &World, signals: &SignalSides) {
    let m = exported();
    let none = metrics::Labels::new();
    m.step
        .get_or_create(&none)
        .set(i64::try_from(world.step_count()).unwrap_or(i64::MAX));
    m.vehicles
        .get_or_create(&none)
        .set(world.running_vehicles() as i64);
    m.waiting
        .get_or_create(&none)
        .set(world.lane_waiting_total() as i64);
    for i in 0..signals.len() {
        let labels = metrics::of(i as u32);
        m.phase
            .get_or_create(&labels)
            .set(world.signal_phase(i) as i64);
        m.signal_plan
            .get_or_create(&labels)
            .set(i64::from(signals.local_plan(i)));
    }
    let c = signals.counts();
    metrics::raise_to(&m.applied.get_or_create(&none), c.decisions);
    metrics::raise_to(&m.refused.get_or_create(&none), c.rejected_requests);
    metrics::raise_to(&m.missed.get_or_create(&none), c.missed_deadlines);
    metrics::raise_to(&m.signal_fallbacks.get_or_create(&none), c.signal_fallbacks);
}

/// The world node's state.
pub struct Server {
    /// Its config.
    pub config: WorldNodeConfig,
    /// The world.
    pub world: World,
    /// Keys.
    pub topics: Topics,
    /// Layouts served.
    pub layouts: Vec<SensorLayout>,
    /// The signals' side: commands, fallbacks, the lockstep due steps.
    pub signals: SignalSides,
    /// Counters.
    pub report: WorldReport,
    /// Controller answers (lockstep).
    pub acks: ports::Subscriber,
    /// Phase requests (real time).
    pub commands: Option<ports::Subscriber>,
    /// Who is present.
    pub presence: Presence,
    /// Bad input from the network, for rate-limited warnings.
    pub bad_input: RateLimited,
    /// Lockstep answer latencies, ms.
    pub answer_ms: Vec<f64>,
    /// Undecodable input (counted with the refused commands in the report).
    undecodable: u64,
    /// Keyed intersections' keys of what the world publishes (status; detections on zenoh).
    world_keys: Vec<Option<MessageKey>>,
    /// Keyed intersections' keys of their controllers' lockstep answers.
    answer_keys: Vec<Option<MessageKey>>,
    feeds: Vec<Option<DetectorFeed>>,
    /// Lockstep: per intersection, the frames kept for its next round.
    rings: Vec<FrameRing>,
    status_pubs: Vec<ports::Publisher>,
    detection_pubs: Vec<Option<ports::Publisher>>,
    tick_pub: ports::Publisher,
    seen: BTreeSet<Member>,
    presence_rx: tokio::sync::watch::Receiver<BTreeSet<Member>>,
    obs: IntersectionObservation,
    started: Instant,
    /// The live dashboard (`ui.listen`).
    pub dashboard: Option<super::dashboard::Dashboard>,
    /// The hi-res event log and its file (`event_log.path`).
    event_log: Option<(crate::event_log::EventLog, crate::files::EventLogWriter)>,
    /// The signals' SPaT and its publishers, one per intersection (`spat.enabled`).
    spat: Option<(crate::spat::SpatFeed, Vec<ports::Publisher>)>,
    _layouts: zenoh::query::Queryable<()>,
    _token: zenoh::liveliness::LivelinessToken,
}

impl Server {
    /// Declares everything and announces the world.
    pub async fn start(
        session: zenoh::Session,
        config: WorldNodeConfig,
        world: World,
    ) -> Result<Self> {
        let topics = Topics::new(&config.scope)?;
        // Under the roadnet's own plan no controller commands a signal: nothing to serve.
        let layouts = if world.runs_roadnet_plan() {
            Vec::new()
        } else {
            convert::sensor_layouts(&world)?
        };
        let n = layouts.len();
        if n == 0 && !world.runs_roadnet_plan() {
            bail!("the scenario has no signalised intersection");
        }
        let mut feeds = Vec::with_capacity(n);
        let mut status_pubs = Vec::with_capacity(n);
        let mut detection_pubs = Vec::with_capacity(n);
        for i in 0..n {
            let id = IntersectionId(i as u32);
            feeds.push(if config.feed.iceoryx2 {
                Some(
                    DetectorFeed::open(&topics.detector_service(id), &config.detector)
                        .with_context(|| format!("detector feed of {id}"))?,
                )
            } else {
                None
            });
            let key = |stream| topics.intersection(id, stream);
            status_pubs
                .push(ports::publisher(&session, key(Stream::Status), Urgency::Control).await?);
            detection_pubs.push(if config.feed.zenoh {
                Some(ports::publisher(&session, key(Stream::Detections), Urgency::Data).await?)
            } else {
                None
            });
        }
        let tick_pub = ports::publisher(&session, topics.world_tick(), Urgency::Control).await?;
        // Real time only: in lockstep a controller's command travels inside its sealed answer
        // on `i/<id>/ack`, so nothing would drain `i/<id>/command` and whatever a stranger put
        // there would pile up. Declared before the answers' subscriber, so a peer that sees
        // that one has seen this one too.
        let commands = match config.mode {
            TimeMode::Realtime => {
                Some(ports::subscriber(&session, topics.every_intersection(Stream::Command)).await?)
            }
            TimeMode::Lockstep => None,
        };
        let acks = ports::subscriber(&session, topics.every_intersection(Stream::Ack)).await?;
        let layouts_queryable = {
            let topics = topics.clone();
            let layouts = layouts.clone();
            let decision_steps = config.decision_steps;
            let clearance_steps = world.signal_config().clearance_steps;
            session
                .declare_queryable(topics.every_intersection(Stream::Layout))
                .callback(move |query| {
                    let key = query.key_expr().as_str().to_owned();
                    let Some((id, Stream::Layout)) = topics.parse_intersection(&key) else {
                        return;
                    };
                    let Some(layout) = layouts.get(id.index()) else {
                        // Final: the asker stops at once, naming what the world has.
                        let why = format!(
                            "{}intersection {} is not in this world: it has {} signalised \
                             intersections, 0..={} ({})",
                            fuzzylight_runtime::query::REFUSAL,
                            id.0,
                            layouts.len(),
                            layouts.len().saturating_sub(1),
                            index_map(&layouts),
                        );
                        warn!(%key, "layout asked for an intersection not in the world");
                        if let Err(e) = query.reply_err(why).wait() {
                            warn!(%key, "could not answer a layout query: {e}");
                        }
                        return;
                    };
                    let reply = Coordination::Layout(LayoutReply {
                        intersection: id,
                        intersections: layouts.len() as u32,
                        layout: layout.clone(),
                        decision_steps,
                        clearance_steps,
                    });
                    if let Err(e) = query.reply(key.clone(), lockstep::encode(&reply)).wait() {
                        warn!(%key, "could not answer a layout query: {e}");
                    }
                })
                .await
                .map_err(anyhow::Error::from_boxed)?
        };
        let presence = Presence::follow(&session, &topics)
            .await
            .map_err(anyhow::Error::from_boxed)?;
        let token = announce(&session, &topics, Role::World, 0)
            .await
            .map_err(anyhow::Error::from_boxed)?;
        let presence_rx = presence.subscribe();
        let scenario = config.scenario()?.name();
        let report = WorldReport::new(scenario, config.seed, config.mode);
        info!(scope = %topics.scope(), intersections = n, mode = %report.mode, "world node up");
        for (i, l) in layouts.iter().enumerate() {
            info!(intersection = i, roadnet_id = %l.name, "serving intersection");
        }
        emit(&WorldEvent::Serving {
            scope: topics.scope().to_owned(),
            intersections: n as u32,
        });
        let keys = (0..n)
            .map(|i| {
                let id = fuzzylight_proto::IntersectionId(i as u32);
                Ok(
                    fuzzylight_runtime::keys::load_key(config.key_dir.as_deref(), id)?
                        .map(|k| (k, id)),
                )
            })
            .collect::<Result<Vec<_>>>()?;
        let signals = SignalSides::new(
            &world,
            SignalSideConfig {
                decision_steps: config.decision_steps,
                misses_to_fallback: config.lockstep.misses_to_fallback,
                fixed_plan_green_steps: config.signal.fixed_plan_green_steps,
                controller_silence_s: config.realtime.controller_silence_s,
            },
            &keys
                .iter()
                .map(|k| k.as_ref().map(|(k, _)| k.clone()))
                .collect::<Vec<_>>(),
        );
        let world_keys = keys
            .iter()
            .map(|k| k.as_ref().map(|(k, id)| MessageKey::world(k, *id)))
            .collect();
        let answer_keys = keys
            .iter()
            .map(|k| k.as_ref().map(|(k, id)| MessageKey::answers(k, *id)))
            .collect();
        let event_log = match &config.event_log.path {
            Some(path) => {
                let bad =
                    |e: anyhow::Error| anyhow::Error::new(fuzzylight_runtime::cli::BadInput(e));
                let log = crate::event_log::EventLog::new(&world, config.event_log.config()?);
                let writer = crate::files::EventLogWriter::create(
                    path,
                    &log,
                    &world,
                    config.event_log.max_bytes,
                    config.event_log.keep,
                )
                .map_err(|e| bad(anyhow::Error::msg(e).context("event_log.path")))?;
                Some((log, writer))
            }
            None => None,
        };
        let spat = if config.spat.enabled && n > 0 {
            let feed = crate::spat::SpatFeed::new(
                &world,
                crate::spat::SpatConfig {
                    start_ms: config.event_log.config()?.start_ms,
                    mode: config.mode,
                },
            );
            let mut pubs = Vec::with_capacity(n);
            for i in 0..n {
                let key = topics.intersection(IntersectionId(i as u32), Stream::Spat);
                pubs.push(ports::publisher(&session, key, Urgency::Data).await?);
            }
            Some((feed, pubs))
        } else {
            None
        };
        fuzzylight_runtime::notify::ready(&format!("world serving {n} intersections"));
        let rings = match config.mode {
            TimeMode::Lockstep => vec![FrameRing::new(config.lockstep.frames_per_round); n],
            TimeMode::Realtime => Vec::new(),
        };
        Ok(Self {
            dashboard: None,
            event_log,
            spat,
            undecodable: 0,
            world_keys,
            answer_keys,
            config,
            world,
            topics,
            layouts,
            signals,
            report,
            acks,
            commands,
            presence,
            bad_input: RateLimited::default(),
            answer_ms: Vec::new(),
            feeds,
            rings,
            status_pubs,
            detection_pubs,
            tick_pub,
            seen: BTreeSet::new(),
            presence_rx,
            obs: IntersectionObservation::default(),
            started: Instant::now(),
            _layouts: layouts_queryable,
            _token: token,
        })
    }

    /// Simulated seconds per step.
    pub fn world_interval(&self) -> f64 {
        self.config.world_options().interval
    }

    /// Number of signalised intersections.
    pub fn intersections(&self) -> usize {
        self.layouts.len()
    }

    /// Waits until the nodes the start barrier names are present.
    pub async fn wait_for_nodes(&mut self, shutdown: &fuzzylight_runtime::Shutdown) -> Result<()> {
        let n = self.intersections() as u32;
        let mut start = self.config.start.clone();
        // Nothing to relay when no signal is served (the roadnet's own plan).
        start.channel &= n > 0;
        let needed = move |set: &BTreeSet<Member>| {
            (0..n).all(|i| {
                (!start.controllers || set.contains(&(Role::Controller, i)))
                    && (!start.sensors || set.contains(&(Role::Sensor, i)))
            }) && (!start.channel || set.iter().any(|m| m.0 == Role::Channel))
        };
        let timeout = Duration::from_millis(self.config.start.timeout_ms);
        tokio::select! {
            ok = self.presence.wait_until(timeout, needed) => {
                if !ok {
                    let set = self.presence.members();
                    let mut missing = Vec::new();
                    for i in 0..n {
                        if self.config.start.controllers && !set.contains(&(Role::Controller, i)) {
                            missing.push(format!("controller {i}"));
                        }
                        if self.config.start.sensors && !set.contains(&(Role::Sensor, i)) {
                            missing.push(format!("sensor {i}"));
                        }
                    }
                    if self.config.start.channel && n > 0 && !set.iter().any(|m| m.0 == Role::Channel) {
                        missing.push("channel".into());
                    }
                    bail!("nodes missing after {} ms: {}", self.config.start.timeout_ms, missing.join(", "));
                }
            }
            _ = shutdown.wait() => bail!("shut down before every node was present"),
        }
        self.seen = self.presence.members();
        self.presence_rx.mark_unchanged();
        emit(&WorldEvent::Started {
            intersections: n,
            steps: self.config.steps,
        });
        info!(
            intersections = n,
            steps = self.config.steps,
            "every node present: starting"
        );
        self.started = Instant::now();
        Ok(())
    }

    /// Presence changes since the last call, in key order: (member, present now).
    pub fn presence_changes(&mut self) -> Vec<(Member, bool)> {
        if !self.presence_rx.has_changed().unwrap_or(false) {
            return Vec::new();
        }
        let now = self.presence_rx.borrow_and_update().clone();
        let mut out = Vec::new();
        for m in self.seen.difference(&now) {
            out.push((*m, false));
        }
        for m in now.difference(&self.seen) {
            out.push((*m, true));
        }
        self.seen = now;
        let step = self.world.step_count();
        for &((role, id), present) in &out {
            info!(role = role.chunk(), id, present, step, "presence changed");
            emit(&WorldEvent::Presence {
                role: role.chunk().into(),
                id,
                present,
                step,
            });
        }
        out
    }

    /// True while the controller of `i` is present.
    pub fn controller_present(&self, i: usize) -> bool {
        self.seen.contains(&(Role::Controller, i as u32))
    }

    /// `message` as intersection `i` sends it over zenoh: sealed if `i` is keyed.
    fn sealed(&self, i: usize, message: Message) -> Envelope {
        match &self.world_keys[i] {
            Some(key) => Envelope::Sealed(auth::seal(key, &message, b"")),
            None => Envelope::Plain(message),
        }
    }

    /// Writes intersection `i`'s detections and status for the current step (seq = step).
    pub async fn send_inputs(
        &mut self,
        i: usize,
        cache: &mut Option<(Detections, Envelope)>,
    ) -> Result<()> {
        let step = self.world.step_count();
        if cache.as_ref().is_none_or(|(d, _)| d.header.seq != step) {
            let header = Header {
                intersection: IntersectionId(i as u32),
                seq: step,
                sim_time: Seconds(self.world.time()),
                epoch: 0,
            };
            self.world.observe(i, &mut self.obs);
            let mut vehicles = Vec::new();
            convert::detections_of(&self.obs, &mut vehicles);
            let status = Message::SignalStatus(convert::signal_status(&self.world, i, header));
            *cache = Some((Detections { header, vehicles }, self.sealed(i, status)));
            // A round's first sending carries the frames kept since the last, oldest first
            // (a retransmission only its own).
            for kept in self
                .rings
                .get_mut(i)
                .map(FrameRing::take)
                .unwrap_or_default()
            {
                self.publish_detections(i, &kept).await?;
                self.report.frames_between_rounds += 1;
            }
        }
        let Some((detections, status)) = cache.as_ref() else {
            return Ok(());
        };
        self.publish_detections(i, detections).await?;
        self.status_pubs[i]
            .put(fuzzylight_proto::encode(status))
            .await
            .map_err(anyhow::Error::from_boxed)?;
        Ok(())
    }

    /// Lockstep, rounds of more than one frame: keeps the detections of every intersection
    /// not due at this step ([`FrameRing`]).
    pub fn keep_frames(&mut self, due: &[usize]) {
        let step = self.world.step_count();
        for i in 0..self.rings.len() {
            if !self.rings[i].keeps() || due.contains(&i) {
                continue;
            }
            self.world.observe(i, &mut self.obs);
            let mut vehicles = Vec::new();
            convert::detections_of(&self.obs, &mut vehicles);
            let header = Header {
                intersection: IntersectionId(i as u32),
                seq: step,
                sim_time: Seconds(self.world.time()),
                epoch: 0,
            };
            self.rings[i].keep(Detections { header, vehicles });
        }
    }

    /// Writes one frame of detections to intersection `i`'s feeds.
    async fn publish_detections(&mut self, i: usize, detections: &Detections) -> Result<()> {
        if let Some(feed) = &self.feeds[i] {
            match feed.publish(detections) {
                Ok(0) => {}
                Ok(left_out) => {
                    self.report.truncated_detections += left_out as u64;
                    if let Some(n) = self.bad_input.hit() {
                        warn!(
                            intersection = i,
                            left_out,
                            occurrences = n,
                            "detections frame full"
                        );
                    }
                }
                Err(e) => warn!(intersection = i, "detector feed: {e}"),
            }
        }
        if let Some(publisher) = &self.detection_pubs[i] {
            let message = self.sealed(i, Message::Detections(detections.clone()));
            let bytes = fuzzylight_proto::encode(&message);
            publisher
                .put(bytes)
                .await
                .map_err(anyhow::Error::from_boxed)?;
        }
        Ok(())
    }

    /// Publishes a tick, tagged for every keyed intersection with its world key.
    pub async fn tick(&self, mode: TimeMode, due: Vec<IntersectionId>) -> Result<()> {
        let mut tick = WorldTick {
            step: self.world.step_count(),
            sim_time: Seconds(self.world.time()),
            mode,
            due,
            tags: Vec::new(),
        };
        for key in self.world_keys.iter().flatten() {
            tick.add_tag(key);
        }
        self.tick_pub
            .put(lockstep::encode(&Coordination::Tick(tick)))
            .await
            .map_err(anyhow::Error::from_boxed)
    }

    /// Real time: the event log's and the SPaT's timestamps are the wall clock from now on.
    pub fn start_event_clock(&mut self) {
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_millis() as i64);
        let start = now - (self.world.time() * 1000.0).round() as i64;
        if let Some((log, _)) = &mut self.event_log {
            log.set_start_ms(start);
        }
        if let Some((feed, _)) = &mut self.spat {
            feed.set_start_ms(start);
        }
    }

    /// One world step, the event log's records of it and every signal's SPaT of it.
    pub async fn step_world(&mut self) -> Result<()> {
        self.world.step();
        if let Some((log, writer)) = &mut self.event_log {
            log.after_step(&self.world);
            let ready = log.take_ready(&self.world);
            writer.write(log, &ready).map_err(anyhow::Error::msg)?;
        }
        if let Some(d) = &mut self.dashboard {
            d.after_step(&self.world, &self.signals, false);
        }
        if self.config.metrics.listen.is_some() {
            export(&self.world, &self.signals);
        }
        if let Some((feed, pubs)) = &mut self.spat {
            for (i, publisher) in pubs.iter().enumerate() {
                let Some(message) = feed.message(&self.world, &self.signals, i) else {
                    continue;
                };
                let json = serde_json::to_vec(&message).context("serialising a SPaT")?;
                publisher
                    .put(json)
                    .await
                    .map_err(anyhow::Error::from_boxed)?;
            }
        }
        Ok(())
    }

    /// Logs the signal side's events and prints the event lines of those that are.
    pub fn publish_signal_events(&mut self) {
        let events = self.signals.take_events();
        if let Some((log, _)) = &mut self.event_log {
            log.signal_events(&events);
        }
        for event in events {
            match &event {
                &SignalEvent::ControllerMode {
                    intersection,
                    step,
                    fallback,
                } => {
                    if fallback {
                        warn!(intersection, step, "controller decides by its fixed plan");
                    } else {
                        info!(intersection, step, "controller back to adaptive control");
                    }
                    emit(&WorldEvent::Signal(event));
                }
                SignalEvent::SignalPlan {
                    intersection,
                    step,
                    local,
                    reason,
                } => {
                    if *local {
                        warn!(intersection, step, %reason, "signal runs its own fixed plan");
                    } else {
                        info!(
                            intersection,
                            step, %reason, "signal back under its controller"
                        );
                    }
                    emit(&WorldEvent::Signal(event.clone()));
                }
                SignalEvent::Refused {
                    intersection,
                    reason,
                    ..
                } => {
                    if let Some(n) = self.bad_input.hit() {
                        warn!(
                            intersection,
                            occurrences = n,
                            "phase request refused: {reason}"
                        );
                    }
                }
                &SignalEvent::Link {
                    intersection,
                    step,
                    up,
                } => {
                    if up {
                        info!(intersection, step, "link to the controller back");
                    } else {
                        warn!(intersection, step, "link to the controller lost");
                    }
                }
                SignalEvent::MissedDeadline { intersection, step } => {
                    warn!(intersection, step, "controller missed its deadline");
                }
                SignalEvent::PlanRefused {
                    intersection,
                    reason,
                    ..
                } => warn!(intersection, "fixed plan request refused: {reason}"),
            }
        }
    }

    /// The answer in `sample`: decoded, naming the intersection of the key it came on (only
    /// that intersection's controller may write the key), and for a keyed intersection sealed
    /// whole with its answer key and opening. Anything else is refused, counted by reason and
    /// `None`: it is not the answer, and the world goes on waiting for a valid one.
    pub fn answer_of(&mut self, sample: &zenoh::sample::Sample) -> Option<ControllerAck> {
        let bytes = sample.payload().to_bytes();
        let on = self
            .topics
            .parse_intersection(sample.key_expr().as_str())
            .map(|(id, _)| id);
        let s = self.world.step_count();
        let (claimed, answer) = match lockstep::decode(&bytes) {
            Ok(Coordination::Ack(a)) => (a.intersection, Ok(a)),
            Ok(Coordination::SealedAck(sealed)) => (sealed.intersection, Err(sealed)),
            Ok(_) => return None,
            Err(e) => {
                self.undecodable("answer", &e);
                return None;
            }
        };
        let i = claimed.index();
        if on != Some(claimed) || i >= self.intersections() {
            let why = "an answer for another intersection than its key's";
            self.signals
                .refuse_answer(i, s, crate::Refusal::OtherIntersection, why.into());
            self.publish_signal_events();
            return None;
        }
        let refused = match (answer, &self.answer_keys[i]) {
            (Ok(a), None) => return Some(a),
            (Err(sealed), Some(key)) => match sealed.open(key) {
                Ok(a) => return Some(a),
                Err(e) => (
                    crate::Refusal::BadSeal,
                    format!("a sealed answer that does not open: {e}"),
                ),
            },
            (Ok(_), Some(_)) => (
                crate::Refusal::Unauthenticated,
                "a plain answer for a keyed intersection".to_owned(),
            ),
            (Err(_), None) => (
                crate::Refusal::Unauthenticated,
                "a sealed answer for an unkeyed intersection".to_owned(),
            ),
        };
        self.signals.refuse_answer(i, s, refused.0, refused.1);
        self.publish_signal_events();
        None
    }

    /// Counts undecodable input.
    pub fn undecodable(&mut self, what: &str, e: &dyn std::fmt::Display) {
        self.undecodable += 1;
        if let Some(n) = self.bad_input.hit() {
            warn!(occurrences = n, "undecodable {what}: {e}");
        }
    }

    /// Prints progress every so often.
    pub fn progress(&self) {
        let step = self.world.step_count();
        let every = (self.config.steps / 100).max(1);
        if step.is_multiple_of(every) || step == self.config.steps {
            emit(&WorldEvent::Progress {
                step,
                steps: self.config.steps,
            });
        }
    }

    /// Ends the episode: tells the nodes, fills the report, prints it.
    pub async fn finish(mut self) -> Result<WorldReport> {
        self.publish_signal_events();
        if let Some(d) = &mut self.dashboard {
            d.after_step(&self.world, &self.signals, true);
        }
        if let Some((mut log, mut writer)) = self.event_log.take() {
            let rest = log.finish(&self.world);
            writer
                .write(&log, &rest)
                .and_then(|()| writer.finish())
                .map_err(anyhow::Error::msg)?;
        }
        let c = self.signals.counts();
        self.world
            .finish_replay()
            .context("writing the replay (replay.replay_log)")?;
        let r = &mut self.report;
        r.metrics = self.world.metrics();
        r.wall_seconds = self.started.elapsed().as_secs_f64();
        r.completed = self.world.step_count() >= self.config.steps;
        r.signals = SignalCounts {
            rejected_requests: c.rejected_requests + self.undecodable,
            ..c
        };
        let mut ms = std::mem::take(&mut self.answer_ms);
        ms.sort_by(f64::total_cmp);
        let pct = |q: f64| {
            if ms.is_empty() {
                0.0
            } else {
                ms[((ms.len() - 1) as f64 * q).round() as usize]
            }
        };
        r.answer_p50_ms = pct(0.5);
        r.answer_p99_ms = pct(0.99);
        let end = EpisodeEnd {
            steps: self.world.step_count(),
            sim_time: Seconds(self.world.time()),
        };
        if let Err(e) = self
            .tick_pub
            .put(lockstep::encode(&Coordination::End(end)))
            .await
        {
            warn!("could not announce the end: {e}");
        }
        info!(
            steps = r.metrics.sim_steps,
            log_att = r.metrics.log_att,
            missed_deadlines = r.signals.missed_deadlines,
            signal_fallbacks = r.signals.signal_fallbacks,
            controller_fallbacks = r.signals.controller_fallbacks,
            "episode done"
        );
        emit(&WorldEvent::Report(Box::new(r.clone())));
        Ok(self.report)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_signal_sides_events_print_as_their_own_event_lines() {
        let line = serde_json::to_string(&WorldEvent::Signal(SignalEvent::ControllerMode {
            intersection: 2,
            step: 30,
            fallback: true,
        }))
        .unwrap();
        assert_eq!(
            line,
            r#"{"event":"controller_mode","intersection":2,"step":30,"fallback":true}"#
        );
        let line = serde_json::to_string(&WorldEvent::Presence {
            role: "sensor".into(),
            id: 1,
            present: false,
            step: 5,
        })
        .unwrap();
        assert!(line.starts_with(r#"{"event":"presence""#), "{line}");
    }
}
