//! `fuzzylight bench-recovery`: the recovery decoders on realistic vehicle matrices
//! ([`fuzzylight_harness::recovery_bench`]).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::Args;
use fuzzylight_harness::recovery_bench::{self, BenchOptions};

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
    /// Also sweep the fusion window (fused steps 3..15 × decay 1..0.7) of FISTA with the queue
    /// prior at z = 20 (slower).
    #[arg(long)]
    pub fuse_sweep: bool,
    /// Where the JSON report goes.
    #[arg(long, default_value = "target/bench-recovery.json")]
    pub out: PathBuf,
    /// Also print the report's rows as JSON on stdout (one object per row: z, noise, scale,
    /// solver, default, fuse, entry_exact, queue_error, phase_agree, phase_regret,
    /// decision_ms_mean, decision_ms_p99; latency rows carry the whole decision's times); the
    /// human report then goes to stderr.
    #[arg(long)]
    pub json: bool,
}

/// Runs `fuzzylight bench-recovery`.
pub fn execute(args: BenchRecoveryArgs) -> Result<ExitCode> {
    recovery_bench::run(&BenchOptions {
        datasets: args
            .datasets
            .unwrap_or_else(fuzzylight_sim_world::data::datasets_dir),
        samples: args.samples,
        sweep: args.sweep,
        tune_samples: args.tune_samples,
        fuse_sweep: args.fuse_sweep,
        out: args.out,
        json: args.json,
    })?;
    Ok(ExitCode::SUCCESS)
}
