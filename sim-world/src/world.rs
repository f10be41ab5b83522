//! The public simulator: a [`World`] ties the static map, the engine, the signal machines, the clearance monitor and the metrics together.

use std::path::Path;

pub mod snapshot_file;

use crate::config::CityFlowConfig;
pub use crate::config::WorldOptions;
use crate::engine::{Engine, StepPart};
use crate::error::{LayoutError, LoadError, LoadErrorKind, SignalError};
use crate::files::read_text;
use crate::flow::parse_flows;
use crate::junction::junction;
use crate::layout::{IntersectionLayout, Layout, benchmark_order, layout};
use crate::metrics::{LogTracker, Metrics, StateHash};
use crate::observation::{IntersectionObservation, LaneObservation, VehicleObservation};
use crate::roadnet::RoadNet;
use crate::signal::{Monitor, SignalConfig, SignalMachine, SignalPlan, SignalState};
use crate::vehicle::Status;

/// Where a running vehicle is.
#[derive(Debug, Clone, PartialEq)]
pub struct VehicleSnapshot {
    /// Lane id or lane-link id.
    pub drivable: String,
    /// Distance along it.
    pub distance: f64,
    /// Speed.
    pub speed: f64,
}

/// A lane's derived length.
#[derive(Debug, Clone, PartialEq)]
pub struct LaneGeometry {
    /// Lane id.
    pub id: String,
    /// Length `L`.
    pub length: f64,
}

/// A lane link's derived geometry.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkGeometry {
    /// Lane-link id.
    pub id: String,
    /// Movement rank: 3 straight, 2 left, 1 right.
    pub rank: u8,
    /// Length.
    pub length: f64,
    /// Crosses in the engine's order: (distance on this link, partner link id, distance on the partner).
    pub crosses: Vec<(f64, String, f64)>,
}

/// Everything the loader derives from the roadnet's geometry.
#[derive(Debug, Clone, PartialEq)]
pub struct GeometryReport {
    /// Lanes in road order.
    pub lanes: Vec<LaneGeometry>,
    /// Lane links in intersection order.
    pub links: Vec<LinkGeometry>,
}

/// A simulated road network with its traffic and signals.
pub struct World {
    /// The static map, shared by the world's snapshots.
    net: std::sync::Arc<RoadNet>,
    engine: Engine,
    cfg: SignalConfig,
    /// Every signalised (non-virtual) intersection, in file order: the raw-phase index space.
    signal_inter: Vec<u32>,
    /// One machine per entry of `signal_inter`.
    machines: Vec<SignalMachine>,
    /// Per signal (a controller's index): its entry in `signal_inter`.
    controlled: Vec<usize>,
    layouts: Vec<Layout>,
    public_layouts: Vec<IntersectionLayout>,
    uncontrolled: Vec<LayoutError>,
    monitor: Monitor,
    log: LogTracker,
    /// CityFlow's replay output, when asked for ([`World::start_replay`]).
    replay: Option<ReplaySink>,
}

/// Where the replay lines go, and the first error writing them.
pub(crate) struct ReplaySink {
    out: Box<dyn std::io::Write + Send>,
    line: String,
    error: Option<std::io::Error>,
    /// No lines while paused (CityFlow's `set_save_replay(false)`).
    paused: bool,
}

