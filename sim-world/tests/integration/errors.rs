//! Bad input files: every one is a `LoadError` whose message names the file and the place.

use serde_json::{Value, json};

use fuzzylight_sim_world::{LoadErrorKind, World, WorldOptions};

fn roadnet() -> Value {
    json!({
        "intersections": [
            {"id": "a", "point": {"x": 0, "y": 0}, "virtual": true, "roads": ["r0"]},
            {"id": "b", "point": {"x": 300, "y": 0}, "virtual": false, "width": 10, "roads": ["r0", "r1"],
             "roadLinks": [{"type": "go_straight", "startRoad": "r0", "endRoad": "r1",
                            "laneLinks": [{"startLaneIndex": 0, "endLaneIndex": 0}]}],
             "trafficLight": {"lightphases": [{"time": 5, "availableRoadLinks": []},
                                              {"time": 30, "availableRoadLinks": [0]}]}},
            {"id": "c", "point": {"x": 600, "y": 0}, "virtual": true, "roads": ["r1"]}
        ],
        "roads": [
            {"id": "r0", "startIntersection": "a", "endIntersection": "b",
             "points": [{"x": 0, "y": 0}, {"x": 300, "y": 0}], "lanes": [{"width": 4, "maxSpeed": 11.111}]},
            {"id": "r1", "startIntersection": "b", "endIntersection": "c",
             "points": [{"x": 300, "y": 0}, {"x": 600, "y": 0}], "lanes": [{"width": 4, "maxSpeed": 11.111}]}
        ]
    })
}

fn flows() -> Value {
    json!([{"vehicle": {"length": 5.0, "width": 2.0, "maxPosAcc": 2.0, "maxNegAcc": 4.5, "usualPosAcc": 2.0,
                        "usualNegAcc": 4.5, "minGap": 2.5, "maxSpeed": 11.111, "headwayTime": 2},
            "route": ["r0", "r1"], "interval": 1.0, "startTime": 0, "endTime": 0}])
}

fn load(net: &Value, flows: &Value) -> Result<World, String> {
    World::from_json(
        &net.to_string(),
        "net.json",
        &flows.to_string(),
        "flow.json",
        WorldOptions::default(),
    )
    .map_err(|e| e.to_string())
}

fn fails(net: &Value, flows: &Value) -> String {
    match load(net, flows) {
        Ok(_) => panic!("loaded a bad file"),
        Err(e) => e,
    }
}

/// The error of the good files with the roadnet changed by `edit`.
fn roadnet_error(edit: impl FnOnce(&mut Value)) -> String {
    let mut n = roadnet();
    edit(&mut n);
    fails(&n, &flows())
}

/// The error of the good files with the flows changed by `edit`.
fn flow_error(edit: impl FnOnce(&mut Value)) -> String {
    let mut f = flows();
    edit(&mut f);
    fails(&roadnet(), &f)
}

#[test]
fn the_good_files_load() {
    assert!(load(&roadnet(), &flows()).is_ok());
}

#[test]
fn unknown_road_names_the_roadlink_field() {
    let e = roadnet_error(|n| n["intersections"][1]["roadLinks"][0]["endRoad"] = json!("nowhere"));
    assert!(
        e.starts_with("net.json: at intersections[1].roadLinks[0].endRoad"),
        "{e}"
    );
    assert!(e.contains("nowhere"), "{e}");
}

#[test]
fn unknown_road_in_a_route_names_the_flow_file() {
    let e = flow_error(|f| f[0]["route"][1] = json!("r9"));
    assert!(e.starts_with("flow.json: at [0].route[1]"), "{e}");
}

#[test]
fn unknown_intersection() {
    let e = roadnet_error(|n| n["roads"][1]["endIntersection"] = json!("zz"));
    assert!(
        e.starts_with("net.json: at roads[1].endIntersection"),
        "{e}"
    );
}

#[test]
fn phase_index_out_of_range() {
    let e = roadnet_error(|n| {
        n["intersections"][1]["trafficLight"]["lightphases"][1]["availableRoadLinks"] =
            json!([0, 3])
    });
    assert!(
        e.starts_with(
            "net.json: at intersections[1].trafficLight.lightphases[1].availableRoadLinks[1]"
        ),
        "{e}"
    );
    assert!(e.contains("out of range"), "{e}");
}

#[test]
fn lane_index_out_of_range() {
    let e = roadnet_error(|n| {
        n["intersections"][1]["roadLinks"][0]["laneLinks"][0]["startLaneIndex"] = json!(2)
    });
    assert!(
        e.starts_with("net.json: at intersections[1].roadLinks[0].laneLinks[0].startLaneIndex"),
        "{e}"
    );
}

