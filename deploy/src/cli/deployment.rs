//! `fuzzylight run`: a whole deployment as separate processes on this machine
//! ([`crate::launcher`]), with the in-process runs beside it.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::Args;
use fuzzylight_channel_sim::NoiseModel;
use fuzzylight_controller_node::duration::Inference;
use fuzzylight_controller_node::fuzzylight::Variant;
use fuzzylight_harness::experiment::{NamedStrategy, SignalControl};
use fuzzylight_proto::TimeMode;

use super::args::{DecoderArgs, LinkArgs, ScenarioArgs, noise_config, signal_control};
use crate::launcher::{LaunchOptions, NodePrograms, print_launch_table, run_deployment};

/// `fuzzylight run`.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// The scenario.
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// What sets the signals: `roadnet-plan` (the roadnet's own plan, the world alone) or any
    /// bench controller (FuzzyLight runs the shipped checkpoint unless --model is given).
    /// Default: fuzzylight, or roadnet-plan for a CityFlow config with `rlTrafficLight: false`.
    #[arg(long, value_enum)]
    pub controller: Option<SignalControl>,
    /// DDPG checkpoint directory for the FuzzyLight controllers (default: the shipped
    /// city2-gaussian1 under --scenario city2, city1-gaussian1 otherwise).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// How the FuzzyLight actors infer: plain (the default: a plain-Rust forward pass over the
    /// candle weights; the same greens at a fraction of the CPU) or candle (the training path),
    /// in the controller nodes and the in-process runs alike.
    #[arg(long, value_enum, default_value = "plain")]
    pub inference: Inference,
    /// The decoder beyond its column method: the queue prior and the fusion.
    #[command(flatten)]
    pub decoder: DecoderArgs,
    /// Noise on the link.
    #[arg(long, default_value = "gaussian:1.0")]
    pub noise: NoiseModel,
    /// lockstep (bit-for-bit the in-process run) or realtime.
    #[arg(long, default_value = "lockstep")]
    pub mode: TimeMode,
    /// Real-time speed factor: simulated seconds per wall second, in (0, 1000].
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Steps.
    #[arg(long, default_value_t = 3600)]
    pub steps: u64,
    /// World seed (default: the CityFlow config's, else 0).
    #[arg(long)]
    pub seed: Option<u32>,
    /// Intersections per sensor and per controller process.
    #[arg(long, default_value_t = 1)]
    pub group_size: usize,
    /// Print exactly one JSON object (the bench keys plus fallback and deadline counts).
    #[arg(long)]
    pub json: bool,
    /// Link faults of the channel.
    #[command(flatten)]
    pub link: LinkArgs,
    /// Pre-shared keys (`fuzzylight keygen --out DIR`): sensors, channel and controllers seal
    /// and check every message, and the seed of A never travels.
    #[arg(long)]
    pub key_dir: Option<PathBuf>,
    /// zenoh over TLS with mutual authentication and the world router's access control (a
    /// CA and per-node certificates made for the run; deploy/TLS.md).
    #[arg(long)]
    pub tls: bool,
    /// zenoh over TCP on 127.0.0.1 instead of the run's private Unix socket: any local user
    /// can then connect (and, without --key-dir, publish measurements and commands); for
    /// tools that speak zenoh over TCP only. Warns.
    #[arg(long, conflicts_with = "tls")]
    pub tcp: bool,
    /// Record the run (y and features as the controllers receive them, detections, statuses,
    /// decisions) to FILE; lockstep only.
    #[arg(long, value_name = "FILE")]
    pub record: Option<PathBuf>,
    /// Write every signal's hi-res event log to FILE (the world node writes it; as `bench
    /// --event-log`, the same lines for the same episode; docs/EVENT_LOG.md).
    #[arg(long, value_name = "FILE")]
    pub event_log: Option<PathBuf>,
    /// The event log's time of step 0 (UTC; in real time the log shows the wall clock).
    #[arg(long, value_name = "TIME", default_value = "2026-01-01T00:00:00", value_parser = super::bench::parse_start)]
    pub event_log_start: i64,
    /// Every node serves `/metrics`, `/healthz` and `/readyz` (Prometheus text format) on a
    /// loopback port of its own; the JSON report lists them under `metrics`, and the launch
    /// prints them.
    #[arg(long)]
    pub metrics: bool,
    /// The world node serves the live dashboard at ADDR (e.g. 127.0.0.1:8080): the road
    /// network, each signal's phase, queues, link and fallback state, a split monitor.
    #[arg(long, value_name = "ADDR")]
    pub ui: Option<std::net::SocketAddr>,
    /// Lockstep: at least this many ms of wall time per step (to watch a run on the
    /// dashboard); it changes no result.
    #[arg(long, value_name = "MS", default_value_t = 0.0)]
    pub pace_ms: f64,
    /// Keep the nodes' logs and configs in this directory. Default: a temporary directory,
    /// removed after a run that succeeds and kept when it fails (the error names it).
    #[arg(long, value_name = "DIR")]
    pub log_dir: Option<PathBuf>,
}

