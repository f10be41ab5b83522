//! The lane-change model (`laneChange: true`, CITYFLOW_MODEL.md §1.12), ported from CityFlow's
//! `SimpleLaneChange` (`src/vehicle/lanechange.cpp`), the lane-change parts of `Vehicle`
//! (`src/vehicle/vehicle.cpp`) and of `Engine::nextStep` (`src/engine/engine.cpp`).
//!
//! What mirrors what:
//! - [`Engine::ensure_segments`]: `Lane::initSegments` (every lane cut into
//!   `max(⌈road polyline length / 70⌉, 1)` segments, `Road::buildSegmentationByInterval` with
//!   `(5 + 2) · MAX_NUM_CARS_ON_SEGMENT`; segment i starts at `i · L / n`), rebuilt every step
//!   (on first use: only the lanes a lane change reads).
//!   [`Engine::vehicle_after`] and [`Engine::vehicle_before`] are
//!   `Lane::getVehicleAfterDistance` / `getVehicleBeforeDistance` over those segments.
//! - [`Engine::plan_lane_change`]: `threadPlanLaneChange` (`makeSignal` for every running real
//!   vehicle, those with `planChange` into the buffer) then `scheduleLaneChange` (the buffer
//!   sorted by urgency with libstdc++'s unstable `std::sort`, then per vehicle
//!   `updateLeaderAndFollower`, `sendSignal`, and `insertShadow` when it may change and the
//!   gaps are safe).
//! - [`Engine::yield_speed`]: `SimpleLaneChange::yieldSpeed`; the wrong-lane brake
//!   (`onValidLane`) is in the engine's speed rule, which CityFlow applies with lane change off
//!   too.
//! - [`Engine::pair_speeds`] and [`Engine::lane_change_control`]: the lane-change parts of
//!   `Engine::vehicleControl` (the partner's minimum speed, `abortLaneChange` of a shadow that
//!   would move onto another drivable, the lateral offset growth and `finishChanging`).
//! - [`Engine::clear_signal`]: `LaneChange::clearSignal`, run by `threadUpdateAction`.
//!
//! The shadow: a copy of the vehicle (speed, distance, gap, previous drivable, parameters,
//! enter time) with a new priority drawn from the engine's one mt19937 in schedule order
//! (`while (checkPriority(priority = rnd()))`, no thread draw), its own drivable path from the
//! target lane on (the router of CityFlow's copy starts again from the target lane), inserted
//! before the target follower in the lane's list and in its segment by distance. It is in
//! the vehicle pool: it counts in `get_vehicle_count()` and in the engine ATT (at its
//! original's age), and its removal by an abort is counted as a finished vehicle; the
//! original removed by `finishChanging` is not. While it is a shadow its id is `<id>_shadow`
//! ([`crate::vehicle::Vehicle::shadow`]); when the change finishes it takes the id (and the
//! serial the log-ATT keys on, [`Engine::promoted`]).
//!
//! Quirks kept:
//! - a vehicle's gap is left as it was when it finds no leader, and `makeSignal` reads it
//!   anyway; a new vehicle's gap is uninitialised memory in CityFlow: here it is the gap of the
//!   vehicle that last held the slot, as malloc hands out the memory freed last (with this
//!   JiNan1 gets 2257 distinct shadow ids against CityFlow's 2258; with 0 it gets 2236);
//! - a vehicle that makes a signal without a target still holds a signal, and so accepts only
//!   signals of a higher priority than its own;
//! - the cooling time is kept in the original's lane-change state, which is deleted with it:
//!   the former shadow that carries on may signal again at once (on the datasets' last roads a
//!   vehicle with no leader changes lanes back and forth every two steps until 30 m before
//!   the end);
//! - a shadow that leaves the network at the end of its route with its original is counted as
//!   a finished vehicle, as is one removed by an abort.
//!
//! Order. CityFlow walks its vehicles in a `std::set<Vehicle *>`, in pointer order, which no
//! port can reproduce. Two results depend on that order: the order of the lane-change buffer
//! (before its unstable sort), and, for a changing vehicle and its shadow, which of the two
//! runs its `vehicleControl` first when in the same step the shadow would abort and the
//! original would finish. This port walks vehicles in slot order for both: a slot is reused
//! last freed first, as malloc reuses a freed vehicle's memory, and new slots come in
//! increasing order as memory from the top of the heap does, so slot order stands for
//! address order. Creation and reversed slot orders were tried too (they also keep JiNan1 and
//! HangZhou1 within 0.005 % of CityFlow's engine ATT), and priority order (HangZhou1's 439
//! vehicles left, but its engine ATT 1.3·10⁻⁴ off); none reproduces every reference, and slot
//! order is the closest on JiNan1 (7·10⁻⁷ relative, 2257 shadow ids).
//!
//! What CityFlow counts. `get_vehicle_count()` is `activeVehicleCount`: +1 when a vehicle
//! leaves its waiting buffer and at every `insertShadow`, −1 at every removal in
//! `threadUpdateLocation` (a finished vehicle, the original of a finished change, an aborted
//! shadow), so it holds the shadows alive, as [`Engine::running`] does. The engine ATT averages
//! over `finishedVehicleCnt` (the shadows removed while still shadows among them) plus the whole
//! vehicle pool (waiting vehicles and shadows included). With interval 1 every travel time is
//! a whole number of seconds, so CityFlow's ATT gives its denominator away (the n with ATT · n
//! an integer): JiNan1 6299 = 6295 vehicles + 4 shadows alive (here too; travel-time sum
//! 2800829 against 2800831, and 2800820 in CityFlow's third run), HangZhou1 2984 = 2983 + 1
//! shadow (here 2986: 3 shadows), atlanta-1x5 2171, its vehicles and no shadow (here too).
//!
//! Why two targets are not reached. Both depend on the state of CityFlow's heap, which decides
//! the two things above that a port must guess: the pointer order of the vehicle set, and the
//! gap a new vehicle reads before any leader was ever found (`makeSignal` reads the
//! uninitialised `ControllerInfo::gap`; a vehicle that enters with nothing within its look-ahead
//! keeps it). Measured with three other models of the allocator (reversed slot order; reuse
//! of the slot freed first instead of last; a new vehicle's gap 0), each alone, and reversed
//! with first freed:
//!
//! | run | here | reversed | first freed | gap 0 | reversed + first freed | CityFlow |
//! |---|---|---|---|---|---|---|
//! | JiNan1 ATT | 444.64661 | 444.64836 | 444.64502 | 444.64566 | 444.64883 | 444.64693 |
//! | HangZhou1 ATT | 525.08942 | 525.08707 | 525.08841 | 525.09207 | 525.09307 | 525.10690 |
//! | HangZhou1 left (real + shadows) | 438 + 3 | 438 + 3 | 438 + 3 | 438 + 4 | 438 + 4 | 439 |
//! | atlanta-1x5 ATT | 1112.17 | 1112.29 | 1119.41 | 1111.70 | 1120.61 | 1119.21 |
//! | atlanta-1x5 left | 53 | 57 | 53 | 55 | 55 | 56 |
//!
//! HangZhou1 ends with 438 real vehicles in every model; the shadows after the last step were
//! all started in that step by a platoon at 11 m/s on one exit road that hops between its three
//! lanes every two steps (vehicles with a leader 25 m ahead, a gap inside the signal's window),
//! so the count is the phase of that hopping: 0 to 9 shadows alive at the end of a step in the
//! last 100 steps, alternating step by step. atlanta-1x5 departs from the other models at step
//! 168 (`flow_308_0`, just entered with no leader in reach: its uninitialised gap, 14.1 m
//! here, lets it signal; with 0 it does not) or 209 (`flow_147_0`, the same case, its slot's
//! gap differing under the other models), long before the last vehicle departs (t = 912);
//! 364 of its 2171 vehicles draw their first lane from the engine's random stream, which
//! every shadow's priority also draws from, so one shadow more or less moves every later lane
//! choice. Giving the shadows' priorities a stream of their own (not CityFlow) still leaves
//! 1113.5–1117.6 across the models: 1100 of atlanta's 2676 shadows are not on a last road, so
//! its lane changes change what reaches the next signal, and its ATT moves by 0.4 % with
//! them, against a 0.005 % target; JiNan1 and HangZhou1, whose changes are all on last roads,
//! move by 10⁻⁵.