impl World {
    /// Builds a world from roadnet and flow JSON texts; the names are used in error messages.
    pub fn from_json(
        roadnet_json: &str,
        roadnet_name: &str,
        flow_json: &str,
        flow_name: &str,
        opts: WorldOptions,
    ) -> Result<World, LoadError> {
        let timer = opts.roadnet_plan;
        if !crate::geometry::positive(opts.interval) {
            return Err(LoadError::new(
                roadnet_name,
                "",
                LoadErrorKind::Invalid(format!("interval must be positive, got {}", opts.interval)),
            ));
        }
        let net = RoadNet::from_json(roadnet_json, roadnet_name)?;
        let flows = parse_flows(flow_json, flow_name, &net)?;
        let signalised: Vec<u32> = (0..net.intersections.len() as u32)
            .filter(|&i| !net.intersections[i as usize].is_virtual)
            .collect();
        if timer {
            for &i in &signalised {
                let it = &net.intersections[i as usize];
                if !it.phases.iter().any(|p| p.time > 0.0)
                    || it.phases.iter().any(|p| p.time.is_nan() || p.time < 0.0)
                {
                    return Err(LoadError::new(
                        roadnet_name,
                        format!("intersections[{i}].trafficLight.lightphases"),
                        LoadErrorKind::Invalid(
                            "the built-in timer needs non-negative phase times, some positive"
                                .into(),
                        ),
                    ));
                }
            }
        }
        // The signals a controller can take; every other signalised intersection runs its own
        // plan (CityFlow's built-in timer) and is reported in `uncontrolled`.
        let mut controlled = Vec::new();
        let mut layouts = Vec::new();
        let mut uncontrolled = Vec::new();
        let mut plans = Vec::new();
        for (k, &i) in signalised.iter().enumerate() {
            match layout(&net, i, opts.interval) {
                Ok(l) => {
                    controlled.push(k);
                    plans.push(Some(l.public.plan.clone()));
                    layouts.push(l);
                }
                Err(e) => {
                    plans.push(None);
                    uncontrolled.push((i, e));
                }
            }
        }
        let initial = if timer {
            0
        } else {
            opts.signal.initial_phase as u32
        };
        let mut engine = Engine::new(&net, flows, opts.interval, opts.seed, initial, timer);
        if opts.lane_change {
            engine.enable_lane_change(&net);
        }
        for (i, _) in &uncontrolled {
            engine.run_own_plan(&net, *i);
        }
        let machines = signalised
            .iter()
            .zip(plans)
            .map(|(&i, plan)| {
                let it = &net.intersections[i as usize];
                let n = it.phases.len();
                let on = plan.is_some() && !timer;
                let plan = plan.unwrap_or_else(|| {
                    SignalPlan::new(Vec::new(), &junction(&net, i).phases, opts.interval)
                });
                let mut m = SignalMachine::new(engine.phase[i as usize] as usize, n, plan);
                m.on = on;
                if on {
                    engine.phase[i as usize] = m.state.current_green as u32;
                } else if !timer {
                    m.state.current_green = engine.phase[i as usize] as usize;
                    m.state.requested = m.state.current_green;
                }
                m
            })
            .collect();
        let public_layouts = layouts.iter().map(|l| l.public.clone()).collect();
        // The log metric's lanes (§1.13): every signalised intersection's entering lanes, in
        // the benchmark order where it applies, else in the roadnet's road order.
        let log_lanes = signalised
            .iter()
            .map(|&i| match benchmark_order(&net, i) {
                Some((entering, _)) => entering,
                None => net
                    .roads
                    .iter()
                    .filter(|r| r.end == i)
                    .flat_map(|r| r.lanes())
                    .collect(),
            })
            .collect();
        let initial_phases: Vec<u32> = signalised
            .iter()
            .map(|&i| engine.phase[i as usize])
            .collect();
        let monitor = Monitor::new(
            &net,
            &signalised,
            &initial_phases,
            opts.signal.shortest_clearance_steps(),
        );
        Ok(World {
            engine,
            cfg: opts.signal,
            signal_inter: signalised,
            controlled,
            machines,
            layouts,
            public_layouts,
            uncontrolled: uncontrolled.into_iter().map(|(_, e)| e).collect(),
            monitor,
            log: LogTracker::new(log_lanes),
            replay: None,
            net: std::sync::Arc::new(net),
        })
    }

