//! Tests of the grid scenario generator (`scenario.rs`), including a comparison with the benchmark roadnets.

use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde_json::Value;

use super::*;

fn dataset(rel: &str) -> Option<PathBuf> {
    crate::data::require(crate::data::dataset_file(rel), "benchmark file")
}

fn load(path: &Path) -> Value {
    serde_json::from_str(&crate::read_text(path).expect("read dataset")).expect("dataset JSON")
}

#[derive(Default)]
struct Diff {
    numbers: usize,
    exact: usize,
    max_abs: f64,
}

/// Asserts `ours` equals `bench` structurally (same keys in the same order, same array lengths,
/// same strings/bools) with numbers equal within `tol`.
fn assert_json_close(ours: &Value, bench: &Value, path: &str, tol: f64, diff: &mut Diff) {
    match (ours, bench) {
        (Value::Object(a), Value::Object(b)) => {
            let (ka, kb): (Vec<_>, Vec<_>) = (a.keys().collect(), b.keys().collect());
            let mut ka_sorted = ka.clone();
            ka_sorted.sort();
            let mut kb_sorted = kb;
            kb_sorted.sort();
            assert_eq!(ka_sorted, kb_sorted, "keys differ at {path}");
            for k in ka {
                assert_json_close(&a[k], &b[k], &format!("{path}.{k}"), tol, diff);
            }
        }
        (Value::Array(a), Value::Array(b)) => {
            assert_eq!(a.len(), b.len(), "array lengths differ at {path}");
            for (i, (x, y)) in a.iter().zip(b).enumerate() {
                assert_json_close(x, y, &format!("{path}[{i}]"), tol, diff);
            }
        }
        (Value::Number(a), Value::Number(b)) => {
            let (x, y) = (a.as_f64().unwrap(), b.as_f64().unwrap());
            diff.numbers += 1;
            diff.exact += usize::from(x == y);
            diff.max_abs = diff.max_abs.max((x - y).abs());
            assert!((x - y).abs() <= tol, "{path}: ours {x} vs benchmark {y}");
            // Integers stay integers (the benchmark writes node points and widths as ints).
            assert_eq!(
                a.is_f64(),
                b.is_f64(),
                "{path}: int/float representation differs ({a} vs {b})"
            );
        }
        _ => assert_eq!(ours, bench, "values differ at {path}"),
    }
}

fn compare_with_benchmark(rel: &str, spec: GridSpec) {
    let Some(path) = dataset(rel) else { return };
    let bench = load(&path);
    let ours: Value = serde_json::from_str(&generate_roadnet(&spec).unwrap()).unwrap();
    // Same coordinate origin as the benchmark: intersection_1_1 at (0, 0).
    let origin = bench["intersections"]
        .as_array()
        .unwrap()
        .iter()
        .find(|i| i["id"] == "intersection_1_1")
        .unwrap();
    assert_eq!(
        (origin["point"]["x"].as_f64(), origin["point"]["y"].as_f64()),
        (Some(0.0), Some(0.0))
    );
    let mut diff = Diff::default();
    assert_json_close(&ours, &bench, "roadnet", 1e-6, &mut diff);
    eprintln!(
        "{rel}: {} numbers, {} bit-identical, max |diff| = {:e}",
        diff.numbers, diff.exact, diff.max_abs
    );
    assert!(diff.max_abs < 1e-9);
}

#[test]
fn jinan_roadnet_matches_benchmark() {
    // roadnet_3_4 = 3 rows (y, 800 m apart) × 4 columns (x, 400 m apart).
    let spec = GridSpec {
        rows: 3,
        cols: 4,
        ew_length: 400.0,
        ns_length: 800.0,
    };
    compare_with_benchmark("cityflow/jinan_3_4/roadnet_3_4.json", spec);
    // Key order and number formatting as in the benchmark file (serde_json::Value sorts keys, so check the text).
    let text = generate_roadnet(&spec).unwrap();
    let prefix = r#"{"intersections":[{"id":"intersection_0_1","point":{"x":-400,"y":0},"width":0,"roads":["road_1_1_2","road_0_1_0"],"roadLinks":[],"trafficLight":{"roadLinkIndices":[],"lightphases":[{"time":5,"availableRoadLinks":[]},{"time":30,"#;
    assert!(text.starts_with(prefix), "{}", &text[..300]);
    for needle in [
        r#"{"id":"intersection_1_1","point":{"x":0,"y":0},"width":15,"roads":["road_0_1_0","road_1_0_1","road_2_1_2","road_1_2_3","road_1_1_0","road_1_1_1","road_1_1_2","road_1_1_3"],"roadLinks":[{"type":"go_straight","startRoad":"road_0_1_0","endRoad":"road_1_1_0","direction":0,"laneLinks":[{"startLaneIndex":1,"endLaneIndex":0,"points":[{"x":-15.0,"y":-6.0},"#,
        r#""trafficLight":{"roadLinkIndices":[0,1,2,3,4,5,6,7,8,9,10,11],"lightphases":[{"time":5,"availableRoadLinks":[10,2,3,6]},"#,
        r#"],"roads":[{"id":"road_0_1_0","points":[{"x":-400,"y":0},{"x":0,"y":0}],"lanes":[{"width":4,"maxSpeed":11.111},{"width":4,"maxSpeed":11.111},{"width":4,"maxSpeed":11.111}],"startIntersection":"intersection_0_1","endIntersection":"intersection_1_1"}"#,
        r#""virtual":false}"#,
    ] {
        assert!(text.contains(needle), "missing {needle}");
    }
}

