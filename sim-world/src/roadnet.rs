//! The static map: the roadnet JSON schema, its validation, and the derived roads, lanes, lane links and crosses.
//!
//! Built once by [`RoadNet::from_json`] and never changed by the simulation, which keeps its
//! mutable state elsewhere and refers to map objects by `u32` indices.

use std::collections::BTreeMap;

use serde::Deserialize;

use crate::cxx;
use crate::error::{LoadError, LoadErrorKind, parse_json};
use crate::geometry::{Point, bezier_link, first_cross, lane_polylines, polyline_length};

#[derive(Deserialize)]
struct PointJson {
    x: f64,
    y: f64,
}

#[derive(Deserialize)]
#[serde(rename_all = "camelCase")]
struct LaneJson {
    width: f64,
    max_speed: f64,
}

#[derive(Deserialize)]
#[serde(rename_all = "camelCase")]
struct RoadJson {
    id: String,
    start_intersection: String,
    end_intersection: String,
    points: Vec<PointJson>,
    lanes: Vec<LaneJson>,
}

#[derive(Deserialize)]
#[serde(rename_all = "camelCase")]
struct LaneLinkJson {
    start_lane_index: i64,
    end_lane_index: i64,
    #[serde(default)]
    points: Option<Vec<PointJson>>,
}

#[derive(Deserialize)]
#[serde(rename_all = "camelCase")]
struct RoadLinkJson {
    #[serde(rename = "type")]
    kind: String,
    start_road: String,
    end_road: String,
    lane_links: Vec<LaneLinkJson>,
}

#[derive(Deserialize)]
#[serde(rename_all = "camelCase")]
struct PhaseJson {
    time: f64,
    available_road_links: Vec<i64>,
}

#[derive(Deserialize)]
struct TrafficLightJson {
    lightphases: Vec<PhaseJson>,
}

#[derive(Deserialize)]
#[serde(rename_all = "camelCase")]
struct IntersectionJson {
    id: String,
    point: PointJson,
    #[serde(rename = "virtual")]
    is_virtual: bool,
    roads: Vec<String>,
    #[serde(default)]
    width: Option<f64>,
    #[serde(default)]
    road_links: Option<Vec<RoadLinkJson>>,
    #[serde(default)]
    traffic_light: Option<TrafficLightJson>,
}

#[derive(Deserialize)]
struct RoadnetJson {
    intersections: Vec<IntersectionJson>,
    roads: Vec<RoadJson>,
}

/// Movement kind of a roadLink, as CityFlow's priority rank.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Movement {
    /// `turn_right`, rank 1.
    Right = 1,
    /// `turn_left`, rank 2.
    Left = 2,
    /// `go_straight`, rank 3.
    Straight = 3,
}

impl Movement {
    /// The priority rank (straight 3 > left 2 > right 1).
    pub fn rank(self) -> u8 {
        self as u8
    }
    /// Whether turn speed applies.
    pub fn is_turn(self) -> bool {
        self != Movement::Straight
    }
}

/// A road: a directed polyline between two intersections carrying parallel lanes.
#[derive(Debug, Clone)]
pub struct Road {
    /// Its id.
    pub id: String,
    /// Start intersection index.
    pub start: u32,
    /// End intersection index.
    pub end: u32,
    /// The (untrimmed) polyline.
    pub points: Vec<Point>,
    /// Index of lane 0 in [`RoadNet::lanes`]; the lanes are consecutive.
    pub first_lane: u32,
    /// Number of lanes.
    pub n_lanes: u32,
    /// Mean of its lanes' lengths (the router's edge weight).
    pub average_length: f64,
}

impl Road {
    /// Global lane indices of this road, lane 0 first.
    pub fn lanes(&self) -> std::ops::Range<u32> {
        self.first_lane..self.first_lane + self.n_lanes
    }
    /// Distance between the road's first and last points.
    pub fn end_to_end_length(&self) -> f64 {
        (self.points[self.points.len() - 1] - self.points[0]).len()
    }
}

/// A lane: a drivable along a road.
#[derive(Debug, Clone)]
pub struct Lane {
    /// `<roadId>_<index>`.
    pub id: String,
    /// Its road.
    pub road: u32,
    /// Index within the road (0 = innermost/leftmost).
    pub index: u32,
    /// Width.
    pub width: f64,
    /// Speed limit.
    pub max_speed: f64,
    /// Trimmed, offset centre line.
    pub points: Vec<Point>,
    /// Length `L` of the centre line.
    pub length: f64,
    /// Lane links starting here, in roadLink then laneLink order.
    pub links: Vec<u32>,
}

