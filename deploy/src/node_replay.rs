//! `fuzzylight replay FILE --into-nodes`: a recording's detections through real node processes,
//! as on a roadside unit. The launcher starts a channel, and per intersection a `sensor-node`
//! (`source = iceoryx2`) and a `controller-node` ([`Deployment::start_nodes`]); this process
//! plays the world's part from the recording ([`WorldStandIn`]): it is their zenoh router,
//! serves the recorded layouts, and at each recorded decision step writes the recorded
//! detections into the intersection's iceoryx2 detector service
//! ([`fuzzylight_runtime::detector::DetectorFeed`], the service and `#[repr(C)]` frame the
//! sensor node reads on a roadside unit), publishes the recorded signal status, and waits for
//! the controllers' lockstep answers, which carry their decisions. Each decision is compared
//! with the recorded one (phase, green, step), and its next due step with the recording's next
//! decision; the messages the channel delivers to the controllers are compared with the
//! recorded ones byte for byte (y and features of an unkeyed recording; the features of a keyed
//! one, opened under the fresh keys).
//!
//! A decision the recording took by the fixed plan (its controller's data was late or missing)
//! is replayed by withholding that step's detections: the sensor measures nothing, and the
//! controller waits its `data_wait_ms` and decides by its own fixed plan, as it did.
//!
//! A keyed recording runs under fresh keys ([`fresh_key`]), written mode 600 into the replay's
//! log directory; the stand-in seals the statuses with the world's key and opens the sealed
//! commands with the command key, as the signal does.
//!
//! What it does not do: the nodes run open loop on the recorded statuses (no engine steps, so a
//! different decision changes no later status), and the run's `--set` overrides of the world
//! are not applied (those of the sensors, channel and controllers are).

use std::collections::{BTreeMap, BTreeSet};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow};
use fuzzylight_harness::experiment::{NamedStrategy, SignalControl};
use fuzzylight_harness::recording::{
    AgentSource, Difference, Ordered, Pace, RecordingSummary, ReplayError, ReplayFrom,
    ReplayOptions, ReplayReport, compare, describe, fresh_key, recorded_checkpoint, summarise,
    wait_for,
};
use fuzzylight_proto::auth::{self, MessageKey};
use fuzzylight_proto::lockstep::{self, ControllerAck, Coordination, EpisodeEnd, LayoutReply};
use fuzzylight_proto::recording::{Decision, Record, RecordBody};
use fuzzylight_proto::topics::{Role, Stream, Topics};
use fuzzylight_proto::{
    Detections, Envelope, IntersectionId, Key, Message, PhaseRequest, Seconds, SensorLayout,
};
use fuzzylight_runtime::detector::DetectorFeed;
use fuzzylight_runtime::{ZenohConfig, ZenohMode};
use fuzzylight_sim_world::frame_ring::FrameRing;
use zenoh::Wait;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::SampleKind;

use crate::isolation::RunIsolation;
use crate::launcher::{Deployment, LaunchOptions, NodePrograms};

/// `fuzzylight replay --into-nodes` options.
#[derive(Debug, Clone)]
pub struct NodeReplayOptions {
    /// The recording.
    pub path: PathBuf,
    /// Pace.
    pub pace: Pace,
    /// Compare every decision and delivered message with the recorded ones.
    pub compare: bool,
    /// Use this checkpoint instead of the recorded one.
    pub model: Option<PathBuf>,
    /// Print every decision on stdout.
    pub print: bool,
    /// The node programs.
    pub programs: NodePrograms,
    /// The nodes' configs and logs (default: a fresh directory under the temp dir).
    pub log_dir: Option<PathBuf>,
    /// How long the nodes may take to come up.
    pub startup_timeout: Duration,
    /// How long a due controller may take to answer a step (it waits up to its
    /// `data_wait_ms`, 1.5 s by default, for its data).
    pub answer_timeout: Duration,
}

impl NodeReplayOptions {
    /// The defaults: node programs `programs`, as fast as possible, comparing, quiet.
    pub fn new(path: &Path, programs: NodePrograms) -> Self {
        Self {
            path: path.to_owned(),
            pace: Pace::AsFastAsPossible,
            compare: true,
            model: None,
            print: false,
            programs,
            log_dir: None,
            startup_timeout: Duration::from_secs(60),
            answer_timeout: Duration::from_secs(10),
        }
    }
}

/// The messages the channel delivered to the controllers, against the recorded ones.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MeasurementCheck {
    /// Delivered messages compared (y, features and gap notices).
    pub compared: u64,
    /// Of those, byte for byte a recorded message of the same intersection, stream and step.
    pub equal: u64,
    /// Recorded messages of the replayed steps that the replay did not deliver.
    pub missing: u64,
    /// The first difference (a message that is not the recorded one, or one not delivered).
    pub first_difference: Option<Difference>,
    /// What was not compared, and why (a keyed recording's y).
    pub not_compared: Option<String>,
}

/// What a replay into the nodes did.
#[derive(Debug, Clone, PartialEq)]
pub struct NodeReplayReport {
    /// The decisions, as [`fuzzylight_harness::recording::replay`] reports them.
    pub replay: ReplayReport,
    /// The delivered messages.
    pub measurements: MeasurementCheck,
    /// Recorded fixed-plan decisions replayed by withholding the step's detections.
    pub withheld: u64,
    /// Detection frames written into the iceoryx2 detector services (retransmissions too).
    pub frames: u64,
    /// Node processes started.
    pub processes: usize,
    /// The nodes' configs and logs.
    pub log_dir: PathBuf,
}

/// Exit code of a replay into the nodes: 0 identical (or replayed without comparing) to the
/// end, 1 a decision or a delivered message differs, 3 stopped at damage.
pub fn exit_code(report: &NodeReplayReport) -> u8 {
    if report.replay.first_difference.is_some() || report.measurements.first_difference.is_some() {
        1
    } else if report.replay.damage.is_some() {
        3
    } else {
        0
    }
}

