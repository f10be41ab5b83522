//! The replay files for CityFlow's web viewer against the real CityFlow's
//! (`data/conformance/cityflow/replay/`, README there): JiNan1 under the roadnet's own plan,
//! 300 steps, `saveReplay: true`. Both are read the way the viewer (`frontend/script.js`) reads
//! them: the roadnet log as JSON; each replay line split at `;`, the vehicles at `,` (the empty
//! last item dropped), each vehicle at ` ` into x, y, heading, id, lane change, length, width;
//! the lights at `,` into a road id and one state per lane.

use std::collections::BTreeMap;
use std::path::Path;

use fuzzylight_sim_world::data::{self, Dataset};
use fuzzylight_sim_world::files::read_text;
use serde_json::Value;

use crate::util::{fuzzylight, run_ok, temp_dir};

/// One vehicle of a replay line, as the viewer reads it.
#[derive(Debug, Clone, PartialEq)]
struct Drawn {
    x: f64,
    y: f64,
    heading: f64,
    lane_change: i8,
    length: f64,
    width: f64,
}

/// One replay line: the vehicles by id (and their order), the roads' light states.
struct Line {
    vehicles: BTreeMap<String, Drawn>,
    order: Vec<String>,
    lights: BTreeMap<String, Vec<String>>,
}

fn parse_line(line: &str, what: &str) -> Line {
    let (vehicles, lights) = line
        .split_once(';')
        .unwrap_or_else(|| panic!("{what}: no `;` in {line:?}"));
    let mut out = Line {
        vehicles: BTreeMap::new(),
        order: Vec::new(),
        lights: BTreeMap::new(),
    };
    for v in vehicles.split(',').filter(|s| !s.is_empty()) {
        let f: Vec<&str> = v.split(' ').collect();
        assert_eq!(f.len(), 7, "{what}: vehicle {v:?}");
        let num = |k: usize| -> f64 {
            f[k].parse()
                .unwrap_or_else(|_| panic!("{what}: field {k} of {v:?}"))
        };
        let id = f[3].to_owned();
        out.order.push(id.clone());
        out.vehicles.insert(
            id,
            Drawn {
                x: num(0),
                y: num(1),
                heading: num(2),
                lane_change: f[4].parse().unwrap(),
                length: num(5),
                width: num(6),
            },
        );
    }
    for road in lights.split(',').filter(|s| !s.is_empty()) {
        let mut f = road.split(' ');
        let id = f.next().unwrap().to_owned();
        out.lights.insert(id, f.map(str::to_owned).collect());
    }
    out
}

/// JSON values equal, numbers to `tol`.
fn same_json(a: &Value, b: &Value, tol: f64, at: &str, diffs: &mut Vec<String>) {
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => {
            let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
            if (x - y).abs() > tol {
                diffs.push(format!("{at}: {x} vs {y}"));
            }
        }
        (Value::Array(x), Value::Array(y)) => {
            if x.len() != y.len() {
                diffs.push(format!("{at}: {} items vs {}", x.len(), y.len()));
                return;
            }
            for (k, (x, y)) in x.iter().zip(y).enumerate() {
                same_json(x, y, tol, &format!("{at}[{k}]"), diffs);
            }
        }
        (Value::Object(x), Value::Object(y)) => {
            let keys = |o: &serde_json::Map<String, Value>| o.keys().cloned().collect::<Vec<_>>();
            let (mut kx, mut ky) = (keys(x), keys(y));
            kx.sort();
            ky.sort();
            if kx != ky {
                diffs.push(format!("{at}: keys {kx:?} vs {ky:?}"));
                return;
            }
            for k in kx {
                same_json(&x[&k], &y[&k], tol, &format!("{at}.{k}"), diffs);
            }
        }
        _ if a != b => diffs.push(format!("{at}: {a} vs {b}")),
        _ => {}
    }
}

fn write_config(dir: &Path, roadnet: &Path, flow: &Path) -> std::path::PathBuf {
    let config = dir.join("config.json");
    let c = serde_json::json!({
        "interval": 1.0, "seed": 0, "dir": format!("{}/", dir.display()),
        "roadnetFile": roadnet.display().to_string(), "flowFile": flow.display().to_string(),
        "rlTrafficLight": false, "laneChange": false, "saveReplay": true,
        "roadnetLogFile": "roadnetLog.json", "replayLogFile": "replay.txt",
    });
    std::fs::write(&config, c.to_string()).unwrap();
    config
}

