//! Checkpoints: the four networks as safetensors files plus `meta.json`, with typed load errors.
//!
//! A checkpoint is a directory:
//!
//! | file | content |
//! |---|---|
//! | `actor.safetensors`, `critic.safetensors` | the online networks |
//! | `target_actor.safetensors`, `target_critic.safetensors` | their targets |
//! | `meta.json` | [`CheckpointMeta`]: format version, scenario, seed, rounds trained, config, sampler position, and (format 2, shipped checkpoints) its [`Provenance`] |
//!
//! Tensors are named after their layer (`nnfm.embed.weight`, `hidden1.bias`, …), f32.
//! Every file is written to `<name>.tmp` and renamed; `meta.json` last.
//!
//! Resuming restores the four networks exactly, the round counter and the replay sampler's
//! random stream. It does **not** restore the Adam moments (they start again from zero) nor
//! the replay buffer (it starts empty), so a resumed run is not bit-identical to an
//! uninterrupted one.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::Tensor;
use serde::{Deserialize, Serialize};

use super::actor::Actor;
use super::config::{ConfigError, DdpgConfig};
use super::critic::Critic;
use super::ddpg::{Agent, sampler};
use super::params::{ParamError, Params, Source};

/// The format version this build writes. It reads this one and
/// [`CHECKPOINT_FORMAT_VERSIONS_READ`].
///
/// Version 2 added [`CheckpointMeta::provenance`] (optional); version 1 files are read as
/// version 2 files without it.
pub const CHECKPOINT_FORMAT_VERSION: u32 = 2;

/// Every format version this build reads.
pub const CHECKPOINT_FORMAT_VERSIONS_READ: [u32; 2] = [1, 2];

const META_FILE: &str = "meta.json";
const ACTOR_FILE: &str = "actor.safetensors";
const CRITIC_FILE: &str = "critic.safetensors";
const TARGET_ACTOR_FILE: &str = "target_actor.safetensors";
const TARGET_CRITIC_FILE: &str = "target_critic.safetensors";

/// The content of `meta.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CheckpointMeta {
    /// [`CHECKPOINT_FORMAT_VERSION`] of the writer.
    pub format_version: u32,
    /// Free-form name of what the agent was trained on (e.g. `JiNan1`).
    pub scenario: String,
    /// The seed the weights were initialised from.
    pub seed: u64,
    /// Training passes done (see [`Agent::rounds_trained`]).
    pub rounds_trained: u64,
    /// The hyperparameters and the network variant.
    pub config: DdpgConfig,
    /// ChaCha8 stream of the replay sampler.
    pub sampler_stream: u64,
    /// ChaCha8 word position of the replay sampler (a decimal `u128`).
    pub sampler_word_pos: String,
    /// Where a shipped checkpoint comes from and what it measured (format 2; absent in what
    /// `fuzzylight train` writes, present in the checkpoints `fuzzylight paper` exports).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub provenance: Option<Provenance>,
}

/// The provenance of a checkpoint exported by `fuzzylight paper`: what it was trained on and
/// how, and the two evaluation log-ATTs that `bench --model` reproduces exactly with the
/// decoder (column method, queue prior, fusion) and inference path recorded here.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Provenance {
    /// The controller (`fuzzylight`, `fuzzylight-plus`, ...), as `bench --controller` names it.
    pub method: String,
    /// The dataset's name (`jinan1`, ...).
    pub dataset: String,
    /// SHA-256 (hex) of the roadnet's decompressed bytes: a gzipped or moved copy matches.
    pub roadnet_sha256: String,
    /// SHA-256 (hex) of the flow's decompressed bytes.
    pub flow_sha256: String,
    /// The training noise (`gaussian:1`).
    pub noise: String,
    /// Seed of the link noise draws in training and in the noisy evaluation.
    pub noise_seed: u64,
    /// Seed of the agent, the exploration and the world.
    pub seed: u64,
    /// Rounds trained.
    pub rounds: u64,
    /// The recovery decoder of the evaluations (`fista`, `bpdn`, `least-squares`).
    pub decoder: String,
    /// Whether the evaluations refined X under the queue prior (its default costs).
    pub queue_prior: bool,
    /// The evaluations' fusion of successive measurements (`steps` = 1: the newest only).
    pub fuse: crate::recovery::Fusion,
    /// The actor's inference path in the evaluations (`candle`, `plain`).
    pub inference: String,
    /// Evaluation log-ATT without noise (s): `bench --model DIR --noise none`.
    pub eval_log_att_noise_free: f64,
    /// Evaluation log-ATT under the training noise (s): `bench --model DIR --noise NOISE
    /// --noise-seed NOISE_SEED`.
    pub eval_log_att_noisy: f64,
    /// The same two evaluations under the paper's single-shot decoder (`--fuse 1
    /// --queue-prior off`), when measured: what the default decoder gains.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub single_shot: Option<Evaluation>,
}