#[test]
fn non_numeric_field() {
    let e = roadnet_error(|n| n["roads"][0]["lanes"][0]["maxSpeed"] = json!("fast"));
    assert!(
        e.starts_with("net.json: at roads[0].lanes[0].maxSpeed"),
        "{e}"
    );
    let e = flow_error(|f| f[0]["vehicle"]["minGap"] = json!(null));
    assert!(e.starts_with("flow.json: at [0].vehicle.minGap"), "{e}");
}

#[test]
fn empty_flow_array() {
    let e = fails(&roadnet(), &json!([]));
    assert_eq!(e, "flow.json: the flow file holds no flows");
}

#[test]
fn polyline_with_one_point() {
    let e = roadnet_error(|n| n["roads"][0]["points"] = json!([{"x": 0, "y": 0}]));
    assert!(e.starts_with("net.json: at roads[0].points"), "{e}");
    assert!(e.contains("at least 2 points"), "{e}");
}

#[test]
fn missing_field_and_broken_json() {
    let e = roadnet_error(|n| {
        n["intersections"][1]
            .as_object_mut()
            .unwrap()
            .remove("width");
    });
    assert!(e.starts_with("net.json: at intersections[1]"), "{e}");
    let e = World::from_json(
        "{\"roads\": [",
        "x.json",
        "[]",
        "f.json",
        WorldOptions::default(),
    )
    .err()
    .unwrap();
    assert!(matches!(e.kind, LoadErrorKind::Json(_)));
    assert!(e.to_string().starts_with("x.json: "), "{e}");
}

#[test]
fn bad_flow_values() {
    let e = flow_error(|f| f[0]["vehicle"]["maxNegAcc"] = json!(0));
    assert!(e.starts_with("flow.json: at [0].vehicle.maxNegAcc"), "{e}");
    let e = flow_error(|f| {
        f[0]["interval"] = json!(0.5);
        f[0]["endTime"] = json!(10);
    });
    assert!(e.starts_with("flow.json: at [0].interval"), "{e}");
}

#[test]
fn float_start_time_falls_back_to_the_default() {
    let mut f = flows();
    f[0]["startTime"] = json!(5.0);
    f[0]["endTime"] = json!(5);
    // startTime 5.0 is read as 0, so the flow generates from t = 0 up to t = 5 (6 vehicles).
    let mut w = load(&roadnet(), &f).unwrap();
    for _ in 0..10 {
        w.step();
    }
    assert_eq!(w.metrics().vehicles, 6);
}

#[test]
fn missing_files_and_config() {
    let dir = std::env::temp_dir().join(format!("simworld-errors-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let e = World::from_files(
        &dir.join("none.json"),
        &dir.join("none2.json"),
        WorldOptions::default(),
    )
    .err()
    .unwrap()
    .to_string();
    assert!(e.contains("none.json") && e.contains("cannot read"), "{e}");
    std::fs::write(dir.join("net.json"), roadnet().to_string()).unwrap();
    std::fs::write(dir.join("flow.json"), flows().to_string()).unwrap();
    let cfg = |lane_change: bool, rl: bool| {
        json!({"interval": 1.0, "seed": 0, "dir": format!("{}/", dir.display()), "roadnetFile": "net.json",
               "flowFile": "flow.json", "rlTrafficLight": rl, "laneChange": lane_change, "saveReplay": false})
    };
    let p = dir.join("config.json");
    // laneChange: true runs CityFlow's lane-change model
    std::fs::write(&p, cfg(true, true).to_string()).unwrap();
    assert!(World::from_cityflow_config(&p).unwrap().lane_change());
    std::fs::write(&p, cfg(false, true).to_string()).unwrap();
    assert!(!World::from_cityflow_config(&p).unwrap().lane_change());
    std::fs::write(&p, cfg(false, false).to_string()).unwrap();
    let mut w = World::from_cityflow_config(&p).unwrap();
    // built-in timer: starts in phase 0 (5 s), then phase 1
    w.step();
    assert_eq!(w.engine_phase(0), 0);
    for _ in 0..5 {
        w.step();
    }
    assert_eq!(w.engine_phase(0), 1);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_load_error_says_its_cause_once() {
    // A flow file given as the roadnet: the message names the file, the place and the JSON
    // error once, also when a caller prints the whole chain of sources (`{:#}`).
    let Some((_, flow)) = fuzzylight_sim_world::data::Dataset::JiNan1.require() else {
        return;
    };
    let e = fuzzylight_sim_world::World::from_files(
        &flow,
        &flow,
        fuzzylight_sim_world::WorldOptions::default(),
    )
    .err()
    .expect("a flow file is not a roadnet");
    let mut text = e.to_string();
    let mut source = std::error::Error::source(&e);
    while let Some(s) = source {
        text += &format!(": {s}");
        source = s.source();
    }
    assert!(text.contains(&flow.display().to_string()), "{text}");
    assert_eq!(text.matches("at line").count(), 1, "{text}");
}
