//! The channel-sim process (with the `node` feature): relays each intersection's sensor
//! streams (`…/y-raw` → `…/y`, `…/features-raw` → `…/features`) through the [`Relay`]: keyed
//! value noise, so the same message gets the same noise in any process, in any order, and
//! when it is sent again; then the link faults (loss, delay with jitter and so reordering,
//! duplication, disconnection windows), seeded and keyed the same way.
//!
//! Time on the links is simulated time (the messages' own). In lockstep a delayed message goes
//! out with its stream's first message sent after its due time, and for every message that
//! does not arrive at once the channel sends a [`fuzzylight_proto::Message::LinkGap`] on the same key, so the
//! controller stops waiting for it without a wall-clock timeout (the run stays reproducible).
//! In real time the channel keeps a simulated clock (the newest message time plus wall time ×
//! `speed`) and releases delayed messages on a timer.
//!
//! It changes only payload values: a message it cannot decode, or whose key and header
//! disagree, is dropped and counted, never passed on or panicked on.

use std::collections::BTreeMap;
use std::ffi::OsString;
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use fuzzylight_proto::topics::{Role, Stream, Topics};
use fuzzylight_proto::{Envelope, IntersectionId, StreamKind, TimeMode};
use fuzzylight_runtime::cli::{Flags, NodeCli};
use fuzzylight_runtime::config::Override;
use fuzzylight_runtime::metrics;
use fuzzylight_runtime::ports::{self, Urgency};
use fuzzylight_runtime::presence::announce;
use fuzzylight_runtime::{CommonArgs, RateLimited, Shutdown, ZenohConfig, ZenohMode};
use serde::{Deserialize, Serialize};
use tracing::{info, warn};

use crate::link::LinkConfig;
use crate::noise::{Noise, NoiseConfig};
use crate::relay::Relay;

/// The channel node's configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ChannelNodeConfig {
    /// Deployment scope.
    pub scope: String,
    /// This process's id (its liveliness key `alive/channel/<id>`).
    pub id: u32,
    /// Intersections relayed; empty: all.
    pub intersections: Vec<u32>,
    /// Value noise (model, feature σ per scale, run seed).
    pub noise: NoiseConfig,
    /// Link faults (loss, delay, jitter, duplication, disconnection windows in simulated
    /// seconds, run seed); none by default.
    pub link: LinkConfig,
    /// `lockstep` or `realtime`.
    pub mode: TimeMode,
    /// Real time: simulated seconds per wall second.
    pub speed: f64,
    /// Real time: how often delayed messages are released, ms.
    pub release_period_ms: u64,
    /// With `intersections` empty (all): how long the channel waits for the world's layout,
    /// which says how many intersections there are (ms; asked again every 250 ms).
    pub world_timeout_ms: u64,
    /// Directory of the relayed pairs' pre-shared keys (`<id>.key`; `FUZZYLIGHT_KEY_<id>`
    /// takes precedence): the channel checks and renews the tags of keyed pairs.
    pub key_dir: Option<std::path::PathBuf>,
    /// zenoh session (default: a client of `tcp/127.0.0.1:7447`).
    pub zenoh: ZenohConfig,
    /// `/metrics`, `/healthz` and `/readyz` (`listen` unset: off).
    pub metrics: fuzzylight_runtime::http::MetricsConfig,
}

impl Default for ChannelNodeConfig {
    fn default() -> Self {
        Self {
            scope: "default".into(),
            id: 0,
            intersections: Vec::new(),
            noise: NoiseConfig::default(),
            link: LinkConfig::default(),
            mode: TimeMode::Lockstep,
            speed: 1.0,
            release_period_ms: 20,
            world_timeout_ms: 600_000,
            key_dir: None,
            zenoh: ZenohConfig::loopback(ZenohMode::Client, 7447),
            metrics: Default::default(),
        }
    }
}