/// Prints the summary (stderr) in words.
pub fn summarise_nodes(
    report: &NodeReplayReport,
    options: &NodeReplayOptions,
    err: &mut dyn Write,
) {
    let _ = writeln!(
        err,
        "through {} node processes (sensor-node source = iceoryx2, channel-sim, \
         controller-node); {} detection frames written to iceoryx2",
        report.processes, report.frames
    );
    if report.withheld > 0 {
        let _ = writeln!(
            err,
            "{} recorded fixed-plan decisions replayed by withholding their detections",
            report.withheld
        );
    }
    let as_replay = ReplayOptions {
        path: options.path.clone(),
        pace: options.pace,
        compare: options.compare,
        intersection: None,
        model: options.model.clone(),
        from: ReplayFrom::Detections,
        print: options.print,
    };
    summarise(&report.replay, &as_replay, err);
    if options.compare {
        let m = &report.measurements;
        match &m.first_difference {
            None => {
                let _ = writeln!(
                    err,
                    "measurements identical: all {} messages the channel delivered equal the \
                     recorded ones",
                    m.equal
                );
            }
            Some(d) => {
                let _ = writeln!(
                    err,
                    "measurements DIFFER: first difference {} (recorded at byte {}); {} of {} \
                     delivered messages equal, {} recorded messages not delivered",
                    d.what, d.offset, m.equal, m.compared, m.missing
                );
            }
        }
        if let Some(why) = &m.not_compared {
            let _ = writeln!(err, "note: {why}");
        }
    }
}

/// What reaches the stand-in from its zenoh callbacks.
enum Event {
    Alive(Role, u32, bool),
    Ack(Option<IntersectionId>, Vec<u8>),
    Data(IntersectionId, Stream, Vec<u8>),
}

/// The world's part, played from a recording: the deployment's zenoh router, the layout
/// service, the iceoryx2 detector feeds and the status publishers.
struct WorldStandIn {
    session: zenoh::Session,
    events: mpsc::Receiver<Event>,
    feeds: Vec<DetectorFeed>,
    status_pubs: Vec<zenoh::pubsub::Publisher<'static>>,
    tick_pub: zenoh::pubsub::Publisher<'static>,
    present: BTreeSet<(Role, u32)>,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    _layouts: zenoh::query::Queryable<()>,
    _token: zenoh::liveliness::LivelinessToken,
}

fn boxed(e: zenoh::Error) -> anyhow::Error {
    anyhow::Error::from_boxed(e)
}

/// Events (presence, answers, delivered messages) the stand-in's callbacks queue at most.
const STAND_IN_QUEUE: usize = 4096;

impl WorldStandIn {
    /// Opens the router on the run's Unix socket, the layout service, the subscriptions and
    /// every intersection's detector feed (in the run's iceoryx2 root and prefix).
    fn start(
        isolation: &RunIsolation,
        topics: &Topics,
        layouts: &[SensorLayout],
        decision_steps: u64,
    ) -> Result<Self> {
        let endpoint = isolation.endpoint()?;
        let config = ZenohConfig::on_endpoint(ZenohMode::Router, endpoint.clone())
            .to_zenoh()
            .context("the stand-in's zenoh config")?;
        let session = zenoh::open(config)
            .wait()
            .map_err(boxed)
            .with_context(|| format!("opening the replay's zenoh router on {endpoint}"))?;
        // Bounded, as zenoh's own queues are: should the replay fall behind, the callbacks wait
        // (zenoh then holds what follows in its bounded link buffers).
        let (tx, events) = mpsc::sync_channel(STAND_IN_QUEUE);
        let mut subscribers = Vec::new();
        let t = topics.clone();
        let alive_tx = tx.clone();
        subscribers.push(
            session
                .liveliness()
                .declare_subscriber(topics.alive_all())
                .history(true)
                .callback(move |sample| {
                    if let Some(k) = t.parse_alive(sample.key_expr().as_str()) {
                        let present = sample.kind() == SampleKind::Put;
                        let _ = alive_tx.send(Event::Alive(k.role, k.id, present));
                    }
                })
                .wait()
                .map_err(boxed)
                .context("following presence")?,
        );
        let t = topics.clone();
        let ack_tx = tx.clone();
        subscribers.push(
            session
                .declare_subscriber(topics.every_intersection(Stream::Ack))
                .callback(move |sample| {
                    let on = t
                        .parse_intersection(sample.key_expr().as_str())
                        .map(|(id, _)| id);
                    let _ = ack_tx.send(Event::Ack(on, sample.payload().to_bytes().into_owned()));
                })
                .wait()
                .map_err(boxed)
                .context("subscribing to the answers")?,
        );
        for stream in [Stream::Y, Stream::Features] {
            let t = topics.clone();
            let data_tx = tx.clone();
            subscribers.push(
                session
                    .declare_subscriber(topics.every_intersection(stream))
                    .callback(move |sample| {
                        if let Some((id, s)) = t.parse_intersection(sample.key_expr().as_str()) {
                            let bytes = sample.payload().to_bytes().into_owned();
                            let _ = data_tx.send(Event::Data(id, s, bytes));
                        }
                    })
                    .wait()
                    .map_err(boxed)
                    .context("subscribing to the delivered messages")?,
            );
        }
        let layouts_queryable = {
            let t = topics.clone();
            let layouts = layouts.to_vec();
            session
                .declare_queryable(topics.every_intersection(Stream::Layout))
                .callback(move |query| {
                    let key = query.key_expr().as_str().to_owned();
                    let Some((id, Stream::Layout)) = t.parse_intersection(&key) else {
                        return;
                    };
                    let sent = match layouts.get(id.index()) {
                        Some(layout) => {
                            let reply = LayoutReply {
                                intersection: id,
                                intersections: layouts.len() as u32,
                                layout: layout.clone(),
                                decision_steps,
                                clearance_steps: layout
                                    .phases
                                    .iter()
                                    .map(|p| p.clearance_steps)
                                    .max()
                                    .unwrap_or(5),
                            };
                            query
                                .reply(key, lockstep::encode(&Coordination::Layout(reply)))
                                .wait()
                        }
                        None => query
                            .reply_err(format!(
                                "{}intersection {} is not in this recording: it has {} \
                                 intersections",
                                fuzzylight_runtime::query::REFUSAL,
                                id.0,
                                layouts.len()
                            ))
                            .wait(),
                    };
                    if let Err(e) = sent {
                        tracing::warn!("could not answer a layout query: {e}");
                    }
                })
                .wait()
                .map_err(boxed)
                .context("declaring the layout service")?
        };
        let mut feeds = Vec::new();
        let mut status_pubs = Vec::new();
        for i in 0..layouts.len() {
            let id = IntersectionId(i as u32);
            feeds.push(
                DetectorFeed::open(&topics.detector_service(id), &isolation.detector)
                    .with_context(|| format!("the iceoryx2 detector feed of {id}"))?,
            );
            status_pubs.push(control_publisher(
                &session,
                topics.intersection(id, Stream::Status),
            )?);
        }
        let tick_pub = control_publisher(&session, topics.world_tick())?;
        let token = session
            .liveliness()
            .declare_token(topics.alive(Role::World, 0))
            .wait()
            .map_err(boxed)
            .context("announcing the stand-in")?;
        Ok(Self {
            session,
            events,
            feeds,
            status_pubs,
            tick_pub,
            present: BTreeSet::new(),
            _subscribers: subscribers,
            _layouts: layouts_queryable,
            _token: token,
        })
    }

