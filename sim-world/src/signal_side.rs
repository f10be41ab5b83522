//! The world's signal side as an IO-free state machine: what the signals of a city do with
//! their controllers' answers and commands, whichever way those arrive.
//!
//! Per signal it holds the rules of SYSTEM.md's safety section: a command is checked against
//! the intersection's key (a keyed signal takes only sealed commands, each once; an unkeyed one
//! only plain ones) and against the signal's own state machine before it is applied; a
//! controller that misses `misses_to_fallback` deadlines (lockstep), is gone, or is silent for
//! `controller_silence_s` (real time) hands its signal the signal's own fixed plan
//! ([`FixedPlan`]) until it answers again; and, in lockstep, the step at which each controller
//! next owes a decision (`next_due`).
//!
//! The world node's lockstep and real-time loops feed it what they decode; the in-process
//! episode (`fuzzylight bench`) feeds it the same answers, so one process and many apply
//! commands by the same rules. It queues what happens as [`SignalEvent`]s for the caller to
//! log and publish; it does no IO and no logging.

use fuzzylight_proto::lockstep::ControllerAck;
use fuzzylight_proto::{Gate, IntersectionId, Key, PhaseRequest, Sealed};
use serde::{Deserialize, Serialize};

use crate::World;
use crate::fixed_plan::FixedPlan;

/// The rules of the signal side.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SignalSideConfig {
    /// Steps between decisions of the fixed-grid controllers; a controller that missed its
    /// deadline is next asked at the following grid step.
    pub decision_steps: u64,
    /// Consecutive missed deadlines after which the signal runs its own plan (lockstep).
    pub misses_to_fallback: u32,
    /// Green steps of the signal's own fixed plan.
    pub fixed_plan_green_steps: u32,
    /// Simulated seconds without a command after which the signal runs its own plan (real
    /// time).
    pub controller_silence_s: f64,
}

impl Default for SignalSideConfig {
    fn default() -> Self {
        Self {
            decision_steps: 15,
            misses_to_fallback: 1,
            fixed_plan_green_steps: 15,
            controller_silence_s: 45.0,
        }
    }
}

/// A command as it arrived: plain (an unkeyed pair) or sealed (a keyed pair).
#[derive(Debug, Clone, Copy)]
pub enum Command<'a> {
    /// A plain phase request.
    Plain(&'a PhaseRequest),
    /// A sealed one.
    Sealed(&'a Sealed),
}

impl<'a> Command<'a> {
    /// The command a lockstep answer carries, if any.
    pub fn of_ack(ack: &'a ControllerAck) -> Option<Self> {
        match (&ack.request, &ack.command) {
            (_, Some(sealed)) => Some(Self::Sealed(sealed)),
            (Some(plain), None) => Some(Self::Plain(plain)),
            (None, None) => None,
        }
    }
}

/// Why a signal changed hands (printed as the event line's `reason`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum PlanReason {
    /// To its own plan: the controller missed its lockstep deadline.
    #[serde(rename = "controller missed its deadline")]
    MissedDeadline,
    /// To its own plan: the controller's presence vanished.
    #[serde(rename = "controller gone")]
    ControllerGone,
    /// To its own plan: no command for `controller_silence_s` (real time).
    #[serde(rename = "controller silent")]
    ControllerSilent,
    /// Back: a late answer came (lockstep).
    #[serde(rename = "controller answers again")]
    AnswersAgain,
    /// Back: the controller's presence returned.
    #[serde(rename = "controller back")]
    ControllerBack,
    /// Back: a command came (real time).
    #[serde(rename = "controller speaks again")]
    SpeaksAgain,
}

impl std::fmt::Display for PlanReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::MissedDeadline => "controller missed its deadline",
            Self::ControllerGone => "controller gone",
            Self::ControllerSilent => "controller silent",
            Self::AnswersAgain => "controller answers again",
            Self::ControllerBack => "controller back",
            Self::SpeaksAgain => "controller speaks again",
        })
    }
}

