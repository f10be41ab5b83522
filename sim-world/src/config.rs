//! CityFlow's `config.json`.

use serde::Deserialize;

use crate::error::{LoadError, LoadErrorKind, parse_json};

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
}

/// The settings of a CityFlow config that this simulator honours.
#[derive(Debug, Clone, PartialEq)]
pub struct CityFlowConfig {
    /// Step length.
    pub interval: f64,
    /// Engine seed (cast to 32 bits as `std::mt19937::seed` does).
    pub seed: u32,
    /// `dir + roadnetFile` (plain concatenation, as CityFlow does).
    pub roadnet_path: String,
    /// `dir + flowFile`.
    pub flow_path: String,
    /// Phases change only through requests (true) or by the built-in timer (false).
    pub rl_traffic_light: bool,
}

/// Parses a config text; `file` names it in errors.
pub fn parse_config(text: &str, file: &str) -> Result<CityFlowConfig, LoadError> {
    let c: ConfigJson = parse_json(text, file)?;
    if c.lane_change {
        return Err(LoadError::new(
            file,
            "laneChange",
            LoadErrorKind::Unsupported("lane change (laneChange must be false)".into()),
        ));
    }
    if !crate::geometry::positive(c.interval) {
        return Err(LoadError::new(
            file,
            "interval",
            LoadErrorKind::Invalid(format!("interval must be positive, got {}", c.interval)),
        ));
    }
    let _ = c.save_replay;
    Ok(CityFlowConfig {
        interval: c.interval,
        seed: c.seed as u32,
        roadnet_path: format!("{}{}", c.dir, c.roadnet_file),
        flow_path: format!("{}{}", c.dir, c.flow_file),
        rl_traffic_light: c.rl_traffic_light,
    })
}