    fn close(self) {
        let _ = self.session.close().wait();
    }
}

/// A publisher of what the signals act on and the lockstep clock waits for (as the world's).
fn control_publisher(
    session: &zenoh::Session,
    key: String,
) -> Result<zenoh::pubsub::Publisher<'static>> {
    session
        .declare_publisher(key)
        .priority(Priority::RealTime)
        .congestion_control(CongestionControl::Block)
        .express(true)
        .wait()
        .map_err(boxed)
}

/// One recorded decision to replay.
struct Due {
    /// Byte offset of its record.
    offset: u64,
    /// The intersection.
    id: IntersectionId,
    /// The recorded decision.
    decision: Decision,
}

/// A recorded message's key: intersection, stream of its zenoh key, the step it claims.
type MessageKeyOf = (u32, Stream, u64);

/// One recorded decision step, as the replay reaches it.
struct StepGroup {
    /// The step.
    step: u64,
    /// Its due intersections, in index order (one decision each).
    dues: Vec<Due>,
    /// The first detections of each intersection at this step.
    detections: BTreeMap<u32, Detections>,
    /// Each due intersection's frames kept since its last round, oldest first (a fusing
    /// controller's: [`FrameRing`], as the world keeps them).
    between: BTreeMap<u32, Vec<Detections>>,
    /// Each due intersection's next recorded decision (its status step), when the look-ahead
    /// found one.
    next_decision: BTreeMap<u32, u64>,
}

/// Records of steps read ahead at most (encoded size, roughly) while looking for each due
/// intersection's next decision; beyond it, that next decision is not compared.
const MAX_LOOK_AHEAD_BYTES: u64 = 32 << 20;

/// The recording read as it goes ([`Ordered`]: replay order, a few steps out of file order
/// held), one decision step at a time, with a look-ahead to each due intersection's next
/// decision (a few steps' records: a signal's longest green). The recorded messages to the
/// controllers wait in `received` until the delivered ones of their step are checked
/// ([`MeasurementChecker`]). So memory is bounded by a few steps' records, not by the file.
struct Steps {
    ordered: Ordered,
    peeked: Option<(u64, Record)>,
    ahead: std::collections::VecDeque<(StepGroup, u64)>,
    ahead_bytes: u64,
    exhausted: bool,
    n: usize,
    /// Each intersection's last decision step read (the world may send a step again: one
    /// decision per intersection and step).
    last_decision: Vec<Option<u64>>,
    /// The recorded messages to the controllers not yet checked, with the offset of the
    /// first of each key.
    received: BTreeMap<MessageKeyOf, (u64, BTreeSet<Vec<u8>>)>,
    /// Per intersection, the recorded frames of the steps it was not due at, kept for its next
    /// round as the world keeps them (in file order, so the look-ahead does not change them).
    rings: Vec<FrameRing>,
    /// The frames a round carried.
    frames_per_round: u32,
}

impl Steps {
    /// The steps of a recording of `n` intersections whose rounds carried `frames_per_round`
    /// frames.
    fn new(ordered: Ordered, n: usize, frames_per_round: u32) -> Self {
        Self {
            rings: vec![FrameRing::new(frames_per_round); n],
            frames_per_round,
            ordered,
            peeked: None,
            ahead: Default::default(),
            ahead_bytes: 0,
            exhausted: false,
            n,
            last_decision: vec![None; n],
            received: BTreeMap::new(),
        }
    }

    fn next_record(&mut self) -> Result<Option<(u64, Record)>> {
        if let Some(r) = self.peeked.take() {
            return Ok(Some(r));
        }
        match self.ordered.next() {
            Some(Ok(r)) => Ok(Some(r)),
            Some(Err(e)) => Err(anyhow!("{e}")),
            None => Ok(None),
        }
    }