/// What kind of command was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Refusal {
    /// Plain for a keyed signal, or sealed for an unkeyed one.
    Unauthenticated,
    /// A seal that does not open (wrong key, replayed, tampered).
    BadSeal,
    /// A command or answer for another intersection.
    OtherIntersection,
    /// Refused by the signal's state machine (no such phase, a clearance phase).
    BySignal,
}

/// What the signal side reports as it happens (the world node prints them as event lines).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum SignalEvent {
    /// A controller's decisions switched between adaptive and its fixed plan.
    ControllerMode {
        /// Intersection.
        intersection: u32,
        /// Step of the first decision in the new mode.
        step: u64,
        /// True: fixed plan.
        fallback: bool,
    },
    /// A signal switched between its controller and its own fixed plan.
    SignalPlan {
        /// Intersection.
        intersection: u32,
        /// Step of the switch.
        step: u64,
        /// True: the signal's own fixed plan.
        local: bool,
        /// Why.
        reason: PlanReason,
    },
    /// A command was refused (counted in [`SignalCounts::rejected_requests`]).
    Refused {
        /// Intersection.
        intersection: u32,
        /// Step.
        step: u64,
        /// What kind of refusal.
        kind: Refusal,
        /// Why.
        reason: String,
    },
    /// The link to a controller that was present went down (`up: false`: its presence
    /// vanished) or came back.
    Link {
        /// Intersection.
        intersection: u32,
        /// Step.
        step: u64,
        /// True: back.
        up: bool,
    },
    /// A controller missed its lockstep deadline.
    MissedDeadline {
        /// Intersection.
        intersection: u32,
        /// Step.
        step: u64,
    },
    /// A request of a signal's own plan was refused by its state machine (a bug if it
    /// happens: the plan asks only when the signal can switch).
    PlanRefused {
        /// Intersection.
        intersection: u32,
        /// Step.
        step: u64,
        /// Why.
        reason: String,
    },
}

/// The signal side's counts over a run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct SignalCounts {
    /// Phase requests applied (controllers' and the signals' own plans').
    pub decisions: u64,
    /// Commands refused (wrong intersection, bad seal, replayed, refused by the signal).
    pub rejected_requests: u64,
    /// Lockstep deadlines missed.
    pub missed_deadlines: u64,
    /// Times a signal switched to its own plan.
    pub signal_fallbacks: u64,
    /// Requests of the signals' own plans.
    pub signal_fallback_decisions: u64,
    /// The controllers' own counts as last reported: fallbacks entered.
    pub controller_fallbacks: u64,
    /// Fallback decisions.
    pub controller_fallback_decisions: u64,
    /// Sensor messages they rejected.
    pub controller_rejected: u64,
    /// Lockstep answers refused (none of them counted as the answer), by reason.
    #[serde(default)]
    pub rejected_answers: RejectedAnswers,
}

/// Lockstep answers the world refused, by reason. A refused answer is not the answer: the
/// world keeps waiting for a valid one until the deadline.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RejectedAnswers {
    /// Plain answers for a keyed intersection (or sealed ones for an unkeyed one).
    pub unauthenticated: u64,
    /// Sealed answers whose seal does not open (forged, tampered, another key).
    pub bad_seal: u64,
    /// Answers for another intersection than the key they came on.
    pub other_intersection: u64,
}

impl RejectedAnswers {
    /// All of them.
    pub fn total(&self) -> u64 {
        self.unauthenticated + self.bad_seal + self.other_intersection
    }
}

/// What a signal's side knows of its controller ([`SignalSides::controller_view`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ControllerView {
    /// The signal runs its own fixed plan (its controller is gone, late or silent).
    pub signal_plan: bool,
    /// The controller's presence as last seen (`None`: not seen yet).
    pub present: Option<bool>,
    /// The controller decides by its fixed plan, as it last said (`None`: no answer yet).
    pub fallback: Option<bool>,
    /// Deadlines missed in a row.
    pub misses: u32,
}

/// One signal's side.
#[derive(Debug, Clone)]
struct Side {
    local_plan: bool,
    plan: FixedPlan,
    misses: u32,
    controller_fallback: Option<bool>,
    /// The controller's counts as last reported: fallbacks, fallback decisions, rejected.
    reported: (u64, u64, u64),
    last_command: Option<f64>,
    next_due: u64,
    poked: bool,
    gate: Option<Gate>,
    /// The controller's presence as last seen (`None`: not yet seen).
    present: Option<bool>,
}

