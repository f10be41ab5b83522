//! Vehicles: their parameters, state and double buffer, and CityFlow's per-vehicle kinematic formulas.

use crate::geometry::min2;

/// Marks "no vehicle / no drivable" in `u32` index fields.
pub const NONE: u32 = u32::MAX;

/// CityFlow's lane-link entry time while a vehicle is on a lane (`INT_MAX`).
pub const NOT_ON_LINK: u64 = i32::MAX as u64;

/// CityFlow's `eps`.
const EPS: f64 = 1e-8;

/// Vehicle parameters, from the flow file plus the two fixed ones. (`repr(C)`: the fields that
/// car following reads most, from `len` to `max_speed`, fill one cache line of a [`Vehicle`].)
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[repr(C)]
pub struct VehicleParams {
    /// Length.
    pub len: f64,
    /// Width (replay only).
    pub width: f64,
    /// Maximum acceleration.
    pub max_pos_acc: f64,
    /// Maximum (emergency) deceleration `b_max`.
    pub max_neg_acc: f64,
    /// Usual acceleration.
    pub usual_pos_acc: f64,
    /// Usual deceleration.
    pub usual_neg_acc: f64,
    /// Minimum gap to the leader.
    pub min_gap: f64,
    /// Desired speed.
    pub max_speed: f64,
    /// Time headway.
    pub headway_time: f64,
    /// Yield distance before a cross (5, not read from JSON).
    pub yield_distance: f64,
    /// Speed cap on turn links (8.3333, not read from JSON).
    pub turn_speed: f64,
}

/// Where a vehicle is in its life.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Status {
    /// Queued on a lane's waiting buffer, not yet on the network.
    Waiting,
    /// On a drivable.
    Running,
    /// Finished, or dropped for an invalid route; the slot is free.
    Gone,
}

/// The buffered result of a step's action (CityFlow's `Vehicle::Buffer`).
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
#[repr(C)]
pub struct Action {
    /// Next speed.
    pub speed: f64,
    /// Next distance on the (possibly new) drivable.
    pub x: f64,
    /// Path index of the new drivable (equal to the current one when unchanged).
    pub pos: u32,
    /// Blocker set this step ([`NONE`] if none).
    pub blocker: u32,
    /// The vehicle left the network.
    pub end: bool,
}

impl Action {
    /// An empty action (no speed, no move, no blocker).
    pub const NONE: Action = Action {
        speed: 0.0,
        x: 0.0,
        pos: 0,
        blocker: NONE,
        end: false,
    };
}

/// A vehicle (one slot of the engine's vehicle table).
///
/// `repr(C)`, in the order of use: first the state every pass of a step reads (position,
/// speed, leader, path; 62 bytes), then the parameters (car following reads `len` to
/// `max_speed`, the first 64 bytes), the action buffer, and last what only the rarer rules
/// and the bookkeeping read. On a large network the vehicle table does not stay in the near
/// caches, so this keeps the cache lines a step touches per vehicle few; aligned to a cache
/// line, so that the first 64 bytes are one line (256 bytes in all, four lines).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
#[repr(C, align(64))]
pub struct Vehicle {
    /// Distance along the current drivable.
    pub x: f64,
    /// Speed.
    pub v: f64,
    /// Gap to the leader.
    pub gap: f64,
    /// Current drivable.
    pub drivable: u32,
    /// Index in the path of the current drivable.
    pub pos: u32,
    /// Offset of its drivable path in the engine's path arena.
    pub path_off: u32,
    /// Length of its drivable path.
    pub path_len: u32,
    /// The drivable after the current one in the path ([`NONE`] at its end): a copy of the
    /// arena's entry, kept by the engine whenever `pos` or the path changes.
    pub next: u32,
    /// Leader ([`NONE`] if none).
    pub leader: u32,
    /// Committed blocker of the last step ([`NONE`] if none).
    pub blocker: u32,
    /// Previous drivable ([`NONE`] before the first change).
    pub prev_drivable: u32,
    /// Unique serial over the whole run (never reused, unlike the slot).
    pub serial: u32,
    /// Life status.
    pub status: Status,
    /// Whether the path reaches the route's last road (false: it stops early on a lane
    /// that cannot continue).
    pub path_complete: bool,
    /// Parameters.
    pub p: VehicleParams,
    /// This step's buffered action.
    pub act: Action,
    /// `D_app`: look-ahead for intersections and leaders.
    pub approach_dist: f64,
    /// Step index at which it entered its current lane link, [`NOT_ON_LINK`] on a lane.
    pub enter_link_step: u64,
    /// Engine time at creation.
    pub enter_time: f64,
    /// Step at which it was last seen on an entering lane, and where.
    pub log_seen: (u64, u32),
    /// Random unique priority among live vehicles.
    pub priority: i32,
    /// Flow index (the `i` in `flow_i_k`; for a vehicle pushed through the API, the
    /// non-generating flow made for it).
    pub flow: u32,
    /// The flow whose `route` the vehicle drives: its own flow, or the one made for it when
    /// its route was replaced ([`crate::World::set_vehicle_route`]).
    pub route: u32,
    /// Sequence number within the flow (the `k`).
    pub seq: u32,
    /// A lane-change shadow (CityFlow's `partnerType` 2, id `<id>_shadow`): a copy of a
    /// changing vehicle on its target lane ([`crate::engine`]'s lane-change model).
    pub shadow: bool,
    /// Pushed through the API (`push_vehicle`): its id is `manually_pushed_<k>`.
    pub manual: bool,
}