    /// Builds a world from a roadnet file and a flow file, each plain JSON or, when its name
    /// ends in `.gz`, gzip-compressed JSON ([`crate::read_text`]).
    pub fn from_files(roadnet: &Path, flow: &Path, opts: WorldOptions) -> Result<World, LoadError> {
        let r = read_text(roadnet)?;
        let f = read_text(flow)?;
        Self::from_json(
            &r,
            &roadnet.display().to_string(),
            &f,
            &flow.display().to_string(),
            opts,
        )
    }

    /// Builds a world from a CityFlow `config.json`: honours `interval`, `seed`, `dir`,
    /// `roadnetFile`, `flowFile` and `rlTrafficLight` (false: the built-in timer cycles through
    /// all phases from phase 0 and the signal state machines are off, so read the shown phase
    /// with [`World::engine_phase`]) and `laneChange` (CityFlow's lane-change model,
    /// [`WorldOptions::lane_change`]). Each of the three files may be
    /// gzip-compressed (a name ending in `.gz`).
    pub fn from_cityflow_config(config_json: &Path) -> Result<World, LoadError> {
        let c = CityFlowConfig::from_file(config_json)?;
        Self::from_files(
            Path::new(&c.roadnet_path),
            Path::new(&c.flow_path),
            c.world_options()?,
        )
    }

    /// How the signals time their changes.
    pub fn signal_config(&self) -> &SignalConfig {
        &self.cfg
    }

    /// The step length, seconds.
    pub fn interval(&self) -> f64 {
        self.engine.interval
    }

    /// True when every signal runs the roadnet's own plan ([`WorldOptions::roadnet_plan`]).
    pub fn runs_roadnet_plan(&self) -> bool {
        self.engine.timer
    }

    /// One step: each signal's state machine, then the engine step (§1.4), then metrics.
    pub fn step(&mut self) {
        self.step_with(&mut |_| {});
    }

    /// [`World::step`], adding the wall time of each part to `seconds[part as usize]`.
    pub fn step_timed(&mut self, seconds: &mut [f64; StepPart::COUNT]) {
        let mut t = std::time::Instant::now();
        self.step_with(&mut |part| {
            let now = std::time::Instant::now();
            seconds[part as usize] += (now - t).as_secs_f64();
            t = now;
        });
    }

    #[inline]
    fn step_with(&mut self, done: &mut impl FnMut(StepPart)) {
        for (s, m) in self.machines.iter_mut().enumerate() {
            if m.on
                && let Some(p) = m.before_step(&self.cfg)
            {
                self.engine.phase[self.signal_inter[s] as usize] = p as u32;
            }
        }
        self.monitor
            .observe(&self.net, self.engine.step, &self.engine.phase);
        done(StepPart::Signals);
        self.engine.step_with(&self.net, done);
        for m in &mut self.machines {
            m.after_step();
        }
        self.log.update(&mut self.engine);
        if self.replay.is_some() {
            self.write_replay_line();
        }
        done(StepPart::Metrics);
    }

    /// Starts CityFlow's replay output (`saveReplay`): writes the roadnet log the viewer draws
    /// to `roadnet_log` now, and after every step from now on one line of vehicles and lights
    /// to `steps` (formats: [`crate::replay`]). A write that fails stops the lines;
    /// [`World::finish_replay`] returns its error.
    pub fn start_replay(
        &mut self,
        roadnet_log: &mut dyn std::io::Write,
        steps: Box<dyn std::io::Write + Send>,
    ) -> std::io::Result<()> {
        roadnet_log.write_all(crate::replay::roadnet_log(&self.net).as_bytes())?;
        roadnet_log.flush()?;
        self.replay = Some(ReplaySink {
            out: steps,
            line: String::new(),
            error: None,
            paused: false,
        });
        Ok(())
    }

    /// Pauses (`false`) or resumes the replay lines (CityFlow's `set_save_replay`); returns
    /// false when no replay output was started.
    pub fn set_replay_lines(&mut self, on: bool) -> bool {
        match self.replay.as_mut() {
            Some(sink) => {
                sink.paused = !on;
                true
            }
            None => false,
        }
    }

