//! Command-line interface of `fuzzylight`: argument types and the subcommand dispatch.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};
use fuzzylight_proto::TimeMode;
use fuzzylight_sim_world::WorldOptions;
use fuzzylight_sim_world::scenario::{DemandProfile, GridSpec};

use fuzzylight_channel_sim::{Noise, NoiseConfig, NoiseModel};

use fuzzylight_controller_node::BaselineKind;
use fuzzylight_controller_node::fuzzylight::Variant;
use fuzzylight_controller_node::recovery::Method as RecoveryMethod;

use crate::experiment::{
    EpisodeConfig, EpisodeResult, EpisodeTap, Learning, NamedStrategy, run_episode_tapped,
};
use crate::recording::{
    AgentSource, BenchRecorder, Pace, RecordedSetup, ReplayError, ReplayFrom, ReplayOptions,
    agent_for,
};
use crate::scenario_source::Scenario;

/// FuzzyLight edge: traffic-signal control by compressed sensing and DDPG.
#[derive(Debug, Parser)]
#[command(name = "fuzzylight", version, about)]
pub struct Cli {
    /// Log as JSON lines (for journald or containers) instead of plain text.
    #[arg(long, global = true, env = "FUZZYLIGHT_LOG_JSON")]
    pub log_json: bool,
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// Subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run one episode in one process and report its metrics.
    Bench(BenchArgs),
    /// Train FuzzyLight's duration agent by the paper's round protocol.
    Train(TrainArgs),
    /// Start a whole deployment as separate processes on this machine (world, channel, one
    /// sensor and one controller per intersection), run the episode, report, shut down.
    Run(RunArgs),
    /// Time the simulator on the benchmark roadnets and generated grids; writes a report.
    BenchEngine(BenchEngineArgs),
    /// Benchmark the recovery decoders on vehicle matrices sampled from simulation.
    BenchRecovery(BenchRecoveryArgs),
    /// Generate scenarios.
    #[command(subcommand)]
    Scenario(ScenarioCommand),
    /// Generate the pre-shared keys of a deployment's intersections (`<out>/<id>.key`).
    Keygen(KeygenArgs),
    /// Generate a CA and per-node certificates for zenoh over mutual TLS (deploy/TLS.md).
    Certs(crate::certs::CertsArgs),
    /// Replay a recording through fresh controllers and print (or compare) their decisions.
    /// Exit code: 0 identical, 1 a decision differs, 2 could not replay, 3 stopped at damage.
    Replay(ReplayArgs),
}

/// `fuzzylight keygen`.
#[derive(Debug, Args)]
pub struct KeygenArgs {
    /// Number of intersections (keys 0..N).
    #[arg(long)]
    pub intersections: u32,
    /// Directory for the key files (created; files are mode 600).
    #[arg(long)]
    pub out: PathBuf,
    /// Derive the keys from this seed (reproducible test topologies only).
    #[arg(long)]
    pub seed: Option<u64>,
}

