//! Any bytes as a node's config: the first line-feed-free part up to a NUL byte is the TOML
//! file, each line after it a `--set key=value` override. Every node's config type is loaded
//! and, when it loads, validated (errors, never a panic), and its printed form
//! (`--print-config`) loads back to the same config.
#![no_main]
use std::path::Path;

use fuzzylight_runtime::config::{Override, config_from_text, to_toml};
use libfuzzer_sys::fuzz_target;

fn try_load<T>(file: Option<(&str, &Path)>, overrides: &[Override], validate: fn(&T) -> anyhow::Result<()>)
where
    T: Default + serde::Serialize + serde::de::DeserializeOwned,
{
    if let Ok(config) = config_from_text::<T>(file, overrides) {
        let _ = validate(&config);
        let printed = to_toml(&config);
        let again: T = config_from_text(Some((&printed, Path::new("printed.toml"))), &[])
            .unwrap_or_else(|e| panic!("the printed config does not load: {e}\n{printed}"));
        assert_eq!(to_toml(&again), printed, "the printed config loads differently");
    }
}

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let (toml, sets) = text.split_once('\0').unwrap_or((text, ""));
    let overrides: Vec<Override> = sets
        .lines()
        .filter_map(|l| Override::parse(l, "--set").ok())
        .collect();
    let file = Some((toml, Path::new("fuzz.toml")));
    try_load(file, &overrides, fuzzylight_sim_world::node::WorldNodeConfig::validate);
    try_load(file, &overrides, fuzzylight_sensor_node::node::SensorNodeConfig::validate);
    try_load(file, &overrides, fuzzylight_channel_sim::node::ChannelNodeConfig::validate);
    try_load(file, &overrides, fuzzylight_controller_node::node::ControllerNodeConfig::validate);
});
