//! The launcher: a whole deployment as separate processes on this machine — the world (which
//! is also the zenoh router and every intersection's detector source), the channel, and the
//! sensors and controllers (one process per intersection, or grouped) — run to the end of the
//! episode, then shut down. [`run_deployment`] is `fuzzylight run`; [`Deployment`] is the same
//! machinery with handles on each child, for tests that kill and restart nodes.
//!
//! Children talk over zenoh through a Unix socket in the run's private directory (mode 0700:
//! no other local user can connect; [`crate::isolation`]) with multicast scouting off, in a
//! scope of their own, so runs side by side do not meet; `--tcp` uses `tcp/127.0.0.1:<free
//! port>` instead and `--tls` `quic/127.0.0.1:<free port>`. Each child's stderr goes to a log file;
//! the world's stdout carries JSON event lines (progress, presence, fallbacks, the report).
//! A child that cannot be spawned, or exits before the end, is reported by name with its error
//! (and the tail of its log), and every other child is stopped.

use std::collections::BTreeMap;
use std::ffi::OsString;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use fuzzylight_proto::TimeMode;
use fuzzylight_sim_world::WorldReport;
use serde::{Deserialize, Serialize};

use fuzzylight_channel_sim::NoiseModel;
use fuzzylight_channel_sim::node::ChannelNodeConfig;
use fuzzylight_controller_node::BaselineKind;
use fuzzylight_controller_node::duration::{Agent, Inference};
use fuzzylight_controller_node::fuzzylight::Variant;
use fuzzylight_controller_node::node::ControllerNodeConfig;
use fuzzylight_runtime::config::to_toml;
use fuzzylight_runtime::tls::{AccessControl, TlsConfig};
use fuzzylight_runtime::{ZenohConfig, ZenohMode};
use fuzzylight_sensor_node::node::SensorNodeConfig;
use fuzzylight_sim_world::node::WorldNodeConfig;

use fuzzylight_harness::experiment::{
    EpisodeConfig, EpisodeResult, Learning, NamedStrategy, SignalControl, decision_steps_for,
    run_episode, run_episode_with, run_roadnet_plan, sensor_layouts, sensor_streams,
};
use fuzzylight_harness::recording::{AgentSource, RecordedSetup, model_digest};
use fuzzylight_proto::IntersectionId;
use fuzzylight_proto::recording::{RecordedIntersection, RecordingHeader};
use fuzzylight_sim_world::Scenario;

/// How to start one kind of node: an executable and the arguments that come before the
/// node's own (empty for the node binaries; `["sensor-node"]` for a multi-call binary).
#[derive(Debug, Clone, PartialEq)]
pub struct NodeProgram {
    /// The executable.
    pub exe: PathBuf,
    /// Leading arguments.
    pub args: Vec<OsString>,
}

/// The four node programs.
#[derive(Debug, Clone, PartialEq)]
pub struct NodePrograms {
    /// `sim-world`.
    pub world: NodeProgram,
    /// `sensor-node`.
    pub sensor: NodeProgram,
    /// `channel-sim`.
    pub channel: NodeProgram,
    /// `controller-node`.
    pub controller: NodeProgram,
}

impl NodePrograms {
    /// The node binaries in `dir` (as `cargo build` puts them beside `fuzzylight`).
    pub fn in_dir(dir: &Path) -> Self {
        let p = |name: &str| NodeProgram {
            exe: dir.join(name),
            args: Vec::new(),
        };
        Self {
            world: p("sim-world"),
            sensor: p("sensor-node"),
            channel: p("channel-sim"),
            controller: p("controller-node"),
        }
    }

    /// The node binaries beside the running executable.
    pub fn beside_current_exe() -> Result<Self> {
        let exe = std::env::current_exe().context("finding the running executable")?;
        let dir = exe
            .parent()
            .context("the running executable has no directory")?;
        Ok(Self::in_dir(dir))
    }

    /// One multi-call executable that takes the node name as its first argument.
    pub fn multi_call(exe: &Path) -> Self {
        let p = |name: &str| NodeProgram {
            exe: exe.to_owned(),
            args: vec![name.into()],
        };
        Self {
            world: p("sim-world"),
            sensor: p("sensor-node"),
            channel: p("channel-sim"),
            controller: p("controller-node"),
        }
    }
}

/// What to launch.
#[derive(Debug, Clone, PartialEq)]
pub struct LaunchOptions {
    /// The scenario (default: the embedded City1).
    pub scenario: Scenario,
    /// What sets the signals: the roadnet's own plan (the world alone) or a strategy (a
    /// sensor, the channel and a controller per intersection).
    pub controller: SignalControl,
    /// The DDPG checkpoint of the FuzzyLight controllers (default: the shipped one,
    /// [`crate::models`], written into the log directory).
    pub model: Option<PathBuf>,
    /// How the FuzzyLight actors infer (the controller nodes and the in-process runs alike).
    pub inference: Inference,
    /// How many measurements the FuzzyLight controllers fuse (`None`: their default); the
    /// world's lockstep rounds then carry that many frames (at most
    /// [`MAX_FRAMES_PER_ROUND`](fuzzylight_proto::lockstep::MAX_FRAMES_PER_ROUND)).
    pub fuse: Option<fuzzylight_controller_node::recovery::Fusion>,
    /// Whether the FuzzyLight controllers refine X under the queue prior (`None`: their
    /// default, on).
    pub queue_prior: Option<bool>,
    /// Channel noise.
    pub noise: NoiseModel,
    /// Seed of the channel's noise draws.
    pub noise_seed: u64,
    /// The channel's link faults (none by default).
    pub link: fuzzylight_channel_sim::LinkConfig,
    /// The intersections' pre-shared keys (`fuzzylight keygen`); `None`: unkeyed.
    pub key_dir: Option<PathBuf>,
    /// zenoh over TLS with mutual authentication and the router's access control: a CA and a
    /// certificate per node are made in the log directory (one process per intersection).
    pub tls: bool,
    /// zenoh over TCP on 127.0.0.1 (`run --tcp`), which any local user can reach; the default
    /// is a Unix socket only the running user can open.
    pub tcp: bool,
    /// Lockstep or real time.
    pub mode: TimeMode,
    /// Real-time speed factor.
    pub speed: f64,
    /// Steps to run.
    pub steps: u64,
    /// World seed.
    pub seed: u32,
    /// Intersections per sensor and per controller process (0: all in one process each).
    pub group_size: usize,
    /// Show a progress bar on stderr.
    pub progress: bool,
    /// Also run these bench controllers in one process and report them beside.
    pub in_process: Vec<SignalControl>,
    /// The node programs.
    pub programs: NodePrograms,
    /// Scope (default: unique per run).
    pub scope: Option<String>,
    /// zenoh port on 127.0.0.1 under `tcp` or `tls` (default: a free one).
    pub port: Option<u16>,
    /// The run's private directory, socket and shared-memory prefix, when the caller made
    /// them (`replay --into-nodes`, whose stand-in world serves the socket); default: made in
    /// the log directory. The caller then removes the shared memory itself.
    pub isolation: Option<crate::isolation::RunIsolation>,
    /// Directory for the children's logs (default: a fresh one under the temp dir).
    pub log_dir: Option<PathBuf>,
    /// How long the nodes may take to come up.
    pub startup_timeout: Duration,
    /// Lockstep: least wall time per step, ms (paces a run so tests can act mid-episode).
    pub min_step_ms: f64,
    /// Extra `--set key=value` per role, e.g. for tests.
    pub extra: BTreeMap<String, Vec<String>>,
    /// Record the run to this file (lockstep only; see [`crate::run_recorder`]).
    pub record: Option<PathBuf>,
    /// The world node writes the hi-res event log here, its step 0 at this time (ms since
    /// the epoch, UTC), in one file (no rotation).
    pub event_log: Option<(PathBuf, i64)>,
    /// Every node serves `/metrics`, `/healthz` and `/readyz` on a loopback port of its own
    /// (listed in the report under `metrics`).
    pub metrics: bool,
    /// The world node serves the live dashboard here.
    pub ui: Option<std::net::SocketAddr>,
    /// The access token of the metrics and dashboard endpoints of a private run (not `tcp`):
    /// default, a fresh one ([`crate::isolation::new_token`]) when either is on. Under `tcp`
    /// the endpoints take no token, as zenoh is open to local users anyway.
    pub http_token: Option<String>,
    /// The sensors', channel's and controllers' settings of a recording being replayed into
    /// the nodes (`replay --into-nodes`: its sensor, matrix, noise, link, baseline and
    /// FuzzyLight configurations); `None`: the nodes' defaults, with `noise`, `noise_seed`
    /// and `link` above.
    pub node_settings: Option<EpisodeConfig>,
}

