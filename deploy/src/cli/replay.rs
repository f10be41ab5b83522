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
    /// after the link) or `detections` (through a fresh sensor and the recorded link noise);
    /// `auto`: `received`, but `detections` for a keyed recording of a controller that reads y
    /// (its A came from the pair's key, which a recording does not hold).
    #[arg(long, value_enum, default_value_t = ReplayFrom::Auto)]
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
    // A run of a shipped checkpoint recorded the temporary directory `run` wrote it into and
    // removed: the same checkpoint, compiled into this binary, stands in for it.
    let shipped = match &args.model {
        Some(_) => None,
        None => shipped_stand_in(&args.file)?,
    };
    let options = ReplayOptions {
        path: args.file.clone(),
        pace,
        compare: args.compare,
        intersection: args.intersection,
        model: args
            .model
            .clone()
            .or_else(|| shipped.as_ref().map(|(_, dir)| dir.clone())),
        from: args.from,
        print: !args.quiet,
    };
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    let result = replay(&options, &mut out);
    if let Some((tmp, _)) = shipped {
        let _ = std::fs::remove_dir_all(tmp);
    }
    match result {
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

/// When the recording's checkpoint directory is gone and its digest is a shipped checkpoint's:
/// a temporary directory holding that checkpoint (removed after the replay) and the model in it.
fn shipped_stand_in(file: &std::path::Path) -> Result<Option<(PathBuf, PathBuf)>> {
    use fuzzylight_harness::recording::{AgentSource, RecordedSetup};
    // Unreadable files are the replay's to report, with its exit code.
    let Ok(bytes) = std::fs::read(file) else {
        return Ok(None);
    };
    let Ok(reader) = fuzzylight_proto::recording::Reader::open(&bytes) else {
        return Ok(None);
    };
    let Ok(setup) = RecordedSetup::decode(&reader.header().config) else {
        return Ok(None);
    };
    let AgentSource::Checkpoint { dir, digest } = &setup.agent else {
        return Ok(None);
    };
    if std::path::Path::new(dir).exists() {
        return Ok(None);
    }
    let tmp = std::env::temp_dir().join(format!("fuzzylight-replay-{}", std::process::id()));
    match crate::models::write_shipped_model_with_digest(digest, &tmp)? {
        Some(model) => {
            eprintln!(
                "note: the recorded model {dir} is gone; its checkpoint is the shipped one \
                 (same digest), which this replay uses"
            );
            Ok(Some((tmp, model)))
        }
        None => {
            let _ = std::fs::remove_dir_all(&tmp);
            Ok(None)
        }
    }
}