use std::collections::HashMap;

use super::Engine;
use crate::geometry::{max2, min2, polyline_length};
use crate::roadnet::RoadNet;
use crate::route;
use crate::vehicle::{NONE, Status, Vehicle, no_collision_speed};

/// CityFlow's `LaneChange::coolingTime`.
const COOLING_TIME: f64 = 3.0;

/// Segment length: `(VehicleInfo::len + VehicleInfo::minGap) · MAX_NUM_CARS_ON_SEGMENT`.
const SEGMENT_LENGTH: f64 = (5.0 + 2.0) * 10.0;

/// `LaneChange::Signal`: the lane a vehicle wants to move to.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub(crate) struct Signal {
    /// Target lane ([`NONE`]: no target).
    target: u32,
    /// Urgency (1 for a signal with a target check passed, else 0).
    urgency: i32,
    /// 1 to the outer lane, −1 to the inner one, 0 none.
    direction: i32,
}

/// The lane-change state of one vehicle slot: CityFlow's `LaneChange` object and the
/// vehicle's `LaneChangeInfo`.
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
pub(crate) struct LcVehicle {
    /// `partnerType`: 0 none, 1 a real vehicle with a shadow, 2 a shadow.
    partner_type: u8,
    /// The partner ([`NONE`] if none).
    partner: u32,
    /// Lateral offset.
    offset: f64,
    /// Segment index on its lane (set by `initSegments`, kept on links).
    segment: u32,
    /// Route index of the road of the vehicle's path entry 0 (a shadow's path starts on the
    /// road it was created on).
    road_base: u32,
    changing: bool,
    finished: bool,
    last_change_time: f64,
    /// `signalSend`.
    send: Option<Signal>,
    /// `signalRecv`: the sender's vehicle ([`NONE`] if none).
    recv: u32,
    target_leader: u32,
    target_follower: u32,
    leader_gap: f64,
    follower_gap: f64,
    /// `lastDir` (the replay's lane-change column).
    last_dir: i32,
}