#[test]
fn hangzhou_roadnet_matches_benchmark() {
    let spec = GridSpec {
        rows: 4,
        cols: 4,
        ew_length: 800.0,
        ns_length: 600.0,
    };
    compare_with_benchmark("cityflow/hangzhou_4_4/roadnet_4_4.json", spec);
}

/// Road-link graph of a roadnet: allowed (start, end) pairs, road ends, virtual intersections.
struct Net {
    links: HashSet<(String, String)>,
    ends: HashMap<String, (String, String)>,
    virtual_ids: HashSet<String>,
}

fn net(roadnet: &str) -> Net {
    let v: Value = serde_json::from_str(roadnet).unwrap();
    let mut net = Net {
        links: HashSet::new(),
        ends: HashMap::new(),
        virtual_ids: HashSet::new(),
    };
    for i in v["intersections"].as_array().unwrap() {
        if i["virtual"].as_bool().unwrap() {
            net.virtual_ids
                .insert(i["id"].as_str().unwrap().to_string());
        }
        for l in i["roadLinks"].as_array().unwrap() {
            net.links.insert((
                l["startRoad"].as_str().unwrap().into(),
                l["endRoad"].as_str().unwrap().into(),
            ));
        }
    }
    for r in v["roads"].as_array().unwrap() {
        let s = |k: &str| r[k].as_str().unwrap().to_string();
        net.ends
            .insert(s("id"), (s("startIntersection"), s("endIntersection")));
    }
    net
}

/// Checks every flow entry's format and that its route is drivable on `roadnet` (entering from the
/// boundary and, if `require_exit`, leaving at the boundary); returns the flows.
fn check_flows_with(
    roadnet: &str,
    flows: &str,
    max_roads: usize,
    require_exit: bool,
) -> Vec<Value> {
    let net = net(roadnet);
    let flows: Vec<Value> = serde_json::from_str(flows).unwrap();
    let vehicle: Value = serde_json::to_value(VehicleJson::BENCHMARK).unwrap();
    let mut last = 0;
    for (n, f) in flows.iter().enumerate() {
        assert_eq!(f["vehicle"], vehicle);
        assert_eq!(f["interval"].as_f64(), Some(1.0));
        let t = f["startTime"].as_u64().expect("integer startTime");
        assert_eq!(f["endTime"].as_u64(), Some(t));
        assert!(t >= last, "flow {n} not sorted by start time");
        last = t;
        let route: Vec<&str> = f["route"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r.as_str().unwrap())
            .collect();
        assert!(
            (2..=max_roads).contains(&route.len()),
            "flow {n}: route length {}",
            route.len()
        );
        assert!(
            net.virtual_ids.contains(&net.ends[route[0]].0),
            "flow {n} does not start at the boundary"
        );
        let exits = net
            .virtual_ids
            .contains(&net.ends[route[route.len() - 1]].1);
        assert!(exits || !require_exit, "flow {n} does not exit");
        for w in route.windows(2) {
            assert!(
                net.links.contains(&(w[0].to_string(), w[1].to_string())),
                "flow {n}: {} -> {}",
                w[0],
                w[1]
            );
        }
    }
    flows
}

fn check_flows(roadnet: &str, flows: &str, max_roads: usize) -> Vec<Value> {
    check_flows_with(roadnet, flows, max_roads, true)
}