#[test]
fn jinan1_viewer_replay_equals_the_real_cityflows() {
    let (Some(roadnet), Some(flow)) = (
        data::require(Dataset::JiNan1.roadnet(), "dataset roadnet"),
        data::require(Dataset::JiNan1.flow(), "dataset flow"),
    ) else {
        return;
    };
    let (Some(ref_log), Some(ref_replay)) = (
        data::require(
            data::conformance_file("cityflow/replay/jinan1_plan_roadnetLog.json"),
            "CityFlow's roadnet log",
        ),
        data::require(
            data::conformance_file("cityflow/replay/jinan1_plan_300_replay.txt"),
            "CityFlow's replay log",
        ),
    ) else {
        return;
    };
    let dir = temp_dir("viewer-replay");
    // The config names the dataset files by absolute path (CityFlow joins `dir` and the name;
    // an absolute name after `dir`'s prefix is how its scripts point at shared data too).
    let roadnet = std::fs::canonicalize(&roadnet).unwrap();
    let flow = std::fs::canonicalize(&flow).unwrap();
    let rel = |p: &Path| {
        let mut up = std::path::PathBuf::new();
        for _ in dir.components().skip(1) {
            up.push("..");
        }
        up.join(p.strip_prefix("/").unwrap())
    };
    let config = write_config(&dir, &rel(&roadnet), &rel(&flow));
    run_ok(
        fuzzylight()
            .args(["bench", "--json", "--steps", "300", "--cityflow-config"])
            .arg(&config),
    );

    // The roadnet log: the same JSON, numbers to 1e-9.
    let ours: Value = serde_json::from_str(&read_text(&dir.join("roadnetLog.json")).unwrap())
        .expect("our roadnet log is JSON");
    let theirs: Value = serde_json::from_str(&read_text(&ref_log).unwrap()).unwrap();
    let mut diffs = Vec::new();
    same_json(&ours, &theirs, 1e-9, "roadnetLog", &mut diffs);
    assert!(
        diffs.is_empty(),
        "{} differences in the roadnet log, first: {:?}",
        diffs.len(),
        &diffs[..diffs.len().min(10)]
    );

    // Per step: the same vehicles at the same places (0.01 m), the same lights.
    let ours = read_text(&dir.join("replay.txt")).unwrap();
    let theirs = read_text(&ref_replay).unwrap();
    let (ours, theirs): (Vec<&str>, Vec<&str>) = (ours.lines().collect(), theirs.lines().collect());
    assert_eq!(ours.len(), 300, "one line per step");
    assert_eq!(theirs.len(), 300);
    let mut vehicles_seen = 0;
    for (step, (a, b)) in ours.iter().zip(&theirs).enumerate() {
        let (a, b) = (
            parse_line(a, &format!("ours, step {step}")),
            parse_line(b, &format!("CityFlow's, step {step}")),
        );
        let ids = |l: &Line| l.vehicles.keys().cloned().collect::<Vec<_>>();
        assert_eq!(ids(&a), ids(&b), "step {step}: the vehicles drawn");
        assert_eq!(a.order, b.order, "step {step}: the vehicles' order");
        for (id, va) in &a.vehicles {
            let vb = &b.vehicles[id];
            assert!(
                (va.x - vb.x).abs() <= 0.01 && (va.y - vb.y).abs() <= 0.01,
                "step {step} {id}: at ({}, {}), CityFlow ({}, {})",
                va.x,
                va.y,
                vb.x,
                vb.y
            );
            assert!(
                (va.heading - vb.heading).abs() <= 1e-6,
                "step {step} {id}: heading {} vs {}",
                va.heading,
                vb.heading
            );
            assert_eq!(
                (va.lane_change, va.length, va.width),
                (vb.lane_change, vb.length, vb.width),
                "step {step} {id}"
            );
        }
        assert_eq!(a.lights, b.lights, "step {step}: the light states");
        vehicles_seen += a.vehicles.len();
    }
    assert!(
        vehicles_seen > 10_000,
        "{vehicles_seen} vehicle-steps drawn"
    );

    // `bench --viewer-replay DIR` on the dataset files writes the same two files.
    let flagged = dir.join("flagged");
    run_ok(
        fuzzylight()
            .args([
                "bench",
                "--json",
                "--steps",
                "300",
                "--controller",
                "roadnet-plan",
            ])
            .arg("--roadnet")
            .arg(&roadnet)
            .arg("--flow")
            .arg(&flow)
            .arg("--viewer-replay")
            .arg(&flagged),
    );
    for file in ["roadnetLog.json", "replay.txt"] {
        assert_eq!(
            std::fs::read(flagged.join(file)).unwrap(),
            std::fs::read(dir.join(file)).unwrap(),
            "--viewer-replay's {file}"
        );
    }
}