/// A pair of evaluation log-ATTs, noise-free and under the training noise (s).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Evaluation {
    /// Without noise.
    pub noise_free: f64,
    /// Under the training noise with its seed.
    pub noisy: f64,
}

/// Why a checkpoint could not be written or read. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// The directory could not be created.
    #[error("cannot create checkpoint directory {path}")]
    CreateDir {
        /// The directory.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// A file could not be written or moved into place.
    #[error("cannot write {path}")]
    Write {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// Serialising tensors failed.
    #[error("cannot serialise tensors to {path}")]
    Serialise {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: candle_core::Error,
    },
    /// A file could not be read.
    #[error("cannot read {path}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// `meta.json` is not valid JSON of the expected structure.
    #[error("{path}: invalid checkpoint metadata")]
    Meta {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: serde_json::Error,
    },
    /// `meta.json` was written by another format version.
    #[error("{path}: checkpoint format version {found:?}, this build reads version {expected}")]
    Version {
        /// The file.
        path: PathBuf,
        /// The version found (`None` when the field is missing or not a number).
        found: Option<u64>,
        /// [`CHECKPOINT_FORMAT_VERSION`].
        expected: u32,
    },
    /// The stored configuration does not validate.
    #[error("{path}: stored configuration is invalid")]
    Config {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: ConfigError,
    },
    /// The sampler position is not a decimal `u128`.
    #[error("{path}: sampler_word_pos {value:?} is not a decimal u128")]
    SamplerPosition {
        /// The file.
        path: PathBuf,
        /// The stored string.
        value: String,
    },
    /// A tensor file is not valid safetensors.
    #[error("{path}: not a valid safetensors file")]
    Safetensors {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: candle_core::Error,
    },
    /// A tensor the network needs is not in the file.
    #[error("{path}: tensor `{name}` is missing")]
    MissingTensor {
        /// The file.
        path: PathBuf,
        /// The tensor's name.
        name: String,
    },
    /// A tensor has another shape than the network's (e.g. another variant).
    #[error("{path}: tensor `{name}` has shape {found:?}, the network needs {expected:?}")]
    Shape {
        /// The file.
        path: PathBuf,
        /// The tensor's name.
        name: String,
        /// The network's shape.
        expected: Vec<usize>,
        /// The file's shape.
        found: Vec<usize>,
    },
    /// A tensor is not f32.
    #[error("{path}: tensor `{name}` has dtype {found}, expected f32")]
    DType {
        /// The file.
        path: PathBuf,
        /// The tensor's name.
        name: String,
        /// The file's dtype.
        found: String,
    },
    /// The file holds a tensor the network does not have (e.g. attention weights while the
    /// configuration says `no_attention`).
    #[error("{path}: unexpected tensor `{name}` (does the configuration match the weights?)")]
    UnexpectedTensor {
        /// The file.
        path: PathBuf,
        /// The tensor's name.
        name: String,
    },
}

fn write_atomically(
    path: &Path,
    write: impl FnOnce(&Path) -> Result<(), CheckpointError>,
) -> Result<(), CheckpointError> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    write(&tmp)?;
    std::fs::rename(&tmp, path).map_err(|source| CheckpointError::Write {
        path: path.to_owned(),
        source,
    })
}

