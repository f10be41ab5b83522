//! The sensor-node process (with the `node` feature): for each of its intersections it fetches
//! the layout, handshakes with the controller (retrying until the controller is up, and again
//! whenever the controller comes back, which opens a new epoch), reads detections from the
//! detector feed (iceoryx2 on this host, or zenoh from a remote source), runs the
//! [`SensorPipeline`] and publishes what it produces.
//!
//! The same detections (same sequence number) give the same messages again: a retransmitted
//! lockstep step is answered from a cache without running the pipeline twice.

use std::ffi::OsString;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use fuzzylight_proto::topics::{Role, Stream, Topics};
use fuzzylight_proto::{Detections, Envelope, IntersectionId, Key, Message, StreamKind};
use fuzzylight_runtime::cli::{Flags, NodeCli};
use fuzzylight_runtime::config::Override;
use fuzzylight_runtime::detector::DetectorReader;
use fuzzylight_runtime::metrics;
use fuzzylight_runtime::ports::{self, Urgency};
use fuzzylight_runtime::presence::announce;
use fuzzylight_runtime::query::ask_until;
use fuzzylight_runtime::serve::{Site, check_intersections, serve_each};
use fuzzylight_runtime::{CommonArgs, RateLimited, Shutdown, ZenohConfig, ZenohMode};
use serde::{Deserialize, Serialize};
use tokio::sync::mpsc;
use tracing::{debug, info, warn};

use crate::pipeline::{SensorConfig, SensorPipeline};

/// Where detections come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DetectorSource {
    /// The iceoryx2 feed on this host.
    Iceoryx2,
    /// `…/i/<id>/detections` on zenoh (a source on another host).
    Zenoh,
}

/// Handshake timing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HandshakeTiming {
    /// Each attempt waits this long for an answer, ms.
    pub retry_ms: u64,
    /// Give up after this long, ms.
    pub timeout_ms: u64,
}

impl Default for HandshakeTiming {
    fn default() -> Self {
        Self {
            retry_ms: 500,
            timeout_ms: 60_000,
        }
    }
}

/// The sensor node's configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorNodeConfig {
    /// Deployment scope.
    pub scope: String,
    /// The intersections this process serves.
    pub intersections: Vec<u32>,
    /// Where detections come from.
    pub source: DetectorSource,
    /// Publish to the channel (`…/y-raw`, `…/features-raw`) rather than straight to the
    /// controller (`…/y`, `…/features`).
    pub via_channel: bool,
    /// Handshake and layout-query timing.
    pub handshake: HandshakeTiming,
    /// The pipeline (sparse matrix, features, streams, nonce seed).
    pub sensor: SensorConfig,
    /// Directory of the intersections' pre-shared keys (`<id>.key`, mode 600); the variable
    /// `FUZZYLIGHT_KEY_<id>` takes precedence. Neither: an unkeyed lab setup.
    pub key_dir: Option<std::path::PathBuf>,
    /// zenoh session (default: a client of `tcp/127.0.0.1:7447`).
    pub zenoh: ZenohConfig,
    /// `/metrics`, `/healthz` and `/readyz` (`listen` unset: off).
    pub metrics: fuzzylight_runtime::http::MetricsConfig,
    /// Where the iceoryx2 detector feeds live (the world's `detector` must say the same).
    pub detector: fuzzylight_runtime::detector::DetectorConfig,
}

impl Default for SensorNodeConfig {
    fn default() -> Self {
        Self {
            scope: "default".into(),
            intersections: vec![0],
            source: DetectorSource::Iceoryx2,
            via_channel: true,
            handshake: HandshakeTiming::default(),
            sensor: SensorConfig::default(),
            key_dir: None,
            zenoh: ZenohConfig::loopback(ZenohMode::Client, 7447),
            metrics: Default::default(),
            detector: Default::default(),
        }
    }
}

