//! The engine: CityFlow's `nextStep` (flows, route planning, insertion, lane change when on, cross notification, synchronous action, location and leader updates) over index-based state.
//!
//! The engine owns only mutable state and takes the static [`RoadNet`] by reference.
//! Drivables are numbered lanes first (`0..n_lanes`), then lane links (`n_lanes + link`).

use std::collections::{BTreeSet, VecDeque};

mod api;
pub use api::PUSH_DEFAULTS;
mod bitset;
mod rng;
pub use rng::Rng;
mod crossing;
mod insertion;
mod lane_change;

pub use lane_change::LaneChangeCounts;

pub(crate) use bitset::{BitSet, bits_of};

use crate::flow::Flow;
use crate::geometry::{max2, min2};
use crate::roadnet::RoadNet;
use crate::vehicle::{Action, NONE, NOT_ON_LINK, Status, Vehicle, no_collision_speed};

/// The parts of a world's step, in order, as [`Engine::step_with`] and
/// [`crate::World::step_timed`] report them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StepPart {
    /// Signal state machines and the clearance monitor (world).
    Signals,
    /// Flows, route planning and insertion from the waiting buffers.
    Insert,
    /// Link greens and cross notification.
    Notify,
    /// Every running vehicle's action (car following, intersections, right of way).
    Action,
    /// Moving vehicles between drivables, finishing.
    Location,
    /// Committing the actions (and, without lane change, the leaders within each drivable).
    Commit,
    /// Leaders and gaps (without lane change, of each drivable's front vehicle), and the
    /// built-in timers.
    Leaders,
    /// Log-ATT and queue bookkeeping (world).
    Metrics,
}

impl StepPart {
    /// Number of parts.
    pub const COUNT: usize = 8;
    /// All parts, in order.
    pub const ALL: [StepPart; StepPart::COUNT] = [
        StepPart::Signals,
        StepPart::Insert,
        StepPart::Notify,
        StepPart::Action,
        StepPart::Location,
        StepPart::Commit,
        StepPart::Leaders,
        StepPart::Metrics,
    ];

    /// A short lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            StepPart::Signals => "signals",
            StepPart::Insert => "insert",
            StepPart::Notify => "notify",
            StepPart::Action => "action",
            StepPart::Location => "location",
            StepPart::Commit => "commit",
            StepPart::Leaders => "leaders",
            StepPart::Metrics => "metrics",
        }
    }
}

/// How many vehicles ahead of the one being computed a pass over the vehicles asks the memory
/// for (the vehicle table of a large network does not stay in the near caches).
const PREFETCH_AHEAD: usize = 6;

/// Asks for the first `lines` cache lines of a vehicle (a hint: no effect on any value).
#[inline(always)]
fn prefetch_vehicle(v: &Vehicle, lines: usize) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        let p = std::ptr::from_ref(v).cast::<i8>();
        for line in 0..lines.min(4) {
            // SAFETY: a prefetch never faults and reads nothing; the address is within `v`
            // (a `Vehicle` is four 64-byte lines).
            unsafe { _mm_prefetch::<_MM_HINT_T0>(p.add(64 * line)) };
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (v, lines);
}

