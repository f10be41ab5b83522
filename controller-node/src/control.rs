//! One intersection's controller as an IO-free state machine: what the controller node runs per
//! intersection and what the in-process episodes run, so a link fault has the same effect in
//! `fuzzylight bench` as in a deployment.
//!
//! Inputs arrive already decoded, as an [`Input`]; [`Control::handle`] applies one and says
//! what became of it. In lockstep, [`Control::poll`] then says whether the pending step can be
//! answered: with the step's data (adaptive), on the channel's notice that the step's data was
//! not delivered (adaptive on the newest data, until `gaps_to_fallback` such decisions in a row;
//! a controller fusing F measurements counts the decision as delivered when its newest accepted
//! measurement is less than F steps old — the round's batch brought one),
//! or once the sensor is gone or the wait for its data is over (the fixed plan). The zenoh loop
//! owns the clock and the sockets; this module owns every rule.
//!
//! The fallback: a decision without data enters it (the fixed plan decides, on the fixed
//! grid) and the next decision with data leaves it. Entries and fixed-plan decisions are counted
//! and reported in every answer.

use fuzzylight_proto::lockstep::ControllerAck;
use fuzzylight_proto::{Envelope, IntersectionId, PhaseRequest, SignalStatus, StreamKind};
use serde::{Deserialize, Serialize};

use crate::baselines::FallbackPlan;
use crate::duration::{Agent, OuNoise, TrainStats};
use crate::fuzzylight::DurationContext;
use crate::pipeline::{ControllerPipeline, HandshakeError, Rejection};

/// Fallback tunables.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FallbackConfig {
    /// Lockstep: how long to wait for a due step's sensor data while the sensor is present,
    /// ms of wall time (keep it below the world's step deadline).
    pub data_wait_ms: u64,
    /// Real time: data older than this (simulated seconds) counts as stopped.
    pub stale_after_s: f64,
    /// Lockstep: this many decisions in a row whose data the link did not deliver (the
    /// channel's gap notices) count as stopped; 0: never.
    pub gaps_to_fallback: u64,
}

impl FallbackConfig {
    /// Real time: whether a decision at `now` (simulated seconds) is adaptive — the sensor's
    /// liveliness token is there *and* the newest data the controller accepted (sealed, in a
    /// keyed pair) is at most [`Self::stale_after_s`] old. Liveliness alone never makes data
    /// fresh: a token without data, or one forged for a silent sensor, leaves the controller
    /// on its fixed plan once the data is stale; a token that goes moves it there at once.
    pub fn realtime_fresh(&self, present: bool, newest_data_time: Option<f64>, now: f64) -> bool {
        present && newest_data_time.is_some_and(|t| now - t <= self.stale_after_s)
    }
}

impl Default for FallbackConfig {
    fn default() -> Self {
        Self {
            data_wait_ms: 1500,
            stale_after_s: 1.5,
            gaps_to_fallback: 3,
        }
    }
}

/// What reaches one intersection's controller, decoded once.
#[derive(Debug, Clone, Copy)]
pub enum Input<'a> {
    /// A message on its data streams: y, features, or the channel's gap notice.
    Sensor(&'a Envelope),
    /// Bytes on a data stream or a status that did not decode.
    Undecodable,
    /// Lockstep: the world's signal status of a step it waits on (already opened).
    Status(SignalStatus),
}

/// What became of an [`Input`].
#[derive(Debug, Clone, PartialEq)]
pub enum Handled {
    /// Data accepted (or a status taken as the step to answer).
    Accepted,
    /// A gap notice: the link did not deliver the sensor message of this step.
    Gap(u64),
    /// The newest step's message again (a duplicate on the link, a lockstep retransmission):
    /// neither an attack nor a rejection; nothing changes.
    Duplicate,
    /// Refused, counted by reason.
    Rejected(Rejection),
    /// Counted as undecodable.
    Undecodable,
    /// Lockstep: a status of the step already answered; send this answer again, identically.
    AnswerAgain(ControllerAck),
    /// Lockstep: a status older than the step already answered; ignored.
    Stale,
}