    /// Reads the records of the next step that has a decision; `None` at the end.
    fn read_group(&mut self) -> Result<Option<(StepGroup, u64)>> {
        loop {
            let Some((offset, first)) = self.next_record()? else {
                return Ok(None);
            };
            let step = first.step;
            let mut group = StepGroup {
                step,
                dues: Vec::new(),
                detections: BTreeMap::new(),
                between: BTreeMap::new(),
                next_decision: BTreeMap::new(),
            };
            let mut bytes = 0;
            let mut record = Some((offset, first));
            while let Some((offset, r)) = record.take() {
                if r.step != step {
                    self.peeked = Some((offset, r));
                    break;
                }
                bytes += self.take(&mut group, offset, r);
                record = self.next_record()?;
            }
            // A due intersection's round takes the frames kept since its last; every other
            // intersection's frame of this step is kept for its next.
            for due in &group.dues {
                if let Some(ring) = self.rings.get_mut(due.id.index())
                    && ring.keeps()
                {
                    group.between.insert(due.id.0, ring.take());
                }
            }
            let due: BTreeSet<u32> = group.dues.iter().map(|d| d.id.0).collect();
            for (i, d) in &group.detections {
                if let (false, Some(ring)) = (due.contains(i), self.rings.get_mut(*i as usize)) {
                    ring.keep(d.clone());
                }
            }
            if !group.dues.is_empty() {
                return Ok(Some((group, bytes)));
            }
        }
    }

    /// Files one record of `group`'s step; returns its rough size.
    fn take(&mut self, group: &mut StepGroup, offset: u64, record: Record) -> u64 {
        match record.body {
            RecordBody::Detections(d) => {
                let size = 64 + 24 * d.vehicles.len() as u64;
                group.detections.entry(d.header.intersection.0).or_insert(d);
                size
            }
            RecordBody::Received {
                intersection,
                stream,
                bytes,
            } => {
                let stream = match stream {
                    fuzzylight_proto::recording::ReceivedStream::Features => Stream::Features,
                    _ => Stream::Y,
                };
                let step = match fuzzylight_proto::decode(&bytes) {
                    Ok(m) => m.claims().1,
                    Err(_) => record.step,
                };
                let size = 32 + bytes.len() as u64;
                self.received
                    .entry((intersection.0, stream, step))
                    .or_insert_with(|| (offset, BTreeSet::new()))
                    .1
                    .insert(bytes);
                size
            }
            RecordBody::Decision(d) => {
                let i = d.intersection.index();
                if i < self.n && self.last_decision[i] != Some(record.step) {
                    self.last_decision[i] = Some(record.step);
                    group.dues.push(Due {
                        offset,
                        id: d.intersection,
                        decision: d,
                    });
                }
                128
            }
            RecordBody::End { .. } => 0,
        }
    }

    /// The next decision step, with each due intersection's next recorded decision.
    fn next_group(&mut self) -> Result<Option<StepGroup>> {
        if self.ahead.is_empty() && !self.exhausted {
            match self.read_group()? {
                Some((g, bytes)) => {
                    self.ahead_bytes += bytes;
                    self.ahead.push_back((g, bytes));
                }
                None => self.exhausted = true,
            }
        }
        let Some((front, _)) = self.ahead.front() else {
            return Ok(None);
        };
        let mut wanted: BTreeSet<u32> = front.dues.iter().map(|d| d.id.0).collect();
        let mut found: BTreeMap<u32, u64> = BTreeMap::new();
        let mut scanned = 1;
        loop {
            for (g, _) in self.ahead.iter().skip(scanned) {
                for d in &g.dues {
                    if wanted.remove(&d.id.0) {
                        found.insert(d.id.0, d.decision.status.header.seq);
                    }
                }
            }
            scanned = self.ahead.len();
            if wanted.is_empty() || self.exhausted || self.ahead_bytes > MAX_LOOK_AHEAD_BYTES {
                break;
            }
            match self.read_group()? {
                Some((g, bytes)) => {
                    self.ahead_bytes += bytes;
                    self.ahead.push_back((g, bytes));
                }
                None => self.exhausted = true,
            }
        }
        let Some((mut group, bytes)) = self.ahead.pop_front() else {
            return Ok(None);
        };
        self.ahead_bytes -= bytes;
        group.next_decision = found;
        Ok(Some(group))
    }
}

/// What one due intersection of the current step still owes.
struct Pending {
    due: usize,
    status: Vec<u8>,
    detections: Option<Detections>,
    /// The frames kept since its last round, written before its own on the first sending.
    between: Vec<Detections>,
}