impl LaunchOptions {
    /// The defaults of `fuzzylight run`: City1, lockstep, one process per intersection.
    pub fn new(programs: NodePrograms) -> Self {
        Self {
            scenario: Scenario::CITY1,
            controller: SignalControl::Strategy(NamedStrategy::FuzzyLight(Variant::Full)),
            model: None,
            inference: Inference::default(),
            fuse: None,
            queue_prior: None,
            noise: NoiseModel::Gaussian { scale: 1.0 },
            noise_seed: 0,
            link: fuzzylight_channel_sim::LinkConfig::default(),
            key_dir: None,
            tls: false,
            tcp: false,
            mode: TimeMode::Lockstep,
            speed: 1.0,
            steps: 3600,
            seed: 0,
            group_size: 1,
            progress: true,
            in_process: [
                NamedStrategy::FuzzyLight(Variant::Full),
                NamedStrategy::Baseline(BaselineKind::MaxPressure),
                NamedStrategy::Baseline(BaselineKind::FixedTime),
            ]
            .map(SignalControl::Strategy)
            .to_vec(),
            programs,
            scope: None,
            port: None,
            isolation: None,
            log_dir: None,
            startup_timeout: Duration::from_secs(60),
            metrics: false,
            ui: None,
            http_token: None,
            min_step_ms: 0.0,
            extra: BTreeMap::new(),
            record: None,
            event_log: None,
            node_settings: None,
        }
    }

    /// The header of a recording of this deployment: the scenario's layouts, and the
    /// configuration the nodes run with (the launcher's defaults; `--set` overrides are listed).
    pub fn recording_header(&self) -> Result<RecordingHeader> {
        if self.mode != TimeMode::Lockstep {
            anyhow::bail!(
                "--record records lockstep runs: in real time, when a controller's timer fired \
                 relative to its messages is not visible to a recorder"
            );
        }
        let world = self
            .scenario
            .load(self.scenario.controlled_options(self.seed))?;
        let layouts = sensor_layouts(&world)?;
        let Some(controller) = self.controller.strategy() else {
            anyhow::bail!(
                "--record: under the roadnet's own plan no sensor or controller runs, so there \
                 is nothing to record"
            );
        };
        let mut config = EpisodeConfig {
            steps: self.steps,
            ..EpisodeConfig::default()
        };
        config.noise.model = self.noise;
        config.noise.seed = self.noise_seed;
        config.link = self.link.clone();
        apply_decoder(&mut config.fuzzy.recovery, self.fuse, self.queue_prior);
        let agent = match (&self.model, &controller) {
            (Some(dir), NamedStrategy::FuzzyLight(v)) if v.learns() => {
                let abs = std::fs::canonicalize(dir).unwrap_or_else(|_| dir.clone());
                AgentSource::Checkpoint {
                    dir: abs.display().to_string(),
                    digest: model_digest(dir)?,
                }
            }
            _ => AgentSource::None,
        };
        let mut setup = RecordedSetup::of_episode(&controller, self.seed, &config, agent);
        // Keyed: the recorder opens what the controllers accept with the pairs' keys and
        // records it opened; the file holds no key, a replay runs under fresh keys.
        setup.keyed = self.key_dir.is_some();
        setup.inference = self.inference;
        setup.node_overrides = self
            .extra
            .iter()
            .flat_map(|(role, kvs)| kvs.iter().map(move |kv| format!("{role}: {kv}")))
            .collect();
        let intersections = layouts
            .into_iter()
            .enumerate()
            .map(|(i, layout)| RecordedIntersection {
                id: IntersectionId(i as u32),
                layout,
                handshake: None,
            })
            .collect();
        setup.header("run", &self.scenario.name(), self.steps, intersections)
    }
}

/// The world's final report, as `sim-world` prints it (the bench's metric keys plus the
/// deployment's counts), with the controller the launcher ran.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DeploymentReport {
    /// Controller name (filled in by the launcher).
    #[serde(default)]
    pub controller: String,
    /// What the world reported.
    #[serde(flatten)]
    pub world: WorldReport,
    /// `run --metrics`: each node's `/metrics` address (`host:port`), by node name
    /// (`sim-world`, `channel-sim`, `sensor-node-<g>`, `controller-node-<g>`).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub metrics: BTreeMap<String, String>,
}

/// What a run produced.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LaunchResult {
    /// The distributed run.
    pub distributed: DeploymentReport,
    /// The in-process runs asked for.
    pub in_process: Vec<EpisodeResult>,
    /// True when the in-process run of the same controller gave the same metrics (log ATT,
    /// engine ATT, throughput, vehicles, stops, queue, violations, steps and state hash;
    /// `None` when it was not run).
    pub equal_to_in_process: Option<bool>,
    /// Where the children's logs are.
    pub log_dir: PathBuf,
}

