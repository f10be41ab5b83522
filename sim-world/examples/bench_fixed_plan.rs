//! Times JiNan1 (from the repository's `data/`, or a given roadnet/flow pair) for 3600 steps under the fixed 30 s + 5 s plan, all metrics on.
//!
//! `cargo run --release -p fuzzylight-sim-world --example bench_fixed_plan [roadnet flow]`

use std::path::PathBuf;
use std::time::Instant;

use fuzzylight_sim_world::data::Dataset;
use fuzzylight_sim_world::{IntersectionObservation, World, WorldOptions};

/// CPU time of this process (Linux `/proc/self/schedstat`), if available.
fn cpu_seconds() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/schedstat").ok()?;
    let ns: f64 = s.split_whitespace().next()?.parse().ok()?;
    Some(ns / 1e9)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let (roadnet, flow) = if args.len() == 3 {
        (PathBuf::from(&args[1]), PathBuf::from(&args[2]))
    } else {
        (Dataset::JiNan1.roadnet(), Dataset::JiNan1.flow())
    };
    let load = Instant::now();
    let mut world = match World::from_files(&roadnet, &flow, WorldOptions::default()) {
        Ok(w) => w,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(1);
        }
    };
    let load = load.elapsed();
    let observe = std::env::var_os("OBSERVE").is_some();
    let mut obs = IntersectionObservation::default();
    let cpu0 = cpu_seconds();
    let start = Instant::now();
    for _ in 0..3600 {
        let s = world.step_count() % 140;
        let p = if s % 35 < 30 {
            1 + (s / 35) as usize
        } else {
            0
        };
        for i in 0..world.signals().len() {
            world.set_raw_phase(i, p);
        }
        world.step();
        if observe {
            for i in 0..world.signals().len() {
                world.observe(i, &mut obs);
            }
        }
    }
    let run = start.elapsed();
    let cpu = cpu_seconds().zip(cpu0).map(|(a, b)| a - b);
    let m = world.metrics();
    println!(
        "load {:.3} s, 3600 steps {:.3} s wall, {} CPU{}; {m:?}",
        load.as_secs_f64(),
        run.as_secs_f64(),
        cpu.map_or("?".to_string(), |c| format!("{c:.3} s")),
        if observe {
            " (with observe() of every signal every step)"
        } else {
            ""
        }
    );
}