    /// Sends the replay lines from now on to `steps` (CityFlow's `set_replay_file`), after
    /// flushing the old output; returns the first error the old output had, if any.
    pub fn redirect_replay(
        &mut self,
        steps: Box<dyn std::io::Write + Send>,
    ) -> std::io::Result<()> {
        let paused = self.replay.as_ref().is_some_and(|s| s.paused);
        let old = self.finish_replay();
        self.replay = Some(ReplaySink {
            out: steps,
            line: String::new(),
            error: None,
            paused,
        });
        old
    }

    /// Ends the replay output: flushes the lines and returns the first error writing them.
    pub fn finish_replay(&mut self) -> std::io::Result<()> {
        let Some(mut sink) = self.replay.take() else {
            return Ok(());
        };
        if let Some(e) = sink.error.take() {
            return Err(e);
        }
        sink.out.flush()
    }

    fn write_replay_line(&mut self) {
        let Some(sink) = self.replay.as_mut() else {
            return;
        };
        if sink.error.is_some() || sink.paused {
            return;
        }
        let n = self.engine.n_lanes();
        let mut running: Vec<(i32, usize)> = self
            .engine
            .vehicles
            .iter()
            .enumerate()
            .filter(|(_, v)| v.status == Status::Running && !v.shadow)
            .map(|(k, v)| (v.priority, k))
            .collect();
        // CityFlow's vehicle pool is ordered by priority.
        running.sort_unstable();
        let net = &self.net;
        let vehicles = running.iter().map(|&(_, k)| {
            let v = &self.engine.vehicles[k];
            let points = if v.drivable < n {
                net.lanes[v.drivable as usize].points.as_slice()
            } else {
                net.links[(v.drivable - n) as usize].points.as_slice()
            };
            let offset = self.engine.lane_change_offset(k as u32);
            let toward = (offset.abs() >= 1e-8 && v.drivable < n).then(|| {
                let lane = &net.lanes[v.drivable as usize];
                let other = if offset > 0.0 {
                    v.drivable + 1
                } else {
                    v.drivable - 1
                };
                let o = &net.lanes[other as usize];
                (
                    o.points.as_slice(),
                    2.0 * offset.abs() / (lane.width + o.width),
                )
            });
            let shown = crate::replay::ReplayVehicle {
                points,
                distance: v.x,
                length: v.p.len,
                width: v.p.width,
                lane_change: self.engine.last_lane_change_direction(k as u32),
                toward,
            };
            (v.id(), shown)
        });
        sink.line.clear();
        let phases = &self.engine.phase;
        crate::replay::write_step(&mut sink.line, net, vehicles, &|i| phases[i] as usize);
        if let Err(e) = sink.out.write_all(sink.line.as_bytes()) {
            sink.error = Some(e);
        }
    }

    /// Engine time `step · T`.
    pub fn time(&self) -> f64 {
        self.engine.time()
    }

    /// Computes the vehicles' actions on `threads` threads ([`crate::engine::Engine::set_threads`]:
    /// the same results for any count).
    pub fn set_threads(&mut self, threads: usize) -> Result<(), String> {
        self.engine.set_threads(threads)
    }

    /// Threads that compute the vehicles' actions.
    pub fn threads(&self) -> usize {
        self.engine.threads()
    }

    /// Steps done.
    pub fn step_count(&self) -> u64 {
        self.engine.step
    }

    /// The static map.
    pub fn roadnet(&self) -> &RoadNet {
        &self.net
    }

    /// The signals a controller takes, in file order; the index is the signal index (the
    /// protocol's intersection id). A signalised intersection with nothing to decide runs its
    /// own plan and is not among them ([`World::uncontrolled`]).
    pub fn signals(&self) -> &[IntersectionLayout] {
        &self.public_layouts
    }