/// `fuzzylight bench`.
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Roadnet JSON (CityFlow format); with --flow. Default: the embedded City1 scenario.
    #[arg(long, requires = "flow")]
    pub roadnet: Option<PathBuf>,
    /// Flow JSON (CityFlow format); with --roadnet.
    #[arg(long, requires = "roadnet")]
    pub flow: Option<PathBuf>,
    /// Controller: a baseline or FuzzyLight (or one of its ablations).
    #[arg(long, value_enum, default_value_t = NamedStrategy::Baseline(BaselineKind::MaxPressure))]
    pub controller: NamedStrategy,
    /// Engine steps (seconds at the 1 s interval).
    #[arg(long, default_value_t = 3600)]
    pub steps: u64,
    /// World seed (CityFlow's mt19937 seed).
    #[arg(long, default_value_t = 0)]
    pub seed: u32,
    /// Print exactly one JSON object on stdout instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Noise on the link: `none`, `gaussian:S` or `uniform:S` (S = 1 is the paper's max scale).
    /// FuzzyLight's y gets scale S·1; a baseline's features get σ_b = S · --feature-sigma.
    #[arg(long, default_value = "none")]
    pub noise: NoiseModel,
    /// σ_b per unit of noise scale on the baselines' features (METHOD.md: 7).
    #[arg(long, default_value_t = 7.0)]
    pub feature_sigma: f64,
    /// Seed of the link noise draws.
    #[arg(long, default_value_t = 0)]
    pub noise_seed: u64,
    /// A trained FuzzyLight checkpoint directory (from `fuzzylight train`); FuzzyLight
    /// controllers without one run an untrained agent initialised from --seed.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Recovery decoder of FuzzyLight: fista (default), bpdn (clarabel), least-squares.
    #[arg(long, value_enum)]
    pub recovery: Option<RecoveryMethod>,
    /// Link faults of the channel.
    #[command(flatten)]
    pub link: LinkArgs,
    /// Record the episode (detections, messages as received, statuses, decisions) to FILE.
    #[arg(long, value_name = "FILE", conflicts_with = "key_dir")]
    pub record: Option<PathBuf>,
    /// Pre-shared keys (`fuzzylight keygen --out DIR`), one per intersection: sensors, channel
    /// and controllers seal and check every message, and A's seed comes from the key (the
    /// in-process twin of a keyed deployment).
    #[arg(long)]
    pub key_dir: Option<PathBuf>,
}

/// `fuzzylight replay`.
#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// The recording (from `bench --record` or `run --record`).
    pub file: PathBuf,
    /// Simulated seconds per wall second (1: as recorded).
    #[arg(long, default_value_t = 1.0, conflicts_with = "as_fast_as_possible")]
    pub speed: f64,
    /// No pacing.
    #[arg(long)]
    pub as_fast_as_possible: bool,
    /// Check every decision against the recorded one; exit 1 at a difference.
    #[arg(long)]
    pub compare: bool,
    /// Replay only this intersection (its index).
    #[arg(long)]
    pub intersection: Option<u32>,
    /// Replay with this checkpoint instead of the recorded one.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// What to feed the controllers: `received` (the messages as received: y and features
    /// after the link) or `detections` (through a fresh sensor and the recorded link noise).
    #[arg(long, value_enum, default_value_t = ReplayFrom::Received)]
    pub from: ReplayFrom,
    /// Print only the summary, not every decision.
    #[arg(long)]
    pub quiet: bool,
}

/// `fuzzylight run`.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// Roadnet JSON; with --flow. Default: the embedded City1 scenario.
    #[arg(long, requires = "flow")]
    pub roadnet: Option<PathBuf>,
    /// Flow JSON; with --roadnet.
    #[arg(long, requires = "roadnet")]
    pub flow: Option<PathBuf>,
    /// Controller: any bench controller (FuzzyLight runs the shipped checkpoint unless
    /// --model is given).
    #[arg(long, value_enum, default_value_t = NamedStrategy::FuzzyLight(Variant::Full))]
    pub controller: NamedStrategy,
    /// DDPG checkpoint directory for the FuzzyLight controllers (default: the shipped
    /// city1-gaussian1).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Noise on the link.
    #[arg(long, default_value = "gaussian:1.0")]
    pub noise: NoiseModel,
    /// lockstep (bit-for-bit the in-process run) or realtime.
    #[arg(long, default_value = "lockstep")]
    pub mode: TimeMode,
    /// Real-time speed factor.
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Steps.
    #[arg(long, default_value_t = 3600)]
    pub steps: u64,
    /// World seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u32,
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
    /// Record the run (y and features as the controllers receive them, detections, statuses,
    /// decisions) to FILE; lockstep only.
    #[arg(long, value_name = "FILE")]
    pub record: Option<PathBuf>,
}