impl SensorNodeConfig {
    /// Checks what the types cannot.
    pub fn validate(&self) -> Result<()> {
        self.zenoh.check().context("zenoh")?;
        Topics::new(&self.scope).context("scope")?;
        check_intersections(&self.intersections, "a sensor node")?;
        self.sensor.sparse.cells().context("sensor.sparse")?;
        self.detector.validate().map_err(anyhow::Error::msg)?;
        Ok(())
    }
}

/// `sensor-node`.
#[derive(Debug, clap::Parser)]
#[command(
    name = "sensor-node",
    version,
    about = "Per intersection: detections to y = A X and the baselines' features"
)]
pub struct Cli {
    /// Shared node flags.
    #[command(flatten)]
    pub common: CommonArgs,
    /// Intersections served, comma-separated (e.g. `0,1`).
    #[arg(long, value_delimiter = ',')]
    pub intersections: Vec<u32>,
}

/// The environment prefix of this node's settings.
pub const ENV_PREFIX: &str = "FUZZYLIGHT_SENSOR";

impl NodeCli for Cli {
    fn common(&self) -> &CommonArgs {
        &self.common
    }

    fn flags(&self) -> Vec<Override> {
        Flags::default()
            .ids("intersections", &self.intersections, "--intersections")
            .build()
    }
}

fuzzylight_runtime::impl_node_config!(SensorNodeConfig, ENV_PREFIX);

/// The whole binary: serves each configured intersection until shutdown.
pub fn main_entry(args: impl IntoIterator<Item = OsString>) -> ExitCode {
    fuzzylight_runtime::cli::node_main::<Cli, SensorNodeConfig, _, _>(
        args,
        |session, config, shutdown| {
            let (scope, ids) = (config.scope.clone(), config.intersections.clone());
            async move { serve_each(session, shutdown, "sensor", (&scope, ids), config, serve).await }
        },
    )
}

async fn handshake(
    session: &zenoh::Session,
    topics: &Topics,
    pipeline: &mut SensorPipeline,
    timing: &HandshakeTiming,
    shutdown: &Shutdown,
) -> Result<u32> {
    let id = pipeline.id();
    let request = pipeline.handshake_message();
    let key = topics.intersection(id, Stream::Handshake);
    let payload = fuzzylight_proto::encode(&request);
    let epoch = ask_until(
        session,
        &key,
        Some(payload),
        Duration::from_millis(timing.retry_ms),
        Duration::from_millis(timing.timeout_ms),
        shutdown,
        |bytes| match fuzzylight_proto::decode(bytes) {
            Ok(reply) => {
                pipeline
                    .accept_handshake_message(&reply)
                    .map_err(|e| e.to_string())?;
                pipeline
                    .epoch()
                    .ok_or_else(|| "no epoch after the handshake".to_owned())
            }
            Err(e) => Err(e.to_string()),
        },
    )
    .await?;
    info!(epoch, "handshake done");
    Ok(epoch)
}

/// Starts the detector source of `id`: frames arrive on the returned channel.
/// Encoded pipeline outputs of one step: (is a measurement, bytes).
type Encoded = Vec<(bool, Vec<u8>)>;

/// The zenoh detector feed of one intersection: decodes what arrives and, when the
/// intersection is keyed, takes only the world's sealed detections (a retransmitted step
/// passes, so its outputs go out again; a replayed older one does not). What is refused is
/// counted by reason and logged at WARN, rate-limited.
pub struct DetectionInlet {
    id: IntersectionId,
    gate: Option<fuzzylight_proto::Gate>,
    bad: RateLimited,
    /// Frames refused so far, by reason ([`DetectionInlet::REASONS`]).
    pub refused: std::collections::BTreeMap<&'static str, u64>,
}

impl DetectionInlet {
    /// The reasons a frame is refused for.
    pub const REASONS: [&'static str; 7] = [
        "undecodable",
        "unauthenticated",
        "bad_tag",
        "replayed",
        "stale",
        "wrong_intersection",
        "unexpected_kind",
    ];

