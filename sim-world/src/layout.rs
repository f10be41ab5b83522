//! Intersection layouts: the 12 entering and 12 exiting lanes of a 4-approach × 3-lane intersection in the fixed W, E, N, S order, their downstream lanes and the lanes each phase serves.

use crate::error::LayoutError;
use crate::roadnet::{Movement, RoadNet};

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

/// The lanes of one signalised intersection as controllers see them.
#[derive(Debug, Clone, PartialEq)]
pub struct IntersectionLayout {
    /// Intersection id.
    pub id: String,
    /// 12 lanes: W, E, N, S approach × lane 0 (left), 1 (through), 2 (right). W is the road
    /// entering heading east, E heading west, N heading south, S heading north.
    pub entering: Vec<LaneInfo>,
    /// 12 lanes: the roads leaving heading east, west, south, north × lane 0..2.
    pub exiting: Vec<LaneInfo>,
    /// Per entering lane: indices into `exiting` of the 3 lanes of the road its movement leads to.
    pub downstream: Vec<[usize; 3]>,
    /// Per roadnet phase: the entering lanes whose non-right-turn roadLink is green in it.
    pub phase_lanes: Vec<Vec<usize>>,
    /// Phases in the roadnet (including phase 0).
    pub num_phases: usize,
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

/// The layout of intersection `i`, or why it has none.
pub(crate) fn layout(net: &RoadNet, i: u32) -> Result<Layout, LayoutError> {
    let it = &net.intersections[i as usize];
    let fail = |reason: String| LayoutError {
        intersection: it.id.clone(),
        reason,
    };
    let mut entering_roads = [None::<u32>; 4];
    let mut exiting_roads = [None::<u32>; 4];
    for (r, road) in net.roads.iter().enumerate() {
        let n = road.points.len();
        if road.end == i {
            let d = road.points[n - 1] - road.points[n - 2];
            let h = heading(d.x, d.y);
            if entering_roads[h].replace(r as u32).is_some() {
                return Err(fail(format!(
                    "two entering roads head the same way (at {})",
                    road.id
                )));
            }
        }
        if road.start == i {
            let d = road.points[1] - road.points[0];
            let h = heading(d.x, d.y);
            if exiting_roads[h].replace(r as u32).is_some() {
                return Err(fail(format!(
                    "two exiting roads head the same way (at {})",
                    road.id
                )));
            }
        }
    }
    let mut entering = Vec::with_capacity(12);
    let mut exiting = Vec::with_capacity(12);
    for (slots, out, what) in [
        (&entering_roads, &mut entering, "entering"),
        (&exiting_roads, &mut exiting, "exiting"),
    ] {
        for (h, r) in slots.iter().enumerate() {
            let r = r.ok_or_else(|| {
                fail(format!(
                    "no {what} road heading {}",
                    ["east", "west", "south", "north"][h]
                ))
            })?;
            let road = &net.roads[r as usize];
            if road.n_lanes != 3 {
                return Err(fail(format!(
                    "{what} road {} has {} lanes, not 3",
                    road.id, road.n_lanes
                )));
            }
            out.extend(road.lanes());
        }
    }
    let mut downstream = Vec::with_capacity(12);
    for &lane in &entering {
        let l = &net.lanes[lane as usize];
        let &first = l
            .links
            .first()
            .ok_or_else(|| fail(format!("lane {} has no lane link", l.id)))?;
        let to_road = net.lanes[net.links[first as usize].end_lane as usize].road;
        let base = exiting
            .iter()
            .position(|&x| net.lanes[x as usize].road == to_road)
            .ok_or_else(|| {
                fail(format!(
                    "lane {} leads to a road that does not leave here",
                    l.id
                ))
            })?;
        downstream.push([base, base + 1, base + 2]);
    }
    let phase_lanes = it
        .phases
        .iter()
        .map(|ph| {
            (0..entering.len())
                .filter(|&j| {
                    net.lanes[entering[j] as usize].links.iter().any(|&k| {
                        let rl = &net.road_links[net.links[k as usize].road_link as usize];
                        rl.movement != Movement::Right && ph.green[rl.index as usize]
                    })
                })
                .collect()
        })
        .collect();
    Ok(Layout {
        public: IntersectionLayout {
            id: it.id.clone(),
            entering: entering.iter().map(|&l| info(net, l)).collect(),
            exiting: exiting.iter().map(|&l| info(net, l)).collect(),
            downstream,
            phase_lanes,
            num_phases: it.phases.len(),
        },
        entering,
        exiting,
    })
}

/// Placeholder for an intersection without a layout: id and phases only.
pub(crate) fn empty_layout(net: &RoadNet, i: u32) -> Layout {
    let it = &net.intersections[i as usize];
    Layout {
        public: IntersectionLayout {
            id: it.id.clone(),
            entering: Vec::new(),
            exiting: Vec::new(),
            downstream: Vec::new(),
            phase_lanes: vec![Vec::new(); it.phases.len()],
            num_phases: it.phases.len(),
        },
        entering: Vec::new(),
        exiting: Vec::new(),
    }
}
