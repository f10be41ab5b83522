//! Intersection layouts: what a controller of one signalised intersection sees — its entering
//! and exiting lanes, where each entering lane's movements lead, the lanes each phase serves,
//! the green phases it may choose and the signal plan that runs between them. Any shape
//! CityFlow describes: the phases are classified by [`crate::junction`]'s one rule.
//!
//! ## Lane order and phase set
//!
//! - An intersection of the benchmark's shape — four roads entering and four leaving, one
//!   heading each way, three lanes each — keeps the benchmark order: W, E, N, S approach ×
//!   lane 0 (left), 1 (through), 2 (right) (W is the road entering heading east), and the
//!   exiting roads heading east, west, south, north. Its controllers choose among phases 1–4,
//!   the reference protocol's phase set (CITYFLOW_MODEL.md, "Reference protocol"); phases 5–8
//!   of the benchmark files are not used, as in the paper.
//! - Any other intersection lists its roads' lanes in the intersection's `roads` order, and its
//!   controllers choose among all its green phases, in roadnet order.
//!
//! A phase *serves* an entering lane when one of the lane's links belongs to a controlled
//! movement (one not green in every phase) that is green in the phase. An entering lane's
//! downstream lanes are every lane of the roads its links lead to.

use crate::error::LayoutError;
use crate::junction::{Junction, LaneInfo, PhaseKind, info, junction, road_order};
use crate::roadnet::RoadNet;
use crate::signal::SignalPlan;

/// The lanes of one signalised intersection as controllers see them.
#[derive(Debug, Clone, PartialEq)]
pub struct IntersectionLayout {
    /// Intersection id.
    pub id: String,
    /// Entering lanes (the module's lane order).
    pub entering: Vec<LaneInfo>,
    /// Exiting lanes (the module's lane order).
    pub exiting: Vec<LaneInfo>,
    /// Per entering lane: indices into `exiting` of the lanes of the roads its links lead to.
    pub downstream: Vec<Vec<usize>>,
    /// Per roadnet phase: the entering lanes it serves.
    pub phase_lanes: Vec<Vec<usize>>,
    /// Phases in the roadnet (green and clearance).
    pub num_phases: usize,
    /// The green phases a controller chooses among, in cycle order, and the clearances the
    /// signal runs between them.
    pub plan: SignalPlan,
}

/// A layout with the global lane indices behind it.
#[derive(Debug, Clone)]
pub(crate) struct Layout {
    pub public: IntersectionLayout,
    pub entering: Vec<u32>,
    pub exiting: Vec<u32>,
}

/// Heading slot of a direction: 0 east, 1 west, 2 south, 3 north.
fn heading(dx: f64, dy: f64) -> usize {
    if dx.abs() >= dy.abs() {
        if dx > 0.0 { 0 } else { 1 }
    } else if dy < 0.0 {
        2
    } else {
        3
    }
}

/// The entering and exiting lanes of intersection `i` in the benchmark order, if it has the
/// benchmark's shape (one road entering and one leaving per heading, three lanes each).
pub(crate) fn benchmark_order(net: &RoadNet, i: u32) -> Option<(Vec<u32>, Vec<u32>)> {
    let mut entering_roads = [None::<u32>; 4];
    let mut exiting_roads = [None::<u32>; 4];
    for (r, road) in net.roads.iter().enumerate() {
        let n = road.points.len();
        if road.end == i {
            let d = road.points[n - 1] - road.points[n - 2];
            if entering_roads[heading(d.x, d.y)]
                .replace(r as u32)
                .is_some()
            {
                return None;
            }
        }
        if road.start == i {
            let d = road.points[1] - road.points[0];
            if exiting_roads[heading(d.x, d.y)].replace(r as u32).is_some() {
                return None;
            }
        }
    }
    let lanes = |slots: [Option<u32>; 4]| -> Option<Vec<u32>> {
        let mut out = Vec::with_capacity(12);
        for r in slots {
            let road = &net.roads[r? as usize];
            if road.n_lanes != 3 {
                return None;
            }
            out.extend(road.lanes());
        }
        Some(out)
    };
    Some((lanes(entering_roads)?, lanes(exiting_roads)?))
}