/// Mutable simulation state of one run.
#[derive(Clone, serde::Serialize, serde::Deserialize)]
pub struct Engine {
    /// Step length T.
    pub interval: f64,
    /// Steps done.
    pub step: u64,
    rng: Rng,
    /// Vehicle slots (a slot is reused after its vehicle is gone).
    pub vehicles: Vec<Vehicle>,
    free: Vec<u32>,
    priorities: BTreeSet<i32>,
    /// Flows in file order.
    pub flows: Vec<Flow>,
    by_start: Vec<u32>,
    next_start: usize,
    active: Vec<u32>,
    flow_clock: f64,
    paths: Vec<u32>,
    plan: Vec<(u32, u32)>,
    /// Waiting buffer of each lane, front first (change it only through the engine, which
    /// keeps `waiting_lanes` in step).
    pub waiting: Vec<VecDeque<u32>>,
    /// Vehicles on each drivable, front (largest x) first (change it only through the engine,
    /// which keeps `occupied` in step).
    pub lists: Vec<Vec<u32>>,
    /// Drivables whose list is not empty.
    occupied: BitSet,
    /// Lanes whose waiting buffer is not empty.
    waiting_lanes: BitSet,
    /// Vehicle slots whose vehicle is running.
    running_set: BitSet,
    /// Per vehicle slot: this step's action leaves the drivable (`act.end || act.pos != pos`),
    /// set with the action, so that `update_location` reads a dense flag per vehicle.
    moved: Vec<bool>,
    /// Scratch: occupied drivables in increasing order.
    occ_list: Vec<u32>,
    /// Each lane link's cross notifications this step: (offset, count) of its runs in `runs`
    /// (`(0, 0)`: none), reset through `touched`, the links that have runs.
    link_runs: Vec<(u32, u32)>,
    runs: Vec<crossing::NotifyRun>,
    touched: Vec<u32>,
    /// Scratch: the links whose crosses may be notified this step, and their marks.
    notify_links: Vec<u32>,
    notify_mark: Vec<bool>,
    /// Current phase index of every intersection (0 for virtual ones).
    pub phase: Vec<u32>,
    remain: Vec<f64>,
    /// Built-in timers on (`rlTrafficLight: false`).
    pub timer: bool,
    /// Per intersection: its built-in timer runs although `timer` is off (an intersection no
    /// controller takes, [`Engine::run_own_plan`]).
    timed: Vec<bool>,
    any_timed: bool,
    link_green: Vec<bool>,
    /// The phase `link_green` was last computed for, per intersection ([`NONE`]: never).
    green_phase: Vec<u32>,
    /// The lane links of each intersection (through their roadLinks).
    inter_links: Vec<Vec<u32>>,
    /// Intersections that have lane links.
    linked_inters: Vec<u32>,
    /// Each lane link's roadLink index within its intersection.
    link_rl_index: Vec<u32>,
    order: Vec<u32>,
    dirty: Vec<u32>,
    is_dirty: Vec<bool>,
    push: Vec<(u32, f64)>,
    n_lanes: u32,
    drv_len: Vec<f64>,
    drv_speed: Vec<f64>,
    link_start: Vec<u32>,
    link_end: Vec<u32>,
    link_turn: Vec<bool>,
    link_rank: Vec<u8>,
    lane_links: Vec<Vec<u32>>,
    /// Serials of the vehicles that finished this step (for log bookkeeping).
    pub finished_now: Vec<u32>,
    /// Finished vehicles.
    pub finished: u64,
    /// Σ travel time of finished vehicles.
    pub cum_tt: f64,
    /// Running vehicles.
    pub running: u64,
    /// Vehicles generated with a valid route.
    pub generated: u64,
    /// Vehicles that entered the network.
    pub entered: u64,
    /// Speed transitions from ≥ 0.1 to < 0.1 m/s.
    pub stops: u64,
    next_serial: u32,
    /// The lane-change model's state (`laneChange: true`), `None` when off.
    lc: Option<Box<lane_change::LaneChange>>,
    /// Per vehicle slot: a custom speed for its next step (`set_vehicle_speed`; NaN: none),
    /// read only while `any_custom`.
    custom_speed: Vec<f64>,
    any_custom: bool,
    /// Vehicles pushed through the API so far (the next `manually_pushed_<k>`).
    manual_count: u32,
    /// Threads that compute the vehicles' actions ([`Engine::set_threads`]). Not part of the
    /// state: a decoded engine runs on one thread.
    #[serde(skip, default = "one_thread")]
    threads: usize,
    /// Scratch of a parallel action pass: the actions in `order`.
    #[serde(skip)]
    acts: Vec<Action>,
}

/// The fewest running vehicles for which a step's action pass is split between threads (below
/// it waking the threads costs more than they save: measured on JiNan1's ~800).
pub const PARALLEL_MIN_VEHICLES: usize = 2048;

/// Most threads of the action pass.
pub const MAX_THREADS: usize = 256;

fn one_thread() -> usize {
    1
}

