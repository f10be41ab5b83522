//! `bench --event-log`: a City1 episode's hi-res event log, read by the `atspm` package (PyPI)
//! and checked against the world's own per-step signal timeline, taken from the same episode
//! run in this process (its final state hash equals the binary's) through the `World`
//! accessor of the phase each signal shows — not from the counters that wrote the log.
//!
//! The Python interpreter is `FUZZYLIGHT_PYTHON` (`.ci/run` makes a venv with `atspm` and
//! `duckdb<1.4` and exports it). Without it, or without the package, the test prints
//! `SKIPPED:`; under `CI=true` it fails instead.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use fuzzylight_harness::experiment::{
    EpisodeConfig, EpisodeTap, NamedStrategy, decision_steps_for, run_episode_tapped,
};
use fuzzylight_sim_world::data::in_ci;
use fuzzylight_sim_world::{Scenario, SignalEvent, World};

use crate::util::{fuzzylight, run_ok, temp_dir, text};

const STEPS: u64 = 1800;

/// Every step, the phase each signal showed during it.
#[derive(Default)]
struct Timeline {
    steps: Vec<Vec<usize>>,
}

impl EpisodeTap for Timeline {
    fn after_step(&mut self, world: &World, _events: &[SignalEvent]) -> anyhow::Result<()> {
        let n = world.signals().len();
        self.steps
            .push((0..n).map(|i| world.signal_phase(i)).collect());
        Ok(())
    }
}

/// The interpreter to check with: `None` (after printing `SKIPPED:`) when there is none,
/// which under `CI=true` fails.
fn python() -> Option<PathBuf> {
    match std::env::var_os("FUZZYLIGHT_PYTHON") {
        Some(p) => Some(PathBuf::from(p)),
        None => {
            assert!(
                !in_ci(),
                "CI=true: FUZZYLIGHT_PYTHON must name a Python with atspm (.ci/run makes one)"
            );
            eprintln!("SKIPPED: FUZZYLIGHT_PYTHON is not set (a Python with atspm)");
            None
        }
    }
}

/// `(SignalID, RoadnetPhase) → Phase` from the mapping written beside the log.
fn phase_map(path: &Path) -> BTreeMap<(String, usize), u32> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    assert_eq!(
        lines.next(),
        Some(
            "SignalID,SignalIndex,Phase,RoadnetPhase,MinGreen_s,MaxGreen_s,YellowChange_s,RedClearance_s"
        )
    );
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (
                (f[0].to_owned(), f[3].parse().unwrap()),
                f[2].parse().unwrap(),
            )
        })
        .collect()
}

#[test]
fn a_city1_event_log_read_by_atspm_has_the_worlds_greens_and_terminations() {
    let dir = temp_dir("event-log-atspm");
    let events = dir.join("events.csv");
    let out = run_ok(
        fuzzylight()
            .args(["bench", "--json", "--controller", "max-pressure", "--steps"])
            .arg(STEPS.to_string())
            .arg("--event-log")
            .arg(&events),
    );
    let result: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let log = std::fs::read_to_string(&events).unwrap();
    assert!(log.starts_with("SignalID,Timestamp,EventCode,EventParam\n"));

    // The same episode here, watching what the signals show.
    let scenario = Scenario::CITY1;
    let mut world = scenario.load(scenario.controlled_options(0)).unwrap();
    let config = EpisodeConfig {
        steps: STEPS,
        decision_steps: decision_steps_for(world.interval()),
        ..EpisodeConfig::default()
    };
    let mut timeline = Timeline::default();
    let controller = NamedStrategy::from_name("max-pressure").unwrap();
    run_episode_tapped(
        &mut world,
        &scenario.name(),
        0,
        &controller,
        &config,
        None,
        Some(&mut timeline),
    )
    .unwrap();
    assert_eq!(
        result["state_hash"].as_str().unwrap(),
        world.state_hash().to_string(),
        "the in-process episode is not the binary's"
    );

    // The reference: each maximal run of one green phase is a green; a clearance follows it.
    let map = phase_map(&dir.join("events.csv.phases.csv"));
    let mut greens = Vec::new();
    let mut clearance_runs = Vec::new();
    for (i, layout) in world.signals().iter().enumerate() {
        let shown: Vec<usize> = timeline.steps.iter().map(|s| s[i]).collect();
        let mut a = 0;
        while a < shown.len() {
            let mut b = a;
            while b < shown.len() && shown[b] == shown[a] {
                b += 1;
            }
            match map.get(&(layout.id.clone(), shown[a])) {
                Some(&phase) => {
                    let n = shown.len();
                    let ended = b < n;
                    let cleared = ended && !map.contains_key(&(layout.id.clone(), shown[b]));
                    // The clearance after it runs to `c`; its yellow is over after 3 s, its red
                    // clearance when the next green shows.
                    let mut c = b;
                    while cleared && c < n && shown[c] == shown[b] {
                        c += 1;
                    }
                    let yellow_done = cleared && b + 3 <= n;
                    let red_done = cleared && c < n;
                    let mut start = String::new();
                    fuzzylight_sim_world::event_log::format_timestamp(
                        fuzzylight_sim_world::event_log::DEFAULT_START_MS + a as i64 * 1000,
                        &mut start,
                    );
                    greens.push(serde_json::json!({
                        "signal": layout.id, "phase": phase, "start": start,
                        "duration": (b - a) as f64, "ended": ended,
                        "yellow_done": yellow_done, "red_done": red_done,
                        // The benchmark has no maximum green: a request ends every green.
                        "termination": 6,
                    }));
                }
                None if b < shown.len() && a > 0 => clearance_runs.push(b - a),
                None => {}
            }
            a = b;
        }
    }
    assert!(greens.len() > 100, "{} greens", greens.len());
    assert!(
        clearance_runs.iter().all(|&n| n == 5),
        "the benchmark's clearance is 5 s: {clearance_runs:?}"
    );
    let reference = dir.join("reference.json");
    let doc = serde_json::json!({"greens": greens, "yellow_s": 3.0, "red_s": 2.0});
    std::fs::write(&reference, doc.to_string()).unwrap();

    let Some(python) = python() else {
        return;
    };
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/atspm_check.py");
    let out = std::process::Command::new(&python)
        .arg(&script)
        .arg(&events)
        .arg(&reference)
        .output()
        .unwrap_or_else(|e| panic!("{}: {e}", python.display()));
    if out.status.code() == Some(3) {
        assert!(
            !in_ci(),
            "CI=true: {} has no usable atspm: {}",
            python.display(),
            text(&out.stderr)
        );
        eprintln!(
            "SKIPPED: {} has no atspm: {}",
            python.display(),
            text(&out.stderr)
        );
        return;
    }
    assert!(
        out.status.success(),
        "atspm disagrees with the world's timeline:\n{}{}",
        text(&out.stdout),
        text(&out.stderr)
    );
    let summary = text(&out.stdout);
    assert!(summary.starts_with("OK:"), "{summary}");
    println!("{summary}");
}

#[test]
fn a_bad_event_log_start_is_a_usage_error() {
    let out = crate::util::run(fuzzylight().args([
        "bench",
        "--steps",
        "1",
        "--event-log",
        "/tmp/never.csv",
        "--event-log-start",
        "2026-13-01T00:00:00",
    ]));
    assert_eq!(out.status.code(), Some(2));
    crate::util::assert_stderr_has(&out, "--event-log-start");
}