    /// The inlet of `id`, keyed or not.
    pub fn new(id: IntersectionId, key: Option<Key>) -> Self {
        Self {
            id,
            gate: key.map(|k| fuzzylight_proto::Gate::world(&k, id)),
            bad: RateLimited::default(),
            refused: Default::default(),
        }
    }

    /// Frames refused so far, all reasons.
    pub fn refused_total(&self) -> u64 {
        self.refused.values().sum()
    }

    /// The detections in `bytes`, or `None` (refused, counted and logged).
    pub fn take(&mut self, bytes: &[u8]) -> Option<Detections> {
        match self.check(bytes) {
            Ok(d) => Some(d),
            Err((reason, why)) => {
                *self.refused.entry(reason).or_insert(0) += 1;
                if let Some(n) = self.bad.hit() {
                    warn!(
                        occurrences = n,
                        reason,
                        refused = self.refused_total(),
                        "detections refused: {why}"
                    );
                }
                None
            }
        }
    }

    fn check(&mut self, bytes: &[u8]) -> std::result::Result<Detections, (&'static str, String)> {
        use fuzzylight_proto::AuthError;
        let message =
            fuzzylight_proto::decode(bytes).map_err(|e| ("undecodable", e.to_string()))?;
        let message = match (&mut self.gate, message) {
            (None, Envelope::Sealed(_)) => {
                return Err((
                    "unauthenticated",
                    "a sealed frame to an unkeyed sensor".into(),
                ));
            }
            (None, Envelope::Plain(message)) => message,
            (Some(gate), message) => {
                let reason = |e: &AuthError| match e {
                    AuthError::Unauthenticated => "unauthenticated",
                    AuthError::Replayed(_) => "replayed",
                    AuthError::TooOld { .. } => "stale",
                    AuthError::WrongKey { found_id, .. } if *found_id != self.id => {
                        "wrong_intersection"
                    }
                    AuthError::Mismatch => "unexpected_kind",
                    AuthError::WrongKey { .. } | AuthError::BadTag | AuthError::Body(_) => {
                        "bad_tag"
                    }
                };
                gate.admit(&message)
                    .map_err(|e| (reason(&e), e.to_string()))?
                    .message()
                    .clone()
            }
        };
        match message {
            Message::Detections(d) if d.header.intersection == self.id => Ok(d),
            Message::Detections(d) => Err((
                "wrong_intersection",
                format!(
                    "detections of {} on the key of {}",
                    d.header.intersection, self.id
                ),
            )),
            _ => Err(("unexpected_kind", "not detections".into())),
        }
    }
}