/// Replays a recording's detections into real node processes (see the module docs). Prints
/// decisions when asked; returns the report.
pub fn replay_into_nodes(
    options: &NodeReplayOptions,
    out: &mut dyn Write,
) -> Result<NodeReplayReport, ReplayError> {
    let started = Instant::now();
    let setup_err = ReplayError::Setup;
    // Two passes, each as it goes: the summary, then the records in replay order.
    let summary = RecordingSummary::scan(&options.path)?;
    let header = &summary.header;
    let setup = &summary.setup;
    let controller = summary.controller;
    if !summary.has_detections {
        return Err(setup_err(anyhow!(
            "the recording holds no detections (a {} recording without them): nothing to feed \
             the sensor nodes; replay it without --into-nodes",
            header.source
        )));
    }
    for (i, rec) in header.intersections.iter().enumerate() {
        if rec.id.index() != i {
            return Err(setup_err(anyhow!(
                "the recording's intersections are not numbered 0.. in order"
            )));
        }
    }
    let n = header.intersections.len();
    let layouts: Vec<SensorLayout> = header
        .intersections
        .iter()
        .map(|r| r.layout.clone())
        .collect();
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    let scope = format!("replay-{}-{nanos}", std::process::id());
    let topics = Topics::new(&scope)
        .context("replay scope")
        .map_err(setup_err)?;
    let log_dir = options
        .log_dir
        .clone()
        .unwrap_or_else(|| std::env::temp_dir().join(format!("fuzzylight-{scope}")));
    std::fs::create_dir_all(&log_dir)
        .with_context(|| format!("creating {}", log_dir.display()))
        .map_err(setup_err)?;
    let model = node_model(&setup.agent, options.model.as_deref(), &log_dir)?;
    // A keyed recording: fresh keys, into files the nodes load (mode 600).
    let keys: Vec<Key> = if setup.keyed {
        header
            .intersections
            .iter()
            .map(|r| fresh_key(&header.config_digest, r.id))
            .collect()
    } else {
        Vec::new()
    };
    let key_dir = if keys.is_empty() {
        None
    } else {
        let dir = log_dir.join("keys");
        crate::keys::write(&dir, &keys).map_err(setup_err)?;
        Some(dir)
    };
    let mut extra: BTreeMap<String, Vec<String>> = BTreeMap::new();
    for o in &setup.node_overrides {
        match o.split_once(": ") {
            Some((role @ ("sensor" | "channel" | "controller"), kv)) => {
                extra
                    .entry(role.to_owned())
                    .or_default()
                    .push(kv.to_owned());
            }
            _ => eprintln!("note: the recorded override {o:?} is not applied (not a node's)"),
        }
    }
    if extra.get("controller").is_some_and(|kvs| {
        kvs.iter()
            .any(|kv| kv.replace(' ', "") == "learning.enabled=true")
    }) {
        eprintln!(
            "note: the recorded controllers learned on board, which a replay from their \
             checkpoint does not reproduce: decisions are expected to differ"
        );
    }
    // The frames a round carried, as the launcher set the world's (`frames_per_round`).
    let frames_per_round = match controller {
        NamedStrategy::FuzzyLight(_) => setup
            .episode
            .fuzzy
            .recovery
            .fuse
            .steps
            .min(lockstep::MAX_FRAMES_PER_ROUND),
        _ => 1,
    };
    let mut steps = Steps::new(Ordered::open(&options.path, &summary)?, n, frames_per_round);
    let decision_grid = setup.episode.decision_steps.max(1);

    // The stand-in serves the run's private socket (no other local user can reach it).
    let isolation = RunIsolation::create(&log_dir).map_err(setup_err)?;
    let mut world =
        WorldStandIn::start(&isolation, &topics, &layouts, decision_grid).map_err(|e| {
            isolation.release_memory();
            setup_err(e)
        })?;
    let mut launch = LaunchOptions::new(options.programs.clone());
    launch.controller = SignalControl::Strategy(controller);
    launch.model = model;
    launch.inference = setup.inference;
    launch.noise = setup.episode.noise.model;
    launch.noise_seed = setup.episode.noise.seed;
    launch.link = setup.episode.link.clone();
    launch.key_dir = key_dir;
    launch.steps = header.steps;
    launch.seed = setup.world_seed;
    launch.progress = false;
    launch.in_process = Vec::new();
    launch.scope = Some(scope.clone());
    launch.isolation = Some(isolation.clone());
    launch.log_dir = Some(log_dir.clone());
    launch.startup_timeout = options.startup_timeout;
    launch.extra = extra;
    launch.node_settings = Some(setup.episode_config(header.steps));
    let mut nodes = match Deployment::start_nodes(launch, n as u32) {
        Ok(d) => d,
        Err(e) => {
            world.close();
            isolation.release_memory();
            return Err(setup_err(e));
        }
    };
    let processes = 1 + 2 * nodes.groups().len();
    let result = drive(
        &mut world, &mut nodes, &summary, &mut steps, &keys, options, out,
    );
    nodes.stop_all();
    world.close();
    isolation.release_memory();
    let mut run = result.map_err(setup_err)?;
    run.replay.wall_seconds = started.elapsed().as_secs_f64();
    Ok(NodeReplayReport {
        replay: run.replay,
        measurements: run.measurements,
        withheld: run.withheld,
        frames: run.frames,
        processes,
        log_dir,
    })
}

/// The checkpoint directory the controller nodes load: the recorded one (its digest checked)
/// or `--model`; a recorded untrained agent is written into the log directory.
fn node_model(
    source: &AgentSource,
    model: Option<&Path>,
    log_dir: &Path,
) -> Result<Option<PathBuf>, ReplayError> {
    match source {
        AgentSource::None => Ok(None),
        AgentSource::Checkpoint { dir, digest } => {
            recorded_checkpoint(dir, digest, model).map(Some)
        }
        AgentSource::Untrained { seed, no_attention } => {
            if let Some(dir) = model {
                eprintln!(
                    "note: replaying with the model {} instead of the recorded untrained agent \
                     (seed {seed}): decisions are expected to differ",
                    dir.display()
                );
                return Ok(Some(dir.to_owned()));
            }
            // The nodes load a checkpoint: the recorded untrained agent, saved.
            let cfg = fuzzylight_controller_node::duration::DdpgConfig {
                no_attention: *no_attention,
                ..Default::default()
            };
            let dir = log_dir.join("untrained-model");
            fuzzylight_controller_node::duration::Agent::new(cfg, *seed)
                .map_err(anyhow::Error::from)
                .and_then(|a| a.save(&dir, "untrained").map_err(anyhow::Error::from))
                .with_context(|| {
                    format!(
                        "writing the recorded untrained agent into {}",
                        dir.display()
                    )
                })
                .map_err(ReplayError::Setup)?;
            Ok(Some(dir))
        }
    }
}

struct Driven {
    replay: ReplayReport,
    measurements: MeasurementCheck,
    withheld: u64,
    frames: u64,
}