#[test]
fn benchmark_routes_are_drivable_on_generated_roadnet() {
    let Some(path) = dataset("cityflow/jinan_3_4/anon_3_4_jinan_real.json") else {
        return;
    };
    let spec = GridSpec {
        rows: 3,
        cols: 4,
        ew_length: 400.0,
        ns_length: 800.0,
    };
    let bench = crate::read_text(&path).unwrap();
    // Benchmark flows are not sorted by time, and about 1% of its (recorded) routes end inside the grid.
    let mut flows: Vec<Value> = serde_json::from_str(&bench).unwrap();
    flows.sort_by_key(|f| f["startTime"].as_u64());
    let text = serde_json::to_string(&flows).unwrap();
    let n = check_flows_with(&generate_roadnet(&spec).unwrap(), &text, 100, false).len();
    assert_eq!(n, 6295);
}

#[test]
fn structure_and_phase_semantics() {
    let spec = GridSpec {
        rows: 2,
        cols: 3,
        ew_length: 300.0,
        ns_length: 250.5,
    };
    let v: Value = serde_json::from_str(&generate_roadnet(&spec).unwrap()).unwrap();
    let (r, c) = (spec.rows, spec.cols);
    assert_eq!(
        v["intersections"].as_array().unwrap().len(),
        r * c + 2 * (r + c)
    );
    assert_eq!(
        v["roads"].as_array().unwrap().len(),
        4 * r * c + 2 * (r + c)
    );
    let i22 = v["intersections"]
        .as_array()
        .unwrap()
        .iter()
        .find(|i| i["id"] == "intersection_2_2")
        .unwrap();
    assert_eq!(i22["point"]["y"].as_f64(), Some(250.5));
    let links = i22["roadLinks"].as_array().unwrap();
    let movement = |k: u64| {
        let l = &links[k as usize];
        (
            l["direction"].as_u64().unwrap(),
            l["type"].as_str().unwrap().to_string(),
        )
    };
    let phase = |p: usize| -> HashSet<(u64, String)> {
        i22["trafficLight"]["lightphases"][p]["availableRoadLinks"]
            .as_array()
            .unwrap()
            .iter()
            .map(|k| movement(k.as_u64().unwrap()))
            .collect()
    };
    let set = |m: &[(u64, &str)]| -> HashSet<(u64, String)> {
        m.iter()
            .map(|&(d, t)| (d, t.to_string()))
            .chain((0..4).map(|d| (d, "turn_right".to_string())))
            .collect()
    };
    let (s, l) = ("go_straight", "turn_left");
    assert_eq!(phase(0), set(&[]));
    assert_eq!(phase(1), set(&[(0, s), (2, s)]));
    assert_eq!(phase(2), set(&[(1, s), (3, s)]));
    assert_eq!(phase(3), set(&[(0, l), (2, l)]));
    assert_eq!(phase(4), set(&[(1, l), (3, l)]));
    for (p, d) in [(5, 0), (6, 2), (7, 1), (8, 3)] {
        assert_eq!(phase(p), set(&[(d, s), (d, l)]));
    }
    for (p, t) in PHASES.iter().enumerate() {
        assert_eq!(
            i22["trafficLight"]["lightphases"][p]["time"].as_u64(),
            Some(u64::from(t.0))
        );
    }
}

fn single(start: u32, end: u32, vph: f64) -> DemandProfile {
    DemandProfile {
        periods: vec![Period {
            start,
            end,
            vehicles_per_hour: vph,
        }],
        turns: TurnShares::default(),
    }
}

fn within_4_sigma(n: usize, mean: f64, var: f64) -> bool {
    (n as f64 - mean).abs() <= 4.0 * var.sqrt()
}

