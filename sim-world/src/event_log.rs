//! The high-resolution controller event log of every signal (the Indiana enumerations that
//! UDOT ATSPM and the `atspm` package read), derived from the world step by step. IO-free: it
//! turns what the signals show and what their side reports into [`EventRecord`]s and formats
//! them; the callers write the lines (`crate::files::EventLogWriter`). `docs/EVENT_LOG.md` is
//! the reference for operators.
//!
//! Per signal ([`World::signals`]; SignalID is the roadnet's intersection id):
//!
//! - phase numbers: a green's place among the roadnet's green phases, from 1
//!   ([`crate::SignalPlan::phase_number`]; on the benchmark, roadnet phase k is phase k);
//! - a green that ends: 5 (max out: its maximum green ended it) or 6 (force off: a request of
//!   the controller or of the signal's own plan ended it), then 7; 4 (gap out) never occurs,
//!   since the signal side has no actuated gap timer;
//! - the clearance after it: 8 at its start, 9 and 10 after the phase's yellow change, 11 when
//!   the next green begins (no 10/11 when the red clearance is 0); then 1 for the new green;
//! - detectors: channel k is the signal's k-th entering lane in layout order, from 1; its zone
//!   is the last `zone_m` metres before the stop line; 82 when a vehicle's front enters the
//!   zone of an empty channel, 81 when the last one leaves it, sampled at the end of each step;
//! - the project's own events, [`code::VENDOR_FIRST`]–[`code::VENDOR_LAST`] (the `atspm`
//!   package treats codes above 218 as vendor-specific).
//!
//! A step `s` of `interval` seconds starts at `start + s · interval`; the phase a signal shows
//! during step `s` was set at that time, so its events carry it.

use crate::signal::Termination;
use crate::signal_side::{PlanReason, Refusal, SignalEvent};
use crate::{IntersectionObservation, World};

/// The event codes.
pub mod code {
    /// Phase begin green (parameter: phase).
    pub const PHASE_BEGIN_GREEN: u16 = 1;
    /// Phase gap out (not emitted: no actuated gap timer).
    pub const GAP_OUT: u16 = 4;
    /// Phase max out: the phase's maximum green ended it.
    pub const MAX_OUT: u16 = 5;
    /// Phase force off: a request ended it.
    pub const FORCE_OFF: u16 = 6;
    /// Phase green termination.
    pub const GREEN_TERMINATION: u16 = 7;
    /// Phase begin yellow clearance.
    pub const YELLOW_BEGIN: u16 = 8;
    /// Phase end yellow clearance.
    pub const YELLOW_END: u16 = 9;
    /// Phase begin red clearance.
    pub const RED_CLEARANCE_BEGIN: u16 = 10;
    /// Phase end red clearance.
    pub const RED_CLEARANCE_END: u16 = 11;
    /// Detector off (parameter: channel).
    pub const DETECTOR_OFF: u16 = 81;
    /// Detector on (parameter: channel).
    pub const DETECTOR_ON: u16 = 82;
    /// First code of the project's own range.
    pub const VENDOR_FIRST: u16 = 240;
    /// The signal runs its own fixed plan (parameter: [`super::reason_code`]).
    pub const SIGNAL_OWN_PLAN: u16 = 240;
    /// The signal is back under its controller (parameter: [`super::reason_code`]).
    pub const SIGNAL_CONTROLLER_PLAN: u16 = 241;
    /// The controller reports it decides by its fixed plan (its sensor data stopped).
    pub const CONTROLLER_FALLBACK: u16 = 242;
    /// The controller reports it decides adaptively again.
    pub const CONTROLLER_ADAPTIVE: u16 = 243;
    /// The controller missed its lockstep deadline.
    pub const MISSED_DEADLINE: u16 = 244;
    /// The link to the controller is lost (its presence vanished).
    pub const LINK_LOST: u16 = 245;
    /// The link to the controller is back.
    pub const LINK_RESTORED: u16 = 246;
    /// A command was rejected (parameter: [`super::refusal_code`]).
    pub const COMMAND_REJECTED: u16 = 247;
    /// A request of the signal's own plan was refused by its state machine.
    pub const OWN_PLAN_REFUSED: u16 = 248;
    /// Last code of the project's own range.
    pub const VENDOR_LAST: u16 = 249;
}

