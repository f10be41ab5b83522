//! Metrics: the benchmark's log-ATT bookkeeping on entering lanes (§1.13, with its quirks), engine ATT, throughput, stops and queues.

use crate::engine::Engine;
use crate::vehicle::{NONE, Status};

/// Summary of a run so far.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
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
}

#[derive(Debug, Clone, Copy)]
struct Record {
    signal: u32,
    enter: f64,
    leave: f64,
    next: u32,
}

/// Per-step log-ATT and queue bookkeeping.
#[derive(Debug, Clone)]
pub(crate) struct LogTracker {
    lanes: Vec<Vec<u32>>,
    prev: Vec<Vec<(u32, u32)>>,
    cur: Vec<(u32, u32)>,
    records: Vec<Record>,
    head: Vec<u32>,
    queue_sum: u64,
    steps: u64,
}

impl LogTracker {
    /// `lanes[s]`: the entering lanes of signal s.
    pub fn new(lanes: Vec<Vec<u32>>) -> Self {
        let n = lanes.len();
        LogTracker {
            lanes,
            prev: vec![Vec::new(); n],
            cur: Vec::new(),
            records: Vec::new(),
            head: Vec::new(),
            queue_sum: 0,
            steps: 0,
        }
    }

    fn find(&self, serial: u32, signal: u32) -> u32 {
        let mut r = self.head.get(serial as usize).copied().unwrap_or(NONE);
        while r != NONE {
            if self.records[r as usize].signal == signal {
                return r;
            }
            r = self.records[r as usize].next;
        }
        NONE
    }

    /// Runs after every engine step.
    pub fn update(&mut self, e: &mut Engine) {
        let t = e.time();
        let step = e.step;
        self.steps += 1;
        for s in 0..self.lanes.len() {
            let sig = s as u32;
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
                    if !was && self.find(v.serial, sig) == NONE {
                        let serial = v.serial as usize;
                        if self.head.len() <= serial {
                            self.head.resize(serial + 1, NONE);
                        }
                        let r = self.records.len() as u32;
                        self.records.push(Record {
                            signal: sig,
                            enter: t,
                            leave: f64::NAN,
                            next: self.head[serial],
                        });
                        self.head[serial] = r;
                    }
                }
            }
            let prev = std::mem::replace(&mut self.prev[s], cur);
            for &(serial, vid) in &prev {
                let v = &e.vehicles[vid as usize];
                let present =
                    v.serial == serial && v.log_seen == (step, sig) && v.status == Status::Running;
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
        }
    }

    /// Log-ATT with unfinished records closed at `now`.
    pub fn log_att(&self, now: f64) -> f64 {
        let mut total = 0.0;
        for r in &self.records {
            let leave = if r.leave.is_nan() { now } else { r.leave };
            total += leave - r.enter;
        }
        let ids = self.head.iter().filter(|&&h| h != NONE).count();
        if ids == 0 { 0.0 } else { total / ids as f64 }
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