#[test]
fn flows_are_deterministic_and_seed_dependent() {
    let spec = GridSpec::default();
    let d = DemandProfile::default();
    let a = generate_flows(&spec, &d, 7).unwrap();
    assert_eq!(a, generate_flows(&spec, &d, 7).unwrap());
    assert_ne!(a, generate_flows(&spec, &d, 8).unwrap());
    let (roadnet, flows) = city1_default();
    // Key order and number formatting of the benchmark flow files.
    let head = r#"[{"vehicle":{"length":5.0,"width":2.0,"maxPosAcc":2.0,"maxNegAcc":4.5,"usualPosAcc":2.0,"usualNegAcc":4.5,"minGap":2.5,"maxSpeed":11.111,"headwayTime":2},"route":["road_"#;
    assert!(flows.starts_with(head), "{}", &flows[..200]);
    assert!(flows.contains(r#"],"interval":1.0,"startTime":0,"endTime":0}"#));
    assert_eq!((roadnet.clone(), flows.clone()), city1_default());
    assert_eq!(roadnet, generate_roadnet(&spec).unwrap());
    assert_eq!(flows, generate_flows(&spec, &d, 0).unwrap());
    // 8 approaches × (200 + 100 + 40) expected vehicles.
    let n = check_flows(&roadnet, &flows, 16).len();
    assert!(within_4_sigma(n, 2720.0, 2720.0), "City1 has {n} vehicles");
    eprintln!(
        "City1 default: {n} vehicles, {} + {} bytes",
        roadnet.len(),
        flows.len()
    );
}

#[test]
fn arrival_counts_match_poisson_rate() {
    // 1 × 1 grid: 4 approaches × 600/h over 1200 s = 800 expected vehicles.
    let spec = GridSpec {
        rows: 1,
        cols: 1,
        ..GridSpec::default()
    };
    let roadnet = generate_roadnet(&spec).unwrap();
    for seed in 0..5 {
        let flows = check_flows(
            &roadnet,
            &generate_flows(&spec, &single(0, 1200, 600.0), seed).unwrap(),
            8,
        );
        assert!(
            within_4_sigma(flows.len(), 800.0, 800.0),
            "seed {seed}: {} vehicles",
            flows.len()
        );
        assert!(
            flows
                .iter()
                .all(|f| f["startTime"].as_u64().unwrap() < 1200)
        );
        let mut per_entry: HashMap<&str, usize> = HashMap::new();
        for f in &flows {
            *per_entry
                .entry(f["route"][0].as_str().unwrap())
                .or_default() += 1;
        }
        assert_eq!(per_entry.len(), 4);
        assert!(
            per_entry.values().all(|&k| within_4_sigma(k, 200.0, 200.0)),
            "{per_entry:?}"
        );
    }
    // Per-period counts of the default profile on City1 (8 approaches).
    let flows: Vec<Value> = serde_json::from_str(&city1_default().1).unwrap();
    for (lo, hi, mean) in [(0, 1200, 1600.0), (1200, 2400, 800.0), (2400, 3600, 320.0)] {
        let n = flows
            .iter()
            .filter(|f| (lo..hi).contains(&f["startTime"].as_u64().unwrap()))
            .count();
        assert!(
            within_4_sigma(n, mean, mean),
            "{lo}-{hi}: {n} vehicles, expected {mean}"
        );
    }
}

#[test]
fn first_turn_shares_match() {
    let spec = GridSpec::default();
    let mut demand = single(0, 3600, 3600.0);
    demand.turns = TurnShares {
        left: 0.25,
        through: 0.5,
        right: 0.25,
    };
    let roadnet = generate_roadnet(&spec).unwrap();
    let flows_of = |demand: &DemandProfile| {
        check_flows(&roadnet, &generate_flows(&spec, demand, 3).unwrap(), 16)
    };
    let flows = flows_of(&demand);
    let heading = |r: &Value| {
        r.as_str()
            .unwrap()
            .rsplit('_')
            .next()
            .unwrap()
            .parse::<usize>()
            .unwrap()
    };
    let mut counts = [0usize; 3]; // left, through, right
    for f in &flows {
        let (a, b) = (heading(&f["route"][0]), heading(&f["route"][1]));
        counts[match (b + 4 - a) % 4 {
            1 => 0,
            0 => 1,
            3 => 2,
            _ => panic!("U-turn"),
        }] += 1;
    }
    let n = flows.len() as f64;
    for (k, p) in counts.iter().zip([0.25, 0.5, 0.25]) {
        assert!(
            within_4_sigma(*k, n * p, n * p * (1.0 - p)),
            "{counts:?} of {n}"
        );
    }
    // Degenerate shares never produce the excluded turns.
    demand.turns = TurnShares {
        left: 0.0,
        through: 1.0,
        right: 0.0,
    };
    let flows = flows_of(&demand);
    assert!(
        flows
            .iter()
            .all(|f| f["route"].as_array().unwrap().len() == 3)
    );
}

#[test]
fn adding_a_period_keeps_the_other_periods_vehicles() {
    let spec = GridSpec::default();
    let one = single(0, 1200, 600.0);
    let mut two = one.clone();
    two.periods.push(Period {
        start: 1200,
        end: 2400,
        vehicles_per_hour: 300.0,
    });
    let a: Vec<Value> = serde_json::from_str(&generate_flows(&spec, &one, 5).unwrap()).unwrap();
    let b: Vec<Value> = serde_json::from_str(&generate_flows(&spec, &two, 5).unwrap()).unwrap();
    let early: Vec<&Value> = b
        .iter()
        .filter(|f| f["startTime"].as_u64().unwrap() < 1200)
        .collect();
    assert_eq!(a.iter().collect::<Vec<_>>(), early);
    assert!(b.len() > a.len());
}

#[test]
fn route_limit_is_enforced() {
    let spec = NetSpec::from(GridSpec {
        rows: 3,
        cols: 3,
        ..GridSpec::default()
    });
    let ap = &spec.approaches(0)[0];
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let turns = (TurnShares::default(), (0.2, 0.8));
    let err = sample_route(&spec, ap, turns, &mut rng, 1).unwrap_err();
    assert!(err.to_string().contains(&ap.id), "{err}");
    let route = sample_route(&spec, ap, turns, &mut rng, 24).unwrap();
    assert!(route.len() >= 2 && route.len() <= 24);
}

#[test]
fn demand_parsing() {
    let p = DemandProfile::parse("0-1200:600,1200-2400:300,2400-3600:120").unwrap();
    assert_eq!(p, DemandProfile::default());
    let p = DemandProfile::parse(" 0 - 100 : 50 ; right=0.5, left=0.25 ,through=0.25").unwrap();
    assert_eq!(
        p.periods,
        vec![Period {
            start: 0,
            end: 100,
            vehicles_per_hour: 50.0
        }]
    );
    assert_eq!(
        p.turns,
        TurnShares {
            left: 0.25,
            through: 0.25,
            right: 0.5
        }
    );
    let json = serde_json::to_string(&DemandProfile::default()).unwrap();
    assert_eq!(
        DemandProfile::parse(&json).unwrap(),
        DemandProfile::default()
    );
    let p = DemandProfile::parse(r#"{"periods":[{"start":0,"end":60,"vehicles_per_hour":1.5}]}"#)
        .unwrap();
    assert_eq!(p.turns, TurnShares::default());
    let p = DemandProfile::parse(r#"[{"start":10,"end":60,"vehicles_per_hour":0}]"#).unwrap();
    assert_eq!(p.periods[0].start, 10);

    let cases = [
        ("", "empty period"),
        ("0-1200", "missing `:`"),
        ("0:600", "missing `-`"),
        ("a-1200:600", "start `a`"),
        ("0-12.5:600", "end `12.5`"),
        ("0-1200:fast", "rate `fast`"),
        ("1200-0:600", "periods[0]`: start 1200 must be before end 0"),
        (
            "0-1200:-1",
            "periods[0].vehicles_per_hour`: must be finite and ≥ 0, got -1",
        ),
        ("0-1200:NaN", "got NaN"),
        (
            "0-1200:600,600-1800:300",
            "periods[1]`: 600-1800 overlaps periods[0] (0-1200)",
        ),
        (
            "0-1200:600;left=0.5,through=0.6,right=0.2",
            "`turns`: left + through + right must be 1",
        ),
        (
            "0-1200:600;left=-0.2,through=1,right=0.2",
            "`turns.left`: must be finite and ≥ 0, got -0.2",
        ),
        (
            "0-1200:600;left=0.2,straight=0.6,right=0.2",
            "unknown turn `straight`",
        ),
        (
            "0-1200:600;left=0.2,left=0.6,right=0.2",
            "turn `left` given twice",
        ),
        (
            "0-1200:600;left=0.2,through=0.8",
            "all of left=, through= and right= are required",
        ),
        ("0-1200:600;left=x,through=0.8,right=0", "share `x`"),
        (
            r#"{"periods":[],"turns":{"left":0.2,"through":0.6,"right":0.2}}"#,
            "at least one period",
        ),
        (
            r#"{"periods":[{"start":0,"end":9,"rate":1}]}"#,
            "unknown field `rate`",
        ),
    ];
    for (text, expected) in cases {
        let err = DemandProfile::parse(text).unwrap_err().to_string();
        assert!(
            err.contains(expected),
            "{text:?}: {err:?} does not contain {expected:?}"
        );
    }
}

#[test]
fn grid_validation() {
    let grid = |edit: fn(&mut GridSpec)| {
        let mut spec = GridSpec::default();
        edit(&mut spec);
        spec
    };
    for (spec, expected) in [
        (grid(|s| s.rows = 0), "`rows` = 0"),
        (grid(|s| s.cols = 101), "`cols` = 101"),
        (grid(|s| s.ew_length = f64::NAN), "`ew_length` = NaN"),
        (grid(|s| s.ns_length = 30.0), "`ns_length` = 30"),
    ] {
        let err = generate_roadnet(&spec).unwrap_err().to_string();
        assert!(err.contains(expected), "{err}");
        assert!(generate_flows(&spec, &DemandProfile::default(), 0).is_err());
    }
    let huge = single(0, u32::MAX, 1e6);
    assert!(matches!(
        generate_flows(&GridSpec::default(), &huge, 0),
        Err(ScenarioError::TooManyVehicles { .. })
    ));
}

#[test]
fn large_grid_generates_quickly() {
    let spec = GridSpec {
        rows: 28,
        cols: 7,
        ..GridSpec::default()
    };
    let t0 = Instant::now();
    let roadnet = generate_roadnet(&spec).unwrap();
    let flows = generate_flows(&spec, &DemandProfile::default(), 11).unwrap();
    let elapsed = t0.elapsed();
    let v: Value = serde_json::from_str(&roadnet).unwrap();
    let signalised = v["intersections"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|i| i["virtual"] == false)
        .count();
    assert_eq!(signalised, 196);
    let n = check_flows(&roadnet, &flows, 4 * 35).len();
    // 70 approaches × 340 expected vehicles.
    assert!(within_4_sigma(n, 23800.0, 23800.0), "{n}");
    eprintln!(
        "28×7: roadnet {} B, {n} vehicles / {} B in {elapsed:?}",
        roadnet.len(),
        flows.len()
    );
    assert!(elapsed.as_secs_f64() < 30.0, "took {elapsed:?}");
}

#[test]
fn deterministic_ln_is_accurate() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    for _ in 0..100_000 {
        let u = unit_open(&mut rng);
        let (a, b) = (ln_det(u), u.ln());
        assert!(
            (a - b).abs() <= 4.0 * f64::EPSILON * b.abs().max(1e-300),
            "{u}: {a} vs {b}"
        );
    }
    for x in [
        1.0,
        0.5,
        2.0_f64.powi(-52),
        0.999_999_999,
        std::f64::consts::FRAC_1_SQRT_2,
    ] {
        assert!(
            (ln_det(x) - x.ln()).abs() <= 4.0 * f64::EPSILON * x.ln().abs(),
            "{x}"
        );
    }
}

/// FNV-1a 64 of a string: pins the exact City1 output (same on every platform).
fn fnv1a(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

#[test]
fn city1_output_is_pinned() {
    let (roadnet, flows) = city1_default();
    // If the generator changes on purpose, update these (and say so: saved City1 results change).
    assert_eq!(
        (roadnet.len(), fnv1a(&roadnet)),
        (61647, 0x802310e16992d246)
    );
    assert_eq!((flows.len(), fnv1a(&flows)), (687645, 0xbb51b0121e68721d));
}

// ---------------------------------------------------------------- heterogeneous networks

fn arterial(three_way: &str, plan: PhasePlan) -> NetSpec {
    NetSpec {
        rows: 1,
        cols: 3,
        ew_lengths: vec![800.0, 400.0, 800.0, 400.0],
        ns_lengths: vec![400.0],
        ew_lanes: vec![2],
        ns_lanes: vec![4],
        three_way: three_way
            .split(',')
            .filter(|s| !s.is_empty())
            .map(|s| s.parse().unwrap())
            .collect(),
        plan,
        node_offset: (0, 0),
        origin: (0.0, 0.0),
    }
}

fn intersection_json<'a>(v: &'a Value, id: &str) -> &'a Value {
    v["intersections"]
        .as_array()
        .unwrap()
        .iter()
        .find(|i| i["id"] == id)
        .unwrap_or_else(|| panic!("no {id}"))
}

fn road_json<'a>(v: &'a Value, id: &str) -> &'a Value {
    v["roads"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["id"] == id)
        .unwrap_or_else(|| panic!("no {id}"))
}