/// Where the sensor stands, as the node's presence tracking or the in-process episode sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SensorView {
    /// Its liveliness token is there now.
    pub present: bool,
    /// The wait for the pending step's data is over (in one process: always).
    pub wait_over: bool,
}

/// What [`Control::poll`] asks of the loop.
#[derive(Debug, Clone, PartialEq)]
pub enum Poll {
    /// No step is waiting for an answer.
    Idle,
    /// The pending step's data may still come: wait (at most `data_wait_ms`), then poll again
    /// with `wait_over`.
    Wait,
    /// Answer the world (boxed: a decision carries the sealed answer).
    Answer(Box<Decision>),
}

/// A decision and its answer.
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    /// The phase request, if any (what the signal is asked to do).
    pub request: Option<PhaseRequest>,
    /// Adaptive (the strategy decided), or the fixed plan.
    pub adaptive: bool,
    /// The fallback was entered (`Some(true)`) or left (`Some(false)`) by this decision.
    pub mode_change: Option<bool>,
    /// The answer to send (lockstep), sealed for a keyed pair.
    pub ack: ControllerAck,
}

/// What the training schedule did after an answer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrainedPass {
    /// Transitions stored so far.
    pub transitions: u64,
    /// Updates the pass was to run (`stats.steps` below this: cut short).
    pub planned: usize,
    /// The pass's statistics.
    pub stats: TrainStats,
}

/// A snapshot of a controller's counters ([`Control::counters`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ControlCounters {
    /// Sensor messages accepted.
    pub accepted: u64,
    /// Sensor messages rejected, by reason ([`crate::pipeline::Rejection::NAMES`]).
    pub rejected: [u64; crate::pipeline::Rejection::KINDS],
    /// Undecodable messages and refused handshakes.
    pub undecodable: u64,
    /// Duplicates of an accepted message (unkeyed pairs).
    pub duplicates: u64,
    /// Decisions by the strategy.
    pub adaptive_decisions: u64,
    /// Decisions by the fixed plan.
    pub fallback_decisions: u64,
    /// Entries into the fallback.
    pub fallbacks: u64,
    /// Deciding by the fixed plan now.
    pub in_fallback: bool,
    /// Link gaps the channel announced.
    pub link_gaps: u64,
    /// Handshakes answered.
    pub handshakes: u64,
    /// The current handshake epoch.
    pub epoch: u64,
}

/// On-board training: a pass after every `train_every` new transitions.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TrainSchedule {
    /// Train at all.
    pub enabled: bool,
    /// New transitions between passes.
    pub train_every: u64,
}

/// One intersection's controller: the pipeline (handshake, checks, strategy), the fixed plan it
/// falls back to, and the rules of waiting, gaps and fallback.
pub struct Control {
    id: IntersectionId,
    pipeline: ControllerPipeline,
    fixed: FallbackPlan,
    decision_steps: u64,
    fallback: FallbackConfig,
    /// The newest step whose sensor message the link announced as not delivered.
    gap_seq: Option<u64>,
    /// Decisions in a row taken on a gap.
    gaps_in_a_row: u64,
    /// The sensor's liveliness token has been seen at least once.
    sensor_seen: bool,
    in_fallback: bool,
    fallbacks: u64,
    fallback_decisions: u64,
    undecodable: u64,
    duplicates: u64,
    /// Link gaps announced by the channel and accepted.
    link_gaps: u64,
    /// Lockstep: the step waiting for an answer, and the last answer sent.
    pending: Option<SignalStatus>,
    last_answer: Option<ControllerAck>,
    /// FuzzyLight: the on-board agent, its exploration noise and the training schedule.
    agent: Option<Agent>,
    explore: Option<OuNoise>,
    schedule: TrainSchedule,
    transitions_at_pass: u64,
}

impl Control {
    /// A controller around its pipeline and fixed plan.
    pub fn new(
        pipeline: ControllerPipeline,
        fixed: FallbackPlan,
        decision_steps: u64,
        fallback: FallbackConfig,
    ) -> Self {
        Self {
            id: pipeline.id(),
            pipeline,
            fixed,
            decision_steps: decision_steps.max(1),
            fallback,
            gap_seq: None,
            gaps_in_a_row: 0,
            sensor_seen: false,
            in_fallback: false,
            fallbacks: 0,
            fallback_decisions: 0,
            undecodable: 0,
            duplicates: 0,
            link_gaps: 0,
            pending: None,
            last_answer: None,
            agent: None,
            explore: None,
            schedule: TrainSchedule {
                enabled: false,
                train_every: 0,
            },
            transitions_at_pass: 0,
        }
    }

