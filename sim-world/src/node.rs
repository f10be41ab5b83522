//! The world node: serves a [`World`] to a deployment over zenoh (with the `node` feature).
//!
//! It is the detector source of every intersection on its host (iceoryx2 feeds, optionally a
//! zenoh copy for remote sensors), the signal side (it applies phase requests and publishes
//! signal status), the layout service sensors and controllers start from, and the clock: in
//! lockstep it advances only when every due controller has answered ([`lockstep`]), in real
//! time at wall-clock speed × a factor ([`realtime`]). A signal whose controller is gone or
//! silent runs the fixed plan by itself ([`crate::fixed_plan`]; the rules are [`crate::signal_side`]).
//!
//! The engine stays IO-free: this module only calls the public [`World`] API.

pub mod dashboard;
pub mod lockstep;
pub mod realtime;
mod server;

use std::ffi::OsString;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use fuzzylight_proto::TimeMode;
use fuzzylight_runtime::cli::{Flags, NodeCli};
use fuzzylight_runtime::config::Override;
use fuzzylight_runtime::{CommonArgs, Shutdown, ZenohConfig, ZenohMode};
use serde::{Deserialize, Serialize};

use crate::scenario::Embedded;
use crate::{Scenario, SignalConfig, World, WorldOptions, WorldReport};

/// Lockstep tunables.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LockstepConfig {
    /// How long the world waits for a due controller's answer before stepping without it
    /// (counted as a missed deadline), ms of wall time.
    pub step_deadline_ms: u64,
    /// While an answer is missing, the step's inputs are sent again this often, ms.
    pub retransmit_ms: u64,
    /// Consecutive missed deadlines after which the signal runs the fixed plan by itself.
    pub misses_to_fallback: u32,
    /// Least wall time per step, ms (0: as fast as the answers come). Paces a lockstep run,
    /// e.g. so a fault test can act mid-episode; it changes no result.
    pub min_step_ms: f64,
    /// Detection frames a decision round carries: its own and up to this many − 1 kept from
    /// the steps before it since the intersection's last round, for controllers that fuse
    /// measurements (`fuzzy.recovery.fuse.steps`); 1 (the default): its own only; at most
    /// [`MAX_FRAMES_PER_ROUND`](fuzzylight_proto::lockstep::MAX_FRAMES_PER_ROUND).
    pub frames_per_round: u32,
}

impl Default for LockstepConfig {
    fn default() -> Self {
        Self {
            step_deadline_ms: 3000,
            retransmit_ms: 250,
            misses_to_fallback: 1,
            min_step_ms: 0.0,
            frames_per_round: 1,
        }
    }
}

/// Real-time tunables.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RealtimeConfig {
    /// Simulated seconds per wall second.
    pub speed: f64,
    /// Detections and status are published every this many steps.
    pub sample_steps: u64,
    /// A signal whose controller sent no command for this long (wall seconds at 1×, scaled
    /// by `speed`: it is measured in simulated seconds) runs the fixed plan.
    pub controller_silence_s: f64,
}

impl Default for RealtimeConfig {
    fn default() -> Self {
        Self {
            speed: 1.0,
            sample_steps: 1,
            controller_silence_s: 45.0,
        }
    }
}

/// Where detections go.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FeedConfig {
    /// Write each intersection's detections to its iceoryx2 feed on this host.
    pub iceoryx2: bool,
    /// Also publish them on zenoh (`…/i/<id>/detections`) for sensors on other hosts.
    pub zenoh: bool,
}

impl Default for FeedConfig {
    fn default() -> Self {
        Self {
            iceoryx2: true,
            zenoh: false,
        }
    }
}

/// What the world waits for before step 0.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StartConfig {
    /// Wait for a controller token of every intersection.
    pub controllers: bool,
    /// Wait for a sensor token of every intersection.
    pub sensors: bool,
    /// Wait for at least one channel token.
    pub channel: bool,
    /// Give up after this long, ms.
    pub timeout_ms: u64,
}

