//! Every signal's SAE J2735 SPaT (Signal Phase and Timing), derived from the world and the
//! signal side after each step. IO-free: it turns what a signal shows and what its side knows
//! of its next change into [`Spat`] messages (serde types with J2735's field names, as JSON);
//! the world node publishes them on `…/i/<id>/spat`, `fuzzylight bench --spat` writes them.
//! `docs/SPAT.md` is the reference for operators, `docs/spat.schema.json` the JSON Schema.
//!
//! Per signal, one message per step, describing the step the world just made:
//!
//! - one intersection, `id.id` = the signal index, `name` = the roadnet's intersection id;
//! - one movement state per green phase, `signalGroup` = its phase number, the same number
//!   as the hi-res event log's ([`crate::SignalPlan::phase_number`], `docs/EVENT_LOG.md`);
//! - `eventState`: the green shown is `protected-Movement-Allowed`; the green a clearance
//!   leaves is `protected-clearance` for the phase's yellow change, from the clearance's start
//!   (as the event log's 8 → 9), then `stop-And-Remain`; every other phase
//!   `stop-And-Remain`;
//! - `timing` as TimeMarks (tenths of a second within the UTC hour, [`time_mark`]; 36001 =
//!   unknown) of the step at which the state ends: `minEndTime` the earliest the signal's
//!   state machine allows (its minimum green, its clearance), `maxEndTime` the latest it
//!   guarantees (a clearance's end, a green's maximum green), `likelyTime` the end as the
//!   signal side knows it: a clearance's fixed end; a green's end at its controller's next
//!   decision (lockstep: the step it is next due), at the signal's own fixed plan's next
//!   change, at a pending request's end of minimum green or at its maximum green, whichever is
//!   first; the red of the green that follows, that end plus the clearance. Where the next
//!   decision may keep the state (a controller that extends its green), a later message
//!   announces the new `likelyTime` from the step of that decision on.
//!
//! Step `s` of an `interval`-second world is at `start + s · interval` (the event log's time
//! base: [`SpatConfig::start_ms`]); `moy` and `timeStamp` are that time's minute of the year
//! and millisecond of the minute.

use fuzzylight_proto::TimeMode;
use serde::{Deserialize, Serialize};

use crate::fixed_plan::FixedPlan;
use crate::{SignalSides, World};

/// TimeMark: unknown.
pub const TIME_MARK_UNKNOWN: u16 = 36_001;

/// Milliseconds of an hour.
const HOUR_MS: i64 = 3_600_000;

/// J2735's `SPAT` (one intersection per message).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase", deny_unknown_fields)]
pub struct Spat {
    /// MinuteOfTheYear of the message (the same as the intersection's `moy`).
    pub time_stamp: u32,
    /// The signal's state.
    pub intersections: Vec<IntersectionState>,
}

/// J2735's `IntersectionState`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase", deny_unknown_fields)]
pub struct IntersectionState {
    /// DescriptiveName: the roadnet's intersection id (left out unless 1–63 printable ASCII
    /// characters).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// IntersectionReferenceID.
    pub id: IntersectionReferenceId,
    /// MsgCount (0–127): one up, modulo 128, whenever a state, a `maxEndTime`, a
    /// `likelyTime` or `status` differs from the signal's previous message.
    pub revision: u8,
    /// IntersectionStatusObject, a 16-bit BIT STRING as four hex digits (JER): bit 5
    /// `fixedTimeOperation` (the signal runs its own fixed plan) or bit 6
    /// `trafficDependentOperation` (its controller decides).
    pub status: String,
    /// MinuteOfTheYear (UTC) of the step.
    pub moy: u32,
    /// DSecond: milliseconds within that minute.
    pub time_stamp: u16,
    /// One per signal group.
    pub states: Vec<MovementState>,
}

/// J2735's `IntersectionReferenceID` (no `region`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IntersectionReferenceId {
    /// IntersectionID: the signal index (the protocol's intersection id).
    pub id: u16,
}

/// J2735's `MovementState`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase", deny_unknown_fields)]
pub struct MovementState {
    /// SignalGroupID: the phase number (the event log's).
    pub signal_group: u8,
    /// MovementEventList: the current state only.
    #[serde(rename = "state-time-speed")]
    pub state_time_speed: Vec<MovementEvent>,
}

