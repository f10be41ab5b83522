//! `fuzzylight train`: the paper's round protocol — an exploring episode that collects
//! transitions, a training pass, an evaluation episode without exploration and without noise,
//! and (with `eval_noise`) one more under that noise — with one agent shared by every
//! intersection; writes the checkpoint, a per-round CSV, a PNG curve, and optionally the
//! checkpoints of the last rounds (`round-<k>/`, which `fuzzylight paper` evaluates).

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use fuzzylight_channel_sim::NoiseConfig;
use fuzzylight_controller_node::duration::{Agent, DdpgConfig};
use fuzzylight_controller_node::fuzzylight::Variant;
use fuzzylight_sim_world::Scenario;
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use crate::experiment::{
    EpisodeConfig, EpisodeResult, Learning, NamedStrategy, decision_steps_for, run_episode_with,
};
use crate::plot::Series;

/// A training run.
#[derive(Debug, Clone)]
pub struct TrainOptions {
    /// The scenario.
    pub scenario: Scenario,
    /// The agent's hyperparameters for a new agent (a resumed one keeps its checkpoint's):
    /// the variant's [`Variant::training_config`], or that with a `--ddpg` file's keys over it.
    pub ddpg: DdpgConfig,
    /// Rounds to train.
    pub rounds: u32,
    /// The variant trained (fuzzylight, fuzzylight-cycle, fuzzylight-no-attention, fuzzylight-raw).
    pub variant: Variant,
    /// The episode settings (noise, steps, sensors, recovery): the exploring episodes run
    /// under its noise.
    pub episode: EpisodeConfig,
    /// A second evaluation episode per round under this noise (`None`: only the noise-free
    /// one).
    pub eval_noise: Option<NoiseConfig>,
    /// Also save the agent after each of the last `keep_last` rounds to `out/round-<k>/`.
    pub keep_last: u32,
    /// Seed of the agent, the exploration and the world.
    pub seed: u64,
    /// Continue from this checkpoint instead of fresh weights.
    pub resume: Option<PathBuf>,
    /// Output directory.
    pub out: PathBuf,
    /// How progress is shown.
    pub progress: Progress,
}

/// How a long run shows its progress.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Progress {
    /// A progress bar (stderr is a terminal).
    Bar,
    /// One line on stderr per finished step (stderr is a file or a pipe).
    Lines,
    /// Nothing.
    Quiet,
}

impl Progress {
    /// A bar on a terminal, lines otherwise.
    pub fn for_stderr() -> Self {
        if std::io::IsTerminal::is_terminal(&std::io::stderr()) {
            Self::Bar
        } else {
            Self::Lines
        }
    }
}

/// One round's numbers: a line of `rounds.csv`.
#[derive(Debug, Clone, Serialize)]
pub struct RoundRecord {
    /// Round number, from 1 (continuing the checkpoint's count when resuming).
    pub round: u64,
    /// Log-ATT of the exploring episode.
    pub train_att: f64,
    /// Log-ATT of the evaluation episode.
    pub eval_att: f64,
    /// Engine ATT of the evaluation episode.
    pub eval_engine_att: f64,
    /// Vehicles that finished their trip in the evaluation episode.
    pub eval_throughput: u64,
    /// Log-ATT of the evaluation episode under `eval_noise` (NaN without one).
    pub noisy_eval_att: f64,
    /// Engine ATT of that episode (NaN without one).
    pub noisy_eval_engine_att: f64,
    /// Throughput of that episode (0 without one).
    pub noisy_eval_throughput: u64,
    /// Mean green of the evaluation episode, s.
    pub mean_duration: f64,
    /// Mean critic loss of the training pass (NaN before the buffer holds a batch).
    pub critic_loss: f32,
    /// Mean actor loss of the training pass.
    pub actor_loss: f32,
    /// Transitions collected in the exploring episode.
    pub transitions: u64,
}