impl Engine {
    /// A new engine at step 0: every signalised intersection in phase `initial_phase`.
    pub fn new(
        net: &RoadNet,
        flows: Vec<Flow>,
        interval: f64,
        seed: u32,
        initial_phase: u32,
        timer: bool,
    ) -> Engine {
        let n_lanes = net.lanes.len() as u32;
        let n_drv = net.lanes.len() + net.links.len();
        let mut drv_len = Vec::with_capacity(n_drv);
        let mut drv_speed = Vec::with_capacity(n_drv);
        for l in &net.lanes {
            drv_len.push(l.length);
            drv_speed.push(l.max_speed);
        }
        for k in &net.links {
            drv_len.push(k.length);
            drv_speed.push(10000.0);
        }
        let mut by_start: Vec<u32> = (0..flows.len() as u32).collect();
        by_start.sort_by_key(|&i| (flows[i as usize].start_time, i));
        let phase = net
            .intersections
            .iter()
            .map(|it| {
                if it.is_virtual || it.phases.is_empty() {
                    0
                } else {
                    initial_phase.min(it.phases.len() as u32 - 1)
                }
            })
            .collect::<Vec<_>>();
        let mut inter_links = vec![Vec::new(); net.intersections.len()];
        for (k, link) in net.links.iter().enumerate() {
            let rl = &net.road_links[link.road_link as usize];
            inter_links[rl.intersection as usize].push(k as u32);
        }
        let linked_inters = (0..net.intersections.len() as u32)
            .filter(|&i| !inter_links[i as usize].is_empty())
            .collect();
        let remain = net
            .intersections
            .iter()
            .zip(&phase)
            .map(|(it, &p)| it.phases.get(p as usize).map_or(0.0, |ph| ph.time))
            .collect();
        Engine {
            interval,
            step: 0,
            rng: Rng::new(seed),
            vehicles: Vec::new(),
            free: Vec::new(),
            priorities: BTreeSet::new(),
            flows,
            by_start,
            next_start: 0,
            active: Vec::new(),
            flow_clock: 0.0,
            paths: Vec::new(),
            plan: Vec::new(),
            waiting: vec![VecDeque::new(); net.lanes.len()],
            lists: vec![Vec::new(); n_drv],
            occupied: BitSet::new(n_drv),
            waiting_lanes: BitSet::new(net.lanes.len()),
            running_set: BitSet::new(0),
            moved: Vec::new(),
            occ_list: Vec::new(),
            link_runs: vec![(0, 0); net.links.len()],
            runs: Vec::new(),
            touched: Vec::new(),
            notify_links: Vec::new(),
            notify_mark: vec![false; net.links.len()],
            phase,
            remain,
            timer,
            timed: vec![false; net.intersections.len()],
            any_timed: false,
            link_green: vec![false; net.links.len()],
            green_phase: vec![NONE; net.intersections.len()],
            inter_links,
            linked_inters,
            link_rl_index: net
                .links
                .iter()
                .map(|k| net.road_links[k.road_link as usize].index)
                .collect(),
            order: Vec::new(),
            dirty: Vec::new(),
            is_dirty: vec![false; n_drv],
            push: Vec::new(),
            n_lanes,
            drv_len,
            drv_speed,
            link_start: net.links.iter().map(|k| k.start_lane).collect(),
            link_end: net.links.iter().map(|k| k.end_lane).collect(),
            link_turn: net.links.iter().map(|k| k.movement.is_turn()).collect(),
            link_rank: net.links.iter().map(|k| k.movement.rank()).collect(),
            lane_links: net.lanes.iter().map(|l| l.links.clone()).collect(),
            finished_now: Vec::new(),
            finished: 0,
            cum_tt: 0.0,
            running: 0,
            generated: 0,
            entered: 0,
            stops: 0,
            next_serial: 0,
            lc: None,
            custom_speed: Vec::new(),
            any_custom: false,
            manual_count: 0,
            threads: 1,
            acts: Vec::new(),
        }
    }

    /// Computes the vehicles' actions on `threads` threads (1: this thread alone): this one
    /// and `threads − 1` helpers started for each step's action pass, from
    /// [`PARALLEL_MIN_VEHICLES`] running vehicles up. Every action reads only the committed
    /// state of the last step and is written back in the same order, so the results — every
    /// state hash — are the same for any thread count; the lane-change model's actions stay on
    /// one thread.
    pub fn set_threads(&mut self, threads: usize) -> Result<(), String> {
        if !(1..=MAX_THREADS).contains(&threads) {
            return Err(format!(
                "the engine runs on 1 to {MAX_THREADS} threads, not {threads}"
            ));
        }
        self.threads = threads;
        Ok(())
    }

    /// Threads that compute the actions.
    pub fn threads(&self) -> usize {
        self.threads
    }

    /// Number of lanes (drivables below this index are lanes).
    pub fn n_lanes(&self) -> u32 {
        self.n_lanes
    }

    /// Length of a drivable.
    pub fn drivable_length(&self, d: u32) -> f64 {
        self.drv_len[d as usize]
    }

