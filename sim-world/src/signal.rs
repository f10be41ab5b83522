//! Signals: the per-intersection state machine that runs every phase change itself (green → clearance → green, with optional minimum and maximum greens), and the independent clearance monitor.

use crate::junction::{JunctionPhase, PhaseKind};
use crate::roadnet::RoadNet;

/// One phase's timing in NTCIP 1202 terms (`phaseMinimumGreen`, `phaseMaximum1`,
/// `phaseYellowChange`, `phaseRedClear`), in whole steps.
///
/// The signal runs the yellow change and the red clearance as one clearance of
/// `yellow_steps + red_clearance_steps` steps after the green it ends (the roadnet's clearance
/// phase shows all of it: CityFlow has no amber); the event log ([`crate::event_log`]) splits it
/// back into yellow (codes 8/9) and red clearance (10/11).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct PhaseTiming {
    /// A change request is held until the green has lasted this many steps (`None`: off).
    pub min_green_steps: Option<u32>,
    /// After this many steps of the same green the signal moves on to the next of its
    /// controller's greens by itself (a max-out; `None`: off).
    pub max_green_steps: Option<u32>,
    /// Yellow change, steps.
    pub yellow_steps: u32,
    /// Red clearance, steps.
    pub red_clearance_steps: u32,
}

impl PhaseTiming {
    /// Yellow change plus red clearance: the steps of the last clearance phase after this
    /// phase's green.
    pub fn clearance_steps(&self) -> u32 {
        self.yellow_steps.saturating_add(self.red_clearance_steps)
    }
}

/// How the signal side times changes.
///
/// Every phase has the timing [`SignalConfig::timing`] gives: its entry in `phases` (keyed by
/// the NTCIP phase number, [`SignalPlan::phase_number`]), or else the defaults here — minimum
/// and maximum green as given, `yellow_steps` of yellow change and the rest of
/// `clearance_steps` as red clearance. The defaults are the benchmark's (and the paper's):
/// 5 s of clearance, logged as 3 s yellow change + 2 s red clearance, no minimum or maximum
/// green.
#[derive(Debug, Clone, PartialEq)]
pub struct SignalConfig {
    /// Steps of the last clearance phase between two greens, after which the next green
    /// starts (5: the benchmark's phase 0); 0 switches greens directly. See [`SignalPlan`].
    pub clearance_steps: u32,
    /// Of `clearance_steps`, the steps that are yellow change (3); the rest is red clearance.
    pub yellow_steps: u32,
    /// A change request is held until the green has lasted this many steps (off).
    pub min_green_steps: Option<u32>,
    /// After this many steps of the same green the signal moves on to the next of its
    /// controller's greens ([`SignalPlan::greens`]: 1→2→3→4 on the benchmark) by itself (off).
    pub max_green_steps: Option<u32>,
    /// The green every signal starts in (1), when it is one of the signal's greens; otherwise
    /// the signal starts in its first green.
    pub initial_phase: usize,
    /// Per NTCIP phase number: that phase's own timing, in place of the defaults above.
    pub phases: std::collections::BTreeMap<u32, PhaseTiming>,
}

impl Default for SignalConfig {
    fn default() -> Self {
        SignalConfig {
            clearance_steps: 5,
            yellow_steps: 3,
            min_green_steps: None,
            max_green_steps: None,
            initial_phase: 1,
            phases: std::collections::BTreeMap::new(),
        }
    }
}

impl SignalConfig {
    /// The defaults under steps of `interval` seconds: the 5 s clearance and its 3 s yellow in
    /// whole steps (at least one); the rest as [`SignalConfig::default`]. At `interval` 1 it is
    /// the default.
    pub fn for_interval(interval: f64) -> Self {
        let clearance_steps = whole_steps(5.0, interval);
        Self {
            clearance_steps,
            yellow_steps: whole_steps(3.0, interval).min(clearance_steps),
            ..Self::default()
        }
    }

    /// The timing of the phase numbered `number` (NTCIP, 1-based; `None`: a phase without a
    /// number, which gets the defaults).
    pub fn timing(&self, number: Option<u32>) -> PhaseTiming {
        if let Some(t) = number.and_then(|n| self.phases.get(&n)) {
            return *t;
        }
        let yellow = self.yellow_steps.min(self.clearance_steps);
        PhaseTiming {
            min_green_steps: self.min_green_steps,
            max_green_steps: self.max_green_steps,
            yellow_steps: yellow,
            red_clearance_steps: self.clearance_steps - yellow,
        }
    }

    /// The shortest clearance any phase runs (the conflict monitor's window).
    pub fn shortest_clearance_steps(&self) -> u32 {
        self.phases
            .values()
            .map(PhaseTiming::clearance_steps)
            .fold(self.clearance_steps, u32::min)
    }
}

