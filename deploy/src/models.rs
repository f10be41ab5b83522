//! The DDPG checkpoints shipped with the product: FuzzyLight trained 20 rounds under
//! `gaussian:1` on the embedded City1 (`deploy/models/city1-gaussian1/`, the default) and on
//! the embedded City2 (`deploy/models/city2-gaussian1/`). Both are compiled into the
//! `fuzzylight` binary, so `fuzzylight run` needs no files beside it; [`write_shipped_model`]
//! puts the one of a scenario where the controller nodes can load it.

use std::path::Path;

use anyhow::{Context, Result};
use fuzzylight_sim_world::Scenario;
use fuzzylight_sim_world::scenario::Embedded;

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

const CITY1: Files = checkpoint!("city1-gaussian1");
const CITY2: Files = checkpoint!("city2-gaussian1");

/// The shipped checkpoint a run of `scenario` uses when no `--model` is given: City2's on the
/// embedded City2, City1's everywhere else. Returns its name (`city1-gaussian1`, ...).
pub fn shipped_model_name(scenario: &Scenario) -> &'static str {
    match scenario {
        Scenario::Embedded(Embedded::City2) => "city2-gaussian1",
        _ => DEFAULT_MODEL_NAME,
    }
}

fn files(name: &str) -> &'static Files {
    if name == "city2-gaussian1" {
        &CITY2
    } else {
        &CITY1
    }
}

/// Writes the default shipped checkpoint (City1's) into `dir` (created if needed).
pub fn write_default_model(dir: &Path) -> Result<()> {
    write_files(dir, &CITY1)
}

/// Writes the checkpoint [`shipped_model_name`] picks for `scenario` into `dir/<name>` and
/// returns that directory.
pub fn write_shipped_model(scenario: &Scenario, dir: &Path) -> Result<std::path::PathBuf> {
    let name = shipped_model_name(scenario);
    let out = dir.join(name);
    write_files(&out, files(name))?;
    Ok(out)
}

/// The shipped checkpoint whose [`fuzzylight_harness::recording::model_digest`] is `digest`,
/// written into `dir/<name>`: a run of a shipped model (`run` writes it into its temporary
/// directory, removed after the run) replays without that directory. `None` when no shipped
/// checkpoint has that digest.
pub fn write_shipped_model_with_digest(
    digest: &[u8; 32],
    dir: &Path,
) -> Result<Option<std::path::PathBuf>> {
    for name in ["city1-gaussian1", "city2-gaussian1"] {
        let out = dir.join(name);
        write_files(&out, files(name))?;
        if fuzzylight_harness::recording::model_digest(&out)? == *digest {
            return Ok(Some(out));
        }
    }
    Ok(None)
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
            let written = write_shipped_model(&scenario, &dir).unwrap();
            let (agent, meta) = Agent::load(&written).unwrap();
            assert_eq!(meta.scenario, scenario_name);
            assert_eq!(agent.rounds_trained(), 20);
            let name = shipped_model_name(&scenario);
            let repo = Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("models")
                .join(name);
            for (file, bytes) in files(name) {
                assert_eq!(
                    std::fs::read(repo.join(file)).unwrap(),
                    *bytes,
                    "{name}/{file}"
                );
            }
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