impl Default for StartConfig {
    fn default() -> Self {
        Self {
            controllers: true,
            sensors: true,
            channel: true,
            timeout_ms: 60_000,
        }
    }
}

/// One phase's timing in NTCIP 1202 terms, seconds (rounded to whole steps of `interval`; a
/// positive time is at least one step). Under `[signal]` the defaults of every phase; under
/// `[signal.phase.N]` phase N's own (N: the phase number of the event log,
/// `crate::SignalPlan::phase_number`), each field defaulting to `[signal]`'s.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhaseTimingSeconds {
    /// Minimum green (0: off).
    pub min_green_s: Option<f64>,
    /// Maximum green (0: off): a green that lasts it ends by itself (a max out).
    pub max_green_s: Option<f64>,
    /// Yellow change.
    pub yellow_change_s: Option<f64>,
    /// Red clearance.
    pub red_clearance_s: Option<f64>,
}

/// The signal side's timing in NTCIP 1202 terms. The defaults are the benchmark protocol's
/// (the paper's): 3 s yellow change + 2 s red clearance (its 5 s clearance), no minimum or
/// maximum green, so `fuzzylight run` and `fuzzylight bench` time signals alike; the shipped
/// city config sets a deployment's (7 s minimum, 120 s maximum green).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SignalTiming {
    /// Minimum green, seconds (0: off).
    pub min_green_s: f64,
    /// Maximum green, seconds (0: off).
    pub max_green_s: f64,
    /// Yellow change, seconds.
    pub yellow_change_s: f64,
    /// Red clearance, seconds (yellow + red: the clearance between two greens; both 0
    /// switch greens directly).
    pub red_clearance_s: f64,
    /// Per phase number (`"1"`, `"2"`, …: TOML's keys are text): that phase's own timing.
    #[serde(skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub phase: std::collections::BTreeMap<String, PhaseTimingSeconds>,
    /// The signal's own fixed plan, used while its controller is gone: green steps per phase.
    pub fixed_plan_green_steps: u32,
}

impl Default for SignalTiming {
    fn default() -> Self {
        Self {
            min_green_s: 0.0,
            max_green_s: 0.0,
            yellow_change_s: 3.0,
            red_clearance_s: 2.0,
            phase: std::collections::BTreeMap::new(),
            fixed_plan_green_steps: 15,
        }
    }
}

impl SignalTiming {
    /// Every time is finite and not negative, and the phase numbers start at 1.
    pub fn validate(&self) -> Result<()> {
        let check = |name: &str, v: f64| {
            if !(v.is_finite() && v >= 0.0) {
                bail!("{name} must be a number of seconds, 0 or more, got {v}");
            }
            Ok(())
        };
        check("signal.min_green_s", self.min_green_s)?;
        check("signal.max_green_s", self.max_green_s)?;
        check("signal.yellow_change_s", self.yellow_change_s)?;
        check("signal.red_clearance_s", self.red_clearance_s)?;
        for (n, t) in &self.phase {
            match n.parse::<u32>() {
                Ok(k) if k >= 1 => {}
                _ => bail!("signal.phase.{n}: a phase number is 1, 2, … (the event log's)"),
            }
            for (name, v) in [
                ("min_green_s", t.min_green_s),
                ("max_green_s", t.max_green_s),
                ("yellow_change_s", t.yellow_change_s),
                ("red_clearance_s", t.red_clearance_s),
            ] {
                if let Some(v) = v {
                    check(&format!("signal.phase.{n}.{name}"), v)?;
                }
            }
        }
        Ok(())
    }