    /// Engine time `step · T`.
    pub fn time(&self) -> f64 {
        self.step as f64 * self.interval
    }

    /// Live vehicles: running plus waiting to enter.
    pub fn live(&self) -> u64 {
        self.running + self.waiting.iter().map(|w| w.len() as u64).sum::<u64>()
    }

    /// CityFlow's `get_average_travel_time`.
    pub fn average_travel_time(&self) -> f64 {
        let now = self.time();
        let mut tt = self.cum_tt;
        let mut n = self.finished;
        for v in &self.vehicles {
            if v.status != Status::Gone {
                tt += now - v.enter_time;
                n += 1;
            }
        }
        if n == 0 { 0.0 } else { tt / n as f64 }
    }

    /// Entry `idx` of the path at `off` of length `len` ([`NONE`] past its end).
    #[inline]
    fn path_entry(&self, off: u32, len: u32, idx: u32) -> u32 {
        if idx < len {
            self.paths[(off + idx) as usize]
        } else {
            NONE
        }
    }

    /// The drivable `i + 1` places after the vehicle's current one ([`NONE`] past the end of
    /// its path); the first one is the vehicle's cached `next`.
    #[inline]
    fn next_drivable(&self, v: &Vehicle, i: u32) -> u32 {
        debug_assert_eq!(v.next, self.path_entry(v.path_off, v.path_len, v.pos + 1));
        if i == 0 {
            v.next
        } else {
            self.path_entry(v.path_off, v.path_len, v.pos + 1 + i)
        }
    }

    /// The drivable after the vehicle's current one ([`NONE`] at the end of its path).
    pub fn next_of(&self, vid: u32) -> u32 {
        self.next_drivable(&self.vehicles[vid as usize], 0)
    }

    /// One engine step (§1.4).
    pub fn step(&mut self, net: &RoadNet) {
        self.step_with(net, &mut |_| {});
    }

    /// One engine step, calling `done(part)` as each of its parts ends.
    #[inline]
    pub fn step_with(&mut self, net: &RoadNet, done: &mut impl FnMut(StepPart)) {
        self.generate();
        self.plan_route(net);
        self.handle_waiting();
        if self.lc.is_some() {
            // §1.4 step 4: segments, lane-change signals and shadows, then every leader again
            self.plan_lane_change(net);
            self.update_leaders();
        }
        done(StepPart::Insert);
        self.update_link_green(net);
        self.collect_occupied();
        self.notify_cross(net);
        done(StepPart::Notify);
        self.get_action(net);
        done(StepPart::Action);
        self.update_location();
        done(StepPart::Location);
        if self.lc.is_none() {
            self.commit_and_leaders();
            self.clear_used_custom_speeds();
            done(StepPart::Commit);
            self.update_fronts();
        } else {
            self.update_action();
            self.clear_used_custom_speeds();
            done(StepPart::Commit);
            self.update_leaders();
        }
        if self.timer || self.any_timed {
            for (i, it) in net.intersections.iter().enumerate() {
                if it.is_virtual || it.phases.is_empty() || !(self.timer || self.timed[i]) {
                    continue;
                }
                self.remain[i] -= self.interval;
                while self.remain[i] <= 0.0 {
                    self.phase[i] = (self.phase[i] + 1) % it.phases.len() as u32;
                    self.remain[i] += it.phases[self.phase[i] as usize].time;
                }
            }
        }
        self.step += 1;
        done(StepPart::Leaders);
    }

    /// Intersection `i` runs its roadnet's own plan from phase 0 (CityFlow's built-in timer),
    /// when its phase times allow one (non-negative, some positive); else it keeps its phase.
    pub fn run_own_plan(&mut self, net: &RoadNet, i: u32) {
        let it = &net.intersections[i as usize];
        let times_ok = it.phases.iter().any(|p| p.time > 0.0)
            && !it.phases.iter().any(|p| p.time.is_nan() || p.time < 0.0);
        if it.is_virtual || !times_ok || self.timer {
            return;
        }
        self.timed[i as usize] = true;
        self.any_timed = true;
        self.phase[i as usize] = 0;
        self.remain[i as usize] = it.phases[0].time;
    }

    /// Intersection `i` stops running its own plan (a raw phase was set there).
    pub fn stop_own_plan(&mut self, i: u32) {
        if let Some(t) = self.timed.get_mut(i as usize) {
            *t = false;
        }
    }

