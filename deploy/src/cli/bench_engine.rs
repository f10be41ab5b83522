//! `fuzzylight bench-engine`: the simulator's speed ([`fuzzylight_harness::engine_bench`]).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::Args;
use fuzzylight_harness::engine_bench;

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

/// Runs `fuzzylight bench-engine` on the datasets of [`fuzzylight_sim_world::data`].
pub fn execute(args: &BenchEngineArgs) -> Result<ExitCode> {
    let datasets = fuzzylight_sim_world::data::datasets_dir();
    let (timings, notes) = engine_bench::run(&datasets, args.steps)?;
    engine_bench::report(&timings, &notes, &args.out)?;
    Ok(ExitCode::SUCCESS)
}
