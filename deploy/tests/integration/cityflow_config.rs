//! `--cityflow-config`: a CityFlow user's own `config.json` under `bench`. With
//! `rlTrafficLight: false` every signal runs the roadnet's own plan, and the foreign roadnets
//! (public files no one here wrote) give the real CityFlow's engine ATT and vehicles left
//! (`data/foreign/README.md`).

use std::path::{Path, PathBuf};

use fuzzylight_sim_world::data::{self, Foreign};

use crate::util::{assert_stderr_has, fuzzylight, run, run_ok, temp_dir};

/// CityFlow 81ee0f4's engine ATT and `get_vehicle_count()` after 3600 steps.
fn reference(f: Foreign) -> (f64, u64) {
    match f {
        Foreign::CityFlowExample => (120.65543981481481, 310),
        Foreign::Atlanta1x5 => (1115.8535237217873, 54),
        Foreign::Cologne3 => (75.84321428571428, 42),
    }
}

/// A CityFlow config in `dir` for `f`'s files, with `dir` set to their folder (so the file
/// names are relative, as in CityFlow's examples).
fn config(dir: &Path, f: Foreign, fields: serde_json::Value) -> Option<PathBuf> {
    let roadnet = data::require(f.roadnet(), "foreign roadnet")?;
    let flow = data::require(f.flow(), "foreign flow")?;
    let folder = roadnet.parent().unwrap();
    assert_eq!(flow.parent().unwrap(), folder);
    let name = |p: &Path| p.file_name().unwrap().to_string_lossy().into_owned();
    let mut c = serde_json::json!({
        "interval": 1.0, "seed": 0, "dir": format!("{}/", folder.display()),
        "roadnetFile": name(&roadnet), "flowFile": name(&flow),
        "rlTrafficLight": false, "laneChange": false, "saveReplay": false,
    });
    for (k, v) in fields.as_object().unwrap() {
        c[k] = v.clone();
    }
    let path = dir.join(format!("{}-{}.json", f.name(), fnv(&c.to_string())));
    std::fs::write(&path, c.to_string()).unwrap();
    Some(path)
}

