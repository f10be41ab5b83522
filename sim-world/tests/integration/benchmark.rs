//! The benchmark protocol (15 s decisions through the signal state machine) against the reference CityFlow numbers of CITYFLOW_MODEL.md.

use super::common;

use fuzzylight_sim_world::data::Dataset;
use fuzzylight_sim_world::{IntersectionObservation, Metrics, SignalConfig, World, WorldOptions};

/// Runs 3600 steps, asking `decide(world, signal, obs)` for a phase every 15 s.
fn run(
    world: &mut World,
    mut decide: impl FnMut(&World, usize, &IntersectionObservation) -> usize,
) -> Metrics {
    let mut obs = IntersectionObservation::default();
    assert!(
        world.uncontrolled().is_empty(),
        "{:?}",
        world.uncontrolled()
    );
    for _ in 0..3600 {
        if world.step_count().is_multiple_of(15) {
            for i in 0..world.signals().len() {
                world.observe(i, &mut obs);
                let p = decide(world, i, &obs);
                world.request_phase(i, p).unwrap();
            }
        }
        world.step();
    }
    world.metrics()
}

fn fixed_time(world: &World, i: usize, _: &IntersectionObservation) -> usize {
    let s = world.signal_state(i);
    if !s.in_clearance && s.elapsed_steps >= 15 {
        s.current_green % 4 + 1
    } else {
        s.requested
    }
}

/// Each phase's pressure (index 1..=4; 0 unused): the waiting vehicles on its entering lanes
/// less those on their downstream lanes divided by `downstream_divisor` (1 for MaxPressure, 3
/// for Efficient-MP).
fn phase_pressures(
    world: &World,
    i: usize,
    obs: &IntersectionObservation,
    downstream_divisor: f64,
) -> [f64; 5] {
    let l = &world.signals()[i];
    let pressure = |j: usize| {
        let down: u32 = l.downstream[j]
            .iter()
            .map(|&k| obs.exiting[k].waiting)
            .sum();
        f64::from(obs.entering[j].waiting) - f64::from(down) / downstream_divisor
    };
    let mut p = [0.0; 5];
    for (k, score) in p.iter_mut().enumerate().skip(1) {
        *score = l.phase_lanes[k].iter().map(|&j| pressure(j)).sum();
    }
    p
}

/// The phase with the highest score and its score, the first on ties.
fn best_phase(scores: &[f64; 5]) -> (usize, f64) {
    let mut best = (1, f64::NEG_INFINITY);
    for (k, &score) in scores.iter().enumerate().skip(1) {
        if score > best.1 {
            best = (k, score);
        }
    }
    best
}

fn max_pressure(world: &World, i: usize, obs: &IntersectionObservation) -> usize {
    best_phase(&phase_pressures(world, i, obs, 1.0)).0
}

fn efficient_mp(world: &World, i: usize, obs: &IntersectionObservation) -> usize {
    best_phase(&phase_pressures(world, i, obs, 3.0)).0
}

/// Advanced-MP (W = 1): keep the current phase while its effective running vehicles
/// (within 167 m of the untrimmed road end, not stopped) are at least the best pressure.
fn advanced_mp(world: &World, i: usize, obs: &IntersectionObservation) -> usize {
    let l = &world.signals()[i];
    let best = best_phase(&phase_pressures(world, i, obs, 3.0));
    if world.step_count() == 0 {
        return best.0;
    }
    let running = |j: usize| {
        let range = l.entering[j].road_length - 167.0;
        let v = &obs.entering[j].vehicles;
        let near = v.iter().filter(|x| x.distance >= range).count();
        let stopped = v
            .iter()
            .filter(|x| x.distance >= range && x.speed <= 0.1)
            .count();
        (near - stopped) as f64
    };
    let cur = world.signal_state(i).current_green;
    let d: f64 = l.phase_lanes[cur].iter().map(|&j| running(j)).sum();
    if d >= best.1 { cur } else { best.0 }
}

