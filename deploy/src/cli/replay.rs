//! `fuzzylight replay`: a recording through fresh controllers
//! ([`fuzzylight_harness::recording::replay`]), or with `--into-nodes` its detections through
//! real sensor, channel and controller node processes over iceoryx2 and zenoh
//! ([`crate::node_replay`]); the exit code says how it compared.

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
    /// Feed the recorded detections to real node processes, as on a roadside unit: each
    /// intersection's detections into its iceoryx2 detector service, read by a `sensor-node`
    /// (`source = iceoryx2`), through `channel-sim` to a `controller-node`; this process plays
    /// the world from the recording (statuses, layouts, due steps). With `--compare` the
    /// nodes' decisions and the messages the channel delivers are checked against the
    /// recorded ones. The node binaries are the ones beside this executable.
    #[arg(long, conflicts_with = "intersection")]
    pub into_nodes: bool,
    /// With `--into-nodes`: the nodes' configs and logs go here (kept); default: a fresh
    /// directory under the temp dir, removed after an identical replay.
    #[arg(long, requires = "into_nodes")]
    pub log_dir: Option<PathBuf>,
    /// With `--into-nodes`: seconds a due controller may take to answer a step.
    #[arg(long, default_value_t = 10.0, requires = "into_nodes")]
    pub answer_timeout: f64,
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
    if args.into_nodes {
        return execute_into_nodes(args, pace);
    }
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
            if let Some(kb) = peak_resident_kb() {
                // The replay holds a few steps of records, not the file: this says how much.
                eprintln!("peak resident memory: {} MB", kb / 1024);
            }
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

/// This process's peak resident memory (`VmHWM` of /proc/self/status), kB.
fn peak_resident_kb() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))?
        .trim()
        .trim_end_matches("kB")
        .trim()
        .parse()
        .ok()
}

/// When the recording's checkpoint directory is gone and its digest is a shipped checkpoint's:
/// a temporary directory holding that checkpoint (removed after the replay) and the model in it.
fn shipped_stand_in(file: &std::path::Path) -> Result<Option<(PathBuf, PathBuf)>> {
    use fuzzylight_harness::recording::{AgentSource, RecordedSetup};
    // Unreadable files are the replay's to report, with its exit code.
    let Ok(reader) = fuzzylight_harness::recording::open_recording(file) else {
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

/// `fuzzylight replay --into-nodes`.
fn execute_into_nodes(args: &ReplayArgs, pace: Pace) -> Result<ExitCode> {
    use crate::node_replay::{
        NodeReplayOptions, exit_code as nodes_exit_code, replay_into_nodes, summarise_nodes,
    };
    if args.from == ReplayFrom::Received {
        eprintln!(
            "error: --into-nodes feeds the recorded detections to sensor nodes: it replays \
             --from detections, not --from received"
        );
        return Ok(ExitCode::from(2));
    }
    if !(args.answer_timeout.is_finite() && args.answer_timeout > 0.0) {
        eprintln!(
            "error: --answer-timeout {}: expected a positive number of seconds",
            args.answer_timeout
        );
        return Ok(ExitCode::from(2));
    }
    let shipped = match &args.model {
        Some(_) => None,
        None => shipped_stand_in(&args.file)?,
    };
    let programs = crate::launcher::NodePrograms::beside_current_exe()?;
    let mut options = NodeReplayOptions::new(&args.file, programs);
    options.pace = pace;
    options.compare = args.compare;
    options.print = !args.quiet;
    options.model = args
        .model
        .clone()
        .or_else(|| shipped.as_ref().map(|(_, dir)| dir.clone()));
    options.log_dir = args.log_dir.clone();
    options.answer_timeout = std::time::Duration::from_secs_f64(args.answer_timeout);
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    let result = replay_into_nodes(&options, &mut out);
    if let Some((tmp, _)) = shipped {
        let _ = std::fs::remove_dir_all(tmp);
    }
    match result {
        Ok(report) => {
            let _ = out.flush();
            summarise_nodes(&report, &options, &mut std::io::stderr());
            if let Some(kb) = peak_resident_kb() {
                // This process (the stand-in world), not the nodes it started.
                eprintln!("peak resident memory: {} MB", kb / 1024);
            }
            let code = nodes_exit_code(&report);
            if code == 0 && args.log_dir.is_none() {
                // Nothing to look at after an identical replay: leave no directory behind.
                let _ = std::fs::remove_dir_all(&report.log_dir);
            } else {
                eprintln!("the nodes' configs and logs: {}", report.log_dir.display());
            }
            Ok(ExitCode::from(code))
        }
        Err(e) => {
            let what = match &e {
                ReplayError::Io { .. } | ReplayError::Open { .. } => "cannot read the recording",
                ReplayError::Setup(_) => "cannot replay the recording into the nodes",
            };
            eprintln!("error: {what}: {e}");
            Ok(ExitCode::from(2))
        }
    }
}
