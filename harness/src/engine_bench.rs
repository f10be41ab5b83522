//! `fuzzylight bench-engine`: the simulator's speed on the benchmark roadnets and on generated
//! grids under the fixed 30 s + 5 s plan (CITYFLOW_MODEL.md's speed reference), reported as
//! CPU nanoseconds per vehicle-step, so the cost of a small and a large network can be compared
//! in one run (it should not grow with the network's size).
//!
//! The scenarios ([`SCENARIOS`]) are JiNan1 and HangZhou1 (the benchmark files), the embedded
//! City1 and the grids of `fuzzylight scenario grid --rows R --cols C --seed 7` for 10 × 10,
//! 7 × 28 (New York's size) and 16 × 16. Each row gives vehicles, steps, wall and CPU seconds of
//! the steps (CPU time from Linux's schedstat: steadier than wall time on a shared machine),
//! CPU ns per vehicle-step and its ratio to JiNan1's in the same run; `--threads` adds a run per
//! thread count and its speed-up over one thread (the state hash must be the same for every
//! count, or the run fails); `--parts` adds a timed run with the cost of each part of a step
//! ([`StepPart`]).

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use fuzzylight_sim_world::data::Dataset;
use fuzzylight_sim_world::scenario::{
    DemandProfile, GridSpec, NetSpec, generate_network_flows, generate_network_roadnet,
};
use fuzzylight_sim_world::{Scenario, StepPart, World, WorldOptions};
use serde::Serialize;

/// A scenario of the report.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BenchScenario {
    /// A benchmark dataset's files.
    Dataset(&'static str, Dataset),
    /// The embedded City1.
    City1,
    /// `fuzzylight scenario grid --rows R --cols C --seed S` (its defaults otherwise: 400 m
    /// east–west and 800 m north–south roads, 3 lanes, the benchmark plan, City1's demand).
    Grid {
        /// Rows of intersections.
        rows: usize,
        /// Columns of intersections.
        cols: usize,
        /// Seed of the arrivals and turns.
        seed: u64,
    },
}

/// The report's scenarios, in order.
pub const SCENARIOS: [BenchScenario; 6] = [
    BenchScenario::Dataset("jinan1", Dataset::JiNan1),
    BenchScenario::Dataset("hangzhou1", Dataset::HangZhou1),
    BenchScenario::City1,
    BenchScenario::Grid {
        rows: 10,
        cols: 10,
        seed: 7,
    },
    BenchScenario::Grid {
        rows: 7,
        cols: 28,
        seed: 7,
    },
    BenchScenario::Grid {
        rows: 16,
        cols: 16,
        seed: 7,
    },
];

impl BenchScenario {
    /// Its name in the report (`grid-RxC-sS` for a grid).
    pub fn name(&self) -> String {
        match self {
            BenchScenario::Dataset(name, _) => (*name).to_owned(),
            BenchScenario::City1 => Scenario::CITY1.name(),
            BenchScenario::Grid { rows, cols, seed } => format!("grid-{rows}x{cols}-s{seed}"),
        }
    }

    /// Loads a fresh world (default options); `Ok(None)` when a dataset's files are missing.
    pub fn load(&self, datasets: &Path) -> Result<Option<World>> {
        let options = WorldOptions::default();
        match *self {
            BenchScenario::Dataset(name, dataset) => {
                let (roadnet, flow) = (dataset.roadnet_in(datasets), dataset.flow_in(datasets));
                if !(roadnet.is_file() && flow.is_file()) {
                    return Ok(None);
                }
                let files = Scenario::Files { roadnet, flow };
                Ok(Some(
                    files
                        .load(options)
                        .with_context(|| format!("loading {name}"))?,
                ))
            }
            BenchScenario::City1 => Ok(Some(Scenario::CITY1.load(options)?)),
            BenchScenario::Grid { rows, cols, seed } => {
                // (`scenario grid`'s defaults: 3 lanes, the benchmark plan)
                let parts = [NetSpec::from(GridSpec {
                    rows,
                    cols,
                    ew_length: 400.0,
                    ns_length: 800.0,
                })];
                let name = self.name();
                let roadnet = generate_network_roadnet(&parts)?;
                let flow = generate_network_flows(&parts, &DemandProfile::default(), seed)?;
                Ok(Some(World::from_json(
                    &roadnet, &name, &flow, &name, options,
                )?))
            }
        }
    }
}