    /// Whether each lane link is green under its intersection's current phase, recomputed
    /// only for the intersections whose phase changed since the last step.
    fn update_link_green(&mut self, net: &RoadNet) {
        for &i in &self.linked_inters {
            let p = self.phase[i as usize];
            if self.green_phase[i as usize] == p {
                continue;
            }
            let green = &net.intersections[i as usize].phases[p as usize].green;
            for &k in &self.inter_links[i as usize] {
                self.link_green[k as usize] = green[self.link_rl_index[k as usize] as usize];
            }
            self.green_phase[i as usize] = p;
        }
    }

    /// Refreshes `occ_list`: the occupied drivables in increasing order.
    fn collect_occupied(&mut self) {
        self.occ_list.clear();
        self.occupied.collect(&mut self.occ_list);
    }

    /// The drivables that hold vehicles.
    pub(crate) fn occupied(&self) -> &BitSet {
        &self.occupied
    }

    /// Appends `vid` to drivable `d`'s tail.
    #[inline]
    pub(super) fn push_on(&mut self, d: u32, vid: u32) {
        self.lists[d as usize].push(vid);
        self.occupied.insert(d);
    }

    /// `Vehicle::updateLeaderAndGap(leader)`.
    pub(super) fn update_leader(&mut self, vid: u32, prev: u32) {
        let a = &self.vehicles[vid as usize];
        if prev != NONE && self.vehicles[prev as usize].drivable == a.drivable {
            let l = &self.vehicles[prev as usize];
            let gap = l.x - l.p.len - a.x;
            let a = &mut self.vehicles[vid as usize];
            a.leader = prev;
            a.gap = gap;
            return;
        }
        let mut leader = NONE;
        let mut gap = a.gap;
        let mut dis = self.drv_len[a.drivable as usize] - a.x;
        let mut i = 0;
        loop {
            let d = self.next_drivable(a, i);
            if d == NONE {
                break;
            }
            if d >= self.n_lanes {
                let start_lane = self.link_start[(d - self.n_lanes) as usize];
                for &k in &self.lane_links[start_lane as usize] {
                    // (the dense occupancy bits first: most links of a lane are empty)
                    if !self.occupied.contains(self.n_lanes + k) {
                        continue;
                    }
                    if let Some(&c) = self.lists[(self.n_lanes + k) as usize].last() {
                        let cv = &self.vehicles[c as usize];
                        let cand = dis + cv.x - cv.p.len;
                        if leader == NONE || cand < gap {
                            leader = c;
                            gap = cand;
                        }
                    }
                }
                if leader != NONE {
                    break;
                }
            } else if let Some(&c) = self.lists[d as usize].last() {
                let cv = &self.vehicles[c as usize];
                leader = c;
                gap = dis + cv.x - cv.p.len;
                break;
            }
            dis += self.drv_len[d as usize];
            if dis
                > a.p.max_speed * a.p.max_speed / a.p.usual_neg_acc / 2.0
                    + a.p.max_speed * self.interval * 2.0
            {
                break;
            }
            i += 1;
        }
        // (with no leader the gap is left as it was, as CityFlow leaves it: only the
        // lane-change signal reads it then)
        let a = &mut self.vehicles[vid as usize];
        a.leader = leader;
        a.gap = gap;
    }

    /// `vehicleControl` with `getNextSpeed` and `setDeltaDistance`.
    #[inline]
    fn action(&self, net: &RoadNet, vid: u32) -> Action {
        let (v, blocker) = self.next_speed(net, vid, 100.0);
        self.displace(vid, v, blocker)
    }