/// Every signal's side of a world.
#[derive(Debug, Clone)]
pub struct SignalSides {
    config: SignalSideConfig,
    sides: Vec<Side>,
    counts: SignalCounts,
    events: Vec<SignalEvent>,
    /// The step of the answer refusals logged and the intersections logged at it.
    answer_events: (u64, std::collections::BTreeSet<usize>),
}

impl SignalSides {
    /// One side per signal of `world`; `keys[i]`, if given, is intersection `i`'s pre-shared
    /// key (its commands must then be sealed with it). `keys` may be shorter than the number
    /// of signals (the rest are unkeyed).
    pub fn new(world: &World, config: SignalSideConfig, keys: &[Option<Key>]) -> Self {
        // Under the roadnet's own plan no signal takes commands: no side to keep.
        let signals = if world.runs_roadnet_plan() {
            &[][..]
        } else {
            world.signals()
        };
        let sides = signals
            .iter()
            .enumerate()
            .map(|(i, signal)| Side {
                local_plan: false,
                plan: FixedPlan::new(config.fixed_plan_green_steps, signal.plan.all_greens()),
                misses: 0,
                controller_fallback: None,
                reported: (0, 0, 0),
                last_command: None,
                next_due: 0,
                poked: false,
                gate: keys
                    .get(i)
                    .and_then(Option::as_ref)
                    .map(|k| Gate::commands(k, IntersectionId(i as u32))),
                present: None,
            })
            .collect();
        Self {
            config,
            sides,
            counts: SignalCounts::default(),
            events: Vec::new(),
            answer_events: Default::default(),
        }
    }

    /// Number of signals.
    pub fn len(&self) -> usize {
        self.sides.len()
    }

    /// True when the world has no signal.
    pub fn is_empty(&self) -> bool {
        self.sides.is_empty()
    }

    /// True while signal `i` runs its own plan.
    pub fn local_plan(&self, i: usize) -> bool {
        self.sides[i].local_plan
    }

    /// What signal `i`'s side knows of its controller now (the dashboard's link and fallback
    /// state).
    pub fn controller_view(&self, i: usize) -> ControllerView {
        let side = &self.sides[i];
        ControllerView {
            signal_plan: side.local_plan,
            present: side.present,
            fallback: side.controller_fallback,
            misses: side.misses,
        }
    }

    /// The step at which signal `i`'s controller next owes a decision (lockstep; the SPaT's
    /// likely end of a green, [`crate::spat`]). `None` for a signal the side does not hold.
    pub fn next_due(&self, i: usize) -> Option<u64> {
        self.sides.get(i).map(|s| s.next_due)
    }

    /// Signal `i`'s own fixed plan (`None` for a signal the side does not hold).
    pub fn fixed_plan(&self, i: usize) -> Option<&FixedPlan> {
        self.sides.get(i).map(|s| &s.plan)
    }

    /// The counts so far (the controllers' as last reported).
    pub fn counts(&self) -> SignalCounts {
        let mut c = self.counts;
        c.controller_fallbacks = self.sides.iter().map(|s| s.reported.0).sum();
        c.controller_fallback_decisions = self.sides.iter().map(|s| s.reported.1).sum();
        c.controller_rejected = self.sides.iter().map(|s| s.reported.2).sum();
        c
    }

    /// The events since the last call.
    pub fn take_events(&mut self) -> Vec<SignalEvent> {
        std::mem::take(&mut self.events)
    }

    // ---- lockstep ----

    /// Starts step `s` (lockstep): a poked controller becomes due at once.
    pub fn begin_step(&mut self, s: u64) {
        for side in &mut self.sides {
            if std::mem::take(&mut side.poked) {
                side.next_due = side.next_due.min(s);
            }
        }
    }

    /// The controllers that owe a decision at step `s` (their signal not on its own plan).
    pub fn due(&self, s: u64) -> Vec<usize> {
        (0..self.sides.len())
            .filter(|&i| !self.sides[i].local_plan && self.sides[i].next_due <= s)
            .collect()
    }

