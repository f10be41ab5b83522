//! Where a run's roadnet and flow come from: files given on the command line, or the embedded
//! default scenario.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use fuzzylight_sim_world::{World, WorldOptions};

/// A scenario: the files, or the embedded default.
#[derive(Debug, Clone, PartialEq)]
pub enum Scenario {
    /// The embedded City1 default (2 × 2 grid, one hour with a peak).
    Default,
    /// A roadnet and a flow file.
    Files {
        /// Roadnet JSON.
        roadnet: PathBuf,
        /// Flow JSON.
        flow: PathBuf,
    },
}

impl Scenario {
    /// From the optional `--roadnet/--flow` pair (both or neither).
    pub fn from_args(roadnet: Option<&Path>, flow: Option<&Path>) -> Result<Self> {
        match (roadnet, flow) {
            (None, None) => Ok(Self::Default),
            (Some(r), Some(f)) => Ok(Self::Files {
                roadnet: r.to_owned(),
                flow: f.to_owned(),
            }),
            (Some(_), None) => anyhow::bail!("--roadnet given without --flow"),
            (None, Some(_)) => anyhow::bail!("--flow given without --roadnet"),
        }
    }

    /// A short name for reports: the flow file's name without `.gz` and `.json`, or
    /// `city1-default`.
    pub fn name(&self) -> String {
        match self {
            Self::Default => "city1-default".into(),
            Self::Files { flow, .. } => match flow.file_name() {
                Some(name) => {
                    let name = name.to_string_lossy();
                    let name = name.strip_suffix(".gz").unwrap_or(&name);
                    name.strip_suffix(".json").unwrap_or(name).to_owned()
                }
                None => flow.display().to_string(),
            },
        }
    }

    /// Loads the world.
    pub fn load(&self, options: WorldOptions) -> Result<World> {
        match self {
            Self::Default => {
                let (roadnet, flow) = fuzzylight_sim_world::scenario::city1_default();
                World::from_json(
                    &roadnet,
                    "<embedded city1 roadnet>",
                    &flow,
                    "<embedded city1 flow>",
                    options,
                )
                .context("loading the embedded default scenario")
            }
            Self::Files { roadnet, flow } => World::from_files(roadnet, flow, options)
                .with_context(|| format!("loading {} and {}", roadnet.display(), flow.display())),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_files_scenario_is_named_by_its_flow_without_json_and_gz() {
        let files = |flow: &str| Scenario::Files {
            roadnet: "r.json".into(),
            flow: flow.into(),
        };
        assert_eq!(
            files("data/x/anon_3_4_jinan_real.json.gz").name(),
            "anon_3_4_jinan_real"
        );
        assert_eq!(
            files("../shared/anon_3_4_jinan_real.json").name(),
            "anon_3_4_jinan_real"
        );
        assert_eq!(Scenario::Default.name(), "city1-default");
    }
}