/// A cross on a lane link: the conflict point with one other link.
#[derive(Debug, Clone, Copy)]
pub struct CrossRef {
    /// Index into [`RoadNet::crosses`].
    pub cross: u32,
    /// Which of the cross's two slots is this link (0 or 1).
    pub side: u8,
    /// Distance of the cross along this link.
    pub dist: f64,
    /// The cross's other link.
    pub other_link: u32,
    /// The cross's place in the other link's (sorted) `crosses`.
    pub other_idx: u32,
}

/// A lane link: a drivable through an intersection from a lane to a lane.
#[derive(Debug, Clone)]
pub struct LaneLink {
    /// `<startLaneId>_TO_<endLaneId>`.
    pub id: String,
    /// Its roadLink.
    pub road_link: u32,
    /// Start lane.
    pub start_lane: u32,
    /// End lane.
    pub end_lane: u32,
    /// Polyline.
    pub points: Vec<Point>,
    /// Length.
    pub length: f64,
    /// The roadLink's movement.
    pub movement: Movement,
    /// Crosses sorted by distance along this link (libstdc++ sort order for ties).
    pub crosses: Vec<CrossRef>,
}

/// A cross (conflict point) between two lane links of one intersection.
#[derive(Debug, Clone, Copy)]
pub struct Cross {
    /// The two links.
    pub links: [u32; 2],
    /// Distance of the point along each link.
    pub dist: [f64; 2],
}

/// A roadLink: one movement from a road to a road, made of lane links.
#[derive(Debug, Clone)]
pub struct RoadLink {
    /// Intersection index.
    pub intersection: u32,
    /// Index within the intersection's roadLinks (what phases refer to).
    pub index: u32,
    /// Movement.
    pub movement: Movement,
    /// From road.
    pub start_road: u32,
    /// To road.
    pub end_road: u32,
    /// Its lane links.
    pub links: Vec<u32>,
}

/// A signal phase: the set of green roadLinks and the built-in timer's duration.
#[derive(Debug, Clone)]
pub struct Phase {
    /// Seconds (used only by the built-in timer).
    pub time: f64,
    /// Per roadLink of the intersection (local index): green or not.
    pub green: Vec<bool>,
}

/// An intersection (node).
#[derive(Debug, Clone)]
pub struct Intersection {
    /// Its id.
    pub id: String,
    /// Position.
    pub point: Point,
    /// Virtual (boundary) intersections have no signal and no links.
    pub is_virtual: bool,
    /// Width by which roads are trimmed at this end.
    pub width: f64,
    /// Roads listed for it, in file order.
    pub roads: Vec<u32>,
    /// Its roadLinks (global indices), in file order.
    pub road_links: Vec<u32>,
    /// Its lane links, in roadLink then laneLink order.
    pub links: Vec<u32>,
    /// Phases (empty for virtual intersections).
    pub phases: Vec<Phase>,
}

/// The static map.
#[derive(Debug, Clone)]
pub struct RoadNet {
    /// Roads in file order.
    pub roads: Vec<Road>,
    /// Lanes, road by road.
    pub lanes: Vec<Lane>,
    /// Lane links, intersection by intersection.
    pub links: Vec<LaneLink>,
    /// RoadLinks, intersection by intersection.
    pub road_links: Vec<RoadLink>,
    /// Intersections in file order.
    pub intersections: Vec<Intersection>,
    /// Crosses, intersection by intersection, pair order.
    pub crosses: Vec<Cross>,
    road_index: BTreeMap<String, u32>,
}

fn movement_of(kind: &str) -> Option<Movement> {
    match kind {
        "go_straight" => Some(Movement::Straight),
        "turn_left" => Some(Movement::Left),
        "turn_right" => Some(Movement::Right),
        _ => None,
    }
}

fn points_of(p: &[PointJson]) -> Vec<Point> {
    p.iter().map(|q| Point::new(q.x, q.y)).collect()
}