async fn detector_source(
    session: &zenoh::Session,
    topics: &Topics,
    config: &SensorNodeConfig,
    id: IntersectionId,
    key: Option<Key>,
    shutdown: &Shutdown,
) -> Result<(
    mpsc::Receiver<Detections>,
    Option<zenoh::pubsub::Subscriber<()>>,
)> {
    let (tx, rx) = mpsc::channel(64);
    match config.source {
        DetectorSource::Iceoryx2 => {
            let name = topics.detector_service(id);
            let detector = config.detector.clone();
            let (ready_tx, ready_rx) = tokio::sync::oneshot::channel();
            let stop = Arc::new(AtomicBool::new(false));
            let stop_thread = stop.clone();
            let shutdown_watch = shutdown.clone();
            tokio::spawn(async move {
                shutdown_watch.wait().await;
                stop.store(true, Ordering::Relaxed);
            });
            std::thread::Builder::new()
                .name(format!("detector-{}", id.0))
                .spawn(move || {
                    let reader = match DetectorReader::open(&name, &detector) {
                        Ok(r) => {
                            let _ = ready_tx.send(Ok(()));
                            r
                        }
                        Err(e) => {
                            let _ = ready_tx.send(Err(e));
                            return;
                        }
                    };
                    let mut failures = RateLimited::default();
                    while !stop_thread.load(Ordering::Relaxed) {
                        match reader.wait(Duration::from_millis(100)) {
                            Ok(frames) => {
                                for f in frames {
                                    if tx.blocking_send(f).is_err() {
                                        return;
                                    }
                                }
                            }
                            Err(e) => {
                                if let Some(n) = failures.hit() {
                                    warn!(occurrences = n, "detector feed: {e}");
                                }
                                reader.cleanup_dead_nodes();
                                std::thread::sleep(Duration::from_millis(100));
                            }
                        }
                    }
                })
                .context("starting the detector thread")?;
            ready_rx.await.context("the detector thread ended")??;
            Ok((rx, None))
        }
        DetectorSource::Zenoh => {
            let inlet = std::sync::Mutex::new(DetectionInlet::new(id, key));
            let sub = session
                .declare_subscriber(topics.intersection(id, Stream::Detections))
                .callback(move |sample| {
                    let Ok(mut inlet) = inlet.lock() else { return };
                    if let Some(d) = inlet.take(&sample.payload().to_bytes()) {
                        let _ = tx.try_send(d);
                    }
                })
                .await
                .map_err(anyhow::Error::from_boxed)?;
            Ok((rx, Some(sub)))
        }
    }
}

async fn serve(site: Site, config: SensorNodeConfig) -> Result<()> {
    let layout = site
        .fetch_layout(config.handshake.retry_ms, config.handshake.timeout_ms)
        .await?;
    let Site {
        session,
        topics,
        id,
        presence,
        gate,
        shutdown,
    } = site;
    let mut pipeline = SensorPipeline::new(id, layout.layout, config.sensor.clone())?;
    let key = fuzzylight_runtime::keys::load_key(config.key_dir.as_deref(), id)?;
    if let Some(key) = &key {
        info!("keyed: sealed handshake and data");
        pipeline = pipeline.with_key(key.clone());
    }
    handshake(
        &session,
        &topics,
        &mut pipeline,
        &config.handshake,
        &shutdown,
    )
    .await?;
    let (features_key, y_key) = if config.via_channel {
        (Stream::FeaturesRaw, Stream::YRaw)
    } else {
        (Stream::Features, Stream::Y)
    };
    let on = |stream| topics.intersection(id, stream);
    let features_pub = ports::publisher(&session, on(features_key), Urgency::Data).await?;
    let y_pub = ports::publisher(&session, on(y_key), Urgency::Data).await?;
    let (mut frames, _zenoh_source) =
        detector_source(&session, &topics, &config, id, key, &shutdown).await?;
    let _token = announce(&session, &topics, Role::Sensor, id.0)
        .await
        .map_err(anyhow::Error::from_boxed)?;
    info!(source = ?config.source, via_channel = config.via_channel, "sensor ready");
    exported()
        .handshakes
        .get_or_create(&metrics::of(id.0))
        .inc();
    export(&pipeline);
    gate.arrive();
    let mut controller = presence.subscribe();
    // The controller just answered the handshake, so it is up, whether or not its liveliness
    // token has reached us yet: only a return after it was seen gone opens a new epoch.
    let mut controller_token = ControllerPresence::default();
    // The last step's encoded outputs: (is y, bytes), sent again if the step comes again.
    let mut cache: Option<(u64, Encoded)> = None;
    loop {
        tokio::select! {
            frame = frames.recv() => {
                let Some(frame) = frame else { bail!("the detector source ended") };
                if frame.header.intersection != id {
                    continue;
                }
                let seq = frame.header.seq;
                let outputs = match &cache {
                    Some((s, out)) if *s == seq => out.clone(),
                    _ => {
                        let messages = pipeline.process(seq, frame.header.sim_time, &frame.vehicles);
                        let out: Encoded = messages
                            .iter()
                            .map(|m| (m.stream() == StreamKind::Measurement, fuzzylight_proto::encode(m)))
                            .collect();
                        cache = Some((seq, out.clone()));
                        out
                    }
                };
                for (is_y, bytes) in outputs {
                    let publisher = if is_y { &y_pub } else { &features_pub };
                    publisher.put(bytes).await.map_err(anyhow::Error::from_boxed)?;
                    let stream = if is_y { "y" } else { "features" };
                    exported().published.get_or_create(&metrics::of_with(id.0, "stream", stream)).inc();
                }
                export(&pipeline);
                debug!(seq, "published");
            }
            changed = controller.changed() => {
                if changed.is_err() {
                    bail!("presence tracking ended");
                }
                if controller_token.update(presence.contains(Role::Controller, id.0)) {
                    // A controller that (re)appears has a fresh state: open a new epoch with it.
                    info!("controller (re)appeared: new handshake");
                    handshake(&session, &topics, &mut pipeline, &config.handshake, &shutdown).await?;
                    cache = None;
                    exported().handshakes.get_or_create(&metrics::of(id.0)).inc();
                    export(&pipeline);
                }
            }
            _ = shutdown.wait() => return Ok(()),
        }
    }
}

