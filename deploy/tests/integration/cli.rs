//! The `fuzzylight` binary from the outside: JSON output, scenario generation, bad input.

use crate::util::{assert_stderr_has, fuzzylight, run, run_ok, temp_dir, text};

#[test]
fn bench_json_is_one_object_with_the_documented_keys() {
    let out = run_ok(fuzzylight().args([
        "bench",
        "--controller",
        "fixed-time",
        "--steps",
        "900",
        "--json",
    ]));
    let stdout = String::from_utf8(out.stdout).unwrap();
    assert_eq!(
        stdout.trim().lines().count(),
        1,
        "exactly one line of JSON: {stdout}"
    );
    let v: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    for key in [
        "log_att",
        "engine_att",
        "throughput",
        "vehicles",
        "stops_per_vehicle",
        "mean_queue",
        "clearance_violations",
        "sim_steps",
        "wall_seconds",
    ] {
        assert!(v.get(key).is_some(), "missing key {key} in {v}");
    }
    assert_eq!(v["sim_steps"], 900);
    assert_eq!(v["clearance_violations"], 0);
    assert!(v["vehicles"].as_u64().unwrap() > 0);
    // the log-ATT's "never left" time is the episode end, so it cannot exceed 900 s
    let log_att = v["log_att"].as_f64().unwrap();
    assert!(log_att > 0.0 && log_att < 900.0, "{log_att}");
}

#[test]
fn generated_grid_runs_under_bench() {
    let dir = temp_dir("cli-grid");
    run_ok(
        fuzzylight()
            .args(["scenario", "grid", "--rows", "1", "--cols", "2"])
            .args(["--demand", "0-600:400", "--seed", "3", "--out"])
            .arg(&dir),
    );
    let out = run_ok(
        fuzzylight()
            .args(["bench", "--controller", "max-pressure", "--steps", "600"])
            .arg("--json")
            .arg("--roadnet")
            .arg(dir.join("roadnet.json"))
            .arg("--flow")
            .arg(dir.join("flow.json")),
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(v["throughput"].as_u64().unwrap() > 0, "{v}");
}

#[test]
fn a_heterogeneous_grid_and_city2_come_from_the_generator() {
    let dir = temp_dir("cli-heterogeneous");
    run_ok(
        fuzzylight()
            .args(["scenario", "grid", "--rows", "1", "--cols", "3"])
            .args([
                "--ew-lanes",
                "2",
                "--ns-lanes",
                "4",
                "--ew-length",
                "800,400,400,800",
            ])
            .args(["--three-way", "2:1:north", "--plan", "alternating", "--out"])
            .arg(&dir),
    );
    let out = run_ok(fuzzylight().arg("layout").arg(dir.join("roadnet.json")));
    let layout = text(&out.stdout);
    assert!(
        layout.contains("3 signalised intersections, 3 with something to control"),
        "{layout}"
    );
    let bad = run(fuzzylight()
        .args(["scenario", "grid", "--rows", "1", "--cols", "3"])
        .args(["--three-way", "2:1:north,2:1:south", "--out"])
        .arg(&dir));
    assert_eq!(bad.status.code(), Some(2));
    assert_stderr_has(&bad, "intersection_2_1 would keep 2 arms");
    // The embedded City2 is what `scenario city2` writes.
    let city2 = temp_dir("cli-city2");
    run_ok(
        fuzzylight()
            .args(["scenario", "city2", "--out"])
            .arg(&city2),
    );
    let bench = |args: &[&str]| -> serde_json::Value {
        let out = run_ok(
            fuzzylight()
                .args([
                    "bench",
                    "--controller",
                    "max-pressure",
                    "--steps",
                    "600",
                    "--json",
                ])
                .args(args),
        );
        serde_json::from_slice(&out.stdout).unwrap()
    };
    let files = bench(&[
        "--roadnet",
        city2.join("roadnet.json").to_str().unwrap(),
        "--flow",
        city2.join("flow.json").to_str().unwrap(),
    ]);
    let embedded = bench(&["--scenario", "city2"]);
    assert_eq!(embedded["scenario"], "city2-default");
    assert_eq!(files["state_hash"], embedded["state_hash"]);
    assert_eq!(files["log_att"], embedded["log_att"]);
}

/// The README's example of a roadnet with nothing to decide: the error names the intersection
/// and the reason, and `layout` shows it.
#[test]
fn a_roadnet_with_nothing_to_decide_says_which_intersection_and_why() {
    let config = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../data/examples/single-phase/config.json"
    );
    // The config's `dir` is relative to the repository's root, as the README runs it.
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
    let out = run(fuzzylight().current_dir(root).args([
        "bench",
        "--controller",
        "max-pressure",
        "--cityflow-config",
        config,
    ]));
    assert_eq!(out.status.code(), Some(2));
    assert_stderr_has(
        &out,
        "error: no intersection has anything for a controller to decide (intersection \
         \"intersection_1_1\" has nothing for a controller to decide: a single phase (30 s): \
         nothing to choose)",
    );
    let out = run_ok(
        fuzzylight()
            .current_dir(root)
            .args(["layout", "--cityflow-config", config]),
    );
    let layout = text(&out.stdout);
    assert!(
        layout.contains("1 signalised intersection, 0 with something to control"),
        "{layout}"
    );
    assert!(
        layout.contains(
            "intersection intersection_1_1: uncontrolled: a single phase (30 s): nothing to choose"
        ),
        "{layout}"
    );
    // Its own plan runs.
    run_ok(fuzzylight().current_dir(root).args([
        "bench",
        "--controller",
        "roadnet-plan",
        "--cityflow-config",
        config,
    ]));
}

