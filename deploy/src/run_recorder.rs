//! `fuzzylight run --record FILE`: a recorder in the launcher process. It joins the
//! deployment's zenoh network as a client of the world's router and subscribes to what the
//! controllers subscribe to — y and features as the channel delivers them (after noise, loss,
//! reordering), the signal statuses — plus the detections the world publishes for remote
//! detector sources and the controllers' lockstep answers, which carry each decision. A
//! decision is recorded once per intersection and step, with the status of that step. The
//! file's header (the layouts and the configuration the nodes run with) is the launcher's to
//! write: it knows what it launched.
//!
//! A keyed run's streams are sealed: the recorder holds the pairs' keys (in memory, from the
//! run's key directory) and records what opens with them, opened — what the controllers
//! accepted after authentication. The file holds no key; a replay runs its fresh pairs under
//! fresh keys ([`fuzzylight_harness::recording::fresh_key`]).
//!
//! Records are written in arrival order; the replay groups them by step (a lockstep controller
//! decides at step s on the newest message of step ≤ s, and the world does not run step s + 1
//! before every answer for s is in), so the recording replays to the same decisions. In
//! real-time mode the recorder sees the same streams, but when exactly a controller's timer
//! fired relative to a message's arrival is not visible from outside, so such a replay is
//! approximate.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use fuzzylight_harness::recording::RecordWriter;
use fuzzylight_proto::auth::{self, MessageKey};
use fuzzylight_proto::lockstep::{self, Coordination};
use fuzzylight_proto::recording::{Decision, ReceivedStream, RecordBody, RecordingHeader};
use fuzzylight_proto::topics::{Stream, Topics};
use fuzzylight_proto::{Envelope, IntersectionId, Key, Message, Seconds, SignalStatus};
use fuzzylight_runtime::ZenohConfig;
use zenoh::Wait;

/// Samples the recorder's queue holds at most between zenoh's callbacks and the writer.
const RECORDER_QUEUE: usize = 4096;

enum Sample {
    Intersection(IntersectionId, Stream, Vec<u8>),
    Ack(Vec<u8>),
    Stop,
}

/// A running recorder.
pub struct RunRecorder {
    tx: mpsc::SyncSender<Sample>,
    writer: Option<JoinHandle<Result<u64>>>,
    session: zenoh::Session,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    path: PathBuf,
    requests: Arc<AtomicU64>,
    last_sample: Arc<AtomicU64>,
    started: Instant,
}

impl RunRecorder {
    /// Connects to the router as `client` says, creates the file with `header`, and
    /// subscribes; returns once the subscriptions are declared.
    ///
    /// `keys` (a keyed run): the pairs' pre-shared keys, held in memory only. The recorder
    /// opens each sealed message with the key the controller opens it with (the epoch's key
    /// for y and features, the world's for statuses and detections, the command key for the
    /// decisions in the answers) and records what opens, as plain messages: what the
    /// controllers accepted after authentication. What does not open is not recorded.
    pub fn start(
        path: &Path,
        client: ZenohConfig,
        scope: &str,
        header: &RecordingHeader,
        keys: BTreeMap<IntersectionId, Key>,
    ) -> Result<Self> {
        let topics = Topics::new(scope).context("recorder scope")?;
        let writer = RecordWriter::create(path, header)?;
        let config = client.to_zenoh().context("recorder's zenoh config")?;
        let session = zenoh::open(config)
            .wait()
            .map_err(anyhow::Error::from_boxed)
            .context("recorder: opening a zenoh session to the world's router")?;
        // Bounded, as zenoh's own subscriber queues are: when the writer falls behind, the
        // callbacks wait (zenoh then holds what follows in its bounded link buffers).
        let (tx, rx) = mpsc::sync_channel(RECORDER_QUEUE);
        let requests = Arc::new(AtomicU64::new(0));
        let last_sample = Arc::new(AtomicU64::new(0));
        let started = Instant::now();
        let mut subscribers = Vec::new();
        for stream in [
            Stream::Detections,
            Stream::Y,
            Stream::Features,
            Stream::Status,
        ] {
            let tx = tx.clone();
            let topics2 = topics.clone();
            let sub = session
                .declare_subscriber(topics.every_intersection(stream))
                .callback(move |sample| {
                    if let Some((id, s)) = topics2.parse_intersection(sample.key_expr().as_str()) {
                        let _ = tx.send(Sample::Intersection(
                            id,
                            s,
                            sample.payload().to_bytes().into_owned(),
                        ));
                    }
                })
                .wait()
                .map_err(anyhow::Error::from_boxed)
                .context("recorder: subscribing")?;
            subscribers.push(sub);
        }
        let ack_tx = tx.clone();
        subscribers.push(
            session
                .declare_subscriber(topics.every_intersection(Stream::Ack))
                .callback(move |sample| {
                    let _ = ack_tx.send(Sample::Ack(sample.payload().to_bytes().into_owned()));
                })
                .wait()
                .map_err(anyhow::Error::from_boxed)
                .context("recorder: subscribing")?,
        );
        let (req, last) = (requests.clone(), last_sample.clone());
        let handle = std::thread::Builder::new()
            .name("recorder".into())
            .spawn(move || write_loop(writer, rx, req, last, started, keys))
            .context("starting the recorder thread")?;
        Ok(Self {
            tx,
            writer: Some(handle),
            session,
            _subscribers: subscribers,
            path: path.to_owned(),
            requests,
            last_sample,
            started,
        })
    }