/// Link faults of the simulated channel (all off by default; seeded by --link-seed).
#[derive(Debug, Clone, Args)]
pub struct LinkArgs {
    /// Probability that a sensor message is lost.
    #[arg(long, default_value_t = 0.0)]
    pub loss: f64,
    /// Fixed link delay, simulated seconds.
    #[arg(long, default_value_t = 0.0)]
    pub delay: f64,
    /// Extra delay uniform in [0, jitter), simulated seconds (reorders messages).
    #[arg(long, default_value_t = 0.0)]
    pub jitter: f64,
    /// Probability that a delivered message is delivered twice.
    #[arg(long, default_value_t = 0.0)]
    pub duplicate: f64,
    /// An outage of every link, `START-END` in simulated seconds (repeatable).
    #[arg(long, value_name = "START-END")]
    pub outage: Vec<String>,
    /// Seed of the link-fault draws.
    #[arg(long, default_value_t = 0)]
    pub link_seed: u64,
}

impl LinkArgs {
    /// The link configuration, validated.
    pub fn config(&self) -> Result<fuzzylight_channel_sim::LinkConfig> {
        let mut disconnections = Vec::new();
        for w in &self.outage {
            let parsed = w
                .split_once('-')
                .and_then(|(a, b)| Some((a.trim().parse().ok()?, b.trim().parse().ok()?)));
            let Some((start, end)) = parsed else {
                anyhow::bail!("--outage {w:?}: expected START-END in seconds, e.g. 600-900");
            };
            disconnections.push(fuzzylight_channel_sim::Window { start, end });
        }
        let config = fuzzylight_channel_sim::LinkConfig {
            loss: self.loss,
            delay: self.delay,
            jitter: self.jitter,
            duplicate: self.duplicate,
            disconnections,
            seed: self.link_seed,
        };
        config.validate()?;
        Ok(config)
    }
}

/// `fuzzylight train`.
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// Roadnet JSON; with --flow. Default: the embedded City1 scenario.
    #[arg(long, requires = "flow")]
    pub roadnet: Option<PathBuf>,
    /// Flow JSON; with --roadnet.
    #[arg(long, requires = "roadnet")]
    pub flow: Option<PathBuf>,
    /// Rounds (exploring episode + training pass + evaluation episode each).
    #[arg(long, default_value_t = 50)]
    pub rounds: u32,
    /// Variant: fuzzylight, fuzzylight-cycle, fuzzylight-raw, fuzzylight-no-attention.
    #[arg(long, value_enum, default_value_t = NamedStrategy::FuzzyLight(Variant::Full))]
    pub controller: NamedStrategy,
    /// Noise on the link (as for bench).
    #[arg(long, default_value = "none")]
    pub noise: NoiseModel,
    /// Seed of the agent, the exploration, the world and the noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Steps per episode.
    #[arg(long, default_value_t = 3600)]
    pub steps: u64,
    /// Continue training from this checkpoint.
    #[arg(long)]
    pub resume: Option<PathBuf>,
    /// Output directory: checkpoint, rounds.csv, training_curve.png.
    #[arg(long)]
    pub out: PathBuf,
}

/// `fuzzylight bench-engine`.
#[derive(Debug, Args)]
pub struct BenchEngineArgs {
    /// Steps per scenario.
    #[arg(long, default_value_t = 3600)]
    pub steps: u64,
    /// Where the JSON report goes.
    #[arg(long, default_value = "target/bench-engine.json")]
    pub out: PathBuf,
}

