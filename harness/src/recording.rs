//! Recording and replaying what reached the controllers (the format is
//! `fuzzylight_proto::recording`, described in `docs/RECORDING.md`).
//!
//! - [`RecordWriter`] appends whole frames to a file, one `write` each, so a recorder killed
//!   mid-write loses at most the record it was writing; it syncs the file to disk every second
//!   and at the end.
//! - [`BenchRecorder`] is the [`EpisodeTap`] of `fuzzylight bench --record`: detections, every
//!   sensor message as the controller received it (after the link), and every decision with the
//!   signal status it was taken on.
//! - [`replay`] is `fuzzylight replay`: it rebuilds the recorded controllers from the header,
//!   opens a fresh handshake with each (a new sensor–controller session), feeds the recorded
//!   stream open loop — the received messages straight into the controllers (the default), or
//!   the detections through a fresh sensor and the same keyed link noise — and decides at every
//!   recorded decision on the recorded signal status; with `--compare` it checks each decision
//!   against the recorded one.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use fuzzylight_channel_sim::Relay;
use fuzzylight_controller_node::duration::{Agent, DdpgConfig, Inference};
use fuzzylight_controller_node::fuzzylight::DurationContext;
use fuzzylight_controller_node::{ControllerPipeline, FallbackPlan};
use fuzzylight_proto::auth::{self, MessageKey};
use fuzzylight_proto::recording::{
    Damage, Decision, OpenError, Reader, ReceivedStream, Record, RecordBody, RecordedIntersection,
    RecordingHeader, encode_header, encode_record,
};
use fuzzylight_proto::{
    Detections, Envelope, HandshakeReply, IntersectionId, Key, Message, PhaseRequest, Seconds,
    SensorLayout, SignalStatus,
};
use fuzzylight_sensor_node::SensorPipeline;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::experiment::{EpisodeConfig, EpisodeTap, NamedStrategy};

/// Where a FuzzyLight controller's duration agent came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum AgentSource {
    /// No agent (baselines, the `phase` variant).
    None,
    /// A fresh agent initialised from a seed.
    Untrained {
        /// The seed.
        seed: u64,
        /// The no-attention network variant.
        no_attention: bool,
    },
    /// A checkpoint directory, with the SHA-256 of the files the agent is loaded from.
    Checkpoint {
        /// The directory (absolute when recorded).
        dir: String,
        /// [`model_digest`] of the directory.
        digest: [u8; 32],
    },
}

/// What a replay needs to rebuild the recorded sensors and controllers exactly.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordedSetup {
    /// The controller name (as `--controller`).
    pub controller: String,
    /// World seed.
    pub world_seed: u32,
    /// The episode's sensors, channel (value noise; the link's faults, for a replay from
    /// detections) and controllers, as [`EpisodeConfig`] serialises them (no steps, no keys).
    pub episode: EpisodeConfig,
    /// The duration agent.
    pub agent: AgentSource,
    /// Node settings (`--set key=value`) of a distributed run, which a replay does not apply.
    pub node_overrides: Vec<String>,
    /// The recorded pairs were keyed: the recording holds what the controllers accepted after
    /// authentication, opened (never a key), and a replay runs its fresh pairs under fresh
    /// keys. A keyed pair's A is derived from its key, so its y cannot be replayed as received.
    #[serde(default)]
    pub keyed: bool,
    /// How the recorded actor inferred its greens (a replay infers the same way, so the greens
    /// agree to the bit; recordings before it: candle, then the only default).
    pub inference: Inference,
}

/// [`RecordedSetup`] as recordings before the inference path encoded it (no `inference`).
#[derive(Deserialize)]
struct SetupWithoutInference {
    controller: String,
    world_seed: u32,
    episode: EpisodeConfig,
    agent: AgentSource,
    node_overrides: Vec<String>,
    keyed: bool,
}

/// [`RecordedSetup`] as recordings before keyed runs encoded it (no `keyed`).
#[derive(Deserialize)]
struct SetupWithoutKeyed {
    controller: String,
    world_seed: u32,
    episode: EpisodeConfig,
    agent: AgentSource,
    node_overrides: Vec<String>,
}

impl RecordedSetup {
    /// Decodes a header's `config`: this build's encoding, or the one before `keyed` (unkeyed).
    pub fn decode(config: &[u8]) -> Result<Self> {
        if let Ok(setup) = postcard::from_bytes::<Self>(config) {
            return Ok(setup);
        }
        if let Ok(old) = postcard::from_bytes::<SetupWithoutInference>(config) {
            return Ok(Self {
                controller: old.controller,
                world_seed: old.world_seed,
                episode: old.episode,
                agent: old.agent,
                node_overrides: old.node_overrides,
                keyed: old.keyed,
                inference: Inference::Candle,
            });
        }
        let old: SetupWithoutKeyed = postcard::from_bytes(config)
            .context("the recorded setup does not decode (written by another version?)")?;
        Ok(Self {
            controller: old.controller,
            world_seed: old.world_seed,
            episode: old.episode,
            agent: old.agent,
            node_overrides: old.node_overrides,
            keyed: false,
            inference: Inference::Candle,
        })
    }
}

impl RecordedSetup {
    /// The setup of an episode (its actor inferring on the default path; set `inference`
    /// otherwise).
    pub fn of_episode(
        controller: &NamedStrategy,
        world_seed: u32,
        config: &EpisodeConfig,
        agent: AgentSource,
    ) -> Self {
        Self {
            controller: controller.name().to_owned(),
            world_seed,
            episode: EpisodeConfig {
                keys: Vec::new(),
                ..config.clone()
            },
            agent,
            node_overrides: Vec::new(),
            keyed: false,
            inference: Inference::default(),
        }
    }