    /// With an on-board agent (FuzzyLight), its exploration noise, and a training schedule.
    pub fn with_agent(
        mut self,
        agent: Option<Agent>,
        explore: Option<OuNoise>,
        schedule: TrainSchedule,
    ) -> Self {
        self.agent = agent;
        self.explore = explore;
        self.schedule = schedule;
        self
    }

    /// The intersection.
    pub fn id(&self) -> IntersectionId {
        self.id
    }

    /// The pipeline (handshake, checks, strategy).
    pub fn pipeline(&self) -> &ControllerPipeline {
        &self.pipeline
    }

    /// The on-board agent, if any.
    pub fn agent(&self) -> Option<&Agent> {
        self.agent.as_ref()
    }

    /// Steps between decisions of the fixed grid.
    pub fn decision_steps(&self) -> u64 {
        self.decision_steps
    }

    /// Messages rejected so far, undecodable ones included.
    pub fn rejected(&self) -> u64 {
        self.pipeline.stats().rejected_total() + self.undecodable
    }

    /// Everything this controller has counted so far (the node's `/metrics`).
    pub fn counters(&self) -> ControlCounters {
        let stats = self.pipeline.stats();
        ControlCounters {
            accepted: stats.accepted,
            rejected: stats.rejected,
            undecodable: self.undecodable,
            duplicates: self.duplicates,
            adaptive_decisions: stats.decisions,
            fallback_decisions: self.fallback_decisions,
            fallbacks: self.fallbacks,
            in_fallback: self.in_fallback,
            link_gaps: self.link_gaps,
            handshakes: stats.handshakes,
            epoch: u64::from(self.pipeline.epoch()),
        }
    }

    /// Lockstep: the step waiting for an answer.
    pub fn pending_step(&self) -> Option<u64> {
        self.pending.map(|p| p.header.seq)
    }

    /// Decides by the fixed plan now.
    pub fn in_fallback(&self) -> bool {
        self.in_fallback
    }

    /// Answers a handshake request (a new epoch).
    pub fn handshake(&mut self, request: Option<&Envelope>) -> Result<Envelope, String> {
        let reply = match request {
            Some(message) => self
                .pipeline
                .handshake_message(message)
                .map_err(|e: HandshakeError| e.to_string()),
            None => Err("undecodable or empty handshake request".to_owned()),
        };
        if reply.is_err() {
            self.undecodable += 1;
        }
        reply
    }

    /// Opens a status as it arrived (plain, or sealed by the world for a keyed pair).
    pub fn open_status(&mut self, message: &Envelope) -> Result<SignalStatus, Rejection> {
        self.pipeline.open_status(message)
    }

    /// Applies one input.
    pub fn handle(&mut self, input: Input<'_>) -> Handled {
        match input {
            Input::Undecodable => {
                self.undecodable += 1;
                Handled::Undecodable
            }
            Input::Sensor(message) => self.on_sensor(message),
            Input::Status(status) => self.on_status(status),
        }
    }

    fn on_sensor(&mut self, message: &Envelope) -> Handled {
        let (is_features, seq) = match message.stream() {
            StreamKind::Features => (true, message.claims().1),
            StreamKind::Measurement => (false, message.claims().1),
            StreamKind::LinkGap => return self.on_gap(message),
            _ => (false, 0),
        };
        let newest = if is_features {
            self.pipeline.features().map(|f| f.header.seq)
        } else {
            self.pipeline.measurement().map(|m| m.header.seq)
        };
        // A keyed pair's duplicate is indistinguishable from a replay: it is counted as one and
        // changes nothing (and a plain message there is unauthenticated, whatever its step).
        if !self.pipeline.is_keyed() && newest == Some(seq) {
            self.duplicates += 1;
            return Handled::Duplicate;
        }
        match self.pipeline.on_message(message) {
            Ok(()) => Handled::Accepted,
            Err(r) => Handled::Rejected(r),
        }
    }