impl ChannelNodeConfig {
    /// Checks what the types cannot.
    pub fn validate(&self) -> Result<()> {
        self.zenoh.check().context("zenoh")?;
        Topics::new(&self.scope).context("scope")?;
        Noise::new(self.noise).context("noise")?;
        self.link.validate().context("link")?;
        if !(self.speed.is_finite() && self.speed > 0.0) {
            bail!("speed = {} must be a positive number", self.speed);
        }
        if self.release_period_ms == 0 {
            bail!("release_period_ms must be positive");
        }
        if self.world_timeout_ms == 0 {
            bail!("world_timeout_ms must be positive");
        }
        Ok(())
    }
}

/// `channel-sim`.
#[derive(Debug, clap::Parser)]
#[command(
    name = "channel-sim",
    version,
    about = "The noisy link between FuzzyLight sensors and controllers"
)]
pub struct Cli {
    /// Shared node flags.
    #[command(flatten)]
    pub common: CommonArgs,
    /// Noise, e.g. `gaussian:1.0`, `uniform:0.5`, `none`.
    #[arg(long)]
    pub noise: Option<fuzzylight_proto::NoiseModel>,
    /// Seed of the noise draws.
    #[arg(long)]
    pub noise_seed: Option<u64>,
    /// Probability that a message is lost on its link.
    #[arg(long)]
    pub loss: Option<f64>,
    /// Fixed link delay, simulated seconds.
    #[arg(long)]
    pub delay: Option<f64>,
    /// `lockstep` or `realtime`.
    #[arg(long)]
    pub mode: Option<TimeMode>,
}

/// The environment prefix of this node's settings.
pub const ENV_PREFIX: &str = "FUZZYLIGHT_CHANNEL";

impl NodeCli for Cli {
    fn common(&self) -> &CommonArgs {
        &self.common
    }

    fn flags(&self) -> Vec<Override> {
        Flags::default()
            .value("noise.model", self.noise.as_ref(), "--noise")
            .value("noise.seed", self.noise_seed, "--noise-seed")
            .float("link.loss", self.loss, "--loss")
            .float("link.delay", self.delay, "--delay")
            .value("mode", self.mode, "--mode")
            .build()
    }
}

fuzzylight_runtime::impl_node_config!(ChannelNodeConfig, ENV_PREFIX);

/// The whole binary.
pub fn main_entry(args: impl IntoIterator<Item = OsString>) -> ExitCode {
    fuzzylight_runtime::cli::node_main::<Cli, ChannelNodeConfig, _, _>(args, run)
}

/// What the channel did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ChannelStats {
    /// Messages relayed.
    pub relayed: u64,
    /// Values perturbed.
    pub perturbed: u64,
    /// Messages dropped as undecodable or inconsistent.
    pub dropped: u64,
    /// Gap notices sent (lockstep).
    pub gaps: u64,
}

