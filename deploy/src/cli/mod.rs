//! Command-line interface of `fuzzylight`: the parser, the subcommand dispatch and the tracing
//! setup. Each subcommand's arguments and body are in the module named after it (`run` in
//! [`deployment`], `keygen` and `certs` in [`provision`]); the argument groups several of them
//! share are in [`args`].

pub mod args;
pub mod bench;
pub mod bench_engine;
pub mod bench_recovery;
pub mod deployment;
pub mod layout;
pub mod paper;
pub mod provision;
pub mod replay;
pub mod scenario;
pub mod train;

use std::process::ExitCode;

use anyhow::Result;
use clap::{Parser, Subcommand};
use fuzzylight_sim_world::scenario::Embedded;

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
    Bench(bench::BenchArgs),
    /// The paper's tables (noise-free and under Gaussian s = 1) and FuzzyLight's noise sweeps:
    /// every method trained and evaluated per dataset; writes tables.md, results.json, charts.
    Paper(paper::PaperArgs),
    /// Train FuzzyLight's duration agent by the paper's round protocol.
    Train(train::TrainArgs),
    /// Start a whole deployment as separate processes on this machine (world, channel, one
    /// sensor and one controller per intersection), run the episode, report, shut down.
    Run(deployment::RunArgs),
    /// Time the simulator on the benchmark roadnets and generated grids; writes a report.
    BenchEngine(bench_engine::BenchEngineArgs),
    /// Benchmark the recovery decoders on vehicle matrices sampled from simulation.
    BenchRecovery(bench_recovery::BenchRecoveryArgs),
    /// Show every signalised intersection of a roadnet as controllers see it: lanes,
    /// movements, green and clearance phases, and why one is left uncontrolled.
    Layout(layout::LayoutArgs),
    /// Generate scenarios.
    #[command(subcommand)]
    Scenario(scenario::ScenarioCommand),
    /// Generate the pre-shared keys of a deployment's intersections (`<out>/<id>.key`).
    Keygen(provision::KeygenArgs),
    /// Generate a CA and per-node certificates for zenoh over mutual TLS (deploy/TLS.md).
    Certs(crate::certs::CertsArgs),
    /// Replay a recording through fresh controllers and print (or compare) their decisions.
    /// Exit code: 0 identical, 1 a decision differs, 2 could not replay, 3 stopped at damage.
    Replay(replay::ReplayArgs),
}

/// Installs the tracing subscriber (stderr; plain text or JSON), filtered by `RUST_LOG`, as the
/// node binaries do.
pub use fuzzylight_runtime::telemetry::init_tracing;

/// Runs a parsed command line.
pub fn run(cli: Cli) -> Result<ExitCode> {
    match cli.command {
        Command::Bench(args) => bench::execute(&args),
        Command::Train(args) => train::execute(&args),
        Command::Paper(args) => paper::execute(&args),
        Command::Run(args) => deployment::execute(&args),
        Command::BenchEngine(args) => bench_engine::execute(&args),
        Command::BenchRecovery(args) => bench_recovery::execute(args),
        Command::Layout(args) => layout::execute(&args),
        Command::Scenario(scenario::ScenarioCommand::Grid(args)) => scenario::grid(&args),
        Command::Scenario(scenario::ScenarioCommand::City1(args)) => {
            scenario::embedded(Embedded::City1, &args)
        }
        Command::Scenario(scenario::ScenarioCommand::City2(args)) => {
            scenario::embedded(Embedded::City2, &args)
        }
        Command::Keygen(args) => provision::keygen(&args),
        Command::Certs(args) => provision::certs(&args),
        Command::Replay(args) => replay::execute(&args),
    }
}