/// The stand-in's loop: the start barrier, then each recorded decision step in order.
fn drive(
    world: &mut WorldStandIn,
    nodes: &mut Deployment,
    summary: &RecordingSummary,
    steps: &mut Steps,
    keys: &[Key],
    options: &NodeReplayOptions,
    out: &mut dyn Write,
) -> Result<Driven> {
    let n = summary.header.intersections.len() as u32;
    let mut report = ReplayReport {
        source: summary.header.source.clone(),
        controller: summary.setup.controller.clone(),
        records: summary.records,
        decisions: 0,
        equal: 0,
        first_difference: None,
        damage: summary.damage.clone(),
        clean_end: summary.clean_end,
        rejected: 0,
        undecodable: 0,
        wall_seconds: 0.0,
    };
    let mut delivered: Vec<(IntersectionId, Stream, Vec<u8>)> = Vec::new();
    let mut rejected = vec![0u64; n as usize];
    // The start barrier: every sensor and controller, and the channel.
    let deadline = Instant::now() + options.startup_timeout;
    let everyone = |p: &BTreeSet<(Role, u32)>| {
        (0..n).all(|i| p.contains(&(Role::Sensor, i)) && p.contains(&(Role::Controller, i)))
            && p.iter().any(|m| m.0 == Role::Channel)
    };
    while !everyone(&world.present) {
        if Instant::now() >= deadline {
            let missing: Vec<String> = (0..n)
                .flat_map(|i| [(Role::Sensor, i), (Role::Controller, i)])
                .filter(|m| !world.present.contains(m))
                .map(|(r, i)| format!("{} {i}", r.chunk()))
                .collect();
            anyhow::bail!(
                "the nodes did not come up within {} s (missing: {}; logs in {})",
                options.startup_timeout.as_secs(),
                if missing.is_empty() {
                    "channel".into()
                } else {
                    missing.join(", ")
                },
                nodes.log_dir().display()
            );
        }
        next_event(world, nodes, Duration::from_millis(100), &mut delivered)?;
    }
    let mut withheld = 0u64;
    let mut frames = 0u64;
    let pace_start = Instant::now();
    let mut sim_start = None;
    let mut checker = MeasurementChecker::new(keys);
    let mut previous_step: Option<u64> = None;
    let mut last_step = 0;
    let mut stopped = false;
    let mut last_time = Seconds(0.0);
    while let Some(group) = steps
        .next_group()
        .map_err(|e| anyhow!("reading the recording: {e}"))?
    {
        let (step, dues) = (group.step, &group.dues);
        last_step = step;
        let decision = |due: &Due| -> (u64, Decision) { (due.offset, due.decision) };
        let Some(first) = dues.first() else {
            continue;
        };
        let sim_time = first.decision.status.header.sim_time;
        last_time = sim_time;
        let sim_start = *sim_start.get_or_insert(sim_time.0);
        wait_for(options.pace, pace_start, sim_start, sim_time.0);
        let mut pending: BTreeMap<u32, Pending> = BTreeMap::new();
        for (k, due) in dues.iter().enumerate() {
            let (_, d) = decision(due);
            let status = Message::SignalStatus(d.status);
            let status = match keys.get(due.id.index()) {
                Some(key) => {
                    Envelope::Sealed(auth::seal(&MessageKey::world(key, due.id), &status, b""))
                }
                None => Envelope::Plain(status),
            };
            let between = group.between.get(&due.id.0).cloned().unwrap_or_default();
            let (detections, between) = if d.fallback {
                // The recorded controller's data was late or missing: so it is here (the
                // frames of its batch too).
                withheld += 1;
                checker.withheld.insert((due.id.0, d.status.header.seq));
                (None, Vec::new())
            } else {
                (group.detections.get(&due.id.0).cloned(), between)
            };
            checker.replayed.insert((due.id.0, d.status.header.seq));
            pending.insert(
                due.id.0,
                Pending {
                    due: k,
                    status: fuzzylight_proto::encode(&status),
                    detections,
                    between,
                },
            );
        }
        for (&i, p) in &mut pending {
            // A round's first sending carries the frames kept since the last, oldest first.
            for kept in std::mem::take(&mut p.between) {
                frames += publish_frame(world, i, &kept)?;
            }
            frames += send_inputs(world, i, p)?;
        }
        let mut tick = lockstep::WorldTick {
            step,
            sim_time,
            mode: fuzzylight_proto::TimeMode::Lockstep,
            due: dues.iter().map(|d| d.id).collect(),
            tags: Vec::new(),
        };
        // As the world tags it: once per keyed intersection, with its world key.
        for (i, key) in keys.iter().enumerate() {
            tick.add_tag(&MessageKey::world(key, IntersectionId(i as u32)));
        }
        world
            .tick_pub
            .put(lockstep::encode(&Coordination::Tick(tick)))
            .wait()
            .map_err(boxed)?;
        let give_up = Instant::now() + options.answer_timeout;
        let mut resend = Instant::now() + Duration::from_millis(250);
        let mut acks: Vec<(ControllerAck, Option<PhaseRequest>, bool)> = Vec::new();
        while !pending.is_empty() {
            let now = Instant::now();
            if now >= give_up {
                break;
            }
            if now >= resend {
                for (&i, p) in &pending {
                    frames += send_inputs(world, i, p)?;
                }
                resend = now + Duration::from_millis(250);
            }
            let slice = give_up.min(resend).saturating_duration_since(now);
            let Some((on, bytes)) = next_event(world, nodes, slice, &mut delivered)? else {
                continue;
            };
            let a = match lockstep::decode(&bytes) {
                Ok(Coordination::Ack(a)) if keys.get(a.intersection.index()).is_none() => a,
                // A keyed pair's answer is sealed whole (as the world takes it).
                Ok(Coordination::SealedAck(sealed)) => {
                    let id = sealed.intersection;
                    match keys
                        .get(id.index())
                        .map(|k| sealed.open(&MessageKey::answers(k, id)))
                    {
                        Some(Ok(a)) => a,
                        _ => {
                            report.rejected += 1;
                            continue;
                        }
                    }
                }
                Ok(Coordination::Ack(_)) => {
                    report.rejected += 1;
                    continue;
                }
                Ok(_) => continue,
                Err(_) => {
                    report.undecodable += 1;
                    continue;
                }
            };
            // Only an intersection's controller writes its key (as the world takes it).
            if on != Some(a.intersection) {
                report.undecodable += 1;
                continue;
            }
            let Some(p) = pending.get(&a.intersection.0) else {
                continue;
            };
            let (_, d) = decision(&dues[p.due]);
            if a.step != d.status.header.seq {
                continue;
            }
            pending.remove(&a.intersection.0);
            let (request, authentic) = match (&a.command, keys.get(a.intersection.index())) {
                (Some(sealed), Some(key)) => {
                    match auth::open(&MessageKey::commands(key, a.intersection), sealed, b"") {
                        Ok(Message::PhaseRequest(r)) => (Some(r), true),
                        _ => (None, false),
                    }
                }
                (None, None) => (a.request, true),
                (None, Some(_)) => (None, a.request.is_none()),
                (Some(_), None) => (None, false),
            };
            acks.push((a, request, authentic));
        }
        // In intersection order, as the world applies them.
        acks.sort_by_key(|(a, _, _)| a.intersection.0);
        for (a, request, authentic) in &acks {
            let due = dues
                .iter()
                .find(|d| d.id == a.intersection)
                .context("an answer of an intersection not due")?;
            let (offset, d) = decision(due);
            report.decisions += 1;
            rejected[a.intersection.index()] = a.rejected;
            if options.print {
                let shown = Decision {
                    fallback: a.fallback,
                    ..d
                };
                let _ = writeln!(
                    out,
                    "{}",
                    describe(step, &shown, request.as_ref(), options.compare)
                );
            }
            if !options.compare || report.first_difference.is_some() {
                continue;
            }
            let what = if !authentic {
                Some(format!(
                    "at step {step} {}: the replayed controller's command does not \
                     authenticate under the fresh key",
                    a.intersection
                ))
            } else if let Some(what) = compare(step, &d, request.as_ref()) {
                Some(what)
            } else if a.fallback != d.fallback {
                Some(format!(
                    "at step {step} {} the recording decided {}, the replay {}",
                    a.intersection,
                    if d.fallback {
                        "by the fixed plan"
                    } else {
                        "adaptively"
                    },
                    if a.fallback {
                        "by the fixed plan"
                    } else {
                        "adaptively"
                    },
                ))
            } else {
                let next = a.next_due.max(a.step + 1);
                match group.next_decision.get(&a.intersection.0).copied() {
                    Some(r) if r != next => Some(format!(
                        "after step {step} {} the replayed controller is next due at step \
                         {next}; the recording's next decision is at step {r}",
                        a.intersection
                    )),
                    _ => None,
                }
            };
            match what {
                None => report.equal += 1,
                Some(what) => {
                    report.first_difference = Some(Difference {
                        step,
                        intersection: a.intersection,
                        offset,
                        what,
                    });
                }
            }
        }
        // The messages delivered so far are checked; the recorded ones of the steps before the
        // previous one, which no delivery can still match, are let go — those of the frames a
        // later round may still carry (up to `frames_per_round − 1` steps older) stay.
        checker.check(keys, &steps.received, delivered.drain(..));
        if let Some(before) = previous_step {
            let kept = u64::from(steps.frames_per_round.saturating_sub(1));
            checker.evict(&mut steps.received, before.saturating_sub(kept), false);
        }
        previous_step = Some(step);
        if !pending.is_empty() {
            // A controller that does not answer: no later step can be compared.
            let (&i, p) = pending.iter().next().context("a pending intersection")?;
            let (offset, _) = decision(&dues[p.due]);
            if report.first_difference.is_none() {
                report.first_difference = Some(Difference {
                    step,
                    intersection: IntersectionId(i),
                    offset,
                    what: format!(
                        "at step {step} #{i}: the controller node did not answer within {} s \
                         (logs in {})",
                        options.answer_timeout.as_secs_f64(),
                        nodes.log_dir().display()
                    ),
                });
            }
            stopped = true;
            break;
        }
    }
    let end = EpisodeEnd {
        steps: last_step + 1,
        sim_time: last_time,
    };
    let _ = world
        .tick_pub
        .put(lockstep::encode(&Coordination::End(end)))
        .wait();
    // What is still queued was delivered before the last answers.
    while let Ok(e) = world.events.try_recv() {
        if let Event::Data(id, s, b) = e {
            delivered.push((id, s, b));
        }
    }
    report.rejected = rejected.iter().sum();
    checker.check(keys, &steps.received, delivered.drain(..));
    checker.evict(&mut steps.received, u64::MAX, stopped);
    let measurements = checker.check;
    Ok(Driven {
        replay: report,
        measurements,
        withheld,
        frames,
    })
}

