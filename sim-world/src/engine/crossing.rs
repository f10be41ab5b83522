//! Intersections in the engine: cross notification (`threadNotifyCross`), right of way (`Cross::canPass` with the deadlock override) and the intersection speed limit (`getIntersectionRelatedSpeed`).

use super::Engine;
use crate::geometry::min2;
use crate::roadnet::{CrossRef, RoadNet};
use crate::vehicle::{NONE, Vehicle};

/// Whose notification a run of a link's crosses holds, and how its distance is measured
/// (the three cases of `threadNotifyCross`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub(crate) enum RunKind {
    /// (a) the end lane's last vehicle, which came from the link: `−(x + (len − dist))`.
    Left,
    /// (b) a vehicle on the link: `dist − x`.
    On,
    /// (c) the start lane's first vehicle, heading into the link: `(lane length − x) + dist`.
    Approaching,
}

/// One vehicle's notification of a run of a link's crosses: every cross of the link's sorted
/// list from `lo` up to the previous run's `lo` (the link's end for its first run).
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
pub(crate) struct NotifyRun {
    /// The run's lowest cross index.
    pub lo: u32,
    /// The notified vehicle.
    pub vehicle: u32,
    /// Its case.
    pub kind: RunKind,
    /// `x` for [`RunKind::Left`] and [`RunKind::On`], the distance to the link for
    /// [`RunKind::Approaching`].
    pub val: f64,
}

impl Engine {
    /// `threadNotifyCross`.
    ///
    /// Each notification slot belongs to one link (a cross's side), and a link's pass writes
    /// each of its slots at most once, from state that no pass changes, so the links can be
    /// visited in any order and those that would write nothing can be skipped. A link writes
    /// only if (a) its end lane's last vehicle came from it, (b) it holds vehicles, or (c) its
    /// start lane's first vehicle heads into it: every such link is found from the occupied
    /// drivables (`occ_list`, fresh), so the pass costs the vehicles, not the network.
    ///
    /// A link's pass gives its crosses, from its far end back, to one vehicle after another,
    /// so its slots are kept as a few runs ([`NotifyRun`]) instead of one write per cross; a
    /// cross's slot is read from its link's runs ([`Engine::notified`]) with the distance
    /// computed as CityFlow's pass computes it.
    pub(super) fn notify_cross(&mut self, net: &RoadNet) {
        for k in 0..self.touched.len() {
            self.link_runs[self.touched[k] as usize] = (0, 0);
        }
        self.touched.clear();
        self.runs.clear();
        let n_lanes = self.n_lanes;
        let mut links = std::mem::take(&mut self.notify_links);
        links.clear();
        let mark = |links: &mut Vec<u32>, marks: &mut [bool], d: u32| {
            if d != NONE && d >= n_lanes {
                let k = d - n_lanes;
                if !marks[k as usize] {
                    marks[k as usize] = true;
                    links.push(k);
                }
            }
        };
        for &d in &self.occ_list {
            let list = &self.lists[d as usize];
            if d >= n_lanes {
                mark(&mut links, &mut self.notify_mark, d);
            } else if let (Some(&first), Some(&last)) = (list.first(), list.last()) {
                let prev = self.vehicles[last as usize].prev_drivable;
                mark(&mut links, &mut self.notify_mark, prev);
                let next = self.next_drivable(&self.vehicles[first as usize], 0);
                mark(&mut links, &mut self.notify_mark, next);
            }
        }
        for &k in &links {
            self.notify_mark[k as usize] = false;
            self.notify_link(net, k);
        }
        self.notify_links = links;
    }

    /// `threadNotifyCross` for lane link `k`: its runs.
    fn notify_link(&mut self, net: &RoadNet, k: u32) {
        let link = &net.links[k as usize];
        let crosses = &link.crosses;
        if crosses.is_empty() {
            return;
        }
        let me = self.n_lanes + k;
        let len = self.drv_len[me as usize];
        let off = self.runs.len() as u32;
        let mut r = crosses.len();
        // (a) the end lane's last vehicle, if it came from this link
        if let Some(&vid) = self.lists[link.end_lane as usize].last() {
            let v = &self.vehicles[vid as usize];
            if v.prev_drivable == me {
                let (x, vlen) = (v.x, v.p.len);
                let veh_distance = x - vlen;
                let hi = r;
                while r > 0 {
                    let cross_distance = len - crosses[r - 1].dist;
                    if cross_distance + veh_distance < 0.0 {
                        r -= 1;
                    } else {
                        break;
                    }
                }
                if r < hi {
                    self.runs.push(NotifyRun {
                        lo: r as u32,
                        vehicle: vid,
                        kind: RunKind::Left,
                        val: x,
                    });
                }
            }
        }
        // (b) vehicles on the link, front first
        for idx in 0..self.lists[me as usize].len() {
            if r == 0 {
                break;
            }
            let vid = self.lists[me as usize][idx];
            let v = &self.vehicles[vid as usize];
            let (x, vlen) = (v.x, v.p.len);
            let hi = r;
            while r > 0 {
                let cd = crosses[r - 1].dist;
                if x > cd && x - cd - vlen > 0.0 {
                    break;
                }
                r -= 1;
            }
            if r < hi {
                self.runs.push(NotifyRun {
                    lo: r as u32,
                    vehicle: vid,
                    kind: RunKind::On,
                    val: x,
                });
            }
        }
        // (c) the start lane's first vehicle, if it heads here on green
        if r > 0
            && self.link_green[k as usize]
            && let Some(&vid) = self.lists[link.start_lane as usize].first()
        {
            let v = &self.vehicles[vid as usize];
            if self.next_drivable(v, 0) == me {
                let veh_distance = self.drv_len[link.start_lane as usize] - v.x;
                self.runs.push(NotifyRun {
                    lo: 0,
                    vehicle: vid,
                    kind: RunKind::Approaching,
                    val: veh_distance,
                });
            }
        }
        let n = self.runs.len() as u32 - off;
        if n > 0 {
            self.link_runs[k as usize] = (off, n);
            self.touched.push(k);
        }
    }

