//! CityFlow's Python API (`cityflow.Engine`, CITYFLOW_MODEL.md §1.11) over a [`World`]: its
//! queries and commands with CityFlow's semantics, orders and quirks, as Rust values. IO-free;
//! the Python package (`python/`) turns them into Python objects, and what CityFlow prints to
//! stderr comes back here as a [`Warning`].
//!
//! Orders: CityFlow returns `std::map`s, so every map here is sorted by its key's bytes (lane
//! id, vehicle id), and `get_vehicles` lists vehicles in priority order (its `vehiclePool`).

use crate::engine::PUSH_DEFAULTS;
use crate::vehicle::{NONE, Status, VehicleParams};
use crate::world::World;

/// A saved state of a [`World`] (CityFlow's `Archive`): everything that changes while it
/// runs (vehicles, flows, signals, the random stream, the metrics), without its replay output.
pub struct Snapshot(Box<World>);

impl Snapshot {
    pub(crate) fn new(world: World) -> Self {
        Snapshot(Box::new(world))
    }

    pub(crate) fn world(&self) -> &World {
        &self.0
    }
}

/// What CityFlow would print to stderr instead of doing what was asked.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Warning {
    /// `set_tl_phase` while the roadnet's own plan runs (`rlTrafficLight` false).
    NoTrafficLightControl,
}

impl Warning {
    /// CityFlow's message.
    pub fn message(self) -> &'static str {
        match self {
            Warning::NoTrafficLightControl => {
                "please set rlTrafficLight to true to enable traffic light control"
            }
        }
    }
}

/// A bad argument to an API call (CityFlow crashes or throws on most of these).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ApiError {
    /// No vehicle with this id is on the network or waiting to enter.
    #[error("Vehicle '{0}' not found")]
    NoVehicle(String),
    /// No intersection with this id.
    #[error("no intersection {0:?} in the roadnet")]
    NoIntersection(String),
    /// No road with this id.
    #[error("no road {0:?} in the roadnet")]
    NoRoad(String),
    /// A phase index the intersection does not have.
    #[error("intersection {id:?} has {phases} phases, so phase {phase} does not exist")]
    NoPhase {
        /// Intersection id.
        id: String,
        /// Phases it has.
        phases: usize,
        /// The index asked for.
        phase: i64,
    },
    /// A vehicle parameter that cannot be used.
    #[error("push_vehicle: {0}")]
    BadVehicle(String),
}

