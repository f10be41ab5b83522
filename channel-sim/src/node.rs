//! The channel-sim process (with the `node` feature): relays each intersection's sensor
//! streams (`…/y-raw` → `…/y`, `…/features-raw` → `…/features`) and corrupts the payload values
//! on the way with the keyed [`Noise`], so the same message gets the same noise in any process,
//! in any order, and when it is sent again.
//!
//! It changes only payload values: a message it cannot decode, or whose key and header
//! disagree, is dropped and counted, never passed on or panicked on.

use std::collections::BTreeMap;
use std::ffi::OsString;
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use fuzzylight_proto::topics::{Role, Stream, Topics};
use fuzzylight_proto::{IntersectionId, Message};
use fuzzylight_runtime::config::Override;
use fuzzylight_runtime::presence::announce;
use fuzzylight_runtime::{CommonArgs, RateLimited, Shutdown, ZenohConfig, ZenohMode};
use serde::{Deserialize, Serialize};
use tracing::{info, warn};
use zenoh::qos::{CongestionControl, Priority};

use crate::noise::{Noise, NoiseConfig};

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
    /// zenoh session (default: a client of `tcp/127.0.0.1:7447`).
    pub zenoh: ZenohConfig,
}

impl Default for ChannelNodeConfig {
    fn default() -> Self {
        Self {
            scope: "default".into(),
            id: 0,
            intersections: Vec::new(),
            noise: NoiseConfig::default(),
            zenoh: ZenohConfig::loopback(ZenohMode::Client, 7447),
        }
    }
}

impl ChannelNodeConfig {
    /// Checks what the types cannot.
    pub fn validate(&self) -> Result<()> {
        Topics::new(&self.scope).context("scope")?;
        Noise::new(self.noise).context("noise")?;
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
    /// Deployment scope.
    #[arg(long)]
    pub scope: Option<String>,
    /// Noise, e.g. `gaussian:1.0`, `uniform:0.5`, `none`.
    #[arg(long)]
    pub noise: Option<String>,
    /// Seed of the noise draws.
    #[arg(long)]
    pub noise_seed: Option<u64>,
    /// zenoh endpoint to connect to (repeatable).
    #[arg(long)]
    pub connect: Vec<String>,
}

/// The environment prefix of this node's settings.
pub const ENV_PREFIX: &str = "FUZZYLIGHT_CHANNEL";

impl Cli {
    fn flags(&self) -> Vec<Override> {
        let mut out = Vec::new();
        if let Some(s) = &self.scope {
            out.push(Override::flag("scope", s.clone(), "--scope"));
        }
        if let Some(n) = &self.noise {
            out.push(Override::flag("noise.model", n.clone(), "--noise"));
        }
        if let Some(n) = self.noise_seed {
            out.push(Override::flag("noise.seed", n.to_string(), "--noise-seed"));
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
        ChannelNodeConfig::validate,
        |config, shutdown| async move {
            let session = fuzzylight_runtime::open_session(&config.zenoh).await?;
            let result = run(session.clone(), config, shutdown).await;
            let _ = session.close().await;
            result
        },
    )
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
}

/// Relays on an open session until `shutdown`; returns the counts.
pub async fn run(
    session: zenoh::Session,
    config: ChannelNodeConfig,
    shutdown: Shutdown,
) -> Result<()> {
    let topics = Topics::new(&config.scope)?;
    let noise = Noise::new(config.noise)?;
    let y_in = session
        .declare_subscriber(topics.every_intersection(Stream::YRaw))
        .await
        .map_err(anyhow::Error::from_boxed)?;
    let f_in = session
        .declare_subscriber(topics.every_intersection(Stream::FeaturesRaw))
        .await
        .map_err(anyhow::Error::from_boxed)?;
    let mut publishers: BTreeMap<(IntersectionId, Stream), zenoh::pubsub::Publisher<'static>> =
        BTreeMap::new();
    let _token = announce(&session, &topics, Role::Channel, config.id)
        .await
        .map_err(anyhow::Error::from_boxed)?;
    info!(noise = %config.noise.model, seed = config.noise.seed, "channel ready");
    let mut stats = ChannelStats::default();
    let mut bad = RateLimited::default();
    loop {
        let sample = tokio::select! {
            s = y_in.recv_async() => s,
            s = f_in.recv_async() => s,
            _ = shutdown.wait() => break,
        };
        let Ok(sample) = sample else {
            bail!("a channel subscriber closed")
        };
        let key = sample.key_expr().as_str().to_owned();
        let Some((id, stream)) = topics.parse_intersection(&key) else {
            continue;
        };
        if !config.intersections.is_empty() && !config.intersections.contains(&id.0) {
            continue;
        }
        let mut message = match fuzzylight_proto::decode(&sample.payload().to_bytes()) {
            Ok(m) => m,
            Err(e) => {
                stats.dropped += 1;
                if let Some(n) = bad.hit() {
                    warn!(%key, occurrences = n, "undecodable message dropped: {e}");
                }
                continue;
            }
        };
        let out_stream = match (&message, stream) {
            (Message::Measurement(m), Stream::YRaw) if m.header.intersection == id => Stream::Y,
            (Message::Features(f), Stream::FeaturesRaw) if f.header.intersection == id => {
                Stream::Features
            }
            _ => {
                stats.dropped += 1;
                if let Some(n) = bad.hit() {
                    warn!(%key, occurrences = n, "message does not belong on its key: dropped");
                }
                continue;
            }
        };
        stats.perturbed += noise.corrupt(&mut message) as u64;
        let publisher = match publishers.entry((id, out_stream)) {
            std::collections::btree_map::Entry::Occupied(e) => e.into_mut(),
            std::collections::btree_map::Entry::Vacant(v) => v.insert(
                session
                    .declare_publisher(topics.intersection(id, out_stream))
                    .priority(Priority::DataHigh)
                    .congestion_control(CongestionControl::Block)
                    .express(true)
                    .await
                    .map_err(anyhow::Error::from_boxed)?,
            ),
        };
        publisher
            .put(fuzzylight_proto::encode(&message))
            .await
            .map_err(anyhow::Error::from_boxed)?;
        stats.relayed += 1;
    }
    info!(
        relayed = stats.relayed,
        perturbed = stats.perturbed,
        dropped = stats.dropped,
        "channel stopped"
    );
    Ok(())
}