fn save_params(dir: &Path, file: &str, params: &Params) -> Result<(), CheckpointError> {
    let path = dir.join(file);
    let tensors = params.tensors();
    write_atomically(&path, |tmp| {
        candle_core::safetensors::save(&tensors, tmp).map_err(|source| CheckpointError::Serialise {
            path: path.clone(),
            source,
        })
    })
}

fn read_tensors(path: &Path) -> Result<HashMap<String, Tensor>, CheckpointError> {
    let bytes = std::fs::read(path).map_err(|source| CheckpointError::Read {
        path: path.to_owned(),
        source,
    })?;
    candle_core::safetensors::load_buffer(&bytes, &candle_core::Device::Cpu).map_err(|source| {
        CheckpointError::Safetensors {
            path: path.to_owned(),
            source,
        }
    })
}

fn param_error(path: &Path, e: ParamError) -> CheckpointError {
    let path = path.to_owned();
    match e {
        ParamError::Missing { name } => CheckpointError::MissingTensor { path, name },
        ParamError::Shape {
            name,
            expected,
            found,
        } => CheckpointError::Shape {
            path,
            name,
            expected,
            found,
        },
        ParamError::DType { name, found } => CheckpointError::DType {
            path,
            name,
            found: format!("{found:?}"),
        },
        ParamError::Candle(source) => CheckpointError::Safetensors { path, source },
    }
}

/// Rejects tensors in the file that the network does not have.
fn no_extra(
    path: &Path,
    map: &HashMap<String, Tensor>,
    params: &Params,
) -> Result<(), CheckpointError> {
    let mut extra: Vec<&String> = map.keys().filter(|n| !params.contains(n)).collect();
    extra.sort();
    match extra.first() {
        None => Ok(()),
        Some(name) => Err(CheckpointError::UnexpectedTensor {
            path: path.to_owned(),
            name: (*name).clone(),
        }),
    }
}

fn load_actor(dir: &Path, file: &str, config: &DdpgConfig) -> Result<Actor, CheckpointError> {
    let path = dir.join(file);
    let map = read_tensors(&path)?;
    let actor = Actor::build(config, Source::Tensors(&map), &candle_core::Device::Cpu)
        .map_err(|e| param_error(&path, e))?;
    no_extra(&path, &map, &actor.params)?;
    Ok(actor)
}

fn load_critic(dir: &Path, file: &str, config: &DdpgConfig) -> Result<Critic, CheckpointError> {
    let path = dir.join(file);
    let map = read_tensors(&path)?;
    let critic = Critic::build(config, Source::Tensors(&map), &candle_core::Device::Cpu)
        .map_err(|e| param_error(&path, e))?;
    no_extra(&path, &map, &critic.params)?;
    Ok(critic)
}

/// Reads and checks `meta.json` of a checkpoint directory.
pub(crate) fn read_meta(dir: &Path) -> Result<CheckpointMeta, CheckpointError> {
    let path = dir.join(META_FILE);
    let text = std::fs::read_to_string(&path).map_err(|source| CheckpointError::Read {
        path: path.clone(),
        source,
    })?;
    // The version first, so a future format is reported as such and not as unknown fields.
    let value: serde_json::Value =
        serde_json::from_str(&text).map_err(|source| CheckpointError::Meta {
            path: path.clone(),
            source,
        })?;
    let found = value
        .get("format_version")
        .and_then(serde_json::Value::as_u64);
    let readable = found
        .and_then(|v| u32::try_from(v).ok())
        .is_some_and(|v| CHECKPOINT_FORMAT_VERSIONS_READ.contains(&v));
    if !readable {
        return Err(CheckpointError::Version {
            path,
            found,
            expected: CHECKPOINT_FORMAT_VERSION,
        });
    }
    let meta: CheckpointMeta =
        serde_json::from_value(value).map_err(|source| CheckpointError::Meta {
            path: path.clone(),
            source,
        })?;
    meta.config
        .validate()
        .map_err(|source| CheckpointError::Config { path, source })?;
    Ok(meta)
}