    /// The world's signal configuration at steps of `interval` seconds.
    pub fn signal_config(&self, interval: f64) -> SignalConfig {
        let steps = |s: f64| crate::signal::steps_of_seconds(s, interval);
        let opt = |s: f64| (steps(s) > 0).then(|| steps(s));
        let yellow = steps(self.yellow_change_s);
        let red = steps(self.red_clearance_s);
        let phases = self
            .phase
            .iter()
            .filter_map(|(n, t)| Some((n.parse::<u32>().ok()?, t)))
            .map(|(n, t)| {
                let or = |v: Option<f64>, d: f64| v.unwrap_or(d);
                (
                    n,
                    crate::PhaseTiming {
                        min_green_steps: opt(or(t.min_green_s, self.min_green_s)),
                        max_green_steps: opt(or(t.max_green_s, self.max_green_s)),
                        yellow_steps: steps(or(t.yellow_change_s, self.yellow_change_s)),
                        red_clearance_steps: steps(or(t.red_clearance_s, self.red_clearance_s)),
                    },
                )
            })
            .collect();
        SignalConfig {
            clearance_steps: yellow + red,
            yellow_steps: yellow,
            min_green_steps: opt(self.min_green_s),
            max_green_steps: opt(self.max_green_s),
            phases,
            ..SignalConfig::default()
        }
    }
}

/// The hi-res event log (`docs/EVENT_LOG.md`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EventLogSettings {
    /// The log file (`PATH.phases.csv` and `PATH.detectors.csv` beside it); unset: no log.
    pub path: Option<PathBuf>,
    /// The time of step 0 in lockstep (UTC, `2026-01-01T00:00:00[.000]`); in real time the
    /// log shows the wall clock.
    pub start: String,
    /// Rotate when the file would pass this many bytes (0: never): `PATH` becomes `PATH.1`,
    /// `PATH.1` becomes `PATH.2`, … up to `keep`.
    pub max_bytes: u64,
    /// Rotated files kept.
    pub keep: u32,
    /// Length of each detector channel's stop-bar zone, metres.
    pub zone_m: f64,
}

impl Default for EventLogSettings {
    fn default() -> Self {
        Self {
            path: None,
            start: "2026-01-01T00:00:00".into(),
            max_bytes: 64 * 1024 * 1024,
            keep: 5,
            zone_m: 10.0,
        }
    }
}

impl EventLogSettings {
    /// The derivation's configuration (start in lockstep); the error names the bad field.
    pub fn config(&self) -> Result<crate::event_log::EventLogConfig> {
        let start_ms = crate::event_log::parse_timestamp(&self.start)
            .map_err(|e| anyhow::anyhow!("event_log.start: {e}"))?;
        if !(self.zone_m.is_finite() && self.zone_m > 0.0) {
            bail!(
                "event_log.zone_m must be a positive number of metres, got {}",
                self.zone_m
            );
        }
        Ok(crate::event_log::EventLogConfig {
            start_ms,
            zone_m: self.zone_m,
        })
    }
}

/// Every signal's SAE J2735 SPaT on `…/i/<id>/spat` (`docs/SPAT.md`). Its time base is the
/// event log's: step 0 at `event_log.start` in lockstep, the wall clock in real time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SpatSettings {
    /// Publish each signal's SPaT (JSON) every step.
    pub enabled: bool,
}

impl Default for SpatSettings {
    fn default() -> Self {
        Self { enabled: true }
    }
}