/// J2735's `MovementEvent`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase", deny_unknown_fields)]
pub struct MovementEvent {
    /// MovementPhaseState.
    pub event_state: MovementPhaseState,
    /// TimeChangeDetails.
    pub timing: TimeChangeDetails,
}

/// J2735's `TimeChangeDetails`: TimeMarks of the state's end (36001: unknown).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase", deny_unknown_fields)]
pub struct TimeChangeDetails {
    /// The earliest the state can end.
    pub min_end_time: u16,
    /// The latest the state ends.
    pub max_end_time: u16,
    /// When the state ends, as the signal side knows it.
    pub likely_time: u16,
}

/// J2735's `MovementPhaseState`, with its names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum MovementPhaseState {
    /// 0.
    #[serde(rename = "unavailable")]
    Unavailable,
    /// 1.
    #[serde(rename = "dark")]
    Dark,
    /// 2: flashing red.
    #[serde(rename = "stop-Then-Proceed")]
    StopThenProceed,
    /// 3: red.
    #[serde(rename = "stop-And-Remain")]
    StopAndRemain,
    /// 4.
    #[serde(rename = "pre-Movement")]
    PreMovement,
    /// 5: permissive green.
    #[serde(rename = "permissive-Movement-Allowed")]
    PermissiveMovementAllowed,
    /// 6: protected green.
    #[serde(rename = "protected-Movement-Allowed")]
    ProtectedMovementAllowed,
    /// 7: permissive yellow.
    #[serde(rename = "permissive-clearance")]
    PermissiveClearance,
    /// 8: protected yellow.
    #[serde(rename = "protected-clearance")]
    ProtectedClearance,
    /// 9: flashing yellow.
    #[serde(rename = "caution-Conflicting-Traffic")]
    CautionConflictingTraffic,
}

impl MovementPhaseState {
    /// J2735's number of the state.
    pub fn code(self) -> u8 {
        self as u8
    }
}

/// IntersectionStatusObject's bit `fixedTimeOperation`.
pub const STATUS_FIXED_TIME: u8 = 5;
/// IntersectionStatusObject's bit `trafficDependentOperation`.
pub const STATUS_TRAFFIC_DEPENDENT: u8 = 6;

/// A 16-bit J2735 BIT STRING with bits `bits` set (bit 0 first, the most significant bit of
/// the first octet), as JER writes it: four upper-case hex digits.
pub fn bit_string16(bits: &[u8]) -> String {
    let v = bits
        .iter()
        .filter(|&&b| b < 16)
        .fold(0u16, |v, &b| v | (0x8000 >> b));
    format!("{v:04X}")
}

/// TimeMark of `ms` (milliseconds since the Unix epoch, UTC): tenths of a second since the
/// start of its UTC hour, rounded down (0–35999).
pub fn time_mark(ms: i64) -> u16 {
    (ms.rem_euclid(HOUR_MS) / 100) as u16
}

/// The TimeMark of `at_ms` in a message of time `now_ms`: a TimeMark names a time in the
/// current or the next hour, so one an hour or more ahead (or before `now_ms`) is unknown.
pub fn time_mark_at(now_ms: i64, at_ms: i64) -> u16 {
    let now = now_ms - now_ms.rem_euclid(100);
    if at_ms < now || at_ms - now >= HOUR_MS {
        TIME_MARK_UNKNOWN
    } else {
        time_mark(at_ms)
    }
}

/// MinuteOfTheYear of `ms` (UTC): minutes since the start of its year (0–527039).
pub fn minute_of_year(ms: i64) -> u32 {
    let days = ms.div_euclid(86_400_000);
    let (y, _, _) = crate::event_log::civil_from_days(days);
    let day_of_year = days - crate::event_log::days_from_civil(y, 1, 1);
    let minute_of_day = ms.rem_euclid(86_400_000) / 60_000;
    (day_of_year * 1440 + minute_of_day) as u32
}

/// DSecond of `ms`: milliseconds within its minute (0–59999).
pub fn dsecond(ms: i64) -> u16 {
    ms.rem_euclid(60_000) as u16
}