/// Relays on an open session until `shutdown`; returns the counts.
pub async fn run(
    session: zenoh::Session,
    config: ChannelNodeConfig,
    shutdown: Shutdown,
) -> Result<()> {
    let topics = Topics::new(&config.scope)?;
    let mut relay = Relay::new(config.noise, config.link.clone())?;
    let y_in = ports::subscriber(&session, topics.every_intersection(Stream::YRaw)).await?;
    let f_in = ports::subscriber(&session, topics.every_intersection(Stream::FeaturesRaw)).await?;
    let mut out = Outputs {
        session: session.clone(),
        topics: topics.clone(),
        publishers: BTreeMap::new(),
    };
    let _token = announce(&session, &topics, Role::Channel, config.id)
        .await
        .map_err(anyhow::Error::from_boxed)?;
    info!(
        noise = %config.noise.model,
        seed = config.noise.seed,
        link = ?config.link,
        mode = ?config.mode,
        "channel ready"
    );
    fuzzylight_runtime::notify::ready("channel relaying");
    // The intersections it relays are known before the first message: those configured, or
    // (none configured) the world's, 0..N, from its layout of intersection 0, as the sensors
    // wait for theirs. A message for any other id is dropped before it makes any state, so a
    // stranger's made-up ids cost a counter, not a publisher, a key lookup and a warning each.
    let ids: Vec<u32> = if config.intersections.is_empty() {
        let layout = fuzzylight_runtime::serve::fetch_layout(
            &session,
            &topics,
            fuzzylight_proto::IntersectionId(0),
            std::time::Duration::from_millis(250),
            std::time::Duration::from_millis(config.world_timeout_ms),
            &shutdown,
        )
        .await
        .context("asking the world how many intersections it has")?;
        info!(
            intersections = layout.intersections,
            "relaying the world's intersections"
        );
        (0..layout.intersections).collect()
    } else {
        config.intersections.clone()
    };
    // Their keys are loaded now: one it cannot use is the node's configuration (exit 2), not
    // something to find out at the first message.
    let mut known = std::collections::BTreeSet::new();
    for &i in &ids {
        let id = fuzzylight_proto::IntersectionId(i);
        match fuzzylight_runtime::keys::load_key(config.key_dir.as_deref(), id) {
            Ok(Some(k)) => relay.add_key(id, k),
            Ok(None) => {}
            Err(e) if config.intersections.is_empty() => {
                warn!("{e}: relaying {id} as an unkeyed pair")
            }
            Err(e) => {
                return Err(anyhow::Error::new(fuzzylight_runtime::cli::BadInput(
                    e.into(),
                )));
            }
        }
        known.insert(id);
    }
    let mut stats = ChannelStats::default();
    let mut bad = RateLimited::default();
    let realtime = config.mode == TimeMode::Realtime && relay.has_faults();
    let mut release =
        tokio::time::interval(std::time::Duration::from_millis(config.release_period_ms));
    release.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    // Real time: (newest message time, when it was seen).
    let mut clock: Option<(f64, std::time::Instant)> = None;
    loop {
        export(&stats, &relay);
        let sample = tokio::select! {
            s = y_in.recv_async() => s,
            s = f_in.recv_async() => s,
            _ = release.tick(), if realtime => {
                if let Some((t, at)) = clock {
                    let now = t + at.elapsed().as_secs_f64() * config.speed;
                    for m in relay.release(fuzzylight_proto::Seconds(now)) {
                        out.send(&m).await?;
                        stats.relayed += 1;
                    }
                }
                continue;
            }
            _ = shutdown.wait() => break,
        };
        let Ok(sample) = sample else {
            bail!("a channel subscriber closed")
        };
        let key = sample.key_expr().as_str().to_owned();
        let Some((id, stream)) = topics.parse_intersection(&key) else {
            continue;
        };
        if !known.contains(&id) {
            stats.dropped += 1;
            if let Some(n) = bad.hit() {
                warn!(%key, occurrences = n, "message for an intersection not relayed here: dropped");
            }
            continue;
        }
        let message = match fuzzylight_proto::decode(&sample.payload().to_bytes()) {
            Ok(m) => m,
            Err(e) => {
                stats.dropped += 1;
                if let Some(n) = bad.hit() {
                    warn!(%key, occurrences = n, "undecodable message dropped: {e}");
                }
                continue;
            }
        };
        let on_its_key = matches!(stream, Stream::YRaw | Stream::FeaturesRaw)
            && message.claims().0 == id
            && stream.carries() == Some(message.stream());
        if !on_its_key {
            stats.dropped += 1;
            if let Some(n) = bad.hit() {
                warn!(%key, occurrences = n, "message does not belong on its key: dropped");
            }
            continue;
        }
        let gap_stream = if stream == Stream::YRaw {
            Stream::Y
        } else {
            Stream::Features
        };
        let relayed = match relay.relay(message) {
            Ok(r) => r,
            Err(e) => {
                stats.dropped += 1;
                if let Some(n) = bad.hit() {
                    warn!(%key, occurrences = n, "message not relayed: {e}");
                }
                continue;
            }
        };
        if realtime {
            clock = Some((relayed.header.sim_time.0, std::time::Instant::now()));
        }
        for m in &relayed.delivered {
            out.send(m).await?;
            stats.relayed += 1;
        }
        if !relayed.arrived && config.mode == TimeMode::Lockstep {
            out.send_on(id, gap_stream, &relayed.gap).await?;
            stats.gaps += 1;
        }
    }
    let link = relay.stats();
    stats.perturbed = link.perturbed;
    info!(
        relayed = stats.relayed,
        perturbed = stats.perturbed,
        dropped = stats.dropped,
        gaps = stats.gaps,
        lost = link.link.lost,
        duplicated = link.link.duplicated,
        disconnected = link.link.disconnected,
        "channel stopped"
    );
    Ok(())
}