/// The parameter of codes 240/241: why the signal changed hands.
pub fn reason_code(reason: PlanReason) -> u16 {
    match reason {
        PlanReason::MissedDeadline | PlanReason::AnswersAgain => 1,
        PlanReason::ControllerGone | PlanReason::ControllerBack => 2,
        PlanReason::ControllerSilent | PlanReason::SpeaksAgain => 3,
    }
}

/// The parameter of code 247: why a command was rejected.
pub fn refusal_code(refusal: Refusal) -> u16 {
    match refusal {
        Refusal::Unauthenticated => 1,
        Refusal::BadSeal => 2,
        Refusal::OtherIntersection => 3,
        Refusal::BySignal => 4,
    }
}

/// 2026-01-01T00:00:00 in milliseconds since the Unix epoch: the default start of simulated
/// time.
pub const DEFAULT_START_MS: i64 = 1_767_225_600_000;

/// How the log is derived.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EventLogConfig {
    /// The time of step 0, milliseconds since the Unix epoch (UTC).
    pub start_ms: i64,
    /// Length of each detector's stop-bar zone, metres.
    pub zone_m: f64,
}

impl Default for EventLogConfig {
    fn default() -> Self {
        Self {
            start_ms: DEFAULT_START_MS,
            zone_m: 10.0,
        }
    }
}

/// One line of the log.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EventRecord {
    /// The signal index ([`World::signals`]).
    pub signal: u32,
    /// Milliseconds since the log's start.
    pub time_ms: i64,
    /// Event code ([`code`]).
    pub code: u16,
    /// Event parameter.
    pub param: u16,
}

impl EventRecord {
    /// The order of records: time, signal, then the order a controller logs one instant in
    /// (the project's events, termination, clearance, the new green, detectors).
    fn key(&self) -> (i64, u32, u8, u16, u16) {
        let rank = match self.code {
            c if c >= code::VENDOR_FIRST => 0,
            code::GAP_OUT | code::MAX_OUT | code::FORCE_OFF => 1,
            code::GREEN_TERMINATION => 2,
            code::YELLOW_BEGIN => 3,
            code::YELLOW_END => 4,
            code::RED_CLEARANCE_BEGIN => 5,
            code::RED_CLEARANCE_END => 6,
            code::PHASE_BEGIN_GREEN => 7,
            _ => 8,
        };
        (self.time_ms, self.signal, rank, self.code, self.param)
    }
}

/// One signal's state as the log last saw it.
#[derive(Debug, Clone)]
struct SignalLog {
    id: String,
    /// The phase shown during the last step seen.
    shown: Option<usize>,
    /// The green last shown and, while its clearance runs, the step it began and whether the
    /// yellow has ended.
    clearing: Option<(usize, u64, bool)>,
    occupied: Vec<bool>,
}

/// The event log of every signal of a world.
#[derive(Debug, Clone)]
pub struct EventLog {
    config: EventLogConfig,
    interval: f64,
    signals: Vec<SignalLog>,
    pending: Vec<EventRecord>,
    obs: IntersectionObservation,
}

impl EventLog {
    /// A log of `world`'s signals from its current step on.
    pub fn new(world: &World, config: EventLogConfig) -> Self {
        let signals = world
            .signals()
            .iter()
            .map(|l| SignalLog {
                id: l.id.clone(),
                shown: None,
                clearing: None,
                occupied: vec![false; l.entering.len()],
            })
            .collect();
        Self {
            config,
            interval: world.interval(),
            signals,
            pending: Vec::new(),
            obs: IntersectionObservation::default(),
        }
    }

    /// The configuration.
    pub fn config(&self) -> &EventLogConfig {
        &self.config
    }

    /// Sets the time of step 0 (real time: the wall clock).
    pub fn set_start_ms(&mut self, start_ms: i64) {
        self.config.start_ms = start_ms;
    }

    /// Signal `i`'s SignalID (the roadnet's intersection id).
    pub fn signal_id(&self, i: u32) -> &str {
        self.signals.get(i as usize).map_or("", |s| s.id.as_str())
    }

    fn ms(&self, step: u64) -> i64 {
        (step as f64 * self.interval * 1000.0).round() as i64
    }