    /// The episode configuration it describes (steps as given).
    pub fn episode_config(&self, steps: u64) -> EpisodeConfig {
        EpisodeConfig {
            steps,
            ..self.episode.clone()
        }
    }

    /// The header of a recording of this setup.
    pub fn header(
        &self,
        source: &str,
        scenario: &str,
        steps: u64,
        intersections: Vec<RecordedIntersection>,
    ) -> Result<RecordingHeader> {
        let config = postcard::to_allocvec(self).context("encoding the recorded setup")?;
        Ok(RecordingHeader {
            protocol_version: fuzzylight_proto::PROTOCOL_VERSION,
            source: source.to_owned(),
            recorder: format!("fuzzylight {}", env!("CARGO_PKG_VERSION")),
            scenario: scenario.to_owned(),
            steps,
            intersections,
            config_digest: RecordingHeader::digest(&config),
            config_text: serde_json::to_string(self).context("describing the recorded setup")?,
            config,
        })
    }
}

/// SHA-256 over the files an agent is loaded from (`meta.json` and every `*.safetensors`, in
/// name order, each as its name, its length and its bytes).
pub fn model_digest(dir: &Path) -> Result<[u8; 32]> {
    let mut files = Vec::new();
    for entry in std::fs::read_dir(dir).with_context(|| format!("reading {}", dir.display()))? {
        let name = entry?.file_name().to_string_lossy().into_owned();
        if is_checkpoint_file(&name) {
            let bytes = std::fs::read(dir.join(&name))
                .with_context(|| format!("reading {}", dir.join(&name).display()))?;
            files.push((name, bytes));
        }
    }
    Ok(checkpoint_digest(
        files.iter().map(|(n, b)| (n.as_str(), b.as_slice())),
    ))
}

/// The files of a checkpoint its digest covers: `meta.json` and the `.safetensors`.
fn is_checkpoint_file(name: &str) -> bool {
    name == "meta.json" || name.ends_with(".safetensors")
}

/// The one digest of a checkpoint, on disk ([`model_digest`]) or in memory (the shipped ones):
/// SHA-256 over its files in name order, each as name ‖ length (u64 LE) ‖ bytes; files other
/// than `meta.json` and `*.safetensors` are not part of it.
pub fn checkpoint_digest<'a>(files: impl IntoIterator<Item = (&'a str, &'a [u8])>) -> [u8; 32] {
    let mut files: Vec<(&str, &[u8])> = files
        .into_iter()
        .filter(|(name, _)| is_checkpoint_file(name))
        .collect();
    files.sort_by_key(|f| f.0);
    let mut h = Sha256::new();
    for (name, bytes) in files {
        h.update(name.as_bytes());
        h.update((bytes.len() as u64).to_le_bytes());
        h.update(bytes);
    }
    h.finalize().into()
}

/// The agent of a bench or replay run: loaded from a checkpoint, or fresh from a seed.
pub fn agent_for(
    controller: &NamedStrategy,
    model: Option<&Path>,
    seed: u64,
) -> Result<Option<(Agent, AgentSource)>> {
    let NamedStrategy::FuzzyLight(variant) = controller else {
        return Ok(None);
    };
    if !variant.learns() {
        return Ok(None);
    }
    Ok(Some(match model {
        Some(dir) => {
            let agent = Agent::load(dir)
                .with_context(|| format!("loading --model {}", dir.display()))?
                .0;
            let abs = std::fs::canonicalize(dir).unwrap_or_else(|_| dir.to_owned());
            let source = AgentSource::Checkpoint {
                dir: abs.display().to_string(),
                digest: model_digest(dir)?,
            };
            (agent, source)
        }
        None => {
            let cfg = variant.training_config();
            let no_attention = cfg.no_attention;
            (
                Agent::new(cfg, seed)?,
                AgentSource::Untrained { seed, no_attention },
            )
        }
    }))
}

/// Appends records to a recording file.
pub struct RecordWriter {
    file: std::fs::File,
    path: PathBuf,
    records: u64,
    started: Instant,
    synced: Instant,
    last: (u64, Seconds),
}

impl RecordWriter {
    /// Creates (or replaces) the file and writes the header, synced to disk.
    pub fn create(path: &Path, header: &RecordingHeader) -> Result<Self> {
        let mut file = std::fs::File::create(path)
            .with_context(|| format!("creating the recording {}", path.display()))?;
        file.write_all(&encode_header(header))
            .and_then(|()| file.sync_data())
            .with_context(|| format!("writing the recording {}", path.display()))?;
        Ok(Self {
            file,
            path: path.to_owned(),
            records: 0,
            started: Instant::now(),
            synced: Instant::now(),
            last: (0, Seconds(0.0)),
        })
    }

    /// Appends one record (one `write` of the whole frame).
    pub fn append(&mut self, step: u64, sim_time: Seconds, body: RecordBody) -> Result<()> {
        let record = Record {
            step,
            sim_time,
            wall_micros: self.started.elapsed().as_micros() as u64,
            body,
        };
        self.file
            .write_all(&encode_record(&record))
            .with_context(|| format!("writing the recording {}", self.path.display()))?;
        self.records += 1;
        self.last = (step, sim_time);
        if self.synced.elapsed() >= Duration::from_secs(1) {
            self.file
                .sync_data()
                .with_context(|| format!("syncing the recording {}", self.path.display()))?;
            self.synced = Instant::now();
        }
        Ok(())
    }

    /// Records written so far.
    pub fn records(&self) -> u64 {
        self.records
    }

