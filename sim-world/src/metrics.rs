//! Metrics: the benchmark's log-ATT bookkeeping on entering lanes (§1.13, with its quirks), engine ATT, throughput, stops and queues.

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

use serde::{Deserialize, Serialize};

use crate::engine::{BitSet, Engine, bits_of};
use crate::vehicle::{NONE, Status};

/// Summary of a run so far: the metric keys every run report carries (`fuzzylight bench
/// --json`, `fuzzylight run --json`, the world node's report), flattened into each.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Metrics {
    /// Benchmark log-ATT: mean over vehicles seen on entering lanes of their summed time there.
    pub log_att: f64,
    /// CityFlow's `get_average_travel_time`.
    pub engine_att: f64,
    /// Finished vehicles.
    pub throughput: u64,
    /// Vehicles generated (with a drivable route).
    pub vehicles: u64,
    /// Stops (speed falling from ≥ 0.1 to < 0.1 m/s) per vehicle that entered.
    pub stops_per_vehicle: f64,
    /// Waiting vehicles on the entering lanes of a signalised intersection, averaged over
    /// steps and intersections.
    pub mean_queue: f64,
    /// Conflicting greens started without a full clearance.
    pub clearance_violations: u64,
    /// Steps simulated.
    pub sim_steps: u64,
    /// Vehicles still running at the end (CityFlow's `get_vehicle_count()` after the last
    /// step).
    #[serde(default)]
    pub vehicles_left: u64,
    /// [`crate::World::state_hash`] now, for determinism checks.
    pub state_hash: StateHash,
    /// Lane-change shadows created (CityFlow's `insertShadow`; only with `laneChange: true`,
    /// absent from the JSON otherwise).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub shadows_created: u64,
}

fn is_zero(x: &u64) -> bool {
    *x == 0
}

/// A hash of the world's state ([`crate::World::state_hash`]), shown and serialised as 16
/// lower-case hex digits (a string: JSON readers lose integers above 2⁵³).
#[derive(Clone, Copy, PartialEq, Eq, Hash, Default, PartialOrd, Ord)]
pub struct StateHash(pub u64);

/// Text that is not 16 hex digits.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("state hash {0:?}: expected 16 hex digits")]
pub struct BadStateHash(pub String);

impl std::fmt::Display for StateHash {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:016x}", self.0)
    }
}

impl std::fmt::Debug for StateHash {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "StateHash({self})")
    }
}

impl std::str::FromStr for StateHash {
    type Err = BadStateHash;

    fn from_str(s: &str) -> Result<Self, BadStateHash> {
        if s.len() != 16 || !s.bytes().all(|b| b.is_ascii_hexdigit()) {
            return Err(BadStateHash(s.to_owned()));
        }
        u64::from_str_radix(s, 16)
            .map(StateHash)
            .map_err(|_| BadStateHash(s.to_owned()))
    }
}

impl Serialize for StateHash {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for StateHash {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let text = String::deserialize(d)?;
        text.parse().map_err(serde::de::Error::custom)
    }
}

#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
struct Record {
    enter: f64,
    leave: f64,
}

/// A multiplicative hasher for the `(serial, signal)` keys of the record index.
#[derive(Default)]
struct KeyHasher(u64);

impl Hasher for KeyHasher {
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.write_u64(u64::from(b));
        }
    }

    fn write_u64(&mut self, x: u64) {
        let m = u128::from(self.0 ^ x) * 0x9e37_79b9_7f4a_7c15;
        self.0 = (m as u64) ^ ((m >> 64) as u64);
    }

    fn finish(&self) -> u64 {
        self.0
    }
}

/// Per-step log-ATT and queue bookkeeping.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub(crate) struct LogTracker {
    lanes: Vec<Vec<u32>>,
    /// The signals each lane is an entering lane of.
    lane_signals: Vec<Vec<u32>>,
    prev: Vec<Vec<(u32, u32)>>,
    /// Signals with a non-empty `prev`.
    has_prev: BitSet,
    /// Scratch: the signals to update this step.
    active: BitSet,
    active_list: Vec<u32>,
    cur: Vec<(u32, u32)>,
    records: Vec<Record>,
    /// The record of each (serial, signal) pair (at most one: one is made only when none is).
    index: HashMap<u64, u32, BuildHasherDefault<KeyHasher>>,
    /// Serials with a record.
    has_record: Vec<bool>,
    ids: u64,
    queue_sum: u64,
    steps: u64,
}

impl LogTracker {
    /// A restored tracker (an archive) fits `initial`'s lanes and its indices are in range.
    pub(crate) fn check_restored(&self, initial: &LogTracker, n_veh: usize) -> Result<(), String> {
        let n = initial.lanes.len();
        let fits = self.lanes == initial.lanes
            && self.lane_signals == initial.lane_signals
            && self.prev.len() == n
            && self.has_prev.n_words() == initial.has_prev.n_words()
            && self.active.n_words() == initial.active.n_words()
            && self.active_list.iter().all(|&s| (s as usize) < n)
            && self
                .prev
                .iter()
                .flatten()
                .chain(&self.cur)
                .all(|&(_, vid)| (vid as usize) < n_veh)
            && self
                .index
                .values()
                .all(|&r| (r as usize) < self.records.len());
        if fits {
            Ok(())
        } else {
            Err("its log-ATT records do not fit this roadnet".into())
        }
    }