    fn on_gap(&mut self, message: &Envelope) -> Handled {
        match self.pipeline.link_gap(message) {
            Ok(seq) => {
                self.link_gaps += 1;
                self.gap_seq = Some(self.gap_seq.map_or(seq, |g| g.max(seq)));
                Handled::Gap(seq)
            }
            Err(r) => Handled::Rejected(r),
        }
    }

    fn on_status(&mut self, status: SignalStatus) -> Handled {
        let step = status.header.seq;
        match &self.last_answer {
            Some(done) if done.step == step => return Handled::AnswerAgain(done.clone()),
            Some(done) if done.step > step => return Handled::Stale,
            _ => {}
        }
        if self.pending.as_ref().is_none_or(|p| p.header.seq != step) {
            self.pending = Some(status);
        }
        Handled::Accepted
    }

    /// True when the data a decision at `step` needs has arrived: y for FuzzyLight, the
    /// features for the baselines.
    fn has_data_for(&self, step: u64) -> bool {
        if self.pipeline.reads_measurements() {
            self.pipeline.measurement().map(|m| m.header.seq) == Some(step)
        } else {
            self.pipeline.features().map(|f| f.header.seq) == Some(step)
        }
    }

    /// True when a controller fusing F > 1 measurements holds one fresher than F − 1 steps
    /// before `step` (the staleness bound of a fused decision).
    fn fused_data_for(&self, step: u64) -> bool {
        let window = self
            .pipeline
            .fuzzylight()
            .map_or(1, |f| u64::from(f.fuse_steps()));
        window > 1
            && self.pipeline.reads_measurements()
            && self
                .pipeline
                .measurement()
                .is_some_and(|m| m.header.seq.saturating_add(window) > step)
    }

    /// Whether to wait no longer for step `step`'s data and how to decide: `None` while it may
    /// still come; `Some(adaptive)` once it is there or announced as not delivered.
    fn ready_for(&mut self, step: u64) -> Option<bool> {
        if self.has_data_for(step) {
            self.gaps_in_a_row = 0;
            return Some(true);
        }
        if self.gap_seq == Some(step) {
            if self.fused_data_for(step) {
                // The round's own measurement was lost but its batch brought one within the
                // fusion window: the decision fuses what arrived, as delivered.
                self.gaps_in_a_row = 0;
                return Some(true);
            }
            self.gaps_in_a_row += 1;
            let limit = self.fallback.gaps_to_fallback;
            return Some(!(limit > 0 && self.gaps_in_a_row >= limit));
        }
        None
    }

    /// Lockstep: answers the pending step when it can be answered. `lent` is an agent lent by
    /// an in-process episode (one agent for all intersections); without it the on-board agent
    /// decides the greens.
    pub fn poll(&mut self, sensor: SensorView, lent: Option<DurationContext<'_>>) -> Poll {
        self.sensor_seen |= sensor.present;
        let Some(status) = self.pending else {
            return Poll::Idle;
        };
        let step = status.header.seq;
        let adaptive = match self.ready_for(step) {
            Some(adaptive) => adaptive,
            // A sensor that was there and left: no wait. One not seen yet (its token may still
            // be on the way at the start) is waited for like a late message.
            None if !sensor.present
                && (self.sensor_seen || self.pipeline.newest_seq().is_some()) =>
            {
                false
            }
            None if sensor.wait_over => false,
            None => return Poll::Wait,
        };
        let decision = self.decide(step, &status, adaptive, lent);
        let ack = self.ack(step, decision.0, decision.1);
        self.pending = None;
        self.last_answer = Some(ack.clone());
        Poll::Answer(Box::new(Decision {
            request: decision.0,
            adaptive,
            mode_change: decision.2,
            ack,
        }))
    }

