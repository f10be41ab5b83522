//! The DDPG checkpoints shipped with the product, all trained 20 rounds under `gaussian:1`:
//! FuzzyLight on the embedded City1 (`deploy/models/city1-gaussian1/`, the default) and on the
//! embedded City2 (`deploy/models/city2-gaussian1/`), and `fuzzylight` and `fuzzylight-plus` on
//! each benchmark dataset (`deploy/models/<dataset>-<method>-gaussian1/`, exported by
//! `fuzzylight paper`, each with its [`Provenance`]). All are compiled into the `fuzzylight`
//! binary, so `fuzzylight run` and `bench` need no files beside it; [`shipped_model`] is the
//! one rule that picks a scenario's checkpoint for a method, [`write_shipped_model`] puts it
//! where the controller nodes can load it.

use std::path::Path;

use anyhow::{Context, Result};
use fuzzylight_controller_node::duration::Provenance;
use fuzzylight_sim_world::Scenario;
use fuzzylight_sim_world::scenario::Embedded;
use sha2::{Digest, Sha256};

/// Name of the default shipped checkpoint (City1's).
pub const DEFAULT_MODEL_NAME: &str = "city1-gaussian1";

/// The files of a checkpoint, as `Agent::save` writes them.
type Files = [(&'static str, &'static [u8]); 5];

macro_rules! checkpoint {
    ($dir:literal) => {
        [
            (
                "meta.json",
                include_bytes!(concat!("../models/", $dir, "/meta.json")),
            ),
            (
                "actor.safetensors",
                include_bytes!(concat!("../models/", $dir, "/actor.safetensors")),
            ),
            (
                "critic.safetensors",
                include_bytes!(concat!("../models/", $dir, "/critic.safetensors")),
            ),
            (
                "target_actor.safetensors",
                include_bytes!(concat!("../models/", $dir, "/target_actor.safetensors")),
            ),
            (
                "target_critic.safetensors",
                include_bytes!(concat!("../models/", $dir, "/target_critic.safetensors")),
            ),
        ]
    };
}

/// One checkpoint compiled into the binary.
pub struct ShippedModel {
    /// Its directory name under `deploy/models/` (`city1-gaussian1`, `jinan1-fuzzylight-gaussian1`).
    pub name: &'static str,
    files: Files,
}

/// Every shipped checkpoint: City1's (the default) and City2's on the embedded scenarios, and
/// one per benchmark dataset and method from `fuzzylight paper`, recognised by the SHA-256 of
/// the roadnet and flow their [`Provenance`] records.
pub static SHIPPED: &[ShippedModel] = &[
    ShippedModel {
        name: "city1-gaussian1",
        files: checkpoint!("city1-gaussian1"),
    },
    ShippedModel {
        name: "city2-gaussian1",
        files: checkpoint!("city2-gaussian1"),
    },
    ShippedModel {
        name: "jinan1-fuzzylight-gaussian1",
        files: checkpoint!("jinan1-fuzzylight-gaussian1"),
    },
    ShippedModel {
        name: "jinan1-fuzzylight-plus-gaussian1",
        files: checkpoint!("jinan1-fuzzylight-plus-gaussian1"),
    },
    ShippedModel {
        name: "jinan2-fuzzylight-gaussian1",
        files: checkpoint!("jinan2-fuzzylight-gaussian1"),
    },
    ShippedModel {
        name: "jinan2-fuzzylight-plus-gaussian1",
        files: checkpoint!("jinan2-fuzzylight-plus-gaussian1"),
    },
    ShippedModel {
        name: "jinan3-fuzzylight-gaussian1",
        files: checkpoint!("jinan3-fuzzylight-gaussian1"),
    },
    ShippedModel {
        name: "jinan3-fuzzylight-plus-gaussian1",
        files: checkpoint!("jinan3-fuzzylight-plus-gaussian1"),
    },
    ShippedModel {
        name: "hangzhou1-fuzzylight-gaussian1",
        files: checkpoint!("hangzhou1-fuzzylight-gaussian1"),
    },
    ShippedModel {
        name: "hangzhou1-fuzzylight-plus-gaussian1",
        files: checkpoint!("hangzhou1-fuzzylight-plus-gaussian1"),
    },
    ShippedModel {
        name: "hangzhou2-fuzzylight-gaussian1",
        files: checkpoint!("hangzhou2-fuzzylight-gaussian1"),
    },
    ShippedModel {
        name: "hangzhou2-fuzzylight-plus-gaussian1",
        files: checkpoint!("hangzhou2-fuzzylight-plus-gaussian1"),
    },
];