/// One world event line.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct WorldLine {
    /// The event kind.
    pub event: String,
    /// The whole line.
    #[serde(flatten)]
    pub fields: serde_json::Map<String, serde_json::Value>,
}

impl WorldLine {
    /// An integer field.
    pub fn u64(&self, key: &str) -> Option<u64> {
        self.fields.get(key).and_then(serde_json::Value::as_u64)
    }

    /// A boolean field.
    pub fn bool(&self, key: &str) -> Option<bool> {
        self.fields.get(key).and_then(serde_json::Value::as_bool)
    }

    /// A string field.
    pub fn str(&self, key: &str) -> Option<&str> {
        self.fields.get(key).and_then(serde_json::Value::as_str)
    }
}

/// The role of a child.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum ChildRole {
    /// The world.
    World,
    /// The channel.
    Channel,
    /// A sensor process (index of its group).
    Sensor(usize),
    /// A controller process (index of its group).
    Controller(usize),
}

impl std::fmt::Display for ChildRole {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::World => write!(f, "sim-world"),
            Self::Channel => write!(f, "channel-sim"),
            Self::Sensor(g) => write!(f, "sensor-node #{g}"),
            Self::Controller(g) => write!(f, "controller-node #{g}"),
        }
    }
}

struct ChildProc {
    child: Child,
    log: PathBuf,
    args: Vec<OsString>,
    program: NodeProgram,
}

/// A running deployment.
pub struct Deployment {
    options: LaunchOptions,
    scope: String,
    /// The port of the `tcp`/`tls` router (unused on the Unix socket).
    port: u16,
    /// The run's private resources (the default run's socket; every run's iceoryx2 root and
    /// shared-memory prefix).
    isolation: crate::isolation::RunIsolation,
    /// The launcher made `isolation`: it removes the run's shared memory when it stops.
    owns_isolation: bool,
    log_dir: PathBuf,
    /// The launcher made `log_dir` for itself (no `log_dir` option): a stop by a signal removes it.
    owns_log_dir: bool,
    groups: Vec<Vec<u32>>,
    children: BTreeMap<ChildRole, ChildProc>,
    lines: mpsc::Receiver<WorldLine>,
    seen: Vec<WorldLine>,
    intersections: u32,
    recorder: Option<crate::run_recorder::RunRecorder>,
    /// `run --metrics`: each child's metrics address.
    metrics: BTreeMap<ChildRole, std::net::SocketAddr>,
    /// The file of the HTTP endpoints' access token (private runs with metrics or the UI).
    http_token: Option<PathBuf>,
}

/// A free port below Linux's ephemeral range (32768–60999), so the outgoing connections of
/// other processes cannot take it between this check and the world's bind.
pub fn free_port(attempt: u32) -> Result<u16> {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    let mut candidate =
        20_000 + ((std::process::id() ^ nanos ^ attempt.wrapping_mul(7919)) % 12_000) as u16;
    for _ in 0..12_000 {
        // TCP for tcp/ endpoints, UDP for quic/ (the --tls runs).
        if std::net::TcpListener::bind(("127.0.0.1", candidate)).is_ok()
            && std::net::UdpSocket::bind(("127.0.0.1", candidate)).is_ok()
        {
            return Ok(candidate);
        }
        candidate = if candidate >= 31_999 {
            20_000
        } else {
            candidate + 1
        };
    }
    bail!("no free port in 20000..32000 on 127.0.0.1")
}

fn tail(path: &Path, lines: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}

/// True for a controller whose greens come from a DDPG checkpoint.
fn needs_agent(spec: &SignalControl) -> bool {
    spec.strategy().is_some_and(NamedStrategy::needs_agent)
}

/// The signal (SIGTERM, SIGINT, SIGHUP) that asked this process to stop; 0 while none has.
static STOP_SIGNAL: std::sync::atomic::AtomicI32 = std::sync::atomic::AtomicI32::new(0);

extern "C" fn note_stop_signal(signal: libc::c_int) {
    // Async-signal-safe: one atomic store; the launcher's waits look at it.
    STOP_SIGNAL.store(signal, std::sync::atomic::Ordering::SeqCst);
}

/// The signal that asked this process to stop, if one has ([`stop_on_signals`]).
pub fn stop_requested() -> Option<i32> {
    match STOP_SIGNAL.load(std::sync::atomic::Ordering::SeqCst) {
        0 => None,
        signal => Some(signal),
    }
}

/// `fuzzylight run`: SIGTERM, SIGINT and SIGHUP stop the deployment — every node it started
/// is stopped, the directory it made for itself (configs, logs, keys, certificates) removed —
/// and the launcher exits with 128 + the signal ([`StoppedBySignal`]), instead of dying alone.
/// (Its children also die with it when it is killed: [`Deployment`] starts them with
/// `PR_SET_PDEATHSIG`.)
pub fn stop_on_signals() -> Result<()> {
    for signal in [libc::SIGTERM, libc::SIGINT, libc::SIGHUP] {
        // SAFETY: a zeroed sigaction is valid; the handler only stores to an atomic.
        let failed = unsafe {
            let mut action: libc::sigaction = std::mem::zeroed();
            action.sa_sigaction = note_stop_signal as *const () as usize;
            libc::sigemptyset(&mut action.sa_mask);
            libc::sigaction(signal, &action, std::ptr::null_mut()) != 0
        };
        if failed {
            bail!(
                "installing the handler of signal {signal}: {}",
                std::io::Error::last_os_error()
            );
        }
    }
    Ok(())
}

/// A deployment stopped because the launcher was asked to stop (SIGTERM, SIGINT, SIGHUP).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StoppedBySignal(pub i32);

impl StoppedBySignal {
    /// The exit code of a process stopped by this signal: 128 + its number.
    pub fn exit_code(self) -> u8 {
        u8::try_from(128 + self.0).unwrap_or(255)
    }
}

impl std::fmt::Display for StoppedBySignal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let name = match self.0 {
            libc::SIGTERM => "SIGTERM",
            libc::SIGINT => "SIGINT",
            libc::SIGHUP => "SIGHUP",
            _ => "a signal",
        };
        write!(
            f,
            "stopped by {name} ({}): every node this run started was stopped",
            self.0
        )
    }
}

impl std::error::Error for StoppedBySignal {}