/// The world node's configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WorldNodeConfig {
    /// Deployment scope (first chunk of every key after `fuzzylight/`).
    pub scope: String,
    /// `lockstep` or `realtime`.
    pub mode: TimeMode,
    /// An embedded scenario (`city1` or `city2`) instead of files.
    pub scenario: Option<Embedded>,
    /// Roadnet JSON; with `flow`. Neither (and no `scenario`): the embedded City1 default.
    pub roadnet: Option<PathBuf>,
    /// Flow JSON; with `roadnet`.
    pub flow: Option<PathBuf>,
    /// Engine seed.
    pub seed: u32,
    /// Step length, seconds (CityFlow's `interval`).
    pub interval: f64,
    /// Every signal runs the roadnet's own `lightphases` with their `time` (CityFlow's
    /// `rlTrafficLight: false`): no controller commands a signal, and the world serves no
    /// intersection, so it waits for no sensor, channel or controller.
    pub roadnet_plan: bool,
    /// CityFlow's lane-change model (`laneChange: true`, CITYFLOW_MODEL.md §1.12). Absent
    /// from a written config when off.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub lane_change: bool,
    /// Steps to run.
    pub steps: u64,
    /// Steps between decisions of the fixed-grid controllers (told to nodes with the layout).
    pub decision_steps: u64,
    /// Lockstep tunables.
    pub lockstep: LockstepConfig,
    /// Real-time tunables.
    pub realtime: RealtimeConfig,
    /// Detector feeds.
    pub feed: FeedConfig,
    /// Start barrier.
    pub start: StartConfig,
    /// Signal timing.
    pub signal: SignalTiming,
    /// The hi-res event log.
    pub event_log: EventLogSettings,
    /// SAE J2735 SPaT.
    pub spat: SpatSettings,
    /// Also write the final report (JSON) here.
    pub report_file: Option<PathBuf>,
    /// Write CityFlow's replay (its viewer's roadnet log and one line per step) here.
    pub replay: Option<ReplayFiles>,
    /// Directory of the intersections' pre-shared keys (`<id>.key`; `FUZZYLIGHT_KEY_<id>`
    /// takes precedence): the signal of a keyed intersection takes only sealed commands.
    pub key_dir: Option<PathBuf>,
    /// zenoh session (default: a router on `tcp/127.0.0.1:7447`).
    pub zenoh: ZenohConfig,
    /// `/metrics`, `/healthz` and `/readyz` (`listen` unset: off).
    pub metrics: fuzzylight_runtime::http::MetricsConfig,
    /// The live dashboard (`listen` unset: off).
    pub ui: dashboard::UiConfig,
    /// Where the iceoryx2 detector feeds live (each sensor's `detector` must say the same).
    pub detector: fuzzylight_runtime::detector::DetectorConfig,
}

/// The files of CityFlow's replay output (`saveReplay`: `roadnetLogFile`, `replayLogFile`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReplayFiles {
    /// The roadnet log the viewer draws.
    pub roadnet_log: PathBuf,
    /// One line of vehicles and lights per step.
    pub replay_log: PathBuf,
}

impl Default for WorldNodeConfig {
    fn default() -> Self {
        Self {
            scope: "default".into(),
            mode: TimeMode::Lockstep,
            scenario: None,
            roadnet: None,
            flow: None,
            seed: 0,
            interval: 1.0,
            roadnet_plan: false,
            lane_change: false,
            steps: 3600,
            decision_steps: 15,
            lockstep: LockstepConfig::default(),
            realtime: RealtimeConfig::default(),
            feed: FeedConfig::default(),
            start: StartConfig::default(),
            signal: SignalTiming::default(),
            event_log: EventLogSettings::default(),
            spat: SpatSettings::default(),
            report_file: None,
            replay: None,
            key_dir: None,
            zenoh: ZenohConfig::loopback(ZenohMode::Router, 7447),
            metrics: Default::default(),
            ui: dashboard::UiConfig::default(),
            detector: Default::default(),
        }
    }
}

