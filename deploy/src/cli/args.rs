//! Argument groups that several subcommands share: the scenario, the link's faults and noise,
//! the decoder's queue prior and fusion.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use fuzzylight_channel_sim::{LinkConfig, Noise, NoiseConfig, NoiseModel, Window};
use fuzzylight_controller_node::recovery::Fusion;
use fuzzylight_harness::experiment::{NamedStrategy, SignalControl};
use fuzzylight_sim_world::Scenario;
use fuzzylight_sim_world::scenario::Embedded;

/// The scenario: a roadnet and a flow file, a CityFlow config, or an embedded scenario
/// (City1 by default).
#[derive(Debug, Clone, Args)]
pub struct ScenarioArgs {
    /// An embedded scenario: `city1` (the default: a 2 × 2 grid of the benchmark's
    /// intersections) or `city2` (18 intersections on two arterials: four- and three-way
    /// junctions, 2 or 3 lanes, 400 m and 800 m roads; see `fuzzylight scenario city2`).
    #[arg(long, value_name = "NAME", conflicts_with_all = ["roadnet", "cityflow_config"])]
    pub scenario: Option<Embedded>,
    /// Roadnet JSON (CityFlow format); with --flow. Default: the embedded City1 scenario.
    #[arg(long, requires = "flow", conflicts_with = "cityflow_config")]
    pub roadnet: Option<PathBuf>,
    /// Flow JSON (CityFlow format); with --roadnet.
    #[arg(long, requires = "roadnet", conflicts_with = "cityflow_config")]
    pub flow: Option<PathBuf>,
    /// A CityFlow `config.json`: its roadnet and flow (`dir` + file name, relative to the
    /// current directory as CityFlow resolves them), `interval`, `seed`, and with
    /// `rlTrafficLight: false` the roadnet's own signal plan (`--controller roadnet-plan`).
    /// Other flags override its fields.
    #[arg(long, value_name = "CONFIG.json")]
    pub cityflow_config: Option<PathBuf>,
}

impl ScenarioArgs {
    /// The scenario they name.
    pub fn scenario(&self) -> Result<Scenario> {
        if let Some(path) = &self.cityflow_config {
            return Ok(Scenario::from_cityflow_config(path)?);
        }
        if let Some(e) = self.scenario {
            return Ok(Scenario::Embedded(e));
        }
        Ok(Scenario::from_args(
            self.roadnet.as_deref(),
            self.flow.as_deref(),
        )?)
    }
}

/// What sets the signals: `--controller` when given, else the roadnet's own plan when the
/// scenario asks for it (a CityFlow config with `rlTrafficLight: false`), else `default`.
pub fn signal_control(
    scenario: &Scenario,
    given: Option<SignalControl>,
    default: NamedStrategy,
) -> SignalControl {
    given.unwrap_or(if scenario.options().roadnet_plan {
        SignalControl::RoadnetPlan
    } else {
        SignalControl::Strategy(default)
    })
}

/// On or off (`--queue-prior off`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Toggle {
    /// On.
    On,
    /// Off.
    Off,
}

/// FuzzyLight's decoder beyond its column method: the queue prior and the fusion of successive
/// measurements (`recovery::QueuePrior`, `recovery::Fusion`), for `bench` and `run`. Without
/// these flags the controllers' default decoder runs (queue prior on, `Fusion::DEFAULT`);
/// `--fuse 1 --queue-prior off` is the paper's single-shot decoder.
#[derive(Debug, Clone, Args)]
pub struct DecoderArgs {
    /// Refine the recovered X under the queue-structure prior (one contiguous block of waiting
    /// vehicles per lane; `recovery::QueuePrior`'s defaults): `on` (the default; a bare
    /// `--queue-prior` means on) or `off`.
    #[arg(long, value_name = "on|off", num_args = 0..=1, default_missing_value = "on")]
    pub queue_prior: Option<Toggle>,
    /// Measurements FuzzyLight's decoder fuses per decision: with more than one the sensors
    /// measure every step, a lockstep round carries the frames of up to 16 steps
    /// (`lockstep.frames_per_round`), and a decision decodes the weighted mean of the last
    /// STEPS measurements (1: single-shot, as in the paper; default: the controllers', 8).
    #[arg(long, value_name = "STEPS")]
    pub fuse: Option<u32>,
    /// Weight factor per step of age among the fused measurements, in (0, 1].
    #[arg(long, value_name = "FACTOR", requires = "fuse")]
    pub fuse_decay: Option<f64>,
    /// The fusion's change test κ per column of y (`recovery::Fusion::change_test`; 0: none):
    /// a column fuses only the newest measurements consistent with each other.
    #[arg(long, value_name = "KAPPA", requires = "fuse")]
    pub fuse_change_test: Option<f64>,
    /// The change test runs only while √z / σ is at least this (`change_test_min_snr`).
    #[arg(long, value_name = "SNR", requires = "fuse_change_test")]
    pub fuse_min_snr: Option<f64>,
}

impl DecoderArgs {
    /// `--queue-prior`: `Some(on)` when given.
    pub fn queue_prior(&self) -> Option<bool> {
        self.queue_prior.map(|t| t == Toggle::On)
    }