impl Default for LcVehicle {
    fn default() -> Self {
        LcVehicle {
            partner_type: 0,
            partner: NONE,
            offset: 0.0,
            segment: 0,
            road_base: 0,
            changing: false,
            finished: false,
            last_change_time: 0.0,
            send: None,
            recv: NONE,
            target_leader: NONE,
            target_follower: NONE,
            leader_gap: 0.0,
            follower_gap: 0.0,
            last_dir: 0,
        }
    }
}

/// Counters of the lane-change model.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct LaneChangeCounts {
    /// Shadows created (lane changes started, CityFlow's `insertShadow` calls).
    pub shadows_created: u64,
    /// Of them, those created on the last road of the vehicle's route.
    pub shadows_on_last_road: u64,
    /// Distinct shadow ids (`<id>_shadow`): the vehicles that started at least one lane
    /// change, the count a log of `get_lane_vehicles` sees (CITYFLOW_MODEL.md §1.12's 2258 for
    /// JiNan1).
    pub shadow_ids: u64,
    /// Of them, those with a shadow on a road that leaves the network (ends at a virtual
    /// intersection; §1.12's 2245 "on last roads").
    pub shadow_ids_on_exit_roads: u64,
    /// Lane changes finished (the shadow took over).
    pub changes_finished: u64,
    /// Lane changes aborted (the shadow would have moved onto another drivable).
    pub changes_aborted: u64,
    /// Shadows CityFlow counted as finished vehicles when they left (an aborted one, or one
    /// that reached the end of its route with its original).
    pub shadows_counted_finished: u64,
}

/// The lane-change model's state in an engine.
#[derive(Clone, serde::Serialize, serde::Deserialize)]
pub(crate) struct LaneChange {
    /// Per vehicle slot.
    pub(crate) veh: Vec<LcVehicle>,
    /// Per lane: each segment's start position.
    seg_start: Vec<Vec<f64>>,
    /// Per lane: the vehicles of each segment, front first.
    segs: Vec<Vec<Vec<u32>>>,
    /// Per lane: the step (plus one) its segments were last built for.
    seg_stamp: Vec<u64>,
    /// Per lane: its road's lane count, its index on the road, its width.
    lane_count: Vec<u32>,
    lane_index: Vec<u32>,
    lane_width: Vec<f64>,
    /// Shadow paths already computed: (flow, route index, first lane) → (offset, length,
    /// complete).
    paths: HashMap<(u32, u32, u32), (u32, u32, bool)>,
    buffer: Vec<u32>,
    involved: Vec<u32>,
    /// Per lane: its road ends at a virtual intersection.
    exit_lane: Vec<bool>,
    /// The vehicles (flow, seq) with a shadow so far, and those with one on an exit road.
    shadow_ids: std::collections::HashSet<(u32, u32)>,
    shadow_ids_exit: std::collections::HashSet<(u32, u32)>,
    /// The lane changes finished this step: (serial, slot of the vehicle that carries on).
    pub(crate) promoted: Vec<(u32, u32)>,
    pub(crate) counts: LaneChangeCounts,
}

impl LaneChange {
    /// A restored state's indices are in range (see `Engine::check_restored`).
    pub(crate) fn check_restored(
        &self,
        n_veh: usize,
        n_lanes: usize,
        n_paths: usize,
    ) -> Result<(), String> {
        let slot = |v: u32| v == NONE || (v as usize) < n_veh;
        let per_lane = self.seg_start.len() == n_lanes
            && self.segs.len() == n_lanes
            && self.seg_stamp.len() == n_lanes
            && self.lane_count.len() == n_lanes
            && self.lane_index.len() == n_lanes
            && self.lane_width.len() == n_lanes
            && self.exit_lane.len() == n_lanes
            && self
                .segs
                .iter()
                .zip(&self.seg_start)
                .all(|(s, st)| s.len() == st.len() && !s.is_empty());
        let vehicles = self.veh.len() <= n_veh
            && self.veh.iter().all(|v| {
                slot(v.partner)
                    && slot(v.recv)
                    && slot(v.target_leader)
                    && slot(v.target_follower)
                    && v.send
                        .is_none_or(|g| g.target == NONE || (g.target as usize) < n_lanes)
            })
            && self.segs.iter().flatten().flatten().all(|&v| slot(v))
            && self.buffer.iter().chain(&self.involved).all(|&v| slot(v))
            && self.promoted.iter().all(|&(_, v)| slot(v))
            && self
                .paths
                .values()
                .all(|&(off, len, _)| off as usize + len as usize <= n_paths);
        if !per_lane {
            return Err("its lane-change segments do not fit this roadnet".into());
        }
        if !vehicles {
            return Err("its lane-change state refers to vehicles that do not exist".into());
        }
        Ok(())
    }