impl WorldNodeConfig {
    /// Checks what the types cannot.
    pub fn validate(&self) -> Result<()> {
        self.zenoh.check().context("zenoh")?;
        fuzzylight_proto::topics::Topics::new(&self.scope).context("scope")?;
        if self.roadnet.is_some() != self.flow.is_some() {
            bail!("roadnet and flow go together (give both or neither)");
        }
        if let (Some(e), Some(r)) = (self.scenario, &self.roadnet) {
            bail!(
                "scenario = \"{e}\" and roadnet = {} name two worlds: give one",
                r.display()
            );
        }
        if self.decision_steps == 0 {
            bail!("decision_steps must be at least 1");
        }
        if !(self.interval.is_finite() && self.interval > 0.0) {
            bail!(
                "interval must be a positive number of seconds, got {}",
                self.interval
            );
        }
        if !(self.realtime.speed.is_finite() && self.realtime.speed > 0.0) {
            bail!(
                "realtime.speed must be a positive number, got {}",
                self.realtime.speed
            );
        }
        let max_frames = fuzzylight_proto::lockstep::MAX_FRAMES_PER_ROUND;
        if !(1..=max_frames).contains(&self.lockstep.frames_per_round) {
            bail!(
                "lockstep.frames_per_round must be in 1..={max_frames}, got {}",
                self.lockstep.frames_per_round
            );
        }
        if self.realtime.sample_steps == 0 {
            bail!("realtime.sample_steps must be at least 1");
        }
        if self.signal.fixed_plan_green_steps == 0 {
            bail!("signal.fixed_plan_green_steps must be at least 1");
        }
        self.signal.validate()?;
        self.ui.validate()?;
        self.event_log.config()?;
        self.detector.validate().map_err(anyhow::Error::msg)?;
        Ok(())
    }

    /// The engine options this config asks for.
    pub fn world_options(&self) -> WorldOptions {
        WorldOptions {
            seed: self.seed,
            interval: self.interval,
            roadnet_plan: self.roadnet_plan,
            lane_change: self.lane_change,
            signal: self.signal.signal_config(self.interval),
        }
    }

    /// The scenario this config names.
    pub fn scenario(&self) -> Result<Scenario> {
        if let Some(e) = self.scenario {
            return Ok(Scenario::Embedded(e));
        }
        Ok(Scenario::from_args(
            self.roadnet.as_deref(),
            self.flow.as_deref(),
        )?)
    }

    /// Loads the world this config names.
    pub fn load_world(&self) -> Result<World> {
        Ok(self.scenario()?.load(self.world_options())?)
    }
}

/// `sim-world`: serves the world to a deployment.
#[derive(Debug, clap::Parser)]
#[command(
    name = "sim-world",
    version,
    about = "Serves the simulated city to a FuzzyLight deployment over zenoh"
)]
pub struct Cli {
    /// Shared node flags.
    #[command(flatten)]
    pub common: CommonArgs,
    /// `lockstep` or `realtime`.
    #[arg(long)]
    pub mode: Option<TimeMode>,
    /// An embedded scenario: city1 or city2.
    #[arg(long)]
    pub scenario: Option<Embedded>,
    /// Roadnet JSON (with --flow).
    #[arg(long)]
    pub roadnet: Option<PathBuf>,
    /// Flow JSON (with --roadnet).
    #[arg(long)]
    pub flow: Option<PathBuf>,
    /// Steps to run.
    #[arg(long)]
    pub steps: Option<u64>,
    /// Engine seed.
    #[arg(long)]
    pub seed: Option<u32>,
    /// Real-time speed factor.
    #[arg(long)]
    pub speed: Option<f64>,
    /// zenoh endpoint to listen on (repeatable).
    #[arg(long)]
    pub listen: Vec<String>,
}

impl NodeCli for Cli {
    fn common(&self) -> &CommonArgs {
        &self.common
    }

    fn flags(&self) -> Vec<Override> {
        Flags::default()
            .value("mode", self.mode, "--mode")
            .value("scenario", self.scenario, "--scenario")
            .path("roadnet", self.roadnet.as_deref(), "--roadnet")
            .path("flow", self.flow.as_deref(), "--flow")
            .value("steps", self.steps, "--steps")
            .value("seed", self.seed, "--seed")
            .float("realtime.speed", self.speed, "--speed")
            .strings("zenoh.listen", &self.listen, "--listen")
            .build()
    }
}

