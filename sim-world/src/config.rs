//! How a world runs ([`WorldOptions`]), and CityFlow's `config.json` (CITYFLOW_MODEL.md §1.1):
//! the one place a CityFlow config becomes a roadnet path, a flow path and the options it asks
//! for.

use std::path::Path;

use serde::Deserialize;

use crate::error::{LoadError, LoadErrorKind, parse_json};
use crate::files::read_text;
use crate::signal::SignalConfig;

/// How a world runs.
#[derive(Debug, Clone, PartialEq)]
pub struct WorldOptions {
    /// Step length T in seconds (1.0).
    pub interval: f64,
    /// Engine seed (0).
    pub seed: u32,
    /// Signal timing.
    pub signal: SignalConfig,
    /// Every signal runs the roadnet's own `lightphases` with their `time` (CityFlow's
    /// `rlTrafficLight: false`, CITYFLOW_MODEL.md §1.10): the built-in timer cycles through the
    /// phases from phase 0 and the signal state machines are off, so read the shown phase with
    /// [`crate::World::engine_phase`]. False: phases change only on request.
    pub roadnet_plan: bool,
    /// CityFlow's lane-change model (`laneChange: true`, CITYFLOW_MODEL.md §1.12).
    pub lane_change: bool,
}

impl Default for WorldOptions {
    fn default() -> Self {
        WorldOptions {
            interval: 1.0,
            seed: 0,
            signal: SignalConfig::default(),
            roadnet_plan: false,
            lane_change: false,
        }
    }
}

#[derive(Deserialize)]
#[serde(rename_all = "camelCase")]
struct ConfigJson {
    interval: f64,
    seed: i64,
    dir: String,
    roadnet_file: String,
    flow_file: String,
    rl_traffic_light: bool,
    #[serde(default)]
    lane_change: bool,
    save_replay: bool,
    #[serde(default)]
    roadnet_log_file: Option<String>,
    #[serde(default)]
    replay_log_file: Option<String>,
}

/// A CityFlow config as this simulator reads it.
#[derive(Debug, Clone, PartialEq)]
pub struct CityFlowConfig {
    /// The config file itself (for messages).
    pub file: String,
    /// `dir`: the prefix of every path in the config.
    pub dir: String,
    /// Step length.
    pub interval: f64,
    /// Engine seed (cast to 32 bits as `std::mt19937::seed` does).
    pub seed: u32,
    /// `dir + roadnetFile` (plain concatenation, as CityFlow does: relative to the current
    /// directory, not to the config file).
    pub roadnet_path: String,
    /// `dir + flowFile`.
    pub flow_path: String,
    /// Phases change only through requests (true) or by the roadnet's own plan (false).
    pub rl_traffic_light: bool,
    /// The lane-change model (§1.12) was asked for.
    pub lane_change: bool,
    /// A replay was asked for: `dir + roadnetLogFile` and `dir + replayLogFile`.
    pub replay: Option<(String, String)>,
}

impl CityFlowConfig {
    /// Reads and parses `path`.
    pub fn from_file(path: &Path) -> Result<Self, LoadError> {
        parse_config(&read_text(path)?, &path.display().to_string())
    }

    /// The world options it asks for: its interval and seed, the roadnet's own plan when
    /// `rlTrafficLight` is false, and the lane-change model when `laneChange` is true.
    pub fn world_options(&self) -> Result<WorldOptions, LoadError> {
        Ok(WorldOptions {
            interval: self.interval,
            seed: self.seed,
            roadnet_plan: !self.rl_traffic_light,
            lane_change: self.lane_change,
            signal: crate::SignalConfig::for_interval(self.interval),
        })
    }
}

/// Parses a config text; `file` names it in errors.
pub fn parse_config(text: &str, file: &str) -> Result<CityFlowConfig, LoadError> {
    let c: ConfigJson = parse_json(text, file)?;
    if !crate::geometry::positive(c.interval) {
        return Err(LoadError::new(
            file,
            "interval",
            LoadErrorKind::Invalid(format!("interval must be positive, got {}", c.interval)),
        ));
    }
    let replay = if c.save_replay {
        let need = |value: Option<String>, key: &str| {
            value.map(|v| format!("{}{v}", c.dir)).ok_or_else(|| {
                LoadError::new(
                    file,
                    key,
                    LoadErrorKind::Invalid(format!("saveReplay is true, so {key} is required")),
                )
            })
        };
        Some((
            need(c.roadnet_log_file, "roadnetLogFile")?,
            need(c.replay_log_file, "replayLogFile")?,
        ))
    } else {
        None
    };
    Ok(CityFlowConfig {
        file: file.to_owned(),
        dir: c.dir.clone(),
        interval: c.interval,
        seed: c.seed as u32,
        roadnet_path: format!("{}{}", c.dir, c.roadnet_file),
        flow_path: format!("{}{}", c.dir, c.flow_file),
        rl_traffic_light: c.rl_traffic_light,
        lane_change: c.lane_change,
        replay,
    })
}