    /// `lanes[s]`: the entering lanes of signal s.
    pub fn new(lanes: Vec<Vec<u32>>) -> Self {
        let n = lanes.len();
        let n_lanes = lanes
            .iter()
            .flatten()
            .map(|&l| l as usize + 1)
            .max()
            .unwrap_or(0);
        let mut lane_signals = vec![Vec::new(); n_lanes];
        for (s, ls) in lanes.iter().enumerate() {
            for &l in ls {
                if !lane_signals[l as usize].contains(&(s as u32)) {
                    lane_signals[l as usize].push(s as u32);
                }
            }
        }
        LogTracker {
            lanes,
            lane_signals,
            prev: vec![Vec::new(); n],
            has_prev: BitSet::new(n),
            active: BitSet::new(n),
            active_list: Vec::new(),
            cur: Vec::new(),
            records: Vec::new(),
            index: HashMap::default(),
            has_record: Vec::new(),
            ids: 0,
            queue_sum: 0,
            steps: 0,
        }
    }

    fn key(serial: u32, signal: u32) -> u64 {
        (u64::from(serial) << 32) | u64::from(signal)
    }

    fn find(&self, serial: u32, signal: u32) -> u32 {
        self.index
            .get(&Self::key(serial, signal))
            .copied()
            .unwrap_or(NONE)
    }

    /// Runs after every engine step. Only the signals with a vehicle on an entering lane now
    /// or at the last step are visited: for the others there is nothing to do.
    pub fn update(&mut self, e: &mut Engine) {
        let t = e.time();
        let step = e.step;
        self.steps += 1;
        let occupied = e.occupied();
        let n_lanes = self.lane_signals.len() as u32;
        for w in 0..occupied.n_words() {
            let base = w as u32 * 64;
            if base >= n_lanes {
                break;
            }
            let mut bits = occupied.word(w);
            while bits != 0 {
                let lane = base + bits.trailing_zeros();
                bits &= bits - 1;
                if lane >= n_lanes {
                    break;
                }
                for &s in &self.lane_signals[lane as usize] {
                    self.active.insert(s);
                }
            }
        }
        let mut active = std::mem::take(&mut self.active_list);
        active.clear();
        for w in 0..self.active.n_words() {
            let bits = self.active.word(w) | self.has_prev.word(w);
            self.active.set_word(w, 0);
            active.extend(bits_of(w, bits));
        }
        for &sig in &active {
            let s = sig as usize;
            let mut cur = std::mem::take(&mut self.cur);
            cur.clear();
            for &lane in &self.lanes[s] {
                for &vid in &e.lists[lane as usize] {
                    let v = &mut e.vehicles[vid as usize];
                    if v.v < 0.1 {
                        self.queue_sum += 1;
                    }
                    let was = v.log_seen == (step - 1, sig);
                    v.log_seen = (step, sig);
                    cur.push((v.serial, vid));
                    // a lane-change shadow counts in the sets but gets no record (the
                    // FuzzyLight summary drops `*_shadow` ids)
                    if !was && !v.shadow && self.find(v.serial, sig) == NONE {
                        let serial = v.serial as usize;
                        if self.has_record.len() <= serial {
                            self.has_record.resize(serial + 1, false);
                        }
                        if !self.has_record[serial] {
                            self.has_record[serial] = true;
                            self.ids += 1;
                        }
                        let r = self.records.len() as u32;
                        self.records.push(Record {
                            enter: t,
                            leave: f64::NAN,
                        });
                        self.index.insert(Self::key(v.serial, sig), r);
                    }
                }
            }
            let prev = std::mem::replace(&mut self.prev[s], cur);
            for &(serial, vid) in &prev {
                let v = &e.vehicles[vid as usize];
                let here = |v: &crate::vehicle::Vehicle| {
                    v.serial == serial && v.log_seen == (step, sig) && v.status == Status::Running
                };
                // a vehicle whose lane change finished this step carries on in its shadow's slot
                let present = here(v)
                    || e.promoted()
                        .iter()
                        .any(|&(s2, vid2)| s2 == serial && here(&e.vehicles[vid2 as usize]));
                if !present {
                    let r = self.find(serial, sig);
                    if r != NONE {
                        self.records[r as usize].leave = t;
                    }
                }
            }
            if prev.is_empty() {
                for k in 0..self.prev[s].len() {
                    let r = self.find(self.prev[s][k].0, sig);
                    if r != NONE {
                        self.records[r as usize].leave = t;
                    }
                }
            }
            self.cur = prev;
            if self.prev[s].is_empty() {
                self.has_prev.remove(sig);
            } else {
                self.has_prev.insert(sig);
            }
        }
        self.active_list = active;
    }

    /// Log-ATT with unfinished records closed at `now`.
    pub fn log_att(&self, now: f64) -> f64 {
        let mut total = 0.0;
        for r in &self.records {
            let leave = if r.leave.is_nan() { now } else { r.leave };
            total += leave - r.enter;
        }
        if self.ids == 0 {
            0.0
        } else {
            total / self.ids as f64
        }
    }

    /// Mean queue over steps and signals.
    pub fn mean_queue(&self) -> f64 {
        let n = self.steps * self.lanes.len() as u64;
        if n == 0 {
            0.0
        } else {
            self.queue_sum as f64 / n as f64
        }
    }
}