/// How the messages are timed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpatConfig {
    /// The time of step 0, milliseconds since the Unix epoch (UTC): the event log's start
    /// ([`crate::event_log::EventLogConfig::start_ms`]).
    pub start_ms: i64,
    /// Lockstep: a controller's next due step is the likely end of its green. Real time: a
    /// controller may command at any moment, so a green it holds has no likely end.
    pub mode: TimeMode,
}

impl Default for SpatConfig {
    fn default() -> Self {
        Self {
            start_ms: crate::event_log::DEFAULT_START_MS,
            mode: TimeMode::Lockstep,
        }
    }
}

/// Who decides a signal's next change, as far as its side knows.
#[derive(Debug, Clone, Copy)]
pub enum Decider<'a> {
    /// Its controller; in lockstep the step at which it next decides.
    Controller {
        /// The step of its next decision (`None`: real time, any moment).
        next_due: Option<u64>,
    },
    /// The signal's own fixed plan.
    OwnPlan(&'a FixedPlan),
}

impl<'a> Decider<'a> {
    /// Signal `i`'s decider as `sides` holds it, in `mode`.
    pub fn of(sides: &'a SignalSides, i: usize, mode: TimeMode) -> Option<Self> {
        let plan = sides.fixed_plan(i)?;
        if sides.local_plan(i) {
            return Some(Self::OwnPlan(plan));
        }
        let next_due = match mode {
            TimeMode::Lockstep => sides.next_due(i),
            TimeMode::Realtime => None,
        };
        Some(Self::Controller { next_due })
    }
}

/// When one signal group's state ends, as steps (`None`: unknown).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Ends {
    /// The earliest.
    pub min: Option<u64>,
    /// The latest.
    pub max: Option<u64>,
    /// As the signal side knows it.
    pub likely: Option<u64>,
}

/// One signal group's state during a step, with its end.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GroupState {
    /// The phase number.
    pub number: u32,
    /// The roadnet phase.
    pub phase: usize,
    /// Its state.
    pub state: MovementPhaseState,
    /// When it ends.
    pub ends: Ends,
}

