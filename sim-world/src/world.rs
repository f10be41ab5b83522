//! The public simulator: a [`World`] ties the static map, the engine, the signal machines, the clearance monitor and the metrics together.

use std::path::Path;

use crate::config::CityFlowConfig;
pub use crate::config::WorldOptions;
use crate::engine::{Engine, StepPart};
use crate::error::{LayoutError, LoadError, LoadErrorKind, SignalError};
use crate::files::read_text;
use crate::flow::parse_flows;
use crate::layout::{IntersectionLayout, Layout, empty_layout, layout};
use crate::metrics::{LogTracker, Metrics, StateHash};
use crate::observation::{IntersectionObservation, LaneObservation, VehicleObservation};
use crate::roadnet::RoadNet;
use crate::signal::{Monitor, SignalConfig, SignalMachine, SignalState};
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
    net: RoadNet,
    engine: Engine,
    cfg: SignalConfig,
    signal_inter: Vec<u32>,
    machines: Vec<SignalMachine>,
    layouts: Vec<Layout>,
    public_layouts: Vec<IntersectionLayout>,
    layout_errors: Vec<Option<LayoutError>>,
    monitor: Monitor,
    log: LogTracker,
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
        let signal_inter: Vec<u32> = (0..net.intersections.len() as u32)
            .filter(|&i| !net.intersections[i as usize].is_virtual)
            .collect();
        if timer {
            for &i in &signal_inter {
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
        let initial = if timer {
            0
        } else {
            opts.signal.initial_phase as u32
        };
        let engine = Engine::new(&net, flows, opts.interval, opts.seed, initial, timer);
        let machines = signal_inter
            .iter()
            .map(|&i| {
                let n = net.intersections[i as usize].phases.len();
                let mut m = SignalMachine::new(engine.phase[i as usize] as usize, n);
                m.on = !timer;
                m
            })
            .collect();
        let mut layouts = Vec::new();
        let mut layout_errors = Vec::new();
        for &i in &signal_inter {
            match layout(&net, i) {
                Ok(l) => {
                    layouts.push(l);
                    layout_errors.push(None);
                }
                Err(e) => {
                    layouts.push(empty_layout(&net, i));
                    layout_errors.push(Some(e));
                }
            }
        }
        let public_layouts = layouts.iter().map(|l| l.public.clone()).collect();
        let log_lanes = signal_inter
            .iter()
            .zip(&layouts)
            .map(|(&i, l)| {
                if !l.entering.is_empty() {
                    l.entering.clone()
                } else {
                    net.roads
                        .iter()
                        .filter(|r| r.end == i)
                        .flat_map(|r| r.lanes())
                        .collect()
                }
            })
            .collect();
        let initial_phases: Vec<u32> = signal_inter
            .iter()
            .map(|&i| engine.phase[i as usize])
            .collect();
        let monitor = Monitor::new(
            &net,
            &signal_inter,
            &initial_phases,
            opts.signal.clearance_steps,
        );
        Ok(World {
            engine,
            cfg: opts.signal,
            signal_inter,
            machines,
            layouts,
            public_layouts,
            layout_errors,
            monitor,
            log: LogTracker::new(log_lanes),
            net,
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
    /// with [`World::engine_phase`]); `laneChange` must be false. Each of the three files may be
    /// gzip-compressed (a name ending in `.gz`).
    pub fn from_cityflow_config(config_json: &Path) -> Result<World, LoadError> {
        let c = CityFlowConfig::from_file(config_json)?;
        Self::from_files(
            Path::new(&c.roadnet_path),
            Path::new(&c.flow_path),
            c.world_options()?,
        )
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
        done(StepPart::Metrics);
    }

    /// Engine time `step · T`.
    pub fn time(&self) -> f64 {
        self.engine.time()
    }

    /// Steps done.
    pub fn step_count(&self) -> u64 {
        self.engine.step
    }

    /// The static map.
    pub fn roadnet(&self) -> &RoadNet {
        &self.net
    }

    /// Signalised (non-virtual) intersections in file order; the index is the signal index.
    /// An intersection that is not 4 approaches × 3 lanes gets a layout with empty lane lists:
    /// [`World::layout_error`] says why.
    pub fn signals(&self) -> &[IntersectionLayout] {
        &self.public_layouts
    }

    /// Why signal `i` has no full layout, if it has none.
    pub fn layout_error(&self, i: usize) -> Option<&LayoutError> {
        self.layout_errors.get(i).and_then(Option::as_ref)
    }

    /// The layout of signal `i`, or why it has none.
    pub fn layout(&self, i: usize) -> Result<&IntersectionLayout, LayoutError> {
        match self.layout_errors.get(i) {
            Some(Some(e)) => Err(e.clone()),
            Some(None) => Ok(&self.public_layouts[i]),
            None => Err(LayoutError {
                intersection: format!("#{i}"),
                reason: "no such signal".into(),
            }),
        }
    }

    fn check_signal(&self, i: usize) -> Result<(), SignalError> {
        if i >= self.machines.len() {
            return Err(SignalError::NoSuchSignal {
                index: i,
                count: self.machines.len(),
            });
        }
        Ok(())
    }

    /// A controller's request for phase `phase` (an index into the roadnet's phases, not 0).
    /// A signal in raw mode (after [`World::set_raw_phase`]) records it but does not act on it.
    pub fn request_phase(&mut self, i: usize, phase: usize) -> Result<(), SignalError> {
        self.check_signal(i)?;
        let m = &mut self.machines[i];
        let signal = self.public_layouts[i].id.clone();
        if self.engine.timer {
            return Err(SignalError::RoadnetPlan { signal });
        }
        if phase == 0 {
            return Err(SignalError::ClearancePhase { signal });
        }
        if phase >= m.num_phases {
            return Err(SignalError::PhaseOutOfRange {
                signal,
                phase,
                num_phases: m.num_phases,
            });
        }
        m.state.requested = phase;
        Ok(())
    }

    /// The state of signal `i`. Panics if `i` is not a signal index.
    pub fn signal_state(&self, i: usize) -> SignalState {
        self.machines[i].state
    }

    /// The phase the engine shows at signal `i`.
    pub fn engine_phase(&self, i: usize) -> usize {
        self.engine.phase[self.signal_inter[i] as usize] as usize
    }

    /// CityFlow's `set_tl_phase`: shows `phase` from the next step on, bypassing (and switching
    /// off) the state machine of signal `i`. Out-of-range signals or phases are ignored.
    pub fn set_raw_phase(&mut self, i: usize, phase: usize) {
        let Some(m) = self.machines.get_mut(i) else {
            return;
        };
        if phase >= m.num_phases {
            return;
        }
        let inter = self.signal_inter[i] as usize;
        let shown = self.engine.phase[inter] as usize;
        m.raw(phase, shown);
        self.engine.phase[inter] = phase as u32;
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
            throughput: e.finished,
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
        }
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

    fn drivable_id(&self, d: u32) -> String {
        let n = self.engine.n_lanes();
        if d < n {
            self.net.lanes[d as usize].id.clone()
        } else {
            self.net.links[(d - n) as usize].id.clone()
        }
    }

    /// Where running vehicle `id` (`flow_<i>_<k>`) is; `None` if it is not running.
    pub fn vehicle_state(&self, id: &str) -> Option<VehicleSnapshot> {
        let rest = id.strip_prefix("flow_")?;
        let (f, k) = rest.split_once('_')?;
        let (f, k): (u32, u32) = (f.parse().ok()?, k.parse().ok()?);
        let v = self
            .engine
            .vehicles
            .iter()
            .find(|v| v.status == Status::Running && v.flow == f && v.seq == k)?;
        Some(VehicleSnapshot {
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