    pub(crate) fn new(net: &RoadNet) -> Self {
        let mut seg_start = Vec::with_capacity(net.lanes.len());
        let mut segs = Vec::with_capacity(net.lanes.len());
        for l in &net.lanes {
            let road = &net.roads[l.road as usize];
            let n = ((polyline_length(&road.points) / SEGMENT_LENGTH).ceil() as usize).max(1);
            seg_start.push((0..n).map(|i| i as f64 * l.length / n as f64).collect());
            segs.push(vec![Vec::new(); n]);
        }
        LaneChange {
            veh: Vec::new(),
            seg_stamp: vec![0; net.lanes.len()],
            seg_start,
            segs,
            lane_count: net
                .lanes
                .iter()
                .map(|l| net.roads[l.road as usize].n_lanes)
                .collect(),
            lane_index: net.lanes.iter().map(|l| l.index).collect(),
            lane_width: net.lanes.iter().map(|l| l.width).collect(),
            exit_lane: net
                .lanes
                .iter()
                .map(|l| {
                    let end = net.roads[l.road as usize].end;
                    net.intersections[end as usize].is_virtual
                })
                .collect(),
            shadow_ids: Default::default(),
            shadow_ids_exit: Default::default(),
            paths: HashMap::new(),
            buffer: Vec::new(),
            involved: Vec::new(),
            promoted: Vec::new(),
            counts: LaneChangeCounts::default(),
        }
    }
}

impl Engine {
    /// Turns the lane-change model on (`laneChange: true`); call before the first step.
    pub fn enable_lane_change(&mut self, net: &RoadNet) {
        let mut lc = LaneChange::new(net);
        lc.veh = vec![LcVehicle::default(); self.vehicles.len()];
        self.lc = Some(Box::new(lc));
    }

    /// Whether the lane-change model is on.
    pub fn lane_change(&self) -> bool {
        self.lc.is_some()
    }

    /// The lane-change counters (all 0 with the model off).
    pub fn lane_change_counts(&self) -> LaneChangeCounts {
        self.lc.as_ref().map(|lc| lc.counts).unwrap_or_default()
    }

    /// The lane changes finished in the last step: (serial of the vehicle, slot of the former
    /// shadow that now carries it). Empty with the model off.
    pub(crate) fn promoted(&self) -> &[(u32, u32)] {
        self.lc.as_ref().map_or(&[], |lc| lc.promoted.as_slice())
    }

    /// `lastLaneChangeDirection` of a vehicle slot (0 with the model off).
    pub fn last_lane_change_direction(&self, vid: u32) -> i32 {
        self.lc
            .as_ref()
            .and_then(|lc| lc.veh.get(vid as usize))
            .map_or(0, |s| s.last_dir)
    }

    /// The lateral offset of a vehicle slot (0 with the model off).
    pub fn lane_change_offset(&self, vid: u32) -> f64 {
        self.lc
            .as_ref()
            .and_then(|lc| lc.veh.get(vid as usize))
            .map_or(0.0, |s| s.offset)
    }

    /// A fresh lane-change state for a slot that was just (re)filled.
    pub(super) fn lc_reset_slot(&mut self, vid: u32) {
        if let Some(lc) = self.lc.as_mut() {
            if lc.veh.len() <= vid as usize {
                lc.veh.resize(vid as usize + 1, LcVehicle::default());
            }
            lc.veh[vid as usize] = LcVehicle::default();
        }
    }

    /// After `set_route`: the vehicle's path now starts at its current road (route index 0).
    pub(super) fn lc_rerouted(&mut self, vid: u32) {
        if let Some(lc) = self.lc.as_mut()
            && let Some(v) = lc.veh.get_mut(vid as usize)
        {
            v.road_base = 0;
        }
    }

    /// The route index of the road a vehicle's path starts on (a shadow's path starts on
    /// the road its original changed lanes on).
    pub(super) fn path_road_base(&self, vid: u32) -> u32 {
        self.lc
            .as_deref()
            .and_then(|lc| lc.veh.get(vid as usize))
            .map_or(0, |v| v.road_base)
    }

    fn lc(&self) -> &LaneChange {
        self.lc.as_deref().expect("lane change on")
    }

    fn lc_mut(&mut self) -> &mut LaneChange {
        self.lc.as_deref_mut().expect("lane change on")
    }

    /// `Lane::initSegments` for `lane`, once a step and only for the lanes a lane change looks
    /// at: CityFlow rebuilds every lane's segments before the signals, but only the lanes of
    /// the vehicles that make a signal and of their target lanes are read (and a lane is built
    /// before any shadow is inserted into it), so building those on first use is the same.
    fn ensure_segments(&mut self, lane: u32) {
        let stamp = self.step + 1;
        let l = lane as usize;
        if lane >= self.n_lanes || self.lc().seg_stamp[l] == stamp {
            return;
        }
        let mut lc = self.lc.take().expect("lane change on");
        lc.seg_stamp[l] = stamp;
        let list = &self.lists[l];
        let segs = &mut lc.segs[l];
        let mut k = 0;
        for i in (0..segs.len()).rev() {
            segs[i].clear();
            let start = lc.seg_start[l][i];
            while k < list.len() && self.vehicles[list[k] as usize].x >= start {
                let vid = list[k];
                segs[i].push(vid);
                lc.veh[vid as usize].segment = i as u32;
                k += 1;
            }
        }
        self.lc = Some(lc);
    }