    /// The run that notified cross `idx` of link `link` this step, if any.
    #[inline]
    fn notified(&self, link: u32, idx: u32) -> Option<&NotifyRun> {
        let (off, n) = self.link_runs[link as usize];
        self.runs[off as usize..(off + n) as usize]
            .iter()
            .find(|run| idx >= run.lo)
    }

    /// The notified vehicle's signed distance to a cross at `dist` along link `link`.
    #[inline]
    fn notified_dist(&self, run: &NotifyRun, link: u32, dist: f64) -> f64 {
        match run.kind {
            RunKind::Left => {
                let cross_distance = self.drv_len[(self.n_lanes + link) as usize] - dist;
                -(run.val + cross_distance)
            }
            RunKind::On => dist - run.val,
            RunKind::Approaching => run.val + dist,
        }
    }

    /// `Lane::canEnter`.
    #[inline]
    fn can_enter(&self, lane: u32, a: &Vehicle) -> bool {
        match self.lists[lane as usize].last() {
            None => true,
            Some(&t) => {
                let t = &self.vehicles[t as usize];
                t.x > t.p.len + a.p.len || t.v >= 2.0
            }
        }
    }

    /// `Cross::canPass` for vehicle `a` heading along `link`, at signed distance `sigma` from
    /// the link's start.
    fn can_pass(&self, net: &RoadNet, a: &Vehicle, link: u32, c: &CrossRef, sigma: f64) -> bool {
        let Some(run) = self.notified(c.other_link, c.other_idx) else {
            return true;
        };
        let slot_vehicle = run.vehicle;
        let other = c.other_link;
        let t1 = self.link_rank[link as usize];
        let t2 = self.link_rank[other as usize];
        let d1 = c.dist - sigma;
        let d2 = self.notified_dist(
            run,
            other,
            net.crosses[c.cross as usize].dist[1 - c.side as usize],
        );
        if !a.can_yield(d1) {
            return true;
        }
        let f = &self.vehicles[slot_vehicle as usize];
        let t = self.interval;
        let mut y = 0i32;
        if !f.can_yield(d2) {
            y = 1;
        }
        if y == 0 {
            if t1 > t2 {
                y = -1;
            } else if t1 < t2 {
                if d2 > 0.0 {
                    let fs = f.reach_steps(d2, self.link_turn[other as usize], t);
                    let s = a.reach_steps(d1, self.link_turn[link as usize], t);
                    if fs > s {
                        y = -1;
                    }
                } else if d2 + f.p.len < 0.0 {
                    y = -1;
                }
                if y == 0 {
                    y = 1;
                }
            } else if d2 > 0.0 {
                let fs = f.reach_steps(d2, self.link_turn[other as usize], t);
                let s = a.reach_steps(d1, self.link_turn[link as usize], t);
                y = if fs > s {
                    -1
                } else if fs < s {
                    1
                } else if a.enter_link_step == f.enter_link_step {
                    if d1 == d2 {
                        if a.priority > f.priority { -1 } else { 1 }
                    } else if d1 < d2 {
                        -1
                    } else {
                        1
                    }
                } else if a.enter_link_step < f.enter_link_step {
                    -1
                } else {
                    1
                };
            } else {
                y = if d2 + f.p.len < 0.0 { -1 } else { 1 };
            }
        }
        if y == 1 {
            // deadlock override: a cycle in the committed blockers lets A pass
            let mut fast = slot_vehicle;
            let mut slow = slot_vehicle;
            while fast != NONE && self.vehicles[fast as usize].blocker != NONE {
                slow = self.vehicles[slow as usize].blocker;
                fast = self.vehicles[self.vehicles[fast as usize].blocker as usize].blocker;
                if slow == fast {
                    y = -1;
                    break;
                }
            }
        }
        y == -1
    }

    /// `getIntersectionRelatedSpeed`.
    pub(super) fn intersection_speed(
        &self,
        net: &RoadNet,
        a: &Vehicle,
        next: u32,
        blocker: &mut u32,
    ) -> f64 {
        let t = self.interval;
        let cur = a.drivable;
        let mut v = a.p.max_speed;
        let mut link = NONE;
        if next != NONE && next >= self.n_lanes {
            link = next - self.n_lanes;
            if !self.link_green[link as usize] || !self.can_enter(self.link_end[link as usize], a) {
                let r = self.drv_len[cur as usize] - a.x;
                if a.min_brake_distance() > r {
                    // cannot stop: runs the red
                } else {
                    return min2(v, a.stop_before_speed(r, t));
                }
            }
            if self.link_turn[link as usize] {
                v = min2(v, a.p.turn_speed);
            }
        }
        if link == NONE && cur >= self.n_lanes {
            link = cur - self.n_lanes;
        }
        if link == NONE {
            return v;
        }
        let sigma = if cur < self.n_lanes {
            -(self.drv_len[cur as usize] - a.x)
        } else {
            a.x
        };
        for c in &net.links[link as usize].crosses {
            if c.dist < sigma {
                continue;
            }
            if !self.can_pass(net, a, link, c, sigma) {
                v = min2(
                    v,
                    a.stop_before_speed(c.dist - sigma - a.p.yield_distance, t),
                );
                *blocker = self
                    .notified(c.other_link, c.other_idx)
                    .map_or(NONE, |run| run.vehicle);
                break;
            }
        }
        v
    }
}
