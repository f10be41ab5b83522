//! The engine's side of CityFlow's Python API (CITYFLOW_MODEL.md §1.11): the commands that
//! change a vehicle or the random stream (`set_vehicle_speed`, `set_vehicle_route`,
//! `push_vehicle`, `set_random_seed`), with CityFlow's semantics and RNG draws. The queries
//! live on [`crate::World`] (`crate::api`).

use super::{Engine, Rng};
use crate::flow::Flow;
use crate::roadnet::RoadNet;
use crate::route;
use crate::vehicle::{NONE, Status, Vehicle, VehicleParams};

impl Engine {
    /// `set_random_seed`: reseeds the engine's Mersenne Twister (the seed of the config is
    /// what `reset(seed=True)` goes back to).
    pub fn set_random_seed(&mut self, seed: u32) {
        self.rng = Rng::new(seed);
    }

    /// The random stream's state (kept across `reset(seed=False)`).
    pub fn rng(&self) -> &Rng {
        &self.rng
    }

    /// Replaces the random stream's state.
    pub fn set_rng(&mut self, rng: Rng) {
        self.rng = rng;
    }

    /// The vehicle slot of a live (waiting or running) vehicle by its printable id.
    pub fn find_vehicle(&self, id: &str) -> Option<u32> {
        let (base, shadow) = match id.strip_suffix("_shadow") {
            Some(b) => (b, true),
            None => (id, false),
        };
        let (manual, flow, seq) = if let Some(k) = base.strip_prefix("manually_pushed_") {
            (true, None, k.parse::<u32>().ok()?)
        } else {
            let (f, k) = base.strip_prefix("flow_")?.split_once('_')?;
            (false, Some(f.parse::<u32>().ok()?), k.parse::<u32>().ok()?)
        };
        self.vehicles
            .iter()
            .position(|v| {
                v.status != Status::Gone
                    && v.shadow == shadow
                    && v.manual == manual
                    && v.seq == seq
                    && flow.is_none_or(|f| v.flow == f)
            })
            .map(|i| i as u32)
    }

    /// `set_vehicle_speed`: the vehicle's car-following speed is `speed` (at most the
    /// collision-free speed behind a leader) in the next step it moves, then the custom speed
    /// is gone, as in CityFlow (`Buffer::customSpeed`, cleared by `Vehicle::update`).
    pub fn set_custom_speed(&mut self, vid: u32, speed: f64) {
        let n = self.vehicles.len();
        if self.custom_speed.len() < n {
            self.custom_speed.resize(n, f64::NAN);
        }
        self.custom_speed[vid as usize] = speed;
        self.any_custom = true;
    }

    /// The custom speed set for `vid`, if any.
    #[inline]
    pub(super) fn custom_speed_of(&self, vid: u32) -> Option<f64> {
        if !self.any_custom {
            return None;
        }
        self.custom_speed
            .get(vid as usize)
            .copied()
            .filter(|s| !s.is_nan())
    }

    /// After a step: the vehicles that moved used their custom speed up.
    pub(super) fn clear_used_custom_speeds(&mut self) {
        if !self.any_custom {
            return;
        }
        let mut left = false;
        for (vid, s) in self.custom_speed.iter_mut().enumerate() {
            if s.is_nan() {
                continue;
            }
            // a running vehicle committed this step's action; a gone one left (its slot may
            // be reused); a waiting one keeps it for its first step on the network
            if self
                .vehicles
                .get(vid)
                .is_none_or(|v| v.status != Status::Waiting)
            {
                *s = f64::NAN;
            } else {
                left = true;
            }
        }
        self.any_custom = left;
    }