/// Writes one due intersection's detections into its iceoryx2 feed (unless withheld) and
/// publishes its status; returns the frames written.
fn send_inputs(world: &WorldStandIn, i: u32, p: &Pending) -> Result<u64> {
    let frames = match &p.detections {
        Some(d) => publish_frame(world, i, d)?,
        None => 0,
    };
    if let Some(publisher) = world.status_pubs.get(i as usize) {
        publisher.put(p.status.clone()).wait().map_err(boxed)?;
    }
    Ok(frames)
}

/// Writes one detections frame into intersection `i`'s iceoryx2 feed; returns the frames
/// written.
fn publish_frame(world: &WorldStandIn, i: u32, d: &Detections) -> Result<u64> {
    let Some(feed) = world.feeds.get(i as usize) else {
        return Ok(0);
    };
    let left_out = feed.publish(d)?;
    if left_out > 0 {
        tracing::warn!(intersection = i, left_out, "detections frame full");
    }
    Ok(1)
}

/// Waits up to `timeout` for the next event: presence is taken in, delivered messages kept;
/// returns an answer (the intersection of its key, its bytes). Fails when a node exited.
fn next_event(
    world: &mut WorldStandIn,
    nodes: &mut Deployment,
    timeout: Duration,
    delivered: &mut Vec<(IntersectionId, Stream, Vec<u8>)>,
) -> Result<Option<(Option<IntersectionId>, Vec<u8>)>> {
    let slice = timeout.min(Duration::from_millis(100));
    match world.events.recv_timeout(slice) {
        Ok(Event::Alive(role, id, present)) => {
            if present {
                world.present.insert((role, id));
            } else {
                world.present.remove(&(role, id));
            }
            Ok(None)
        }
        Ok(Event::Ack(on, bytes)) => Ok(Some((on, bytes))),
        Ok(Event::Data(id, s, bytes)) => {
            delivered.push((id, s, bytes));
            Ok(None)
        }
        Err(mpsc::RecvTimeoutError::Timeout) => {
            nodes.check_children()?;
            Ok(None)
        }
        Err(mpsc::RecvTimeoutError::Disconnected) => {
            anyhow::bail!("the replay's zenoh callbacks ended")
        }
    }
}

