//! The benchmark protocol (15 s decisions through the signal state machine) against the reference CityFlow numbers of CITYFLOW_MODEL.md.

use super::common;

use fuzzylight_sim_world::{IntersectionObservation, Metrics, World, WorldOptions};

/// Runs 3600 steps, asking `decide(world, signal, obs)` for a phase every 15 s.
fn run(
    world: &mut World,
    mut decide: impl FnMut(&World, usize, &IntersectionObservation) -> usize,
) -> Metrics {
    let mut obs = IntersectionObservation::default();
    for i in 0..world.signals().len() {
        assert!(
            world.layout_error(i).is_none(),
            "{:?}",
            world.layout_error(i)
        );
    }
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

fn max_pressure(world: &World, i: usize, obs: &IntersectionObservation) -> usize {
    let l = &world.signals()[i];
    let pressure = |j: usize| {
        let down: u32 = l.downstream[j]
            .iter()
            .map(|&k| obs.exiting[k].waiting)
            .sum();
        f64::from(obs.entering[j].waiting) - f64::from(down)
    };
    let mut best = (1, f64::NEG_INFINITY);
    for p in 1..=4 {
        let score: f64 = l.phase_lanes[p].iter().map(|&j| pressure(j)).sum();
        if score > best.1 {
            best = (p, score);
        }
    }
    best.0
}

fn jinan1() -> Option<World> {
    let (r, f) = common::jinan("anon_3_4_jinan_real.json")?;
    Some(World::from_files(&r, &f, WorldOptions::default()).unwrap())
}

#[test]
fn fixed_time_reproduces_reference_jinan1() {
    let Some(mut w) = jinan1() else { return };
    let m = run(&mut w, fixed_time);
    eprintln!("FixedTime JiNan1: {m:?}");
    assert!((m.log_att - 429.31).abs() < 0.01, "log-ATT {}", m.log_att);
    assert!(
        (m.engine_att - 499.90).abs() < 0.01,
        "engine ATT {}",
        m.engine_att
    );
    assert_eq!(m.clearance_violations, 0);
}

#[test]
fn max_pressure_reproduces_reference_jinan1() {
    let Some(mut w) = jinan1() else { return };
    let m = run(&mut w, max_pressure);
    eprintln!("MaxPressure JiNan1: {m:?}");
    assert!((m.log_att - 276.15).abs() < 0.01, "log-ATT {}", m.log_att);
    assert!(
        (m.engine_att - 321.13).abs() < 0.01,
        "engine ATT {}",
        m.engine_att
    );
    assert_eq!(m.clearance_violations, 0);
}

#[test]
fn layouts_follow_the_benchmark_naming() {
    let Some(w) = jinan1() else { return };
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