    /// `set_vehicle_route` (`Router::setRoute`): the vehicle drives from its current road
    /// through `anchors` by the shortest paths. False (and nothing changes) when it is on a
    /// lane link or not on the network, when a leg has no path, or when its current lane
    /// cannot reach the new route's next road.
    pub fn set_route(&mut self, net: &RoadNet, vid: u32, anchors: &[u32]) -> bool {
        let v = &self.vehicles[vid as usize];
        if v.status != Status::Running || v.drivable >= self.n_lanes {
            return false;
        }
        let lane = v.drivable;
        let cur_road = net.lanes[lane as usize].road;
        let mut all = Vec::with_capacity(anchors.len() + 1);
        all.push(cur_road);
        all.extend_from_slice(anchors);
        let Some(new_route) = route::expand(net, &all) else {
            return false;
        };
        // `onValidLane`: on the last road, or a link to the next road
        if new_route.len() > 1 && !net.lane_reaches(lane, new_route[1]) {
            return false;
        }
        let off = self.paths.len() as u32;
        let complete = route::drivable_path(net, &new_route, lane, &mut self.paths);
        let len = self.paths.len() as u32 - off;
        let base = &self.flows[self.vehicles[vid as usize].route as usize];
        let flow = Flow {
            params: base.params,
            route: Some(new_route),
            interval: 1.0,
            start_time: i32::MAX,
            end_time: -1,
            now_time: 0.0,
            count: 0,
            valid: true,
            paths: Vec::new(),
            first_road: cur_road,
        };
        self.flows.push(flow);
        let next = self.path_entry(off, len, 1);
        let v = &mut self.vehicles[vid as usize];
        v.route = (self.flows.len() - 1) as u32;
        v.path_off = off;
        v.path_len = len;
        v.path_complete = complete;
        v.pos = 0;
        v.next = next;
        self.lc_rerouted(vid);
        true
    }

    /// `push_vehicle`: a new vehicle `manually_pushed_<k>` with parameters `p` and initial
    /// speed `speed`, on the route through `anchors`, queued for route planning on its first
    /// road (it enters in a later step like a flow's vehicle). Draws its priority and the
    /// thread index as CityFlow does. Returns `k`.
    pub fn push_manual(
        &mut self,
        net: &RoadNet,
        p: VehicleParams,
        speed: f64,
        anchors: &[u32],
    ) -> u32 {
        let priority = self.draw_priority_and_thread();
        let route = route::expand(net, anchors)
            .filter(|r| route::first_lane_candidates(net, r).next().is_some());
        let first_road = anchors[0];
        self.flows.push(Flow {
            params: p,
            route,
            interval: 1.0,
            start_time: i32::MAX,
            end_time: -1,
            now_time: 0.0,
            count: 1,
            valid: true,
            paths: Vec::new(),
            first_road,
        });
        let fi = (self.flows.len() - 1) as u32;
        let k = self.manual_count;
        self.manual_count += 1;
        let mut vehicle = Vehicle::waiting(
            (fi, k, self.next_serial),
            priority,
            self.step as f64 * self.interval,
            p,
            p.max_speed * p.max_speed / p.usual_neg_acc / 2.0 + p.max_speed * self.interval * 2.0,
        );
        vehicle.manual = true;
        vehicle.v = speed;
        self.next_serial += 1;
        let vid = self.new_slot(vehicle);
        self.plan.push((first_road, vid));
        k
    }

    /// The indices of the roads a vehicle still drives, from its current one
    /// (on a lane link: from the road it came from), as `Router::getFollowingRoads`.
    pub fn following_roads(&self, vid: u32) -> Vec<u32> {
        let v = &self.vehicles[vid as usize];
        let Some(route) = self.flows[v.route as usize].route.as_deref() else {
            return Vec::new();
        };
        // the path alternates lane, link, lane…: the road index in the route is the number
        // of lanes passed
        let k = (self.path_road_base(vid) + v.pos / 2) as usize;
        route.get(k..).map(<[u32]>::to_vec).unwrap_or_default()
    }

    /// A vehicle's leader ([`crate::vehicle::NONE`] if none).
    pub fn leader_of(&self, vid: u32) -> u32 {
        self.vehicles[vid as usize].leader
    }

    /// Puts `vehicle` in a free slot (or a new one) and returns the slot.
    pub(super) fn new_slot(&mut self, vehicle: Vehicle) -> u32 {
        let vid = match self.free.pop() {
            Some(slot) => {
                let old_gap = self.vehicles[slot as usize].gap;
                self.vehicles[slot as usize] = vehicle;
                if self.lc.is_some() {
                    // CityFlow leaves a new vehicle's gap uninitialised, and the lane-change
                    // signal reads it while the vehicle has no leader: like the memory of the
                    // vehicle freed last that malloc hands out again, the slot keeps the gap of
                    // its previous vehicle (a fresh slot starts at 0)
                    self.vehicles[slot as usize].gap = old_gap;
                }
                slot
            }
            None => {
                self.vehicles.push(vehicle);
                self.running_set.grow(self.vehicles.len());
                self.moved.push(false);
                (self.vehicles.len() - 1) as u32
            }
        };
        self.lc_reset_slot(vid);
        vid
    }
}