/// The layout of intersection `i` under steps of `interval` seconds, or why a controller has
/// nothing to decide there.
pub(crate) fn layout(net: &RoadNet, i: u32, interval: f64) -> Result<Layout, LayoutError> {
    let it = &net.intersections[i as usize];
    let fail = |reason: String| LayoutError {
        intersection: it.id.clone(),
        reason,
    };
    let j = junction(net, i);
    if let Some(why) = j.uncontrolled {
        return Err(fail(why));
    }
    let benchmark = benchmark_order(net, i);
    let (entering, exiting) = benchmark.clone().unwrap_or_else(|| road_order(net, i));
    // The protocol numbers a layout's lanes in a byte.
    let most = fuzzylight_proto::SensorLayout::MAX_LANES;
    if entering.len() + exiting.len() > most {
        return Err(fail(format!(
            "{} entering and {} exiting lanes; a layout holds at most {most} in all",
            entering.len(),
            exiting.len()
        )));
    }
    if it.phases.len() > usize::from(u8::MAX) {
        return Err(fail(format!(
            "{} phases; a layout holds at most {}",
            it.phases.len(),
            u8::MAX
        )));
    }
    // Controlled movements by their global roadLink index.
    let controlled = |road_link: u32| {
        let rl = &net.road_links[road_link as usize];
        j.movements
            .iter()
            .any(|m| m.index == rl.index as usize && !m.always_green)
    };
    let mut downstream = Vec::with_capacity(entering.len());
    for &lane in &entering {
        let l = &net.lanes[lane as usize];
        let mut roads: Vec<u32> = Vec::new();
        for &k in &l.links {
            let to = net.lanes[net.links[k as usize].end_lane as usize].road;
            if !roads.contains(&to) {
                roads.push(to);
            }
        }
        let down: Vec<usize> = (0..exiting.len())
            .filter(|&x| roads.contains(&net.lanes[exiting[x] as usize].road))
            .collect();
        downstream.push(down);
    }
    let phase_lanes: Vec<Vec<usize>> = it
        .phases
        .iter()
        .map(|ph| {
            (0..entering.len())
                .filter(|&e| {
                    net.lanes[entering[e] as usize].links.iter().any(|&k| {
                        let g = net.links[k as usize].road_link;
                        let rl = &net.road_links[g as usize];
                        controlled(g) && ph.green.get(rl.index as usize) == Some(&true)
                    })
                })
                .collect()
        })
        .collect();
    let protocol = [1, 2, 3, 4];
    let benchmark_phases = benchmark.is_some()
        && it.phases.len() > 4
        && protocol
            .iter()
            .all(|&p| j.phases[p].kind == PhaseKind::Green && phase_lanes[p].len() == 2);
    let greens: Vec<usize> = if benchmark_phases {
        protocol.to_vec()
    } else {
        j.green_phases()
    };
    let plan = SignalPlan::new(greens, &j.phases, interval);
    Ok(Layout {
        public: IntersectionLayout {
            id: it.id.clone(),
            entering: entering.iter().map(|&l| info(net, l)).collect(),
            exiting: exiting.iter().map(|&l| info(net, l)).collect(),
            downstream,
            phase_lanes,
            num_phases: it.phases.len(),
            plan,
        },
        entering,
        exiting,
    })
}

/// A junction and what its controllers choose among.
#[derive(Debug, Clone, PartialEq)]
pub struct JunctionReport {
    /// The junction.
    pub junction: Junction,
    /// The green phases a controller chooses among (this module's phase set), or why no
    /// controller takes the intersection (it then runs its own plan).
    pub controller_phases: Result<Vec<usize>, String>,
}

/// The junctions of every signalised (non-virtual) intersection of a roadnet file's text, in
/// file order; `file` names it in errors. No flow file needed: `fuzzylight layout`.
pub fn junctions_of(
    roadnet_json: &str,
    file: &str,
) -> Result<Vec<JunctionReport>, crate::LoadError> {
    let net = RoadNet::from_json(roadnet_json, file)?;
    Ok((0..net.intersections.len() as u32)
        .filter(|&i| !net.intersections[i as usize].is_virtual)
        .map(|i| JunctionReport {
            junction: junction(&net, i),
            controller_phases: layout(&net, i, 1.0)
                .map(|l| l.public.plan.greens().to_vec())
                .map_err(|e| e.reason),
        })
        .collect())
}