    /// `Lane::getVehicleAfterDistance`: from segment `seg` on, the rearmost vehicle of the
    /// first segment that has one at or ahead of `dis`.
    fn vehicle_after(&self, lane: u32, dis: f64, seg: u32) -> u32 {
        let segs = &self.lc().segs[lane as usize];
        for s in segs.iter().skip(seg as usize) {
            for &vid in s.iter().rev() {
                if self.vehicles[vid as usize].x >= dis {
                    return vid;
                }
            }
        }
        NONE
    }

    /// `Lane::getVehicleBeforeDistance`: from segment `seg` down, the front-most vehicle of the
    /// first segment that has one behind `dis`.
    fn vehicle_before(&self, lane: u32, dis: f64, seg: u32) -> u32 {
        let segs = &self.lc().segs[lane as usize];
        if segs.is_empty() {
            return NONE;
        }
        let top = (seg as usize).min(segs.len() - 1);
        for s in segs[..=top].iter().rev() {
            for &vid in s {
                if self.vehicles[vid as usize].x < dis {
                    return vid;
                }
            }
        }
        NONE
    }

    /// The route index of the road a vehicle on a lane is on.
    fn route_index(&self, vid: u32) -> u32 {
        self.lc().veh[vid as usize].road_base + self.vehicles[vid as usize].pos / 2
    }

    /// `router.getNextDrivable(lane) != nullptr` for a vehicle on route index `k`.
    fn lane_continues(&self, net: &RoadNet, vid: u32, k: u32, lane: u32) -> bool {
        let fi = self.vehicles[vid as usize].route as usize;
        match self.flows[fi].route.as_deref() {
            Some(r) => route::next_link(net, r, k as usize, lane).is_some(),
            None => false,
        }
    }

    /// Whether route index `k` is the vehicle's last road.
    fn on_last_road(&self, vid: u32, k: u32) -> bool {
        let fi = self.vehicles[vid as usize].route as usize;
        self.flows[fi]
            .route
            .as_deref()
            .is_some_and(|r| k as usize + 1 == r.len())
    }

    /// `SimpleLaneChange::estimateGap`.
    fn estimate_gap(&self, vid: u32, lane: u32) -> f64 {
        let v = &self.vehicles[vid as usize];
        let seg = self.lc().veh[vid as usize].segment;
        let leader = self.vehicle_after(lane, v.x, seg);
        if leader == NONE {
            self.drv_len[lane as usize] - v.x
        } else {
            let l = &self.vehicles[leader as usize];
            l.x - v.x - l.p.len
        }
    }

    /// `SimpleLaneChange::makeSignal`.
    fn make_signal(&mut self, net: &RoadNet, vid: u32) {
        let now = self.time();
        {
            let s = &self.lc().veh[vid as usize];
            if s.changing || now - s.last_change_time < COOLING_TIME {
                return;
            }
        }
        let mut signal = Signal {
            target: NONE,
            urgency: 0,
            direction: 0,
        };
        let v = &self.vehicles[vid as usize];
        let cur = v.drivable;
        if cur < self.n_lanes {
            let early = |e: &mut Engine, s: Signal| e.lc_mut().veh[vid as usize].send = Some(s);
            if self.drv_len[cur as usize] - v.x < 30.0 {
                return early(self, signal);
            }
            let cur_est = v.gap;
            let mut outer_est = 0.0;
            let expected = 2.0 * v.p.len + 4.0 * self.interval * v.p.max_speed;
            if v.gap > expected || v.gap < 1.5 * v.p.len {
                return early(self, signal);
            }
            let len = v.p.len;
            self.ensure_segments(cur);
            let k = self.route_index(vid);
            let last = self.on_last_road(vid, k);
            let (index, count) = (
                self.lc().lane_index[cur as usize],
                self.lc().lane_count[cur as usize],
            );
            if index + 1 < count {
                let outer = cur + 1;
                if last || self.lane_continues(net, vid, k, outer) {
                    self.ensure_segments(outer);
                    outer_est = self.estimate_gap(vid, outer);
                    if outer_est > cur_est + len {
                        signal.target = outer;
                    }
                }
            }
            if index > 0 {
                let inner = cur - 1;
                if last || self.lane_continues(net, vid, k, inner) {
                    self.ensure_segments(inner);
                    let inner_est = self.estimate_gap(vid, inner);
                    if inner_est > cur_est + len && inner_est > outer_est {
                        signal.target = inner;
                    }
                }
            }
            signal.urgency = 1;
            // `LaneChange::getDirection`
            signal.direction = if signal.target == NONE {
                0
            } else if index + 1 < count && signal.target == cur + 1 {
                1
            } else if index > 0 && signal.target == cur - 1 {
                -1
            } else {
                0
            };
        }
        self.lc_mut().veh[vid as usize].send = Some(signal);
    }

