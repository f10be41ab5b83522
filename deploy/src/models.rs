//! The DDPG checkpoint shipped with the product: FuzzyLight trained 20 rounds on the embedded
//! City1 scenario under `gaussian:1` (`deploy/models/city1-gaussian1/`). It is compiled into
//! the `fuzzylight` binary, so `fuzzylight run` with no arguments needs no files beside it;
//! [`write_default_model`] puts it where the controller nodes can load it.

use std::path::Path;

use anyhow::{Context, Result};

/// Name of the shipped checkpoint.
pub const DEFAULT_MODEL_NAME: &str = "city1-gaussian1";

/// The files of the shipped checkpoint, as `Agent::save` writes them.
const FILES: [(&str, &[u8]); 5] = [
    (
        "meta.json",
        include_bytes!("../models/city1-gaussian1/meta.json"),
    ),
    (
        "actor.safetensors",
        include_bytes!("../models/city1-gaussian1/actor.safetensors"),
    ),
    (
        "critic.safetensors",
        include_bytes!("../models/city1-gaussian1/critic.safetensors"),
    ),
    (
        "target_actor.safetensors",
        include_bytes!("../models/city1-gaussian1/target_actor.safetensors"),
    ),
    (
        "target_critic.safetensors",
        include_bytes!("../models/city1-gaussian1/target_critic.safetensors"),
    ),
];

/// Writes the shipped checkpoint into `dir` (created if needed).
pub fn write_default_model(dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    for (name, bytes) in FILES {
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
    fn the_embedded_checkpoint_loads_and_equals_the_repository_copy() {
        let dir = std::env::temp_dir().join(format!("fuzzylight-model-{}", std::process::id()));
        write_default_model(&dir).unwrap();
        let (agent, meta) = Agent::load(&dir).unwrap();
        assert_eq!(meta.scenario, "city1-default");
        assert_eq!(agent.rounds_trained(), 20);
        let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/city1-gaussian1");
        for (name, bytes) in FILES {
            assert_eq!(std::fs::read(repo.join(name)).unwrap(), bytes, "{name}");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