/// What to run.
#[derive(Debug, Clone)]
pub struct BenchOptions {
    /// Steps per scenario.
    pub steps: u64,
    /// Only the scenarios of these names (all when empty).
    pub only: Vec<String>,
    /// Thread counts to compare with one thread (empty: one thread only).
    pub threads: Vec<usize>,
    /// Also time each part of a step (a second run per scenario).
    pub parts: bool,
}

/// The cost of one part of a step.
#[derive(Debug, Clone, Serialize)]
pub struct PartTiming {
    /// Part name ([`StepPart::name`]).
    pub part: String,
    /// Wall nanoseconds per vehicle-step spent in it.
    pub ns_per_vehicle_step: f64,
    /// Its share of the timed parts.
    pub share: f64,
}

/// A run of the steps at one thread count.
#[derive(Debug, Clone, Serialize)]
pub struct ThreadRun {
    /// Threads of the step.
    pub threads: usize,
    /// Wall time of the steps, s.
    pub wall_seconds: f64,
    /// CPU time of the steps over all of the process's threads, s.
    pub cpu_seconds: Option<f64>,
    /// One-thread wall time over this run's.
    pub speedup: f64,
}

/// One scenario's timing.
#[derive(Debug, Clone, Serialize)]
pub struct EngineTiming {
    /// Scenario name.
    pub scenario: String,
    /// Signalised intersections.
    pub intersections: usize,
    /// Lanes.
    pub lanes: usize,
    /// Vehicles that entered the network.
    pub vehicles: u64,
    /// Steps run.
    pub steps: u64,
    /// Sum over steps of the running vehicles.
    pub vehicle_steps: u64,
    /// Loading time (parse, geometry, crosses), s.
    pub load_seconds: f64,
    /// Wall time of the steps, s.
    pub wall_seconds: f64,
    /// CPU time of the steps, s (from Linux's schedstat; `None` where it is not available).
    pub cpu_seconds: Option<f64>,
    /// Wall nanoseconds per vehicle-step.
    pub wall_ns_per_vehicle_step: f64,
    /// CPU nanoseconds per vehicle-step (wall where CPU time is not available).
    pub cpu_ns_per_vehicle_step: f64,
    /// This scenario's CPU ns per vehicle-step over JiNan1's in the same run.
    pub vs_jinan1: Option<f64>,
    /// Mean running vehicles per step.
    pub mean_running: f64,
    /// Mean running vehicles per lane.
    pub running_per_lane: f64,
    /// Engine ATT at the end (a sanity check that the run did what the reference run does).
    pub engine_att: f64,
    /// State hash at the end.
    pub state_hash: String,
    /// The runs with more threads (`--threads`).
    pub thread_runs: Vec<ThreadRun>,
    /// Wall time per vehicle-step of each part of the step, in step order (`--parts`).
    pub breakdown: Vec<PartTiming>,
}

/// CPU time of this thread so far, s (Linux `/proc/thread-self/schedstat`).
fn thread_cpu_seconds() -> Option<f64> {
    schedstat("/proc/thread-self/schedstat")
}

/// CPU time of the whole process so far, s, its finished threads included (user + system
/// from `/proc/self/stat`, in clock ticks of 10 ms: Linux's `USER_HZ`).
fn process_cpu_seconds() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/stat").ok()?;
    // the fields after the command name, which is in parentheses and may hold spaces
    let rest = &s[s.rfind(')')? + 2..];
    let mut fields = rest.split_whitespace().skip(11);
    let utime: f64 = fields.next()?.parse().ok()?;
    let stime: f64 = fields.next()?.parse().ok()?;
    Some((utime + stime) / 100.0)
}

fn schedstat(path: &str) -> Option<f64> {
    let s = std::fs::read_to_string(path).ok()?;
    let ns: f64 = s.split_whitespace().next()?.parse().ok()?;
    Some(ns / 1e9)
}