impl RoadNet {
    /// Parses and validates a roadnet JSON text; `file` names it in errors.
    pub fn from_json(text: &str, file: &str) -> Result<RoadNet, LoadError> {
        let json: RoadnetJson = parse_json(text, file)?;
        let err = |place: String, kind| LoadError::new(file, place, kind);

        let mut inter_index = BTreeMap::new();
        for (i, it) in json.intersections.iter().enumerate() {
            if inter_index.insert(it.id.clone(), i as u32).is_some() {
                return Err(err(
                    format!("intersections[{i}].id"),
                    LoadErrorKind::Invalid(format!("duplicate intersection id {:?}", it.id)),
                ));
            }
        }
        let mut road_index = BTreeMap::new();
        for (i, r) in json.roads.iter().enumerate() {
            if road_index.insert(r.id.clone(), i as u32).is_some() {
                return Err(err(
                    format!("roads[{i}].id"),
                    LoadErrorKind::Invalid(format!("duplicate road id {:?}", r.id)),
                ));
            }
        }
        let inter_of = |name: &str, place: String| {
            inter_index
                .get(name)
                .copied()
                .ok_or_else(|| err(place, LoadErrorKind::UnknownIntersection(name.to_string())))
        };
        let road_of = |name: &str, place: String| {
            road_index
                .get(name)
                .copied()
                .ok_or_else(|| err(place, LoadErrorKind::UnknownRoad(name.to_string())))
        };

        // Roads and lanes (geometry filled in below, once widths are known).
        let mut roads = Vec::with_capacity(json.roads.len());
        let mut lanes = Vec::new();
        for (i, r) in json.roads.iter().enumerate() {
            let start = inter_of(
                &r.start_intersection,
                format!("roads[{i}].startIntersection"),
            )?;
            let end = inter_of(&r.end_intersection, format!("roads[{i}].endIntersection"))?;
            if r.points.len() < 2 {
                return Err(err(
                    format!("roads[{i}].points"),
                    LoadErrorKind::TooFewPoints(r.points.len()),
                ));
            }
            let points = points_of(&r.points);
            if points.windows(2).any(|w| (w[1] - w[0]).len() == 0.0) {
                return Err(err(
                    format!("roads[{i}].points"),
                    LoadErrorKind::Invalid("two consecutive points coincide".into()),
                ));
            }
            for (k, l) in r.lanes.iter().enumerate() {
                if !crate::geometry::positive(l.max_speed) || !l.width.is_finite() {
                    return Err(err(
                        format!("roads[{i}].lanes[{k}].maxSpeed"),
                        LoadErrorKind::Invalid("maxSpeed must be positive".into()),
                    ));
                }
            }
            let first_lane = lanes.len() as u32;
            for (k, l) in r.lanes.iter().enumerate() {
                lanes.push(Lane {
                    id: format!("{}_{}", r.id, k),
                    road: i as u32,
                    index: k as u32,
                    width: l.width,
                    max_speed: l.max_speed,
                    points: Vec::new(),
                    length: 0.0,
                    links: Vec::new(),
                });
            }
            roads.push(Road {
                id: r.id.clone(),
                start,
                end,
                points,
                first_lane,
                n_lanes: r.lanes.len() as u32,
                average_length: 0.0,
            });
        }

        // CityFlow's first initLanesPoints pass runs before intersection widths are read:
        // these untrimmed lanes are what generated lane-link curves start and end on.
        let untrimmed: Vec<Vec<Vec<Point>>> = roads
            .iter()
            .map(|r| {
                let widths: Vec<f64> = r.lanes().map(|l| lanes[l as usize].width).collect();
                lane_polylines(&r.points, &widths, 0.0, 0.0)
            })
            .collect();

        let mut intersections = Vec::with_capacity(json.intersections.len());
        let mut road_links = Vec::new();
        let mut links: Vec<LaneLink> = Vec::new();
        for (i, it) in json.intersections.iter().enumerate() {
            let mut roads_here = Vec::with_capacity(it.roads.len());
            for (k, name) in it.roads.iter().enumerate() {
                roads_here.push(road_of(name, format!("intersections[{i}].roads[{k}]"))?);
            }
            let mut inter = Intersection {
                id: it.id.clone(),
                point: Point::new(it.point.x, it.point.y),
                is_virtual: it.is_virtual,
                width: 0.0,
                roads: roads_here,
                road_links: Vec::new(),
                links: Vec::new(),
                phases: Vec::new(),
            };
            if it.is_virtual {
                intersections.push(inter);
                continue;
            }
            let missing = |field: &str| {
                err(
                    format!("intersections[{i}]"),
                    LoadErrorKind::Invalid(format!(
                        "missing field `{field}` (required for a non-virtual intersection)"
                    )),
                )
            };
            inter.width = it.width.ok_or_else(|| missing("width"))?;
            let rls = it.road_links.as_ref().ok_or_else(|| missing("roadLinks"))?;
            for (k, rl) in rls.iter().enumerate() {
                let place = |f: &str| format!("intersections[{i}].roadLinks[{k}].{f}");
                let movement = movement_of(&rl.kind).ok_or_else(|| {
                    err(
                        place("type"),
                        LoadErrorKind::Invalid(format!(
                            "unknown roadLink type {:?} (go_straight, turn_left or turn_right)",
                            rl.kind
                        )),
                    )
                })?;
                let start_road = road_of(&rl.start_road, place("startRoad"))?;
                let end_road = road_of(&rl.end_road, place("endRoad"))?;
                let rl_index = road_links.len() as u32;
                let mut rl_links = Vec::with_capacity(rl.lane_links.len());
                for (m, ll) in rl.lane_links.iter().enumerate() {
                    let lplace =
                        |f: &str| format!("intersections[{i}].roadLinks[{k}].laneLinks[{m}].{f}");
                    let sr = &roads[start_road as usize];
                    let er = &roads[end_road as usize];
                    if ll.start_lane_index < 0 || ll.start_lane_index >= i64::from(sr.n_lanes) {
                        return Err(err(
                            lplace("startLaneIndex"),
                            LoadErrorKind::LaneIndexOutOfRange {
                                index: ll.start_lane_index,
                                road: sr.id.clone(),
                                lanes: sr.n_lanes as usize,
                            },
                        ));
                    }
                    if ll.end_lane_index < 0 || ll.end_lane_index >= i64::from(er.n_lanes) {
                        return Err(err(
                            lplace("endLaneIndex"),
                            LoadErrorKind::LaneIndexOutOfRange {
                                index: ll.end_lane_index,
                                road: er.id.clone(),
                                lanes: er.n_lanes as usize,
                            },
                        ));
                    }
                    let start_lane = sr.first_lane + ll.start_lane_index as u32;
                    let end_lane = er.first_lane + ll.end_lane_index as u32;
                    let points = match &ll.points {
                        Some(p) if !p.is_empty() => {
                            if p.len() < 2 {
                                return Err(err(
                                    lplace("points"),
                                    LoadErrorKind::TooFewPoints(p.len()),
                                ));
                            }
                            points_of(p)
                        }
                        _ => bezier_link(
                            &untrimmed[start_road as usize][ll.start_lane_index as usize],
                            &untrimmed[end_road as usize][ll.end_lane_index as usize],
                            inter.width,
                        ),
                    };
                    let id = format!(
                        "{}_TO_{}",
                        lanes[start_lane as usize].id, lanes[end_lane as usize].id
                    );
                    let link_index = links.len() as u32;
                    lanes[start_lane as usize].links.push(link_index);
                    links.push(LaneLink {
                        id,
                        road_link: rl_index,
                        start_lane,
                        end_lane,
                        length: polyline_length(&points),
                        points,
                        movement,
                        crosses: Vec::new(),
                    });
                    rl_links.push(link_index);
                    inter.links.push(link_index);
                }
                road_links.push(RoadLink {
                    intersection: i as u32,
                    index: k as u32,
                    movement,
                    start_road,
                    end_road,
                    links: rl_links,
                });
                inter.road_links.push(rl_index);
            }
            let tl = it
                .traffic_light
                .as_ref()
                .ok_or_else(|| missing("trafficLight"))?;
            if tl.lightphases.is_empty() {
                return Err(err(
                    format!("intersections[{i}].trafficLight.lightphases"),
                    LoadErrorKind::Invalid(
                        "a signalised intersection needs at least one phase".into(),
                    ),
                ));
            }
            for (p, ph) in tl.lightphases.iter().enumerate() {
                let mut green = vec![false; rls.len()];
                for (q, &idx) in ph.available_road_links.iter().enumerate() {
                    if idx < 0 || idx as usize >= rls.len() {
                        return Err(err(
                            format!(
                                "intersections[{i}].trafficLight.lightphases[{p}].availableRoadLinks[{q}]"
                            ),
                            LoadErrorKind::PhaseIndexOutOfRange {
                                index: idx,
                                road_links: rls.len(),
                            },
                        ));
                    }
                    green[idx as usize] = true;
                }
                inter.phases.push(Phase {
                    time: ph.time,
                    green,
                });
            }
            intersections.push(inter);
        }

        // Final lane geometry: trimmed at non-virtual ends.
        for r in roads.iter_mut() {
            let widths: Vec<f64> = r.lanes().map(|l| lanes[l as usize].width).collect();
            let s = &intersections[r.start as usize];
            let e = &intersections[r.end as usize];
            let ts = if s.is_virtual { 0.0 } else { s.width };
            let te = if e.is_virtual { 0.0 } else { e.width };
            let polys = lane_polylines(&r.points, &widths, ts, te);
            let mut sum = 0.0;
            for (k, poly) in polys.into_iter().enumerate() {
                let lane = &mut lanes[(r.first_lane as usize) + k];
                lane.length = polyline_length(&poly);
                lane.points = poly;
                sum += lane.length;
            }
            r.average_length = if r.n_lanes == 0 {
                0.0
            } else {
                sum / f64::from(r.n_lanes)
            };
        }

        let crosses = build_crosses(&intersections, &mut links);
        Ok(RoadNet {
            roads,
            lanes,
            links,
            road_links,
            intersections,
            crosses,
            road_index,
        })
    }

