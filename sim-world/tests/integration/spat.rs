//! SPaT: every message of a City1 episode is valid against `docs/spat.schema.json`, its
//! `eventState`s are what the world showed, and each announced `likelyTime` is when the state
//! really changed, or the announcement was revised (a new decision) no later than the time it
//! announced. The world's timeline is taken from the world step by step (the phase it shows,
//! each green's timing), not from the code that derives the SPaT.

use std::collections::BTreeMap;

use fuzzylight_proto::lockstep::ControllerAck;
use fuzzylight_proto::{Header, IntersectionId, PhaseIndex, PhaseRequest, Seconds};
use fuzzylight_sim_world::event_log::parse_timestamp;
use fuzzylight_sim_world::spat::{
    MovementPhaseState, Spat, SpatConfig, SpatFeed, TIME_MARK_UNKNOWN, time_mark,
};
use fuzzylight_sim_world::{
    PhaseTiming, SignalConfig, SignalSideConfig, SignalSides, World, WorldOptions,
};

/// The schema shipped in docs/.
fn validator() -> jsonschema::Validator {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/spat.schema.json");
    let text = std::fs::read_to_string(path).unwrap();
    let schema: serde_json::Value = serde_json::from_str(&text).unwrap();
    jsonschema::draft202012::new(&schema).unwrap()
}

/// The absolute time (ms) a TimeMark of a message of time `now_ms` names: the first time at
/// or after `now_ms` (rounded down to the tenth) with that mark.
fn resolve(now_ms: i64, mark: u16) -> i64 {
    let now = now_ms - now_ms.rem_euclid(100);
    let hour = now - now.rem_euclid(3_600_000);
    let t = hour + i64::from(mark) * 100;
    if t < now { t + 3_600_000 } else { t }
}

/// A deterministic controller: at each due step a phase of the signal's greens (its current
/// one a third of the time: an extension) and the next decision 3–27 steps on.
struct Pseudo(u64);

impl Pseudo {
    fn next(&mut self) -> u64 {
        self.0 = self
            .0
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        self.0 >> 33
    }

    fn ack(&mut self, w: &World, i: usize, s: u64) -> ControllerAck {
        let greens = w.signals()[i].plan.greens();
        let current = w.signal_state(i).current_green;
        let phase = if self.next().is_multiple_of(3) {
            current
        } else {
            greens[(self.next() % greens.len() as u64) as usize]
        };
        let id = IntersectionId(i as u32);
        ControllerAck {
            intersection: id,
            step: s,
            request: Some(PhaseRequest {
                header: Header {
                    intersection: id,
                    seq: s,
                    sim_time: Seconds(s as f64),
                    epoch: 0,
                },
                phase: PhaseIndex(phase as u8),
                green: None,
            }),
            command: None,
            next_due: s + 3 + self.next() % 25,
            fallback: false,
            fallbacks: 0,
            fallback_decisions: 0,
            rejected: 0,
        }
    }
}

/// One group's state in one message: (state, min, max, likely), as absolute ms (None: 36001).
type Seen = (MovementPhaseState, Option<i64>, Option<i64>, Option<i64>);

