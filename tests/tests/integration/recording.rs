//! `fuzzylight run --record` across real processes: the launcher's recorder takes what the
//! controllers receive over zenoh, and the recording replays to the decisions the distributed
//! controllers took. Every wait has a deadline (the launcher's); nothing sleeps to synchronise.

use std::path::{Path, PathBuf};

use fuzzylight_deploy::launcher::{DeploymentReport, run_deployment};
use fuzzylight_deploy::node_replay::{
    NodeReplayOptions, NodeReplayReport, exit_code, replay_into_nodes,
};
use fuzzylight_harness::recording::{Pace, ReplayFrom, ReplayOptions, replay};
use fuzzylight_proto::PhaseIndex;
use fuzzylight_proto::recording::{Reader, Record, RecordBody, encode_record};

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

/// Replays `file` into real node processes (the multi-call binary), comparing.
fn into_nodes(file: &Path, name: &str) -> NodeReplayReport {
    let mut o = NodeReplayOptions::new(file, crate::common::programs());
    o.log_dir = Some(scratch_dir(name));
    replay_into_nodes(&o, &mut Vec::new()).expect("replay into the nodes")
}

/// `file` with the records `change` returns replaced (each still a whole, valid frame), into
/// `out`; returns the byte offset and step of the first record changed.
fn rewritten(
    file: &Path,
    out: &Path,
    mut change: impl FnMut(&Record) -> Option<Record>,
) -> Option<(u64, u64)> {
    let bytes = std::fs::read(file).unwrap();
    let items: Vec<_> = Reader::open(&bytes).unwrap().map(Result::unwrap).collect();
    let mut first = None;
    let mut changed = bytes[..items[0].0 as usize].to_vec();
    for (k, (offset, record)) in items.iter().enumerate() {
        let end = items.get(k + 1).map_or(bytes.len(), |n| n.0 as usize);
        match change(record) {
            Some(new) => {
                first.get_or_insert((*offset, record.step));
                changed.extend(encode_record(&new));
            }
            None => changed.extend(&bytes[*offset as usize..end]),
        }
    }
    std::fs::write(out, changed).unwrap();
    first
}

/// Issue 18, item 7: a recorded lockstep run replays into real node processes as on a roadside
/// unit — each intersection's recorded detections written into its iceoryx2 detector service,
/// read by a `sensor-node` with `source = iceoryx2`, relayed by `channel-sim` to a
/// `controller-node`, the world's part (layouts, statuses, due steps) played from the
/// recording — and the nodes decide as recorded, on the messages the recording holds. A changed
/// decision, and changed detections, are reported as differing.
#[test]
fn a_recorded_run_replays_into_real_nodes_through_iceoryx2() {
    let mut files = Vec::new();
    for controller in ["max-pressure", "fuzzylight"] {
        let (file, d) = recorded_run(&format!("rec-nodes-{controller}"), 300, controller);
        files.push(file.clone());
        let report = into_nodes(&file, &format!("rec-nodes-{controller}-logs"));
        let r = &report.replay;
        assert_eq!(r.first_difference, None, "{controller}: {report:?}");
        assert_eq!(
            report.measurements.first_difference, None,
            "{controller}: {report:?}"
        );
        assert_eq!(exit_code(&report), 0);
        assert!(r.clean_end && r.damage.is_none());
        assert_eq!(r.rejected, 0, "{controller}: {report:?}");
        assert!(
            r.decisions >= d.world.signals.decisions && r.decisions > 20,
            "{controller}: {report:?} {d:?}"
        );
        assert_eq!(r.equal, r.decisions, "{controller}");
        // The detections went through iceoryx2, and what the channel delivered is what the
        // recorded controllers received, byte for byte.
        assert!(report.frames >= r.decisions - report.withheld, "{report:?}");
        let m = &report.measurements;
        assert!(m.compared >= r.decisions - report.withheld, "{report:?}");
        assert_eq!((m.equal, m.missing), (m.compared, 0), "{report:?}");
        assert_eq!(report.processes, 1 + 2 * 4);
    }

    // A decision the recording has differently: exit 1 at that step and byte.
    let file = &files[0];
    let changed = scratch_dir("rec-nodes-changed").join("changed.rec");
    let mut k = 0;
    let (offset, step) = rewritten(file, &changed, |r| match &r.body {
        RecordBody::Decision(d) if d.request.is_some() && !d.fallback => {
            k += 1;
            (k == 20).then(|| {
                let mut r = r.clone();
                if let RecordBody::Decision(d) = &mut r.body
                    && let Some(req) = d.request.as_mut()
                {
                    req.phase = PhaseIndex(req.phase.0 % 4 + 1);
                }
                r
            })
        }
        _ => None,
    })
    .expect("a 20th decision");
    let report = into_nodes(&changed, "rec-nodes-changed-logs");
    let diff = report
        .replay
        .first_difference
        .clone()
        .expect("a difference");
    assert_eq!((diff.step, diff.offset), (step, offset), "{diff:?}");
    assert!(diff.what.contains(&format!("at step {step} ")), "{diff:?}");
    assert_eq!(exit_code(&report), 1);
    assert_eq!(report.measurements.first_difference, None, "{report:?}");

    // Detections the recorded sensor did not see: the sensor node measures other features,
    // which are not the recorded ones.
    let damaged = scratch_dir("rec-nodes-detections").join("detections.rec");
    let mut k = 0;
    let (_, step) = rewritten(file, &damaged, |r| match &r.body {
        RecordBody::Detections(d) if d.vehicles.len() > 3 => {
            k += 1;
            (k == 10).then(|| {
                let mut r = r.clone();
                if let RecordBody::Detections(d) = &mut r.body {
                    d.vehicles.clear();
                }
                r
            })
        }
        _ => None,
    })
    .expect("a 10th detection frame with vehicles");
    let report = into_nodes(&damaged, "rec-nodes-detections-logs");
    let diff = report
        .measurements
        .first_difference
        .clone()
        .expect("a measurement difference");
    assert_eq!(diff.step, step, "{diff:?}");
    assert!(diff.what.contains("not the recorded one"), "{diff:?}");
    assert_eq!(exit_code(&report), 1);
}