    /// Road index by id.
    pub fn road_by_id(&self, id: &str) -> Option<u32> {
        self.road_index.get(id).copied()
    }

    /// Lane links from `lane` to some lane of `road`, in list order.
    pub fn links_to_road(&self, lane: u32, road: u32) -> impl Iterator<Item = u32> + '_ {
        self.lanes[lane as usize]
            .links
            .iter()
            .copied()
            .filter(move |&k| self.lanes[self.links[k as usize].end_lane as usize].road == road)
    }

    /// Whether `lane` has a lane link to `road`.
    pub fn lane_reaches(&self, lane: u32, road: u32) -> bool {
        self.links_to_road(lane, road).next().is_some()
    }

    /// Whether some lane of `from` has a link to `to` (`Road::connectedToRoad`).
    pub fn road_connects(&self, from: u32, to: u32) -> bool {
        self.roads[from as usize]
            .lanes()
            .any(|l| self.lane_reaches(l, to))
    }
}

/// `Intersection::initCrosses` for every intersection: the crosses of every pair of its lane
/// links, then each link's list sorted by its own distance with libstdc++'s `std::sort`.
fn build_crosses(intersections: &[Intersection], links: &mut [LaneLink]) -> Vec<Cross> {
    let mut crosses = Vec::new();
    for inter in intersections {
        let first = crosses.len();
        let ls = &inter.links;
        for a in 0..ls.len() {
            for b in a + 1..ls.len() {
                let (la, lb) = (ls[a], ls[b]);
                if let Some((da, db)) =
                    first_cross(&links[la as usize].points, &links[lb as usize].points)
                {
                    crosses.push(Cross {
                        links: [la, lb],
                        dist: [da, db],
                    });
                }
            }
        }
        for (ci, c) in crosses.iter().enumerate().skip(first) {
            for side in 0..2 {
                links[c.links[side] as usize].crosses.push(CrossRef {
                    cross: ci as u32,
                    side: side as u8,
                    dist: c.dist[side],
                    other_link: c.links[1 - side],
                    other_idx: 0,
                });
            }
        }
        for &l in ls {
            let list = &mut links[l as usize].crosses;
            cxx::sort(list, &|a: &CrossRef, b: &CrossRef| a.dist < b.dist);
        }
        // each cross's place in its two links' sorted lists
        let mut place = vec![[0u32; 2]; crosses.len() - first];
        for &l in ls {
            for (idx, c) in links[l as usize].crosses.iter().enumerate() {
                place[c.cross as usize - first][c.side as usize] = idx as u32;
            }
        }
        for &l in ls {
            for c in &mut links[l as usize].crosses {
                c.other_idx = place[c.cross as usize - first][1 - c.side as usize];
            }
        }
    }
    crosses
}