    /// Makes controller `i` due at once: its sensor came or went, or it came back.
    pub fn poke(&mut self, i: usize) {
        self.sides[i].poked = true;
    }

    /// Controller `i`'s answer for step `s` (lockstep): its command is checked and applied,
    /// its next due step and its reported mode are taken. Returns whether a command was
    /// applied.
    pub fn answer(&mut self, world: &mut World, i: usize, ack: &ControllerAck) -> bool {
        let s = world.step_count();
        self.sides[i].misses = 0;
        let applied = match Command::of_ack(ack) {
            Some(command) => self.apply(world, i, command),
            None => false,
        };
        let side = &mut self.sides[i];
        side.next_due = ack.next_due.max(s + 1);
        if std::mem::take(&mut side.poked) {
            // Its sensor came or went while it decided: ask again at once.
            side.next_due = s + 1;
        }
        self.note_controller(
            i,
            s,
            ack.fallback,
            (ack.fallbacks, ack.fallback_decisions, ack.rejected),
        );
        applied
    }

    /// Controller `i` did not answer at step `s` before its deadline (lockstep).
    pub fn missed(&mut self, i: usize, s: u64) {
        if self.sides[i].local_plan {
            return;
        }
        self.counts.missed_deadlines += 1;
        let grid = self.config.decision_steps.max(1);
        let side = &mut self.sides[i];
        side.misses += 1;
        self.events.push(SignalEvent::MissedDeadline {
            intersection: i as u32,
            step: s,
        });
        side.next_due = (s + 1).div_ceil(grid) * grid;
        if side.misses >= self.config.misses_to_fallback {
            self.set_local_plan(i, s, true, PlanReason::MissedDeadline);
        }
    }

    /// An answer of controller `i` that arrived while its signal runs its own plan, at step
    /// `s`: a present controller gets its signal back and is due at once.
    pub fn late_answer(&mut self, i: usize, s: u64, controller_present: bool) {
        if self.sides[i].local_plan && controller_present {
            self.set_local_plan(i, s, false, PlanReason::AnswersAgain);
            self.sides[i].next_due = s;
        }
    }

    /// Controller `i` appeared (`present`) or vanished at step `s`.
    pub fn controller_presence(&mut self, i: usize, s: u64, present: bool) {
        if self.sides[i].present.is_some_and(|was| was != present) {
            self.events.push(SignalEvent::Link {
                intersection: i as u32,
                step: s,
                up: present,
            });
        }
        self.sides[i].present = Some(present);
        if present {
            self.set_local_plan(i, s, false, PlanReason::ControllerBack);
            self.poke(i);
        } else {
            self.set_local_plan(i, s, true, PlanReason::ControllerGone);
        }
    }

    // ---- real time ----

    /// Starts a real-time run at simulated time `t0`: every controller counts as heard then.
    pub fn start_realtime(&mut self, t0: f64) {
        for side in &mut self.sides {
            side.last_command = Some(t0);
        }
    }

    /// A command for signal `i` that arrived at simulated time `now` (real time). A signal on
    /// its own plan takes it only from a present controller, and then returns to it. Returns
    /// whether it was applied.
    pub fn command(
        &mut self,
        world: &mut World,
        i: usize,
        command: Command<'_>,
        now: f64,
        controller_present: bool,
    ) -> bool {
        let s = world.step_count();
        let Some(request) = self.check(i, s, command) else {
            return false;
        };
        if self.sides[i].local_plan {
            if !controller_present {
                return false;
            }
            self.set_local_plan(i, s, false, PlanReason::SpeaksAgain);
        }
        let applied = self.apply_checked(world, i, &request);
        if applied {
            self.sides[i].last_command = Some(now);
        }
        applied
    }

    /// The controllers that sent nothing for `controller_silence_s` by `now` hand their
    /// signals the signals' own plans (real time).
    pub fn check_silence(&mut self, s: u64, now: f64) {
        for i in 0..self.sides.len() {
            let silent = self.sides[i]
                .last_command
                .is_none_or(|t| now - t > self.config.controller_silence_s);
            if !self.sides[i].local_plan && silent {
                self.set_local_plan(i, s, true, PlanReason::ControllerSilent);
            }
        }
    }