/// `get_vehicle_info`'s answer: CityFlow's string map (`running`, and when running also
/// `distance`, `speed`, `drivable`, `road` and `intersection` on a lane, `route`), in key order.
pub type VehicleInfo = Vec<(&'static str, String)>;

/// CityFlow's `std::to_string(double)` (`%f`).
fn to_string_f64(x: f64) -> String {
    format!("{x:.6}")
}

impl World {
    /// CityFlow's signals under `rlTrafficLight: true`: every signalised intersection shows
    /// phase 0 from the start and changes only through [`World::set_tl_phase`] (no state
    /// machine, no clearance of its own). With the roadnet's own plan running it does nothing.
    pub fn cityflow_signals(&mut self) {
        if self.runs_roadnet_plan() {
            return;
        }
        for k in 0..self.signalised() {
            self.set_raw_phase(k, 0);
        }
    }

    /// `snapshot()`: the whole running state.
    pub fn snapshot(&self) -> Snapshot {
        Snapshot(Box::new(self.clone_state()))
    }

    /// `load(archive)`: continues from `snapshot`'s state (the replay output, if any, goes
    /// on where it is).
    pub fn load(&mut self, snapshot: &Snapshot) {
        let replay = self.take_replay();
        let threads = self.threads();
        *self = snapshot.0.clone_state();
        self.put_replay(replay);
        // (the thread count is the engine's setting, not its state)
        let _ = self.set_threads(threads);
    }

    /// `reset(seed)`: back to the state at `initial` (the world as loaded); the random stream
    /// goes on where it is unless `reseed`, which restarts it from the config's seed.
    pub fn reset_to(&mut self, initial: &Snapshot, reseed: bool) {
        let rng = self.engine_ref().rng().clone();
        self.load(initial);
        if !reseed {
            self.engine_mut().set_rng(rng);
        }
    }

    /// `set_random_seed(seed)`.
    pub fn set_random_seed(&mut self, seed: u32) {
        self.engine_mut().set_random_seed(seed);
    }

    /// Lane indices in id order (the key order of CityFlow's lane maps).
    pub fn lanes_by_id(&self) -> Vec<u32> {
        let lanes = &self.roadnet().lanes;
        let mut order: Vec<u32> = (0..lanes.len() as u32).collect();
        order.sort_by(|&a, &b| lanes[a as usize].id.cmp(&lanes[b as usize].id));
        order
    }

    /// Lane `lane`'s id.
    pub fn lane_id(&self, lane: u32) -> &str {
        &self.roadnet().lanes[lane as usize].id
    }

    /// Vehicles on lane `lane` (not on its links), shadows included.
    pub fn lane_vehicle_count(&self, lane: u32) -> usize {
        self.engine_ref().lists[lane as usize].len()
    }

    /// Vehicles on lane `lane` slower than 0.1 m/s (strict).
    pub fn lane_waiting_count(&self, lane: u32) -> usize {
        let e = self.engine_ref();
        e.lists[lane as usize]
            .iter()
            .filter(|&&vid| e.vehicles[vid as usize].v < 0.1)
            .count()
    }

    /// The ids of the vehicles on lane `lane`, front first.
    pub fn lane_vehicle_ids(&self, lane: u32) -> impl ExactSizeIterator<Item = String> + '_ {
        let e = self.engine_ref();
        e.lists[lane as usize]
            .iter()
            .map(|&vid| e.vehicles[vid as usize].id())
    }

    /// `get_vehicles(include_waiting)`: real (not shadow) vehicles in priority order, running
    /// ones, and with `include_waiting` also those not yet on the network.
    pub fn vehicle_ids(&self, include_waiting: bool) -> Vec<String> {
        let e = self.engine_ref();
        let mut v: Vec<(i32, u32)> = e
            .vehicles
            .iter()
            .enumerate()
            .filter(|(_, v)| {
                !v.shadow
                    && match v.status {
                        Status::Running => true,
                        Status::Waiting => include_waiting,
                        Status::Gone => false,
                    }
            })
            .map(|(i, v)| (v.priority, i as u32))
            .collect();
        v.sort_unstable();
        v.into_iter()
            .map(|(_, i)| e.vehicles[i as usize].id())
            .collect()
    }

    /// `get_vehicle_count()`: vehicles on the network, lane-change shadows included.
    pub fn vehicle_count(&self) -> usize {
        self.engine_ref().running as usize
    }

    /// `(id, value)` of every running real vehicle, sorted by id.
    fn running_map(&self, value: impl Fn(&crate::vehicle::Vehicle) -> f64) -> Vec<(String, f64)> {
        let e = self.engine_ref();
        let mut out: Vec<(String, f64)> = e
            .vehicles
            .iter()
            .filter(|v| v.status == Status::Running && !v.shadow)
            .map(|v| (v.id(), value(v)))
            .collect();
        out.sort_unstable_by(|a, b| a.0.cmp(&b.0));
        out
    }

    /// `get_vehicle_speed()`.
    pub fn vehicle_speeds(&self) -> Vec<(String, f64)> {
        self.running_map(|v| v.v)
    }

    /// `get_vehicle_distance()`: the distance along the current lane or lane link.
    pub fn vehicle_distances(&self) -> Vec<(String, f64)> {
        self.running_map(|v| v.x)
    }

    fn slot(&self, id: &str) -> Result<u32, ApiError> {
        self.engine_ref()
            .find_vehicle(id)
            .ok_or_else(|| ApiError::NoVehicle(id.to_owned()))
    }

    /// `get_vehicle_info(id)`.
    pub fn vehicle_info(&self, id: &str) -> Result<VehicleInfo, ApiError> {
        let vid = self.slot(id)?;
        let e = self.engine_ref();
        let net = self.roadnet();
        let v = &e.vehicles[vid as usize];
        let running = v.status == Status::Running;
        let mut info: VehicleInfo = vec![("running", u8::from(running).to_string())];
        if !running {
            return Ok(info);
        }
        info.push(("distance", to_string_f64(v.x)));
        info.push(("speed", to_string_f64(v.v)));
        info.push(("drivable", self.drivable_id(v.drivable)));
        if v.drivable < e.n_lanes() {
            let road = &net.roads[net.lanes[v.drivable as usize].road as usize];
            info.push(("road", road.id.clone()));
            info.push((
                "intersection",
                net.intersections[road.end as usize].id.clone(),
            ));
        }
        let mut route = String::new();
        for r in e.following_roads(vid) {
            route.push_str(&net.roads[r as usize].id);
            route.push(' ');
        }
        info.push(("route", route));
        info.sort_by_key(|&(k, _)| k);
        Ok(info)
    }

    /// `get_leader(id)`: the id of the vehicle ahead, `""` if none.
    pub fn leader(&self, id: &str) -> Result<String, ApiError> {
        let vid = self.slot(id)?;
        let e = self.engine_ref();
        let l = e.leader_of(vid);
        Ok(
            if l == NONE || e.vehicles[vid as usize].status != Status::Running {
                String::new()
            } else {
                e.vehicles[l as usize].id()
            },
        )
    }

    /// `set_vehicle_speed(id, speed)`: its speed in the next step it moves (see
    /// [`crate::engine::Engine::set_custom_speed`]).
    pub fn set_vehicle_speed(&mut self, id: &str, speed: f64) -> Result<(), ApiError> {
        let vid = self.slot(id)?;
        self.engine_mut().set_custom_speed(vid, speed);
        Ok(())
    }

    /// `set_vehicle_route(id, roads)`: true if the vehicle now drives from its current road
    /// through `roads`; false, as in CityFlow, for an unknown vehicle or road, on a lane link,
    /// or when the route cannot be driven from its lane.
    pub fn set_vehicle_route(&mut self, id: &str, roads: &[String]) -> bool {
        let Some(vid) = self.engine_ref().find_vehicle(id) else {
            return false;
        };
        let mut anchors = Vec::with_capacity(roads.len());
        for r in roads {
            match self.roadnet().road_by_id(r) {
                Some(i) => anchors.push(i),
                None => return false,
            }
        }
        let (net, engine) = self.net_and_engine();
        engine.set_route(net, vid, &anchors)
    }

    /// `push_vehicle(info, roads)`: a vehicle `manually_pushed_<k>` with the parameters in
    /// `info` (CityFlow's keys `speed`, `length`, `width`, `maxPosAcc`, `maxNegAcc`,
    /// `usualPosAcc`, `usualNegAcc`, `minGap`, `maxSpeed`, `headwayTime`; other keys are ignored
    /// as CityFlow ignores them; missing ones take `VehicleInfo`'s defaults) on the route
    /// through `roads`. It enters in a later step; a route that cannot be driven drops it then,
    /// as CityFlow does. Returns its id.
    pub fn push_vehicle(
        &mut self,
        info: &[(String, f64)],
        roads: &[String],
    ) -> Result<String, ApiError> {
        let mut p: VehicleParams = PUSH_DEFAULTS;
        let mut speed = 0.0;
        for (k, x) in info {
            let x = *x;
            let slot = match k.as_str() {
                "speed" => &mut speed,
                "length" => &mut p.len,
                "width" => &mut p.width,
                "maxPosAcc" => &mut p.max_pos_acc,
                "maxNegAcc" => &mut p.max_neg_acc,
                "usualPosAcc" => &mut p.usual_pos_acc,
                "usualNegAcc" => &mut p.usual_neg_acc,
                "minGap" => &mut p.min_gap,
                "maxSpeed" => &mut p.max_speed,
                "headwayTime" => &mut p.headway_time,
                _ => continue,
            };
            if !x.is_finite() {
                return Err(ApiError::BadVehicle(format!("{k} must be finite, got {x}")));
            }
            *slot = x;
        }
        for (k, x) in [
            ("maxNegAcc", p.max_neg_acc),
            ("usualNegAcc", p.usual_neg_acc),
            ("usualPosAcc", p.usual_pos_acc),
            ("maxSpeed", p.max_speed),
        ] {
            if x <= 0.0 {
                return Err(ApiError::BadVehicle(format!(
                    "{k} must be positive, got {x}"
                )));
            }
        }
        if speed < 0.0 {
            return Err(ApiError::BadVehicle(format!(
                "speed must not be negative, got {speed}"
            )));
        }
        if roads.is_empty() {
            return Err(ApiError::BadVehicle("the route names no road".into()));
        }
        let mut anchors = Vec::with_capacity(roads.len());
        for r in roads {
            anchors.push(
                self.roadnet()
                    .road_by_id(r)
                    .ok_or_else(|| ApiError::NoRoad(r.clone()))?,
            );
        }
        let (net, engine) = self.net_and_engine();
        let k = engine.push_manual(net, p, speed, &anchors);
        Ok(format!("manually_pushed_{k}"))
    }

    /// `get_average_travel_time()`.
    pub fn average_travel_time(&self) -> f64 {
        self.engine_ref().average_travel_time()
    }

    /// `set_tl_phase(intersection_id, phase_id)`: shows `phase` at the intersection from the
    /// next step on. Under the roadnet's own plan it does nothing and returns the warning
    /// CityFlow prints; a virtual intersection's light is ignored, as in CityFlow.
    pub fn set_tl_phase(&mut self, id: &str, phase: i64) -> Result<Option<Warning>, ApiError> {
        if self.runs_roadnet_plan() {
            return Ok(Some(Warning::NoTrafficLightControl));
        }
        let net = self.roadnet();
        let Some(i) = net.intersections.iter().position(|it| it.id == id) else {
            return Err(ApiError::NoIntersection(id.to_owned()));
        };
        let it = &net.intersections[i];
        if it.is_virtual {
            return Ok(None);
        }
        let phases = it.phases.len();
        if phase < 0 || phase as usize >= phases {
            return Err(ApiError::NoPhase {
                id: id.to_owned(),
                phases,
                phase,
            });
        }
        let k = self
            .signal_rank(i as u32)
            .expect("a signalised intersection");
        self.set_raw_phase(k, phase as usize);
        Ok(None)
    }
}