/// The fastest real-time factor `run --speed` takes: a step of the benchmark's 1 s every
/// millisecond (beyond it, a real-time run is a lockstep run without its guarantees).
pub const MAX_SPEED: f64 = 1000.0;

/// Runs `fuzzylight run`.
pub fn execute(args: &RunArgs) -> Result<ExitCode> {
    crate::launcher::stop_on_signals()?;
    let mut opts = LaunchOptions::new(NodePrograms::beside_current_exe()?);
    opts.scenario = args.scenario.scenario()?;
    opts.controller = signal_control(
        &opts.scenario,
        args.controller,
        NamedStrategy::FuzzyLight(Variant::Full),
    );
    opts.model = args.model.clone();
    opts.inference = args.inference;
    opts.fuse = args.decoder.fusion(
        fuzzylight_controller_node::node::ControllerNodeConfig::default()
            .fuzzy
            .recovery
            .fuse,
    )?;
    opts.queue_prior = args.decoder.queue_prior();
    if opts.controller == SignalControl::RoadnetPlan {
        // The strategies need controllable layouts the scenario may not have.
        opts.in_process.clear();
    }
    if !opts.in_process.contains(&opts.controller) {
        opts.in_process.insert(0, opts.controller);
    }
    opts.noise = noise_config(args.noise, 7.0, 0)?.model;
    opts.link = args.link.config()?;
    opts.key_dir = args.key_dir.clone();
    opts.tls = args.tls;
    opts.tcp = args.tcp;
    if args.tcp {
        eprintln!(
            "warning: --tcp: the nodes talk zenoh on tcp/127.0.0.1, where any local user can \
             connect{}",
            if args.key_dir.is_some() {
                " (--key-dir: what they send unsealed is refused)"
            } else {
                " and publish measurements, answers and commands the nodes accept (add \
                 --key-dir to refuse them)"
            }
        );
    }
    opts.mode = args.mode;
    if !(args.speed.is_finite() && args.speed > 0.0 && args.speed <= MAX_SPEED) {
        anyhow::bail!(
            "--speed must be a number in (0, {MAX_SPEED}] (simulated seconds per wall second), \
             got {}",
            args.speed
        );
    }
    opts.speed = args.speed;
    opts.steps = args.steps;
    opts.seed = args.seed.unwrap_or(opts.scenario.options().seed);
    opts.group_size = args.group_size;
    opts.record = args.record.clone();
    opts.event_log = args.event_log.clone().map(|p| (p, args.event_log_start));
    if opts.record.is_some() && opts.mode != TimeMode::Lockstep {
        anyhow::bail!(
            "--record records lockstep runs only: in real time, when a controller's timer fired \
             relative to its messages is not visible to a recorder, so a replay could not \
             reproduce its decisions"
        );
    }
    opts.progress = !args.json && std::io::IsTerminal::is_terminal(&std::io::stderr());
    if args.json {
        opts.in_process = Vec::new();
    }
    opts.log_dir = args.log_dir.clone();
    opts.metrics = args.metrics;
    opts.ui = args.ui;
    if !(args.pace_ms.is_finite() && args.pace_ms >= 0.0) {
        anyhow::bail!(
            "--pace-ms must be a non-negative number of milliseconds, got {}",
            args.pace_ms
        );
    }
    opts.min_step_ms = args.pace_ms;
    if (args.metrics || args.ui.is_some()) && !args.tcp {
        // A private run's HTTP endpoints are no more open than its socket: a token each
        // request carries (Authorization: Bearer, or ?token= once in a browser).
        let token = crate::isolation::new_token()?;
        if args.metrics {
            eprintln!("metrics: every node's /metrics needs `Authorization: Bearer {token}`");
        }
        if let Some(ui) = args.ui {
            eprintln!("dashboard: http://{ui}/?token={token}");
        }
        opts.http_token = Some(token);
    } else if let Some(ui) = args.ui {
        eprintln!("dashboard: http://{ui}/");
    }
    let result = run_deployment(opts)?;
    if args.json {
        println!("{}", serde_json::to_string(&result.distributed)?);
    } else {
        print_launch_table(&result);
    }
    if args.log_dir.is_none() {
        // Nothing to look at after a run that succeeded: leave no directory behind.
        if let Err(e) = std::fs::remove_dir_all(&result.log_dir) {
            eprintln!(
                "warning: could not remove the run's log directory {}: {e}",
                result.log_dir.display()
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}