#[test]
fn spat_validates_against_the_schema_and_announces_when_each_state_really_changes() {
    // Minimum and maximum greens; phase 2 with no red clearance, phase 3 with no yellow.
    let mut signal = SignalConfig {
        min_green_steps: Some(6),
        max_green_steps: Some(40),
        ..SignalConfig::default()
    };
    signal.phases.insert(
        2,
        PhaseTiming {
            min_green_steps: Some(4),
            max_green_steps: Some(20),
            yellow_steps: 4,
            red_clearance_steps: 0,
        },
    );
    signal.phases.insert(
        3,
        PhaseTiming {
            min_green_steps: None,
            max_green_steps: None,
            yellow_steps: 0,
            red_clearance_steps: 2,
        },
    );
    let (roadnet, flow) = fuzzylight_sim_world::scenario::city1_default();
    let opts = WorldOptions {
        signal,
        ..WorldOptions::default()
    };
    let mut w = World::from_json(&roadnet, "r", &flow, "f", opts).unwrap();
    let n = w.signals().len();
    let mut sides = SignalSides::new(&w, SignalSideConfig::default(), &[]);
    // 10:55: the run passes 11:00, where TimeMarks wrap to 0.
    let start = parse_timestamp("2026-07-01T10:55:00").unwrap();
    let mut feed = SpatFeed::new(
        &w,
        SpatConfig {
            start_ms: start,
            ..SpatConfig::default()
        },
    );
    let validator = validator();
    let mut pseudo = Pseudo(7);
    let steps = 900u64;
    let ms = |s: u64| start + s as i64 * 1000;
    // Per signal and group, per step: what the messages said and what the world showed.
    let mut said: Vec<BTreeMap<u8, Vec<Seen>>> = vec![BTreeMap::new(); n];
    let mut shown: Vec<BTreeMap<u8, Vec<MovementPhaseState>>> = vec![BTreeMap::new(); n];
    // The world's own timeline: per signal, the green last shown and when its clearance began.
    let mut last_green = vec![None::<usize>; n];
    let mut clearing_since = vec![None::<u64>; n];
    let mut wraps = 0;
    let mut missed = false;
    for s in 0..steps {
        sides.begin_step(s);
        for i in sides.due(s) {
            if i == 1 && s >= 300 && !missed {
                // Signal 1's controller misses its deadline: its own plan until step 500.
                sides.missed(i, s);
                missed = true;
            } else {
                let ack = pseudo.ack(&w, i, s);
                sides.answer(&mut w, i, &ack);
            }
        }
        if s == 500 {
            sides.late_answer(1, s, true);
        }
        sides.run_local_plans(&mut w);
        w.step();
        for i in 0..n {
            let m = feed.message(&w, &sides, i).unwrap();
            let json = serde_json::to_value(&m).unwrap();
            if let Err(e) = validator.validate(&json) {
                panic!("step {s}, signal {i}: {e}\n{json}");
            }
            let back: Spat = serde_json::from_value(json).unwrap();
            assert_eq!(back, m);
            let x = &m.intersections[0];
            assert_eq!(x.id.id as usize, i);
            assert_eq!(
                (m.time_stamp, x.moy),
                (
                    x.moy,
                    ((ms(s) - parse_timestamp("2026-01-01T00:00:00").unwrap()) / 60_000) as u32
                )
            );
            assert_eq!(i64::from(x.time_stamp), ms(s).rem_euclid(60_000));
            assert_eq!(x.status, if sides.local_plan(i) { "0400" } else { "0200" });
            // What the world shows, by its own timeline.
            let layout = &w.signals()[i];
            let plan = &layout.plan;
            let phase = w.signal_phase(i);
            if plan.is_clearance(phase) {
                clearing_since[i].get_or_insert(s);
            } else {
                clearing_since[i] = None;
                last_green[i] = Some(phase);
            }
            for st in &x.states {
                let e = st.state_time_speed[0];
                let number = u32::from(st.signal_group);
                let p = plan.all_greens()[number as usize - 1];
                let truth = if phase == p {
                    MovementPhaseState::ProtectedMovementAllowed
                } else if let (Some(c), Some(g)) = (clearing_since[i], last_green[i])
                    && g == p
                {
                    let t = w.signal_config().timing(Some(number));
                    if t.red_clearance_steps == 0 || s < c + u64::from(t.yellow_steps) {
                        MovementPhaseState::ProtectedClearance
                    } else {
                        MovementPhaseState::StopAndRemain
                    }
                } else {
                    MovementPhaseState::StopAndRemain
                };
                let known = |mark: u16| {
                    (mark != TIME_MARK_UNKNOWN).then(|| {
                        let t = resolve(ms(s), mark);
                        assert_eq!(time_mark(t), mark);
                        t
                    })
                };
                if e.timing.likely_time < time_mark(ms(s)) {
                    wraps += 1;
                }
                said[i].entry(st.signal_group).or_default().push((
                    e.event_state,
                    known(e.timing.min_end_time),
                    known(e.timing.max_end_time),
                    known(e.timing.likely_time),
                ));
                shown[i].entry(st.signal_group).or_default().push(truth);
            }
        }
    }
    assert!(wraps > 0, "no announcement across the hour");
    let mut checked = BTreeMap::<MovementPhaseState, usize>::new();
    let (mut revised, mut exact_greens) = (0, 0);
    for i in 0..n {
        for (group, seen) in &said[i] {
            let truth = &shown[i][group];
            for (s, (got, want)) in seen.iter().zip(truth).enumerate() {
                assert_eq!(got.0, *want, "signal {i} group {group} step {s}");
            }
            // Each state's run [b, e) that ends within the episode.
            let mut b = 0;
            while b < truth.len() {
                let e = (b..truth.len())
                    .find(|&k| truth[k] != truth[b])
                    .unwrap_or(truth.len());
                if e == truth.len() {
                    break;
                }
                let end = ms(e as u64);
                let state = truth[b];
                for k in b..e {
                    let (_, min, max, likely) = seen[k];
                    let at = format!("signal {i} group {group} {state:?} [{b}, {e}) at {k}");
                    assert!(
                        min.is_some_and(|m| m <= end),
                        "{at}: min {min:?} after {end}"
                    );
                    assert!(
                        max.is_none_or(|m| m >= end),
                        "{at}: max {max:?} before {end}"
                    );
                    if state != MovementPhaseState::StopAndRemain {
                        assert!(likely.is_some(), "{at}: no likely end");
                    }
                    let Some(l) = likely else { continue };
                    // The next message of the run that announces another time, if any.
                    match (k + 1..e).find(|&j| seen[j].3 != likely) {
                        None => assert_eq!(l, end, "{at}: announced {l}, changed at {end}"),
                        Some(j) => {
                            assert_ne!(
                                state,
                                MovementPhaseState::ProtectedClearance,
                                "{at}: a clearance's end is fixed"
                            );
                            assert!(
                                ms(j as u64) <= l,
                                "{at}: announced {l}, still {state:?} at {} unrevised",
                                ms(j as u64)
                            );
                            revised += 1;
                        }
                    }
                }
                if state == MovementPhaseState::ProtectedMovementAllowed
                    && seen[b..e].iter().all(|x| x.3 == Some(end))
                {
                    exact_greens += 1;
                }
                *checked.entry(state).or_default() += 1;
                b = e;
            }
        }
    }
    eprintln!(
        "intervals checked {checked:?}, revisions {revised}, greens announced right from their start {exact_greens}"
    );
    assert!(
        checked[&MovementPhaseState::ProtectedMovementAllowed] >= 40,
        "{checked:?}"
    );
    assert!(
        checked[&MovementPhaseState::ProtectedClearance] >= 40,
        "{checked:?}"
    );
    assert!(
        checked[&MovementPhaseState::StopAndRemain] >= 40,
        "{checked:?}"
    );
    assert!(revised > 0 && exact_greens > 0, "{revised} {exact_greens}");
}
