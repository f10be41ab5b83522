//! `fuzzylight run --record` across real processes: the launcher's recorder takes what the
//! controllers receive over zenoh, and the recording replays to the decisions the distributed
//! controllers took. Every wait has a deadline (the launcher's); nothing sleeps to synchronise.

use std::time::Duration;

use fuzzylight_deploy::launcher::{LaunchOptions, NodePrograms, run_deployment};
use fuzzylight_harness::recording::{Pace, ReplayFrom, ReplayOptions, replay};
use fuzzylight_proto::recording::{Reader, RecordBody};

const NODE: &str = env!("CARGO_BIN_EXE_fuzzylight-e2e-node");

#[test]
fn a_recorded_lockstep_run_replays_to_identical_decisions() {
    let dir = std::env::temp_dir().join(format!("fuzzylight-e2e-rec-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("run.rec");
    let mut o = LaunchOptions::new(NodePrograms::multi_call(std::path::Path::new(NODE)));
    o.steps = 450;
    o.controller = "max-pressure".parse().unwrap();
    o.noise = "gaussian:1.0".parse().unwrap();
    o.progress = false;
    o.in_process = Vec::new();
    o.startup_timeout = Duration::from_secs(60);
    o.record = Some(file.clone());
    let result = run_deployment(o).expect("deployment");
    let d = &result.distributed;
    assert!(d.world.completed, "{d:?}");
    assert_eq!(d.world.missed_deadlines, 0, "{d:?}");

    // Every decision the world applied is in the recording, with its status and the features
    // the controller decided on.
    let bytes = std::fs::read(&file).unwrap();
    let reader = Reader::open(&bytes).unwrap();
    assert_eq!(reader.header().source, "run");
    assert_eq!(reader.header().intersections.len(), 4);
    let records: Vec<_> = reader.map(|r| r.unwrap().1).collect();
    let count = |f: fn(&RecordBody) -> bool| records.iter().filter(|r| f(&r.body)).count();
    let decisions = count(|b| matches!(b, RecordBody::Decision(d) if d.request.is_some()));
    assert_eq!(decisions as u64, d.world.decisions);
    // Decisions taken by the fixed plan (a controller whose first data was late) are recorded
    // as such and replayed by the same plan.
    let fallbacks = count(|b| matches!(b, RecordBody::Decision(d) if d.fallback));
    assert_eq!(fallbacks as u64, d.world.controller_fallback_decisions);
    let received = count(|b| matches!(b, RecordBody::Received { .. }));
    assert!(received + fallbacks >= decisions, "{received} {decisions}");
    assert_eq!(count(|b| matches!(b, RecordBody::Detections(_))), decisions);
    assert!(matches!(
        records.last().unwrap().body,
        RecordBody::End { .. }
    ));

    for from in [ReplayFrom::Received, ReplayFrom::Detections] {
        let options = ReplayOptions {
            path: file.clone(),
            pace: Pace::AsFastAsPossible,
            compare: true,
            intersection: None,
            model: None,
            from,
            print: true,
        };
        let mut out = Vec::new();
        let report = replay(&options, &mut out).expect("replay");
        assert_eq!(report.first_difference, None, "{from:?}");
        assert_eq!(report.damage, None);
        assert!(report.clean_end);
        assert_eq!(report.decisions, d.world.decisions);
        assert_eq!(report.equal, d.world.decisions);
        assert_eq!(report.rejected, 0);
        let text = String::from_utf8(out).unwrap();
        assert_eq!(text.lines().count() as u64, d.world.decisions);
        assert!(text.lines().all(|l| l.ends_with("= recorded")), "{text}");
    }
}

#[test]
fn a_recorded_fuzzylight_run_replays_to_identical_decisions() {
    let dir = std::env::temp_dir().join(format!("fuzzylight-e2e-recfl-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("run.rec");
    let mut o = LaunchOptions::new(NodePrograms::multi_call(std::path::Path::new(NODE)));
    o.steps = 300;
    o.controller = "fuzzylight".parse().unwrap();
    o.noise = "gaussian:1.0".parse().unwrap();
    o.progress = false;
    o.in_process = Vec::new();
    o.startup_timeout = Duration::from_secs(60);
    o.record = Some(file.clone());
    let result = run_deployment(o).expect("deployment");
    let d = &result.distributed;
    assert!(d.world.completed, "{d:?}");
    let options = ReplayOptions {
        path: file.clone(),
        pace: Pace::AsFastAsPossible,
        compare: true,
        intersection: None,
        model: None,
        from: ReplayFrom::Received,
        print: false,
    };
    let report = replay(&options, &mut Vec::new()).expect("replay");
    assert_eq!(report.first_difference, None);
    assert!(report.clean_end);
    assert!(
        report.decisions >= d.world.decisions && d.world.decisions > 20,
        "{report:?} {d:?}"
    );
    assert_eq!(report.equal, report.decisions);
}