/// A short name for a config's content (one file per content).
fn fnv(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

fn bench_json(args: &[&str], config: &Path) -> serde_json::Value {
    let out = run_ok(
        fuzzylight()
            .args(["bench", "--json", "--cityflow-config"])
            .arg(config)
            .args(args),
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn foreign_roadnets_under_their_own_plans_give_cityflows_numbers() {
    let dir = temp_dir("cityflow-config");
    for f in Foreign::ALL {
        let Some(path) = config(&dir, f, serde_json::json!({})) else {
            continue;
        };
        let v = bench_json(&[], &path);
        let (att, left) = reference(f);
        let engine_att = v["engine_att"].as_f64().unwrap();
        eprintln!(
            "{}: engine ATT {engine_att} (CityFlow {att}), vehicles left {} (CityFlow {left})",
            f.name(),
            v["vehicles_left"]
        );
        assert_eq!(v["controller"], "roadnet-plan", "{v}");
        assert_eq!(v["scenario"], f.name(), "{v}");
        assert_eq!(v["sim_steps"], 3600, "{v}");
        assert!((engine_att - att).abs() / att <= 1e-4, "{}: {v}", f.name());
        assert_eq!(v["vehicles_left"], left, "{}: {v}", f.name());
    }
}

#[test]
fn flags_override_the_config_and_the_roadnet_plan_is_a_controller() {
    let dir = temp_dir("cityflow-config-flags");
    let f = Foreign::Cologne3;
    let Some(plain) = config(&dir, f, serde_json::json!({})) else {
        return;
    };
    let base = bench_json(&["--steps", "600"], &plain);
    // The config's seed, and --seed over it.
    let Some(seeded) = config(&dir, f, serde_json::json!({ "seed": 5 })) else {
        return;
    };
    let v = bench_json(&["--steps", "600"], &seeded);
    assert_eq!(v["seed"], 5, "{v}");
    let over = bench_json(&["--steps", "600", "--seed", "0"], &seeded);
    assert_eq!(over["seed"], 0, "{over}");
    assert_eq!(over["state_hash"], base["state_hash"]);
    // rlTrafficLight: true with --controller roadnet-plan is the same run.
    let Some(rl) = config(&dir, f, serde_json::json!({ "rlTrafficLight": true })) else {
        return;
    };
    let v = bench_json(&["--steps", "600", "--controller", "roadnet-plan"], &rl);
    assert_eq!(v["state_hash"], base["state_hash"], "{v}");
    // Nothing to record or key under the roadnet's plan: a clear error, exit 2.
    let out = run(fuzzylight()
        .args(["bench", "--steps", "60", "--cityflow-config"])
        .arg(&plain)
        .args(["--record", "x.rec"]));
    assert_eq!(out.status.code(), Some(2));
    assert_stderr_has(&out, "--record: under the roadnet's own plan");
}

#[test]
fn a_config_cityflow_refuses_or_this_engine_cannot_run_is_named() {
    let dir = temp_dir("cityflow-config-bad");
    let f = Foreign::CityFlowExample;
    // laneChange: true is CityFlow's lane-change model, which runs (it is no refusal)
    let Some(lane_change) = config(&dir, f, serde_json::json!({ "laneChange": true })) else {
        return;
    };
    let v = bench_json(&["--steps", "300"], &lane_change);
    assert_eq!(v["sim_steps"], 300, "{v}");
    assert!(v["shadows_created"].as_u64().is_some_and(|n| n > 0), "{v}");
    let Some(replay) = config(&dir, f, serde_json::json!({ "saveReplay": true })) else {
        return;
    };
    let out = run(fuzzylight()
        .args(["bench", "--cityflow-config"])
        .arg(&replay));
    assert_eq!(out.status.code(), Some(2));
    assert_stderr_has(&out, "saveReplay is true, so roadnetLogFile is required");
    let Some(missing) = config(&dir, f, serde_json::json!({ "roadnetFile": "nope.json" })) else {
        return;
    };
    let out = run(fuzzylight()
        .args(["bench", "--cityflow-config"])
        .arg(&missing));
    assert_eq!(out.status.code(), Some(2));
    assert_stderr_has(&out, "nope.json");
}

#[test]
fn the_shipped_configs_run_from_the_repository_root_as_the_readme_shows() {
    let root = data::workspace_root();
    for f in Foreign::ALL {
        let config = root.join(format!("data/foreign/{}/config.json", f.name()));
        let out = run_ok(
            fuzzylight()
                .current_dir(&root)
                .args(["bench", "--json", "--cityflow-config"])
                .arg(&config),
        );
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(v["vehicles_left"], reference(f).1, "{}: {v}", f.name());
    }
}

#[test]
fn layout_lists_every_intersection_and_a_strategy_names_the_real_reason() {
    let root = data::workspace_root();
    let config = root.join("data/foreign/atlanta-1x5/config.json");
    let out = run_ok(
        fuzzylight()
            .current_dir(&root)
            .args(["layout", "--cityflow-config"])
            .arg(&config),
    );
    let text = crate::util::text(&out.stdout);
    assert!(
        text.contains("6 signalised intersections, 4 with something to control"),
        "{text}"
    );
    assert!(
        text.contains("intersection 69249210: uncontrolled: 1 green phase"),
        "{text}"
    );
    let out = run_ok(fuzzylight().current_dir(&root).args([
        "layout",
        "--json",
        "data/foreign/cityflow-example/roadnet.json.gz",
    ]));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(
        v["intersections"][0]["green_phases"],
        serde_json::json!([0, 2, 4, 6])
    );
    assert_eq!(
        v["intersections"][0]["entering"].as_array().unwrap().len(),
        28
    );
    // Every strategy takes the intersections with something to decide; the others run their
    // own plan.
    let out = run_ok(
        fuzzylight()
            .current_dir(&root)
            .args([
                "bench",
                "--controller",
                "max-pressure",
                "--json",
                "--cityflow-config",
            ])
            .arg(&config),
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["clearance_violations"], 0, "{v}");
    assert!(v["decisions"].as_u64().unwrap() > 0, "{v}");
}

/// `saveReplay: true`: the roadnet log CityFlow's viewer draws and one line per step, in
/// CityFlow's formats (`sim-world/src/replay.rs`), written next to the config as CityFlow
/// resolves `dir + roadnetLogFile`.
#[test]
fn save_replay_writes_cityflows_roadnet_log_and_one_line_per_step() {
    let f = Foreign::CityFlowExample;
    let (Some(roadnet), Some(flow)) = (
        data::require(f.roadnet(), "foreign roadnet"),
        data::require(f.flow(), "foreign flow"),
    ) else {
        return;
    };
    let dir = temp_dir("cityflow-config-replay");
    std::fs::copy(&roadnet, dir.join("roadnet.json.gz")).unwrap();
    std::fs::copy(&flow, dir.join("flow.json.gz")).unwrap();
    let config = dir.join("config.json");
    let c = serde_json::json!({
        "interval": 1.0, "seed": 0, "dir": format!("{}/", dir.display()),
        "roadnetFile": "roadnet.json.gz", "flowFile": "flow.json.gz",
        "rlTrafficLight": false, "laneChange": false, "saveReplay": true,
        "roadnetLogFile": "replay_roadnet.json", "replayLogFile": "replay.txt",
    });
    std::fs::write(&config, c.to_string()).unwrap();
    let v = bench_json(&["--steps", "300"], &config);
    let log: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("replay_roadnet.json")).unwrap())
            .unwrap();
    let nodes = log["static"]["nodes"].as_array().unwrap();
    let edges = log["static"]["edges"].as_array().unwrap();
    // One intersection and its four boundary nodes; eight roads of 7 lanes.
    assert_eq!((nodes.len(), edges.len()), (5, 8));
    for n in nodes {
        let outline = n["outline"].as_array().unwrap();
        assert!(outline.len() >= 6 && outline.len() % 2 == 0, "{n}");
        assert_eq!(n.get("width").is_some(), n["virtual"] == false, "{n}");
    }
    for e in edges {
        assert_eq!(e["nLane"], 7, "{e}");
        assert_eq!(e["laneWidths"].as_array().unwrap().len(), 7, "{e}");
        assert_eq!(e["points"].as_array().unwrap().len(), 2, "{e}");
    }
    let replay = std::fs::read_to_string(dir.join("replay.txt")).unwrap();
    let lines: Vec<&str> = replay.lines().collect();
    assert_eq!(lines.len(), 300);
    for line in &lines {
        let (vehicles, lights) = line.split_once(';').unwrap();
        for vehicle in vehicles.split(',').filter(|s| !s.is_empty()) {
            let fields: Vec<&str> = vehicle.split(' ').collect();
            assert_eq!(fields.len(), 7, "{vehicle}");
            assert!(fields[3].starts_with("flow_"), "{vehicle}");
            for k in [0, 1, 2, 5, 6] {
                fields[k].parse::<f64>().unwrap();
            }
        }
        // The four roads entering the signalised intersection, one light per lane.
        let roads: Vec<&str> = lights.split(',').filter(|s| !s.is_empty()).collect();
        assert_eq!(roads.len(), 4, "{lights}");
        for road in roads {
            let lanes: Vec<&str> = road.split(' ').skip(1).collect();
            assert_eq!(lanes.len(), 7, "{road}");
            assert!(lanes.iter().all(|l| *l == "g" || *l == "r"), "{road}");
        }
    }
    // The last line shows the vehicles CityFlow's get_vehicle_count() counts.
    let last = lines[299].split_once(';').unwrap().0;
    let shown = last.split(',').filter(|s| !s.is_empty()).count();
    assert_eq!(shown as u64, v["vehicles_left"].as_u64().unwrap());
}
