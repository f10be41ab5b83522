//! `run --event-log` across real processes writes the same hi-res event log, byte for byte,
//! as the in-process episode (`bench --event-log`) of the same controller: the world node
//! and the in-process episode derive it by the same IO-free code from a world that lockstep
//! keeps bit-identical between them.

use fuzzylight_deploy::launcher::run_deployment;
use fuzzylight_harness::event_log::EventLogTap;
use fuzzylight_harness::experiment::{NamedStrategy, run_episode_tapped};
use fuzzylight_sim_world::event_log::EventLogConfig;
use fuzzylight_sim_world::{Scenario, WorldOptions};

use crate::common::{assert_completed_safely, episode, options, scratch_dir};

#[test]
fn run_and_the_in_process_episode_write_the_same_event_log() {
    let dir = scratch_dir("event-log-run");
    let steps = 600;
    let run_log = dir.join("run.csv");
    let mut o = options(steps, "max-pressure");
    o.in_process = Vec::new();
    o.event_log = Some((run_log.clone(), EventLogConfig::default().start_ms));
    let report = run_deployment(o).expect("deployment");
    assert_completed_safely(&report.distributed);

    let bench_log = dir.join("bench.csv");
    let scenario = Scenario::CITY1;
    let mut world = scenario.load(WorldOptions::default()).unwrap();
    let mut tap = EventLogTap::create(&bench_log, &world, EventLogConfig::default()).unwrap();
    let spec = NamedStrategy::from_name("max-pressure").unwrap();
    run_episode_tapped(
        &mut world,
        &scenario.name(),
        0,
        &spec,
        &episode(steps, "none"),
        None,
        Some(&mut tap),
    )
    .unwrap();
    tap.finish(&world).unwrap();

    let run = std::fs::read_to_string(&run_log).unwrap();
    let bench = std::fs::read_to_string(&bench_log).unwrap();
    assert!(run.lines().count() > 500, "{} lines", run.lines().count());
    assert!(
        run.lines().any(|l| l.ends_with(",6,1")),
        "no force off of phase 1"
    );
    assert_eq!(run, bench, "run's and bench's event logs differ");
    for map in ["phases.csv", "detectors.csv"] {
        let read = |f: &std::path::Path| {
            std::fs::read_to_string(format!("{}.{map}", f.display())).unwrap()
        };
        assert_eq!(read(&run_log), read(&bench_log), "{map}");
    }
}