    fn push(&mut self, signal: usize, step: u64, code: u16, param: u16) {
        self.pending.push(EventRecord {
            signal: signal as u32,
            time_ms: self.ms(step),
            code,
            param,
        });
    }

    /// The signal side's events (any time before the step they name is observed).
    pub fn signal_events(&mut self, events: &[SignalEvent]) {
        for e in events {
            let (i, step, code, param) = match e {
                SignalEvent::ControllerMode {
                    intersection,
                    step,
                    fallback,
                } => {
                    let c = if *fallback {
                        code::CONTROLLER_FALLBACK
                    } else {
                        code::CONTROLLER_ADAPTIVE
                    };
                    (*intersection, *step, c, 0)
                }
                SignalEvent::SignalPlan {
                    intersection,
                    step,
                    local,
                    reason,
                } => {
                    let c = if *local {
                        code::SIGNAL_OWN_PLAN
                    } else {
                        code::SIGNAL_CONTROLLER_PLAN
                    };
                    (*intersection, *step, c, reason_code(*reason))
                }
                SignalEvent::Refused {
                    intersection,
                    step,
                    kind,
                    ..
                } => (
                    *intersection,
                    *step,
                    code::COMMAND_REJECTED,
                    refusal_code(*kind),
                ),
                SignalEvent::MissedDeadline { intersection, step } => {
                    (*intersection, *step, code::MISSED_DEADLINE, 0)
                }
                SignalEvent::PlanRefused {
                    intersection, step, ..
                } => (*intersection, *step, code::OWN_PLAN_REFUSED, 0),
                SignalEvent::Link {
                    intersection,
                    step,
                    up,
                } => {
                    let c = if *up {
                        code::LINK_RESTORED
                    } else {
                        code::LINK_LOST
                    };
                    (*intersection, *step, c, 0)
                }
            };
            if (i as usize) < self.signals.len() {
                self.push(i as usize, step, code, param);
            }
        }
    }

    /// Observes the step `world` just made: each signal's phase changes and its detectors.
    pub fn after_step(&mut self, world: &World) {
        let Some(s) = world.step_count().checked_sub(1) else {
            return;
        };
        let cfg = world.signal_config();
        for i in 0..self.signals.len() {
            let layout = &world.signals()[i];
            let plan = &layout.plan;
            let now = world.signal_phase(i);
            let number = |p: usize| plan.phase_number(p).unwrap_or(0) as u16;
            let before = self.signals[i].shown;
            if before != Some(now) {
                // A green that ends.
                if let Some(g) = before.filter(|&g| !plan.is_clearance(g)) {
                    let cause = if world.signal_machine_on(i)
                        && world.signal_termination(i) == Termination::MaxOut
                    {
                        code::MAX_OUT
                    } else {
                        code::FORCE_OFF
                    };
                    self.push(i, s, cause, number(g));
                    self.push(i, s, code::GREEN_TERMINATION, number(g));
                    if plan.is_clearance(now) {
                        self.push(i, s, code::YELLOW_BEGIN, number(g));
                        let t = plan.timing(g, cfg);
                        let no_yellow = t.yellow_steps == 0 && t.red_clearance_steps > 0;
                        if no_yellow {
                            self.push(i, s, code::YELLOW_END, number(g));
                            self.push(i, s, code::RED_CLEARANCE_BEGIN, number(g));
                        }
                        self.signals[i].clearing = Some((g, s, no_yellow));
                    }
                }
                if !plan.is_clearance(now) {
                    if let Some((g, _, yellow_over)) = self.signals[i].clearing.take() {
                        let code = if yellow_over {
                            code::RED_CLEARANCE_END
                        } else {
                            code::YELLOW_END
                        };
                        self.push(i, s, code, number(g));
                    }
                    self.push(i, s, code::PHASE_BEGIN_GREEN, number(now));
                }
                self.signals[i].shown = Some(now);
            }
            if let Some((g, began, false)) = self.signals[i].clearing {
                let t = plan.timing(g, cfg);
                if t.red_clearance_steps > 0 && s + 1 == began + u64::from(t.yellow_steps) {
                    // The yellow ends with this step: the red clearance begins at the next.
                    self.push(i, s + 1, code::YELLOW_END, number(g));
                    self.push(i, s + 1, code::RED_CLEARANCE_BEGIN, number(g));
                    self.signals[i].clearing = Some((g, began, true));
                }
            }
            // Detectors, as the step leaves them.
            world.observe(i, &mut self.obs);
            let zone = self.config.zone_m;
            let occupied: Vec<bool> = self
                .obs
                .entering
                .iter()
                .map(|lane| lane.vehicles.iter().any(|v| v.to_stop_line <= zone))
                .collect();
            for (k, on) in occupied.into_iter().enumerate() {
                if self.signals[i].occupied.get(k) != Some(&on) {
                    if let Some(o) = self.signals[i].occupied.get_mut(k) {
                        *o = on;
                    }
                    let c = if on {
                        code::DETECTOR_ON
                    } else {
                        code::DETECTOR_OFF
                    };
                    self.push(i, s + 1, c, k as u16 + 1);
                }
            }
        }
    }