/// Writes `meta.json` into `dir`, atomically.
fn write_meta(dir: &Path, meta: &CheckpointMeta) -> Result<(), CheckpointError> {
    let path = dir.join(META_FILE);
    let json = serde_json::to_string_pretty(meta).expect("CheckpointMeta serialises to JSON");
    write_atomically(&path, |tmp| {
        std::fs::write(tmp, json).map_err(|source| CheckpointError::Write {
            path: path.clone(),
            source,
        })
    })
}

/// Reads a checkpoint's `meta.json` (any version this build reads), checked as
/// [`Agent::load`] checks it.
pub fn load_meta(dir: &Path) -> Result<CheckpointMeta, CheckpointError> {
    read_meta(dir)
}

/// Records `provenance` in the checkpoint in `dir`: its `meta.json` is rewritten in the
/// current format version, the networks are not touched.
pub fn set_provenance(dir: &Path, provenance: Provenance) -> Result<(), CheckpointError> {
    let mut meta = read_meta(dir)?;
    meta.format_version = CHECKPOINT_FORMAT_VERSION;
    meta.provenance = Some(provenance);
    write_meta(dir, &meta)
}

impl Agent {
    /// Writes the four networks and `meta.json` into `dir` (created if needed), replacing a
    /// checkpoint already there. The replay buffer and the Adam moments are not saved.
    pub fn save(&self, dir: &Path, scenario: &str) -> Result<(), CheckpointError> {
        std::fs::create_dir_all(dir).map_err(|source| CheckpointError::CreateDir {
            path: dir.to_owned(),
            source,
        })?;
        save_params(dir, ACTOR_FILE, &self.actor.params)?;
        save_params(dir, CRITIC_FILE, &self.critic.params)?;
        save_params(dir, TARGET_ACTOR_FILE, &self.target_actor.params)?;
        save_params(dir, TARGET_CRITIC_FILE, &self.target_critic.params)?;
        let meta = CheckpointMeta {
            format_version: CHECKPOINT_FORMAT_VERSION,
            scenario: scenario.to_owned(),
            seed: self.seed,
            rounds_trained: self.rounds_trained,
            config: self.config.clone(),
            sampler_stream: self.sampler.get_stream(),
            sampler_word_pos: self.sampler.get_word_pos().to_string(),
            provenance: None,
        };
        write_meta(dir, &meta)
    }