/// The channel's `/metrics` families: totals over the intersections, so that ids an input
/// names cannot grow them (names in the operator's guide).
struct Metrics {
    relayed: metrics::Counters,
    perturbed: metrics::Counters,
    dropped: metrics::Counters,
    gaps: metrics::Counters,
    lost: metrics::Counters,
    duplicated: metrics::Counters,
    disconnected: metrics::Counters,
}

fn exported() -> &'static Metrics {
    static METRICS: std::sync::OnceLock<Metrics> = std::sync::OnceLock::new();
    METRICS.get_or_init(|| Metrics {
        relayed: metrics::counters(
            "fuzzylight_channel_relayed",
            "Messages delivered to the controllers' side.",
        ),
        perturbed: metrics::counters("fuzzylight_channel_perturbed", "Values given noise."),
        dropped: metrics::counters(
            "fuzzylight_channel_dropped",
            "Messages dropped as undecodable, off their key or inconsistent.",
        ),
        gaps: metrics::counters(
            "fuzzylight_channel_gaps",
            "Gap notices sent for steps not delivered (lockstep).",
        ),
        lost: metrics::counters("fuzzylight_channel_lost", "Messages the link lost."),
        duplicated: metrics::counters(
            "fuzzylight_channel_duplicated",
            "Messages the link duplicated.",
        ),
        disconnected: metrics::counters(
            "fuzzylight_channel_disconnected",
            "Messages not delivered during a disconnection.",
        ),
    })
}

fn export(stats: &ChannelStats, relay: &Relay) {
    let m = exported();
    let link = relay.stats();
    let none = metrics::Labels::new();
    metrics::raise_to(&m.relayed.get_or_create(&none), stats.relayed);
    metrics::raise_to(&m.perturbed.get_or_create(&none), link.perturbed);
    metrics::raise_to(&m.dropped.get_or_create(&none), stats.dropped);
    metrics::raise_to(&m.gaps.get_or_create(&none), stats.gaps);
    metrics::raise_to(&m.lost.get_or_create(&none), link.link.lost);
    metrics::raise_to(&m.duplicated.get_or_create(&none), link.link.duplicated);
    metrics::raise_to(&m.disconnected.get_or_create(&none), link.link.disconnected);
}

/// The channel's publishers, one per (intersection, output stream), declared on first use.
struct Outputs {
    session: zenoh::Session,
    topics: Topics,
    publishers: BTreeMap<(IntersectionId, Stream), ports::Publisher>,
}

impl Outputs {
    /// Publishes a relayed sensor message on its controller-side key.
    async fn send(&mut self, message: &Envelope) -> Result<()> {
        let (id, _) = message.claims();
        let stream = match message.stream() {
            StreamKind::Measurement => Stream::Y,
            StreamKind::Features => Stream::Features,
            _ => return Ok(()),
        };
        self.send_on(id, stream, message).await
    }

    async fn send_on(
        &mut self,
        id: IntersectionId,
        stream: Stream,
        message: &Envelope,
    ) -> Result<()> {
        let publisher = match self.publishers.entry((id, stream)) {
            std::collections::btree_map::Entry::Occupied(e) => e.into_mut(),
            std::collections::btree_map::Entry::Vacant(v) => {
                let key = self.topics.intersection(id, stream);
                v.insert(ports::publisher(&self.session, key, Urgency::Data).await?)
            }
        };
        publisher
            .put(fuzzylight_proto::encode(message))
            .await
            .map_err(anyhow::Error::from_boxed)
    }
}
