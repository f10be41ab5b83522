//! Issue 14: every controller on roadnets of any shape, across processes, equal to the
//! in-process run bit for bit and without a clearance violation. FuzzyLight runs the shipped
//! City1 checkpoint: its duration networks attend over any number of lanes.

use fuzzylight_sim_world::Scenario;
use fuzzylight_sim_world::data::Foreign;

use crate::common::{assert_same_metrics, cityflow_config, options};

#[test]
fn every_controller_runs_foreign_roadnets_across_processes_as_in_one() {
    for f in Foreign::ALL {
        // Its own plan off (`rlTrafficLight: true`): the controllers decide.
        let Some(config) = cityflow_config(f, true) else {
            return;
        };
        let scenario = Scenario::from_cityflow_config(&config).unwrap();
        let signals = scenario.load(scenario.options()).unwrap().signals().len();
        assert!(signals >= 1, "{f:?}");
        for controller in [
            "fixed-time",
            "max-pressure",
            "efficient-mp",
            "advanced-mp",
            "fuzzylight-phase",
            "fuzzylight",
        ] {
            let mut o = options(3600, controller);
            o.scenario = scenario.clone();
            o.noise = "gaussian:1.0".parse().unwrap();
            let result = fuzzylight_deploy::launcher::run_deployment(o)
                .unwrap_or_else(|e| panic!("{f:?} {controller}: {e:#}"));
            let w = &result.distributed.world;
            let bench = &result.in_process[0];
            assert!(w.completed, "{f:?} {controller}: {w:?}");
            assert_eq!(w.metrics.clearance_violations, 0, "{f:?} {controller}");
            assert!(w.signals.decisions > 0, "{f:?} {controller}");
            // The grid controllers decide once per controlled signal every 15 s: no node
            // for an intersection that runs its own plan.
            if controller != "fuzzylight" {
                assert_eq!(
                    w.signals.decisions,
                    signals as u64 * 240,
                    "{f:?} {controller}"
                );
            }
            assert_same_metrics(&w.metrics, &bench.metrics);
            assert_eq!(w.signals.decisions, bench.decisions, "{f:?} {controller}");
            assert_eq!(result.equal_to_in_process, Some(true), "{f:?} {controller}");
        }
    }
}
