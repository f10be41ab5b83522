//! Where a run's roadnet and flow come from: a pair of files, a CityFlow `config.json`, or an
//! embedded scenario (City1, the default, or City2).
//! The one home of that choice: the world node's config, the CLI, the experiments and the
//! benchmarks all load their world through [`Scenario`].

use std::path::{Path, PathBuf};

use crate::config::CityFlowConfig;
use crate::scenario::Embedded;
use crate::{LoadError, World, WorldOptions};

/// A scenario: the files, or an embedded one.
#[derive(Debug, Clone, PartialEq)]
pub enum Scenario {
    /// An embedded scenario (`city1`, the default, or `city2`).
    Embedded(Embedded),
    /// A roadnet and a flow file (CityFlow JSON, plain or gzipped).
    Files {
        /// Roadnet JSON.
        roadnet: PathBuf,
        /// Flow JSON.
        flow: PathBuf,
    },
    /// A CityFlow `config.json`: its roadnet and flow files, and the world options it asks
    /// for (interval, seed, signal plan), derived once when the config was read.
    CityFlow {
        /// The config.
        config: Box<CityFlowConfig>,
        /// Its [`CityFlowConfig::world_options`].
        options: WorldOptions,
    },
}

/// Why a scenario cannot be chosen or loaded.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    /// One file of the pair without the other.
    #[error("--{given} given without --{missing}")]
    Unpaired {
        /// The file given (`roadnet` or `flow`).
        given: &'static str,
        /// The file missing.
        missing: &'static str,
    },
    /// The files do not load.
    #[error("loading {} and {}", roadnet.display(), flow.display())]
    Files {
        /// Roadnet file.
        roadnet: PathBuf,
        /// Flow file.
        flow: PathBuf,
        /// Why (names the file and the place in it).
        #[source]
        source: Box<LoadError>,
    },
    /// The CityFlow config does not load.
    #[error("reading the CityFlow config")]
    Config(#[source] Box<LoadError>),
    /// The embedded default does not load (a bug of this build).
    #[error("loading an embedded scenario")]
    Embedded(#[source] Box<LoadError>),
}

impl Scenario {
    /// The embedded City1, the default scenario.
    pub const CITY1: Scenario = Scenario::Embedded(Embedded::City1);

    /// From an optional roadnet and flow (`--roadnet/--flow`, or a node config's `roadnet` and
    /// `flow`): both, or neither for the default.
    pub fn from_args(roadnet: Option<&Path>, flow: Option<&Path>) -> Result<Self, SourceError> {
        match (roadnet, flow) {
            (None, None) => Ok(Self::CITY1),
            (Some(r), Some(f)) => Ok(Self::Files {
                roadnet: r.to_owned(),
                flow: f.to_owned(),
            }),
            (Some(_), None) => Err(SourceError::Unpaired {
                given: "roadnet",
                missing: "flow",
            }),
            (None, Some(_)) => Err(SourceError::Unpaired {
                given: "flow",
                missing: "roadnet",
            }),
        }
    }

    /// From a CityFlow `config.json` (`--cityflow-config`).
    pub fn from_cityflow_config(path: &Path) -> Result<Self, SourceError> {
        let config =
            CityFlowConfig::from_file(path).map_err(|e| SourceError::Config(Box::new(e)))?;
        let options = config
            .world_options()
            .map_err(|e| SourceError::Config(Box::new(e)))?;
        Ok(Self::CityFlow {
            config: Box::new(config),
            options,
        })
    }

    /// The world options the scenario itself asks for: a CityFlow config's interval, seed and
    /// signal plan; the defaults otherwise. Callers override fields their flags name.
    pub fn options(&self) -> WorldOptions {
        match self {
            Self::CityFlow { options, .. } => options.clone(),
            _ => WorldOptions::default(),
        }
    }

    /// The options of a run whose signals controllers command: the scenario's interval, the
    /// world seed `seed`, phases only on request.
    pub fn controlled_options(&self, seed: u32) -> WorldOptions {
        WorldOptions {
            seed,
            roadnet_plan: false,
            ..self.options()
        }
    }

    /// The options of a run under the roadnet's own plan (CityFlow's built-in timer on every
    /// signal): the scenario's interval, the world seed `seed`.
    pub fn roadnet_plan_options(&self, seed: u32) -> WorldOptions {
        WorldOptions {
            seed,
            roadnet_plan: true,
            ..self.options()
        }
    }

    /// The roadnet and flow files, if the scenario has files (the embedded default has none).
    pub fn files(&self) -> Option<(PathBuf, PathBuf)> {
        match self {
            Self::Embedded(_) => None,
            Self::Files { roadnet, flow } => Some((roadnet.clone(), flow.clone())),
            Self::CityFlow { config: c, .. } => {
                Some((c.roadnet_path.clone().into(), c.flow_path.clone().into()))
            }
        }
    }

    /// A short name for reports: the flow file's name without `.gz` and `.json`, or
    /// `city1-default` / `city2-default` for an embedded scenario.
    pub fn name(&self) -> String {
        match self {
            Self::Embedded(e) => format!("{e}-default"),
            Self::CityFlow { config: c, .. } => Self::stem(Path::new(&c.flow_path)),
            Self::Files { flow, .. } => Self::stem(flow),
        }
    }

    /// The name a reader knows it by, for titles and tables: the paper's dataset name
    /// (`JiNan1`, …) when the flow file is a benchmark dataset's, `City1` / `City2` for an
    /// embedded scenario, else [`Self::name`].
    pub fn label(&self) -> String {
        match self {
            Self::Embedded(e) => e.label().to_owned(),
            _ => {
                let flow = self.files().map(|(_, f)| f);
                let file = flow
                    .as_deref()
                    .and_then(Path::file_name)
                    .map(|f| f.to_string_lossy().into_owned());
                match file
                    .as_deref()
                    .and_then(crate::data::Dataset::from_flow_name)
                {
                    Some(d) => d.name().to_owned(),
                    None => self.name(),
                }
            }
        }
    }

    /// The flow file's name without `.gz` and `.json`; a file named just `flow` (as in
    /// CityFlow's examples and the foreign roadnets) is named by its folder.
    fn stem(flow: &Path) -> String {
        let Some(name) = flow.file_name() else {
            return flow.display().to_string();
        };
        let name = name.to_string_lossy();
        let name = name.strip_suffix(".gz").unwrap_or(&name);
        let name = name.strip_suffix(".json").unwrap_or(name);
        let folder = flow
            .parent()
            .and_then(Path::file_name)
            .map(|f| f.to_string_lossy().into_owned());
        match folder {
            Some(folder) if name == "flow" && !folder.is_empty() => folder,
            _ => name.to_owned(),
        }
    }

    /// Loads the world.
    pub fn load(&self, options: WorldOptions) -> Result<World, SourceError> {
        match self {
            Self::Embedded(e) => {
                let (roadnet, flow) = e.files();
                World::from_json(
                    &roadnet,
                    &format!("<embedded {e} roadnet>"),
                    &flow,
                    &format!("<embedded {e} flow>"),
                    options,
                )
                .map_err(|e| SourceError::Embedded(Box::new(e)))
            }
            Self::Files { roadnet, flow } => Self::load_files(roadnet, flow, options),
            Self::CityFlow { config: c, .. } => {
                Self::load_files(Path::new(&c.roadnet_path), Path::new(&c.flow_path), options)
            }
        }
    }
}

impl Scenario {
    fn load_files(
        roadnet: &Path,
        flow: &Path,
        options: WorldOptions,
    ) -> Result<World, SourceError> {
        World::from_files(roadnet, flow, options).map_err(|source| SourceError::Files {
            roadnet: roadnet.to_owned(),
            flow: flow.to_owned(),
            source: Box::new(source),
        })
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
        assert_eq!(Scenario::CITY1.name(), "city1-default");
        assert_eq!(
            files("data/foreign/cologne3/flow.json.gz").name(),
            "cologne3"
        );
    }

    #[test]
    fn a_file_without_its_pair_is_refused_and_a_bad_file_is_named() {
        let r = Path::new("r.json");
        assert_eq!(Scenario::from_args(None, None).unwrap(), Scenario::CITY1);
        let e = Scenario::from_args(Some(r), None).unwrap_err();
        assert_eq!(e.to_string(), "--roadnet given without --flow");
        let e = Scenario::from_args(None, Some(r)).unwrap_err();
        assert_eq!(e.to_string(), "--flow given without --roadnet");
        let missing = Scenario::Files {
            roadnet: "no/such/roadnet.json".into(),
            flow: "no/such/flow.json".into(),
        };
        let Err(e) = missing.load(WorldOptions::default()) else {
            panic!("a missing file loaded");
        };
        assert!(e.to_string().contains("no/such/roadnet.json"), "{e}");
        assert!(Scenario::CITY1.load(WorldOptions::default()).is_ok());
    }
}