impl ShippedModel {
    /// The shipped checkpoint named `name`.
    pub fn named(name: &str) -> Option<&'static ShippedModel> {
        SHIPPED.iter().find(|m| m.name == name)
    }

    /// Its `meta.json`'s provenance (the dataset checkpoints have one; City1's and City2's,
    /// written before format 2, do not).
    pub fn provenance(&self) -> Option<Provenance> {
        let meta = self.files.iter().find(|(n, _)| *n == "meta.json")?.1;
        let value: serde_json::Value = serde_json::from_slice(meta).ok()?;
        serde_json::from_value(value.get("provenance")?.clone()).ok()
    }

    /// Its checkpoint digest, the one a recording names it by
    /// ([`fuzzylight_harness::recording::checkpoint_digest`], equal to
    /// [`fuzzylight_harness::recording::model_digest`] of the directory [`ShippedModel::write`]
    /// makes).
    pub fn digest(&self) -> [u8; 32] {
        fuzzylight_harness::recording::checkpoint_digest(self.files.iter().copied())
    }

    /// Writes its files into `dir` (created if needed).
    pub fn write(&self, dir: &Path) -> Result<()> {
        write_files(dir, &self.files)
    }
}

/// SHA-256 (hex) of the decompressed roadnet and flow of a scenario given by files (a roadnet
/// and flow pair or a CityFlow config); `None` for an embedded scenario.
pub fn scenario_digests(scenario: &Scenario) -> Result<Option<(String, String)>> {
    let Some((roadnet, flow)) = scenario.files() else {
        return Ok(None);
    };
    let digest = |path: &Path| -> Result<String> {
        let text = fuzzylight_sim_world::files::read_text(path)?;
        Ok(hex(&Sha256::digest(text.as_bytes())))
    };
    Ok(Some((digest(&roadnet)?, digest(&flow)?)))
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// The shipped checkpoint trained for `method` on exactly this scenario's roadnet and flow
/// (by their decompressed SHA-256, so a gzipped or moved copy matches), never another
/// method's; `None` when there is none.
pub fn dataset_model(scenario: &Scenario, method: &str) -> Result<Option<&'static ShippedModel>> {
    let Some((roadnet, flow)) = scenario_digests(scenario)? else {
        return Ok(None);
    };
    Ok(SHIPPED.iter().find(|m| {
        m.provenance().is_some_and(|p| {
            p.method == method && p.roadnet_sha256 == roadnet && p.flow_sha256 == flow
        })
    }))
}

/// The shipped checkpoint a run of `scenario` with `method` uses when no `--model` is given:
/// the dataset's own checkpoint for that method when one ships, City2's on the embedded City2,
/// City1's everywhere else.
pub fn shipped_model(scenario: &Scenario, method: &str) -> Result<&'static ShippedModel> {
    if let Some(model) = dataset_model(scenario, method)? {
        return Ok(model);
    }
    let name = match scenario {
        Scenario::Embedded(Embedded::City2) => "city2-gaussian1",
        _ => DEFAULT_MODEL_NAME,
    };
    Ok(ShippedModel::named(name).expect("City1's and City2's checkpoints ship"))
}

/// Writes the default shipped checkpoint (City1's) into `dir` (created if needed).
pub fn write_default_model(dir: &Path) -> Result<()> {
    ShippedModel::named(DEFAULT_MODEL_NAME)
        .expect("City1's checkpoint ships")
        .write(dir)
}