    /// `LaneChange::planChange`.
    fn plan_change(&self, vid: u32) -> bool {
        let s = &self.lc().veh[vid as usize];
        s.changing
            || s.send.is_some_and(|g| {
                g.target != NONE && g.target != self.vehicles[vid as usize].drivable
            })
    }

    /// `LaneChange::updateLeaderAndFollower`.
    fn update_leader_and_follower(&mut self, vid: u32) {
        let target = self.lc().veh[vid as usize].send.map_or(NONE, |s| s.target);
        if target == NONE {
            return;
        }
        let cur = self.vehicles[vid as usize].drivable;
        self.ensure_segments(cur);
        self.ensure_segments(target);
        let v = &self.vehicles[vid as usize];
        let (x, len) = (v.x, v.p.len);
        let seg = self.lc().veh[vid as usize].segment;
        let mut leader = self.vehicle_after(target, x, seg);
        let mut leader_gap;
        if leader == NONE {
            let rest = self.drv_len[cur as usize] - x;
            leader_gap = rest;
            let mut gap = f64::MAX;
            for &k in &self.lane_links[target as usize] {
                if let Some(&c) = self.lists[(self.n_lanes + k) as usize].last() {
                    let cv = &self.vehicles[c as usize];
                    if cv.x + rest < gap {
                        gap = cv.x + rest;
                        if gap < cv.p.len {
                            leader = c;
                            leader_gap = rest - (cv.p.len - gap);
                        }
                    }
                }
            }
        } else {
            let l = &self.vehicles[leader as usize];
            leader_gap = l.x - x - l.p.len;
        }
        let follower = self.vehicle_before(target, x, seg);
        let follower_gap = if follower != NONE {
            x - self.vehicles[follower as usize].x - len
        } else {
            f64::MAX
        };
        let s = &mut self.lc_mut().veh[vid as usize];
        s.target_leader = leader;
        s.target_follower = follower;
        s.leader_gap = leader_gap;
        s.follower_gap = follower_gap;
    }

    /// `Vehicle::receiveSignal`.
    fn receive_signal(&mut self, vid: u32, sender: u32) {
        let me = self.lc().veh[vid as usize];
        if me.changing {
            return;
        }
        let cur = if me.recv != NONE {
            self.vehicles[me.recv as usize].priority
        } else {
            -1
        };
        let new = self.vehicles[sender as usize].priority;
        if (me.recv == NONE || cur < new)
            && (me.send.is_none() || self.vehicles[vid as usize].priority < new)
        {
            self.lc_mut().veh[vid as usize].recv = sender;
        }
    }

    /// `SimpleLaneChange::safeGapBefore`.
    fn safe_gap_before(&self, vid: u32) -> f64 {
        let f = self.lc().veh[vid as usize].target_follower;
        if f == NONE {
            0.0
        } else {
            self.vehicles[f as usize].min_brake_distance()
        }
    }

    /// `threadInitSegments`, `threadPlanLaneChange` and `scheduleLaneChange` (§1.4 step 4,
    /// before the extra leader pass).
    pub(super) fn plan_lane_change(&mut self, net: &RoadNet) {
        self.lc_mut().promoted.clear();
        let mut buffer = std::mem::take(&mut self.lc_mut().buffer);
        buffer.clear();
        for w in 0..self.running_set.n_words() {
            for vid in super::bits_of(w, self.running_set.word(w)) {
                if self.vehicles[vid as usize].shadow {
                    continue;
                }
                self.make_signal(net, vid);
                if self.plan_change(vid) {
                    buffer.push(vid);
                }
            }
        }
        {
            let lc = self.lc();
            let urgency = |v: &u32| lc.veh[*v as usize].send.map_or(0, |s| s.urgency);
            crate::cxx::sort(&mut buffer, &|a, b| urgency(a) > urgency(b));
        }
        for &vid in &buffer {
            self.update_leader_and_follower(vid);
            let s = self.lc().veh[vid as usize];
            if s.target_leader != NONE {
                self.receive_signal(s.target_leader, vid);
            }
            if s.target_follower != NONE {
                self.receive_signal(s.target_follower, vid);
            }
            let s = self.lc().veh[vid as usize];
            let can_change = s.send.is_some() && s.recv == NONE;
            if self.plan_change(vid) && can_change && !s.changing {
                let v = &self.vehicles[vid as usize];
                let gap_valid = s.leader_gap >= v.min_brake_distance()
                    && s.follower_gap >= self.safe_gap_before(vid);
                if gap_valid && v.drivable < self.n_lanes {
                    self.insert_shadow(net, vid);
                }
            }
        }
        self.lc_mut().buffer = buffer;
    }