    /// Signal `i`'s entering lanes (roadnet lane indices, in its layout's order).
    pub(crate) fn entering_lanes(&self, i: usize) -> &[u32] {
        self.layouts.get(i).map_or(&[], |l| l.entering.as_slice())
    }

    /// The signalised intersections no controller takes (each runs its roadnet's own plan),
    /// with the reason, in file order.
    pub fn uncontrolled(&self) -> &[LayoutError] {
        &self.uncontrolled
    }

    /// The layout of signal `i`.
    pub fn layout(&self, i: usize) -> Result<&IntersectionLayout, LayoutError> {
        self.public_layouts.get(i).ok_or_else(|| LayoutError {
            intersection: format!("#{i}"),
            reason: format!("no such signal ({} signals)", self.public_layouts.len()),
        })
    }

    fn check_signal(&self, i: usize) -> Result<(), SignalError> {
        if i >= self.controlled.len() {
            return Err(SignalError::NoSuchSignal {
                index: i,
                count: self.controlled.len(),
            });
        }
        Ok(())
    }

    /// A controller's request for phase `phase` (an index into the roadnet's phases, not 0).
    /// A signal in raw mode (after [`World::set_raw_phase`]) records it but does not act on it.
    pub fn request_phase(&mut self, i: usize, phase: usize) -> Result<(), SignalError> {
        self.check_signal(i)?;
        let m = &mut self.machines[self.controlled[i]];
        let signal = self.public_layouts[i].id.clone();
        if self.engine.timer {
            return Err(SignalError::RoadnetPlan { signal });
        }
        if phase >= m.num_phases {
            return Err(SignalError::PhaseOutOfRange {
                signal,
                phase,
                num_phases: m.num_phases,
            });
        }
        if m.plan.is_clearance(phase) {
            return Err(SignalError::ClearancePhase { signal, phase });
        }
        m.state.requested = phase;
        Ok(())
    }

    /// The state of signal `i`. Panics if `i` is not a signal index.
    pub fn signal_state(&self, i: usize) -> SignalState {
        self.machines[self.controlled[i]].state
    }

    /// What ended signal `i`'s last green (a request: force off; its maximum green: max out).
    /// Panics if `i` is not a signal index.
    pub fn signal_termination(&self, i: usize) -> crate::signal::Termination {
        self.machines[self.controlled[i]].last_termination
    }

    /// True while signal `i`'s state machine runs its changes (off under the roadnet's own
    /// plan or after [`World::set_raw_phase`]). Panics if `i` is not a signal index.
    pub fn signal_machine_on(&self, i: usize) -> bool {
        self.machines[self.controlled[i]].on
    }

    /// The engine phase signal `i` shows (its entry in [`World::engine_phase`]'s index space).
    /// Panics if `i` is not a signal index.
    pub fn signal_phase(&self, i: usize) -> usize {
        self.engine_phase(self.controlled[i])
    }

    /// Signalised (non-virtual) intersections, controlled or not: the index space of
    /// [`World::engine_phase`] and [`World::set_raw_phase`] (on the benchmark it equals the
    /// signal index).
    pub fn signalised(&self) -> usize {
        self.signal_inter.len()
    }

    /// The phase the engine shows at signalised intersection `k` (see [`World::signalised`]).
    pub fn engine_phase(&self, k: usize) -> usize {
        self.engine.phase[self.signal_inter[k] as usize] as usize
    }

    /// CityFlow's `set_tl_phase`: shows `phase` from the next step on at signalised
    /// intersection `k` (see [`World::signalised`]), bypassing (and switching off) its state
    /// machine or its own plan. Out-of-range intersections or phases are ignored.
    pub fn set_raw_phase(&mut self, k: usize, phase: usize) {
        let Some(m) = self.machines.get_mut(k) else {
            return;
        };
        if phase >= m.num_phases {
            return;
        }
        let inter = self.signal_inter[k];
        let shown = self.engine.phase[inter as usize] as usize;
        m.raw(phase, shown);
        self.engine.stop_own_plan(inter);
        self.engine.phase[inter as usize] = phase as u32;
    }

