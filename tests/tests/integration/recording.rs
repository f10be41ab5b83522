//! `fuzzylight run --record` across real processes: the launcher's recorder takes what the
//! controllers receive over zenoh, and the recording replays to the decisions the distributed
//! controllers took. Every wait has a deadline (the launcher's); nothing sleeps to synchronise.

use std::path::{Path, PathBuf};

use fuzzylight_deploy::launcher::{DeploymentReport, run_deployment};
use fuzzylight_harness::recording::{Pace, ReplayFrom, ReplayOptions, replay};
use fuzzylight_proto::recording::{Reader, RecordBody};

use crate::common::{options, scratch_dir};

/// A lockstep run of City1 under `controller` for `steps` with Gaussian noise s = 1, recorded
/// by the launcher into a file of a fresh directory `name`: the file and the world's report.
fn recorded_run(name: &str, steps: u64, controller: &str) -> (PathBuf, DeploymentReport) {
    let file = scratch_dir(name).join("run.rec");
    let mut o = options(steps, controller);
    o.noise = "gaussian:1.0".parse().unwrap();
    o.in_process = Vec::new();
    o.record = Some(file.clone());
    let d = run_deployment(o).expect("deployment").distributed;
    assert!(d.world.completed, "{d:?}");
    (file, d)
}

/// Replays `file` as fast as possible, comparing every decision with the recorded one.
fn replay_options(file: &Path, from: ReplayFrom, print: bool) -> ReplayOptions {
    ReplayOptions {
        path: file.to_owned(),
        pace: Pace::AsFastAsPossible,
        compare: true,
        intersection: None,
        model: None,
        from,
        print,
    }
}

#[test]
fn a_recorded_lockstep_run_replays_to_identical_decisions() {
    let (file, d) = recorded_run("rec-max-pressure", 450, "max-pressure");
    assert_eq!(d.world.signals.missed_deadlines, 0, "{d:?}");

    // Every decision the world applied is in the recording, with its status and the features
    // the controller decided on.
    let bytes = std::fs::read(&file).unwrap();
    let reader = Reader::open(&bytes).unwrap();
    assert_eq!(reader.header().source, "run");
    assert_eq!(reader.header().intersections.len(), 4);
    let records: Vec<_> = reader.map(|r| r.unwrap().1).collect();
    let count = |f: fn(&RecordBody) -> bool| records.iter().filter(|r| f(&r.body)).count();
    let decisions = count(|b| matches!(b, RecordBody::Decision(d) if d.request.is_some()));
    assert_eq!(decisions as u64, d.world.signals.decisions);
    // Decisions taken by the fixed plan (a controller whose first data was late) are recorded
    // as such and replayed by the same plan.
    let fallbacks = count(|b| matches!(b, RecordBody::Decision(d) if d.fallback));
    assert_eq!(
        fallbacks as u64,
        d.world.signals.controller_fallback_decisions
    );
    let received = count(|b| matches!(b, RecordBody::Received { .. }));
    assert!(received + fallbacks >= decisions, "{received} {decisions}");
    assert_eq!(count(|b| matches!(b, RecordBody::Detections(_))), decisions);
    assert!(matches!(
        records.last().unwrap().body,
        RecordBody::End { .. }
    ));

    for from in [ReplayFrom::Received, ReplayFrom::Detections] {
        let mut out = Vec::new();
        let report = replay(&replay_options(&file, from, true), &mut out).expect("replay");
        assert_eq!(report.first_difference, None, "{from:?}");
        assert_eq!(report.damage, None);
        assert!(report.clean_end);
        assert_eq!(report.decisions, d.world.signals.decisions);
        assert_eq!(report.equal, d.world.signals.decisions);
        assert_eq!(report.rejected, 0);
        let text = String::from_utf8(out).unwrap();
        assert_eq!(text.lines().count() as u64, d.world.signals.decisions);
        assert!(text.lines().all(|l| l.ends_with("= recorded")), "{text}");
    }
}

#[test]
fn a_recorded_fuzzylight_run_replays_to_identical_decisions() {
    let (file, d) = recorded_run("rec-fuzzylight", 300, "fuzzylight");
    let options = replay_options(&file, ReplayFrom::Received, false);
    let report = replay(&options, &mut Vec::new()).expect("replay");
    assert_eq!(report.first_difference, None);
    assert!(report.clean_end);
    assert!(
        report.decisions >= d.world.signals.decisions && d.world.signals.decisions > 20,
        "{report:?} {d:?}"
    );
    assert_eq!(report.equal, report.decisions);
}

/// Issue 18, Done when 5: a keyed lockstep run is recorded as what its controllers accepted
/// after authentication (no key in the file) and replays under fresh keys to identical
/// decisions: the baselines' features as received, FuzzyLight's y from the detections.
#[test]
fn a_keyed_run_records_no_key_and_replays_under_fresh_keys_to_identical_decisions() {
    let keys = crate::common::key_dir("rec-keyed");
    for (controller, noise, from) in [
        ("max-pressure", "gaussian:1.0", ReplayFrom::Auto),
        ("fuzzylight", "none", ReplayFrom::Auto),
    ] {
        let file = scratch_dir(&format!("rec-keyed-{controller}")).join("run.rec");
        let mut o = options(300, controller);
        o.noise = noise.parse().unwrap();
        o.in_process = Vec::new();
        o.record = Some(file.clone());
        o.key_dir = Some(keys.clone());
        let d = run_deployment(o).expect("deployment").distributed;
        assert!(d.world.completed, "{d:?}");
        let bytes = std::fs::read(&file).unwrap();
        for i in 0..4 {
            let hex = std::fs::read_to_string(keys.join(format!("{i}.key"))).unwrap();
            let key = fuzzylight_proto::Key::from_hex(hex.trim()).unwrap();
            let raw: Vec<u8> = (0..32)
                .map(|k| u8::from_str_radix(&hex.trim()[2 * k..2 * k + 2], 16).unwrap())
                .collect();
            assert_eq!(key.to_hex(), hex.trim());
            assert!(!bytes.windows(32).any(|w| w == raw), "key {i} in the file");
            assert!(!String::from_utf8_lossy(&bytes).contains(hex.trim()));
        }
        let records: Vec<_> = Reader::open(&bytes)
            .unwrap()
            .map(|r| r.unwrap().1)
            .collect();
        let requests = records
            .iter()
            .filter(|r| matches!(&r.body, RecordBody::Decision(x) if x.request.is_some()))
            .count() as u64;
        assert_eq!(requests, d.world.signals.decisions, "{controller}");
        let report = replay(&replay_options(&file, from, false), &mut Vec::new()).expect("replay");
        assert_eq!(report.first_difference, None, "{controller}: {report:?}");
        assert_eq!(report.rejected, 0, "{controller}: {report:?}");
        assert!(report.decisions >= d.world.signals.decisions && report.decisions > 10);
        assert_eq!(report.equal, report.decisions, "{controller}");
    }
}