/// Sets the fixed plan's phase for the world's next step (k = s mod 140: phase 1 + ⌊k/35⌋
/// for k mod 35 < 30, else 0).
fn set_fixed_plan(world: &mut World, signals: usize) {
    let k = world.step_count() % 140;
    let phase = if k % 35 < 30 {
        1 + (k / 35) as usize
    } else {
        0
    };
    for i in 0..signals {
        world.set_raw_phase(i, phase);
    }
}

/// Steps a world `steps` times under the fixed plan; returns (vehicle-steps, wall s).
fn run_steps(world: &mut World, steps: u64) -> (u64, f64) {
    let n = world.signals().len();
    let mut vehicle_steps = 0u64;
    let t = Instant::now();
    for _ in 0..steps {
        set_fixed_plan(world, n);
        world.step();
        vehicle_steps += world.running_vehicles() as u64;
    }
    (vehicle_steps, t.elapsed().as_secs_f64().max(1e-9))
}

/// Times one scenario; `Ok(None)` when its files are missing.
pub fn time_scenario(
    scenario: &BenchScenario,
    datasets: &Path,
    options: &BenchOptions,
) -> Result<Option<EngineTiming>> {
    let name = scenario.name();
    let t0 = Instant::now();
    let Some(mut world) = scenario.load(datasets)? else {
        return Ok(None);
    };
    let load_seconds = t0.elapsed().as_secs_f64();
    let intersections = world.signals().len();
    let lanes = world.roadnet().lanes.len();
    let cpu0 = thread_cpu_seconds();
    let (vehicle_steps, wall_seconds) = run_steps(&mut world, options.steps);
    let cpu_seconds = thread_cpu_seconds()
        .zip(cpu0)
        .map(|(end, start)| end - start);
    let per_vehicle_step = |seconds: f64| seconds * 1e9 / vehicle_steps.max(1) as f64;
    let hash = world.metrics().state_hash;
    let mut thread_runs = Vec::new();
    for &threads in &options.threads {
        let Some(mut w) = scenario.load(datasets)? else {
            break;
        };
        w.set_threads(threads)
            .map_err(|e| anyhow::anyhow!("{name}: --threads {threads}: {e}"))?;
        let cpu0 = process_cpu_seconds();
        let (_, wall) = run_steps(&mut w, options.steps);
        let cpu = process_cpu_seconds()
            .zip(cpu0)
            .map(|(end, start)| end - start);
        let h = w.metrics().state_hash;
        if h != hash {
            bail!("{name}: {threads} threads end in state hash {h}, one thread in {hash}");
        }
        thread_runs.push(ThreadRun {
            threads,
            wall_seconds: wall,
            cpu_seconds: cpu,
            speedup: wall_seconds / wall,
        });
    }
    let mut breakdown = Vec::new();
    if options.parts
        && let Some(mut w) = scenario.load(datasets)?
    {
        let mut parts = [0.0; StepPart::COUNT];
        for _ in 0..options.steps {
            set_fixed_plan(&mut w, intersections);
            w.step_timed(&mut parts);
        }
        let timed = parts.iter().sum::<f64>().max(1e-12);
        breakdown = StepPart::ALL
            .iter()
            .map(|&p| PartTiming {
                part: p.name().to_owned(),
                ns_per_vehicle_step: per_vehicle_step(parts[p as usize]),
                share: parts[p as usize] / timed,
            })
            .collect();
    }
    let mean_running = vehicle_steps as f64 / options.steps.max(1) as f64;
    let metrics = world.metrics();
    Ok(Some(EngineTiming {
        scenario: name,
        intersections,
        lanes,
        vehicles: metrics.vehicles,
        steps: options.steps,
        vehicle_steps,
        load_seconds,
        wall_seconds,
        cpu_seconds,
        wall_ns_per_vehicle_step: per_vehicle_step(wall_seconds),
        cpu_ns_per_vehicle_step: per_vehicle_step(cpu_seconds.unwrap_or(wall_seconds)),
        vs_jinan1: None,
        mean_running,
        running_per_lane: mean_running / lanes.max(1) as f64,
        engine_att: metrics.engine_att,
        state_hash: metrics.state_hash.to_string(),
        thread_runs,
        breakdown,
    }))
}