/// Every signal group of signal `i` during the step `world` just made (`None` before the
/// first step or for no such signal), its ends in steps.
pub fn group_states(world: &World, i: usize, decider: Decider<'_>) -> Option<Vec<GroupState>> {
    let s = world.step_count().checked_sub(1)?;
    let layout = world.signals().get(i)?;
    let plan = &layout.plan;
    let next = s + 1;
    let st = world.signal_state(i);
    let cfg = world.signal_config();
    let g = st.current_green;
    let t = plan.timing(g, cfg);
    let began = next.saturating_sub(u64::from(st.elapsed_steps));
    let clear = u64::from(plan.clearance_steps_after(g, cfg));
    let unknown = Ends {
        min: None,
        max: None,
        likely: None,
    };
    let groups = plan
        .all_greens()
        .iter()
        .filter_map(|&p| Some((plan.phase_number(p)?, p)));
    if !world.signal_machine_on(i) {
        // Set from outside: what it shows, nothing of when it changes.
        let shown = world.signal_phase(i);
        return Some(
            groups
                .map(|(number, phase)| GroupState {
                    number,
                    phase,
                    state: if phase == shown {
                        MovementPhaseState::ProtectedMovementAllowed
                    } else {
                        MovementPhaseState::StopAndRemain
                    },
                    ends: unknown,
                })
                .collect(),
        );
    }
    let red = MovementPhaseState::StopAndRemain;
    if st.in_clearance {
        let end = began + clear;
        let yellow_end = if t.red_clearance_steps > 0 {
            began + u64::from(t.yellow_steps)
        } else {
            end
        };
        return Some(
            groups
                .map(|(number, phase)| {
                    let (state, ends) = if phase == g && s < yellow_end {
                        let at = Some(yellow_end);
                        let ends = Ends {
                            min: at,
                            max: at,
                            likely: at,
                        };
                        (MovementPhaseState::ProtectedClearance, ends)
                    } else {
                        let likely = (phase == st.requested).then_some(end);
                        let ends = Ends {
                            min: Some(end),
                            max: None,
                            likely,
                        };
                        (red, ends)
                    };
                    GroupState {
                        number,
                        phase,
                        state,
                        ends,
                    }
                })
                .collect(),
        );
    }
    // A green: the earliest any request ends it.
    let earliest = next.max(began + u64::from(t.min_green_steps.unwrap_or(0)));
    let max_out = t
        .max_green_steps
        .filter(|_| plan.greens().len() > 1)
        .map(|m| earliest.max(began + u64::from(m)));
    // Its end by the machine alone, the request standing as it is, and the green after it.
    let by_rule = if st.requested != g {
        Some((earliest, Some(st.requested)))
    } else {
        max_out.map(|k| (k, Some(plan.next_green(g))))
    };
    // The next decision that may end it (decided before the machine's step at that time).
    let by_decision = match decider {
        Decider::Controller { next_due } => next_due.map(|d| (d.max(earliest), None)),
        Decider::OwnPlan(fixed) => {
            let after = fixed.next_after(g);
            (after != g).then(|| {
                let d = next.max(began + u64::from(fixed.green_steps()));
                (d.max(earliest), Some(after))
            })
        }
    };
    let (end, then) = match (by_rule, by_decision) {
        (Some(r), Some(d)) if d.0 <= r.0 => (Some(d.0), d.1),
        (Some(r), _) => (Some(r.0), r.1),
        (None, Some(d)) => (Some(d.0), d.1),
        (None, None) => (None, None),
    };
    Some(
        groups
            .map(|(number, phase)| {
                let (state, ends) = if phase == g {
                    let ends = Ends {
                        min: Some(earliest),
                        max: max_out,
                        likely: end,
                    };
                    (MovementPhaseState::ProtectedMovementAllowed, ends)
                } else {
                    let likely = end.filter(|_| then == Some(phase)).map(|e| e + clear);
                    let ends = Ends {
                        min: Some(earliest + clear),
                        max: None,
                        likely,
                    };
                    (red, ends)
                };
                GroupState {
                    number,
                    phase,
                    state,
                    ends,
                }
            })
            .collect(),
    )
}

/// A signal group's state, maxEndTime and likelyTime in a message (what makes its revision).
type GroupContent = (u8, MovementPhaseState, u16, u16);

/// What the feed remembers of a signal's last message.
#[derive(Debug, Clone, Default)]
struct Last {
    revision: u8,
    /// Status, and per group its state, maxEndTime and likelyTime.
    content: Option<(String, Vec<GroupContent>)>,
}

/// The SPaT of every signal of a world, step by step.
#[derive(Debug, Clone)]
pub struct SpatFeed {
    config: SpatConfig,
    interval: f64,
    last: Vec<Last>,
}

impl SpatFeed {
    /// A feed of `world`'s signals.
    pub fn new(world: &World, config: SpatConfig) -> Self {
        Self {
            config,
            interval: world.interval(),
            last: vec![Last::default(); world.signals().len()],
        }
    }

    /// The configuration.
    pub fn config(&self) -> &SpatConfig {
        &self.config
    }

    /// Sets the time of step 0 (real time: the wall clock).
    pub fn set_start_ms(&mut self, start_ms: i64) {
        self.config.start_ms = start_ms;
    }

    /// The time of step `step`, milliseconds since the Unix epoch.
    pub fn step_ms(&self, step: u64) -> i64 {
        self.config.start_ms + (step as f64 * self.interval * 1000.0).round() as i64
    }