/// The sensor's `/metrics` families (names in the operator's guide).
struct Metrics {
    observations: metrics::Counters,
    published: metrics::Counters,
    detections_counted: metrics::Counters,
    detections_rejected: metrics::Counters,
    without_matrix: metrics::Counters,
    handshakes: metrics::Counters,
    epoch: metrics::Gauges,
}

fn exported() -> &'static Metrics {
    static METRICS: std::sync::OnceLock<Metrics> = std::sync::OnceLock::new();
    METRICS.get_or_init(|| Metrics {
        observations: metrics::counters(
            "fuzzylight_sensor_observations",
            "Detection frames measured.",
        ),
        published: metrics::counters(
            "fuzzylight_sensor_published",
            "Messages published, by stream (y, features).",
        ),
        detections_counted: metrics::counters(
            "fuzzylight_sensor_detections_counted",
            "Waiting vehicles counted into X.",
        ),
        detections_rejected: metrics::counters(
            "fuzzylight_sensor_detections_rejected",
            "Detections skipped as unusable (unknown lane, out of range, non-finite).",
        ),
        without_matrix: metrics::counters(
            "fuzzylight_sensor_measurements_without_matrix",
            "Measurements not sent because no handshake had completed.",
        ),
        handshakes: metrics::counters(
            "fuzzylight_sensor_handshakes",
            "Handshakes completed with the controller.",
        ),
        epoch: metrics::gauges(
            "fuzzylight_sensor_handshake_epoch",
            "The current handshake epoch (-1 before the first).",
        ),
    })
}

fn export(p: &SensorPipeline) {
    let m = exported();
    let labels = metrics::of(p.id().0);
    let s = p.stats();
    metrics::raise_to(&m.observations.get_or_create(&labels), s.observations);
    metrics::raise_to(&m.detections_counted.get_or_create(&labels), s.counted);
    metrics::raise_to(&m.detections_rejected.get_or_create(&labels), s.rejected);
    metrics::raise_to(
        &m.without_matrix.get_or_create(&labels),
        s.measurements_without_matrix + s.unsealed_dropped,
    );
    m.epoch
        .get_or_create(&labels)
        .set(p.epoch().map_or(-1, i64::from));
}

/// What the sensor knows of its controller's liveliness token after the first handshake. The
/// controller answered that handshake, so it is up; its token may reach this node later than
/// other nodes' tokens (a presence change that does not show it yet is not a departure). Only a
/// token that was seen, then gone, then back means a controller with a fresh state, which needs
/// a new handshake; a token seen late must not rotate the epoch (A would differ from the
/// in-process run's, and the run with it).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ControllerPresence {
    seen: bool,
    gone: bool,
}

