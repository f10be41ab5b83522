//! Benchmark: one lockstep episode across processes against the same episode in one process
//! (wall-time ratio), and the world → detector feed → sensor → channel → controller → world
//! answer latency (p50, p99) on loopback. JiNan1 (the repository's `data/`, or
//! `FUZZYLIGHT_DATASETS`); the embedded City1 where it is missing (a missing JiNan1 fails under
//! `CI=true`).
//!
//! `cargo bench -p fuzzylight-tests --bench deployment [-- --steps N --controller NAME]`

use std::path::PathBuf;
use std::time::{Duration, Instant};

use fuzzylight_deploy::launcher::{LaunchOptions, NodePrograms, run_deployment};
use fuzzylight_harness::experiment::{EpisodeConfig, NamedStrategy, run_episode};
use fuzzylight_sim_world::Scenario;
use fuzzylight_sim_world::WorldOptions;
use fuzzylight_sim_world::data::Dataset;

fn arg(name: &str) -> Option<String> {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1).cloned())
}

fn scenario() -> Scenario {
    match Dataset::JiNan1.require() {
        Some((roadnet, flow)) => Scenario::Files { roadnet, flow },
        None => Scenario::CITY1,
    }
}

fn main() -> anyhow::Result<()> {
    if std::env::args().any(|a| a == "--list") {
        println!("deployment: bench");
        return Ok(());
    }
    let steps: u64 = arg("--steps")
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(3600);
    let controller = arg("--controller").unwrap_or_else(|| "max-pressure".into());
    let scenario = scenario();
    eprintln!("scenario {}, {steps} steps, {controller}", scenario.name());

    let spec = NamedStrategy::from_name(&controller)?;
    let mut world = scenario.load(WorldOptions::default())?;
    let started = Instant::now();
    let reference = run_episode(
        &mut world,
        &scenario.name(),
        0,
        &spec,
        &EpisodeConfig {
            steps,
            ..EpisodeConfig::default()
        },
    )?;
    let in_process_s = started.elapsed().as_secs_f64();

    let node = PathBuf::from(env!("CARGO_BIN_EXE_fuzzylight-e2e-node"));
    let mut o = LaunchOptions::new(NodePrograms::multi_call(&node));
    o.scenario = scenario.clone();
    o.controller = spec.into();
    o.noise = "none".parse()?;
    o.steps = steps;
    o.progress = false;
    o.in_process = Vec::new();
    o.startup_timeout = Duration::from_secs(120);
    let started = Instant::now();
    let result = run_deployment(o)?;
    let total_s = started.elapsed().as_secs_f64();
    let d = &result.distributed;
    let ratio = d.world.wall_seconds / in_process_s;
    println!(
        "{}",
        serde_json::json!({
            "scenario": scenario.name(),
            "controller": controller,
            "steps": steps,
            "in_process_s": in_process_s,
            "distributed_episode_s": d.world.wall_seconds,
            "distributed_with_startup_s": total_s,
            "ratio": ratio,
            "answer_p50_ms": d.world.answer_p50_ms,
            "answer_p99_ms": d.world.answer_p99_ms,
            "equal_log_att": d.world.metrics.log_att == reference.metrics.log_att,
            "log_att": d.world.metrics.log_att,
            "missed_deadlines": d.world.signals.missed_deadlines,
        })
    );
    Ok(())
}
