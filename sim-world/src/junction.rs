//! Any signalised intersection as controllers will see it, derived from the roadnet alone: its
//! entering and exiting lanes, its movements (the roadLinks) and which phases serve them, each
//! phase classified as a green or a clearance phase, and — when there is nothing to decide —
//! why the intersection is left uncontrolled. IO-free.
//!
//! ## The phase rule
//!
//! A movement is **controlled** when some phase does not serve it; one green in every phase
//! (the benchmark's right turns) changes nothing between phases. A phase's *controlled set* is
//! the controlled movements it serves. A phase is a **clearance** phase when
//!
//! 1. its controlled set is empty (the benchmark's phase 0, CityFlow's example's short
//!    phases: right turns only, or nothing), or
//! 2. its controlled set is a subset (or all) of the last green phase's before it and its
//!    `time` is shorter (Cologne's 3–6 s phases after a 33 s green, which keep part of the
//!    green running while the rest stops);
//!
//! every other phase is a **green** phase. "The last green phase before it" runs through the
//! phases cyclically in roadnet order, starting from the longest phase with a non-empty
//! controlled set (the first of equals), which is green. An intersection with fewer than two
//! green phases has nothing to choose: it is simulated under its own plan and gets no
//! controller.

use crate::roadnet::{Movement, RoadNet};

/// What a phase is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PhaseKind {
    /// A phase a controller may choose.
    Green,
    /// A transition the signal inserts between greens.
    Clearance,
}

/// One movement (roadLink) of an intersection.
#[derive(Debug, Clone, PartialEq)]
pub struct JunctionMovement {
    /// Index among the intersection's roadLinks (what phases name).
    pub index: usize,
    /// Left, straight or right.
    pub kind: Movement,
    /// The road it comes from.
    pub from_road: String,
    /// The road it goes to.
    pub to_road: String,
    /// Indices into [`Junction::entering`] of the lanes it starts from.
    pub lanes: Vec<usize>,
    /// Indices into [`Junction::exiting`] of the lanes it ends on.
    pub exits: Vec<usize>,
    /// Green in every phase (and so no controller's business).
    pub always_green: bool,
}

/// One phase of an intersection's roadnet plan.
#[derive(Debug, Clone, PartialEq)]
pub struct JunctionPhase {
    /// Index in the roadnet's `lightphases`.
    pub index: usize,
    /// Its `time` in the roadnet (the built-in plan's duration), s.
    pub time: f64,
    /// Green or clearance, by the module's rule.
    pub kind: PhaseKind,
    /// The controlled movements it serves (indices into [`Junction::movements`]).
    pub movements: Vec<usize>,
    /// Why it is a clearance phase (empty for a green phase).
    pub why: &'static str,
}

/// A signalised intersection of any shape.
#[derive(Debug, Clone, PartialEq)]
pub struct Junction {
    /// Intersection id.
    pub id: String,
    /// Every lane of every road ending here, road by road in the intersection's `roads` order.
    pub entering: Vec<LaneInfo>,
    /// Every lane of every road starting here, in the same order.
    pub exiting: Vec<LaneInfo>,
    /// Its roadLinks, in file order.
    pub movements: Vec<JunctionMovement>,
    /// Its phases, in file order.
    pub phases: Vec<JunctionPhase>,
    /// `None` when a controller has something to decide here; else why not.
    pub uncontrolled: Option<String>,
}

impl Junction {
    /// The indices of the green phases.
    pub fn green_phases(&self) -> Vec<usize> {
        self.phases
            .iter()
            .filter(|p| p.kind == PhaseKind::Green)
            .map(|p| p.index)
            .collect()
    }

    /// Entering lanes that no controlled movement starts from.
    pub fn idle_lanes(&self) -> Vec<usize> {
        (0..self.entering.len())
            .filter(|l| {
                !self
                    .movements
                    .iter()
                    .any(|m| !m.always_green && m.lanes.contains(l))
            })
            .collect()
    }
}

const EMPTY: &str = "serves no controlled movement (only movements green in every phase, or none)";
const WITHIN: &str = "keeps some or all of the last green phase's movements, for a shorter time";