    /// Stops recording once it holds `requests` phase requests (the world's count of applied
    /// decisions: the last answers reach the world and the recorder by separate routes) and no
    /// sample has come for 100 ms, or after `timeout`; closes the session, writes what is queued
    /// and the end record. Returns the records written.
    pub fn finish(mut self, requests: u64, timeout: Duration) -> Result<u64> {
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            let idle_ms = (self.started.elapsed().as_millis() as u64)
                .saturating_sub(self.last_sample.load(Ordering::Relaxed));
            if self.requests.load(Ordering::Relaxed) >= requests && idle_ms >= 100 {
                break;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        if self.requests.load(Ordering::Relaxed) < requests {
            tracing::warn!(
                recorded = self.requests.load(Ordering::Relaxed),
                applied = requests,
                "recorder: some decisions the world applied did not reach the recorder in time"
            );
        }
        self._subscribers.clear();
        let _ = self.session.close().wait();
        let _ = self.tx.send(Sample::Stop);
        let handle = self.writer.take().context("recorder already finished")?;
        handle
            .join()
            .map_err(|_| anyhow::anyhow!("the recorder thread panicked"))?
            .with_context(|| format!("recording to {}", self.path.display()))
    }
}

struct State {
    writer: RecordWriter,
    /// Status of each intersection per step, until its decision is recorded.
    statuses: BTreeMap<(u32, u64), SignalStatus>,
    /// Answers that came before their status.
    waiting: BTreeMap<(u32, u64), fuzzylight_proto::lockstep::ControllerAck>,
    /// Newest step seen per intersection (for messages that do not decode).
    newest: BTreeMap<u32, (u64, Seconds)>,
    /// Steps already decided per intersection (the world may send a step again).
    decided: BTreeMap<u32, u64>,
    /// Phase requests recorded.
    requests: Arc<AtomicU64>,
    /// The pairs' keys of a keyed run (never written).
    keys: BTreeMap<IntersectionId, Key>,
    /// Sealed messages that did not open (not recorded).
    unopened: u64,
}

impl State {
    /// What a controller of `id` accepts of `envelope`: a plain message of an unkeyed pair,
    /// the opened message of a keyed one (`key` picks the message key from the pair's key and
    /// the sealed epoch); `None` for what it would refuse.
    fn accepted(
        &mut self,
        id: IntersectionId,
        envelope: Envelope,
        key: impl Fn(&Key, u32) -> MessageKey,
    ) -> Option<Message> {
        match (self.keys.get(&id), envelope) {
            (None, Envelope::Plain(m)) => Some(m),
            (Some(k), Envelope::Sealed(sealed)) if sealed.intersection == id => {
                match auth::open(&key(k, sealed.epoch), &sealed, b"") {
                    Ok(m) => Some(m),
                    Err(_) => {
                        self.unopened += 1;
                        None
                    }
                }
            }
            _ => {
                self.unopened += 1;
                None
            }
        }
    }

    fn at(&self, id: IntersectionId) -> (u64, Seconds) {
        self.newest.get(&id.0).copied().unwrap_or((0, Seconds(0.0)))
    }

    fn seen(&mut self, id: IntersectionId, step: u64, t: Seconds) {
        let e = self.newest.entry(id.0).or_insert((step, t));
        if step > e.0 {
            *e = (step, t);
        }
    }

    fn decision(&mut self, mut ack: fuzzylight_proto::lockstep::ControllerAck) -> Result<()> {
        let id = ack.intersection;
        if let Some(sealed) = ack.command.take() {
            // A keyed pair's decision travels sealed with its command key.
            match self.accepted(id, Envelope::Sealed(sealed), |k, _| {
                MessageKey::commands(k, id)
            }) {
                Some(Message::PhaseRequest(r)) => ack.request = Some(r),
                _ => return Ok(()),
            }
        }
        if self.decided.get(&id.0).is_some_and(|&d| d >= ack.step) {
            return Ok(());
        }
        let Some(status) = self.statuses.remove(&(id.0, ack.step)) else {
            self.waiting.insert((id.0, ack.step), ack);
            return Ok(());
        };
        self.decided.insert(id.0, ack.step);
        self.statuses.retain(|&(i, s), _| i != id.0 || s > ack.step);
        let sim_time = status.header.sim_time;
        if ack.request.is_some() {
            self.requests.fetch_add(1, Ordering::Relaxed);
        }
        self.writer.append(
            ack.step,
            sim_time,
            RecordBody::Decision(Decision {
                intersection: id,
                status,
                request: ack.request,
                fallback: ack.fallback,
            }),
        )
    }

