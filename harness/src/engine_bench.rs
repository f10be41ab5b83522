//! `fuzzylight bench-engine`: the simulator's speed on the benchmark roadnets and on generated
//! grids under the fixed 30 s + 5 s plan (CITYFLOW_MODEL.md's speed reference), reported as
//! steps per second and vehicle-steps per second, so the cost per vehicle-step of a small and a
//! large network can be compared in one run (it should not grow with the network's size).
//!
//! Each row also gives the load (mean running vehicles per intersection and per lane, to compare
//! networks at similar densities), the CPU time of the steps (steadier than wall time on a
//! shared machine) and the cost per vehicle-step of each part of a step ([`StepPart`]).

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use fuzzylight_sim_world::data::Dataset;
use fuzzylight_sim_world::scenario::{DemandProfile, GridSpec, generate_flows, generate_roadnet};
use fuzzylight_sim_world::{Scenario, StepPart, World, WorldOptions};
use serde::Serialize;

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

/// One scenario's timing.
#[derive(Debug, Clone, Serialize)]
pub struct EngineTiming {
    /// Scenario name.
    pub scenario: String,
    /// Signalised intersections.
    pub intersections: usize,
    /// Lanes.
    pub lanes: usize,
    /// Steps run.
    pub steps: u64,
    /// Sum over steps of the running vehicles.
    pub vehicle_steps: u64,
    /// Loading time (parse, geometry, crosses), s.
    pub load_seconds: f64,
    /// Wall time of the steps, s.
    pub run_seconds: f64,
    /// Steps per second.
    pub steps_per_second: f64,
    /// Vehicle-steps per second.
    pub vehicle_steps_per_second: f64,
    /// Nanoseconds per vehicle-step.
    pub ns_per_vehicle_step: f64,
    /// CPU time of the steps, s (from Linux's schedstat; `None` where it is not available).
    pub cpu_seconds: Option<f64>,
    /// CPU nanoseconds per vehicle-step.
    pub cpu_ns_per_vehicle_step: Option<f64>,
    /// Mean running vehicles per step.
    pub mean_running: f64,
    /// Mean running vehicles per signalised intersection.
    pub running_per_intersection: f64,
    /// Mean running vehicles per lane.
    pub running_per_lane: f64,
    /// Wall time per vehicle-step of each part of the step, in step order.
    pub breakdown: Vec<PartTiming>,
    /// Engine ATT at the end (a sanity check that the run did what the reference run does).
    pub engine_att: f64,
}

/// CPU time of this thread so far, s (Linux `/proc/thread-self/schedstat`).
fn cpu_seconds() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    let ns: f64 = s.split_whitespace().next()?.parse().ok()?;
    Some(ns / 1e9)
}

/// Times `steps` steps of a world under the fixed plan (k = s mod 140: phase 1 + ⌊k/35⌋ for
/// k mod 35 < 30, else 0), metrics on.
pub fn time_world(
    name: &str,
    load: impl FnOnce() -> Result<World>,
    steps: u64,
) -> Result<EngineTiming> {
    let t0 = Instant::now();
    let mut world = load()?;
    let load_seconds = t0.elapsed().as_secs_f64();
    let n = world.signals().len();
    let lanes = world.roadnet().lanes.len();
    let mut vehicle_steps = 0u64;
    let mut parts = [0.0; StepPart::COUNT];
    let cpu0 = cpu_seconds();
    let t1 = Instant::now();
    for _ in 0..steps {
        let k = world.step_count() % 140;
        let phase = if k % 35 < 30 {
            1 + (k / 35) as usize
        } else {
            0
        };
        for i in 0..n {
            world.set_raw_phase(i, phase);
        }
        world.step_timed(&mut parts);
        vehicle_steps += world.running_vehicles() as u64;
    }
    let run_seconds = t1.elapsed().as_secs_f64().max(1e-9);
    let cpu = cpu_seconds().zip(cpu0).map(|(end, start)| end - start);
    let per_vehicle_step = |seconds: f64| seconds * 1e9 / vehicle_steps.max(1) as f64;
    let timed = parts.iter().sum::<f64>().max(1e-12);
    let breakdown = StepPart::ALL
        .iter()
        .map(|&p| PartTiming {
            part: p.name().to_owned(),
            ns_per_vehicle_step: per_vehicle_step(parts[p as usize]),
            share: parts[p as usize] / timed,
        })
        .collect();
    let mean_running = vehicle_steps as f64 / steps.max(1) as f64;
    Ok(EngineTiming {
        scenario: name.to_owned(),
        intersections: n,
        lanes,
        steps,
        vehicle_steps,
        load_seconds,
        run_seconds,
        steps_per_second: steps as f64 / run_seconds,
        vehicle_steps_per_second: vehicle_steps as f64 / run_seconds,
        ns_per_vehicle_step: per_vehicle_step(run_seconds),
        cpu_seconds: cpu,
        cpu_ns_per_vehicle_step: cpu.map(per_vehicle_step),
        mean_running,
        running_per_intersection: mean_running / n.max(1) as f64,
        running_per_lane: mean_running / lanes.max(1) as f64,
        breakdown,
        engine_att: world.metrics().engine_att,
    })
}