    /// Fills `out` with what signal `i`'s detectors see, reusing its buffers.
    pub fn observe(&self, i: usize, out: &mut IntersectionObservation) {
        out.time = self.time();
        let Some(l) = self.layouts.get(i) else {
            out.entering.clear();
            out.exiting.clear();
            return;
        };
        let fill = |lanes: &[u32], obs: &mut Vec<LaneObservation>| {
            obs.resize_with(lanes.len(), LaneObservation::default);
            for (o, &lane) in obs.iter_mut().zip(lanes) {
                o.vehicles.clear();
                o.waiting = 0;
                let len = self.net.lanes[lane as usize].length;
                for &vid in &self.engine.lists[lane as usize] {
                    let v = &self.engine.vehicles[vid as usize];
                    if v.v < 0.1 {
                        o.waiting += 1;
                    }
                    o.vehicles.push(VehicleObservation {
                        distance: v.x,
                        to_stop_line: len - v.x,
                        speed: v.v,
                    });
                }
            }
        };
        fill(&l.entering, &mut out.entering);
        fill(&l.exiting, &mut out.exiting);
    }

    /// The metrics so far (log-ATT closes open records at the current time).
    pub fn metrics(&self) -> Metrics {
        let e = &self.engine;
        Metrics {
            log_att: self.log.log_att(self.time()),
            engine_att: e.average_travel_time(),
            // (CityFlow's count also holds the shadows that left, the aborted ones among them)
            throughput: e.finished - e.lane_change_counts().shadows_counted_finished,
            vehicles: e.generated,
            stops_per_vehicle: if e.entered == 0 {
                0.0
            } else {
                e.stops as f64 / e.entered as f64
            },
            mean_queue: self.log.mean_queue(),
            clearance_violations: self.monitor.violations,
            sim_steps: e.step,
            vehicles_left: e.running,
            state_hash: self.state_hash(),
            shadows_created: e.lane_change_counts().shadows_created,
        }
    }

    /// Whether CityFlow's lane-change model runs ([`WorldOptions::lane_change`]).
    pub fn lane_change(&self) -> bool {
        self.engine.lane_change()
    }

    /// The lane-change model's counters (all 0 when it is off).
    pub fn lane_change_counts(&self) -> crate::engine::LaneChangeCounts {
        self.engine.lane_change_counts()
    }

    /// A stable hash of the simulation state (vehicles, signals, counters).
    pub fn state_hash(&self) -> StateHash {
        StateHash(self.state_hash_u64())
    }

    fn state_hash_u64(&self) -> u64 {
        let mut h = self.engine.state_hash();
        for m in &self.machines {
            let s = m.state;
            for x in [
                s.current_green as u64,
                u64::from(s.in_clearance),
                s.requested as u64,
                u64::from(s.elapsed_steps),
            ] {
                h = (h ^ x).wrapping_mul(0x0000_0100_0000_01b3);
            }
        }
        h
    }

    /// A copy of the whole state without the replay output ([`crate::api::Snapshot`]).
    pub(crate) fn clone_state(&self) -> World {
        World {
            net: self.net.clone(),
            engine: self.engine.clone(),
            cfg: self.cfg.clone(),
            signal_inter: self.signal_inter.clone(),
            machines: self.machines.clone(),
            controlled: self.controlled.clone(),
            layouts: self.layouts.clone(),
            public_layouts: self.public_layouts.clone(),
            uncontrolled: self.uncontrolled.clone(),
            monitor: self.monitor.clone(),
            log: self.log.clone(),
            replay: None,
        }
    }