/// `getNoCollisionSpeed`.
#[inline]
pub fn no_collision_speed(
    vl: f64,
    dl: f64,
    vf: f64,
    df: f64,
    gap: f64,
    t: f64,
    target_gap: f64,
) -> f64 {
    let c = vf * t / 2.0 + target_gap - 0.5 * vl * vl / dl - gap;
    let a = 0.5 / df;
    let b = 0.5 * t;
    if b * b < 4.0 * a * c {
        return -100.0;
    }
    let v1 = 0.5 / a * ((b * b - 4.0 * a * c).sqrt() - b);
    let v2 = 2.0 * vl - dl * t + 2.0 * (gap - target_gap) / t;
    min2(v1, v2)
}

impl Vehicle {
    /// A vehicle its flow has just generated: waiting to enter, no path planned yet.
    pub fn waiting(
        (flow, seq, serial): (u32, u32, u32),
        priority: i32,
        enter_time: f64,
        p: VehicleParams,
        approach_dist: f64,
    ) -> Self {
        Vehicle {
            flow,
            route: flow,
            seq,
            serial,
            priority,
            enter_time,
            p,
            approach_dist,
            path_off: 0,
            path_len: 0,
            next: NONE,
            path_complete: false,
            pos: 0,
            status: Status::Waiting,
            x: 0.0,
            v: 0.0,
            drivable: NONE,
            prev_drivable: NONE,
            leader: NONE,
            gap: 0.0,
            blocker: NONE,
            enter_link_step: NOT_ON_LINK,
            act: Action {
                speed: 0.0,
                x: 0.0,
                pos: 0,
                end: false,
                blocker: NONE,
            },
            log_seen: (u64::MAX, NONE),
            shadow: false,
            manual: false,
        }
    }

    /// `getMinBrakeDistance`.
    #[inline]
    pub fn min_brake_distance(&self) -> f64 {
        0.5 * self.v * self.v / self.p.max_neg_acc
    }

    /// `getStopBeforeSpeed`: the speed that stops the vehicle within `distance`.
    #[inline]
    pub fn stop_before_speed(&self, distance: f64, t: f64) -> f64 {
        let v = self.v;
        let next = v + self.p.usual_pos_acc * t;
        let brake_after_accel = (v + next) * t / 2.0 + (next * next / self.p.usual_neg_acc / 2.0);
        if brake_after_accel < distance {
            return v + self.p.usual_pos_acc * t;
        }
        let take = 2.0 * distance / (v + EPS) / t;
        if take >= 1.0 {
            v - v / f64::from(take as i32)
        } else {
            v - v / take
        }
    }

    /// `getDistanceUntilSpeed`.
    fn distance_until_speed(&self, speed: f64, acc: f64, t: f64) -> f64 {
        let v = self.v;
        if speed <= v {
            return 0.0;
        }
        let steps = ((speed - v) / acc / t).floor() as i32;
        let stage1_speed = v + f64::from(steps) * acc / t;
        let stage1_dis = (v + stage1_speed) * (f64::from(steps) * t) / 2.0;
        stage1_dis
            + if stage1_speed < speed {
                (stage1_speed + speed) * t / 2.0
            } else {
                0.0
            }
    }