    /// Signal `i`'s SPaT for the step `world` just made; `None` before the first step, for a
    /// signal `sides` does not hold (the roadnet's own plan), or an index J2735 cannot carry.
    pub fn message(&mut self, world: &World, sides: &SignalSides, i: usize) -> Option<Spat> {
        let decider = Decider::of(sides, i, self.config.mode)?;
        let id = u16::try_from(i).ok()?;
        let groups = group_states(world, i, decider)?;
        let s = world.step_count().checked_sub(1)?;
        let now = self.step_ms(s);
        let mark = |step: Option<u64>| {
            step.map_or(TIME_MARK_UNKNOWN, |k| time_mark_at(now, self.step_ms(k)))
        };
        let states: Vec<MovementState> = groups
            .iter()
            .filter_map(|g| {
                Some(MovementState {
                    signal_group: u8::try_from(g.number).ok()?,
                    state_time_speed: vec![MovementEvent {
                        event_state: g.state,
                        timing: TimeChangeDetails {
                            min_end_time: mark(g.ends.min),
                            max_end_time: mark(g.ends.max),
                            likely_time: mark(g.ends.likely),
                        },
                    }],
                })
            })
            .collect();
        let status = bit_string16(&[if sides.local_plan(i) {
            STATUS_FIXED_TIME
        } else {
            STATUS_TRAFFIC_DEPENDENT
        }]);
        let content = (
            status.clone(),
            states
                .iter()
                .flat_map(|m| {
                    m.state_time_speed.iter().map(|e| {
                        (
                            m.signal_group,
                            e.event_state,
                            e.timing.max_end_time,
                            e.timing.likely_time,
                        )
                    })
                })
                .collect(),
        );
        let last = self.last.get_mut(i)?;
        if last.content.as_ref().is_some_and(|c| *c != content) {
            last.revision = (last.revision + 1) % 128;
        }
        last.content = Some(content);
        let name = &world.signals()[i].id;
        let printable = |c: char| c.is_ascii() && !c.is_ascii_control();
        let name = (!name.is_empty() && name.len() <= 63 && name.chars().all(printable))
            .then(|| name.clone());
        let moy = minute_of_year(now);
        Some(Spat {
            time_stamp: moy,
            intersections: vec![IntersectionState {
                name,
                id: IntersectionReferenceId { id },
                revision: last.revision,
                status,
                moy,
                time_stamp: dsecond(now),
                states,
            }],
        })
    }