    /// `Engine::insertShadow` with `LaneChange::insertShadow`: a copy of `vid` with a new
    /// priority on its target lane, at the same distance, before its target follower.
    fn insert_shadow(&mut self, net: &RoadNet, vid: u32) {
        let priority = self.draw_priority();
        let s = self.lc().veh[vid as usize];
        let target = s.send.map_or(NONE, |g| g.target);
        let k = self.route_index(vid);
        let fi = self.vehicles[vid as usize].route;
        let (off, len, complete) = match self.lc().paths.get(&(fi, k, target)) {
            Some(&p) => p,
            None => {
                let off = self.paths.len() as u32;
                let complete = match self.flows[fi as usize].route.as_deref() {
                    Some(r) => route::drivable_path(net, &r[k as usize..], target, &mut self.paths),
                    None => {
                        self.paths.push(target);
                        false
                    }
                };
                let p = (off, self.paths.len() as u32 - off, complete);
                self.lc_mut().paths.insert((fi, k, target), p);
                p
            }
        };
        let mut shadow: Vehicle = self.vehicles[vid as usize].clone();
        shadow.shadow = true;
        shadow.priority = priority;
        shadow.serial = self.next_serial;
        self.next_serial += 1;
        shadow.drivable = target;
        shadow.path_off = off;
        shadow.path_len = len;
        shadow.path_complete = complete;
        shadow.pos = 0;
        shadow.next = self.path_entry(off, len, 1);
        shadow.blocker = NONE;
        shadow.status = Status::Running;
        shadow.log_seen = (u64::MAX, NONE);
        let sid = match self.free.pop() {
            Some(slot) => {
                self.vehicles[slot as usize] = shadow;
                slot
            }
            None => {
                self.vehicles.push(shadow);
                self.running_set.grow(self.vehicles.len());
                self.moved.push(false);
                (self.vehicles.len() - 1) as u32
            }
        };
        self.lc_reset_slot(sid);
        let last = self.on_last_road(vid, k);
        let key = (
            self.vehicles[vid as usize].flow,
            self.vehicles[vid as usize].seq,
        );
        {
            let lc = self.lc_mut();
            let o = &mut lc.veh[vid as usize];
            o.changing = true;
            o.partner_type = 1;
            o.partner = sid;
            let (offset, segment) = (o.offset, o.segment);
            let sh = &mut lc.veh[sid as usize];
            sh.partner_type = 2;
            sh.partner = vid;
            sh.offset = offset;
            sh.segment = segment;
            sh.road_base = k;
            lc.counts.shadows_created += 1;
            if last {
                lc.counts.shadows_on_last_road += 1;
            }
            if lc.shadow_ids.insert(key) {
                lc.counts.shadow_ids += 1;
            }
            if lc.exit_lane[target as usize] && lc.shadow_ids_exit.insert(key) {
                lc.counts.shadow_ids_on_exit_roads += 1;
            }
        }
        self.running_set.insert(sid);
        self.running += 1;
        // the lane's list, before the target follower
        let follower = s.target_follower;
        let list = &mut self.lists[target as usize];
        let at = if follower == NONE {
            list.len()
        } else {
            list.iter()
                .position(|&f| f == follower)
                .unwrap_or(list.len())
        };
        list.insert(at, sid);
        self.occupied.insert(target);
        // its segment, before the first vehicle not ahead of it
        let x = self.vehicles[sid as usize].x;
        let seg = s.segment as usize;
        let mut lc = self.lc.take().expect("lane change on");
        if let Some(segv) = lc.segs[target as usize].get_mut(seg) {
            let at = segv
                .iter()
                .position(|&o| self.vehicles[o as usize].x <= x)
                .unwrap_or(segv.len());
            segv.insert(at, sid);
        }
        self.lc = Some(lc);
    }

    /// `SimpleLaneChange::yieldSpeed`: the speed a vehicle that received a signal keeps to let
    /// the sender in (100: no limit).
    pub(super) fn yield_speed(&self, vid: u32) -> f64 {
        let lc = self.lc();
        let src = lc.veh[vid as usize].recv;
        if src == NONE || lc.veh[src as usize].target_leader == vid {
            return 100.0;
        }
        let s = &self.vehicles[src as usize];
        let me = &self.vehicles[vid as usize];
        let gap = lc.veh[src as usize].follower_gap - self.safe_gap_before(src);
        let v = no_collision_speed(
            s.v,
            s.p.max_neg_acc,
            me.v,
            me.p.max_neg_acc,
            gap,
            self.interval,
            0.0,
        );
        if v < 0.0 { 100.0 } else { v }
    }

    /// The partner's minimum speed of `vehicleControl`: a vehicle and its shadow both take
    /// the smaller of their two next speeds (in `act.speed`, before the displacement).
    pub(super) fn pair_speeds(&mut self, order: &[u32]) {
        let mut involved = std::mem::take(&mut self.lc_mut().involved);
        involved.clear();
        for &vid in order {
            let s = &self.lc().veh[vid as usize];
            if s.partner != NONE {
                involved.push(vid);
            }
        }
        involved.sort_unstable();
        for &vid in &involved {
            let s = self.lc().veh[vid as usize];
            if s.partner_type == 1 {
                let p = s.partner;
                if self.vehicles[p as usize].status != Status::Running {
                    continue;
                }
                let m = min2(
                    self.vehicles[vid as usize].act.speed,
                    self.vehicles[p as usize].act.speed,
                );
                self.vehicles[vid as usize].act.speed = m;
                self.vehicles[p as usize].act.speed = m;
            }
        }
        self.lc_mut().involved = involved;
    }