    /// What controller `i` reported in an answer at step `s`: its mode and its counts.
    pub fn note_controller(&mut self, i: usize, s: u64, fallback: bool, counts: (u64, u64, u64)) {
        let side = &mut self.sides[i];
        side.reported = counts;
        if side.controller_fallback == Some(fallback) {
            return;
        }
        let first = side.controller_fallback.is_none();
        side.controller_fallback = Some(fallback);
        if first && !fallback {
            return;
        }
        self.events.push(SignalEvent::ControllerMode {
            intersection: i as u32,
            step: s,
            fallback,
        });
    }

    // ---- both ----

    /// Runs the own plan of every signal that is on it, at this step.
    pub fn run_local_plans(&mut self, world: &mut World) {
        for i in 0..self.sides.len() {
            if !self.sides[i].local_plan {
                continue;
            }
            let state = world.signal_state(i);
            if let Some(phase) = self.sides[i].plan.decide(&state) {
                match world.request_phase(i, phase) {
                    Ok(()) => {
                        self.counts.signal_fallback_decisions += 1;
                        self.counts.decisions += 1;
                    }
                    Err(e) => self.events.push(SignalEvent::PlanRefused {
                        intersection: i as u32,
                        step: world.step_count(),
                        reason: e.to_string(),
                    }),
                }
            }
        }
    }

    /// Checks and applies `command` to signal `i`; a bad one is refused and counted.
    fn apply(&mut self, world: &mut World, i: usize, command: Command<'_>) -> bool {
        match self.check(i, world.step_count(), command) {
            Some(request) => self.apply_checked(world, i, &request),
            None => false,
        }
    }

    /// The request in `command`, checked against intersection `i`'s key; `None`: refused and
    /// counted.
    fn check(&mut self, i: usize, s: u64, command: Command<'_>) -> Option<PhaseRequest> {
        let result = match (self.sides[i].gate.as_mut(), command) {
            (None, Command::Plain(r)) => Ok(*r),
            (None, Command::Sealed(_)) => Err((
                Refusal::Unauthenticated,
                "a sealed command for an unkeyed intersection".to_owned(),
            )),
            (Some(g), Command::Sealed(s)) => g
                .open_command(s)
                .map_err(|e| (Refusal::BadSeal, format!("command refused: {e}"))),
            (Some(_), Command::Plain(_)) => Err((
                Refusal::Unauthenticated,
                "an unauthenticated command".to_owned(),
            )),
        };
        match result {
            Ok(r) => Some(r),
            Err((kind, why)) => {
                self.refuse(i, s, kind, why);
                None
            }
        }
    }

    fn apply_checked(&mut self, world: &mut World, i: usize, request: &PhaseRequest) -> bool {
        let s = world.step_count();
        if request.header.intersection.index() != i {
            self.refuse(
                i,
                s,
                Refusal::OtherIntersection,
                "request names another intersection".into(),
            );
            return false;
        }
        match world.request_phase(i, usize::from(request.phase.0)) {
            Ok(()) => {
                self.counts.decisions += 1;
                true
            }
            Err(e) => {
                self.refuse(i, s, Refusal::BySignal, e.to_string());
                false
            }
        }
    }

    /// Counts a refused command of intersection `i` at step `s` (also one the caller could
    /// not decode).
    pub fn refuse(&mut self, i: usize, s: u64, kind: Refusal, reason: String) {
        self.counts.rejected_requests += 1;
        self.events.push(SignalEvent::Refused {
            intersection: i as u32,
            step: s,
            kind,
            reason,
        });
    }

