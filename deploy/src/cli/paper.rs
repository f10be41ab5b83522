//! `fuzzylight paper`: the paper's tables ([`crate::paper`]).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::Args;
use fuzzylight_harness::experiment::NamedStrategy;
use fuzzylight_harness::train::Progress;

use crate::paper::{PaperDataset, PaperOptions, Sweeps, paper};

/// `fuzzylight paper`.
#[derive(Debug, Args)]
pub struct PaperArgs {
    /// Training rounds of each learning method (the paper's protocol is 50).
    #[arg(long, default_value_t = 20)]
    pub rounds: u32,
    /// Datasets, comma-separated: jinan1, jinan2, jinan3, hangzhou1, hangzhou2, city1, city2.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "jinan1,jinan2,jinan3,hangzhou1,hangzhou2,city1,city2"
    )]
    pub datasets: Vec<PaperDataset>,
    /// Methods, comma-separated (default: every baseline, FuzzyLight and its ablations).
    #[arg(long, value_delimiter = ',', value_enum)]
    pub methods: Vec<NamedStrategy>,
    /// Where FuzzyLight's noise sweeps run.
    #[arg(long, value_enum, default_value_t = Sweeps::Jinan1)]
    pub sweeps: Sweeps,
    /// Processes at a time (default: the number of cores).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Keep the finished cells in OUT and run only the missing ones.
    #[arg(long)]
    pub resume: bool,
    /// Seed of the agents, the exploration and the noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Steps per episode.
    #[arg(long, default_value_t = 3600)]
    pub steps: u64,
    /// Output directory: tables.md, results.json, the charts, and the runs behind them.
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs `fuzzylight paper`.
pub fn execute(args: &PaperArgs) -> Result<ExitCode> {
    let methods = if args.methods.is_empty() {
        NamedStrategy::ALL.to_vec()
    } else {
        args.methods.clone()
    };
    let jobs = args
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, usize::from));
    let opts = PaperOptions {
        exe: std::env::current_exe().context("locating the fuzzylight executable")?,
        rounds: args.rounds,
        datasets: args.datasets.clone(),
        methods,
        sweeps: args.sweeps,
        jobs,
        resume: args.resume,
        out: args.out.clone(),
        progress: Progress::for_stderr(),
        seed: args.seed,
        steps: args.steps,
    };
    let summary = paper(&opts)?;
    println!(
        "{} cells ({} jobs run, {} reused) in {:.0} s; tables.md, results.json and the charts in {}",
        summary.cells.len(),
        summary.ran,
        summary.reused,
        summary.wall_seconds,
        args.out.display()
    );
    Ok(ExitCode::SUCCESS)
}