/// CityFlow's `VehicleInfo` defaults (`vehicle.h`): what `push_vehicle` uses for a key its
/// dict leaves out.
pub const PUSH_DEFAULTS: VehicleParams = VehicleParams {
    len: 5.0,
    width: 2.0,
    max_pos_acc: 4.5,
    max_neg_acc: 4.5,
    usual_pos_acc: 2.5,
    usual_neg_acc: 2.5,
    min_gap: 2.0,
    max_speed: 16.66667,
    headway_time: 1.0,
    yield_distance: 5.0,
    turn_speed: 8.3333,
};

/// The most vehicles one run may have made for its archive to load (67 million): a bound on
/// the per-serial tables a restored state can make the next steps allocate.
pub const MAX_SERIALS: u32 = 1 << 26;

/// Vehicle parameters a step can use: finite, the accelerations and the speed positive.
fn params_ok(p: &VehicleParams) -> bool {
    let all = [
        p.len,
        p.width,
        p.max_pos_acc,
        p.max_neg_acc,
        p.usual_pos_acc,
        p.usual_neg_acc,
        p.min_gap,
        p.max_speed,
        p.headway_time,
        p.yield_distance,
        p.turn_speed,
    ];
    all.iter().all(|x| x.is_finite())
        && p.max_pos_acc > 0.0
        && p.max_neg_acc > 0.0
        && p.usual_pos_acc > 0.0
        && p.usual_neg_acc > 0.0
        && p.max_speed > 0.0
        && p.turn_speed > 0.0
        && p.len >= 0.0
}