#[test]
fn a_heterogeneous_grid_has_the_lanes_lengths_arms_and_phases_it_asks_for() {
    let spec = arterial("2:1:north", PhasePlan::Paired);
    let text = generate_network_roadnet(std::slice::from_ref(&spec)).unwrap();
    let v: Value = serde_json::from_str(&text).unwrap();
    // 3 signalised, 2 east-west boundary nodes, 3 + 3 north-south ones less the missing arm's.
    assert_eq!(v["intersections"].as_array().unwrap().len(), 3 + 2 + 5);
    assert!(
        v["intersections"]
            .as_array()
            .unwrap()
            .iter()
            .all(|i| i["id"] != "intersection_2_2")
    );
    // Lanes per direction and lengths per block.
    assert_eq!(
        road_json(&v, "road_1_1_0")["lanes"]
            .as_array()
            .unwrap()
            .len(),
        2
    );
    assert_eq!(
        road_json(&v, "road_1_0_1")["lanes"]
            .as_array()
            .unwrap()
            .len(),
        4
    );
    assert_eq!(road_json(&v, "road_0_1_0")["points"][0]["x"], -800);
    assert_eq!(road_json(&v, "road_2_1_0")["points"][1]["x"], 400 + 800);
    // The T: three arms, two turns each, each from the lanes the rule gives.
    let t = intersection_json(&v, "intersection_2_1");
    assert_eq!(t["roads"].as_array().unwrap().len(), 6);
    let links = t["roadLinks"].as_array().unwrap();
    assert_eq!(links.len(), 6);
    let starts = |start: &str, kind: &str| -> Vec<u64> {
        let l = links
            .iter()
            .find(|l| l["startRoad"] == start && l["type"] == kind)
            .unwrap_or_else(|| panic!("no {kind} from {start}"));
        let mut s: Vec<u64> = l["laneLinks"]
            .as_array()
            .unwrap()
            .iter()
            .map(|k| k["startLaneIndex"].as_u64().unwrap())
            .collect();
        s.dedup();
        s
    };
    // West approach (2 lanes, no left): through from the inner lane, right from the outer.
    assert_eq!(starts("road_1_1_0", "go_straight"), [0]);
    assert_eq!(starts("road_1_1_0", "turn_right"), [1]);
    // The stem (4 lanes, no through): split, the inner half turning left.
    assert_eq!(starts("road_2_0_1", "turn_left"), [0, 1]);
    assert_eq!(starts("road_2_0_1", "turn_right"), [2, 3]);
    // East approach (2 lanes, no right): left from lane 0, through from the other.
    assert_eq!(starts("road_3_1_2", "turn_left"), [0]);
    assert_eq!(starts("road_3_1_2", "go_straight"), [1]);
    // Paired plan at the T: clearance, W+E through, E left, S left (S+N through serves nothing).
    assert_eq!(
        t["trafficLight"]["lightphases"].as_array().unwrap().len(),
        4
    );
    // Four-way nodes: clearance + the four paired greens.
    let four = intersection_json(&v, "intersection_1_1");
    assert_eq!(
        four["trafficLight"]["lightphases"]
            .as_array()
            .unwrap()
            .len(),
        5
    );
    // The world loads it and every signal has something to decide.
    let flows = generate_network_flows(&[spec], &DemandProfile::default(), 1).unwrap();
    check_flows(&text, &flows, 16);
    let world = crate::World::from_json(&text, "r", &flows, "f", Default::default()).unwrap();
    assert_eq!(world.signals().len(), 3);
    assert!(world.uncontrolled().is_empty());
}