/// The scenarios of the report: JiNan1 and HangZhou1 from `datasets` (skipped with a note when
/// absent), the embedded City1, generated grids of 4, 49 and 196 intersections with the same
/// demand per entering approach (300 veh/h), and the 196-intersection grid at 100 veh/h
/// (`grid-28x7-light`), so that network sizes are also compared at similar, light loads.
pub fn run(datasets: &Path, steps: u64) -> Result<(Vec<EngineTiming>, Vec<String>)> {
    let mut out = Vec::new();
    let mut notes = Vec::new();
    let options = WorldOptions::default();
    for (name, dataset) in [
        ("jinan1", Dataset::JiNan1),
        ("hangzhou1", Dataset::HangZhou1),
    ] {
        let (r, f) = (dataset.roadnet_in(datasets), dataset.flow_in(datasets));
        if let Some(missing) = [&r, &f].into_iter().find(|p| !p.is_file()) {
            notes.push(format!(
                "SKIPPED {name}: {} not found (set FUZZYLIGHT_DATASETS)",
                missing.display()
            ));
            continue;
        }
        let files = Scenario::Files {
            roadnet: r,
            flow: f,
        };
        out.push(time_world(
            name,
            || Ok(files.load(options.clone())?),
            steps,
        )?);
    }
    let city1 = Scenario::CITY1;
    out.push(time_world(
        &city1.name(),
        || Ok(city1.load(options.clone())?),
        steps,
    )?);
    let demand = DemandProfile::parse("0-3600:300").context("grid demand")?;
    let light = DemandProfile::parse("0-3600:100").context("light grid demand")?;
    for (rows, cols, demand, suffix) in [
        (2, 2, &demand, ""),
        (7, 7, &demand, ""),
        (28, 7, &demand, ""),
        (28, 7, &light, "-light"),
    ] {
        let spec = GridSpec {
            rows,
            cols,
            ew_length: 400.0,
            ns_length: 400.0,
        };
        let name = format!("grid-{rows}x{cols}{suffix}");
        out.push(time_world(
            &name,
            || {
                let r = generate_roadnet(&spec)?;
                let f = generate_flows(&spec, demand, 0)?;
                World::from_json(&r, &name, &f, &name, options.clone()).map_err(Into::into)
            },
            steps,
        )?);
    }
    Ok((out, notes))
}

/// Prints the report and writes it as JSON to `out`.
pub fn report(timings: &[EngineTiming], notes: &[String], out: &Path) -> Result<()> {
    println!(
        "{:<16} {:>6} {:>6} {:>12} {:>8} {:>9} {:>12} {:>14} {:>9} {:>9} {:>8} {:>8}",
        "scenario",
        "inter.",
        "steps",
        "veh-steps",
        "load s",
        "run s",
        "steps/s",
        "veh-steps/s",
        "ns/veh-st",
        "cpu ns/vs",
        "veh/int.",
        "veh/lane"
    );
    for t in timings {
        let cpu = t
            .cpu_ns_per_vehicle_step
            .map_or_else(|| "-".to_owned(), |c| format!("{c:.1}"));
        println!(
            "{:<16} {:>6} {:>6} {:>12} {:>8.3} {:>9.3} {:>12.0} {:>14.0} {:>9.1} {:>9} {:>8.1} {:>8.2}",
            t.scenario,
            t.intersections,
            t.steps,
            t.vehicle_steps,
            t.load_seconds,
            t.run_seconds,
            t.steps_per_second,
            t.vehicle_steps_per_second,
            t.ns_per_vehicle_step,
            cpu,
            t.running_per_intersection,
            t.running_per_lane
        );
    }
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