    /// Appends the end record and syncs; returns the records written before it.
    pub fn finish(mut self) -> Result<u64> {
        let (step, sim_time) = self.last;
        let records = self.records;
        self.append(step, sim_time, RecordBody::End { records })?;
        self.file
            .sync_all()
            .with_context(|| format!("syncing the recording {}", self.path.display()))?;
        Ok(records)
    }
}

/// `bench --record`: records an in-process episode.
pub struct BenchRecorder {
    path: PathBuf,
    setup: RecordedSetup,
    scenario: String,
    steps: u64,
    writer: Option<RecordWriter>,
}

impl BenchRecorder {
    /// A recorder that creates `path` when the episode starts.
    pub fn new(path: &Path, setup: RecordedSetup, scenario: &str, steps: u64) -> Self {
        Self {
            path: path.to_owned(),
            setup,
            scenario: scenario.to_owned(),
            steps,
            writer: None,
        }
    }

    fn writer(&mut self) -> Result<&mut RecordWriter> {
        self.writer.as_mut().context("the recorder was not started")
    }

    /// Ends the recording; returns the records written.
    pub fn finish(self) -> Result<u64> {
        match self.writer {
            Some(w) => w.finish(),
            None => Ok(0),
        }
    }
}

impl EpisodeTap for BenchRecorder {
    fn start(&mut self, layouts: &[SensorLayout], handshakes: &[HandshakeReply]) -> Result<()> {
        let intersections = layouts
            .iter()
            .zip(handshakes)
            .enumerate()
            .map(|(i, (layout, reply))| RecordedIntersection {
                id: IntersectionId(i as u32),
                layout: layout.clone(),
                handshake: Some(*reply),
            })
            .collect();
        let header = self
            .setup
            .header("bench", &self.scenario, self.steps, intersections)?;
        self.writer = Some(RecordWriter::create(&self.path, &header)?);
        Ok(())
    }

    fn detections(&mut self, step: u64, now: Seconds, detections: &Detections) -> Result<()> {
        self.writer()?
            .append(step, now, RecordBody::Detections(detections.clone()))
    }

    fn received(&mut self, step: u64, now: Seconds, message: &Envelope) -> Result<()> {
        let stream = match message {
            Envelope::Plain(Message::Measurement(_)) => ReceivedStream::Y,
            Envelope::Plain(Message::Features(_)) => ReceivedStream::Features,
            Envelope::Plain(Message::LinkGap(_)) | Envelope::Sealed(_) => ReceivedStream::Other,
            Envelope::Plain(_) => return Ok(()),
        };
        let (intersection, _) = message.claims();
        let bytes = fuzzylight_proto::encode(message);
        self.writer()?.append(
            step,
            now,
            RecordBody::Received {
                intersection,
                stream,
                bytes,
            },
        )
    }

    fn decision(
        &mut self,
        step: u64,
        now: Seconds,
        status: &SignalStatus,
        request: Option<&PhaseRequest>,
        fallback: bool,
    ) -> Result<()> {
        let decision = Decision {
            intersection: status.header.intersection,
            status: *status,
            request: request.copied(),
            fallback,
        };
        self.writer()?
            .append(step, now, RecordBody::Decision(decision))
    }
}

/// How fast a replay runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pace {
    /// As fast as possible.
    AsFastAsPossible,
    /// Simulated seconds per wall second (1: as recorded).
    Speed(f64),
}

/// What a replay feeds the controllers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
pub enum ReplayFrom {
    /// `received`, except for a keyed recording of a controller that reads y: `detections`
    /// (a keyed pair's A is derived from its key, which a recording does not hold).
    Auto,
    /// The sensor messages as the controllers received them (y and features after the link).
    Received,
    /// The detections, through a fresh sensor and the recorded link's keyed noise.
    Detections,
}

/// `fuzzylight replay` options.
#[derive(Debug, Clone)]
pub struct ReplayOptions {
    /// The recording.
    pub path: PathBuf,
    /// Pace.
    pub pace: Pace,
    /// Compare every decision with the recorded one.
    pub compare: bool,
    /// Replay only this intersection.
    pub intersection: Option<u32>,
    /// Use this checkpoint instead of the recorded one.
    pub model: Option<PathBuf>,
    /// What to feed.
    pub from: ReplayFrom,
    /// Print every decision on stdout.
    pub print: bool,
}

/// The first decision that differs from the recording.
#[derive(Debug, Clone, PartialEq)]
pub struct Difference {
    /// Step.
    pub step: u64,
    /// Intersection.
    pub intersection: IntersectionId,
    /// Byte offset of the recorded decision.
    pub offset: u64,
    /// What differs.
    pub what: String,
}

/// What a replay did.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayReport {
    /// Source of the recording (`bench`, `run`).
    pub source: String,
    /// The recorded controller.
    pub controller: String,
    /// Records read (all intersections).
    pub records: u64,
    /// Decisions replayed.
    pub decisions: u64,
    /// Decisions compared and found equal.
    pub equal: u64,
    /// The first difference (with `--compare`).
    pub first_difference: Option<Difference>,
    /// Where reading stopped early, if it did.
    pub damage: Option<Damage>,
    /// The recording ends with its end record.
    pub clean_end: bool,
    /// Messages the replayed controllers rejected.
    pub rejected: u64,
    /// Received bytes that did not decode.
    pub undecodable: u64,
    /// Wall time of the replay, seconds.
    pub wall_seconds: f64,
}

/// Why a replay could not run at all.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The file could not be read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// Not a readable recording.
    #[error("{path}: {source}")]
    Open {
        /// The file.
        path: PathBuf,
        /// Why.
        source: OpenError,
    },
    /// The recording cannot be replayed by this build (configuration, model, matrix).
    #[error("{0:#}")]
    Setup(anyhow::Error),
}

