//! Vehicles entering the engine: flow generation with the RNG draws of CityFlow (`Flow::nextStep`), route planning with the random first lane (`planRoute`) and insertion from the waiting buffers (`handleWaiting`).

use super::Engine;
use super::bits_of;
use crate::roadnet::RoadNet;
use crate::route;
use crate::vehicle::{NONE, Status, Vehicle};

impl Engine {
    pub(super) fn generate(&mut self) {
        let t = self.interval;
        while self.next_start < self.by_start.len() {
            let f = self.by_start[self.next_start];
            if self.flow_clock >= f64::from(self.flows[f as usize].start_time) {
                self.active.push(f);
                self.next_start += 1;
            } else {
                break;
            }
        }
        self.active.sort_unstable();
        let clock = self.flow_clock;
        let mut k = 0;
        while k < self.active.len() {
            let fi = self.active[k] as usize;
            let f = &self.flows[fi];
            if !f.valid || (f.end_time != -1 && clock > f64::from(f.end_time)) {
                self.active.remove(k);
                continue;
            }
            while self.flows[fi].now_time >= self.flows[fi].interval {
                self.create_vehicle(fi);
                let f = &mut self.flows[fi];
                f.now_time -= f.interval;
            }
            self.flows[fi].now_time += t;
            k += 1;
        }
        self.flow_clock += t;
    }

    /// A new vehicle's random priority, unique among the live ones (CityFlow's
    /// `while (engine->checkPriority(priority = engine->rnd()))`), taken.
    pub(super) fn draw_priority(&mut self) -> i32 {
        let priority = loop {
            let p = self.rng.next_u32() as i32;
            if !self.priorities.contains(&p) {
                break p;
            }
        };
        self.priorities.insert(priority);
        priority
    }

    /// A new vehicle's priority, then the thread index `Engine::pushVehicle` draws (one draw
    /// even with one thread).
    pub(super) fn draw_priority_and_thread(&mut self) -> i32 {
        let priority = self.draw_priority();
        let _thread = self.rng.next_u32();
        priority
    }

    fn create_vehicle(&mut self, fi: usize) {
        let priority = self.draw_priority_and_thread();
        let f = &mut self.flows[fi];
        let p = f.params;
        let seq = f.count;
        f.count += 1;
        let vehicle = Vehicle::waiting(
            (fi as u32, seq, self.next_serial),
            priority,
            self.step as f64 * self.interval,
            p,
            p.max_speed * p.max_speed / p.usual_neg_acc / 2.0 + p.max_speed * self.interval * 2.0,
        );
        self.next_serial += 1;
        let vid = self.new_slot(vehicle);
        let road = self.flows[fi].first_road;
        self.plan.push((road, vid));
    }

    pub(super) fn release(&mut self, vid: u32) {
        if self.lc.is_some() {
            self.lc_unlink(vid);
        }
        let v = &mut self.vehicles[vid as usize];
        v.status = Status::Gone;
        self.running_set.remove(vid);
        self.priorities.remove(&v.priority);
        self.free.push(vid);
    }

    pub(super) fn plan_route(&mut self, net: &RoadNet) {
        if self.plan.is_empty() {
            return;
        }
        let mut plan = std::mem::take(&mut self.plan);
        plan.sort_by_key(|&(road, _)| road);
        for &(_, vid) in &plan {
            let fi = self.vehicles[vid as usize].route as usize;
            let Some(route) = self.flows[fi].route.as_deref() else {
                self.flows[fi].valid = false;
                self.release(vid);
                continue;
            };
            let n = route::first_lane_candidates(net, route).count() as u32;
            let pick = self.rng.next_u32() % n;
            let lane = route::first_lane_candidates(net, route)
                .nth(pick as usize)
                .unwrap_or(net.roads[route[0] as usize].first_lane);
            let cached = self.flows[fi].paths.iter().find(|c| c.0 == lane).copied();
            let (_, off, len, complete) = match cached {
                Some(c) => c,
                None => {
                    let off = self.paths.len() as u32;
                    let complete = route::drivable_path(net, route, lane, &mut self.paths);
                    let c = (lane, off, self.paths.len() as u32 - off, complete);
                    self.flows[fi].paths.push(c);
                    c
                }
            };
            let next = self.path_entry(off, len, 1);
            let v = &mut self.vehicles[vid as usize];
            v.path_off = off;
            v.path_len = len;
            v.path_complete = complete;
            v.pos = 0;
            v.next = next;
            v.drivable = lane;
            v.status = Status::Waiting;
            self.waiting[lane as usize].push_back(vid);
            self.waiting_lanes.insert(lane);
            self.generated += 1;
        }
        plan.clear();
        self.plan = plan;
    }

    /// `handleWaiting`, over the lanes with a non-empty waiting buffer in lane order.
    pub(super) fn handle_waiting(&mut self) {
        for w in 0..self.waiting_lanes.n_words() {
            for lane in bits_of(w, self.waiting_lanes.word(w)) {
                self.handle_waiting_lane(lane);
            }
        }
    }

    fn handle_waiting_lane(&mut self, lane: u32) {
        let l = lane as usize;
        let Some(&vid) = self.waiting[l].front() else {
            return;
        };
        let tail = self.lists[l].last().copied().unwrap_or(NONE);
        if tail != NONE {
            let t = &self.vehicles[tail as usize];
            if t.x <= t.p.len + self.vehicles[vid as usize].p.min_gap {
                return;
            }
        }
        self.waiting[l].pop_front();
        if self.waiting[l].is_empty() {
            self.waiting_lanes.remove(lane);
        }
        self.vehicles[vid as usize].status = Status::Running;
        self.running_set.insert(vid);
        self.running += 1;
        self.entered += 1;
        self.push_on(lane, vid);
        self.update_leader(vid, tail);
    }
}