#[test]
fn the_alternating_plan_has_eight_phases_and_a_t_junction_six() {
    let spec = arterial("2:1:south", PhasePlan::Alternating);
    let v: Value = serde_json::from_str(&generate_network_roadnet(&[spec]).unwrap()).unwrap();
    let phases = |id: &str| -> Vec<(u64, usize)> {
        intersection_json(&v, id)["trafficLight"]["lightphases"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| {
                let n = p["availableRoadLinks"].as_array().unwrap().len();
                (p["time"].as_u64().unwrap(), n)
            })
            .collect()
    };
    let four = phases("intersection_1_1");
    assert_eq!(four.len(), 8);
    // Green (30 s), then its clearance (5 s, the four right turns).
    for pair in four.chunks(2) {
        assert_eq!((pair[0].0, pair[1]), (30, (5, 4)));
    }
    assert_eq!(phases("intersection_2_1").len(), 6);
}

#[test]
fn an_axis_whose_left_turn_shares_a_lane_is_split() {
    // 2-lane roads both ways: lane 0 turns left and goes straight, so no paired green.
    let mut spec = arterial("", PhasePlan::Benchmark);
    spec.ns_lanes = vec![2];
    let text = generate_network_roadnet(std::slice::from_ref(&spec)).unwrap();
    let flows = generate_network_flows(&[spec.clone()], &DemandProfile::default(), 1).unwrap();
    let world = crate::World::from_json(&text, "r", &flows, "f", Default::default()).unwrap();
    let layout = world.layout(0).unwrap();
    // The clearance and the four single-approach greens.
    assert_eq!(layout.num_phases, 5);
    assert_eq!(layout.plan.greens(), [1, 2, 3, 4]);
    assert_eq!(layout.entering.len(), 8);
    let v: Value = serde_json::from_str(&text).unwrap();
    let movements = |p: usize| -> Vec<u64> {
        let i = intersection_json(&v, "intersection_1_1");
        let links = i["roadLinks"].as_array().unwrap();
        let mut d: Vec<u64> = i["trafficLight"]["lightphases"][p]["availableRoadLinks"]
            .as_array()
            .unwrap()
            .iter()
            .map(|k| &links[k.as_u64().unwrap() as usize])
            .filter(|l| l["type"] != "turn_right")
            .map(|l| l["direction"].as_u64().unwrap())
            .collect();
        d.dedup();
        d
    };
    // W, E, S, N alone (the benchmark's phases 5-8).
    assert_eq!([1, 2, 3, 4].map(movements), [[0], [2], [1], [3]]);
    // Under the paired plan only the north-south axis (3 lanes) keeps its pairs.
    spec.ns_lanes = vec![3];
    spec.plan = PhasePlan::Paired;
    let v: Value = serde_json::from_str(&generate_network_roadnet(&[spec]).unwrap()).unwrap();
    let i = intersection_json(&v, "intersection_1_1");
    assert_eq!(
        i["trafficLight"]["lightphases"].as_array().unwrap().len(),
        5
    );
}