    /// The records before the world's current time, in log order (the rest wait: something
    /// may still happen at that time).
    pub fn take_ready(&mut self, world: &World) -> Vec<EventRecord> {
        let now = self.ms(world.step_count());
        self.take_until(|t| t < now)
    }

    /// Every record up to the world's current time, in log order (the end of the log).
    pub fn finish(&mut self, world: &World) -> Vec<EventRecord> {
        let now = self.ms(world.step_count());
        let out = self.take_until(|t| t <= now);
        self.pending.clear();
        out
    }

    fn take_until(&mut self, ready: impl Fn(i64) -> bool) -> Vec<EventRecord> {
        self.pending.sort_by_key(EventRecord::key);
        let split = self.pending.partition_point(|r| ready(r.time_ms));
        let rest = self.pending.split_off(split);
        std::mem::replace(&mut self.pending, rest)
    }

    /// The CSV header (UDOT ATSPM's layout).
    pub const HEADER: &'static str = "SignalID,Timestamp,EventCode,EventParam\n";

    /// Appends `record`'s CSV line to `out`.
    pub fn write_line(&self, record: &EventRecord, out: &mut String) {
        use std::fmt::Write;
        csv_field(self.signal_id(record.signal), out);
        out.push(',');
        format_timestamp(self.config.start_ms + record.time_ms, out);
        let _ = writeln!(out, ",{},{}", record.code, record.param);
    }

    /// The phase mapping written beside the log (`FILE.phases.csv`): per signal and phase
    /// number, the roadnet phase and its timing in seconds.
    pub fn phases_csv(world: &World) -> String {
        use std::fmt::Write;
        let mut out = String::from(
            "SignalID,SignalIndex,Phase,RoadnetPhase,MinGreen_s,MaxGreen_s,YellowChange_s,RedClearance_s\n",
        );
        let cfg = world.signal_config();
        let secs = |steps: Option<u32>| {
            steps.map_or(String::new(), |s| {
                format!("{}", f64::from(s) * world.interval())
            })
        };
        for (i, l) in world.signals().iter().enumerate() {
            for &p in l.plan.all_greens() {
                let t = l.plan.timing(p, cfg);
                let mut id = String::new();
                csv_field(&l.id, &mut id);
                let _ = writeln!(
                    out,
                    "{id},{i},{},{p},{},{},{},{}",
                    l.plan.phase_number(p).unwrap_or(0),
                    secs(t.min_green_steps),
                    secs(t.max_green_steps),
                    f64::from(t.yellow_steps) * world.interval(),
                    f64::from(t.red_clearance_steps) * world.interval(),
                );
            }
        }
        out
    }

    /// The detector channels written beside the log (`FILE.detectors.csv`): per signal and
    /// channel, the entering lane and its stop-bar zone (metres from the lane's start).
    pub fn detectors_csv(&self, world: &World) -> String {
        use std::fmt::Write;
        let mut out = String::from("SignalID,Channel,Lane,ZoneStart_m,ZoneEnd_m\n");
        for l in world.signals() {
            let mut id = String::new();
            csv_field(&l.id, &mut id);
            for (k, lane) in l.entering.iter().enumerate() {
                let _ = writeln!(
                    out,
                    "{id},{},{},{},{}",
                    k + 1,
                    lane.lane_id,
                    (lane.length - self.config.zone_m).max(0.0),
                    lane.length
                );
            }
        }
        out
    }
}