/// The environment prefix of this node's settings (`FUZZYLIGHT_WORLD__STEPS=600`).
pub const ENV_PREFIX: &str = "FUZZYLIGHT_WORLD";

fuzzylight_runtime::impl_node_config!(WorldNodeConfig, ENV_PREFIX);

/// The whole binary: parse, configure, run, map errors to an exit code (2: bad config,
/// 1: failure while running).
pub fn main_entry(args: impl IntoIterator<Item = OsString>) -> ExitCode {
    fuzzylight_runtime::cli::node_main::<Cli, WorldNodeConfig, _, _>(args, serve)
}

/// Loads the configured world, serves it on `session` and writes the report file.
async fn serve(session: zenoh::Session, config: WorldNodeConfig, shutdown: Shutdown) -> Result<()> {
    // A roadnet, flow or replay file it cannot use is bad input: exit 2, not 1.
    let bad = |e: anyhow::Error| anyhow::Error::new(fuzzylight_runtime::cli::BadInput(e));
    let mut world = config.load_world().map_err(bad)?;
    if let Some(r) = &config.replay {
        crate::files::start_replay_files(&mut world, &r.roadnet_log, &r.replay_log)
            .map_err(|e| bad(anyhow::Error::msg(e).context("replay")))?;
    }
    let report = run(session, config.clone(), world, shutdown).await?;
    if let Some(path) = &config.report_file {
        let json = serde_json::to_string(&report).context("serialising the report")?;
        std::fs::write(path, json).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

/// Serves `world` on an already-open `session` until the episode ends or `shutdown` fires;
/// returns the report (also on shutdown, then with `completed: false`).
pub async fn run(
    session: zenoh::Session,
    config: WorldNodeConfig,
    world: World,
    shutdown: Shutdown,
) -> Result<WorldReport> {
    let mut server = server::Server::start(session, config, world).await?;
    server.dashboard = dashboard::Dashboard::start(
        &server.config.ui,
        &server.world,
        &server.signals,
        shutdown.clone(),
    )
    .await?;
    server.wait_for_nodes(&shutdown).await?;
    match server.config.mode {
        TimeMode::Lockstep => lockstep::run(&mut server, &shutdown).await?,
        TimeMode::Realtime => realtime::run(&mut server, &shutdown).await?,
    }
    server.finish().await
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_signal_timing_is_the_benchmarks() {
        let c = WorldNodeConfig::default();
        assert_eq!(c.world_options().signal, SignalConfig::default());
        let t = c.world_options().signal.timing(Some(1));
        assert_eq!((t.yellow_steps, t.red_clearance_steps), (3, 2));
    }

    #[test]
    fn ntcip_timing_in_seconds_becomes_whole_steps_per_phase() {
        let mut c = WorldNodeConfig {
            interval: 0.5,
            ..WorldNodeConfig::default()
        };
        c.signal.min_green_s = 7.0;
        c.signal.max_green_s = 120.0;
        c.signal.phase.insert(
            "2".into(),
            PhaseTimingSeconds {
                min_green_s: None,
                max_green_s: Some(60.0),
                yellow_change_s: Some(4.0),
                red_clearance_s: None,
            },
        );
        let s = c.world_options().signal;
        assert_eq!((s.clearance_steps, s.yellow_steps), (10, 6));
        assert_eq!(
            (s.min_green_steps, s.max_green_steps),
            (Some(14), Some(240))
        );
        let t = s.timing(Some(2));
        assert_eq!(
            (
                t.min_green_steps,
                t.max_green_steps,
                t.yellow_steps,
                t.red_clearance_steps
            ),
            (Some(14), Some(120), 8, 4)
        );
        c.signal.phase.get_mut("2").unwrap().red_clearance_s = Some(-1.0);
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("signal.phase.2.red_clearance_s"), "{e}");
        c.signal.phase.clear();
        c.event_log.start = "yesterday".into();
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("event_log.start"), "{e}");
    }
}