/// Compares what the channel delivered with the recorded messages of the replayed steps, a
/// few steps at a time (the recorded ones wait in [`Steps::received`]).
struct MeasurementChecker {
    keyed: bool,
    check: MeasurementCheck,
    /// Keys of delivered messages whose recorded ones are still held.
    seen: BTreeSet<MessageKeyOf>,
    /// Intersection and status step of each replayed decision still held.
    replayed: BTreeSet<(u32, u64)>,
    /// Of those, the ones replayed by withholding the detections.
    withheld: BTreeSet<(u32, u64)>,
}

impl MeasurementChecker {
    fn new(keys: &[Key]) -> Self {
        let keyed = !keys.is_empty();
        Self {
            keyed,
            check: MeasurementCheck {
                not_compared: keyed.then(|| {
                    "a keyed pair's y is measured with an A derived from its key, so the \
                     replay's y (under the fresh key's A) is not compared with the recorded y; \
                     its features are"
                        .to_owned()
                }),
                ..MeasurementCheck::default()
            },
            seen: BTreeSet::new(),
            replayed: BTreeSet::new(),
            withheld: BTreeSet::new(),
        }
    }

    fn differ(&mut self, step: u64, id: IntersectionId, offset: u64, what: String) {
        if self.check.first_difference.is_none() {
            self.check.first_difference = Some(Difference {
                step,
                intersection: id,
                offset,
                what,
            });
        }
    }

    /// Checks delivered messages against the recorded ones of their intersection, stream
    /// and step.
    fn check(
        &mut self,
        keys: &[Key],
        received: &BTreeMap<MessageKeyOf, (u64, BTreeSet<Vec<u8>>)>,
        delivered: impl Iterator<Item = (IntersectionId, Stream, Vec<u8>)>,
    ) {
        for (id, stream, bytes) in delivered {
            let Ok(envelope) = fuzzylight_proto::decode(&bytes) else {
                self.check.compared += 1;
                let what = format!("{id}: an undecodable message on {}", stream.chunk());
                self.differ(0, id, 0, what);
                continue;
            };
            // A keyed pair's messages, opened under the fresh epoch key as its controller
            // opens them; a keyed y is not compared.
            let plain = match (&envelope, keys.get(id.index())) {
                (Envelope::Sealed(sealed), Some(key)) => {
                    match auth::open(&MessageKey::for_epoch(key, id, sealed.epoch), sealed, b"") {
                        Ok(m) => Envelope::Plain(m),
                        Err(_) => {
                            self.check.compared += 1;
                            let what = format!(
                                "{id}: a message on {} that does not authenticate",
                                stream.chunk()
                            );
                            self.differ(0, id, 0, what);
                            continue;
                        }
                    }
                }
                _ => envelope,
            };
            if self.keyed && matches!(plain, Envelope::Plain(Message::Measurement(_))) {
                continue;
            }
            let step = plain.claims().1;
            let key = (id.0, stream, step);
            self.seen.insert(key);
            self.check.compared += 1;
            let encoded = if self.keyed {
                fuzzylight_proto::encode(&plain)
            } else {
                bytes
            };
            match received.get(&key) {
                Some((_, recorded)) if recorded.contains(&encoded) => self.check.equal += 1,
                Some((offset, _)) => {
                    let what = format!(
                        "at step {step} {id}: the {} message the channel delivered is not the \
                         recorded one",
                        stream.chunk()
                    );
                    self.differ(step, id, *offset, what);
                }
                None => {
                    let what = format!(
                        "at step {step} {id}: the channel delivered a {} message the recording \
                         does not have",
                        stream.chunk()
                    );
                    self.differ(step, id, 0, what);
                }
            }
        }
    }

    /// Lets go of the recorded messages of steps below `below`, counting those of replayed
    /// steps that were not delivered (after a stop, `stopped`: not those of its last step).
    fn evict(
        &mut self,
        received: &mut BTreeMap<MessageKeyOf, (u64, BTreeSet<Vec<u8>>)>,
        below: u64,
        stopped: bool,
    ) {
        let last_step = self.replayed.iter().map(|&(_, s)| s).max().unwrap_or(0);
        let old: Vec<MessageKeyOf> = received
            .keys()
            .filter(|&&(_, _, step)| step < below)
            .copied()
            .collect();
        for key @ (i, stream, step) in old {
            let Some((offset, recorded)) = received.remove(&key) else {
                continue;
            };
            if self.seen.contains(&key)
                || !self.replayed.contains(&(i, step))
                || self.withheld.contains(&(i, step))
                || (stopped && step >= last_step)
            {
                continue;
            }
            let only_y = recorded.iter().all(|b| {
                matches!(
                    fuzzylight_proto::decode(b),
                    Ok(Envelope::Plain(Message::Measurement(_)))
                )
            });
            if self.keyed && only_y {
                continue;
            }
            self.check.missing += 1;
            let what = format!(
                "at step {step} #{i}: the recorded {} message was not delivered by the replay",
                stream.chunk()
            );
            self.differ(step, IntersectionId(i), offset, what);
        }
        self.seen.retain(|&(_, _, step)| step >= below);
        self.replayed.retain(|&(_, step)| step >= below);
        self.withheld.retain(|&(_, step)| step >= below);
    }
}