/// `s` as one CSV field (quoted when it holds a comma, a quote or a line break).
fn csv_field(s: &str, out: &mut String) {
    if s.contains([',', '"', '\n', '\r']) {
        out.push('"');
        out.push_str(&s.replace('"', "\"\""));
        out.push('"');
    } else {
        out.push_str(s);
    }
}

/// Days since 1970-01-01 of a proleptic Gregorian date (H. Hinnant's `days_from_civil`).
pub(crate) fn days_from_civil(y: i64, m: i64, d: i64) -> i64 {
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let mp = (m + 9) % 12;
    let doy = (153 * mp + 2) / 5 + d - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

/// The date of a day since 1970-01-01 (`civil_from_days`).
pub(crate) fn civil_from_days(z: i64) -> (i64, i64, i64) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    (yoe + era * 400 + i64::from(m <= 2), m, d)
}

/// Appends `ms` (milliseconds since the Unix epoch, UTC) as `YYYY-MM-DDTHH:MM:SS.mmm`.
pub fn format_timestamp(ms: i64, out: &mut String) {
    use std::fmt::Write;
    let (days, rem) = (ms.div_euclid(86_400_000), ms.rem_euclid(86_400_000));
    let (y, m, d) = civil_from_days(days);
    let (h, rem) = (rem / 3_600_000, rem % 3_600_000);
    let (min, rem) = (rem / 60_000, rem % 60_000);
    let (sec, milli) = (rem / 1000, rem % 1000);
    let _ = write!(
        out,
        "{y:04}-{m:02}-{d:02}T{h:02}:{min:02}:{sec:02}.{milli:03}"
    );
}