/// Writes the checkpoint [`shipped_model`] picks for `scenario` and `method` into
/// `dir/<name>` and returns that directory.
pub fn write_shipped_model(
    scenario: &Scenario,
    method: &str,
    dir: &Path,
) -> Result<std::path::PathBuf> {
    let model = shipped_model(scenario, method)?;
    let out = dir.join(model.name);
    model.write(&out)?;
    Ok(out)
}

/// A shipped checkpoint as a directory `bench` can load and a recording can name again:
/// `<temp>/fuzzylight-models/<name>-<digest>/`, written once (into a private directory, then
/// renamed into place, so parallel runs never see half a checkpoint) and reused.
pub fn materialise(model: &ShippedModel) -> Result<std::path::PathBuf> {
    let root = std::env::temp_dir().join("fuzzylight-models");
    let dir = root.join(format!("{}-{}", model.name, &hex(&model.digest())[..16]));
    if dir.join("meta.json").is_file() {
        return Ok(dir);
    }
    let tmp = root.join(format!(".{}-{}", model.name, std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    model.write(&tmp)?;
    if std::fs::rename(&tmp, &dir).is_err() {
        // Another process put it in place first.
        let _ = std::fs::remove_dir_all(&tmp);
        anyhow::ensure!(
            dir.join("meta.json").is_file(),
            "cannot put the shipped checkpoint {} into {}",
            model.name,
            dir.display()
        );
    }
    Ok(dir)
}

/// The shipped checkpoint whose [`fuzzylight_harness::recording::model_digest`] is `digest`,
/// written into `dir/<name>`: a run of a shipped model (`run` writes it into its temporary
/// directory, removed after the run) replays without that directory. `None` when no shipped
/// checkpoint has that digest.
pub fn write_shipped_model_with_digest(
    digest: &[u8; 32],
    dir: &Path,
) -> Result<Option<std::path::PathBuf>> {
    match SHIPPED.iter().find(|m| m.digest() == *digest) {
        Some(model) => {
            let out = dir.join(model.name);
            model.write(&out)?;
            Ok(Some(out))
        }
        None => Ok(None),
    }
}

fn write_files(dir: &Path, files: &Files) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    for (name, bytes) in files {
        let path = dir.join(name);
        std::fs::write(&path, bytes).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use fuzzylight_controller_node::duration::Agent;

    #[test]
    fn the_embedded_checkpoints_load_and_equal_the_repository_copies() {
        let dir = std::env::temp_dir().join(format!("fuzzylight-model-{}", std::process::id()));
        write_default_model(&dir).unwrap();
        let (agent, meta) = Agent::load(&dir).unwrap();
        assert_eq!(meta.scenario, "city1-default");
        assert_eq!(agent.rounds_trained(), 20);
        let _ = std::fs::remove_dir_all(&dir);
        for (scenario, scenario_name) in [
            (Scenario::CITY1, "city1-default"),
            (Scenario::Embedded(Embedded::City2), "city2-default"),
        ] {
            let written = write_shipped_model(&scenario, "fuzzylight", &dir).unwrap();
            let (agent, meta) = Agent::load(&written).unwrap();
            assert_eq!(meta.scenario, scenario_name);
            assert_eq!(agent.rounds_trained(), 20);
        }
        let _ = std::fs::remove_dir_all(&dir);
        for model in SHIPPED {
            let name = model.name;
            let repo = Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("models")
                .join(name);
            for (file, bytes) in &model.files {
                assert_eq!(
                    std::fs::read(repo.join(file)).unwrap(),
                    *bytes,
                    "{name}/{file}"
                );
            }
            // One digest scheme: the shipped bytes' digest is the repository copy's, and a
            // recording's digest finds the checkpoint again.
            let digest = model.digest();
            assert_eq!(
                fuzzylight_harness::recording::model_digest(&repo).unwrap(),
                digest,
                "{name}"
            );
            let found = write_shipped_model_with_digest(&digest, &dir).unwrap();
            assert_eq!(found, Some(dir.join(name)));
        }
        assert_eq!(
            write_shipped_model_with_digest(&[0; 32], &dir).unwrap(),
            None
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