    /// The fusion the flags ask for, the unset fields from `base`; `None` without `--fuse`.
    pub fn fusion(&self, base: Fusion) -> Result<Option<Fusion>> {
        let Some(steps) = self.fuse else {
            return Ok(None);
        };
        let fusion = Fusion {
            steps,
            decay: self.fuse_decay.unwrap_or(base.decay),
            change_test: self.fuse_change_test.unwrap_or(base.change_test),
            change_test_min_snr: self.fuse_min_snr.unwrap_or(base.change_test_min_snr),
        };
        fusion
            .validate()
            .map_err(|e| anyhow::anyhow!("--fuse/--fuse-decay/--fuse-change-test: {e}"))?;
        Ok(Some(fusion))
    }
}

/// Link faults of the simulated channel (all off by default; seeded by --link-seed).
#[derive(Debug, Clone, Args)]
pub struct LinkArgs {
    /// Probability that a sensor message is lost.
    #[arg(long, default_value_t = 0.0)]
    pub loss: f64,
    /// Fixed link delay, simulated seconds.
    #[arg(long, default_value_t = 0.0)]
    pub delay: f64,
    /// Extra delay uniform in [0, jitter), simulated seconds (reorders messages).
    #[arg(long, default_value_t = 0.0)]
    pub jitter: f64,
    /// Probability that a delivered message is delivered twice.
    #[arg(long, default_value_t = 0.0)]
    pub duplicate: f64,
    /// An outage of every link, `START-END` in simulated seconds (repeatable).
    #[arg(long, value_name = "START-END")]
    pub outage: Vec<String>,
    /// Seed of the link-fault draws.
    #[arg(long, default_value_t = 0)]
    pub link_seed: u64,
}

impl LinkArgs {
    /// The link configuration, validated.
    pub fn config(&self) -> Result<LinkConfig> {
        let mut disconnections = Vec::new();
        for w in &self.outage {
            let parsed = w
                .split_once('-')
                .and_then(|(a, b)| Some((a.trim().parse().ok()?, b.trim().parse().ok()?)));
            let Some((start, end)) = parsed else {
                anyhow::bail!("--outage {w:?}: expected START-END in seconds, e.g. 600-900");
            };
            disconnections.push(Window { start, end });
        }
        let config = LinkConfig {
            loss: self.loss,
            delay: self.delay,
            jitter: self.jitter,
            duplicate: self.duplicate,
            disconnections,
            seed: self.link_seed,
        };
        config.validate()?;
        Ok(config)
    }
}

/// The link's value noise from `--noise` and σ_b per scale.
pub fn noise_config(model: NoiseModel, feature_sigma: f64, seed: u64) -> Result<NoiseConfig> {
    let config = NoiseConfig {
        model,
        feature_sigma_per_scale: feature_sigma,
        seed,
    };
    Noise::new(config)
        .with_context(|| format!("--noise {model} --feature-sigma {feature_sigma}"))?;
    // A scale the channel accepts can still be one no controller can decode under: FuzzyLight's
    // λ and δ, or the baselines' feature noise σ_b = feature-sigma × scale, would not be finite.
    let recovery = fuzzylight_controller_node::recovery::RecoveryConfig {
        noise: model,
        ..Default::default()
    };
    recovery
        .validate()
        .with_context(|| format!("--noise {model}"))?;
    let sigma_b = feature_sigma * model.scale();
    anyhow::ensure!(
        sigma_b.is_finite(),
        "--noise {model} --feature-sigma {feature_sigma}: the baselines' feature noise \
         σ_b = {feature_sigma} × {} is not finite: the noise scale is too large",
        model.scale()
    );
    Ok(config)
}

/// The replay files a scenario's CityFlow config asks for (`saveReplay: true`:
/// `dir + roadnetLogFile`, `dir + replayLogFile`).
pub fn replay_files(scenario: &Scenario) -> Option<(PathBuf, PathBuf)> {
    match scenario {
        Scenario::CityFlow { config, .. } => config
            .replay
            .as_ref()
            .map(|(r, l)| (PathBuf::from(r), PathBuf::from(l))),
        _ => None,
    }
}

/// The replay files of a `bench` episode: `DIR/roadnetLog.json` and `DIR/replay.txt` with
/// `--viewer-replay DIR` (the directory made if missing), else those the scenario's CityFlow
/// config asks for.
pub fn viewer_replay_files(
    viewer_replay: Option<&std::path::Path>,
    scenario: &Scenario,
) -> Result<Option<(PathBuf, PathBuf)>> {
    let Some(dir) = viewer_replay else {
        return Ok(replay_files(scenario));
    };
    std::fs::create_dir_all(dir)
        .with_context(|| format!("--viewer-replay {}: cannot create it", dir.display()))?;
    Ok(Some((dir.join("roadnetLog.json"), dir.join("replay.txt"))))
}

/// Starts `world`'s replay output into `files` (roadnet log, replay log) when given; returns
/// whether it did.
pub fn start_replay(
    files: Option<&(PathBuf, PathBuf)>,
    world: &mut fuzzylight_sim_world::World,
) -> Result<bool> {
    let Some((roadnet_log, replay_log)) = files else {
        return Ok(false);
    };
    fuzzylight_sim_world::files::start_replay_files(world, roadnet_log, replay_log)
        .map_err(anyhow::Error::msg)
        .context("the viewer replay (saveReplay)")?;
    Ok(true)
}

/// Ends the replay output [`start_replay`] started, naming the file on a write error.
pub fn finish_replay(
    files: Option<&(PathBuf, PathBuf)>,
    world: &mut fuzzylight_sim_world::World,
) -> Result<()> {
    if let Some((_, replay_log)) = files {
        world
            .finish_replay()
            .with_context(|| format!("writing the replay {}", replay_log.display()))?;
    }
    Ok(())
}