#[test]
fn bad_files_fail_with_the_file_and_place_named() {
    let dir = temp_dir("cli-bad");
    let (roadnet, flow) = fuzzylight_sim_world::scenario::city1_default();
    let good_roadnet = dir.join("roadnet.json");
    std::fs::write(&good_roadnet, &roadnet).unwrap();
    let cases: Vec<(&str, String, String, &str)> = vec![
        (
            "empty-flow.json",
            roadnet.clone(),
            "[]".into(),
            "empty-flow.json",
        ),
        (
            "flow.json",
            roadnet.replacen("\"maxSpeed\":11.111", "\"maxSpeed\":\"fast\"", 1),
            flow.clone(),
            "maxSpeed",
        ),
        (
            "flow.json",
            roadnet.replacen(
                "\"endRoad\":\"road_1_1_0\"",
                "\"endRoad\":\"road_nowhere\"",
                1,
            ),
            flow.clone(),
            "road_nowhere",
        ),
        (
            "flow.json",
            roadnet.replacen(
                "\"availableRoadLinks\":[10,2,3,6]",
                "\"availableRoadLinks\":[10,2,3,66]",
                1,
            ),
            flow.clone(),
            "lightphases",
        ),
        (
            "truncated.json",
            roadnet.clone(),
            flow[..flow.len() / 2].to_owned(),
            "truncated.json",
        ),
    ];
    for (i, (flow_name, roadnet_text, flow_text, needle)) in cases.into_iter().enumerate() {
        let roadnet_path = dir.join(format!("roadnet-{i}.json"));
        let flow_path = dir.join(flow_name);
        std::fs::write(&roadnet_path, roadnet_text).unwrap();
        std::fs::write(&flow_path, flow_text).unwrap();
        let out = run(fuzzylight()
            .args(["bench", "--steps", "10", "--roadnet"])
            .arg(&roadnet_path)
            .arg("--flow")
            .arg(&flow_path));
        let stderr = text(&out.stderr);
        assert!(!out.status.success(), "case {i} should fail");
        assert!(
            stderr.contains(needle),
            "case {i}: {needle:?} not in {stderr}"
        );
        assert!(!stderr.contains("panicked"), "case {i} panicked: {stderr}");
    }
}

#[test]
fn unknown_controller_is_a_clear_error() {
    let out = run(fuzzylight().args(["bench", "--controller", "magic"]));
    assert_eq!(out.status.code(), Some(2), "a usage error exits 2");
    let stderr = text(&out.stderr);
    assert!(
        stderr.contains("invalid value 'magic' for '--controller")
            && stderr.contains("max-pressure")
            && stderr.contains("fuzzylight-no-attention"),
        "{stderr}"
    );
}

/// `run` leaves no directory behind after a run that succeeds, and keeps the nodes' logs and
/// configs where `--log-dir` says.
#[test]
fn run_leaves_no_temporary_directory_and_keeps_logs_on_request() {
    let args = [
        "run",
        "--controller",
        "max-pressure",
        "--noise",
        "none",
        "--steps",
        "30",
        "--json",
    ];
    // Directories of earlier runs whose pid this one reuses (pids wrap) are not this run's.
    let started = std::time::SystemTime::now() - std::time::Duration::from_secs(1);
    let child = fuzzylight()
        .args(args)
        .env("RAYON_NUM_THREADS", "1")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let pid = child.id();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", text(&out.stderr));
    let prefix = format!("fuzzylight-run-{pid}-");
    let left: Vec<String> = std::fs::read_dir(std::env::temp_dir())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| {
            e.metadata()
                .and_then(|m| m.modified())
                .is_ok_and(|t| t >= started)
        })
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(&prefix))
        .collect();
    assert!(left.is_empty(), "left behind: {left:?}");
    let logs = temp_dir("cli-run-logs");
    run_ok(fuzzylight().args(args).arg("--log-dir").arg(&logs));
    assert!(logs.join("sim-world.log").is_file());
    assert!(logs.join("sim-world.toml").is_file());
}