    pub(crate) fn take_replay(&mut self) -> Option<ReplaySink> {
        self.replay.take()
    }

    pub(crate) fn put_replay(&mut self, replay: Option<ReplaySink>) {
        self.replay = replay;
    }

    pub(crate) fn engine_ref(&self) -> &Engine {
        &self.engine
    }

    pub(crate) fn engine_mut(&mut self) -> &mut Engine {
        &mut self.engine
    }

    pub(crate) fn net_and_engine(&mut self) -> (&RoadNet, &mut Engine) {
        (&self.net, &mut self.engine)
    }

    /// The rank among the signalised intersections of intersection `i` (file index).
    pub(crate) fn signal_rank(&self, i: u32) -> Option<usize> {
        self.signal_inter.iter().position(|&s| s == i)
    }

    /// The id of drivable `d` (a lane or a lane link).
    pub(crate) fn drivable_id(&self, d: u32) -> String {
        let n = self.engine.n_lanes();
        if d < n {
            self.net.lanes[d as usize].id.clone()
        } else {
            self.net.links[(d - n) as usize].id.clone()
        }
    }

    /// Where running vehicle `id` (`flow_<i>_<k>`) is; `None` if it is not running.
    pub fn vehicle_state(&self, id: &str) -> Option<VehicleSnapshot> {
        let v = &self.engine.vehicles[self.engine.find_vehicle(id)? as usize];
        (v.status == Status::Running && !v.shadow).then(|| VehicleSnapshot {
            drivable: self.drivable_id(v.drivable),
            distance: v.x,
            speed: v.v,
        })
    }

    /// The vehicles on lane `lane_id` (not on links), front first, with their ids; `None` if
    /// there is no such lane.
    pub fn lane_vehicles(&self, lane_id: &str) -> Option<Vec<(String, VehicleObservation)>> {
        let lane = self.net.lanes.iter().position(|l| l.id == lane_id)?;
        let len = self.net.lanes[lane].length;
        Some(
            self.engine.lists[lane]
                .iter()
                .map(|&vid| {
                    let v = &self.engine.vehicles[vid as usize];
                    (
                        v.id(),
                        VehicleObservation {
                            distance: v.x,
                            to_stop_line: len - v.x,
                            speed: v.v,
                        },
                    )
                })
                .collect(),
        )
    }

    /// Vehicles on the network.
    pub fn running_vehicles(&self) -> usize {
        self.engine.running as usize
    }

    /// Running vehicles plus those waiting to enter.
    pub fn live_vehicles(&self) -> usize {
        self.engine.live() as usize
    }

    /// Waiting (speed < 0.1 m/s) vehicles over all lanes, as CityFlow's
    /// `get_lane_waiting_vehicle_count` summed.
    pub fn lane_waiting_total(&self) -> usize {
        let n = self.engine.n_lanes() as usize;
        self.engine.lists[..n]
            .iter()
            .flatten()
            .filter(|&&vid| self.engine.vehicles[vid as usize].v < 0.1)
            .count()
    }

    /// The loader's derived geometry, for conformance checks.
    pub fn geometry(&self) -> GeometryReport {
        GeometryReport {
            lanes: self
                .net
                .lanes
                .iter()
                .map(|l| LaneGeometry {
                    id: l.id.clone(),
                    length: l.length,
                })
                .collect(),
            links: self
                .net
                .links
                .iter()
                .map(|k| LinkGeometry {
                    id: k.id.clone(),
                    rank: k.movement.rank(),
                    length: k.length,
                    crosses: k
                        .crosses
                        .iter()
                        .map(|c| {
                            let cr = &self.net.crosses[c.cross as usize];
                            let o = 1 - c.side as usize;
                            (
                                c.dist,
                                self.net.links[cr.links[o] as usize].id.clone(),
                                cr.dist[o],
                            )
                        })
                        .collect(),
                })
                .collect(),
        }
    }
}
