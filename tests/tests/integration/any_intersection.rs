//! Issue 14: every controller on roadnets of any shape — the foreign roadnets, the embedded
//! City2 and generated heterogeneous networks (three-way junctions, 2- and 4-lane approaches,
//! 5- and 8-phase plans) — across processes, equal to the in-process run bit for bit and
//! without a clearance violation. FuzzyLight runs the shipped City1 checkpoint: its duration
//! networks attend over any number of lanes.

use fuzzylight_sim_world::Scenario;
use fuzzylight_sim_world::data::Foreign;
use fuzzylight_sim_world::scenario::{
    DemandProfile, Embedded, NetSpec, PhasePlan, generate_network_flows, generate_network_roadnet,
};

use crate::common::{assert_same_metrics, cityflow_config, options, scratch_dir};

const CONTROLLERS: [&str; 6] = [
    "fixed-time",
    "max-pressure",
    "efficient-mp",
    "advanced-mp",
    "fuzzylight-phase",
    "fuzzylight",
];

/// Runs every controller on `scenario` through `run` (separate processes) and in process, and
/// checks they agree bit for bit, decide at every controlled signal and violate no clearance.
fn every_controller_across_processes(name: &str, scenario: &Scenario) {
    let signals = scenario.load(scenario.options()).unwrap().signals().len();
    assert!(signals >= 1, "{name}");
    for controller in CONTROLLERS {
        let mut o = options(3600, controller);
        o.scenario = scenario.clone();
        o.noise = "gaussian:1.0".parse().unwrap();
        let result = fuzzylight_deploy::launcher::run_deployment(o)
            .unwrap_or_else(|e| panic!("{name} {controller}: {e:#}"));
        let w = &result.distributed.world;
        let bench = &result.in_process[0];
        assert!(w.completed, "{name} {controller}: {w:?}");
        assert_eq!(w.metrics.clearance_violations, 0, "{name} {controller}");
        assert!(w.signals.decisions > 0, "{name} {controller}");
        // The grid controllers decide once per controlled signal every 15 s: no node for an
        // intersection that runs its own plan.
        if controller != "fuzzylight" {
            assert_eq!(
                w.signals.decisions,
                signals as u64 * 240,
                "{name} {controller}"
            );
        }
        assert_same_metrics(&w.metrics, &bench.metrics);
        assert_eq!(w.signals.decisions, bench.decisions, "{name} {controller}");
        assert_eq!(
            result.equal_to_in_process,
            Some(true),
            "{name} {controller}"
        );
    }
}

#[test]
fn every_controller_runs_foreign_roadnets_across_processes_as_in_one() {
    for f in Foreign::ALL {
        // Its own plan off (`rlTrafficLight: true`): the controllers decide.
        let Some(config) = cityflow_config(f, true) else {
            return;
        };
        let scenario = Scenario::from_cityflow_config(&config).unwrap();
        every_controller_across_processes(&format!("{f:?}"), &scenario);
    }
}

#[test]
fn every_controller_runs_city2_across_processes_as_in_one() {
    let scenario = Scenario::Embedded(Embedded::City2);
    let world = scenario.load(scenario.options()).unwrap();
    assert_eq!(world.signals().len(), 18);
    every_controller_across_processes("city2", &scenario);
}

/// A generated network written to this test's scratch directory.
fn generated(name: &str, spec: NetSpec) -> Scenario {
    let dir = scratch_dir(&format!("generated-{name}"));
    let parts = [spec];
    let roadnet = generate_network_roadnet(&parts).unwrap();
    let flow = generate_network_flows(&parts, &DemandProfile::default(), 3).unwrap();
    std::fs::write(dir.join("roadnet.json"), roadnet).unwrap();
    std::fs::write(dir.join("flow.json"), flow).unwrap();
    Scenario::Files {
        roadnet: dir.join("roadnet.json"),
        flow: dir.join("flow.json"),
    }
}

#[test]
fn every_controller_runs_generated_heterogeneous_networks_across_processes_as_in_one() {
    let t = |s: &str| s.parse().unwrap();
    // An arterial: 2-lane main road, 4-lane cross streets, a three-way junction, 5 phases.
    let arterial = NetSpec {
        rows: 1,
        cols: 3,
        ew_lengths: vec![800.0, 400.0, 800.0, 400.0],
        ns_lengths: vec![400.0],
        ew_lanes: vec![2],
        ns_lanes: vec![4],
        three_way: vec![t("2:1:north")],
        plan: PhasePlan::Paired,
        node_offset: (0, 0),
        origin: (0.0, 0.0),
    };
    // A grid: 4- and 2-lane roads, two three-way junctions, 8 phases alternating green and
    // clearance.
    let grid = NetSpec {
        rows: 2,
        cols: 2,
        ew_lengths: vec![400.0],
        ns_lengths: vec![800.0, 400.0, 800.0],
        ew_lanes: vec![4, 2],
        ns_lanes: vec![2, 4],
        three_way: vec![t("1:2:north"), t("2:1:east")],
        plan: PhasePlan::Alternating,
        node_offset: (0, 0),
        origin: (0.0, 0.0),
    };
    for (name, spec) in [("arterial", arterial), ("grid", grid)] {
        let scenario = generated(name, spec);
        let world = scenario.load(scenario.options()).unwrap();
        assert_eq!(world.uncontrolled().len(), 0, "{name}");
        every_controller_across_processes(name, &scenario);
    }
}