struct Replayed {
    id: IntersectionId,
    ctrl: ControllerPipeline,
    sensor: Option<SensorPipeline>,
    fixed: FallbackPlan,
    /// Epoch and fingerprint of the recorded y, and those of the fresh handshake.
    recorded: Option<(u32, [u8; 32])>,
    fresh: (u32, [u8; 32]),
    /// Step of the previous decision, when it was adaptive (for the between-decisions check).
    adaptive_since: Option<u64>,
    /// The fresh key of a keyed recording's pair ([`fresh_key`]).
    fresh_key: Option<Key>,
}

/// The fresh pre-shared key a replay gives intersection `id` of a keyed recording: derived from
/// the recording's setup digest and the intersection (SHA-256), so a replay is repeatable and
/// shares nothing with the recorded deployment's keys, which the recording does not hold.
pub fn fresh_key(setup_digest: &[u8; 32], id: IntersectionId) -> Key {
    let mut h = Sha256::new();
    h.update(b"fuzzylight replay: fresh pre-shared key\0");
    h.update(setup_digest);
    h.update(id.0.to_le_bytes());
    Key::from_bytes(h.finalize().into())
}

fn setup_error(e: anyhow::Error) -> ReplayError {
    ReplayError::Setup(e)
}

/// Opens a recording file to read as it goes (one frame at a time, through a buffer). The
/// file must be a regular file: a FIFO or a device is refused before anything is read (it is
/// opened without blocking, so a FIFO with no writer cannot hang the open).
pub fn open_recording(
    path: &Path,
) -> Result<Reader<std::io::BufReader<std::fs::File>>, ReplayError> {
    // No bound on the size: a replay holds one frame at a time, not the file.
    let file = fuzzylight_proto::input::open_regular(path, u64::MAX).map_err(|source| {
        ReplayError::Io {
            path: path.to_owned(),
            source,
        }
    })?;
    Reader::from_source(std::io::BufReader::with_capacity(1 << 16, file)).map_err(|source| {
        ReplayError::Open {
            path: path.to_owned(),
            source,
        }
    })
}

/// Bytes of records a streaming replay may hold while it puts them in step order. A recorder
/// of a distributed run writes in arrival order, a few steps out of order at most; a file
/// further out of order than this is refused, so no file can make a replay hold it whole.
pub const MAX_REORDER_BYTES: u64 = 64 << 20;

/// A recording's first pass, read as it goes (nothing of it is kept but these facts): the
/// header and setup, the recorded controller, and what the replay needs before the first
/// record.
#[derive(Debug, Clone)]
pub struct RecordingSummary {
    /// The header.
    pub header: RecordingHeader,
    /// The setup the header's `config` holds.
    pub setup: RecordedSetup,
    /// The recorded controller.
    pub controller: NamedStrategy,
    /// Whole records before the end or the first damage.
    pub records: u64,
    /// The recording holds detections.
    pub has_detections: bool,
    /// Epoch and fingerprint of each intersection's first plain recorded y (by index).
    pub first_y: Vec<Option<(u32, [u8; 32])>>,
    /// Simulation time of the first record in replay order.
    pub sim_start: f64,
    /// How far out of step order the records are: the largest `s − step` of a record read
    /// when a record of step `s` was already read (0 for an in-process recording).
    pub lateness: u64,
    /// Where reading stopped at damage.
    pub damage: Option<Damage>,
    /// The recording ends with its end record.
    pub clean_end: bool,
}

/// Replay order: by step, then intersection, then kind (detections, messages, decision), then
/// file order — the order an in-process episode has, and the order a lockstep controller sees
/// (a decision at step s is taken on the messages of step s and before).
type OrderKey = (u64, u32, u8, u64);

fn order_key(k: u64, r: &Record) -> Option<OrderKey> {
    let rank = match &r.body {
        RecordBody::Detections(_) => 0,
        RecordBody::Received { .. } => 1,
        RecordBody::Decision(_) => 2,
        RecordBody::End { .. } => return None,
    };
    Some((r.step, record_intersection(&r.body)?.0, rank, k))
}

fn decode_header(header: &RecordingHeader) -> Result<(RecordedSetup, NamedStrategy), ReplayError> {
    let setup = RecordedSetup::decode(&header.config).map_err(setup_error)?;
    if header.protocol_version != fuzzylight_proto::PROTOCOL_VERSION {
        return Err(setup_error(anyhow::anyhow!(
            "the recording's messages are of protocol version {}, this build speaks {}",
            header.protocol_version,
            fuzzylight_proto::PROTOCOL_VERSION
        )));
    }
    let controller =
        NamedStrategy::from_name(&setup.controller).map_err(|e| setup_error(e.into()))?;
    Ok((setup, controller))
}

