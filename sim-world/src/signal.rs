//! Signals: the per-intersection state machine that runs every phase change itself (green → clearance → green, with optional minimum and maximum greens), and the independent clearance monitor.

use crate::roadnet::RoadNet;

/// How the signal side times changes.
#[derive(Debug, Clone, PartialEq)]
pub struct SignalConfig {
    /// Steps of phase 0 between two greens (5).
    pub clearance_steps: u32,
    /// A change request is held until the green has lasted this many steps (off).
    pub min_green_steps: Option<u32>,
    /// After this many steps of the same green the signal moves on to the next phase in the
    /// order 1→2→3→4 by itself (off).
    pub max_green_steps: Option<u32>,
    /// The green every signal starts in (1).
    pub initial_phase: usize,
}

impl Default for SignalConfig {
    fn default() -> Self {
        SignalConfig {
            clearance_steps: 5,
            min_green_steps: None,
            max_green_steps: None,
            initial_phase: 1,
        }
    }
}

/// What a signal shows and has been asked for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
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

/// One intersection's state machine.
#[derive(Debug, Clone)]
pub(crate) struct SignalMachine {
    pub state: SignalState,
    /// Off after `set_raw_phase` or in built-in-timer mode.
    pub on: bool,
    pub num_phases: usize,
}

impl SignalMachine {
    pub fn new(initial: usize, num_phases: usize) -> Self {
        SignalMachine {
            state: SignalState {
                current_green: initial,
                in_clearance: false,
                requested: initial,
                elapsed_steps: 0,
            },
            on: true,
            num_phases,
        }
    }

    /// Runs before an engine step; returns the engine phase to set, if it changes.
    pub fn before_step(&mut self, cfg: &SignalConfig) -> Option<usize> {
        let s = &mut self.state;
        if !s.in_clearance {
            let last = (self.num_phases.saturating_sub(1)).min(4);
            if let Some(max) = cfg.max_green_steps
                && s.requested == s.current_green
                && s.elapsed_steps >= max
                && last > 1
            {
                s.requested = if s.current_green >= last {
                    1
                } else {
                    s.current_green + 1
                };
            }
            let held = cfg.min_green_steps.is_some_and(|m| s.elapsed_steps < m);
            if s.requested != s.current_green && !held {
                s.elapsed_steps = 0;
                if cfg.clearance_steps == 0 {
                    s.current_green = s.requested;
                    return Some(s.requested);
                }
                s.in_clearance = true;
                return Some(0);
            }
        } else if s.elapsed_steps >= cfg.clearance_steps {
            s.current_green = s.requested;
            s.in_clearance = false;
            s.elapsed_steps = 0;
            return Some(s.requested);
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
        self.state.in_clearance = phase == 0;
        if phase != 0 {
            self.state.current_green = phase;
            self.state.requested = phase;
        }
    }
}

/// Cabinet-style conflict monitor of one intersection.
#[derive(Debug, Clone)]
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
#[derive(Debug, Clone)]
pub(crate) struct Monitor {
    units: Vec<MonitorUnit>,
    window: u64,
    /// Violations so far (one per intersection and step at which any offending green starts).
    pub violations: u64,
}

impl Monitor {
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
                    for &q in &u.conflicts[r] {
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