    /// Restores an agent from a checkpoint directory, ready to act and to continue training.
    ///
    /// The networks, the round counter and the sampler's stream are restored exactly; Adam
    /// starts from zero moments and the replay buffer starts empty (see the module docs).
    pub fn load(dir: &Path) -> Result<(Self, CheckpointMeta), CheckpointError> {
        let meta = read_meta(dir)?;
        let word_pos: u128 =
            meta.sampler_word_pos
                .parse()
                .map_err(|_| CheckpointError::SamplerPosition {
                    path: dir.join(META_FILE),
                    value: meta.sampler_word_pos.clone(),
                })?;
        let config = &meta.config;
        let actor = load_actor(dir, ACTOR_FILE, config)?;
        let critic = load_critic(dir, CRITIC_FILE, config)?;
        let target_actor = load_actor(dir, TARGET_ACTOR_FILE, config)?;
        let target_critic = load_critic(dir, TARGET_CRITIC_FILE, config)?;
        let mut rng = sampler(meta.seed, meta.sampler_stream);
        rng.set_word_pos(word_pos);
        let agent = Agent::assemble(
            meta.config.clone(),
            meta.seed,
            meta.rounds_trained,
            [actor, target_actor],
            [critic, target_critic],
            rng,
        );
        Ok((agent, meta))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::duration::ddpg_tests::{random_state, scratch_dir, toy_transitions};

    fn trained_agent(config: DdpgConfig) -> Agent {
        let mut agent = Agent::new(config, 17).unwrap();
        for t in toy_transitions(40, 3, |_, a| -(a - 0.8).powi(2)) {
            agent.store(t);
        }
        assert_eq!(agent.train_pass().steps, 5);
        agent
    }

    fn small() -> DdpgConfig {
        DdpgConfig {
            updates_per_pass: 5,
            ..DdpgConfig::default()
        }
    }

    #[test]
    fn save_load_round_trips_bit_exactly() {
        let agent = trained_agent(small());
        let dir = scratch_dir("roundtrip");
        agent.save(&dir, "JiNan1").unwrap();
        let (loaded, meta) = Agent::load(&dir).unwrap();
        assert_eq!(meta.scenario, "JiNan1");
        assert_eq!(
            (meta.seed, meta.rounds_trained, meta.format_version),
            (17, 1, CHECKPOINT_FORMAT_VERSION)
        );
        assert_eq!(&meta.config, agent.config());
        assert_eq!(loaded.all_weights(), agent.all_weights());
        // Same outputs, bit for bit, for actor and critic.
        let phases = [0, 1, 2, 3, 0, 2];
        let states: Vec<_> = (0..6)
            .zip(phases)
            .map(|(i, p)| super::super::benchmark_phase_state(&random_state(i + 100), p))
            .collect();
        assert_eq!(loaded.actor_h(&states), agent.actor_h(&states));
        let actions = [0.1, 0.3, 0.5, 0.7, 0.9, 1.0];
        assert_eq!(
            loaded.q_values(&states, &actions),
            agent.q_values(&states, &actions)
        );
        assert_eq!(loaded.sampler, agent.sampler);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn resumed_agent_keeps_training_and_counting_rounds_deterministically() {
        let agent = trained_agent(small());
        let dir = scratch_dir("resume");
        agent.save(&dir, "toy").unwrap();
        let (mut resumed, _) = Agent::load(&dir).unwrap();
        let (mut reference, _) = Agent::load(&dir).unwrap();
        for t in agent.replay_items() {
            resumed.store(t.clone());
            reference.store(t);
        }
        let before = resumed.all_weights();
        let stats = resumed.train_pass();
        assert_eq!(stats.steps, 5);
        assert_eq!(resumed.rounds_trained(), 2);
        assert_ne!(resumed.all_weights(), before);
        reference.train_pass();
        assert_eq!(resumed.all_weights(), reference.all_weights());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn version_1_loads_and_provenance_round_trips() {
        let dir = scratch_dir("provenance");
        let agent = Agent::new(small(), 4).unwrap();
        agent.save(&dir, "toy").unwrap();
        // A version-1 file (no provenance field) still loads.
        let meta_path = dir.join(META_FILE);
        let text = std::fs::read_to_string(&meta_path).unwrap();
        std::fs::write(
            &meta_path,
            text.replace("\"format_version\": 2", "\"format_version\": 1"),
        )
        .unwrap();
        let (_, meta) = Agent::load(&dir).unwrap();
        assert_eq!((meta.format_version, meta.provenance), (1, None));
        let provenance = Provenance {
            method: "fuzzylight".into(),
            dataset: "jinan1".into(),
            roadnet_sha256: "ab".repeat(32),
            flow_sha256: "cd".repeat(32),
            noise: "gaussian:1".into(),
            noise_seed: 0,
            seed: 0,
            rounds: 20,
            decoder: "fista".into(),
            queue_prior: true,
            fuse: crate::recovery::Fusion::DEFAULT,
            inference: "plain".into(),
            eval_log_att_noise_free: 250.5,
            eval_log_att_noisy: 260.25,
            single_shot: Some(Evaluation {
                noise_free: 251.0,
                noisy: 262.5,
            }),
        };
        let before = std::fs::read(dir.join(ACTOR_FILE)).unwrap();
        set_provenance(&dir, provenance.clone()).unwrap();
        let (loaded, meta) = Agent::load(&dir).unwrap();
        assert_eq!(meta.format_version, CHECKPOINT_FORMAT_VERSION);
        assert_eq!(meta.provenance, Some(provenance));
        assert_eq!(std::fs::read(dir.join(ACTOR_FILE)).unwrap(), before);
        assert_eq!(loaded.all_weights(), agent.all_weights());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn wrong_version_is_a_typed_error_naming_the_file() {
        let dir = scratch_dir("version");
        Agent::new(small(), 1).unwrap().save(&dir, "toy").unwrap();
        let meta_path = dir.join(META_FILE);
        let text = std::fs::read_to_string(&meta_path).unwrap();
        let text = text.replace("\"format_version\": 2", "\"format_version\": 99");
        std::fs::write(&meta_path, text).unwrap();
        let err = Agent::load(&dir).err().unwrap();
        assert!(
            matches!(&err, CheckpointError::Version { path, found: Some(99), expected: 2 } if *path == meta_path),
            "{err:?}"
        );
        assert!(err.to_string().contains("meta.json"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn missing_files_and_garbage_are_typed_errors() {
        let dir = scratch_dir("missing");
        assert!(
            matches!(Agent::load(&dir), Err(CheckpointError::Read { path, .. }) if path == dir.join(META_FILE))
        );
        Agent::new(small(), 1).unwrap().save(&dir, "toy").unwrap();
        std::fs::write(dir.join(CRITIC_FILE), b"not safetensors").unwrap();
        assert!(matches!(
            Agent::load(&dir),
            Err(CheckpointError::Safetensors { path, .. }) if path == dir.join(CRITIC_FILE)
        ));
        std::fs::remove_file(dir.join(CRITIC_FILE)).unwrap();
        assert!(matches!(
            Agent::load(&dir),
            Err(CheckpointError::Read { path, .. }) if path == dir.join(CRITIC_FILE)
        ));
        std::fs::write(dir.join(META_FILE), b"{\"format_version\": 1, \"seed\": 3}").unwrap();
        assert!(matches!(
            Agent::load(&dir),
            Err(CheckpointError::Meta { .. })
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn weights_of_another_variant_are_rejected() {
        // Attention weights under a no_attention config: extra tensors.
        let dir = scratch_dir("variant");
        Agent::new(small(), 1).unwrap().save(&dir, "toy").unwrap();
        let meta_path = dir.join(META_FILE);
        let text = std::fs::read_to_string(&meta_path).unwrap();
        std::fs::write(
            &meta_path,
            text.replace("\"no_attention\": false", "\"no_attention\": true"),
        )
        .unwrap();
        let err = Agent::load(&dir).err().unwrap();
        assert!(
            matches!(&err, CheckpointError::UnexpectedTensor { path, name } if *path == dir.join(ACTOR_FILE) && name.starts_with("nnfm.attention")),
            "{err:?}"
        );
        // A tensor of the wrong shape.
        let agent = Agent::new(small(), 1).unwrap();
        agent.save(&dir, "toy").unwrap();
        let mut map = agent.target_critic.params.tensors();
        map.insert(
            "hidden1.weight".into(),
            Tensor::zeros(
                (256, 63),
                candle_core::DType::F32,
                &candle_core::Device::Cpu,
            )
            .unwrap(),
        );
        candle_core::safetensors::save(&map, dir.join(TARGET_CRITIC_FILE)).unwrap();
        let err = Agent::load(&dir).err().unwrap();
        assert!(
            matches!(&err, CheckpointError::Shape { path, name, expected, found }
                if *path == dir.join(TARGET_CRITIC_FILE) && name == "hidden1.weight" && expected == &[256, 64] && found == &[256, 63]),
            "{err:?}"
        );
        assert!(
            err.to_string().contains("target_critic.safetensors"),
            "{err}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