/// Runs the report's scenarios ([`SCENARIOS`], or those `options.only` names); a missing
/// dataset is skipped with a note.
pub fn run(datasets: &Path, options: &BenchOptions) -> Result<(Vec<EngineTiming>, Vec<String>)> {
    let known: Vec<String> = SCENARIOS.iter().map(BenchScenario::name).collect();
    if let Some(bad) = options.only.iter().find(|n| !known.contains(n)) {
        bail!("no scenario {bad:?} (known: {})", known.join(", "));
    }
    let mut out: Vec<EngineTiming> = Vec::new();
    let mut notes = Vec::new();
    for s in &SCENARIOS {
        let name = s.name();
        if !options.only.is_empty() && !options.only.contains(&name) {
            continue;
        }
        match time_scenario(s, datasets, options)? {
            Some(t) => out.push(t),
            None => notes.push(format!(
                "SKIPPED {name}: its files are not in {} (set FUZZYLIGHT_DATASETS)",
                datasets.display()
            )),
        }
    }
    if let Some(base) = out
        .iter()
        .find(|t| t.scenario == "jinan1")
        .map(|t| t.cpu_ns_per_vehicle_step)
    {
        for t in &mut out {
            t.vs_jinan1 = Some(t.cpu_ns_per_vehicle_step / base);
        }
    }
    Ok((out, notes))
}

/// Prints the report and writes it as JSON to `out`.
pub fn report(timings: &[EngineTiming], notes: &[String], out: &Path) -> Result<()> {
    println!(
        "{:<16} {:>6} {:>6} {:>8} {:>6} {:>11} {:>8} {:>8} {:>8} {:>11} {:>11} {:>8} {:>8}",
        "scenario",
        "inter.",
        "lanes",
        "vehicles",
        "steps",
        "veh-steps",
        "load s",
        "wall s",
        "cpu s",
        "wall ns/vs",
        "cpu ns/vs",
        "vs jinan",
        "veh/lane"
    );
    for t in timings {
        let cpu = t
            .cpu_seconds
            .map_or_else(|| "-".to_owned(), |c| format!("{c:.3}"));
        let ratio = t
            .vs_jinan1
            .map_or_else(|| "-".to_owned(), |r| format!("{r:.2}"));
        println!(
            "{:<16} {:>6} {:>6} {:>8} {:>6} {:>11} {:>8.3} {:>8.3} {:>8} {:>11.1} {:>11.1} {:>8} {:>8.2}",
            t.scenario,
            t.intersections,
            t.lanes,
            t.vehicles,
            t.steps,
            t.vehicle_steps,
            t.load_seconds,
            t.wall_seconds,
            cpu,
            t.wall_ns_per_vehicle_step,
            t.cpu_ns_per_vehicle_step,
            ratio,
            t.running_per_lane
        );
    }
    if timings.iter().any(|t| !t.thread_runs.is_empty()) {
        println!();
        println!(
            "{:<16} {:>8} {:>8} {:>8} {:>8}",
            "threads", "n", "wall s", "cpu s", "speed-up"
        );
        for t in timings {
            for r in &t.thread_runs {
                let cpu = r
                    .cpu_seconds
                    .map_or_else(|| "-".to_owned(), |c| format!("{c:.3}"));
                println!(
                    "{:<16} {:>8} {:>8.3} {:>8} {:>8.2}",
                    t.scenario, r.threads, r.wall_seconds, cpu, r.speedup
                );
            }
        }
    }
    if timings.iter().any(|t| !t.breakdown.is_empty()) {
        println!();
        print!("{:<16}", "ns/veh-st by part");
        for p in StepPart::ALL {
            print!(" {:>8}", p.name());
        }
        println!();
        for t in timings {
            print!("{:<16}", t.scenario);
            for p in &t.breakdown {
                print!(" {:>8.1}", p.ns_per_vehicle_step);
            }
            println!();
        }
    }
    for n in notes {
        println!("{n}");
    }
    if let Some(parent) = out.parent() {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating {}", parent.display()))?;
    }
    let json = serde_json::json!({ "timings": timings, "notes": notes });
    std::fs::write(out, serde_json::to_string_pretty(&json)?)
        .with_context(|| format!("writing {}", out.display()))?;
    println!("report written to {}", out.display());
    Ok(())
}