/// `fuzzylight bench-recovery`.
#[derive(Debug, Args)]
pub struct BenchRecoveryArgs {
    /// Datasets directory (with `cityflow/jinan_3_4/`); default `FUZZYLIGHT_DATASETS`, else the
    /// repository's `data/`. Without JiNan1 the embedded City1 scenario is used.
    #[arg(long)]
    pub datasets: Option<PathBuf>,
    /// Vehicle matrices to sample.
    #[arg(long, default_value_t = 2000)]
    pub samples: usize,
    /// Also run z = 4, 6, 8, 12, 16 (slower).
    #[arg(long)]
    pub sweep: bool,
    /// Samples of the knob sweep (kappa, lambda) that runs when a target fails (0, the default, disables it).
    #[arg(long, default_value_t = 0)]
    pub tune_samples: usize,
    /// Where the JSON report goes.
    #[arg(long, default_value = "target/bench-recovery.json")]
    pub out: PathBuf,
}

/// `fuzzylight scenario ...`.
#[derive(Debug, Subcommand)]
pub enum ScenarioCommand {
    /// A rows × cols grid with the benchmark roadnets' conventions and Poisson demand.
    Grid(GridArgs),
}

/// `fuzzylight scenario grid`.
#[derive(Debug, Args)]
pub struct GridArgs {
    /// Rows of intersections.
    #[arg(long)]
    pub rows: usize,
    /// Columns of intersections.
    #[arg(long)]
    pub cols: usize,
    /// Spacing of the columns: length of the east–west roads (m).
    #[arg(long, default_value_t = 400.0)]
    pub ew_length: f64,
    /// Spacing of the rows: length of the north–south roads (m).
    #[arg(long, default_value_t = 800.0)]
    pub ns_length: f64,
    /// Demand profile: `start-end:veh_per_hour,...[;left=L,through=T,right=R]`, or JSON, or
    /// `@FILE` to read either from a file. Default: City1's peak/normal/off-peak hour.
    #[arg(long)]
    pub demand: Option<String>,
    /// Seed of the arrivals and turns.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output directory (created); writes roadnet.json and flow.json.
    #[arg(long)]
    pub out: PathBuf,
}

/// Installs the tracing subscriber (stderr; plain text or JSON), filtered by `RUST_LOG`.
pub fn init_tracing(json: bool) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn"));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    if json {
        let _ = builder.json().try_init();
    } else {
        let _ = builder.try_init();
    }
}