/// The junction of intersection `i` (a signalised one: not virtual).
pub fn junction(net: &RoadNet, i: u32) -> Junction {
    let it = &net.intersections[i as usize];
    let (entering, exiting) = road_order(net, i);
    let position = |list: &[u32], lane: u32| list.iter().position(|&x| x == lane);
    let movements: Vec<JunctionMovement> = it
        .road_links
        .iter()
        .map(|&g| {
            let rl = &net.road_links[g as usize];
            let mut lanes = Vec::new();
            let mut exits = Vec::new();
            for &k in &rl.links {
                let link = &net.links[k as usize];
                if let Some(p) = position(&entering, link.start_lane)
                    && !lanes.contains(&p)
                {
                    lanes.push(p);
                }
                if let Some(p) = position(&exiting, link.end_lane)
                    && !exits.contains(&p)
                {
                    exits.push(p);
                }
            }
            lanes.sort_unstable();
            exits.sort_unstable();
            let index = rl.index as usize;
            JunctionMovement {
                index,
                kind: rl.movement,
                from_road: net.roads[rl.start_road as usize].id.clone(),
                to_road: net.roads[rl.end_road as usize].id.clone(),
                lanes,
                exits,
                always_green: !it.phases.is_empty()
                    && it.phases.iter().all(|p| p.green.get(index) == Some(&true)),
            }
        })
        .collect();
    let served = |p: usize| -> Vec<usize> {
        movements
            .iter()
            .enumerate()
            .filter(|(_, m)| !m.always_green && it.phases[p].green.get(m.index) == Some(&true))
            .map(|(k, _)| k)
            .collect()
    };
    let n = it.phases.len();
    let sets: Vec<Vec<usize>> = (0..n).map(served).collect();
    let time = |p: usize| it.phases[p].time;
    let mut kinds = vec![(PhaseKind::Clearance, EMPTY); n];
    let anchor = (0..n)
        .filter(|&p| !sets[p].is_empty())
        .fold(None, |best: Option<usize>, p| match best {
            Some(b) if time(b) >= time(p) => Some(b),
            _ => Some(p),
        });
    if let Some(anchor) = anchor {
        let mut last_green = anchor;
        kinds[anchor] = (PhaseKind::Green, "");
        for q in (1..n).map(|k| (anchor + k) % n) {
            if sets[q].is_empty() {
                continue;
            }
            let within = sets[q].iter().all(|m| sets[last_green].contains(m));
            if within && time(q) < time(last_green) {
                kinds[q] = (PhaseKind::Clearance, WITHIN);
            } else {
                kinds[q] = (PhaseKind::Green, "");
                last_green = q;
            }
        }
    }
    let phases: Vec<JunctionPhase> = (0..n)
        .map(|p| JunctionPhase {
            index: p,
            time: time(p),
            kind: kinds[p].0,
            movements: sets[p].clone(),
            why: kinds[p].1,
        })
        .collect();
    let greens = phases.iter().filter(|p| p.kind == PhaseKind::Green).count();
    let uncontrolled = if movements.is_empty() {
        Some("it has no movements (roadLinks)".to_owned())
    } else if n == 0 {
        Some("its traffic light has no phases".to_owned())
    } else if n == 1 {
        Some(format!(
            "a single phase ({} s): nothing to choose",
            it.phases[0].time
        ))
    } else if greens < 2 {
        Some(format!(
            "{} green phase{} ({} phases in all): nothing to choose",
            greens,
            if greens == 1 { "" } else { "s" },
            n
        ))
    } else {
        None
    };
    Junction {
        id: it.id.clone(),
        entering: entering.iter().map(|&l| info(net, l)).collect(),
        exiting: exiting.iter().map(|&l| info(net, l)).collect(),
        movements,
        phases,
        uncontrolled,
    }
}

/// A watched lane.
#[derive(Debug, Clone, PartialEq)]
pub struct LaneInfo {
    /// Lane id.
    pub lane_id: String,
    /// Trimmed lane length `L`.
    pub length: f64,
    /// Untrimmed distance between the road's end points.
    pub road_length: f64,
    /// Speed limit.
    pub max_speed: f64,
}

/// A lane as controllers see it.
pub(crate) fn info(net: &RoadNet, lane: u32) -> LaneInfo {
    let l = &net.lanes[lane as usize];
    LaneInfo {
        lane_id: l.id.clone(),
        length: l.length,
        road_length: net.roads[l.road as usize].end_to_end_length(),
        max_speed: l.max_speed,
    }
}

/// The lanes of intersection `i` in its `roads` order: entering, exiting.
pub(crate) fn road_order(net: &RoadNet, i: u32) -> (Vec<u32>, Vec<u32>) {
    let it = &net.intersections[i as usize];
    let mut entering = Vec::new();
    let mut exiting = Vec::new();
    for &r in &it.roads {
        let road = &net.roads[r as usize];
        if road.end == i {
            entering.extend(road.lanes());
        }
        if road.start == i {
            exiting.extend(road.lanes());
        }
    }
    (entering, exiting)
}
