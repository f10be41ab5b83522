//! The non-learning baselines on the public benchmark datasets, against the reference table of
//! CITYFLOW_MODEL.md (real CityFlow, lane change off, the 15 s protocol): log-ATT and engine ATT
//! within 0.1 % (the issue asks for 1 %; the port reproduces the table to its printed digits).

use std::path::PathBuf;

use fuzzylight_controller_node::BaselineKind;
use fuzzylight_deploy::experiment::{ControllerSpec, EpisodeConfig, run_episode};
use fuzzylight_sim_world::{World, WorldOptions};

fn datasets() -> Option<PathBuf> {
    let dir = std::env::var_os("FUZZYLIGHT_DATASETS")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/../../shared/datasets"
            ))
        });
    if dir.join("cityflow").is_dir() {
        Some(dir)
    } else {
        eprintln!(
            "SKIPPED: benchmark datasets not found at {} (set FUZZYLIGHT_DATASETS)",
            dir.display()
        );
        None
    }
}

/// (roadnet, flow, [(log, engine) for FixedTime, MaxPressure, Efficient-MP, Advanced-MP])
/// (log-ATT, engine ATT) for FixedTime, MaxPressure, Efficient-MP, Advanced-MP.
type Row = (&'static str, &'static str, [(f64, f64); 4]);

const TABLE: [Row; 4] = [
    (
        "jinan_3_4/roadnet_3_4.json",
        "jinan_3_4/anon_3_4_jinan_real.json",
        [
            (429.31, 499.90),
            (276.15, 321.13),
            (270.29, 315.60),
            (256.59, 302.35),
        ],
    ),
    (
        "jinan_3_4/roadnet_3_4.json",
        "jinan_3_4/anon_3_4_jinan_real_2000.json",
        [
            (370.32, 412.64),
            (246.86, 293.52),
            (240.67, 287.84),
            (242.71, 289.13),
        ],
    ),
    (
        "jinan_3_4/roadnet_3_4.json",
        "jinan_3_4/anon_3_4_jinan_real_2500.json",
        [
            (385.14, 445.70),
            (244.20, 290.81),
            (239.75, 286.70),
            (238.84, 284.52),
        ],
    ),
    (
        "hangzhou_4_4/roadnet_4_4.json",
        "hangzhou_4_4/anon_4_4_hangzhou_real.json",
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
    let Some(dir) = datasets() else { return };
    let mut failures = Vec::new();
    for (roadnet, flow, expected) in TABLE {
        for (kind, (log, engine)) in BaselineKind::ALL.into_iter().zip(expected) {
            let roadnet = dir.join("cityflow").join(roadnet);
            let flow = dir.join("cityflow").join(flow);
            let mut world = World::from_files(&roadnet, &flow, WorldOptions::default()).unwrap();
            let r = run_episode(
                &mut world,
                flow.to_str().unwrap(),
                0,
                &ControllerSpec::Baseline(kind),
                &EpisodeConfig::default(),
            )
            .unwrap();
            let rel = |got: f64, want: f64| (got - want).abs() / want;
            let line = format!(
                "{:<40} {:<13} log {:>7.2} (ref {:>7.2})  engine {:>7.2} (ref {:>7.2})  violations {}",
                flow.file_name().unwrap().to_string_lossy(),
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
    let Some(dir) = datasets() else { return };
    let roadnet = dir.join("cityflow/hangzhou_4_4/roadnet_4_4.json");
    let flow = dir.join("cityflow/hangzhou_4_4/anon_4_4_hangzhou_real.json");
    let run = || {
        let mut world = World::from_files(&roadnet, &flow, WorldOptions::default()).unwrap();
        let spec = ControllerSpec::Baseline(BaselineKind::AdvancedMp);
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