/// Runs a parsed command line.
pub fn run(cli: Cli) -> Result<ExitCode> {
    match cli.command {
        Command::Bench(args) => bench(&args),
        Command::Train(args) => train(&args),
        Command::Run(args) => run_deployment(&args),
        Command::Scenario(ScenarioCommand::Grid(args)) => scenario_grid(&args),
        Command::Keygen(args) => {
            let keys = crate::keys::generate(args.intersections, args.seed)?;
            let paths = crate::keys::write(&args.out, &keys)?;
            println!(
                "wrote {} keys (mode 600) into {}",
                paths.len(),
                args.out.display()
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::Certs(args) => {
            for path in crate::certs::run(&args)? {
                println!("{}", path.display());
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Replay(args) => replay(&args),
        Command::BenchEngine(args) => {
            let (timings, notes) =
                crate::engine_bench::run(&fuzzylight_sim_world::data::datasets_dir(), args.steps)?;
            crate::engine_bench::report(&timings, &notes, &args.out)?;
            Ok(ExitCode::SUCCESS)
        }
        Command::BenchRecovery(args) => {
            crate::recovery_bench::run(&crate::recovery_bench::BenchOptions {
                datasets: args
                    .datasets
                    .unwrap_or_else(fuzzylight_sim_world::data::datasets_dir),
                samples: args.samples,
                sweep: args.sweep,
                tune_samples: args.tune_samples,
                out: args.out,
            })?;
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn bench(args: &BenchArgs) -> Result<ExitCode> {
    let scenario = Scenario::from_args(args.roadnet.as_deref(), args.flow.as_deref())?;
    let controller = args.controller;
    let options = WorldOptions {
        seed: args.seed,
        ..WorldOptions::default()
    };
    let mut world = scenario.load(options)?;
    let mut config = EpisodeConfig {
        steps: args.steps,
        ..EpisodeConfig::default()
    };
    config.noise = noise_config(args.noise, args.feature_sigma, args.noise_seed)?;
    config.link = args.link.config()?;
    if let Some(dir) = &args.key_dir {
        config.keys = crate::keys::load(dir, world.signals().len() as u32)?;
    }
    if let Some(method) = args.recovery {
        config.fuzzy.recovery.method = method;
    }
    let mut agent = agent_for(&controller, args.model.as_deref(), u64::from(args.seed))?;
    let mut recorder = args.record.as_deref().map(|path| {
        let source = agent
            .as_ref()
            .map_or(AgentSource::None, |(_, source)| source.clone());
        let setup = RecordedSetup::of_episode(&controller, args.seed, &config, source);
        BenchRecorder::new(path, setup, &scenario.name(), args.steps)
    });
    let learning = agent.as_mut().map(|(agent, _)| Learning {
        agent,
        explore_seed: None,
        learn: false,
    });
    let result = run_episode_tapped(
        &mut world,
        &scenario.name(),
        args.seed,
        &controller,
        &config,
        learning,
        recorder.as_mut().map(|r| r as &mut dyn EpisodeTap),
    )?;
    if let (Some(recorder), Some(path)) = (recorder, &args.record) {
        let records = recorder.finish()?;
        eprintln!("recorded {records} records to {}", path.display());
    }
    if args.json {
        println!("{}", serde_json::to_string(&result)?);
    } else {
        print_table(&[result]);
    }
    Ok(ExitCode::SUCCESS)
}

/// Prints results as a readable table.
pub fn print_table(results: &[EpisodeResult]) {
    println!(
        "{:<16} {:<20} {:>9} {:>10} {:>10} {:>8} {:>7} {:>7} {:>6} {:>8}",
        "scenario",
        "controller",
        "log ATT",
        "engine ATT",
        "throughput",
        "vehicles",
        "stops",
        "queue",
        "viol.",
        "wall s"
    );
    for r in results {
        println!(
            "{:<16} {:<20} {:>9.2} {:>10.2} {:>10} {:>8} {:>7.2} {:>7.2} {:>6} {:>8.3}",
            r.scenario,
            r.controller,
            r.metrics.log_att,
            r.metrics.engine_att,
            r.metrics.throughput,
            r.metrics.vehicles,
            r.metrics.stops_per_vehicle,
            r.metrics.mean_queue,
            r.metrics.clearance_violations,
            r.wall_seconds
        );
    }
}

/// The link's value noise from `--noise` and σ_b per scale.
pub fn noise_config(model: NoiseModel, feature_sigma: f64, seed: u64) -> Result<NoiseConfig> {
    let config = NoiseConfig {
        model,
        feature_sigma_per_scale: feature_sigma,
        seed,
    };
    Noise::new(config)
        .with_context(|| format!("--noise {model} --feature-sigma {feature_sigma}"))?;
    Ok(config)
}

fn train(args: &TrainArgs) -> Result<ExitCode> {
    let scenario = Scenario::from_args(args.roadnet.as_deref(), args.flow.as_deref())?;
    let variant = match args.controller {
        NamedStrategy::FuzzyLight(v) if v.learns() => v,
        other => anyhow::bail!(
            "--controller {}: only FuzzyLight variants with a learned duration train",
            other.name()
        ),
    };
    let mut episode = EpisodeConfig {
        steps: args.steps,
        ..EpisodeConfig::default()
    };
    episode.noise = noise_config(args.noise, 7.0, args.seed)?;
    let opts = crate::train::TrainOptions {
        scenario,
        rounds: args.rounds,
        variant,
        episode,
        seed: args.seed,
        resume: args.resume.clone(),
        out: args.out.clone(),
        progress: std::io::IsTerminal::is_terminal(&std::io::stderr()),
    };
    let records = crate::train::train(&opts)?;
    let (mean, std) = crate::train::last_rounds_summary(&records, 10);
    println!(
        "trained {} rounds; evaluation log-ATT over the last {} rounds: {mean:.2} ± {std:.2}",
        records.len(),
        records.len().min(10)
    );
    println!(
        "checkpoint, rounds.csv and training_curve.png in {}",
        args.out.display()
    );
    Ok(ExitCode::SUCCESS)
}

fn run_deployment(args: &RunArgs) -> Result<ExitCode> {
    use crate::launcher::{LaunchOptions, NodePrograms, print_launch_table};
    let mut opts = LaunchOptions::new(NodePrograms::beside_current_exe()?);
    opts.scenario = Scenario::from_args(args.roadnet.as_deref(), args.flow.as_deref())?;
    opts.controller = args.controller;
    opts.model = args.model.clone();
    if !opts.in_process.contains(&opts.controller) {
        opts.in_process.insert(0, opts.controller);
    }
    opts.noise = noise_config(args.noise, 7.0, 0)?.model;
    opts.link = args.link.config()?;
    opts.key_dir = args.key_dir.clone();
    opts.tls = args.tls;
    opts.mode = args.mode;
    opts.speed = args.speed;
    opts.steps = args.steps;
    opts.seed = args.seed;
    opts.group_size = args.group_size;
    opts.record = args.record.clone();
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
    let result = crate::launcher::run_deployment(opts)?;
    if args.json {
        println!("{}", serde_json::to_string(&result.distributed)?);
    } else {
        print_launch_table(&result);
    }
    Ok(ExitCode::SUCCESS)
}

fn read_arg_or_file(value: &str) -> Result<String> {
    match value.strip_prefix('@') {
        Some(path) => std::fs::read_to_string(path).with_context(|| format!("reading {path}")),
        None => Ok(value.to_owned()),
    }
}

fn scenario_grid(args: &GridArgs) -> Result<ExitCode> {
    let spec = GridSpec {
        rows: args.rows,
        cols: args.cols,
        ew_length: args.ew_length,
        ns_length: args.ns_length,
    };
    let demand = match &args.demand {
        Some(text) => DemandProfile::parse(&read_arg_or_file(text)?).context("parsing --demand")?,
        None => DemandProfile::default(),
    };
    let roadnet = fuzzylight_sim_world::scenario::generate_roadnet(&spec)?;
    let flow = fuzzylight_sim_world::scenario::generate_flows(&spec, &demand, args.seed)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    write(&args.out.join("roadnet.json"), &roadnet)?;
    write(&args.out.join("flow.json"), &flow)?;
    println!(
        "wrote {} and {}",
        args.out.join("roadnet.json").display(),
        args.out.join("flow.json").display()
    );
    Ok(ExitCode::SUCCESS)
}

fn write(path: &Path, text: &str) -> Result<()> {
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

fn replay(args: &ReplayArgs) -> Result<ExitCode> {
    let pace = if args.as_fast_as_possible {
        Pace::AsFastAsPossible
    } else if args.speed.is_finite() && args.speed > 0.0 {
        Pace::Speed(args.speed)
    } else {
        anyhow::bail!("--speed {}: expected a positive factor", args.speed)
    };
    let from = args.from;
    let options = ReplayOptions {
        path: args.file.clone(),
        pace,
        compare: args.compare,
        intersection: args.intersection,
        model: args.model.clone(),
        from,
        print: !args.quiet,
    };
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    match crate::recording::replay(&options, &mut out) {
        Ok(report) => {
            use std::io::Write;
            let _ = out.flush();
            crate::recording::summarise(&report, &options, &mut std::io::stderr());
            Ok(ExitCode::from(crate::recording::exit_code(&report)))
        }
        Err(e) => {
            let what = match &e {
                ReplayError::Io { .. } | ReplayError::Open { .. } => "cannot read the recording",
                ReplayError::Setup(_) => "cannot replay the recording",
            };
            eprintln!("error: {what}: {e}");
            Ok(ExitCode::from(2))
        }
    }
}