impl Engine {
    /// Whether a restored engine (from an archive file) fits the network of `initial` (the
    /// engine as loaded from the same roadnet and flows) and holds only indices that exist:
    /// the checks that make stepping it safe. Names the first thing that does not fit.
    pub(crate) fn check_restored(&self, net: &RoadNet, initial: &Engine) -> Result<(), String> {
        let n_roads = net.roads.len() as u32;
        let same = |what: &str, ok: bool| {
            if ok {
                Ok(())
            } else {
                Err(format!("its {what} differ from this engine's roadnet"))
            }
        };
        same(
            "lane lengths",
            self.n_lanes == initial.n_lanes
                && self.drv_len.len() == initial.drv_len.len()
                && self
                    .drv_len
                    .iter()
                    .zip(&initial.drv_len)
                    .all(|(a, b)| a.to_bits() == b.to_bits()),
        )?;
        same(
            "lane links",
            self.link_start == initial.link_start
                && self.link_end == initial.link_end
                && self.lane_links == initial.lane_links
                && self.inter_links == initial.inter_links
                && self.linked_inters == initial.linked_inters
                && self.link_rl_index == initial.link_rl_index
                && self.link_turn == initial.link_turn
                && self.link_rank == initial.link_rank
                && self.drv_speed.len() == initial.drv_speed.len(),
        )?;
        same(
            "per-drivable tables",
            self.lists.len() == initial.lists.len()
                && self.waiting.len() == initial.waiting.len()
                && self.is_dirty.len() == initial.is_dirty.len()
                && self.notify_mark.len() == initial.notify_mark.len()
                && self.link_green.len() == initial.link_green.len()
                && self.occupied.n_words() == initial.occupied.n_words()
                && self.waiting_lanes.n_words() == initial.waiting_lanes.n_words(),
        )?;
        same(
            "per-intersection tables",
            self.phase.len() == initial.phase.len()
                && self.remain.len() == initial.remain.len()
                && self.timed.len() == initial.timed.len()
                && self.green_phase.len() == initial.green_phase.len()
                && self.link_runs.len() == initial.link_runs.len(),
        )?;
        same(
            "file flows",
            self.flows.len() >= initial.flows.len() && self.by_start == initial.by_start,
        )?;
        if self.interval.to_bits() != initial.interval.to_bits()
            || !self.flow_clock.is_finite()
            || !self.cum_tt.is_finite()
            || self.remain.iter().any(|r| !r.is_finite())
        {
            return Err("its interval differs from this engine's config".into());
        }
        let n_veh = self.vehicles.len();
        let n_drv = self.lists.len() as u32;
        // serials index per-vehicle tables (the log-ATT's): bounded, each below the next one
        if self.next_serial > MAX_SERIALS
            || self
                .vehicles
                .iter()
                .any(|v| v.status != Status::Gone && v.serial >= self.next_serial)
        {
            return Err(format!(
                "its vehicle serials are out of range (at most {MAX_SERIALS} vehicles a run)"
            ));
        }
        if self.moved.len() != n_veh
            || self.running_set.n_words() < n_veh.div_ceil(64)
            || self.custom_speed.len() > n_veh
        {
            return Err("its vehicle tables have different lengths".into());
        }
        let slot_ok = |vid: u32| (vid as usize) < n_veh;
        for (d, list) in self.lists.iter().enumerate() {
            if !list.iter().all(|&v| slot_ok(v)) {
                return Err(format!("drivable {d} lists a vehicle that does not exist"));
            }
        }
        for (l, w) in self.waiting.iter().enumerate() {
            if !w.iter().all(|&v| slot_ok(v)) {
                return Err(format!("lane {l} waits for a vehicle that does not exist"));
            }
        }
        if !self.free.iter().all(|&v| slot_ok(v))
            || !self.plan.iter().all(|&(r, v)| slot_ok(v) && r < n_roads)
            || !self.active.iter().all(|&f| (f as usize) < self.flows.len())
            || self.next_start > self.by_start.len()
        {
            return Err("its vehicle or flow indices are out of range".into());
        }
        if !self.paths.iter().all(|&d| d < n_drv) {
            return Err("a vehicle path names a drivable that does not exist".into());
        }
        for (i, f) in self.flows.iter().enumerate() {
            let roads_ok = f.first_road < n_roads
                && f.route.as_ref().is_none_or(|r| {
                    r.len() > 1
                        && r.iter().all(|&x| x < n_roads)
                        && route::first_lane_candidates(net, r).next().is_some()
                });
            let paths_ok = f.paths.iter().all(|&(lane, off, len, _)| {
                lane < self.n_lanes && (off as usize + len as usize) <= self.paths.len()
            });
            if !roads_ok || !paths_ok {
                return Err(format!("flow {i}'s route or paths are out of range"));
            }
            // the generator's clock: between decisions `now_time` stays below
            // `interval + T` (a flow not yet started holds `interval`)
            let clock_ok = f.interval.is_finite()
                && f.interval > 0.0
                && f.now_time.is_finite()
                && f.now_time >= 0.0
                && f.now_time <= f.interval + self.interval * (1.0 + 1e-9);
            if !clock_ok || !params_ok(&f.params) {
                return Err(format!(
                    "flow {i}'s interval, clock or vehicle is out of range"
                ));
            }
            // a file flow is the config's (only its generator state moves); one made by the
            // API never generates
            let same_flow = match initial.flows.get(i) {
                Some(g) => {
                    f.params == g.params
                        && f.interval.to_bits() == g.interval.to_bits()
                        && (f.start_time, f.end_time, f.first_road)
                            == (g.start_time, g.end_time, g.first_road)
                        && f.route == g.route
                }
                None => f.interval == 1.0 && f.start_time == i32::MAX && f.end_time == -1,
            };
            if !same_flow {
                return Err(format!("flow {i} is not this engine's"));
            }
        }
        for (vid, v) in self.vehicles.iter().enumerate() {
            if v.status == Status::Gone {
                continue;
            }
            let path_ok = (v.path_off as usize + v.path_len as usize) <= self.paths.len()
                && (v.status == Status::Waiting || v.pos < v.path_len);
            let refs_ok = (v.drivable < n_drv || v.drivable == NONE)
                && (v.prev_drivable < n_drv || v.prev_drivable == NONE)
                && (v.next < n_drv || v.next == NONE)
                && (v.leader == NONE || slot_ok(v.leader))
                && (v.blocker == NONE || slot_ok(v.blocker))
                && (v.act.blocker == NONE || slot_ok(v.act.blocker))
                && (v.act.pos < v.path_len || v.path_len == 0)
                && (v.flow as usize) < self.flows.len()
                && (v.route as usize) < self.flows.len();
            if !path_ok || !refs_ok || !params_ok(&v.p) || !v.approach_dist.is_finite() {
                return Err(format!("vehicle slot {vid} refers to what does not exist"));
            }
        }
        let n_links = self.link_runs.len();
        let scratch_ok = self.touched.iter().all(|&k| (k as usize) < n_links)
            && self.link_runs.iter().all(|&(off, n)| {
                usize::try_from(u64::from(off) + u64::from(n))
                    .is_ok_and(|end| end <= self.runs.len())
            })
            && self.runs.iter().all(|run| slot_ok(run.vehicle))
            && {
                // the next step resets the runs of the touched links only
                let mut listed = vec![false; n_links];
                for &k in &self.touched {
                    listed[k as usize] = true;
                }
                self.link_runs
                    .iter()
                    .zip(&listed)
                    .all(|(&(_, n), &t)| n == 0 || t)
            }
            && self
                .notify_links
                .iter()
                .all(|&k| (k as usize) < self.notify_mark.len())
            && self.occ_list.iter().all(|&d| d < n_drv)
            && self.dirty.iter().all(|&d| d < n_drv)
            && self.order.iter().all(|&v| slot_ok(v))
            && self.push.iter().all(|&(v, _)| slot_ok(v))
            && self.green_phase.iter().all(|&p| p == NONE || p < u32::MAX)
            && self
                .phase
                .iter()
                .zip(&net.intersections)
                .all(|(&p, it)| it.phases.is_empty() || (p as usize) < it.phases.len());
        if !scratch_ok {
            return Err("its step tables or phases are out of range".into());
        }
        self.check_membership()?;
        if self.lc.is_some() != initial.lc.is_some() {
            return Err("its lane-change model is not this engine's (laneChange)".into());
        }
        if let Some(lc) = &self.lc {
            lc.check_restored(n_veh, self.n_lanes as usize, self.paths.len())?;
        } else if self
            .vehicles
            .iter()
            .any(|v| v.shadow && v.status != Status::Gone)
        {
            return Err("it has lane-change shadows but no lane-change model".into());
        }
        Ok(())
    }
}