    /// `getNextSpeed`, with `yield_v` the lane-change yield speed (100 without lane change):
    /// the next speed and the blocker found.
    #[inline]
    fn next_speed(&self, net: &RoadNet, vid: u32, yield_v: f64) -> (f64, u32) {
        let a = &self.vehicles[vid as usize];
        let t = self.interval;
        let cur = a.drivable;
        let next = self.next_drivable(a, 0);
        let mut blocker = NONE;
        let mut v = a.p.max_speed;
        v = min2(v, a.v + a.p.max_pos_acc * t);
        v = min2(v, self.drv_speed[cur as usize]);
        // car following (`getCarFollowSpeed`, with the custom speed of `set_vehicle_speed`)
        let custom = self.custom_speed_of(vid);
        let cf = if a.leader == NONE {
            custom.unwrap_or(a.p.max_speed)
        } else {
            let l = &self.vehicles[a.leader as usize];
            let w = no_collision_speed(l.v, l.p.max_neg_acc, a.v, a.p.max_neg_acc, a.gap, t, 0.0);
            match custom {
                Some(c) => min2(c, w),
                None => {
                    let assume = if a.v > l.v { a.v - l.v } else { 0.0 };
                    let w = min2(
                        w,
                        no_collision_speed(
                            l.v,
                            l.p.usual_neg_acc,
                            a.v,
                            a.p.usual_neg_acc,
                            a.gap,
                            t,
                            a.p.min_gap,
                        ),
                    );
                    min2(
                        w,
                        (a.gap + (l.v + assume / 2.0) * t - a.v * t / 2.0)
                            / (a.p.headway_time + t / 2.0),
                    )
                }
            }
        };
        v = min2(v, cf);
        let related = cur >= self.n_lanes
            || (next != NONE
                && next >= self.n_lanes
                && self.drv_len[cur as usize] - a.x <= a.approach_dist);
        if related {
            v = min2(v, self.intersection_speed(net, a, next, &mut blocker));
        }
        v = min2(v, yield_v); // lane-change yield speed, always 100 without lane change
        if next == NONE && !a.path_complete {
            // a lane that cannot continue the route: stop at its end
            let vn = no_collision_speed(
                0.0,
                1.0,
                a.v,
                a.p.max_neg_acc,
                self.drv_len[cur as usize] - a.x,
                t,
                a.p.min_gap,
            );
            v = min2(v, vn);
        }
        v = max2(v, a.v - a.p.max_neg_acc * t);
        (v, blocker)
    }

    /// The displacement part of `vehicleControl` with `setDeltaDistance`, for next speed `v`.
    #[inline]
    fn displace(&self, vid: u32, v: f64, blocker: u32) -> Action {
        let a = &self.vehicles[vid as usize];
        let t = self.interval;
        let cur = a.drivable;
        let (speed, delta) = if v < 0.0 {
            (0.0, 0.5 * a.v * a.v / a.p.max_neg_acc)
        } else {
            (v, (a.v + v) * t / 2.0)
        };
        let mut dis = delta + a.x;
        let mut pos = a.pos;
        let mut d = cur;
        let mut end = false;
        while dis > self.drv_len[d as usize] {
            dis -= self.drv_len[d as usize];
            if pos + 1 < a.path_len {
                pos += 1;
                d = self.paths[(a.path_off + pos) as usize];
            } else {
                end = true;
                break;
            }
        }
        Action {
            speed,
            x: dis,
            pos,
            end,
            blocker,
        }
    }

    fn get_action(&mut self, net: &RoadNet) {
        // the vehicles drivable by drivable (`occ_list` is fresh from `notify_cross`)
        let mut order = std::mem::take(&mut self.order);
        order.clear();
        for &d in &self.occ_list {
            order.extend_from_slice(&self.lists[d as usize]);
        }
        self.order = order;
        if self.lc.is_some() {
            self.get_action_lane_change(net);
            return;
        }
        if self.threads > 1 && self.order.len() >= PARALLEL_MIN_VEHICLES {
            self.get_action_parallel(net);
            return;
        }
        // (drivable order: a vehicle's leader and drivable were just visited, so are cached;
        // the vehicles a few places ahead are fetched while this one is computed)
        for idx in 0..self.order.len() {
            if let Some(&ahead) = self.order.get(idx + PREFETCH_AHEAD) {
                prefetch_vehicle(&self.vehicles[ahead as usize], 3);
            }
            let vid = self.order[idx];
            let act = self.action(net, vid);
            let v = &mut self.vehicles[vid as usize];
            self.moved[vid as usize] = act.end || act.pos != v.pos;
            v.act = act;
        }
    }

