//! Tiny hand-made scenarios with expected outcomes, and determinism.

use serde_json::{Value, json};

use fuzzylight_sim_world::{World, WorldOptions};

use super::common;
use fuzzylight_sim_world::data::Dataset;

/// A one-way corridor along the x axis: intersection k at `xs[k]`, road k from k to k+1,
/// `lanes` lanes each; intersection k is signalised when `signalised[k]` (width 10, one
/// straight roadLink with lane i → lane i, phase 0 = nothing green, phase 1 = green).
fn corridor(xs: &[f64], signalised: &[bool], lanes: usize) -> String {
    let n = xs.len();
    let lane_objs: Vec<Value> = (0..lanes)
        .map(|_| json!({"width": 4, "maxSpeed": 11.111}))
        .collect();
    let roads: Vec<Value> = (0..n - 1)
        .map(|k| {
            json!({"id": format!("road_{k}"), "startIntersection": format!("i{k}"),
                   "endIntersection": format!("i{}", k + 1),
                   "points": [{"x": xs[k], "y": 0}, {"x": xs[k + 1], "y": 0}], "lanes": lane_objs})
        })
        .collect();
    let inters: Vec<Value> = (0..n)
        .map(|k| {
            let mut roads_here = vec![];
            if k > 0 {
                roads_here.push(format!("road_{}", k - 1));
            }
            if k + 1 < n {
                roads_here.push(format!("road_{k}"));
            }
            if signalised[k] {
                let lls: Vec<Value> = (0..lanes).map(|i| json!({"startLaneIndex": i, "endLaneIndex": i})).collect();
                json!({"id": format!("i{k}"), "point": {"x": xs[k], "y": 0}, "virtual": false, "width": 10,
                       "roads": roads_here,
                       "roadLinks": [{"type": "go_straight", "startRoad": format!("road_{}", k - 1),
                                      "endRoad": format!("road_{k}"), "laneLinks": lls}],
                       "trafficLight": {"lightphases": [{"time": 5, "availableRoadLinks": []},
                                                        {"time": 30, "availableRoadLinks": [0]}]}})
            } else {
                json!({"id": format!("i{k}"), "point": {"x": xs[k], "y": 0}, "virtual": true, "roads": roads_here})
            }
        })
        .collect();
    json!({"intersections": inters, "roads": roads}).to_string()
}

fn vehicle() -> Value {
    json!({"length": 5.0, "width": 2.0, "maxPosAcc": 2.0, "maxNegAcc": 4.5, "usualPosAcc": 2.0,
           "usualNegAcc": 4.5, "minGap": 2.5, "maxSpeed": 11.111, "headwayTime": 2})
}

fn flow(route: &[&str], start: i64, end: i64, interval: f64) -> Value {
    json!({"vehicle": vehicle(), "route": route, "interval": interval, "startTime": start, "endTime": end})
}

fn world(roadnet: &str, flows: &[Value], seed: u32) -> World {
    let f = Value::Array(flows.to_vec()).to_string();
    World::from_json(
        roadnet,
        "corridor.json",
        &f,
        "flows.json",
        WorldOptions {
            seed,
            ..Default::default()
        },
    )
    .unwrap()
}

#[test]
fn single_vehicle_arrives_at_the_expected_step() {
    let net = corridor(&[0.0, 500.0, 1000.0], &[false, true, false], 1);
    let mut w = world(&net, &[flow(&["road_0", "road_1"], 0, 0, 1.0)], 0);
    let g = w.geometry();
    assert_eq!(g.lanes[0].length, 490.0);
    assert!(
        (g.links[0].length - 20.0).abs() < 1e-9,
        "generated link {}",
        g.links[0].length
    );
    // 490 + 20 + 490 = 1000 m: 1, 4, 9, 16, 25, then 11.111 per step from 35.5555 at t = 6.
    while w.metrics().throughput == 0 {
        assert!(w.step_count() < 200);
        w.step();
    }
    assert_eq!(w.step_count(), 93);
    let m = w.metrics();
    assert_eq!(m.engine_att, 92.0);
    assert_eq!((m.vehicles, m.throughput, m.stops_per_vehicle), (1, 1, 0.0));
    assert_eq!(w.live_vehicles(), 0);
}

#[test]
fn red_light_stops_a_vehicle_before_the_stop_line() {
    let net = corridor(&[0.0, 500.0, 1000.0], &[false, true, false], 1);
    let mut w = world(&net, &[flow(&["road_0", "road_1"], 0, 0, 1.0)], 0);
    w.set_raw_phase(0, 0);
    for _ in 0..150 {
        w.step();
    }
    let s = w.vehicle_state("flow_0_0").unwrap();
    assert_eq!(s.drivable, "road_0_0");
    assert_eq!(s.speed, 0.0);
    assert!(
        s.distance <= 490.0 && s.distance > 480.0,
        "stopped at {}",
        s.distance
    );
    assert_eq!(w.metrics().stops_per_vehicle, 1.0);
    w.set_raw_phase(0, 1);
    let mut steps = 0;
    while w.metrics().throughput == 0 {
        w.step();
        steps += 1;
        assert!(steps < 200);
    }
    assert!(w.step_count() > 150);
}