impl Engine {
    /// The membership invariants a step relies on: each running vehicle sits on the drivable
    /// its path says, once, in that drivable's list; each waiting one in its lane's buffer;
    /// the occupancy sets and counters agree with the lists.
    fn check_membership(&self) -> Result<(), String> {
        let n_veh = self.vehicles.len();
        let mut seen = vec![0u8; n_veh];
        for (d, list) in self.lists.iter().enumerate() {
            if list.is_empty() == self.occupied.contains(d as u32) {
                return Err(format!(
                    "drivable {d}'s occupancy mark disagrees with its list"
                ));
            }
            for &vid in list {
                let v = &self.vehicles[vid as usize];
                seen[vid as usize] += 1;
                if v.status != Status::Running || v.drivable != d as u32 {
                    return Err(format!("drivable {d} lists vehicle slot {vid}, not on it"));
                }
            }
        }
        for (l, w) in self.waiting.iter().enumerate() {
            if w.is_empty() == self.waiting_lanes.contains(l as u32) {
                return Err(format!("lane {l}'s waiting mark disagrees with its buffer"));
            }
            for &vid in w {
                let v = &self.vehicles[vid as usize];
                seen[vid as usize] += 1;
                if v.status != Status::Waiting || v.drivable != l as u32 {
                    return Err(format!(
                        "lane {l} waits for vehicle slot {vid}, not waiting there"
                    ));
                }
            }
        }
        for &(_, vid) in &self.plan {
            seen[vid as usize] += 1;
            if self.vehicles[vid as usize].status != Status::Waiting {
                return Err(format!("vehicle slot {vid} is planned but not waiting"));
            }
        }
        for &vid in &self.free {
            seen[vid as usize] += 1;
            if self.vehicles[vid as usize].status != Status::Gone {
                return Err(format!("vehicle slot {vid} is free but not gone"));
            }
        }
        let mut running = 0u64;
        for (vid, v) in self.vehicles.iter().enumerate() {
            if seen[vid] != 1 {
                return Err(format!("vehicle slot {vid} is held {} times", seen[vid]));
            }
            let is_running = v.status == Status::Running;
            if is_running != self.running_set.contains(vid as u32) {
                return Err(format!("vehicle slot {vid}'s running mark disagrees"));
            }
            if is_running {
                running += 1;
                let at = |k: u32| self.path_entry(v.path_off, v.path_len, k);
                if at(v.pos) != v.drivable || at(v.pos + 1) != v.next {
                    return Err(format!("vehicle slot {vid} is not where its path says"));
                }
                if !(v.x.is_finite() && v.v.is_finite() && v.gap.is_finite()) {
                    return Err(format!("vehicle slot {vid} has a non-finite state"));
                }
            }
        }
        if running != self.running {
            return Err(format!(
                "{} running vehicles counted, {running} found",
                self.running
            ));
        }
        Ok(())
    }
}