impl RecordingSummary {
    /// Reads `path` once, as it goes. Refuses what this build cannot replay (another protocol
    /// version, an unknown controller).
    pub fn scan(path: &Path) -> Result<Self, ReplayError> {
        let mut reader = open_recording(path)?;
        let header = reader.header().clone();
        let (setup, controller) = decode_header(&header)?;
        let n = header.intersections.len();
        let mut summary = Self {
            header,
            setup,
            controller,
            records: 0,
            has_detections: false,
            first_y: vec![None; n],
            sim_start: 0.0,
            lateness: 0,
            damage: None,
            clean_end: false,
        };
        let mut first: Option<OrderKey> = None;
        let mut newest: Option<u64> = None;
        for item in reader.by_ref() {
            let (_, r) = match item {
                Ok(r) => r,
                Err(d) => {
                    summary.damage = Some(d);
                    break;
                }
            };
            let k = summary.records;
            summary.records += 1;
            let Some(key) = order_key(k, &r) else {
                continue;
            };
            if first.is_none_or(|f| key < f) {
                first = Some(key);
                summary.sim_start = r.sim_time.0;
            }
            let newest = newest.get_or_insert(r.step);
            summary.lateness = summary.lateness.max(newest.saturating_sub(r.step));
            *newest = (*newest).max(r.step);
            match &r.body {
                RecordBody::Detections(_) => summary.has_detections = true,
                RecordBody::Received {
                    intersection,
                    stream: ReceivedStream::Y,
                    bytes,
                } => {
                    if let Some(slot @ None) = summary.first_y.get_mut(intersection.index())
                        && let Ok(Envelope::Plain(Message::Measurement(m))) =
                            fuzzylight_proto::decode(bytes)
                    {
                        *slot = Some((m.header.epoch, m.fingerprint));
                    }
                }
                _ => {}
            }
        }
        summary.clean_end = reader.ended_cleanly();
        Ok(summary)
    }
}

/// A recording's records in replay order ([`OrderKey`]), read as they go: a record waits in a
/// buffer until no record of its step can follow (the summary's lateness says how long), so
/// the buffer holds a few steps' records, at most [`MAX_REORDER_BYTES`]. The end record and
/// what follows damage are left out.
pub struct Ordered {
    reader: Reader<std::io::BufReader<std::fs::File>>,
    lateness: u64,
    limit: u64,
    pending: std::collections::BTreeMap<OrderKey, (u64, Record, u64)>,
    held: u64,
    newest: u64,
    read: u64,
    records: u64,
    exhausted: bool,
}

impl Ordered {
    /// Opens `path` again for the replay of `summary`.
    pub fn open(path: &Path, summary: &RecordingSummary) -> Result<Self, ReplayError> {
        Ok(Self {
            reader: open_recording(path)?,
            lateness: summary.lateness,
            limit: MAX_REORDER_BYTES,
            pending: Default::default(),
            held: 0,
            newest: 0,
            read: 0,
            records: summary.records,
            exhausted: false,
        })
    }

    fn ready(&self) -> bool {
        self.pending
            .first_key_value()
            .is_some_and(|(k, _)| self.exhausted || k.0.saturating_add(self.lateness) < self.newest)
    }
}

impl Iterator for Ordered {
    type Item = Result<(u64, Record), ReplayError>;

    fn next(&mut self) -> Option<Self::Item> {
        while !self.ready() {
            if self.exhausted {
                return None;
            }
            // The first pass's records only: the file may have grown or been damaged since.
            if self.read >= self.records {
                self.exhausted = true;
                continue;
            }
            match self.reader.next() {
                Some(Ok((offset, r))) => {
                    let k = self.read;
                    self.read += 1;
                    let Some(key) = order_key(k, &r) else {
                        continue;
                    };
                    let size = self.reader.offset() - offset;
                    self.newest = self.newest.max(r.step);
                    self.held += size;
                    if self.held > self.limit {
                        return Some(Err(setup_error(anyhow::anyhow!(
                            "the records at byte {offset} are further out of step order than a \
                             replay holds ({} MiB of records wait for earlier steps)",
                            self.limit >> 20
                        ))));
                    }
                    self.pending.insert(key, (offset, r, size));
                }
                _ => self.exhausted = true,
            }
        }
        let (_, (offset, record, size)) = self.pending.pop_first()?;
        self.held -= size;
        Some(Ok((offset, record)))
    }
}

/// The intersection a record is about (`None` for the end record).
pub fn record_intersection(body: &RecordBody) -> Option<IntersectionId> {
    match body {
        RecordBody::Detections(d) => Some(d.header.intersection),
        RecordBody::Received { intersection, .. } => Some(*intersection),
        RecordBody::Decision(d) => Some(d.intersection),
        RecordBody::End { .. } => None,
    }
}