/// Steps of `seconds` at `interval` seconds a step: rounded, at least one for a positive
/// time, 0 for 0 (a timing of the signal side given in seconds).
pub fn steps_of_seconds(seconds: f64, interval: f64) -> u32 {
    if seconds <= 0.0 {
        0
    } else {
        whole_steps(seconds, interval)
    }
}

/// `seconds` in whole steps of `interval` seconds, rounded, at least one.
fn whole_steps(seconds: f64, interval: f64) -> u32 {
    let s = (seconds / interval).round();
    if s.is_finite() && s >= 1.0 {
        s.min(f64::from(u32::MAX)) as u32
    } else {
        1
    }
}

/// What a signal shows and has been asked for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct SignalState {
    /// The current (or, during clearance, the previous) green phase.
    pub current_green: usize,
    /// Phase 0 is showing between two greens.
    pub in_clearance: bool,
    /// The phase last requested.
    pub requested: usize,
    /// Steps spent in the current state (green or clearance).
    pub elapsed_steps: u32,
}

/// The plan a signal runs between the greens its controller chooses: which phases are green,
/// and which clearance phases it shows when it leaves each green.
///
/// Leaving a green, the signal shows the clearance phases that follow it in roadnet order (up
/// to the next green phase, cyclically) — Cologne's 3 s and 6 s phases that keep part of the
/// green running, then its all-red — or, when a green is followed directly by another green,
/// the roadnet's first clearance phase that serves no controlled movement (the benchmark's
/// phase 0). The partial clearances last their roadnet `time`; the last clearance phase, after
/// which the next green starts, lasts [`SignalConfig::clearance_steps`]. A roadnet without any
/// clearance phase switches greens directly (the monitor counts what that does).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SignalPlan {
    greens: Vec<usize>,
    all_greens: Vec<usize>,
    leave: Vec<Vec<usize>>,
    clearance: Vec<bool>,
    steps: Vec<u32>,
}

impl SignalPlan {
    /// The plan of an intersection whose controllers choose among `greens` (cycle order),
    /// whose phases are `phases` (the junction's classification) and whose step is `interval`
    /// seconds long.
    pub fn new(greens: Vec<usize>, phases: &[JunctionPhase], interval: f64) -> Self {
        let n = phases.len();
        let clearance: Vec<bool> = phases
            .iter()
            .map(|p| p.kind == PhaseKind::Clearance)
            .collect();
        let all_greens: Vec<usize> = (0..n).filter(|&p| !clearance[p]).collect();
        let empty = (0..n).find(|&p| clearance[p] && phases[p].movements.is_empty());
        let leave = (0..n)
            .map(|p| {
                if clearance[p] {
                    return Vec::new();
                }
                let after: Vec<usize> = (1..n)
                    .map(|k| (p + k) % n)
                    .take_while(|&q| clearance[q])
                    .collect();
                if after.is_empty() {
                    empty.into_iter().collect()
                } else {
                    after
                }
            })
            .collect();
        let steps = phases
            .iter()
            .map(|p| whole_steps(p.time, interval))
            .collect();
        Self {
            greens,
            all_greens,
            leave,
            clearance,
            steps,
        }
    }

    /// The green phases a controller chooses among, in cycle order.
    pub fn greens(&self) -> &[usize] {
        &self.greens
    }

    /// Every green phase of the roadnet, in roadnet order (the signal's own fixed plan cycles
    /// through these; a request may name any of them).
    pub fn all_greens(&self) -> &[usize] {
        &self.all_greens
    }

    /// The NTCIP phase number of green `p`: its place among [`SignalPlan::all_greens`],
    /// from 1 (on the benchmark it equals the roadnet index: phases 1–8 are 1–8); `None` for a
    /// clearance phase.
    pub fn phase_number(&self, p: usize) -> Option<u32> {
        self.all_greens
            .iter()
            .position(|&g| g == p)
            .map(|k| k as u32 + 1)
    }

    /// True when phase `p` is a clearance phase.
    pub fn is_clearance(&self, p: usize) -> bool {
        self.clearance.get(p).copied().unwrap_or(false)
    }

    /// The clearance phases shown when leaving green `p`, in order.
    pub fn clearance_after(&self, p: usize) -> &[usize] {
        self.leave.get(p).map_or(&[], Vec::as_slice)
    }

    /// The green after `p` in `greens`, cyclically (the first when `p` is not among them).
    pub fn next_green(&self, p: usize) -> usize {
        next_in(&self.greens, p)
    }

