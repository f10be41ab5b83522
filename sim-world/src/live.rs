//! What the live dashboard shows, derived from the world step by step (IO-free; the world
//! node serves it, `node/dashboard.rs`).
//!
//! Per signal: the phase it shows (the roadnet phase index and, for a green, its phase number
//! in the event log, docs/EVENT_LOG.md), its queues per approach (waiting vehicles, speed
//! below 0.1 m/s as CityFlow's `get_lane_waiting_vehicle_count`, summed over the entering lanes
//! of each incoming road), what its side knows of the controller (link and fallback), and a
//! split monitor built from the hi-res event log: per phase number, the last greens' durations
//! (from "phase begin green", code 1, to "green termination", code 7) and how they ended (gap
//! out 4, max out 5, force off 6).

use std::collections::BTreeMap;

use serde::Serialize;

use crate::event_log::{EventLog, EventLogConfig, EventRecord, code};
use crate::observation::IntersectionObservation;
use crate::signal_side::{ControllerView, SignalSides};
use crate::world::World;

/// Greens kept per phase in the split monitor.
pub const SPLITS_KEPT: usize = 12;

/// One approach's queue.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Queue {
    /// The incoming road's id.
    pub road: String,
    /// Waiting vehicles on its entering lanes.
    pub waiting: u32,
}

/// One phase's splits.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct PhaseSplits {
    /// The last greens' durations, s, oldest first.
    pub greens_s: Vec<f64>,
    /// Greens ended by gap out (4), max out (5) and force off (6), over the run.
    pub gap_out: u32,
    /// See `gap_out`.
    pub max_out: u32,
    /// See `gap_out`.
    pub force_off: u32,
}

/// One signal as the dashboard shows it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SignalView {
    /// Signal index (the protocol's intersection id).
    pub index: u32,
    /// The roadnet's intersection id.
    pub id: String,
    /// The roadnet phase the signal shows.
    pub phase: usize,
    /// The phase number of the green it shows (0 during a clearance).
    pub phase_number: u32,
    /// A clearance (yellow change or red clearance) is showing.
    pub in_clearance: bool,
    /// Queues per approach, in the order of the intersection's entering roads.
    pub queues: Vec<Queue>,
    /// What the signal's side knows of its controller.
    pub controller: ControllerView,
    /// The split monitor, by phase number.
    pub splits: BTreeMap<u32, PhaseSplits>,
}

/// The whole view at one step.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Snapshot {
    /// The world's step count (the step the world is at after the step's update).
    pub step: u64,
    /// Simulated time, s.
    pub time: f64,
    /// Vehicles running.
    pub vehicles: usize,
    /// Every signal.
    pub signals: Vec<SignalView>,
}

/// Per signal: the green that began and when, and the splits so far.
#[derive(Debug, Clone, Default)]
struct Splits {
    green_began: BTreeMap<u16, i64>,
    phases: BTreeMap<u32, PhaseSplits>,
}

/// The live view of a world's signals.
#[derive(Debug, Clone)]
pub struct LiveView {
    log: EventLog,
    /// Per signal: (road id, positions in the layout's entering lanes).
    approaches: Vec<Vec<(String, Vec<usize>)>>,
    splits: Vec<Splits>,
    obs: IntersectionObservation,
}

impl LiveView {
    /// A view of `world`'s signals from its current step on.
    pub fn new(world: &World) -> Self {
        let net = world.roadnet();
        let approaches = (0..world.signals().len())
            .map(|i| {
                let mut roads: Vec<(String, Vec<usize>)> = Vec::new();
                for (k, &lane) in world.entering_lanes(i).iter().enumerate() {
                    let road = &net.roads[net.lanes[lane as usize].road as usize].id;
                    match roads.iter_mut().find(|(r, _)| r == road) {
                        Some((_, ks)) => ks.push(k),
                        None => roads.push((road.clone(), vec![k])),
                    }
                }
                roads
            })
            .collect();
        Self {
            log: EventLog::new(world, EventLogConfig::default()),
            approaches,
            splits: vec![Splits::default(); world.signals().len()],
            obs: IntersectionObservation::default(),
        }
    }

    /// After each world step.
    pub fn after_step(&mut self, world: &World) {
        self.log.after_step(world);
        let ready = self.log.take_ready(world);
        self.take(&ready);
    }

    fn take(&mut self, records: &[EventRecord]) {
        for r in records {
            let Some(s) = self.splits.get_mut(r.signal as usize) else {
                continue;
            };
            let phase = u32::from(r.param);
            match r.code {
                code::PHASE_BEGIN_GREEN => {
                    s.green_began.insert(r.param, r.time_ms);
                }
                code::GREEN_TERMINATION => {
                    if let Some(began) = s.green_began.remove(&r.param) {
                        let greens = &mut s.phases.entry(phase).or_default().greens_s;
                        if greens.len() == SPLITS_KEPT {
                            greens.remove(0);
                        }
                        greens.push((r.time_ms - began) as f64 / 1000.0);
                    }
                }
                code::GAP_OUT => s.phases.entry(phase).or_default().gap_out += 1,
                code::MAX_OUT => s.phases.entry(phase).or_default().max_out += 1,
                code::FORCE_OFF => s.phases.entry(phase).or_default().force_off += 1,
                _ => {}
            }
        }
    }

    /// The view now.
    pub fn snapshot(&mut self, world: &World, sides: &SignalSides) -> Snapshot {
        let mut signals = Vec::with_capacity(self.approaches.len());
        for (i, roads) in self.approaches.iter().enumerate() {
            world.observe(i, &mut self.obs);
            let queues = roads
                .iter()
                .map(|(road, ks)| Queue {
                    road: road.clone(),
                    waiting: ks
                        .iter()
                        .filter_map(|&k| self.obs.entering.get(k))
                        .map(|o| o.waiting)
                        .sum(),
                })
                .collect();
            let layout = &world.signals()[i];
            let state = world.signal_state(i);
            let phase = world.signal_phase(i);
            let phase_number = if state.in_clearance {
                0
            } else {
                layout.plan.phase_number(phase).unwrap_or(0)
            };
            signals.push(SignalView {
                index: i as u32,
                id: layout.id.clone(),
                phase,
                phase_number,
                in_clearance: state.in_clearance,
                queues,
                controller: sides.controller_view(i),
                splits: self.splits[i].phases.clone(),
            });
        }
        Snapshot {
            step: world.step_count(),
            time: world.time(),
            vehicles: world.running_vehicles(),
            signals,
        }
    }
}