    fn on(&mut self, sample: Sample) -> Result<()> {
        match sample {
            Sample::Intersection(id, stream, bytes) => {
                let keyed = self.keys.contains_key(&id);
                let decoded = fuzzylight_proto::decode(&bytes);
                // A keyed pair's messages, opened as its controller (or sensor) opens them.
                let opened = match decoded {
                    Ok(envelope) if keyed => {
                        let world = |k: &Key, _| MessageKey::world(k, id);
                        let epoch = |k: &Key, e| MessageKey::for_epoch(k, id, e);
                        let message = match stream {
                            Stream::Status | Stream::Detections => {
                                self.accepted(id, envelope, world)
                            }
                            _ => self.accepted(id, envelope, epoch),
                        };
                        match message {
                            Some(m) => Ok(Envelope::Plain(m)),
                            None => return Ok(()),
                        }
                    }
                    other => other,
                };
                let (decoded, bytes) = match (&opened, keyed) {
                    (Ok(envelope), true) => (opened.clone(), fuzzylight_proto::encode(envelope)),
                    _ => (opened, bytes),
                };
                match stream {
                    Stream::Status => {
                        if let Ok(Envelope::Plain(Message::SignalStatus(s))) = decoded {
                            let (step, t) = (s.header.seq, s.header.sim_time);
                            self.seen(id, step, t);
                            self.statuses.entry((id.0, step)).or_insert(s);
                            if let Some(ack) = self.waiting.remove(&(id.0, step)) {
                                self.decision(ack)?;
                            }
                        }
                        Ok(())
                    }
                    Stream::Detections => match decoded {
                        Ok(Envelope::Plain(Message::Detections(d))) => {
                            let (step, t) = (d.header.seq, d.header.sim_time);
                            self.writer.append(step, t, RecordBody::Detections(d))
                        }
                        _ => Ok(()),
                    },
                    Stream::Y | Stream::Features => {
                        let (step, t) = match &decoded {
                            Ok(Envelope::Plain(Message::Measurement(m))) => {
                                (m.header.seq, m.header.sim_time)
                            }
                            Ok(Envelope::Plain(Message::Features(f))) => {
                                (f.header.seq, f.header.sim_time)
                            }
                            _ => self.at(id),
                        };
                        let stream = if stream == Stream::Y {
                            ReceivedStream::Y
                        } else {
                            ReceivedStream::Features
                        };
                        self.writer.append(
                            step,
                            t,
                            RecordBody::Received {
                                intersection: id,
                                stream,
                                bytes,
                            },
                        )
                    }
                    _ => Ok(()),
                }
            }
            Sample::Ack(bytes) => match lockstep::decode(&bytes) {
                Ok(Coordination::Ack(ack)) if !self.keys.contains_key(&ack.intersection) => {
                    self.decision(ack)
                }
                // A keyed pair's answer is sealed whole: recorded when it opens.
                Ok(Coordination::SealedAck(sealed)) => {
                    let id = sealed.intersection;
                    match self
                        .keys
                        .get(&id)
                        .map(|k| sealed.open(&MessageKey::answers(k, id)))
                    {
                        Some(Ok(ack)) => self.decision(ack),
                        _ => {
                            self.unopened += 1;
                            Ok(())
                        }
                    }
                }
                Ok(Coordination::Ack(_)) => {
                    self.unopened += 1;
                    Ok(())
                }
                _ => Ok(()),
            },
            Sample::Stop => Ok(()),
        }
    }
}

fn write_loop(
    writer: RecordWriter,
    rx: mpsc::Receiver<Sample>,
    requests: Arc<AtomicU64>,
    last_sample: Arc<AtomicU64>,
    started: Instant,
    keys: BTreeMap<IntersectionId, Key>,
) -> Result<u64> {
    let mut state = State {
        writer,
        statuses: BTreeMap::new(),
        waiting: BTreeMap::new(),
        newest: BTreeMap::new(),
        decided: BTreeMap::new(),
        requests,
        keys,
        unopened: 0,
    };
    while let Ok(sample) = rx.recv() {
        if matches!(sample, Sample::Stop) {
            break;
        }
        last_sample.store(started.elapsed().as_millis() as u64, Ordering::Relaxed);
        state.on(sample)?;
    }
    if state.unopened > 0 {
        tracing::info!(
            messages = state.unopened,
            "recorder: sealed messages that did not authenticate were not recorded"
        );
    }
    if !state.waiting.is_empty() {
        tracing::warn!(
            answers = state.waiting.len(),
            "recorder: answers without their status at the end were not recorded"
        );
    }
    state.writer.finish()
}