/// (dataset, log/engine ATT of FixedTime, MaxPressure, Efficient-MP, Advanced-MP).
const REFERENCE: [(Dataset, [f64; 8]); 4] = [
    (
        Dataset::JiNan1,
        [
            429.31, 499.90, 276.15, 321.13, 270.29, 315.60, 256.59, 302.35,
        ],
    ),
    (
        Dataset::JiNan2,
        [
            370.32, 412.64, 246.86, 293.52, 240.67, 287.84, 242.71, 289.13,
        ],
    ),
    (
        Dataset::JiNan3,
        [
            385.14, 445.70, 244.20, 290.81, 239.75, 286.70, 238.84, 284.52,
        ],
    ),
    (
        Dataset::HangZhou1,
        [
            497.98, 567.49, 289.98, 334.22, 286.36, 331.30, 284.70, 328.90,
        ],
    ),
];

#[test]
fn baselines_reproduce_reference_on_every_dataset() {
    type Rule = fn(&World, usize, &IntersectionObservation) -> usize;
    let rules: [(&str, Rule); 4] = [
        ("FixedTime", fixed_time),
        ("MaxPressure", max_pressure),
        ("Efficient-MP", efficient_mp),
        ("Advanced-MP", advanced_mp),
    ];
    let mut bad = Vec::new();
    for (dataset, want) in REFERENCE {
        let Some((r, f)) = common::dataset(dataset) else {
            return;
        };
        for (k, (name, rule)) in rules.iter().enumerate() {
            let mut w = World::from_files(&r, &f, WorldOptions::default()).unwrap();
            let m = run(&mut w, rule);
            let (log, eng) = (want[2 * k], want[2 * k + 1]);
            let ok = (m.log_att - log).abs() < 0.01 && (m.engine_att - eng).abs() < 0.01;
            eprintln!(
                "{name} {dataset}: log {:.3} / engine {:.3}, reference {log} / {eng} {}",
                m.log_att,
                m.engine_att,
                if ok { "ok" } else { "DIFFERS" }
            );
            assert_eq!(m.clearance_violations, 0);
            if !ok {
                bad.push(format!("{name} {dataset}"));
            }
        }
    }
    assert!(bad.is_empty(), "differs from the reference: {bad:?}");
}

#[test]
fn layouts_follow_the_benchmark_naming() {
    let Some(w) = common::jinan1(SignalConfig::default()) else {
        return;
    };
    assert_eq!(w.signals().len(), 12);
    let l = &w.signals()[0];
    assert_eq!(l.id, "intersection_1_1");
    let ids: Vec<&str> = l.entering.iter().map(|x| x.lane_id.as_str()).collect();
    assert_eq!(&ids[..3], ["road_0_1_0_0", "road_0_1_0_1", "road_0_1_0_2"]);
    assert_eq!(&ids[3..6], ["road_2_1_2_0", "road_2_1_2_1", "road_2_1_2_2"]);
    assert_eq!(&ids[6..9], ["road_1_2_3_0", "road_1_2_3_1", "road_1_2_3_2"]);
    assert_eq!(
        &ids[9..12],
        ["road_1_0_1_0", "road_1_0_1_1", "road_1_0_1_2"]
    );
    let ex: Vec<&str> = l
        .exiting
        .iter()
        .step_by(3)
        .map(|x| x.lane_id.as_str())
        .collect();
    assert_eq!(
        ex,
        [
            "road_1_1_0_0",
            "road_1_1_2_0",
            "road_1_1_3_0",
            "road_1_1_1_0"
        ]
    );
    assert_eq!(l.phase_lanes[1], vec![1, 4]);
    assert_eq!(l.phase_lanes[2], vec![7, 10]);
    assert_eq!(l.phase_lanes[3], vec![0, 3]);
    assert_eq!(l.phase_lanes[4], vec![6, 9]);
    assert_eq!(l.num_phases, 9);
    // W through goes east: to road_1_1_0 (exiting 0..3)
    assert_eq!(l.downstream[1], [0, 1, 2]);
    assert_eq!(l.entering[0].road_length, 400.0);
    assert_eq!(l.entering[0].length, 385.0);
}