/// `bench-recovery --json`: the rows on stdout (the human report on stderr), one object per
/// row with the documented keys, the default decoder marked, the file written as well; the
/// numbers are those of the recovery (noise-free FISTA recovers nearly everything, noise makes
/// queue lengths worse).
#[test]
fn bench_recovery_json_prints_one_row_per_cell_and_latency_row() {
    let dir = temp_dir("bench-recovery-json");
    let file = dir.join("report.json");
    let out = run_ok(
        fuzzylight()
            .args(["bench-recovery", "--samples", "40", "--json", "--out"])
            .arg(&file),
    );
    let rows: Vec<serde_json::Value> =
        serde_json::from_slice(&out.stdout).expect("stdout is the JSON rows alone");
    assert!(
        text(&out.stderr).contains("per-decision latency"),
        "the human report on stderr"
    );
    assert!(file.is_file(), "the report file is written too");
    let keys = [
        "z",
        "noise",
        "scale",
        "solver",
        "default",
        "fuse",
        "entry_exact",
        "queue_error",
        "phase_agree",
        "phase_regret",
        "decision_ms_mean",
        "decision_ms_p99",
    ];
    for r in &rows {
        for k in keys {
            assert!(r.get(k).is_some(), "row without `{k}`: {r}");
        }
        assert!(
            ["none", "gaussian", "uniform"].contains(&r["noise"].as_str().unwrap()),
            "{r}"
        );
        // The default decoder (FISTA + queue prior + fusion of 8), and on latency rows the
        // default inference path (plain).
        let default = r["solver"] == "fista+queue+fuse"
            && (r["kind"] == "accuracy" || r["inference"] == "plain");
        assert_eq!(r["default"], default, "{r}");
    }
    let accuracy: Vec<&serde_json::Value> =
        rows.iter().filter(|r| r["kind"] == "accuracy").collect();
    let latency: Vec<&serde_json::Value> = rows.iter().filter(|r| r["kind"] == "latency").collect();
    assert_eq!(
        latency.len(),
        7,
        "three decoders × two inference paths, and the fused decoder on the plain actor"
    );
    assert!(
        latency
            .iter()
            .all(|r| r["entry_exact"].is_null() && r["decision_ms_p99"].as_f64().unwrap() > 0.0)
    );
    let cell = |noise: &str, scale: f64, solver: &str| {
        accuracy
            .iter()
            .find(|r| r["noise"] == noise && r["scale"] == scale && r["solver"] == solver)
            .unwrap_or_else(|| panic!("no {noise} {scale} {solver} row"))
    };
    let clean = cell("none", 0.0, "fista");
    assert!(clean["entry_exact"].as_f64().unwrap() > 0.99, "{clean}");
    let noisy = cell("gaussian", 5.0, "fista");
    assert!(
        noisy["queue_error"].as_f64().unwrap() > clean["queue_error"].as_f64().unwrap(),
        "{clean} {noisy}"
    );
    let fused_steps = |r: &serde_json::Value| {
        if r["solver"] == "fista+queue+fuse" {
            8
        } else {
            1
        }
    };
    assert!(accuracy.iter().all(|r| r["fuse"] == fused_steps(r)));
    // Fused against single-shot on the same sampled X (JiNan1 under MaxPressure, each older
    // measurement with its own noise): at Gaussian s = 3 the fused decoder agrees with the
    // noise-free phase far more often and misjudges each lane's queue far less.
    let single = cell("gaussian", 3.0, "fista");
    let fused = cell("gaussian", 3.0, "fista+queue+fuse");
    assert!(
        fused["phase_agree"].as_f64().unwrap() > single["phase_agree"].as_f64().unwrap(),
        "{single} {fused}"
    );
    assert!(
        fused["queue_error"].as_f64().unwrap() < 0.5 * single["queue_error"].as_f64().unwrap(),
        "{single} {fused}"
    );
    let fused_latency = latency
        .iter()
        .find(|r| r["fuse"] == 8)
        .expect("a latency row of the fused decoder");
    assert_eq!(fused_latency["inference"], "plain", "{fused_latency}");
}