    /// Steps phase `p` lasts in the roadnet's own plan (at least 1).
    pub fn steps(&self, p: usize) -> u32 {
        self.steps.get(p).copied().unwrap_or(1)
    }

    /// Steps stage `k` of the clearance after green `p` lasts under `cfg`: a partial clearance
    /// its roadnet time, the last one green `p`'s yellow change and red clearance.
    fn stage_steps(&self, p: usize, k: usize, cfg: &SignalConfig) -> u32 {
        let seq = self.clearance_after(p);
        if k + 1 >= seq.len() {
            self.timing(p, cfg).clearance_steps()
        } else {
            self.steps(seq[k])
        }
    }

    /// The clearance shown when leaving green `p` under `cfg`: each phase and its steps.
    pub fn clearance_stages(&self, p: usize, cfg: &SignalConfig) -> Vec<(usize, u32)> {
        self.clearance_after(p)
            .iter()
            .enumerate()
            .map(|(k, &q)| (q, self.stage_steps(p, k, cfg)))
            .collect()
    }

    /// Green `p`'s timing under `cfg`.
    pub fn timing(&self, p: usize, cfg: &SignalConfig) -> PhaseTiming {
        cfg.timing(self.phase_number(p))
    }

    /// The steps a change away from green `p` runs clearance phases, under `cfg`.
    pub fn clearance_steps_after(&self, p: usize, cfg: &SignalConfig) -> u32 {
        let seq = self.clearance_after(p);
        if self.timing(p, cfg).clearance_steps() == 0 || seq.is_empty() {
            return 0;
        }
        (0..seq.len())
            .map(|k| self.stage_steps(p, k, cfg))
            .fold(0, u32::saturating_add)
    }
}

/// The element after `p` in `list`, cyclically; the first when `p` is not in it.
pub(crate) fn next_in(list: &[usize], p: usize) -> usize {
    match list.iter().position(|&g| g == p) {
        Some(k) => list[(k + 1) % list.len()],
        None => list.first().copied().unwrap_or(p),
    }
}

/// One intersection's state machine.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub(crate) struct SignalMachine {
    pub state: SignalState,
    /// Off after `set_raw_phase` or in built-in-timer mode.
    pub on: bool,
    pub num_phases: usize,
    pub plan: SignalPlan,
    /// The clearance phase of [`SignalPlan::clearance_after`] now showing, and the elapsed
    /// steps when it began.
    stage: (usize, u32),
    /// What ended the last green.
    pub last_termination: Termination,
}

/// What ended a green (the hi-res log's 5 and 6).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Termination {
    /// A request of the controller (or of the signal's own plan): a force off.
    ForceOff,
    /// The phase's maximum green: a max out.
    MaxOut,
}

impl SignalMachine {
    /// A machine in `initial` when it is one of the plan's greens, else in its first green.
    pub fn new(initial: usize, num_phases: usize, plan: SignalPlan) -> Self {
        let initial = if plan.greens.contains(&initial) || plan.greens.is_empty() {
            initial
        } else {
            plan.greens[0]
        };
        SignalMachine {
            state: SignalState {
                current_green: initial,
                in_clearance: false,
                requested: initial,
                elapsed_steps: 0,
            },
            on: true,
            num_phases,
            plan,
            stage: (0, 0),
            last_termination: Termination::ForceOff,
        }
    }

    /// Runs before an engine step; returns the engine phase to set, if it changes.
    pub fn before_step(&mut self, cfg: &SignalConfig) -> Option<usize> {
        let s = &mut self.state;
        if !s.in_clearance {
            let timing = self.plan.timing(s.current_green, cfg);
            let mut max_out = false;
            if let Some(max) = timing.max_green_steps
                && s.requested == s.current_green
                && s.elapsed_steps >= max
                && self.plan.greens.len() > 1
            {
                s.requested = self.plan.next_green(s.current_green);
                max_out = true;
            }
            let held = timing.min_green_steps.is_some_and(|m| s.elapsed_steps < m);
            if s.requested != s.current_green && !held {
                self.last_termination = if max_out {
                    Termination::MaxOut
                } else {
                    Termination::ForceOff
                };
                s.elapsed_steps = 0;
                let seq = self.plan.clearance_after(s.current_green);
                if timing.clearance_steps() == 0 || seq.is_empty() {
                    s.current_green = s.requested;
                    return Some(s.requested);
                }
                s.in_clearance = true;
                self.stage = (0, 0);
                return Some(seq[0]);
            }
        } else {
            let seq = self.plan.clearance_after(s.current_green);
            let (k, began) = self.stage;
            let last = k + 1 >= seq.len();
            if s.elapsed_steps - began >= self.plan.stage_steps(s.current_green, k, cfg) {
                if last {
                    s.current_green = s.requested;
                    s.in_clearance = false;
                    s.elapsed_steps = 0;
                    return Some(s.requested);
                }
                self.stage = (k + 1, s.elapsed_steps);
                return Some(seq[k + 1]);
            }
        }
        None
    }