impl ControllerPresence {
    /// Takes the token's presence now; true when the controller came back after it was seen
    /// gone (handshake again).
    pub fn update(&mut self, present: bool) -> bool {
        if present {
            let returned = self.gone;
            self.seen = true;
            self.gone = false;
            returned
        } else {
            self.gone |= self.seen;
            false
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use fuzzylight_proto::auth::{MessageKey, seal};
    use fuzzylight_proto::{Detection, Header, LaneIndex, Seconds, encode, encode_plain};

    #[test]
    fn a_controller_token_seen_late_is_no_return_but_one_seen_gone_and_back_is() {
        let mut c = ControllerPresence::default();
        // Other nodes' tokens arrive first: the controller's is not there yet, then it is.
        assert!(!c.update(false));
        assert!(!c.update(false));
        assert!(
            !c.update(true),
            "a token seen late must not open a new epoch"
        );
        assert!(!c.update(true));
        // Gone, then back: a controller with a fresh state.
        assert!(!c.update(false));
        assert!(!c.update(false));
        assert!(c.update(true));
        assert!(!c.update(true), "once per return");
    }

    fn detections(id: u32, seq: u64) -> Message {
        Message::Detections(Detections {
            header: Header {
                intersection: IntersectionId(id),
                seq,
                sim_time: Seconds(seq as f64),
                epoch: 0,
            },
            vehicles: vec![Detection {
                lane: LaneIndex(1),
                to_stop_line: 42.0,
                speed: 5.5,
            }],
        })
    }

    #[test]
    fn a_keyed_inlet_takes_only_the_worlds_sealed_detections() {
        let key = Key::from_bytes([5; 32]);
        let id = IntersectionId(2);
        let world = MessageKey::world(&key, id);
        let sealed = |m: &Message| encode(&Envelope::Sealed(seal(&world, m, b"")));
        let mut inlet = DetectionInlet::new(id, Some(key.clone()));
        // Plain, forged, garbage and another intersection's frames are refused and counted.
        assert!(inlet.take(&encode_plain(&detections(2, 1))).is_none());
        let forged = seal(
            &MessageKey::world(&Key::from_bytes([6; 32]), id),
            &detections(2, 1),
            b"",
        );
        assert!(inlet.take(&encode(&Envelope::Sealed(forged))).is_none());
        assert!(inlet.take(&[0xff, 0x00, 0x13]).is_none());
        assert!(inlet.take(&encode_plain(&detections(3, 1))).is_none());
        assert_eq!(inlet.refused_total(), 4);
        assert_eq!(
            inlet.refused.get("unauthenticated"),
            Some(&2),
            "{:?}",
            inlet.refused
        );
        assert_eq!(inlet.refused.get("bad_tag"), Some(&1));
        assert_eq!(inlet.refused.get("undecodable"), Some(&1));
        // The genuine frame passes, and again as a retransmission (its outputs go out again).
        let one = sealed(&detections(2, 1));
        assert_eq!(inlet.take(&one).map(|d| d.header.seq), Some(1));
        assert_eq!(inlet.take(&one).map(|d| d.header.seq), Some(1));
        assert!(inlet.take(&sealed(&detections(2, 2))).is_some());
        // An older step replayed is refused.
        assert!(inlet.take(&one).is_none());
        assert_eq!(inlet.refused.get("replayed"), Some(&1));
        assert_eq!(inlet.refused_total(), 5);
        assert!(
            inlet
                .refused
                .keys()
                .all(|r| DetectionInlet::REASONS.contains(r))
        );
    }

    #[test]
    fn an_unkeyed_inlet_takes_plain_detections_of_its_intersection() {
        let mut inlet = DetectionInlet::new(IntersectionId(0), None);
        assert!(inlet.take(&encode_plain(&detections(0, 7))).is_some());
        assert!(inlet.take(&encode_plain(&detections(1, 7))).is_none());
        assert_eq!(inlet.refused.get("wrong_intersection"), Some(&1));
    }
}
