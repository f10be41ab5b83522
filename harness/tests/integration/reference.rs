//! The non-learning baselines on the public benchmark datasets, against the reference table of
//! CITYFLOW_MODEL.md (real CityFlow, lane change off, the 15 s protocol): log-ATT and engine ATT
//! within 0.1 % (the issue asks for 1 %; the port reproduces the table to its printed digits).

use fuzzylight_controller_node::BaselineKind;
use fuzzylight_harness::experiment::{EpisodeConfig, NamedStrategy, run_episode};
use fuzzylight_sim_world::data::Dataset;
use fuzzylight_sim_world::{World, WorldOptions};

/// (dataset, [(log-ATT, engine ATT) for FixedTime, MaxPressure, Efficient-MP, Advanced-MP]).
type Row = (Dataset, [(f64, f64); 4]);

const TABLE: [Row; 4] = [
    (
        Dataset::JiNan1,
        [
            (429.31, 499.90),
            (276.15, 321.13),
            (270.29, 315.60),
            (256.59, 302.35),
        ],
    ),
    (
        Dataset::JiNan2,
        [
            (370.32, 412.64),
            (246.86, 293.52),
            (240.67, 287.84),
            (242.71, 289.13),
        ],
    ),
    (
        Dataset::JiNan3,
        [
            (385.14, 445.70),
            (244.20, 290.81),
            (239.75, 286.70),
            (238.84, 284.52),
        ],
    ),
    (
        Dataset::HangZhou1,
        [
            (497.98, 567.49),
            (289.98, 334.22),
            (286.36, 331.30),
            (284.70, 328.90),
        ],
    ),
];

#[test]
fn baselines_reproduce_the_cityflow_reference_table() {
    let mut failures = Vec::new();
    for (dataset, expected) in TABLE {
        let Some((roadnet, flow)) = dataset.require() else {
            return;
        };
        for (kind, (log, engine)) in BaselineKind::ALL.into_iter().zip(expected) {
            let mut world = World::from_files(&roadnet, &flow, WorldOptions::default()).unwrap();
            let r = run_episode(
                &mut world,
                dataset.name(),
                0,
                &NamedStrategy::Baseline(kind),
                &EpisodeConfig::default(),
            )
            .unwrap();
            let rel = |got: f64, want: f64| (got - want).abs() / want;
            let line = format!(
                "{:<10} {:<13} log {:>7.2} (ref {:>7.2})  engine {:>7.2} (ref {:>7.2})  violations {}",
                dataset.name(),
                kind.name(),
                r.metrics.log_att,
                log,
                r.metrics.engine_att,
                engine,
                r.metrics.clearance_violations
            );
            eprintln!("{line}");
            if rel(r.metrics.log_att, log) > 1e-3
                || rel(r.metrics.engine_att, engine) > 1e-3
                || r.metrics.clearance_violations != 0
            {
                failures.push(line);
            }
        }
    }
    assert!(
        failures.is_empty(),
        "outside 0.1 % of the reference table:\n{}",
        failures.join("\n")
    );
}

#[test]
fn same_seed_same_result_and_state_hash() {
    let Some((roadnet, flow)) = Dataset::HangZhou1.require() else {
        return;
    };
    let run = || {
        let mut world = World::from_files(&roadnet, &flow, WorldOptions::default()).unwrap();
        let spec = NamedStrategy::Baseline(BaselineKind::AdvancedMp);
        let config = EpisodeConfig {
            steps: 1200,
            ..EpisodeConfig::default()
        };
        let mut r = run_episode(&mut world, "hz1", 0, &spec, &config).unwrap();
        r.wall_seconds = 0.0;
        r
    };
    let (a, b) = (run(), run());
    // Debug, not PartialEq: a baseline's mean_green is NaN.
    assert_eq!(format!("{a:?}"), format!("{b:?}"));
    assert!(a.metrics.throughput > 0);
}