    /// Every signal's SPaT for the step `world` just made, in signal order.
    pub fn messages(&mut self, world: &World, sides: &SignalSides) -> Vec<Spat> {
        (0..world.signals().len())
            .filter_map(|i| self.message(world, sides, i))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::event_log::{DEFAULT_START_MS, parse_timestamp};
    use crate::{SignalSideConfig, WorldOptions};

    #[test]
    fn time_marks_minutes_of_the_year_and_dseconds() {
        let t = |s: &str| parse_timestamp(s).unwrap();
        assert_eq!(minute_of_year(DEFAULT_START_MS), 0);
        assert_eq!(time_mark(DEFAULT_START_MS), 0);
        assert_eq!(dsecond(DEFAULT_START_MS), 0);
        let x = t("2026-03-01T12:34:56.789");
        // 31 + 28 days before March in 2026, then 12 h 34 min.
        assert_eq!(minute_of_year(x), 59 * 1440 + 12 * 60 + 34);
        assert_eq!(time_mark(x), (34 * 60 + 56) * 10 + 7);
        assert_eq!(dsecond(x), 56_789);
        // A leap year's last minute is 527039; the next is minute 0 of the next year.
        let last = t("2024-12-31T23:59:59.999");
        assert_eq!(minute_of_year(last), 527_039);
        assert_eq!(time_mark(last), 35_999);
        assert_eq!(minute_of_year(last + 1), 0);
        assert_eq!(time_mark(last + 1), 0);
        assert_eq!(minute_of_year(t("2025-12-31T23:59:00")), 525_599);
        // Before 1970 too.
        assert_eq!(minute_of_year(t("1969-12-31T23:59:00")), 525_599);
    }

    #[test]
    fn a_time_mark_names_the_current_or_the_next_hour_only() {
        let now = parse_timestamp("2026-01-01T10:50:00").unwrap();
        assert_eq!(time_mark_at(now, now), 30_000);
        // Ten minutes on: 11:00:00 is mark 0 of the next hour.
        assert_eq!(time_mark_at(now, now + 600_000), 0);
        assert_eq!(time_mark_at(now, now + HOUR_MS - 100), 29_999);
        assert_eq!(time_mark_at(now, now + HOUR_MS), TIME_MARK_UNKNOWN);
        assert_eq!(time_mark_at(now, now - 100), TIME_MARK_UNKNOWN);
    }

    #[test]
    fn the_status_bits_are_jer_hex_with_bit_0_first() {
        assert_eq!(bit_string16(&[]), "0000");
        assert_eq!(bit_string16(&[STATUS_FIXED_TIME]), "0400");
        assert_eq!(bit_string16(&[STATUS_TRAFFIC_DEPENDENT]), "0200");
        assert_eq!(bit_string16(&[0, 15, 99]), "8001");
    }

    #[test]
    fn the_json_has_j2735s_field_and_state_names() {
        let event = MovementEvent {
            event_state: MovementPhaseState::StopAndRemain,
            timing: TimeChangeDetails {
                min_end_time: 1,
                max_end_time: TIME_MARK_UNKNOWN,
                likely_time: 2,
            },
        };
        let json = serde_json::to_string(&MovementState {
            signal_group: 3,
            state_time_speed: vec![event],
        })
        .unwrap();
        assert_eq!(
            json,
            r#"{"signalGroup":3,"state-time-speed":[{"eventState":"stop-And-Remain","timing":{"minEndTime":1,"maxEndTime":36001,"likelyTime":2}}]}"#
        );
        for (state, name, code) in [
            (
                MovementPhaseState::ProtectedMovementAllowed,
                "protected-Movement-Allowed",
                6,
            ),
            (
                MovementPhaseState::ProtectedClearance,
                "protected-clearance",
                8,
            ),
            (MovementPhaseState::StopAndRemain, "stop-And-Remain", 3),
            (
                MovementPhaseState::CautionConflictingTraffic,
                "caution-Conflicting-Traffic",
                9,
            ),
        ] {
            assert_eq!(serde_json::to_value(state).unwrap(), name);
            assert_eq!(state.code(), code);
        }
    }

    fn world(signal: crate::SignalConfig) -> World {
        let (roadnet, flow) = crate::scenario::city1_default();
        let opts = WorldOptions {
            signal,
            ..WorldOptions::default()
        };
        World::from_json(&roadnet, "r", &flow, "f", opts).unwrap()
    }

    fn ack(
        step: u64,
        phase: Option<u8>,
        next_due: u64,
    ) -> fuzzylight_proto::lockstep::ControllerAck {
        use fuzzylight_proto::{Header, IntersectionId, PhaseIndex, PhaseRequest, Seconds};
        fuzzylight_proto::lockstep::ControllerAck {
            intersection: IntersectionId(0),
            step,
            request: phase.map(|p| PhaseRequest {
                header: Header {
                    intersection: IntersectionId(0),
                    seq: step,
                    sim_time: Seconds(step as f64),
                    epoch: 0,
                },
                phase: PhaseIndex(p),
                green: None,
            }),
            command: None,
            next_due,
            fallback: false,
            fallbacks: 0,
            fallback_decisions: 0,
            rejected: 0,
        }
    }

    /// (state, min, max, likely) of signal 0's group `number` in `m`.
    fn group(m: &Spat, number: u8) -> (MovementPhaseState, u16, u16, u16) {
        let s = m.intersections[0]
            .states
            .iter()
            .find(|s| s.signal_group == number)
            .unwrap();
        let e = s.state_time_speed[0];
        (
            e.event_state,
            e.timing.min_end_time,
            e.timing.max_end_time,
            e.timing.likely_time,
        )
    }

    #[test]
    fn a_change_at_the_controllers_due_step_is_announced_with_its_clearance() {
        use MovementPhaseState::*;
        const U: u16 = TIME_MARK_UNKNOWN;
        let mut w = world(crate::SignalConfig::default());
        let mut sides = SignalSides::new(&w, SignalSideConfig::default(), &[]);
        let mut feed = SpatFeed::new(&w, SpatConfig::default());
        let mut msgs = Vec::new();
        for s in 0..30u64 {
            if s == 0 {
                // Keep phase 1, decide again at step 20.
                sides.answer(&mut w, 0, &ack(0, Some(1), 20));
            }
            if s == 20 {
                sides.answer(&mut w, 0, &ack(20, Some(3), 40));
            }
            w.step();
            msgs.push(feed.message(&w, &sides, 0).unwrap());
        }
        // Step 0: phase 1 green until its controller's decision at 20 s (mark 200); no
        // minimum or maximum green; the others red, the earliest at 20 + 5 s of clearance.
        assert_eq!(group(&msgs[0], 1), (ProtectedMovementAllowed, 10, U, 200));
        assert_eq!(group(&msgs[0], 3), (StopAndRemain, 60, U, U));
        assert_eq!(group(&msgs[19], 1), (ProtectedMovementAllowed, 200, U, 200));
        // Step 20: the clearance: 3 s of yellow for phase 1, phase 3 green at 25 s.
        assert_eq!(group(&msgs[20], 1), (ProtectedClearance, 230, 230, 230));
        assert_eq!(group(&msgs[20], 3), (StopAndRemain, 250, U, 250));
        assert_eq!(group(&msgs[20], 2), (StopAndRemain, 250, U, U));
        assert_eq!(group(&msgs[23], 1), (StopAndRemain, 250, U, U));
        assert_eq!(group(&msgs[25], 3), (ProtectedMovementAllowed, 260, U, 400));
        let m = &msgs[25].intersections[0];
        assert_eq!((m.moy, m.time_stamp, m.id.id), (0, 25_000, 0));
        assert_eq!(m.name.as_deref(), Some("intersection_1_1"));
        assert_eq!(m.status, "0200");
        assert_eq!(m.states.len(), 8);
        // The content changed at 20, 23 and 25 only.
        let revisions: Vec<u8> = msgs.iter().map(|m| m.intersections[0].revision).collect();
        assert_eq!(revisions[19], revisions[0]);
        assert_eq!(revisions[20], revisions[0] + 1);
        assert_eq!(revisions[23], revisions[0] + 2);
        assert_eq!(revisions[29], revisions[0] + 3);
    }

    #[test]
    fn a_minimum_green_holds_a_request_and_a_maximum_green_bounds_it() {
        use MovementPhaseState::*;
        let signal = crate::SignalConfig {
            min_green_steps: Some(10),
            max_green_steps: Some(30),
            ..crate::SignalConfig::default()
        };
        let mut w = world(signal);
        let mut sides = SignalSides::new(&w, SignalSideConfig::default(), &[]);
        let mut feed = SpatFeed::new(&w, SpatConfig::default());
        // The controller asks for phase 2 at step 3, held until the minimum green at 10 s.
        sides.answer(&mut w, 0, &ack(0, None, 3));
        w.step();
        let m = feed.message(&w, &sides, 0).unwrap();
        assert_eq!(group(&m, 1), (ProtectedMovementAllowed, 100, 300, 100));
        for _ in 1..3 {
            w.step();
        }
        sides.answer(&mut w, 0, &ack(3, Some(2), 100));
        w.step();
        let m = feed.message(&w, &sides, 0).unwrap();
        assert_eq!(group(&m, 1), (ProtectedMovementAllowed, 100, 300, 100));
        // Phase 2 follows after the 5 s clearance.
        assert_eq!(group(&m, 2), (StopAndRemain, 150, TIME_MARK_UNKNOWN, 150));
        // Under its own plan (15 s greens) the signal's next change is the plan's.
        sides.missed(0, 4);
        assert_eq!(
            Decider::of(&sides, 0, TimeMode::Lockstep).map(|d| matches!(d, Decider::OwnPlan(_))),
            Some(true)
        );
        for _ in 4..20 {
            sides.run_local_plans(&mut w);
            w.step();
        }
        // Step 19: phase 2 green since 15 s, the plan's next change at 30 s, to phase 3.
        let m = feed.message(&w, &sides, 0).unwrap();
        assert_eq!(m.intersections[0].status, "0400");
        assert_eq!(group(&m, 2), (ProtectedMovementAllowed, 250, 450, 300));
        assert_eq!(group(&m, 3), (StopAndRemain, 300, TIME_MARK_UNKNOWN, 350));
        // Real time: a controller's green has no likely end but its maximum.
        let feed_rt = SpatConfig {
            mode: TimeMode::Realtime,
            ..SpatConfig::default()
        };
        sides.late_answer(0, 20, true);
        let m = SpatFeed::new(&w, feed_rt).message(&w, &sides, 0).unwrap();
        assert_eq!(group(&m, 2), (ProtectedMovementAllowed, 250, 450, 450));
    }
}
