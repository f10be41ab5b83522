//! The foreign roadnets (`data/foreign/`, public CityFlow files no one here wrote) under their
//! own signal plans through a CityFlow `config.json` (`rlTrafficLight: false`): the real
//! CityFlow's engine ATT within 0.01 % and exactly its vehicles left after 3600 steps
//! (`data/foreign/README.md`).

use std::path::PathBuf;

use fuzzylight_sim_world::World;
use fuzzylight_sim_world::data::{self, Foreign};

/// CityFlow 81ee0f4's engine ATT and `get_vehicle_count()` after 3600 steps.
fn reference(f: Foreign) -> (f64, usize) {
    match f {
        Foreign::CityFlowExample => (120.65543981481481, 310),
        Foreign::Atlanta1x5 => (1115.8535237217873, 54),
        Foreign::Cologne3 => (75.84321428571428, 42),
    }
}

fn config_for(f: Foreign, dir: &std::path::Path) -> Option<PathBuf> {
    let roadnet = data::require(f.roadnet(), "foreign roadnet")?;
    let flow = data::require(f.flow(), "foreign flow")?;
    let config = dir.join(format!("{}-config.json", f.name()));
    let text = serde_json::json!({
        "interval": 1.0, "seed": 0, "dir": "",
        "roadnetFile": roadnet.display().to_string(),
        "flowFile": flow.display().to_string(),
        "rlTrafficLight": false, "laneChange": false, "saveReplay": false,
    });
    std::fs::write(&config, text.to_string()).unwrap();
    Some(config)
}

#[test]
fn foreign_roadnets_under_their_own_plans_match_cityflow() {
    let dir = std::env::temp_dir().join(format!("fl-foreign-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for f in Foreign::ALL {
        let Some(config) = config_for(f, &dir) else {
            continue;
        };
        let mut w =
            World::from_cityflow_config(&config).unwrap_or_else(|e| panic!("{}: {e}", f.name()));
        for _ in 0..3600 {
            w.step();
        }
        let (att, left) = reference(f);
        let m = w.metrics();
        let rel = (m.engine_att - att).abs() / att;
        eprintln!(
            "{}: engine ATT {} (CityFlow {att}, {:.2e} relative), vehicles left {} (CityFlow {left})",
            f.name(),
            m.engine_att,
            rel,
            w.running_vehicles()
        );
        assert!(
            rel <= 1e-4,
            "{}: engine ATT {} vs {att}",
            f.name(),
            m.engine_att
        );
        assert_eq!(w.running_vehicles(), left, "{}: vehicles left", f.name());
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn the_clearance_is_five_seconds_in_steps_of_the_configs_interval() {
    use fuzzylight_sim_world::SignalConfig;
    let dir = std::env::temp_dir().join(format!("fl-foreign-interval-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for (interval, steps) in [(1.0, 5), (0.5, 10), (2.0, 3), (10.0, 1)] {
        assert_eq!(SignalConfig::for_interval(interval).clearance_steps, steps);
        let config = dir.join(format!("c-{interval}.json"));
        let text = serde_json::json!({
            "interval": interval, "seed": 0, "dir": "",
            "roadnetFile": "r.json", "flowFile": "f.json",
            "rlTrafficLight": true, "laneChange": false, "saveReplay": false,
        });
        std::fs::write(&config, text.to_string()).unwrap();
        let scenario = fuzzylight_sim_world::Scenario::from_cityflow_config(&config).unwrap();
        let options = scenario.controlled_options(3);
        assert_eq!(
            (
                options.interval,
                options.seed,
                options.signal.clearance_steps
            ),
            (interval, 3, steps)
        );
        assert!(scenario.roadnet_plan_options(3).roadnet_plan);
    }
}
