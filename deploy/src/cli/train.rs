//! `fuzzylight train`: the paper's round protocol ([`fuzzylight_harness::train`]).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::Args;
use fuzzylight_channel_sim::NoiseModel;
use fuzzylight_controller_node::duration::DdpgConfig;
use fuzzylight_controller_node::fuzzylight::Variant;
use fuzzylight_harness::experiment::{EpisodeConfig, NamedStrategy};
use fuzzylight_harness::train::{Progress, TrainOptions, last_rounds_stat, train};

use super::args::{ScenarioArgs, noise_config};

/// `fuzzylight train`.
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// The scenario.
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Rounds (exploring episode + training pass + evaluation episode each).
    #[arg(long, default_value_t = 50)]
    pub rounds: u32,
    /// Variant: fuzzylight, fuzzylight-plus, fuzzylight-cycle, fuzzylight-raw,
    /// fuzzylight-no-attention.
    #[arg(long, value_enum, default_value_t = NamedStrategy::FuzzyLight(Variant::Full))]
    pub controller: NamedStrategy,
    /// Noise on the link during the exploring episodes (as for bench).
    #[arg(long, default_value = "none")]
    pub noise: NoiseModel,
    /// Noise of the second evaluation episode of each round (the first is noise-free).
    /// Default: the training noise, and none when that is none.
    #[arg(long)]
    pub eval_noise: Option<NoiseModel>,
    /// Also keep the checkpoints of the last K rounds in `OUT/round-<k>/`.
    #[arg(long, default_value_t = 0, value_name = "K")]
    pub keep_last: u32,
    /// Seed of the agent, the exploration, the world and the noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Steps per episode.
    #[arg(long, default_value_t = 3600)]
    pub steps: u64,
    /// Continue training from this checkpoint.
    #[arg(long, conflicts_with = "ddpg")]
    pub resume: Option<PathBuf>,
    /// DDPG hyperparameters to change (a TOML file of `DdpgConfig` keys: `actor_lr`,
    /// `batch_size`, `ou.sigma`, ...; unknown keys are an error), over the variant's own
    /// (METHOD.md's values; fuzzylight-plus: σ = 20, actor lr 1e-4, batch 128).
    #[arg(long, value_name = "FILE.toml")]
    pub ddpg: Option<PathBuf>,
    /// Output directory: checkpoint, rounds.csv, training_curve.png.
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs `fuzzylight train`.
pub fn execute(args: &TrainArgs) -> Result<ExitCode> {
    let scenario = args.scenario.scenario()?;
    if let Some((_, replay_log)) = super::args::replay_files(&scenario) {
        eprintln!(
            "warning: saveReplay: train writes no replay ({} is not written; bench and run do)",
            replay_log.display()
        );
    }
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
    let eval_noise = match args.eval_noise.unwrap_or(args.noise) {
        NoiseModel::None => None,
        model => Some(noise_config(model, 7.0, args.seed)?),
    };
    let ddpg = match &args.ddpg {
        Some(path) => load_ddpg(path, variant.training_config())?,
        None => variant.training_config(),
    };
    let opts = TrainOptions {
        scenario,
        ddpg,
        rounds: args.rounds,
        variant,
        episode,
        eval_noise,
        keep_last: args.keep_last,
        seed: args.seed,
        resume: args.resume.clone(),
        out: args.out.clone(),
        progress: Progress::for_stderr(),
    };
    let records = train(&opts)?;
    let last = records.len().min(10);
    let (mean, std) = last_rounds_stat(&records, 10, |r| r.eval_att);
    println!(
        "trained {} rounds; evaluation log-ATT over the last {last} rounds: {mean:.2} ± {std:.2} \
         noise-free",
        records.len(),
    );
    if let Some(noise) = eval_noise {
        let (mean, std) = last_rounds_stat(&records, 10, |r| r.noisy_eval_att);
        println!("  and {mean:.2} ± {std:.2} under {}", noise.model);
    }
    println!(
        "checkpoint, rounds.csv and training_curve.png in {}",
        args.out.display()
    );
    Ok(ExitCode::SUCCESS)
}

/// Reads a `--ddpg` file: a TOML table of [`DdpgConfig`] keys over `base` (the variant's
/// training configuration), validated; an unknown key is an error naming it.
pub fn load_ddpg(path: &std::path::Path, base: DdpgConfig) -> Result<DdpgConfig> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("--ddpg: reading {}", path.display()))?;
    let file: toml::Table =
        toml::from_str(&text).map_err(|e| anyhow::anyhow!("--ddpg: {}: {e}", path.display()))?;
    let mut merged = toml::Table::try_from(&base).context("--ddpg: encoding the defaults")?;
    merge(&mut merged, file);
    let config: DdpgConfig = merged
        .try_into()
        .map_err(|e| anyhow::anyhow!("--ddpg: {}: {e}", path.display()))?;
    config
        .validate()
        .map_err(|e| anyhow::anyhow!("--ddpg: {}: {e}", path.display()))?;
    Ok(config)
}

/// `over`'s keys into `base`, tables merged key by key.
fn merge(base: &mut toml::Table, over: toml::Table) {
    for (key, value) in over {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, value) => {
                base.insert(key, value);
            }
        }
    }
}