    /// A decision at `step`: adaptive when `adaptive`, else the fixed plan. Returns the
    /// request, the next step a decision is due, and a change of mode.
    pub fn decide(
        &mut self,
        step: u64,
        status: &SignalStatus,
        adaptive: bool,
        lent: Option<DurationContext<'_>>,
    ) -> (Option<PhaseRequest>, u64, Option<bool>) {
        if adaptive {
            let change = std::mem::take(&mut self.in_fallback).then_some(false);
            let request = self.decide_adaptive(step, status, lent);
            (request, self.pipeline.next_due(step), change)
        } else {
            let mut change = None;
            if !self.in_fallback {
                self.in_fallback = true;
                self.fallbacks += 1;
                // A green whose successor state is not observed yields no transition, and
                // adaptive control restarts with a fresh decision.
                self.pipeline.end_episode();
                change = Some(true);
            }
            self.fallback_decisions += 1;
            let next = (step / self.decision_steps + 1) * self.decision_steps;
            (Some(self.fixed.request(step, status)), next, change)
        }
    }

    /// Real time: data came back between decisions; adaptive from the next decision on.
    pub fn leave_fallback(&mut self) -> bool {
        std::mem::take(&mut self.in_fallback)
    }

    fn decide_adaptive(
        &mut self,
        step: u64,
        status: &SignalStatus,
        lent: Option<DurationContext<'_>>,
    ) -> Option<PhaseRequest> {
        let sim_time = status.header.sim_time;
        let ctx = match lent {
            Some(ctx) => Some(ctx),
            None => {
                let learn = self.schedule.enabled;
                self.agent.as_mut().map(|agent| DurationContext {
                    agent,
                    explore: if learn { self.explore.as_mut() } else { None },
                    learn,
                })
            }
        };
        self.pipeline.decide_with(step, sim_time, status, ctx)
    }

    /// The sim time of the newest accepted data the strategy reads.
    pub fn newest_data_time(&self) -> Option<f64> {
        if self.pipeline.reads_measurements() {
            self.pipeline.measurement().map(|m| m.header.sim_time.0)
        } else {
            self.pipeline.features().map(|f| f.header.sim_time.0)
        }
    }

    /// The answer to the world for a decision at `step` (the command sealed for a keyed pair).
    pub fn ack(&self, step: u64, request: Option<PhaseRequest>, next_due: u64) -> ControllerAck {
        let keyed = self.pipeline.is_keyed();
        let command = match (keyed, request) {
            (true, Some(r)) => self.pipeline.command_message(r).sealed().cloned(),
            _ => None,
        };
        ControllerAck {
            intersection: self.id,
            step,
            request: if keyed { None } else { request },
            command,
            next_due,
            fallback: self.in_fallback,
            fallbacks: self.fallbacks,
            fallback_decisions: self.fallback_decisions,
            rejected: self.rejected(),
        }
    }

    /// An answer as it travels to the world (sealed whole for a keyed pair).
    pub fn answer_message(&self, ack: &ControllerAck) -> fuzzylight_proto::lockstep::Coordination {
        self.pipeline.answer_message(ack)
    }

    /// The command message of a request (sealed for a keyed pair), for real time.
    pub fn command_message(&self, request: PhaseRequest) -> Envelope {
        self.pipeline.command_message(request)
    }

    /// After an answer: a training pass of the on-board agent when one is due. A pass needs a
    /// full batch in the replay buffer; until then no pass is counted and nothing is due to be
    /// saved (`None`).
    pub fn train_if_due(&mut self) -> Option<TrainedPass> {
        self.train_if_due_until(&|| false)
    }

    /// [`Self::train_if_due`], the pass cut short once `stop()` says so (see
    /// [`Agent::train_pass_until`]); `TrainedPass::stats.steps` tells.
    pub fn train_if_due_until(&mut self, stop: &dyn Fn() -> bool) -> Option<TrainedPass> {
        if !self.schedule.enabled {
            return None;
        }
        let transitions = self.pipeline.fuzzylight()?.stats().transitions;
        if transitions < self.transitions_at_pass + self.schedule.train_every {
            return None;
        }
        let agent = self.agent.as_mut()?;
        let stats = agent.train_pass_until(stop);
        if stats.steps == 0 {
            // Not enough transitions for a batch yet: try again at the next one.
            return None;
        }
        self.transitions_at_pass = transitions;
        Some(TrainedPass {
            transitions,
            planned: agent.config().updates_per_pass,
            stats,
        })
    }
}