/// Parses `YYYY-MM-DDTHH:MM:SS` with optional `.mmm` (UTC) into milliseconds since the Unix
/// epoch; the error says what is wrong.
pub fn parse_timestamp(s: &str) -> Result<i64, String> {
    let bad = || format!("{s:?} is not a time of the form 2026-01-01T00:00:00[.000]");
    let (date, time) = s.split_once('T').ok_or_else(bad)?;
    let num = |t: &str, lo: i64, hi: i64| -> Result<i64, String> {
        if t.is_empty() || !t.bytes().all(|b| b.is_ascii_digit()) {
            return Err(bad());
        }
        let v: i64 = t.parse().map_err(|_| bad())?;
        if (lo..=hi).contains(&v) {
            Ok(v)
        } else {
            Err(bad())
        }
    };
    let d: Vec<&str> = date.split('-').collect();
    let [y, mo, da] = d.as_slice() else {
        return Err(bad());
    };
    let (y, mo, da) = (num(y, 1, 9999)?, num(mo, 1, 12)?, num(da, 1, 31)?);
    let (hms, milli) = match time.split_once('.') {
        Some((hms, f)) if f.len() == 3 => (hms, num(f, 0, 999)?),
        Some(_) => return Err(bad()),
        None => (time, 0),
    };
    let t: Vec<&str> = hms.split(':').collect();
    let [h, mi, se] = t.as_slice() else {
        return Err(bad());
    };
    let (h, mi, se) = (num(h, 0, 23)?, num(mi, 0, 59)?, num(se, 0, 59)?);
    let days = days_from_civil(y, mo, da);
    if civil_from_days(days) != (y, mo, da) {
        return Err(format!("{s:?}: no such date"));
    }
    Ok(days * 86_400_000 + h * 3_600_000 + mi * 60_000 + se * 1000 + milli)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::WorldOptions;

    #[test]
    fn timestamps_round_trip_and_the_default_start_is_new_year_2026() {
        let mut s = String::new();
        format_timestamp(DEFAULT_START_MS, &mut s);
        assert_eq!(s, "2026-01-01T00:00:00.000");
        assert_eq!(parse_timestamp("2026-01-01T00:00:00"), Ok(DEFAULT_START_MS));
        let t = parse_timestamp("2024-02-29T23:59:58.250").unwrap();
        s.clear();
        format_timestamp(t + 1750, &mut s);
        assert_eq!(s, "2024-03-01T00:00:00.000");
        for bad in [
            "2026-02-30T00:00:00",
            "2026-01-01 00:00:00",
            "2026-01-01T24:00:00",
            "x",
        ] {
            assert!(parse_timestamp(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn a_city1_episode_logs_each_green_with_its_clearance_as_3_s_yellow_and_2_s_red() {
        let (roadnet, flow) = crate::scenario::city1_default();
        let mut w = World::from_json(&roadnet, "r", &flow, "f", WorldOptions::default()).unwrap();
        let mut log = EventLog::new(&w, EventLogConfig::default());
        let mut records = Vec::new();
        for s in 0..100u64 {
            if s == 20 {
                w.request_phase(0, 3).unwrap();
            }
            w.step();
            log.after_step(&w);
            records.extend(log.take_ready(&w));
        }
        records.extend(log.finish(&w));
        let sig0: Vec<(i64, u16, u16)> = records
            .iter()
            .filter(|r| r.signal == 0 && r.code < 80)
            .map(|r| (r.time_ms, r.code, r.param))
            .collect();
        assert_eq!(
            sig0,
            vec![
                (0, 1, 1),
                (20_000, 6, 1),
                (20_000, 7, 1),
                (20_000, 8, 1),
                (23_000, 9, 1),
                (23_000, 10, 1),
                (25_000, 11, 1),
                (25_000, 1, 3),
            ]
        );
        assert!(records.windows(2).all(|p| p[0].key() <= p[1].key()));
        // Detector events alternate on and off per channel.
        for ch in 1..=12u16 {
            let codes: Vec<u16> = records
                .iter()
                .filter(|r| r.signal == 0 && r.code > 80 && r.param == ch)
                .map(|r| r.code)
                .collect();
            assert!(
                codes
                    .chunks(2)
                    .all(|c| c[0] == 82 && c.get(1).is_none_or(|&x| x == 81))
            );
        }
        let mut line = String::new();
        log.write_line(&records[0], &mut line);
        assert!(line.ends_with(",2026-01-01T00:00:00.000,1,1\n"), "{line}");
    }

    #[test]
    fn a_maximum_green_ends_a_green_as_a_max_out() {
        let (roadnet, flow) = crate::scenario::city1_default();
        let opts = WorldOptions {
            signal: crate::SignalConfig {
                max_green_steps: Some(30),
                ..crate::SignalConfig::default()
            },
            ..WorldOptions::default()
        };
        let mut w = World::from_json(&roadnet, "r", &flow, "f", opts).unwrap();
        let mut log = EventLog::new(&w, EventLogConfig::default());
        for _ in 0..40 {
            w.step();
            log.after_step(&w);
        }
        let r = log.finish(&w);
        assert!(
            r.iter()
                .any(|r| r.signal == 0 && r.code == code::MAX_OUT && r.time_ms == 30_000),
            "{r:?}"
        );
    }

    #[test]
    fn a_phase_of_its_own_timing_holds_its_minimum_green_and_clears_by_its_own_yellow_and_red() {
        let (roadnet, flow) = crate::scenario::city1_default();
        let mut signal = crate::SignalConfig::default();
        signal.phases.insert(
            1,
            crate::PhaseTiming {
                min_green_steps: Some(30),
                max_green_steps: None,
                yellow_steps: 4,
                red_clearance_steps: 1,
            },
        );
        let opts = WorldOptions {
            signal,
            ..WorldOptions::default()
        };
        let mut w = World::from_json(&roadnet, "r", &flow, "f", opts).unwrap();
        let mut log = EventLog::new(&w, EventLogConfig::default());
        for s in 0..50u64 {
            if s == 10 {
                w.request_phase(0, 3).unwrap();
            }
            w.step();
            log.after_step(&w);
        }
        let sig0: Vec<(i64, u16, u16)> = log
            .finish(&w)
            .iter()
            .filter(|r| r.signal == 0 && r.code < 80)
            .map(|r| (r.time_ms, r.code, r.param))
            .collect();
        assert_eq!(
            sig0,
            vec![
                (0, 1, 1),
                (30_000, 6, 1),
                (30_000, 7, 1),
                (30_000, 8, 1),
                (34_000, 9, 1),
                (34_000, 10, 1),
                (35_000, 11, 1),
                (35_000, 1, 3),
            ]
        );
        let phases = EventLog::phases_csv(&w);
        assert!(
            phases.contains("\nintersection_1_1,0,1,1,30,,4,1\n"),
            "{phases}"
        );
    }
}