#[test]
fn heterogeneous_specs_are_checked_field_by_field() {
    let check = |edit: &dyn Fn(&mut NetSpec), expected: &str| {
        let mut spec = arterial("", PhasePlan::Paired);
        edit(&mut spec);
        let err = generate_network_roadnet(&[spec]).unwrap_err().to_string();
        assert!(err.contains(expected), "{err:?} lacks {expected:?}");
    };
    check(&|s| s.ew_lanes = vec![0], "`ew_lanes` = 0");
    check(&|s| s.ns_lanes = vec![7], "`ns_lanes` = 7");
    check(&|s| s.ns_lanes = vec![3, 3], "give one value or cols = 3");
    check(
        &|s| s.ew_lengths = vec![400.0; 3],
        "give one value or cols + 1 = 4",
    );
    check(&|s| s.ns_lengths = vec![20.0], "`ns_lengths` = 20");
    check(
        &|s| s.three_way = vec!["0:1:east".parse().unwrap()],
        "(0, 1) is not a signalised node",
    );
    check(
        &|s| s.three_way = vec!["2:1:north".parse().unwrap(), "2:1:south".parse().unwrap()],
        "intersection_2_1 would keep 2 arms",
    );
    check(&|s| s.origin = (f64::NAN, 0.0), "`origin`");
    let two = [
        arterial("", PhasePlan::Paired),
        arterial("", PhasePlan::Paired),
    ];
    let err = generate_network_roadnet(&two).unwrap_err().to_string();
    assert!(err.contains("part 1's nodes overlap part 0's"), "{err}");
    assert!("3:1".parse::<ThreeWay>().unwrap_err().contains("X:Y:ARM"));
    assert!(
        "3:1:up"
            .parse::<ThreeWay>()
            .unwrap_err()
            .contains("not an arm")
    );
    assert!(
        "five"
            .parse::<PhasePlan>()
            .unwrap_err()
            .contains("paired: 5")
    );
}