    /// Runs after the engine step.
    pub fn after_step(&mut self) {
        self.state.elapsed_steps = self.state.elapsed_steps.saturating_add(1);
    }

    /// Records a raw phase set from outside (the machine is then off).
    pub fn raw(&mut self, phase: usize, shown: usize) {
        self.on = false;
        if phase != shown {
            self.state.elapsed_steps = 0;
        }
        self.state.in_clearance = self.plan.is_clearance(phase);
        if !self.state.in_clearance {
            self.state.current_green = phase;
            self.state.requested = phase;
        }
    }
}

/// Cabinet-style conflict monitor of one intersection.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct MonitorUnit {
    intersection: u32,
    /// Per local roadLink: not green in every phase.
    protected: Vec<bool>,
    /// Per local roadLink: the conflicting protected roadLinks.
    conflicts: Vec<Vec<usize>>,
    last_green: Vec<Option<u64>>,
    prev_phase: usize,
}

/// Counts conflicting greens that start without a full clearance.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub(crate) struct Monitor {
    units: Vec<MonitorUnit>,
    window: u64,
    /// Violations so far (one per intersection and step at which any offending green starts).
    pub violations: u64,
}

impl Monitor {
    /// A restored monitor (an archive) fits `initial`'s intersections.
    pub(crate) fn fits(&self, initial: &Monitor) -> bool {
        self.window == initial.window
            && self.units.len() == initial.units.len()
            && self.units.iter().zip(&initial.units).all(|(a, b)| {
                a.intersection == b.intersection
                    && a.protected == b.protected
                    && a.conflicts == b.conflicts
                    && a.last_green.len() == b.last_green.len()
            })
    }

    pub fn new(net: &RoadNet, signals: &[u32], initial: &[u32], clearance_steps: u32) -> Monitor {
        let units = signals
            .iter()
            .zip(initial)
            .map(|(&i, &p)| {
                let it = &net.intersections[i as usize];
                let n = it.road_links.len();
                let protected: Vec<bool> = (0..n)
                    .map(|r| !it.phases.iter().all(|ph| ph.green[r]))
                    .collect();
                let mut conflicts = vec![Vec::new(); n];
                for (ra, &ga) in it.road_links.iter().enumerate() {
                    for (rb, &gb) in it.road_links.iter().enumerate() {
                        if ra == rb || !protected[ra] || !protected[rb] {
                            continue;
                        }
                        let lb = &net.road_links[gb as usize].links;
                        let conflict = net.road_links[ga as usize].links.iter().any(|&la| {
                            net.links[la as usize].crosses.iter().any(|c| {
                                let cr = &net.crosses[c.cross as usize];
                                let other = cr.links[1 - c.side as usize];
                                let degenerate = cr.dist[0].abs() < 1e-9 && cr.dist[1].abs() < 1e-9;
                                lb.contains(&other) && !degenerate
                            })
                        });
                        if conflict {
                            conflicts[ra].push(rb);
                        }
                    }
                }
                MonitorUnit {
                    intersection: i,
                    protected,
                    conflicts,
                    last_green: vec![None; n],
                    prev_phase: p as usize,
                }
            })
            .collect();
        Monitor {
            units,
            window: u64::from(clearance_steps),
            violations: 0,
        }
    }

    /// Looks at the phases in force for engine step `step`.
    pub fn observe(&mut self, net: &RoadNet, step: u64, phase: &[u32]) {
        for u in &mut self.units {
            let it = &net.intersections[u.intersection as usize];
            let now = phase[u.intersection as usize] as usize;
            if now == u.prev_phase {
                continue;
            }
            let before = &it.phases[u.prev_phase].green;
            if step > 0 {
                for (r, &g) in before.iter().enumerate() {
                    if g {
                        u.last_green[r] = Some(step - 1);
                    }
                }
            }
            let after = &it.phases[now].green;
            let mut bad = false;
            for r in 0..after.len() {
                if after[r] && !before[r] && u.protected[r] {
                    // A conflict green in the new phase too runs beside it by the plan's
                    // design (a permitted turn), not without a clearance.
                    for &q in u.conflicts[r].iter().filter(|&&q| !after[q]) {
                        if let Some(s) = u.last_green[q]
                            && step - s <= self.window
                        {
                            bad = true;
                        }
                    }
                }
            }
            if bad {
                self.violations += 1;
            }
            u.prev_phase = now;
        }
    }
}