    /// The action pass on the engine's threads: `order` in as many contiguous parts, each
    /// computed from the committed state (read-only) into its part of `acts`, this thread
    /// taking the first; then written back in order. (If a helper cannot be started, this
    /// thread computes every action again, alone: the same values.)
    fn get_action_parallel(&mut self, net: &RoadNet) {
        fn fill(e: &Engine, net: &RoadNet, out: &mut [Action], vids: &[u32]) {
            for (a, &vid) in out.iter_mut().zip(vids) {
                *a = e.action(net, vid);
            }
        }
        let mut acts = std::mem::take(&mut self.acts);
        acts.clear();
        acts.resize(self.order.len(), Action::NONE);
        let mut failed = false;
        {
            let this = &*self;
            let per = this.order.len().div_ceil(this.threads);
            std::thread::scope(|s| {
                let mut parts = acts.chunks_mut(per).zip(this.order.chunks(per));
                let first = parts.next();
                for (out, vids) in parts {
                    failed |= std::thread::Builder::new()
                        .name("sim-step".into())
                        .spawn_scoped(s, move || fill(this, net, out, vids))
                        .is_err();
                }
                if let Some((out, vids)) = first {
                    fill(this, net, out, vids);
                }
            });
            if failed {
                fill(this, net, &mut acts, &this.order);
            }
        }
        for (idx, &act) in acts.iter().enumerate() {
            let vid = self.order[idx];
            let v = &mut self.vehicles[vid as usize];
            self.moved[vid as usize] = act.end || act.pos != v.pos;
            v.act = act;
        }
        self.acts = acts;
    }

    /// `getAction` with lane change: every next speed (with the yield speed), the partners'
    /// shared minimum, the displacements, then the lane-change tail of `vehicleControl`.
    fn get_action_lane_change(&mut self, net: &RoadNet) {
        for idx in 0..self.order.len() {
            let vid = self.order[idx];
            let y = self.yield_speed(vid);
            let (v, blocker) = self.next_speed(net, vid, y);
            let a = &mut self.vehicles[vid as usize].act;
            a.speed = v;
            a.blocker = blocker;
        }
        let order = std::mem::take(&mut self.order);
        self.pair_speeds(&order);
        self.order = order;
        for idx in 0..self.order.len() {
            let vid = self.order[idx];
            let a = self.vehicles[vid as usize].act;
            let act = self.displace(vid, a.speed, a.blocker);
            let v = &mut self.vehicles[vid as usize];
            self.moved[vid as usize] = act.end || act.pos != v.pos;
            v.act = act;
        }
        self.lane_change_control();
    }

    /// `updateLocation`: take moved and finished vehicles off their drivables, count the
    /// finished, and append the moved ones to their new drivables' tails.
    fn update_location(&mut self) {
        self.push.clear();
        self.dirty.clear();
        self.finished_now.clear();
        let now = self.time();
        for idx in 0..self.order.len() {
            let vid = self.order[idx];
            if self.moved[vid as usize] {
                let v = &self.vehicles[vid as usize];
                let d = v.drivable as usize;
                if !self.is_dirty[d] {
                    self.is_dirty[d] = true;
                    self.dirty.push(d as u32);
                }
                if !v.act.end {
                    self.push.push((vid, v.act.x));
                } else {
                    // finished (in action order; the lists are filtered on `moved` below, which
                    // releasing leaves alone); an original whose lane change finished is not
                    // counted, a shadow removed by an abort is
                    if !self.lc_finished(vid) {
                        self.finished += 1;
                        self.cum_tt += now - v.enter_time;
                        self.finished_now.push(v.serial);
                        if v.shadow {
                            self.lc_shadow_counted();
                        }
                    }
                    self.running -= 1;
                    self.release(vid);
                }
            }
        }
        for k in 0..self.dirty.len() {
            let d = self.dirty[k] as usize;
            self.is_dirty[d] = false;
            let moved = &self.moved;
            self.lists[d].retain(|&vid| !moved[vid as usize]);
            if self.lists[d].is_empty() {
                self.occupied.remove(d as u32);
            }
        }
        // stable: ties keep the action order
        self.push
            .sort_by(|a, b| b.1.partial_cmp(&a.1).unwrap_or(std::cmp::Ordering::Equal));
        for k in 0..self.push.len() {
            let vid = self.push[k].0;
            let v = &mut self.vehicles[vid as usize];
            let d = self.paths[(v.path_off + v.act.pos) as usize];
            v.enter_link_step = if d >= self.n_lanes {
                self.step
            } else {
                NOT_ON_LINK
            };
            self.push_on(d, vid);
        }
    }

    /// `updateAction`: commit the buffers.
    ///
    /// The vehicles that acted and did not finish are the running ones; each commit reads
    /// only its own buffer and its blocker's status, so they are visited in slot order.
    fn update_action(&mut self) {
        let lane_change = self.lc.is_some();
        for w in 0..self.running_set.n_words() {
            for vid in bits_of(w, self.running_set.word(w)) {
                self.commit(vid);
                if lane_change {
                    self.clear_signal(vid);
                }
            }
        }
    }