#[test]
fn city2_is_the_papers_second_city_and_is_pinned() {
    let (roadnet, flows) = city2_default();
    let v: Value = serde_json::from_str(&roadnet).unwrap();
    let signalised: Vec<&Value> = v["intersections"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|i| !i["virtual"].as_bool().unwrap())
        .collect();
    assert_eq!(signalised.len(), 18);
    let three_way = signalised
        .iter()
        .filter(|i| i["roads"].as_array().unwrap().len() == 6)
        .count();
    assert_eq!(three_way, 6);
    let mut lanes = HashSet::new();
    let mut lengths = HashSet::new();
    for r in v["roads"].as_array().unwrap() {
        let (a, b) = (&r["points"][0], &r["points"][1]);
        let ew = a["y"] == b["y"];
        lanes.insert((ew, r["lanes"].as_array().unwrap().len()));
        let d = (a["x"].as_f64().unwrap() - b["x"].as_f64().unwrap()).abs()
            + (a["y"].as_f64().unwrap() - b["y"].as_f64().unwrap()).abs();
        lengths.insert(d as u64);
    }
    assert_eq!(
        lanes,
        HashSet::from([(true, 2), (true, 3), (false, 3)]),
        "2 or 3 lanes east-west, 3 north-south"
    );
    assert_eq!(lengths, HashSet::from([400, 800]));
    check_flows(&roadnet, &flows, 4 * 15);
    let world =
        crate::World::from_json(&roadnet, "city2", &flows, "city2", Default::default()).unwrap();
    assert_eq!(world.signals().len(), 18);
    // If the generator changes on purpose, update these (and say so: saved City2 results change).
    assert_eq!(
        (roadnet.len(), fnv1a(&roadnet), flows.len(), fnv1a(&flows)),
        (251309, 0x3378a3cda0af28b8, 2957990, 0xc67ee29192fdae0b)
    );
}