    /// `getReachStepsOnLaneLink`.
    pub fn reach_steps(&self, distance: f64, turn: bool, t: f64) -> f64 {
        if distance <= 0.0 {
            return 0.0;
        }
        let target = if turn {
            self.p.turn_speed
        } else {
            self.p.max_speed
        };
        let acc = self.p.usual_pos_acc;
        let v = self.v;
        if v > target {
            return (distance / v).ceil();
        }
        let d = self.distance_until_speed(target, acc, t);
        if d > distance {
            (((v * v + 2.0 * acc * distance).sqrt() - v) / acc / t).ceil()
        } else {
            ((target - v) / acc / t).ceil() + ((distance - d) / target / t).ceil()
        }
    }

    /// `canYield`.
    #[inline]
    pub fn can_yield(&self, dist: f64) -> bool {
        (dist > 0.0 && self.min_brake_distance() < dist - self.p.yield_distance)
            || (dist < 0.0 && dist + self.p.len < 0.0)
    }

    /// Printable id `flow_<i>_<k>` (`manually_pushed_<k>` for a pushed one), with `_shadow` for
    /// a lane-change shadow.
    pub fn id(&self) -> String {
        if self.manual {
            let suffix = if self.shadow { "_shadow" } else { "" };
            format!("manually_pushed_{}{suffix}", self.seq)
        } else if self.shadow {
            format!("flow_{}_{}_shadow", self.flow, self.seq)
        } else {
            format!("flow_{}_{}", self.flow, self.seq)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_vehicle_is_four_cache_lines_with_its_hot_state_in_the_first() {
        assert_eq!(std::mem::size_of::<Vehicle>(), 256);
        assert_eq!(std::mem::align_of::<Vehicle>(), 64);
        assert!(std::mem::offset_of!(Vehicle, status) < 64);
        assert_eq!(std::mem::offset_of!(Vehicle, p), 64);
        assert!(std::mem::offset_of!(Vehicle, p.max_speed) + 8 <= 128);
    }

    fn vehicle(v: f64) -> Vehicle {
        let p = crate::flow::VehicleJson::BENCHMARK.params();
        Vehicle {
            v,
            drivable: 0,
            path_complete: true,
            status: Status::Running,
            ..Vehicle::waiting((0, 0, 0), 0, 0.0, p, 0.0)
        }
    }

    #[test]
    fn hot_state_comes_first() {
        use std::mem::offset_of;
        assert!(offset_of!(Vehicle, path_complete) < 64);
        assert_eq!(offset_of!(Vehicle, p), 64);
        assert_eq!(offset_of!(VehicleParams, max_speed), 56);
    }

    #[test]
    fn stop_before_uses_floor_of_steps() {
        // 11.111 m/s with 27.7775 m left: n = 2·27.7775/(11.111 + 1e-8) is just below 5, so
        // ⌊n⌋ = 4 and v − v/4 = 8.33325, the first speed of the trace's red-light stop.
        let v = vehicle(11.111);
        let s = v.stop_before_speed(27.7775, 1.0);
        assert!((s - 8.33325).abs() < 1e-9, "{s}");
        // far away: accelerate.
        assert_eq!(vehicle(2.0).stop_before_speed(100.0, 1.0), 4.0);
    }

    #[test]
    fn no_collision_without_real_root_is_minus_100() {
        assert_eq!(
            no_collision_speed(0.0, 4.5, 11.0, 4.5, -10.0, 1.0, 0.0),
            -100.0
        );
        let v = no_collision_speed(0.0, 4.5, 0.0, 4.5, 100.0, 1.0, 0.0);
        assert!(v > 20.0);
    }

    #[test]
    fn reach_steps_counts_acceleration() {
        let v = vehicle(0.0);
        assert_eq!(v.reach_steps(0.0, false, 1.0), 0.0);
        assert_eq!(v.reach_steps(1.0, false, 1.0), 1.0);
        assert_eq!(vehicle(12.0).reach_steps(25.0, false, 1.0), 3.0);
    }
}
