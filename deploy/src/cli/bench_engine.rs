//! `fuzzylight bench-engine`: the simulator's speed ([`fuzzylight_harness::engine_bench`]).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::Args;
use fuzzylight_harness::engine_bench::{self, BenchOptions};

/// `fuzzylight bench-engine`.
#[derive(Debug, Args)]
pub struct BenchEngineArgs {
    /// Steps per scenario.
    #[arg(long, default_value_t = 3600)]
    pub steps: u64,
    /// Only this scenario (repeatable): jinan1, hangzhou1, city1-default, grid-10x10-s7,
    /// grid-7x28-s7, grid-16x16-s7.
    #[arg(long = "scenario")]
    pub scenarios: Vec<String>,
    /// Also run with these thread counts (comma-separated, e.g. `2,4`) and report each one's
    /// speed-up over one thread; the run fails if a count ends in another state hash.
    #[arg(long, value_delimiter = ',', value_parser = clap::value_parser!(u64).range(1..=256))]
    pub threads: Vec<u64>,
    /// Also time each part of a step (a second, timed run per scenario).
    #[arg(long)]
    pub parts: bool,
    /// Where the JSON report goes.
    #[arg(long, default_value = "target/bench-engine.json")]
    pub out: PathBuf,
}

/// Runs `fuzzylight bench-engine` on the datasets of [`fuzzylight_sim_world::data`].
pub fn execute(args: &BenchEngineArgs) -> Result<ExitCode> {
    let datasets = fuzzylight_sim_world::data::datasets_dir();
    let options = BenchOptions {
        steps: args.steps,
        only: args.scenarios.clone(),
        threads: args.threads.iter().map(|&t| t as usize).collect(),
        parts: args.parts,
    };
    let (timings, notes) = engine_bench::run(&datasets, &options)?;
    engine_bench::report(&timings, &notes, &args.out)?;
    Ok(ExitCode::SUCCESS)
}
