//! What the integration tests share: the multi-call node binary, launch options for the
//! embedded City1, the in-process reference run, scratch directories and keys, the world's
//! event lines the tests wait for, and the comparison of two runs bit for bit.

use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

use fuzzylight_deploy::launcher::{
    ChildRole, Deployment, DeploymentReport, LaunchOptions, NodePrograms, WorldLine,
};
use fuzzylight_harness::experiment::{EpisodeConfig, EpisodeResult, NamedStrategy, run_episode};
use fuzzylight_sim_world::{Metrics, Scenario, StateHash, WorldOptions};

/// The multi-call node binary of this package (`fuzzylight-e2e-node <node> [args]`).
pub const NODE: &str = env!("CARGO_BIN_EXE_fuzzylight-e2e-node");

/// A command running the node `name` (`sim-world`, `sensor-node`, ...) of [`NODE`].
pub fn node(name: &str) -> Command {
    let mut command = Command::new(NODE);
    command.arg(name);
    command
}

/// Runs `command` to its end; panics with its stderr unless it exits 0, else returns stdout.
pub fn stdout_of_success(command: &mut Command) -> String {
    let out = command
        .output()
        .unwrap_or_else(|e| panic!("{command:?}: {e}"));
    assert!(
        out.status.success(),
        "{command:?}: {}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Every node as [`NODE`] called by its name.
pub fn programs() -> NodePrograms {
    NodePrograms::multi_call(std::path::Path::new(NODE))
}

/// A quiet lockstep run of City1 under `controller` for `steps`, without noise, with the
/// in-process run of the same controller beside it.
pub fn options(steps: u64, controller: &str) -> LaunchOptions {
    let mut o = LaunchOptions::new(programs());
    o.steps = steps;
    o.controller = controller.parse().unwrap();
    o.noise = "none".parse().unwrap();
    o.progress = false;
    o.in_process = vec![o.controller];
    o.startup_timeout = Duration::from_secs(60);
    o
}

/// The episode config of `steps` under the noise `noise` (`none`, `gaussian:1.0`, ...).
pub fn episode(steps: u64, noise: &str) -> EpisodeConfig {
    EpisodeConfig {
        steps,
        noise: fuzzylight_channel_sim::NoiseConfig {
            model: noise.parse().unwrap(),
            ..fuzzylight_channel_sim::NoiseConfig::default()
        },
        ..EpisodeConfig::default()
    }
}

/// The in-process episode of City1 under `controller`, and the final state hash of its world.
pub fn in_process(controller: &str, config: &EpisodeConfig) -> (EpisodeResult, StateHash) {
    let scenario = Scenario::CITY1;
    let mut world = scenario.load(WorldOptions::default()).unwrap();
    let spec = NamedStrategy::from_name(controller).unwrap();
    let r = run_episode(&mut world, &scenario.name(), 0, &spec, config).unwrap();
    (r, world.state_hash())
}

/// Asserts that two runs ended in the same state with the same metrics, bit for bit.
pub fn assert_same_metrics(got: &Metrics, want: &Metrics) {
    let bits = |m: &Metrics| {
        (
            m.log_att.to_bits(),
            m.engine_att.to_bits(),
            m.throughput,
            m.vehicles,
            m.stops_per_vehicle.to_bits(),
            m.mean_queue.to_bits(),
            m.clearance_violations,
            m.sim_steps,
            m.state_hash,
        )
    };
    assert_eq!(bits(got), bits(want), "run {got:?}\nreference {want:?}");
}

/// Asserts that the world ran to its last step and counted no clearance violation.
pub fn assert_completed_safely(report: &DeploymentReport) {
    assert!(report.world.completed, "{report:?}");
    assert_eq!(report.world.metrics.clearance_violations, 0, "{report:?}");
}

/// A CityFlow `config.json` for the foreign roadnet `f` (its files by absolute path, interval
/// 1, seed 0, no lane change) with `rlTrafficLight` as given; `None` when the files are missing
/// (skipped, or a failure under `CI=true`).
pub fn cityflow_config(
    f: fuzzylight_sim_world::data::Foreign,
    rl_traffic_light: bool,
) -> Option<PathBuf> {
    use fuzzylight_sim_world::data;
    let (roadnet, flow) = (
        data::require(f.roadnet(), "foreign roadnet")?,
        data::require(f.flow(), "foreign flow")?,
    );
    let dir = scratch_dir(&format!("cityflow-config-{f:?}-{rl_traffic_light}"));
    let path = dir.join("config.json");
    let config = serde_json::json!({
        "interval": 1.0, "seed": 0, "dir": "",
        "roadnetFile": roadnet.display().to_string(), "flowFile": flow.display().to_string(),
        "rlTrafficLight": rl_traffic_light, "laneChange": false, "saveReplay": false,
    });
    std::fs::write(&path, config.to_string()).unwrap();
    Some(path)
}

/// An empty directory of this test under the system's temp dir (`name` is unique per test:
/// the tests share this process and its id).
pub fn scratch_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("fuzzylight-it-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Keys for the four intersections of City1 in a fresh directory.
pub fn key_dir(name: &str) -> PathBuf {
    let dir = scratch_dir(&format!("keys-{name}"));
    let keys = fuzzylight_deploy::keys::generate(4, Some(21)).unwrap();
    fuzzylight_deploy::keys::write(&dir, &keys).unwrap();
    dir
}

/// The index of the sensor/controller group serving `intersection`.
pub fn group_of(d: &Deployment, intersection: u32) -> usize {
    d.groups()
        .iter()
        .position(|g| g.contains(&intersection))
        .expect("intersection served")
}

/// The world's progress line of a step at or after `step`.
pub fn progress_from(step: u64) -> impl Fn(&WorldLine) -> bool {
    move |l| l.event == "progress" && l.u64("step").unwrap_or(0) >= step
}

/// A controller's report that `intersection` entered (`fallback`) or left its fallback.
pub fn controller_mode(intersection: u32, fallback: bool) -> impl Fn(&WorldLine) -> bool {
    move |l| {
        l.event == "controller_mode"
            && l.u64("intersection") == Some(intersection.into())
            && l.bool("fallback") == Some(fallback)
    }
}

/// Starts a deployment, waits (until `deadline`) for its world to reach `step`, and kills the
/// process of `role` (`ChildRole::Sensor`, `ChildRole::Controller`) serving `intersection`;
/// returns the deployment and the killed child.
pub fn start_and_kill(
    o: LaunchOptions,
    deadline: Instant,
    step: u64,
    intersection: u32,
    role: fn(usize) -> ChildRole,
) -> (Deployment, ChildRole) {
    let mut d = Deployment::start(o).expect("deployment");
    d.wait_line(deadline, progress_from(step)).unwrap();
    let victim = role(group_of(&d, intersection));
    d.kill(victim).unwrap();
    (d, victim)
}