/// The child gets SIGTERM when the launcher dies, however it dies (`PR_SET_PDEATHSIG`; Linux).
/// The signal follows the thread that started the child: [`Deployment`] starts and restarts
/// its children from the thread that owns it.
fn die_with_launcher(cmd: &mut Command) {
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::process::CommandExt;
        let parent = std::process::id() as libc::pid_t;
        // SAFETY: between fork and exec the closure calls only prctl(2) and getppid(2), both
        // async-signal-safe, and allocates nothing.
        unsafe {
            cmd.pre_exec(move || {
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                // The launcher died before the prctl: do not start an orphan.
                if libc::getppid() != parent {
                    return Err(std::io::Error::other("the launcher is gone"));
                }
                Ok(())
            });
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = cmd;
}

/// Sends SIGTERM to a child.
fn terminate(child: &Child) {
    // SAFETY: kill(2) on a pid we spawned and have not reaped; at worst it fails with ESRCH.
    unsafe {
        libc::kill(child.id() as libc::pid_t, libc::SIGTERM);
    }
}

impl Deployment {
    /// Starts the world, waits until it serves, then starts every other node.
    pub fn start(options: LaunchOptions) -> Result<Self> {
        // Under the roadnet's own plan the world runs alone: no intersection is served.
        let n = match options.controller {
            SignalControl::RoadnetPlan => 0,
            SignalControl::Strategy(_) => {
                let world = options
                    .scenario
                    .load(options.scenario.controlled_options(options.seed))?;
                world.signals().len() as u32
            }
        };
        let fixed_port = options.port.is_some() || !(options.tcp || options.tls);
        let mut d = Self::prepare(options, n)?;
        let deadline = Instant::now() + d.options.startup_timeout;
        // The port was free when chosen; should something take it before the world binds it,
        // choose another (a bounded number of times) unless the caller fixed it.
        for attempt in 1.. {
            d.start_world()?;
            match d.wait_line(deadline, |l| l.event == "serving") {
                Ok(_) => break,
                Err(e)
                    if !fixed_port
                        && attempt < 5
                        && format!("{e:#}").contains("Address already in use") =>
                {
                    d.port = free_port(attempt)?;
                }
                Err(e) => return Err(e.context("waiting for sim-world to serve")),
            }
        }
        if let Some(path) = d.options.record.clone() {
            let header = d.options.recording_header()?;
            let keys = d.recorder_keys()?;
            let recorder = crate::run_recorder::RunRecorder::start(
                &path,
                d.client_config(),
                &d.scope,
                &header,
                keys,
            );
            d.recorder = Some(recorder.inspect_err(|_| d.stop_all())?);
        }
        d.spawn_nodes()?;
        d.wait_line(deadline, |l| l.event == "started")
            .context("waiting for every node to come up")?;
        Ok(d)
    }

    /// Starts the channel and every sensor and controller of `intersections` intersections,
    /// but no world: something else serves the world's part (a router on the socket of
    /// `options.isolation`, in `options.scope`), as `fuzzylight replay --into-nodes` does from
    /// a recording. Returns at once; the caller waits for the nodes' presence and checks them
    /// with [`Self::check_children`].
    pub fn start_nodes(options: LaunchOptions, intersections: u32) -> Result<Self> {
        if options.isolation.is_none() || options.scope.is_none() {
            bail!("the nodes of a world served elsewhere need its socket and scope");
        }
        if options.tls || options.tcp {
            bail!("nodes of a world served elsewhere reach it on its Unix socket");
        }
        let mut d = Self::prepare(options, intersections)?;
        d.spawn_nodes()?;
        Ok(d)
    }

    /// Spawns the channel (when there is an intersection) and each group's controller and
    /// sensor.
    fn spawn_nodes(&mut self) -> Result<()> {
        if self.intersections > 0 {
            self.spawn(ChildRole::Channel, false)?;
        }
        for g in 0..self.groups.len() {
            self.spawn(ChildRole::Controller(g), false)?;
            self.spawn(ChildRole::Sensor(g), false)?;
        }
        Ok(())
    }

    /// The deployment's scope, port, log directory, model and groups; no child yet.
    fn prepare(options: LaunchOptions, n: u32) -> Result<Self> {
        let spec = options.controller;
        let mut options = options;
        let scope = options.scope.clone().unwrap_or_else(|| {
            let nanos = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.subsec_nanos())
                .unwrap_or(0);
            format!("run-{}-{nanos}", std::process::id())
        });
        if options.port.is_some() && !(options.tcp || options.tls) {
            bail!("a zenoh port is for --tcp or --tls runs; the default run uses a Unix socket");
        }
        let port = match options.port {
            Some(p) => p,
            None if options.tcp || options.tls => free_port(0)?,
            None => 0,
        };
        let owns_log_dir = options.log_dir.is_none();
        let log_dir = match &options.log_dir {
            Some(d) => {
                std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
                d.clone()
            }
            None => {
                // Configs, logs, keys and certificates: the run's user's alone.
                let d = std::env::temp_dir().join(format!("fuzzylight-{scope}"));
                crate::isolation::private_dir(&d)?;
                d
            }
        };
        let owns_isolation = options.isolation.is_none();
        let isolation = match options.isolation.take() {
            Some(i) => i,
            None => crate::isolation::RunIsolation::create(&log_dir)?,
        };
        if needs_agent(&spec) && options.model.is_none() {
            let method = spec.strategy().map_or("fuzzylight", NamedStrategy::name);
            let dir = crate::models::write_shipped_model(&options.scenario, method, &log_dir)?;
            options.model = Some(dir);
        }
        let ids: Vec<u32> = (0..n).collect();
        let size = if options.group_size == 0 {
            ids.len().max(1)
        } else {
            options.group_size
        };
        let groups: Vec<Vec<u32>> = ids.chunks(size).map(<[u32]>::to_vec).collect();
        if options.tls && groups.iter().any(|g| g.len() > 1) {
            bail!(
                "--tls needs one sensor and one controller process per intersection \
                 (--group-size 1): a certificate names one node to the access control"
            );
        }
        let http_token = if (options.metrics || options.ui.is_some()) && !options.tcp {
            let token = match &options.http_token {
                Some(t) => t.clone(),
                None => crate::isolation::new_token()?,
            };
            Some(crate::isolation::write_private(
                &isolation.dir.join("http.token"),
                &token,
            )?)
        } else {
            None
        };
        let (_, lines) = mpsc::channel();
        let d = Self {
            http_token,
            options,
            scope,
            port,
            isolation,
            owns_isolation,
            log_dir,
            owns_log_dir,
            groups,
            children: BTreeMap::new(),
            lines,
            seen: Vec::new(),
            intersections: n,
            recorder: None,
            metrics: BTreeMap::new(),
        };
        if d.options.tls {
            d.make_certificates()?;
        }
        Ok(d)
    }

    fn start_world(&mut self) -> Result<()> {
        let (tx, lines) = mpsc::channel();
        self.lines = lines;
        if let Some(stdout) = self.spawn(ChildRole::World, true)? {
            std::thread::spawn(move || {
                for line in BufReader::new(stdout).lines() {
                    let Ok(line) = line else { break };
                    if let Ok(parsed) = serde_json::from_str::<WorldLine>(&line)
                        && tx.send(parsed).is_err()
                    {
                        break;
                    }
                }
            });
        }
        Ok(())
    }

    /// The controllers' strategy (an error under the roadnet's own plan, which has none).
    /// The FuzzyLight controllers' fusion, as their configs will say.
    fn fusion(&self) -> fuzzylight_controller_node::recovery::Fusion {
        match &self.options.node_settings {
            Some(e) => e.fuzzy.recovery.fuse,
            None => self
                .options
                .fuse
                .unwrap_or_else(|| ControllerNodeConfig::default().fuzzy.recovery.fuse),
        }
    }

    /// The frames a lockstep round carries: the controllers' fused steps for FuzzyLight, as
    /// in the in-process episode ([`fuzzylight_sim_world::frame_ring`]).
    fn frames_per_round(&self) -> u32 {
        match self.options.controller.strategy() {
            Some(NamedStrategy::FuzzyLight(_)) => self
                .fusion()
                .steps
                .min(fuzzylight_proto::lockstep::MAX_FRAMES_PER_ROUND),
            _ => 1,
        }
    }

    fn strategy(&self) -> Result<NamedStrategy> {
        self.options
            .controller
            .strategy()
            .context("the roadnet's own plan runs no sensor or controller")
    }

    /// The zenoh endpoint of the world's router: its Unix socket by default,
    /// `tcp/127.0.0.1:<port>` under `tcp`, `quic/127.0.0.1:<port>` under `tls`.
    pub fn endpoint(&self) -> String {
        if self.options.tls {
            format!("quic/127.0.0.1:{}", self.port)
        } else if self.options.tcp {
            format!("tcp/127.0.0.1:{}", self.port)
        } else {
            // Checked when the isolation was made.
            self.isolation.endpoint().unwrap_or_default()
        }
    }

    /// A plain zenoh client of the world's router (no certificate): what the recorder uses,
    /// and a test's stranger of the same user.
    pub fn client_config(&self) -> ZenohConfig {
        ZenohConfig::on_endpoint(ZenohMode::Client, self.endpoint())
    }

    /// The run's private directory, socket and shared-memory prefix.
    pub fn isolation(&self) -> &crate::isolation::RunIsolation {
        &self.isolation
    }

    /// The scope.
    pub fn scope(&self) -> &str {
        &self.scope
    }

    /// The DDPG checkpoint the controllers load, if they use one.
    pub fn model(&self) -> Option<&Path> {
        self.options.model.as_deref()
    }

    /// The log directory.
    pub fn log_dir(&self) -> &Path {
        &self.log_dir
    }

    /// The intersections of each sensor/controller group.
    pub fn groups(&self) -> &[Vec<u32>] {
        &self.groups
    }

    /// A child's command line: `--scope`, `--config <log_dir>/<role>.toml` (the typed config
    /// this launcher writes for it: its links, its intersections and the run's settings), then
    /// the user's `--set` overrides for its role.
    fn args_for(&mut self, role: ChildRole) -> Result<Vec<OsString>> {
        let metrics = if self.options.metrics {
            let addr = match self.metrics.get(&role) {
                Some(a) => *a,
                None => {
                    let taken = self.metrics.len() as u32 + 1;
                    let port = free_port(taken.wrapping_mul(31).wrapping_add(self.port.into()))?;
                    let a = std::net::SocketAddr::from(([127, 0, 0, 1], port));
                    self.metrics.insert(role, a);
                    a
                }
            };
            fuzzylight_runtime::http::MetricsConfig {
                listen: Some(addr),
                token_file: self.http_token.clone(),
            }
        } else {
            fuzzylight_runtime::http::MetricsConfig::default()
        };
        let o = &self.options;
        // TLS 1.3 in QUIC: zenoh's tls/ link is unsound under load (deploy/TLS.md).
        let endpoint = self.endpoint();
        let detector = self.isolation.detector.clone();
        let tls = o.tls.then(|| {
            let dir = self.log_dir.join("tls");
            let name = self.cert_name(role);
            TlsConfig {
                ca: dir.join("ca.pem"),
                cert: Some(dir.join(format!("{name}.pem"))),
                key: Some(dir.join(format!("{name}.key"))),
                mtls: true,
                verify_name: true,
            }
        });
        let client = |zenoh: ZenohConfig| ZenohConfig {
            connect: vec![endpoint.clone()],
            tls: tls.clone(),
            ..zenoh
        };
        let ids = |g: usize| self.groups[g].clone();
        let key_dir = o.key_dir.clone();
        let (role_key, toml) = match role {
            ChildRole::World => {
                let mut c = WorldNodeConfig {
                    scope: self.scope.clone(),
                    mode: o.mode,
                    steps: o.steps,
                    seed: o.seed,
                    key_dir,
                    metrics,
                    detector,
                    ..WorldNodeConfig::default()
                };
                c.ui.listen = o.ui;
                if o.ui.is_some() {
                    c.ui.token_file = self.http_token.clone();
                }
                c.realtime.speed = o.speed;
                c.lockstep.min_step_ms = o.min_step_ms;
                c.lockstep.frames_per_round = self.frames_per_round();
                c.start.timeout_ms = o.startup_timeout.as_millis() as u64;
                if let Some((roadnet, flow)) = o.scenario.files() {
                    c.roadnet = Some(roadnet);
                    c.flow = Some(flow);
                }
                if let Scenario::Embedded(e) = o.scenario {
                    c.scenario = Some(e);
                }
                // The world node writes the replay a CityFlow config asks for.
                c.replay =
                    crate::cli::args::replay_files(&o.scenario).map(|(roadnet_log, replay_log)| {
                        fuzzylight_sim_world::node::ReplayFiles {
                            roadnet_log: absolute(roadnet_log),
                            replay_log: absolute(replay_log),
                        }
                    });
                c.interval = o.scenario.options().interval;
                c.lane_change = o.scenario.options().lane_change;
                c.decision_steps = decision_steps_for(c.interval);
                c.roadnet_plan = o.controller == SignalControl::RoadnetPlan;
                if let Some((path, start_ms)) = &o.event_log {
                    let mut start = String::new();
                    fuzzylight_sim_world::event_log::format_timestamp(*start_ms, &mut start);
                    c.event_log.path = Some(absolute(path.clone()));
                    c.event_log.start = start;
                    c.event_log.max_bytes = 0;
                }
                // The recorder takes the detections from zenoh.
                c.feed.zenoh |= o.record.is_some();
                c.zenoh = ZenohConfig {
                    listen: vec![endpoint.clone()],
                    mode: ZenohMode::Router,
                    tls: tls.clone(),
                    access_control: o.tls.then(|| AccessControl {
                        file: None,
                        scope: Some(self.scope.clone()),
                        intersections: (0..self.intersections).collect(),
                        channels: vec![0],
                    }),
                    ..c.zenoh
                };
                ("world", to_toml(&c))
            }
            ChildRole::Channel => {
                let mut c = ChannelNodeConfig {
                    scope: self.scope.clone(),
                    mode: o.mode,
                    speed: o.speed,
                    link: o.link.clone(),
                    key_dir,
                    metrics,
                    ..ChannelNodeConfig::default()
                };
                c.zenoh = client(c.zenoh);
                c.noise.model = o.noise;
                c.noise.seed = o.noise_seed;
                if let Some(e) = &o.node_settings {
                    c.noise = e.noise;
                    c.link = e.link.clone();
                }
                ("channel", to_toml(&c))
            }
            ChildRole::Sensor(g) => {
                let mut c = SensorNodeConfig {
                    scope: self.scope.clone(),
                    intersections: ids(g),
                    key_dir,
                    metrics,
                    detector,
                    ..SensorNodeConfig::default()
                };
                c.zenoh = client(c.zenoh);
                // Only the streams the controller reads, as in the in-process episode.
                c.sensor.streams = sensor_streams(self.strategy()?);
                if let Some(e) = &o.node_settings {
                    c.sensor = e.sensor_config(self.strategy()?);
                }
                ("sensor", to_toml(&c))
            }
            ChildRole::Controller(g) => {
                let mut c = ControllerNodeConfig {
                    scope: self.scope.clone(),
                    intersections: ids(g),
                    strategy: self.strategy()?,
                    mode: o.mode,
                    model: o.model.clone(),
                    inference: o.inference,
                    key_dir,
                    metrics,
                    ..ControllerNodeConfig::default()
                };
                c.zenoh = client(c.zenoh);
                // The recovery assumes the link's noise, as in the in-process episode.
                c.fuzzy.recovery.noise = o.noise;
                apply_decoder(&mut c.fuzzy.recovery, o.fuse, o.queue_prior);
                if let Some(e) = &o.node_settings {
                    c.baselines = e.baselines.clone();
                    c.matrix = e.matrix.clone();
                    c.fuzzy = e.fuzzy.clone();
                    c.fuzzy.recovery.noise = e.noise.model;
                }
                c.realtime.decision_period_ms = (15_000.0 / o.speed).round().max(1.0) as u64;
                ("controller", to_toml(&c))
            }
        };
        let path = self
            .log_dir
            .join(Self::log_name(role).replace(".log", ".toml"));
        std::fs::write(&path, toml).with_context(|| format!("writing {}", path.display()))?;
        let mut a: Vec<OsString> = vec!["--scope".into(), self.scope.clone().into()];
        a.push("--config".into());
        a.push(path.into_os_string());
        for kv in o.extra.get(role_key).into_iter().flatten() {
            a.push("--set".into());
            a.push(kv.into());
        }
        Ok(a)
    }

    /// The certificate name of a child (its identity to the router's access control).
    fn cert_name(&self, role: ChildRole) -> String {
        use fuzzylight_proto::topics::Role;
        let first = |g: usize| self.groups[g].first().copied().unwrap_or(0);
        match role {
            ChildRole::World => fuzzylight_runtime::tls::common_name(Role::World, 0),
            ChildRole::Channel => fuzzylight_runtime::tls::common_name(Role::Channel, 0),
            ChildRole::Sensor(g) => fuzzylight_runtime::tls::common_name(Role::Sensor, first(g)),
            ChildRole::Controller(g) => {
                fuzzylight_runtime::tls::common_name(Role::Controller, first(g))
            }
        }
    }

    /// The pairs' keys the recorder opens the sealed streams with (none for an unkeyed run).
    fn recorder_keys(&self) -> Result<BTreeMap<IntersectionId, fuzzylight_proto::Key>> {
        let mut keys = BTreeMap::new();
        if let Some(dir) = &self.options.key_dir {
            for i in 0..self.intersections {
                let id = IntersectionId(i);
                if let Some(k) = fuzzylight_runtime::keys::load_key(Some(dir), id)? {
                    keys.insert(id, k);
                }
            }
        }
        Ok(keys)
    }

    /// Makes the CA and every child's certificate in `<log_dir>/tls`.
    fn make_certificates(&self) -> Result<()> {
        let dir = self.log_dir.join("tls");
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        // The run's CA signs here, in memory: its private key never reaches the disk.
        let ca = fuzzylight_runtime::tls::CertAuthority::new("fuzzylight run CA")?;
        ca.write_certificate(&dir)?;
        let hosts = vec!["localhost".to_owned(), "127.0.0.1".to_owned()];
        let mut roles = vec![ChildRole::World, ChildRole::Channel];
        for g in 0..self.groups.len() {
            roles.push(ChildRole::Sensor(g));
            roles.push(ChildRole::Controller(g));
        }
        for role in roles {
            ca.write_node(&dir, &self.cert_name(role), &hosts)?;
        }
        Ok(())
    }

    fn program(&self, role: ChildRole) -> NodeProgram {
        let p = &self.options.programs;
        match role {
            ChildRole::World => p.world.clone(),
            ChildRole::Channel => p.channel.clone(),
            ChildRole::Sensor(_) => p.sensor.clone(),
            ChildRole::Controller(_) => p.controller.clone(),
        }
    }

    fn log_name(role: ChildRole) -> String {
        match role {
            ChildRole::World => "sim-world.log".into(),
            ChildRole::Channel => "channel-sim.log".into(),
            ChildRole::Sensor(g) => format!("sensor-node-{g}.log"),
            ChildRole::Controller(g) => format!("controller-node-{g}.log"),
        }
    }

    fn spawn(
        &mut self,
        role: ChildRole,
        piped_stdout: bool,
    ) -> Result<Option<std::process::ChildStdout>> {
        let program = self.program(role);
        let args = self.args_for(role)?;
        let log = self.log_dir.join(Self::log_name(role));
        // A restarted node appends to its log; a new world attempt starts a fresh one.
        let fresh = role == ChildRole::World;
        let stderr = std::fs::OpenOptions::new()
            .create(true)
            .write(true)
            .append(!fresh)
            .truncate(fresh)
            .open(&log)
            .with_context(|| format!("opening {}", log.display()))?;
        let mut cmd = Command::new(&program.exe);
        die_with_launcher(&mut cmd);
        cmd.args(&program.args)
            .args(&args)
            .stdin(Stdio::null())
            .stderr(stderr);
        cmd.stdout(if piped_stdout {
            Stdio::piped()
        } else {
            Stdio::null()
        });
        let mut child = match cmd.spawn() {
            Ok(c) => c,
            Err(e) => {
                self.stop_all();
                return Err(anyhow!(
                    "{role} failed to start ({}): {e}",
                    program.exe.display()
                ));
            }
        };
        let stdout = if piped_stdout {
            child.stdout.take()
        } else {
            None
        };
        self.children.insert(
            role,
            ChildProc {
                child,
                log,
                args,
                program,
            },
        );
        Ok(stdout)
    }

    /// Checks that no child has exited; an exited one is an error naming it (and every other
    /// child is stopped).
    pub fn check_children(&mut self) -> Result<()> {
        for (role, c) in &mut self.children {
            if let Ok(Some(status)) = c.child.try_wait() {
                if *role == ChildRole::World && status.success() {
                    continue;
                }
                let msg = format!(
                    "{role} exited early ({status}); last lines of {}:\n{}",
                    c.log.display(),
                    tail(&c.log, 15)
                );
                self.stop_all();
                bail!(msg);
            }
        }
        Ok(())
    }

    /// Waits for a world line satisfying `pred` (every line seen is kept), failing when a
    /// child exits or the deadline passes.
    pub fn wait_line(
        &mut self,
        deadline: Instant,
        mut pred: impl FnMut(&WorldLine) -> bool,
    ) -> Result<WorldLine> {
        loop {
            if let Some(signal) = stop_requested() {
                self.stop_all();
                if self.owns_log_dir {
                    let _ = std::fs::remove_dir_all(&self.log_dir);
                }
                return Err(StoppedBySignal(signal).into());
            }
            let now = Instant::now();
            if now >= deadline {
                let logs = self.log_dir.display().to_string();
                self.stop_all();
                bail!("timed out (logs in {logs})");
            }
            let slice = (deadline - now).min(Duration::from_millis(100));
            match self.lines.recv_timeout(slice) {
                Ok(line) => {
                    self.seen.push(line.clone());
                    if pred(&line) {
                        return Ok(line);
                    }
                }
                Err(mpsc::RecvTimeoutError::Timeout) => self.check_children()?,
                Err(mpsc::RecvTimeoutError::Disconnected) => {
                    self.check_children()?;
                    let log = self.log_dir.join(Self::log_name(ChildRole::World));
                    let msg = format!(
                        "sim-world closed its output; last lines of {}:\n{}",
                        log.display(),
                        tail(&log, 15)
                    );
                    self.stop_all();
                    bail!(msg);
                }
            }
        }
    }

    /// Every world line received so far.
    pub fn lines_seen(&self) -> &[WorldLine] {
        &self.seen
    }

    /// The access token the metrics and dashboard endpoints require (a private run with
    /// either on), as `Authorization: Bearer <token>` or `?token=<token>`.
    pub fn http_token(&self) -> Option<String> {
        let path = self.http_token.as_ref()?;
        std::fs::read_to_string(path)
            .ok()
            .map(|t| t.trim().to_owned())
    }

    /// `run --metrics`: where a child serves `/metrics`, `/healthz` and `/readyz`.
    pub fn metrics_addr(&self, role: ChildRole) -> Option<std::net::SocketAddr> {
        self.metrics.get(&role).copied()
    }

    /// Kills a child with SIGKILL (a crash, for fault tests) and reaps it.
    pub fn kill(&mut self, role: ChildRole) -> Result<()> {
        let c = self
            .children
            .get_mut(&role)
            .with_context(|| format!("no child {role}"))?;
        c.child.kill().with_context(|| format!("killing {role}"))?;
        let _ = c.child.wait();
        self.children.remove(&role);
        Ok(())
    }

    /// Starts a killed child again with the same arguments.
    pub fn restart(&mut self, role: ChildRole) -> Result<()> {
        if self.children.contains_key(&role) {
            bail!("{role} is still running");
        }
        self.spawn(role, false)?;
        Ok(())
    }

    /// Stops every child: SIGTERM, then SIGKILL after a grace period.
    pub fn stop_all(&mut self) {
        for c in self.children.values() {
            terminate(&c.child);
        }
        let grace = Instant::now() + Duration::from_secs(5);
        for c in self.children.values_mut() {
            loop {
                match c.child.try_wait() {
                    Ok(Some(_)) | Err(_) => break,
                    Ok(None) if Instant::now() < grace => {
                        std::thread::sleep(Duration::from_millis(20))
                    }
                    Ok(None) => {
                        let _ = c.child.kill();
                        let _ = c.child.wait();
                        break;
                    }
                }
            }
        }
        self.children.clear();
        if self.owns_isolation {
            self.isolation.release_memory();
        }
    }

    /// Waits for the report (showing progress if asked), then stops everything.
    pub fn finish(mut self, timeout: Duration) -> Result<DeploymentReport> {
        let deadline = Instant::now() + timeout;
        let bar = self.options.progress.then(|| {
            let bar = indicatif::ProgressBar::new(self.options.steps);
            bar.set_style(
                indicatif::ProgressStyle::with_template(
                    "{spinner} {msg} [{bar:40}] {pos}/{len} steps ({elapsed})",
                )
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
                .progress_chars("=> "),
            );
            bar.set_message(format!(
                "{} over {} processes",
                self.options.controller,
                self.children.len()
            ));
            bar
        });
        let line = self.wait_line(deadline, |l| {
            if let (Some(bar), "progress") = (&bar, l.event.as_str()) {
                bar.set_position(l.u64("step").unwrap_or(0));
            }
            l.event == "report"
        });
        if let Some(bar) = &bar {
            bar.finish_and_clear();
        }
        let line = line.context("waiting for the world's report")?;
        let mut report: DeploymentReport =
            serde_json::from_value(serde_json::Value::Object(line.fields))
                .context("reading the world's report")?;
        report.controller = self.options.controller.name().to_owned();
        report.metrics = self
            .metrics
            .iter()
            .map(|(role, addr)| {
                let name = Self::log_name(*role).trim_end_matches(".log").to_owned();
                (name, addr.to_string())
            })
            .collect();
        if let Some(recorder) = self.recorder.take() {
            let records =
                recorder.finish(report.world.signals.decisions, Duration::from_secs(10))?;
            tracing::info!(records, "recording finished");
        }
        // The world exits by itself after its report; give it a moment, then stop the rest.
        if let Some(w) = self.children.get_mut(&ChildRole::World) {
            let until = Instant::now() + Duration::from_secs(10);
            while Instant::now() < until {
                if let Ok(Some(_)) = w.child.try_wait() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
        }
        self.stop_all();
        Ok(report)
    }

    /// The process id of each running child.
    pub fn child_pids(&self) -> Vec<(ChildRole, u32)> {
        self.children
            .iter()
            .map(|(role, c)| (*role, c.child.id()))
            .collect()
    }

    /// The arguments a child was started with (for reports).
    pub fn command_line(&self, role: ChildRole) -> Option<String> {
        self.children.get(&role).map(|c| {
            let mut s = c.program.exe.display().to_string();
            for a in c.program.args.iter().chain(&c.args) {
                s.push(' ');
                s.push_str(&a.to_string_lossy());
            }
            s
        })
    }
}

impl Drop for Deployment {
    fn drop(&mut self) {
        self.stop_all();
    }
}

/// `fuzzylight run`: the whole deployment on this machine, then the in-process runs beside.
pub fn run_deployment(options: LaunchOptions) -> Result<LaunchResult> {
    let in_process_names = options.in_process.clone();
    let scenario = options.scenario.clone();
    let (steps, seed, controller) = (options.steps, options.seed, options.controller);
    let link = options.link.clone();
    let key_dir = options.key_dir.clone();
    let inference = options.inference;
    let (fuse, queue_prior) = (options.fuse, options.queue_prior);
    let noise = fuzzylight_channel_sim::NoiseConfig {
        model: options.noise,
        seed: options.noise_seed,
        ..fuzzylight_channel_sim::NoiseConfig::default()
    };
    let timeout = match options.mode {
        TimeMode::Lockstep => Duration::from_secs(24 * 3600),
        TimeMode::Realtime => Duration::from_secs_f64(steps as f64 / options.speed + 120.0),
    };
    let owns_log_dir = options.log_dir.is_none();
    let deployment = Deployment::start(options)?;
    let log_dir = deployment.log_dir().to_owned();
    let model = deployment.model().map(Path::to_owned);
    let distributed = deployment.finish(timeout)?;
    let mut in_process = Vec::new();
    for &control in &in_process_names {
        if let Some(signal) = stop_requested() {
            if owns_log_dir {
                let _ = std::fs::remove_dir_all(&log_dir);
            }
            return Err(StoppedBySignal(signal).into());
        }
        let SignalControl::Strategy(spec) = control else {
            let mut world = scenario.load(scenario.roadnet_plan_options(seed))?;
            in_process.push(run_roadnet_plan(&mut world, &scenario.name(), seed, steps)?);
            continue;
        };
        let mut world = scenario.load(scenario.controlled_options(seed))?;
        // The same link noise as the channel node applies (same model, seed and feature σ).
        let keys = match &key_dir {
            Some(dir) => crate::keys::load(dir, world.signals().len() as u32)?,
            None => Vec::new(),
        };
        let mut config = EpisodeConfig {
            steps,
            noise,
            link: link.clone(),
            keys,
            decision_steps: decision_steps_for(world.interval()),
            ..EpisodeConfig::default()
        };
        apply_decoder(&mut config.fuzzy.recovery, fuse, queue_prior);
        let result = if spec.needs_agent() {
            // The same checkpoint the controller nodes run (the shipped one by default).
            let mut agent = match &model {
                Some(dir) => {
                    Agent::load(dir)
                        .with_context(|| format!("loading the model {}", dir.display()))?
                        .0
                }
                None => {
                    let dir = crate::models::write_shipped_model(&scenario, spec.name(), &log_dir)?;
                    Agent::load(&dir)
                        .with_context(|| format!("loading the model {}", dir.display()))?
                        .0
                }
            };
            agent.set_inference(inference);
            let learning = Learning {
                agent: &mut agent,
                explore_seed: None,
                learn: false,
            };
            run_episode_with(
                &mut world,
                &scenario.name(),
                seed,
                &spec,
                &config,
                Some(learning),
            )?
        } else {
            run_episode(&mut world, &scenario.name(), seed, &spec, &config)?
        };
        in_process.push(result);
    }
    let equal_to_in_process = in_process
        .iter()
        .find(|r| r.controller == controller.name())
        .map(|r| {
            r.metrics == distributed.world.metrics
                && r.decisions == distributed.world.signals.decisions
        });
    Ok(LaunchResult {
        distributed,
        in_process,
        equal_to_in_process,
        log_dir,
    })
}

/// Prints the distributed run beside the in-process ones.
pub fn print_launch_table(result: &LaunchResult) {
    println!(
        "{:<14} {:<16} {:>9} {:>10} {:>10} {:>8} {:>6} {:>7} {:>6} {:>9} {:>9}",
        "run",
        "controller",
        "log ATT",
        "engine ATT",
        "throughput",
        "vehicles",
        "viol.",
        "missed",
        "fallb.",
        "sig.fallb",
        "wall s"
    );
    let (d, m) = (&result.distributed.world, &result.distributed.world.metrics);
    println!(
        "{:<14} {:<16} {:>9.3} {:>10.3} {:>10} {:>8} {:>6} {:>7} {:>6} {:>9} {:>9.2}",
        format!("{} (procs)", d.mode),
        result.distributed.controller,
        m.log_att,
        m.engine_att,
        m.throughput,
        m.vehicles,
        m.clearance_violations,
        d.signals.missed_deadlines,
        d.signals.controller_fallbacks,
        d.signals.signal_fallbacks,
        d.wall_seconds
    );
    for r in &result.in_process {
        println!(
            "{:<14} {:<16} {:>9.3} {:>10.3} {:>10} {:>8} {:>6} {:>7} {:>6} {:>9} {:>9.2}",
            "in-process",
            r.controller,
            r.metrics.log_att,
            r.metrics.engine_att,
            r.metrics.throughput,
            r.metrics.vehicles,
            r.metrics.clearance_violations,
            "-",
            "-",
            "-",
            r.wall_seconds
        );
    }
    match result.equal_to_in_process {
        Some(true) => println!(
            "distributed run equals the in-process run of {}",
            result.distributed.controller
        ),
        Some(false) => println!(
            "distributed run DIFFERS from the in-process run of {}",
            result.distributed.controller
        ),
        None => {}
    }
}

/// `path` made absolute against the current directory (node processes run elsewhere).
fn absolute(path: PathBuf) -> PathBuf {
    if path.is_absolute() {
        return path;
    }
    std::env::current_dir().map_or(path.clone(), |d| d.join(&path))
}

/// The decoder overrides of [`LaunchOptions`] (`fuse`, `queue_prior`) on a controller's recovery
/// settings, the same for the nodes and the in-process runs.
fn apply_decoder(
    recovery: &mut fuzzylight_controller_node::recovery::RecoveryConfig,
    fuse: Option<fuzzylight_controller_node::recovery::Fusion>,
    queue_prior: Option<bool>,
) {
    if let Some(fuse) = fuse {
        recovery.fuse = fuse;
    }
    if let Some(on) = queue_prior {
        recovery.queue_prior = on.then(fuzzylight_controller_node::recovery::QueuePrior::default);
    }
}