    /// The tail of `vehicleControl` for the vehicles with a partner, in slot order: a shadow
    /// that would move onto another drivable aborts the change; a changing vehicle moves
    /// sideways and, at the full offset, hands its id to its shadow and leaves.
    pub(super) fn lane_change_control(&mut self) {
        let involved = std::mem::take(&mut self.lc_mut().involved);
        let now = self.time();
        for &vid in &involved {
            let s = self.lc().veh[vid as usize];
            let v = &self.vehicles[vid as usize];
            if s.partner_type == 2 && v.act.pos != v.pos && !v.act.end {
                // `Vehicle::abortLaneChange`
                self.vehicles[vid as usize].act.end = true;
                let p = s.partner;
                let lc = self.lc_mut();
                let o = &mut lc.veh[p as usize];
                o.changing = false;
                o.partner_type = 0;
                o.offset = 0.0;
                o.partner = NONE;
                lc.counts.changes_aborted += 1;
                self.clear_signal(vid);
            }
            let s = self.lc().veh[vid as usize];
            if s.changing {
                let v = &self.vehicles[vid as usize];
                let dir = f64::from(s.send.map_or(0, |g| g.direction));
                let target = s.send.map_or(NONE, |g| g.target);
                let lc = self.lc();
                let cur_w = if v.drivable < self.n_lanes {
                    lc.lane_width[v.drivable as usize]
                } else {
                    4.0
                };
                let max_offset =
                    (lc.lane_width.get(target as usize).copied().unwrap_or(0.0) + cur_w) / 2.0;
                let mut new_offset =
                    (s.offset + max2(0.2 * v.act.speed, 1.0) * self.interval * dir).abs();
                new_offset = min2(new_offset, max_offset);
                self.lc_mut().veh[vid as usize].offset = new_offset * dir;
                if new_offset >= max_offset {
                    self.finish_changing(vid, now);
                }
            }
        }
        for &vid in &involved {
            let v = &self.vehicles[vid as usize];
            self.moved[vid as usize] = v.act.end || v.act.pos != v.pos;
        }
        self.lc_mut().involved = involved;
    }

    /// `Vehicle::finishChanging`: the shadow takes the id, the original leaves (not counted
    /// as finished).
    fn finish_changing(&mut self, vid: u32, now: f64) {
        let p = self.lc().veh[vid as usize].partner;
        {
            let lc = self.lc_mut();
            let o = &mut lc.veh[vid as usize];
            o.changing = false;
            o.finished = true;
            o.last_change_time = now;
            o.partner = NONE;
            lc.counts.changes_finished += 1;
        }
        if p != NONE {
            if self.vehicles[p as usize].shadow {
                let serial = self.vehicles[vid as usize].serial;
                let sh = &mut self.vehicles[p as usize];
                sh.shadow = false;
                sh.serial = serial;
                sh.log_seen = (u64::MAX, NONE);
                self.lc_mut().promoted.push((serial, p));
            }
            let sh = &mut self.lc_mut().veh[p as usize];
            sh.partner_type = 0;
            sh.offset = 0.0;
            sh.partner = NONE;
        }
        self.clear_signal(vid);
        self.vehicles[vid as usize].act.end = true;
    }

    /// A vehicle leaves: a partner that still points at it (CityFlow would keep a dangling
    /// pointer; only a shadow and its original that do not leave together can get here)
    /// forgets it.
    pub(super) fn lc_unlink(&mut self, vid: u32) {
        let lc = self.lc_mut();
        let p = lc.veh[vid as usize].partner;
        if p != NONE && lc.veh[p as usize].partner == vid {
            let o = &mut lc.veh[p as usize];
            o.partner = NONE;
            o.partner_type = 0;
            o.offset = 0.0;
            o.changing = false;
        }
        lc.veh[vid as usize].partner = NONE;
    }

    /// A shadow left and was counted as a finished vehicle.
    pub(super) fn lc_shadow_counted(&mut self) {
        self.lc_mut().counts.shadows_counted_finished += 1;
    }

    /// Whether a vehicle that leaves now is an original whose lane change finished (CityFlow
    /// then does not count it as finished).
    pub(super) fn lc_finished(&self, vid: u32) -> bool {
        self.lc
            .as_ref()
            .is_some_and(|lc| lc.veh[vid as usize].finished)
    }

    /// `LaneChange::clearSignal`.
    pub(super) fn clear_signal(&mut self, vid: u32) {
        let s = &mut self.lc_mut().veh[vid as usize];
        s.target_leader = NONE;
        s.target_follower = NONE;
        s.last_dir = s.send.map_or(0, |g| g.direction);
        if s.changing {
            return;
        }
        s.send = None;
        s.recv = NONE;
    }
}