    fn commit(&mut self, vid: u32) {
        let b = self.vehicles[vid as usize].act.blocker;
        let blocker = if b != NONE && self.vehicles[b as usize].status == Status::Gone {
            NONE
        } else {
            b
        };
        let v = &self.vehicles[vid as usize];
        let moved = v.act.pos != v.pos;
        let (drivable, next) = if moved {
            (
                self.paths[(v.path_off + v.act.pos) as usize],
                self.path_entry(v.path_off, v.path_len, v.act.pos + 1),
            )
        } else {
            (v.drivable, v.next)
        };
        let v = &mut self.vehicles[vid as usize];
        // (a lane-change shadow's speed is its original's: its stops are not counted again)
        if v.v >= 0.1 && v.act.speed < 0.1 && !v.shadow {
            self.stops += 1;
        }
        v.x = v.act.x;
        v.v = v.act.speed;
        if moved {
            v.prev_drivable = v.drivable;
            v.pos = v.act.pos;
            v.drivable = drivable;
            v.next = next;
        }
        v.blocker = blocker;
    }

    /// `updateAction` and the within-drivable part of `updateLeaderAndGap` in one pass, drivable
    /// by drivable (without lane change): each vehicle commits, then takes the vehicle before it
    /// on its drivable, already committed, as its leader. The commits may run in any order (each
    /// reads only its own buffer and its blocker's status) and the drivables' lists hold exactly
    /// the running vehicles after `update_location`, so this equals `update_action` followed by
    /// [`Engine::update_leaders`] while every vehicle is fetched once; the fronts follow in
    /// [`Engine::update_fronts`].
    fn commit_and_leaders(&mut self) {
        self.collect_occupied();
        for idx in 0..self.occ_list.len() {
            let d = self.occ_list[idx] as usize;
            let mut prev = NONE;
            for k in 0..self.lists[d].len() {
                let vid = self.lists[d][k];
                self.commit(vid);
                if prev != NONE {
                    let l = &self.vehicles[prev as usize];
                    let gap = l.x - l.p.len - self.vehicles[vid as usize].x;
                    let a = &mut self.vehicles[vid as usize];
                    a.leader = prev;
                    a.gap = gap;
                }
                prev = vid;
            }
        }
    }

    /// `updateLeaderAndGap` of every drivable's front vehicle (after [`Engine::commit_and_leaders`],
    /// whose `occ_list` is still fresh).
    fn update_fronts(&mut self) {
        for idx in 0..self.occ_list.len() {
            let front = self.lists[self.occ_list[idx] as usize][0];
            self.update_leader(front, NONE);
        }
    }

    /// `updateLeaderAndGap` over every drivable.
    fn update_leaders(&mut self) {
        self.collect_occupied();
        for idx in 0..self.occ_list.len() {
            let d = self.occ_list[idx] as usize;
            let n = self.lists[d].len();
            let front = self.lists[d][0];
            self.update_leader(front, NONE);
            for k in 1..n {
                let (prev, vid) = (self.lists[d][k - 1], self.lists[d][k]);
                let l = &self.vehicles[prev as usize];
                let gap = l.x - l.p.len - self.vehicles[vid as usize].x;
                let a = &mut self.vehicles[vid as usize];
                a.leader = prev;
                a.gap = gap;
            }
        }
    }

    /// FNV-1a over the running state: every vehicle's serial, drivable, x and v (drivable by
    /// drivable), the waiting buffers, the phases and the counters.
    pub fn state_hash(&self) -> u64 {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        let mut eat = |x: u64| {
            for b in x.to_le_bytes() {
                h ^= u64::from(b);
                h = h.wrapping_mul(0x0000_0100_0000_01b3);
            }
        };
        eat(self.step);
        for (d, list) in self.lists.iter().enumerate() {
            for &vid in list {
                let v = &self.vehicles[vid as usize];
                eat(d as u64);
                eat(u64::from(v.serial));
                eat(v.x.to_bits());
                eat(v.v.to_bits());
            }
        }
        for w in &self.waiting {
            eat(w.len() as u64);
        }
        for &p in &self.phase {
            eat(u64::from(p));
        }
        eat(self.finished);
        eat(self.generated);
        eat(self.cum_tt.to_bits());
        h
    }
}