    /// Counts a refused lockstep answer for intersection `i` (any index: it is what the
    /// answer claimed) at step `s`. One event per intersection and step at most, so a flood
    /// of forged answers is counted, not logged line by line.
    pub fn refuse_answer(&mut self, i: usize, s: u64, kind: Refusal, reason: String) {
        let r = &mut self.counts.rejected_answers;
        match kind {
            Refusal::Unauthenticated => r.unauthenticated += 1,
            Refusal::BadSeal => r.bad_seal += 1,
            Refusal::OtherIntersection | Refusal::BySignal => r.other_intersection += 1,
        }
        if self.answer_events.0 != s {
            self.answer_events = (s, Default::default());
        }
        // Bounded: the intersections an answer may claim are the world's (and one slot for
        // any other index).
        let slot = i.min(self.sides.len());
        if self.answer_events.1.insert(slot) {
            self.events.push(SignalEvent::Refused {
                intersection: i as u32,
                step: s,
                kind,
                reason,
            });
        }
    }

    fn set_local_plan(&mut self, i: usize, s: u64, local: bool, reason: PlanReason) {
        let side = &mut self.sides[i];
        if side.local_plan == local {
            return;
        }
        side.local_plan = local;
        side.misses = 0;
        if local {
            self.counts.signal_fallbacks += 1;
        }
        self.events.push(SignalEvent::SignalPlan {
            intersection: i as u32,
            step: s,
            local,
            reason,
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::WorldOptions;
    use fuzzylight_proto::{Header, PhaseIndex, Seconds};

    fn world() -> World {
        let (roadnet, flow) = crate::scenario::city1_default();
        World::from_json(&roadnet, "r", &flow, "f", WorldOptions::default()).unwrap()
    }

    fn request(i: u32, phase: u8, seq: u64) -> PhaseRequest {
        PhaseRequest {
            header: Header {
                intersection: IntersectionId(i),
                seq,
                sim_time: Seconds(seq as f64),
                epoch: 0,
            },
            phase: PhaseIndex(phase),
            green: None,
        }
    }

    fn ack(i: u32, step: u64, request: Option<PhaseRequest>, next_due: u64) -> ControllerAck {
        ControllerAck {
            intersection: IntersectionId(i),
            step,
            request,
            command: None,
            next_due,
            fallback: false,
            fallbacks: 0,
            fallback_decisions: 0,
            rejected: 0,
        }
    }

    #[test]
    fn an_answer_applies_its_request_and_sets_the_next_due_step() {
        let mut w = world();
        let mut sides = SignalSides::new(&w, SignalSideConfig::default(), &[]);
        assert_eq!(sides.due(0), (0..sides.len()).collect::<Vec<_>>());
        assert!(sides.answer(&mut w, 0, &ack(0, 0, Some(request(0, 2, 0)), 10)));
        assert_eq!(sides.counts().decisions, 1);
        assert!(!sides.due(9).contains(&0));
        assert!(sides.due(10).contains(&0));
        // A next_due in the past still moves the controller one step on.
        assert!(!sides.answer(&mut w, 1, &ack(1, 0, None, 0)));
        assert!(!sides.due(0).contains(&1));
        assert!(sides.due(1).contains(&1));
    }

    #[test]
    fn a_request_for_another_intersection_or_a_bad_phase_is_refused_and_counted() {
        let mut w = world();
        let mut sides = SignalSides::new(&w, SignalSideConfig::default(), &[]);
        assert!(!sides.answer(&mut w, 0, &ack(0, 0, Some(request(1, 2, 0)), 15)));
        assert!(!sides.answer(&mut w, 1, &ack(1, 0, Some(request(1, 99, 0)), 15)));
        let c = sides.counts();
        assert_eq!((c.decisions, c.rejected_requests), (0, 2));
    }

    #[test]
    fn a_keyed_signal_takes_only_sealed_commands_each_once() {
        let mut w = world();
        let key = Key::from_bytes([5; 32]);
        let mut sides = SignalSides::new(&w, SignalSideConfig::default(), &[Some(key.clone())]);
        let plain = request(0, 2, 0);
        assert!(!sides.command(&mut w, 0, Command::Plain(&plain), 0.0, true));
        let mk = fuzzylight_proto::auth::MessageKey::commands(&key, IntersectionId(0));
        let sealed =
            fuzzylight_proto::auth::seal(&mk, &fuzzylight_proto::Message::PhaseRequest(plain), b"");
        assert!(sides.command(&mut w, 0, Command::Sealed(&sealed), 0.0, true));
        assert!(
            !sides.command(&mut w, 0, Command::Sealed(&sealed), 0.0, true),
            "replayed"
        );
        // Intersection 1 is unkeyed: a sealed command is refused.
        assert!(!sides.command(&mut w, 1, Command::Sealed(&sealed), 0.0, true));
        let c = sides.counts();
        assert_eq!((c.decisions, c.rejected_requests), (1, 3));
    }

    #[test]
    fn a_missed_deadline_hands_the_signal_its_own_plan_until_the_controller_answers_again() {
        let mut w = world();
        let mut sides = SignalSides::new(&w, SignalSideConfig::default(), &[]);
        sides.missed(0, 3);
        assert!(sides.local_plan(0));
        assert_eq!(sides.counts().missed_deadlines, 1);
        assert_eq!(sides.counts().signal_fallbacks, 1);
        assert!(
            !sides.due(100).contains(&0),
            "not asked while on its own plan"
        );
        sides.missed(0, 4);
        assert_eq!(
            sides.counts().missed_deadlines,
            1,
            "not counted while local"
        );
        for _ in 0..40 {
            sides.run_local_plans(&mut w);
            w.step();
        }
        assert!(sides.counts().signal_fallback_decisions > 0);
        sides.late_answer(0, 40, false);
        assert!(
            sides.local_plan(0),
            "a vanished controller does not get it back"
        );
        sides.late_answer(0, 40, true);
        assert!(!sides.local_plan(0));
        assert!(sides.due(40).contains(&0));
        let events = sides.take_events();
        assert!(
            matches!(
                events.as_slice(),
                [
                    SignalEvent::MissedDeadline {
                        intersection: 0,
                        step: 3
                    },
                    SignalEvent::SignalPlan {
                        intersection: 0,
                        step: 3,
                        local: true,
                        ..
                    },
                    SignalEvent::SignalPlan {
                        intersection: 0,
                        step: 40,
                        local: false,
                        ..
                    },
                ]
            ),
            "{events:?}"
        );
    }

    #[test]
    fn a_poke_makes_a_controller_due_at_the_next_step_it_starts() {
        let mut w = world();
        let mut sides = SignalSides::new(&w, SignalSideConfig::default(), &[]);
        sides.answer(&mut w, 0, &ack(0, 0, None, 15));
        sides.poke(0);
        sides.begin_step(5);
        assert!(sides.due(5).contains(&0));
        // A poke while deciding: asked again at the next step.
        sides.poke(0);
        sides.answer(&mut w, 0, &ack(0, 0, None, 15));
        assert!(sides.due(1).contains(&0));
    }

    #[test]
    fn a_silent_controller_loses_its_signal_and_gets_it_back_when_it_speaks() {
        let mut w = world();
        let mut sides = SignalSides::new(&w, SignalSideConfig::default(), &[]);
        sides.start_realtime(0.0);
        sides.check_silence(0, 45.0);
        assert!(!sides.local_plan(0));
        sides.check_silence(0, 45.5);
        assert!(sides.local_plan(0));
        let r = request(0, 2, 46);
        assert!(!sides.command(&mut w, 0, Command::Plain(&r), 46.0, false));
        assert!(sides.local_plan(0));
        assert!(sides.command(&mut w, 0, Command::Plain(&r), 46.0, true));
        assert!(!sides.local_plan(0));
    }

    #[test]
    fn the_controller_mode_is_an_event_when_it_changes_but_not_at_a_first_adaptive_answer() {
        let w = world();
        let mut sides = SignalSides::new(&w, SignalSideConfig::default(), &[]);
        sides.note_controller(0, 0, false, (0, 0, 0));
        assert!(sides.take_events().is_empty());
        sides.note_controller(0, 15, true, (1, 1, 0));
        sides.note_controller(0, 30, true, (1, 2, 0));
        sides.note_controller(0, 45, false, (1, 2, 3));
        assert_eq!(sides.take_events().len(), 2);
        let c = sides.counts();
        assert_eq!(
            (
                c.controller_fallbacks,
                c.controller_fallback_decisions,
                c.controller_rejected
            ),
            (1, 2, 3)
        );
    }
}