/// Replays a recording (see the module docs). Prints decisions when asked; returns the report.
pub fn replay(options: &ReplayOptions, out: &mut dyn Write) -> Result<ReplayReport, ReplayError> {
    let started = Instant::now();
    let summary = RecordingSummary::scan(&options.path)?;
    let header = summary.header.clone();
    let setup = summary.setup.clone();
    let controller = summary.controller;
    let config = setup.episode_config(header.steps);
    if let Some(id) = options.intersection
        && !header.intersections.iter().any(|r| r.id.0 == id)
    {
        return Err(setup_error(anyhow::anyhow!(
            "--intersection {id}: the recording has intersections 0..{}",
            header.intersections.len()
        )));
    }
    let has_detections = summary.has_detections;
    let reads_y = controller.reads_measurements();
    let from = match options.from {
        ReplayFrom::Auto if setup.keyed && reads_y => ReplayFrom::Detections,
        ReplayFrom::Auto => ReplayFrom::Received,
        other => other,
    };
    if setup.keyed && reads_y && from == ReplayFrom::Received {
        return Err(setup_error(anyhow::anyhow!(
            "a keyed recording's y was measured with its pair's A, which is derived from the \
             pair's key, and a recording holds no key: replay it --from detections (a fresh \
             keyed sensor measures the recorded detections)"
        )));
    }
    let options = &ReplayOptions {
        from,
        ..options.clone()
    };
    if options.from == ReplayFrom::Detections && !has_detections {
        return Err(setup_error(anyhow::anyhow!(
            "the recording holds no detections (a {} recording): replay the received messages",
            header.source
        )));
    }
    let mut agent = agent_for_replay(&setup.agent, options.model.as_deref())?;
    if let Some(agent) = agent.as_mut() {
        agent.set_inference(setup.inference);
    }
    let mut relay = Relay::new(config.noise, config.link.clone())
        .context("recorded link configuration")
        .map_err(setup_error)?;
    let mut nodes = build_controllers(&header, &setup, &controller, &config, options)?;
    for node in nodes.iter().flatten() {
        if let Some(key) = &node.fresh_key {
            relay.add_key(node.id, key.clone());
        }
    }
    check_matrices(&mut nodes, &summary.first_y, options.from)?;

    let total_records = summary.records;
    let mut report = ReplayReport {
        source: header.source.clone(),
        controller: setup.controller.clone(),
        records: total_records,
        decisions: 0,
        equal: 0,
        first_difference: None,
        damage: summary.damage.clone(),
        clean_end: summary.clean_end,
        rejected: 0,
        undecodable: 0,
        wall_seconds: 0.0,
    };
    let pace_start = Instant::now();
    let sim_start = summary.sim_start;
    for item in Ordered::open(&options.path, &summary)? {
        let (offset, record) = item?;
        let offset = &offset;
        let record = &record;
        let Some(id) = record_intersection(&record.body) else {
            continue;
        };
        let Some(node) = nodes.get_mut(id.index()).and_then(Option::as_mut) else {
            continue;
        };
        wait_for(options.pace, pace_start, sim_start, record.sim_time.0);
        match &record.body {
            RecordBody::Detections(d) => {
                if options.from != ReplayFrom::Detections {
                    continue;
                }
                let Some(sensor) = node.sensor.as_mut() else {
                    continue;
                };
                for message in sensor.process(record.step, record.sim_time, &d.vehicles) {
                    let Ok(relayed) = relay.relay(message) else {
                        report.rejected += 1;
                        continue;
                    };
                    for delivered in &relayed.delivered {
                        if node.ctrl.on_message(delivered).is_err() {
                            report.rejected += 1;
                        }
                    }
                }
            }
            RecordBody::Received { bytes, .. } => {
                if options.from != ReplayFrom::Received {
                    continue;
                }
                match fuzzylight_proto::decode(bytes) {
                    Ok(mut message) => {
                        rewrap(node, &mut message);
                        if let (Some(key), Envelope::Plain(inner)) = (&node.fresh_key, &message) {
                            // Accepted after authentication when recorded; sealed again under
                            // the fresh pair's key, so the replay authenticates it too.
                            let mk = MessageKey::for_epoch(key, node.id, node.fresh.0);
                            message = Envelope::Sealed(auth::seal(&mk, inner, b""));
                        }
                        if node.ctrl.on_message(&message).is_err() {
                            report.rejected += 1;
                        }
                    }
                    Err(_) => report.undecodable += 1,
                }
            }
            RecordBody::Decision(d) => {
                let replayed = decide(node, d, agent.as_mut(), &mut report, options, *offset);
                report.decisions += 1;
                if options.print {
                    let _ = writeln!(
                        out,
                        "{}",
                        describe(record.step, d, replayed.as_ref(), options.compare)
                    );
                }
                if options.compare && report.first_difference.is_none() {
                    match compare(record.step, d, replayed.as_ref()) {
                        None => report.equal += 1,
                        Some(what) => {
                            report.first_difference = Some(Difference {
                                step: record.step,
                                intersection: d.intersection,
                                offset: *offset,
                                what,
                            });
                        }
                    }
                }
            }
            RecordBody::End { .. } => {}
        }
    }
    report.wall_seconds = started.elapsed().as_secs_f64();
    Ok(report)
}

/// Paces a replay: under [`Pace::Speed`], waits until `sim_time` is due, `speed` simulated
/// seconds per wall second after `started` (simulated `sim_start`).
pub fn wait_for(pace: Pace, started: Instant, sim_start: f64, sim_time: f64) {
    if let Pace::Speed(speed) = pace {
        let due = (sim_time - sim_start) / speed;
        let now = started.elapsed().as_secs_f64();
        // A damaged time (NaN, huge) must not make the replay wait forever or panic.
        if due > now
            && let Ok(wait) = Duration::try_from_secs_f64((due - now).min(3600.0))
        {
            std::thread::sleep(wait);
        }
    }
}

fn agent_for_replay(
    source: &AgentSource,
    model: Option<&Path>,
) -> Result<Option<Agent>, ReplayError> {
    let err = |e: anyhow::Error| ReplayError::Setup(e);
    match source {
        AgentSource::None => Ok(None),
        AgentSource::Untrained { seed, no_attention } => {
            if let Some(dir) = model {
                let agent = Agent::load(dir)
                    .with_context(|| format!("loading --model {}", dir.display()))
                    .map_err(err)?
                    .0;
                eprintln!(
                    "note: replaying with the model {} instead of the recorded untrained agent \
                     (seed {seed}): decisions are expected to differ",
                    dir.display()
                );
                return Ok(Some(agent));
            }
            let cfg = DdpgConfig {
                no_attention: *no_attention,
                ..DdpgConfig::default()
            };
            Ok(Some(Agent::new(cfg, *seed).map_err(|e| err(e.into()))?))
        }
        AgentSource::Checkpoint { dir, digest } => {
            let path = recorded_checkpoint(dir, digest, model)?;
            let agent = Agent::load(&path)
                .with_context(|| format!("loading the model {}", path.display()))
                .map_err(err)?
                .0;
            Ok(Some(agent))
        }
    }
}

