//! `fuzzylight replay`: a recording through fresh controllers
//! ([`fuzzylight_harness::recording::replay`]); the exit code says how it compared.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::Args;
use fuzzylight_harness::recording::{
    Pace, ReplayError, ReplayFrom, ReplayOptions, exit_code, replay, summarise,
};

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

/// Runs `fuzzylight replay`: exit 0 identical, 1 differs, 2 could not replay, 3 stopped at
/// damage.
pub fn execute(args: &ReplayArgs) -> Result<ExitCode> {
    let pace = if args.as_fast_as_possible {
        Pace::AsFastAsPossible
    } else if args.speed.is_finite() && args.speed > 0.0 {
        Pace::Speed(args.speed)
    } else {
        anyhow::bail!("--speed {}: expected a positive factor", args.speed)
    };
    let options = ReplayOptions {
        path: args.file.clone(),
        pace,
        compare: args.compare,
        intersection: args.intersection,
        model: args.model.clone(),
        from: args.from,
        print: !args.quiet,
    };
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    match replay(&options, &mut out) {
        Ok(report) => {
            let _ = out.flush();
            summarise(&report, &options, &mut std::io::stderr());
            Ok(ExitCode::from(exit_code(&report)))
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