#[test]
fn spillback_holds_vehicles_at_a_green_stop_line() {
    // i1 green, i2 red; road_1 is only 80 m long and fills up.
    let net = corridor(&[0.0, 500.0, 600.0, 1100.0], &[false, true, true, false], 1);
    let mut w = world(
        &net,
        &[flow(&["road_0", "road_1", "road_2"], 0, 300, 2.0)],
        0,
    );
    w.set_raw_phase(0, 1);
    w.set_raw_phase(1, 0);
    for _ in 0..400 {
        w.step();
    }
    let short = w.lane_vehicles("road_1_0").unwrap();
    assert!(
        short.len() >= 8 && short.len() <= 11,
        "{} vehicles on the 80 m lane",
        short.len()
    );
    let tail = short.last().unwrap().1;
    assert!(tail.distance <= 10.0 && tail.speed < 2.0, "tail {tail:?}");
    let (_, front) = w.lane_vehicles("road_0_0").unwrap()[0].clone();
    assert_eq!(front.speed, 0.0);
    assert!(front.to_stop_line < 5.0, "front {front:?}");
    // only a vehicle that was already on the link when the tail stopped waits inside
    let on_lanes = short.len() + w.lane_vehicles("road_0_0").unwrap().len();
    assert!(w.running_vehicles() - on_lanes <= 1);
}

#[test]
fn at_most_one_vehicle_enters_a_lane_per_step() {
    let net = corridor(&[0.0, 500.0, 1000.0], &[false, true, false], 1);
    let mut w = world(&net, &[flow(&["road_0", "road_1"], 0, 19, 1.0)], 0);
    let mut last = 0;
    for _ in 0..20 {
        w.step();
        let r = w.running_vehicles();
        assert!(r <= last + 1);
        last = r;
    }
    // a queue at an entry lane drains at about one vehicle per 3 s
    assert!((6..=8).contains(&last), "{last} entered in 20 s");
    assert_eq!(w.live_vehicles(), 20);
    assert_eq!(w.metrics().vehicles, 20);
}

#[test]
fn single_road_routes_are_dropped_and_the_flow_disabled() {
    let net = corridor(&[0.0, 500.0, 1000.0], &[false, true, false], 1);
    let mut w = world(
        &net,
        &[
            flow(&["road_1"], 0, 10, 1.0),
            flow(&["road_0", "road_1"], 0, 0, 1.0),
        ],
        0,
    );
    for _ in 0..5 {
        w.step();
    }
    assert_eq!(w.metrics().vehicles, 1);
    assert!(w.vehicle_state("flow_1_0").is_some());
    assert!(w.vehicle_state("flow_0_0").is_none());
}

#[test]
fn same_seed_same_run_and_the_seed_matters_with_lane_choice() {
    let net = corridor(
        &[0.0, 500.0, 1000.0, 1500.0],
        &[false, true, true, false],
        2,
    );
    let flows: Vec<Value> = (0..30)
        .map(|k| flow(&["road_0", "road_1", "road_2"], k, k, 1.0))
        .collect();
    let run = |seed| {
        let mut w = world(&net, &flows, seed);
        for s in 0..200u64 {
            w.set_raw_phase(0, if s % 40 < 20 { 1 } else { 0 });
            w.step();
        }
        (w.metrics(), w.state_hash())
    };
    let a = run(7);
    assert_eq!(a, run(7));
    assert!(
        (0..5).any(|s| run(s).1 != a.1),
        "the first-lane draw should depend on the seed"
    );
}

#[test]
fn same_seed_same_benchmark_run() {
    let Some((r, f)) = common::dataset(Dataset::JiNan2) else {
        return;
    };
    let run = || {
        let mut w = World::from_files(&r, &f, WorldOptions::default()).unwrap();
        for _ in 0..600 {
            if w.step_count().is_multiple_of(15) {
                for i in 0..w.signals().len() {
                    let s = w.signal_state(i);
                    w.request_phase(i, s.current_green % 4 + 1).unwrap();
                }
            }
            w.step();
        }
        (w.metrics(), w.state_hash())
    };
    let a = run();
    assert!(a.0.throughput > 0);
    assert_eq!(a, run());
}

#[test]
fn any_thread_count_gives_the_same_run() {
    use fuzzylight_sim_world::scenario::{
        DemandProfile, GridSpec, NetSpec, generate_network_flows, generate_network_roadnet,
    };
    // a 10 × 10 grid under City1's peak demand: over the running vehicles from which the action
    // pass is split
    let parts = [NetSpec::from(GridSpec {
        rows: 10,
        cols: 10,
        ew_length: 400.0,
        ns_length: 800.0,
    })];
    let roadnet = generate_network_roadnet(&parts).unwrap();
    let flow = generate_network_flows(&parts, &DemandProfile::default(), 7).unwrap();
    let run = |threads: &[usize]| {
        let mut w =
            World::from_json(&roadnet, "grid", &flow, "grid", WorldOptions::default()).unwrap();
        let mut hashes = Vec::new();
        let mut most_running = 0;
        for (k, &t) in threads.iter().enumerate() {
            w.set_threads(t).unwrap();
            assert_eq!(w.threads(), t);
            for _ in 0..600 {
                if w.step_count().is_multiple_of(15) {
                    for i in 0..w.signals().len() {
                        let s = w.signal_state(i);
                        w.request_phase(i, s.current_green % 4 + 1).unwrap();
                    }
                }
                w.step();
                most_running = most_running.max(w.running_vehicles());
            }
            hashes.push((k, w.state_hash()));
        }
        (hashes, w.metrics(), most_running)
    };
    let one = run(&[1, 1, 1, 1]);
    assert!(
        one.2 > fuzzylight_sim_world::engine::PARALLEL_MIN_VEHICLES,
        "only {} vehicles ran at once",
        one.2
    );
    assert_eq!(one, run(&[2, 2, 2, 2]));
    assert_eq!(one, run(&[3, 1, 4, 2]));
    assert!(
        World::from_json(&roadnet, "grid", &flow, "grid", WorldOptions::default())
            .unwrap()
            .set_threads(0)
            .is_err()
    );
}