/// The checkpoint directory a replay of a recording made with the checkpoint `dir` (of
/// [`model_digest`] `digest`) loads: `model` when given (a note when it is not the recorded
/// one: decisions are expected to differ), else `dir`, whose digest must be the recorded one.
pub fn recorded_checkpoint(
    dir: &str,
    digest: &[u8; 32],
    model: Option<&Path>,
) -> Result<PathBuf, ReplayError> {
    let err = |e: anyhow::Error| ReplayError::Setup(e);
    let (path, chosen) = match model {
        Some(m) => (m.to_owned(), true),
        None => (PathBuf::from(dir), false),
    };
    let found = model_digest(&path)
        .with_context(|| {
            if chosen {
                format!("--model {}", path.display())
            } else {
                format!(
                    "the recording was made with the model {dir}; pass --model DIR if \
                     it has moved"
                )
            }
        })
        .map_err(err)?;
    if found != *digest {
        if !chosen {
            return Err(err(anyhow::anyhow!(
                "the model in {dir} is not the one the recording was made with \
                 (digest {} recorded, {} found): pass --model with the recorded model",
                hex(&digest[..8]),
                hex(&found[..8])
            )));
        }
        eprintln!(
            "note: --model {} is not the recorded model (digest {} recorded, {} \
             found): decisions are expected to differ",
            path.display(),
            hex(&digest[..8]),
            hex(&found[..8])
        );
    }
    Ok(path)
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn build_controllers(
    header: &RecordingHeader,
    setup: &RecordedSetup,
    controller: &NamedStrategy,
    config: &EpisodeConfig,
    options: &ReplayOptions,
) -> Result<Vec<Option<Replayed>>, ReplayError> {
    let sensor_config = config.sensor_config(*controller);
    let mut nodes = Vec::new();
    for (i, rec) in header.intersections.iter().enumerate() {
        if rec.id.index() != i {
            return Err(setup_error(anyhow::anyhow!(
                "the recording's intersections are not numbered 0.. in order"
            )));
        }
        if options.intersection.is_some_and(|only| only != rec.id.0) {
            nodes.push(None);
            continue;
        }
        let name = &rec.layout.name;
        let mut ctrl = ControllerPipeline::new(
            rec.id,
            rec.layout.clone(),
            config.controller_config(controller),
        )
        .with_context(|| format!("controller of {name}"))
        .map_err(setup_error)?;
        let mut sensor = SensorPipeline::new(rec.id, rec.layout.clone(), sensor_config.clone())
            .with_context(|| format!("sensor of {name}"))
            .map_err(setup_error)?;
        // A fresh handshake: a new session of this sensor–controller pair. Its A is the
        // recorded one when the configuration is; a controller that had rotated its epoch
        // before the recording is followed by rotating as often.
        let target = rec.handshake.map_or(1, |h| h.epoch).clamp(1, 1000);
        let fresh_key = setup
            .keyed
            .then(|| fresh_key(&header.config_digest, rec.id));
        let fresh = if let Some(key) = &fresh_key {
            // A keyed pair under a fresh key: the sealed handshake, A derived from that key.
            ctrl = ctrl.with_key(key.clone());
            sensor = sensor.with_key(key.clone());
            loop {
                let request = sensor.handshake_message();
                let reply = ctrl
                    .handshake_message(&request)
                    .with_context(|| format!("fresh keyed handshake of {name}"))
                    .map_err(setup_error)?;
                sensor
                    .accept_handshake_message(&reply)
                    .with_context(|| format!("fresh keyed handshake of {name}"))
                    .map_err(setup_error)?;
                if ctrl.epoch() >= target {
                    break;
                }
            }
            let fingerprint = ctrl.matrix().map_or([0; 32], |a| a.fingerprint());
            (ctrl.epoch(), fingerprint)
        } else {
            let mut reply;
            loop {
                let request = sensor.handshake_request();
                reply = ctrl
                    .handshake(&request)
                    .with_context(|| format!("fresh handshake of {name}"))
                    .map_err(setup_error)?;
                if reply.epoch >= target {
                    break;
                }
            }
            sensor
                .accept_handshake(&reply)
                .with_context(|| format!("fresh handshake of {name}"))
                .map_err(setup_error)?;
            (reply.epoch, reply.fingerprint)
        };
        let fixed = FallbackPlan::new(config.baselines.clone(), &rec.layout);
        nodes.push(Some(Replayed {
            id: rec.id,
            ctrl,
            sensor: Some(sensor),
            fixed,
            recorded: rec.handshake.map(|h| (h.epoch, h.fingerprint)),
            fresh,
            adaptive_since: None,
            fresh_key,
        }));
    }
    Ok(nodes)
}

/// The recorded y must have been made with the A the fresh handshake regenerates; otherwise the
/// recorded values cannot be interpreted and the replay refuses to run.
fn check_matrices(
    nodes: &mut [Option<Replayed>],
    first_y: &[Option<(u32, [u8; 32])>],
    from: ReplayFrom,
) -> Result<(), ReplayError> {
    if from != ReplayFrom::Received {
        return Ok(());
    }
    // A keyed pair's y is not replayed as received (refused above); its features need no A.
    for node in nodes.iter_mut().flatten().filter(|n| n.fresh_key.is_none()) {
        let first = first_y.get(node.id.index()).copied().flatten();
        let recorded = match (node.recorded, first) {
            (Some(h), _) => h,
            (None, Some(m)) => m,
            (None, None) => continue,
        };
        if recorded.1 != node.fresh.1 {
            return Err(setup_error(anyhow::anyhow!(
                "{}: the recorded y was measured with a sensing matrix (fingerprint {}, epoch \
                 {}) that the fresh handshake does not regenerate (fingerprint {}): the \
                 recorded configuration differs from this build's",
                node.id,
                hex(&recorded.1[..8]),
                recorded.0,
                hex(&node.fresh.1[..8])
            )));
        }
        node.recorded = Some(recorded);
    }
    Ok(())
}

/// Re-sends a recorded measurement under the fresh handshake: y of the recorded epoch and
/// matrix gets the fresh epoch and fingerprint (the same A, see [`check_matrices`]); anything
/// else stays as it was, so what the recorded controller rejected is rejected again.
fn rewrap(node: &Replayed, message: &mut Envelope) {
    if let (Envelope::Plain(Message::Measurement(m)), Some((epoch, fingerprint))) =
        (message, node.recorded)
        && m.header.epoch == epoch
        && m.fingerprint == fingerprint
    {
        m.header.epoch = node.fresh.0;
        m.fingerprint = node.fresh.1;
    }
}

/// Longest gap between two decisions the between-decisions check scans (a day of steps).
const MAX_GAP: u64 = 86_400;

fn decide(
    node: &mut Replayed,
    d: &Decision,
    agent: Option<&mut Agent>,
    report: &mut ReplayReport,
    options: &ReplayOptions,
    offset: u64,
) -> Option<PhaseRequest> {
    let step = d.status.header.seq;
    let sim_time = d.status.header.sim_time;
    // Between two adaptive decisions the replayed controller must not have wanted to decide.
    if options.compare
        && report.first_difference.is_none()
        && let Some(prev) = node.adaptive_since
        && let Some(t) = (prev.saturating_add(1)..step.min(prev.saturating_add(MAX_GAP)))
            .find(|&t| node.ctrl.due(t, &d.status))
    {
        report.first_difference = Some(Difference {
            step: t,
            intersection: d.intersection,
            offset,
            what: format!(
                "the replay decides at step {t}; the recording's next decision is at step {step}"
            ),
        });
    }
    if d.fallback {
        // The node's fixed plan, as its controller runs it when sensor data stops.
        node.adaptive_since = None;
        return Some(node.fixed.request(step, &d.status));
    }
    node.adaptive_since = Some(step);
    let ctx = agent.map(|agent| DurationContext {
        agent,
        explore: None,
        learn: false,
    });
    node.ctrl.decide_with(step, sim_time, &d.status, ctx)
}

fn fmt_request(r: Option<&PhaseRequest>) -> String {
    match r {
        None => "no request".into(),
        Some(r) => match r.green {
            Some(g) => format!("phase {} green {} s", r.phase.0, g.0),
            None => format!("phase {}", r.phase.0),
        },
    }
}

/// One line of a replay's output: the replayed decision at `step` (and with `compare`, how it
/// compares with the recorded `d`).
pub fn describe(step: u64, d: &Decision, replayed: Option<&PhaseRequest>, compare: bool) -> String {
    let mut line = format!(
        "step {step:>5} #{:<3} {}{}",
        d.intersection.0,
        fmt_request(replayed),
        if d.fallback { " (fixed plan)" } else { "" }
    );
    if compare {
        match compare_requests(d.request.as_ref(), replayed) {
            true => line.push_str("  = recorded"),
            false => {
                line.push_str("  DIFFERS from recorded ");
                line.push_str(&fmt_request(d.request.as_ref()));
            }
        }
    }
    line
}

fn compare_requests(recorded: Option<&PhaseRequest>, replayed: Option<&PhaseRequest>) -> bool {
    match (recorded, replayed) {
        (None, None) => true,
        (Some(a), Some(b)) => {
            a.phase == b.phase
                && a.green.map(|g| g.0.to_bits()) == b.green.map(|g| g.0.to_bits())
                && a.header.seq == b.header.seq
                && a.header.intersection == b.header.intersection
        }
        _ => false,
    }
}

/// `None` when the replayed request equals the recorded decision's (phase, green to the bit,
/// step and intersection), else what differs, in words.
pub fn compare(step: u64, d: &Decision, replayed: Option<&PhaseRequest>) -> Option<String> {
    if compare_requests(d.request.as_ref(), replayed) {
        return None;
    }
    Some(format!(
        "at step {step} {} the recording has {}, the replay {}",
        d.intersection,
        fmt_request(d.request.as_ref()),
        fmt_request(replayed)
    ))
}

/// Exit code of a replay: 0 identical (or replayed without comparing) to the end, 1 a decision
/// differs, 3 stopped at damage (every decision before it identical).
pub fn exit_code(report: &ReplayReport) -> u8 {
    if report.first_difference.is_some() {
        1
    } else if report.damage.is_some() {
        3
    } else {
        0
    }
}

/// Prints the replay's summary (stderr) in words.
pub fn summarise(report: &ReplayReport, options: &ReplayOptions, err: &mut dyn Write) {
    let _ = writeln!(
        err,
        "replayed {} decisions of a {} recording of {} from {} records in {:.3} s \
         ({} messages rejected, {} undecodable)",
        report.decisions,
        report.source,
        report.controller,
        report.records,
        report.wall_seconds,
        report.rejected,
        report.undecodable
    );
    if let Some(d) = &report.damage {
        let _ = writeln!(
            err,
            "replay stopped early: {d}; every record before byte {} was replayed",
            d.offset()
        );
    } else if !report.clean_end {
        let _ = writeln!(
            err,
            "note: the recording has no end record (its recorder stopped before finishing); \
             every record in it was replayed"
        );
    }
    if options.compare {
        match &report.first_difference {
            None => {
                let _ = writeln!(
                    err,
                    "identical: all {} decisions equal the recorded ones",
                    report.equal
                );
            }
            Some(diff) => {
                let _ = writeln!(
                    err,
                    "DIFFERS: first difference {} (recorded decision at byte {}); {} decisions \
                     equal before it",
                    diff.what, diff.offset, report.equal
                );
            }
        }
    }
}