/// Runs the protocol; returns the per-round records (also written to `out/rounds.csv`).
pub fn train(opts: &TrainOptions) -> Result<Vec<RoundRecord>> {
    let world_seed = u32::try_from(opts.seed & 0xffff_ffff).unwrap_or(0);
    let (mut agent, first_round) = match &opts.resume {
        Some(dir) => {
            let (agent, meta) = Agent::load(dir)
                .with_context(|| format!("loading checkpoint {}", dir.display()))?;
            (agent, meta.rounds_trained + 1)
        }
        None => {
            let config = opts.ddpg.clone();
            (
                Agent::new(config, opts.seed).context("creating the agent")?,
                1,
            )
        }
    };
    std::fs::create_dir_all(&opts.out)
        .with_context(|| format!("creating {}", opts.out.display()))?;
    let spec = NamedStrategy::FuzzyLight(opts.variant);
    let name = opts.scenario.name();
    let label = opts.scenario.label();
    let bar = if opts.progress == Progress::Bar {
        ProgressBar::new(u64::from(opts.rounds))
    } else {
        ProgressBar::hidden()
    };
    let started = std::time::Instant::now();
    bar.set_style(
        ProgressStyle::with_template(
            "{prefix} [{bar:30}] round {pos}/{len} {msg} ({elapsed}, eta {eta})",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.set_prefix("train");
    let csv_path = opts.out.join("rounds.csv");
    let mut csv = std::fs::File::create(&csv_path)
        .with_context(|| format!("creating {}", csv_path.display()))?;
    writeln!(
        csv,
        "round,train_att,eval_att,eval_engine_att,eval_throughput,noisy_eval_att,\
         noisy_eval_engine_att,noisy_eval_throughput,mean_duration,critic_loss,actor_loss,\
         transitions"
    )?;
    let mut records = Vec::new();
    for k in 0..u64::from(opts.rounds) {
        let round = first_round + k;
        let episode = |agent: &mut Agent,
                       explore: bool,
                       noise: Option<NoiseConfig>|
         -> Result<EpisodeResult> {
            let mut world = opts
                .scenario
                .load(opts.scenario.controlled_options(world_seed))?;
            // The decision grid in whole steps of the scenario's interval, as `bench` has it.
            let mut config = EpisodeConfig {
                decision_steps: decision_steps_for(world.interval()),
                ..opts.episode.clone()
            };
            if let Some(noise) = noise {
                config.noise = noise;
            }
            let learning = Learning {
                agent,
                explore_seed: explore.then_some(opts.seed.wrapping_add(round)),
                learn: explore,
            };
            run_episode_with(
                &mut world,
                &name,
                world_seed,
                &spec,
                &config,
                Some(learning),
            )
        };
        let explored = episode(&mut agent, true, None)
            .with_context(|| format!("round {round}: exploring episode"))?;
        let stats = agent.train_pass();
        let eval = episode(&mut agent, false, Some(NoiseConfig::default()))
            .with_context(|| format!("round {round}: evaluation episode"))?;
        let noisy = match opts.eval_noise {
            Some(noise) => Some(
                episode(&mut agent, false, Some(noise))
                    .with_context(|| format!("round {round}: noisy evaluation episode"))?,
            ),
            None => None,
        };
        let record = RoundRecord {
            round,
            train_att: explored.metrics.log_att,
            eval_att: eval.metrics.log_att,
            eval_engine_att: eval.metrics.engine_att,
            eval_throughput: eval.metrics.throughput,
            noisy_eval_att: noisy.as_ref().map_or(f64::NAN, |n| n.metrics.log_att),
            noisy_eval_engine_att: noisy.as_ref().map_or(f64::NAN, |n| n.metrics.engine_att),
            noisy_eval_throughput: noisy.as_ref().map_or(0, |n| n.metrics.throughput),
            mean_duration: eval.mean_green,
            critic_loss: stats.critic_loss,
            actor_loss: stats.actor_loss,
            transitions: explored.transitions,
        };
        writeln!(
            csv,
            "{},{},{},{},{},{},{},{},{:.3},{},{},{}",
            record.round,
            record.train_att,
            record.eval_att,
            record.eval_engine_att,
            record.eval_throughput,
            record.noisy_eval_att,
            record.noisy_eval_engine_att,
            record.noisy_eval_throughput,
            record.mean_duration,
            record.critic_loss,
            record.actor_loss,
            record.transitions
        )?;
        csv.flush()?;
        agent
            .save(&opts.out, &name)
            .with_context(|| format!("saving the checkpoint to {}", opts.out.display()))?;
        if k + u64::from(opts.keep_last) >= u64::from(opts.rounds) {
            let dir = opts.out.join(format!("round-{round}"));
            agent
                .save(&dir, &name)
                .with_context(|| format!("saving the checkpoint to {}", dir.display()))?;
        }
        let noisy_note = if record.noisy_eval_att.is_finite() {
            format!(", noisy {:.2}", record.noisy_eval_att)
        } else {
            String::new()
        };
        bar.set_message(format!("eval ATT {:.2}{noisy_note}", record.eval_att));
        bar.inc(1);
        if opts.progress == Progress::Lines {
            let done = k + 1;
            let per_round = started.elapsed().as_secs_f64() / done as f64;
            let left = per_round * (u64::from(opts.rounds) - done) as f64;
            eprintln!(
                "train {label}: round {round} ({done}/{}): evaluation log-ATT {:.2}{noisy_note} \
                 (exploring {:.2}); {:.0} s elapsed, about {:.0} s left",
                opts.rounds,
                record.eval_att,
                record.train_att,
                started.elapsed().as_secs_f64(),
                left
            );
        }
        records.push(record);
    }
    bar.finish();
    let png = opts.out.join("training_curve.png");
    training_curve(&records, &label, &png).with_context(|| format!("drawing {}", png.display()))?;
    Ok(records)
}

/// Train and evaluation log-ATT per round, as a PNG titled by the dataset's `label`.
pub fn training_curve(records: &[RoundRecord], label: &str, out: &Path) -> Result<()> {
    let per_round = |att: fn(&RoundRecord) -> f64| {
        records
            .iter()
            .map(|r| (r.round as f64, att(r)))
            .collect::<Vec<_>>()
    };
    let mut series = vec![
        Series {
            label: "train (exploring)",
            points: per_round(|r| r.train_att),
        },
        Series {
            label: "evaluation, noise-free",
            points: per_round(|r| r.eval_att),
        },
    ];
    if records.iter().any(|r| r.noisy_eval_att.is_finite()) {
        series.push(Series {
            label: "evaluation, noisy",
            points: per_round(|r| r.noisy_eval_att),
        });
    }
    crate::plot::line_chart(
        out,
        &format!("FuzzyLight training, {label}"),
        ("round", "log ATT (s)"),
        crate::plot::XAxis::Integer,
        &series,
    )
}

/// Mean and standard deviation of the evaluation ATT over the last `n` rounds (the paper's
/// summary).
pub fn last_rounds_summary(records: &[RoundRecord], n: usize) -> (f64, f64) {
    last_rounds_stat(records, n, |r| r.eval_att)
}

/// Mean and (population) standard deviation of `value` over the last `n` rounds.
pub fn last_rounds_stat(
    records: &[RoundRecord],
    n: usize,
    value: impl Fn(&RoundRecord) -> f64,
) -> (f64, f64) {
    let tail: Vec<f64> = records.iter().rev().take(n).map(value).collect();
    if tail.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let mean = tail.iter().sum::<f64>() / tail.len() as f64;
    let var = tail.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / tail.len() as f64;
    (mean, var.sqrt())
}

/// Whether `dir` holds a checkpoint.
pub fn is_checkpoint(dir: &Path) -> bool {
    dir.join("meta.json").is_file()
}
