//! The Python module `fuzzylight._native`: CityFlow's `cityflow.Engine` over sim-world's
//! [`World`], so that `import fuzzylight as cityflow` is all a CityFlow script changes.
//!
//! Only conversion lives here: the semantics (orders, quirks, RNG draws) are
//! `fuzzylight_sim_world::api`'s. Where CityFlow prints a warning to stderr and goes on, so
//! does this module; where CityFlow throws (`std::runtime_error`, a `RuntimeError` in Python)
//! this raises the same; where CityFlow would crash or read past an array (an unknown
//! intersection, road or phase), this raises `ValueError` naming what is wrong. A file that
//! cannot be loaded raises [`LoadError`] (a `RuntimeError`) naming the file and the JSON path.

use std::fs::File;
use std::io::LineWriter;
use std::path::{Path, PathBuf};

use fuzzylight_sim_world::World;
use fuzzylight_sim_world::api::{ApiError, Snapshot};
use fuzzylight_sim_world::config::CityFlowConfig;
use fuzzylight_sim_world::snapshot_file;
use pyo3::create_exception;
use pyo3::exceptions::{PyOSError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyString};

create_exception!(
    fuzzylight,
    LoadError,
    PyRuntimeError,
    "A CityFlow config, roadnet, flow or archive file could not be loaded; the message names \
     the file and the place in it (a JSON path)."
);

fn api_err(e: ApiError) -> PyErr {
    match e {
        ApiError::NoVehicle(_) => PyRuntimeError::new_err(e.to_string()),
        _ => PyValueError::new_err(e.to_string()),
    }
}

fn os_err(path: &Path, what: &str, e: std::io::Error) -> PyErr {
    PyOSError::new_err(format!("{what} {}: {e}", path.display()))
}

/// CityFlow's engine (`cityflow.Engine`), run by sim-world.
#[pyclass(unsendable, module = "fuzzylight")]
struct Engine {
    world: World,
    /// The state as loaded, for `reset`.
    initial: Snapshot,
    config: CityFlowConfig,
    /// Lane indices in id order, and their ids as Python strings (interned once).
    lanes: Vec<u32>,
    lane_keys: Vec<Py<PyString>>,
}

/// A saved engine state (`cityflow.Archive`): `Engine.snapshot()` or `Archive(engine)`;
/// `Engine.load(archive)` continues from it, `dump(path)` writes it to a file that
/// `Engine.load_from_file(path)` reads.
#[pyclass(unsendable, module = "fuzzylight")]
struct Archive {
    snapshot: Snapshot,
}

#[pymethods]
impl Archive {
    #[new]
    fn new(engine: PyRef<'_, Engine>) -> Self {
        Archive {
            snapshot: engine.world.snapshot(),
        }
    }

    /// Writes the state to `path`.
    fn dump(&self, path: PathBuf) -> PyResult<()> {
        let bytes = snapshot_file::encode(&self.snapshot);
        std::fs::write(&path, bytes).map_err(|e| os_err(&path, "cannot write the archive", e))
    }
}

impl Engine {
    fn replay_in_config(&self) -> bool {
        self.config.replay.is_some()
    }

    fn open_lines(path: &Path) -> PyResult<Box<dyn std::io::Write + Send>> {
        let f = File::create(path).map_err(|e| os_err(path, "cannot create the replay file", e))?;
        Ok(Box::new(LineWriter::new(f)))
    }

    fn lane_dict<'py, T: IntoPyObject<'py>>(
        &self,
        py: Python<'py>,
        value: impl Fn(u32) -> T,
    ) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        for (key, &lane) in self.lane_keys.iter().zip(&self.lanes) {
            d.set_item(key.bind(py), value(lane))?;
        }
        Ok(d)
    }
}

#[pymethods]
impl Engine {
    /// `Engine(config_file, thread_num=1)`: loads a CityFlow config (`interval`, `seed`,
    /// `dir`, `roadnetFile`, `flowFile`, `rlTrafficLight`, `laneChange`, `saveReplay`,
    /// `roadnetLogFile`, `replayLogFile`; paths are `dir` + name, relative to the current
    /// directory, as in CityFlow). `thread_num` threads compute the vehicles' actions; the
    /// results are the same for any count (CityFlow's differ only in tie orders).
    #[new]
    #[pyo3(signature = (config_file, thread_num = 1))]
    fn new(py: Python<'_>, config_file: PathBuf, thread_num: i64) -> PyResult<Self> {
        if thread_num < 1 {
            return Err(PyValueError::new_err(format!(
                "thread_num must be at least 1, got {thread_num}"
            )));
        }
        let config = CityFlowConfig::from_file(&config_file)
            .map_err(|e| LoadError::new_err(e.to_string()))?;
        let opts = config
            .world_options()
            .map_err(|e| LoadError::new_err(e.to_string()))?;
        let mut world = World::from_files(
            Path::new(&config.roadnet_path),
            Path::new(&config.flow_path),
            opts,
        )
        .map_err(|e| LoadError::new_err(e.to_string()))?;
        world.cityflow_signals();
        let threads = usize::try_from(thread_num).unwrap_or(usize::MAX);
        world.set_threads(threads).map_err(PyValueError::new_err)?;
        let initial = world.snapshot();
        if let Some((roadnet_log, replay_log)) = &config.replay {
            let (roadnet_log, replay_log) = (Path::new(roadnet_log), Path::new(replay_log));
            let mut f = File::create(roadnet_log)
                .map_err(|e| os_err(roadnet_log, "cannot create the roadnet log", e))?;
            let lines = Self::open_lines(replay_log)?;
            world
                .start_replay(&mut f, lines)
                .map_err(|e| os_err(roadnet_log, "cannot write the roadnet log", e))?;
        }
        let lanes = world.lanes_by_id();
        let lane_keys = lanes
            .iter()
            .map(|&l| PyString::intern(py, world.lane_id(l)).unbind())
            .collect();
        Ok(Engine {
            world,
            initial,
            config,
            lanes,
            lane_keys,
        })
    }

    /// `next_step()`: one step of `interval` seconds.
    fn next_step(&mut self) {
        self.world.step();
    }

    /// `get_current_time()`: steps × interval.
    fn get_current_time(&self) -> f64 {
        self.world.time()
    }

    /// `get_vehicle_count()`: vehicles on the network (lane-change shadows included).
    fn get_vehicle_count(&self) -> usize {
        self.world.vehicle_count()
    }

    /// `get_vehicles(include_waiting=False)`: vehicle ids in priority order.
    #[pyo3(signature = (include_waiting = false))]
    fn get_vehicles(&self, include_waiting: bool) -> Vec<String> {
        self.world.vehicle_ids(include_waiting)
    }

    /// `get_lane_vehicle_count()`: lane id → vehicles on the lane.
    fn get_lane_vehicle_count<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        self.lane_dict(py, |l| self.world.lane_vehicle_count(l))
    }

    /// `get_lane_waiting_vehicle_count()`: lane id → vehicles on it slower than 0.1 m/s.
    fn get_lane_waiting_vehicle_count<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        self.lane_dict(py, |l| self.world.lane_waiting_count(l))
    }

    /// `get_lane_vehicles()`: lane id → vehicle ids on the lane, front first.
    fn get_lane_vehicles<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        for (key, &lane) in self.lane_keys.iter().zip(&self.lanes) {
            let ids = PyList::new(py, self.world.lane_vehicle_ids(lane))?;
            d.set_item(key.bind(py), ids)?;
        }
        Ok(d)
    }

    /// `get_vehicle_speed()`: vehicle id → speed, over running vehicles.
    fn get_vehicle_speed<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        for (id, v) in self.world.vehicle_speeds() {
            d.set_item(id, v)?;
        }
        Ok(d)
    }

    /// `get_vehicle_distance()`: vehicle id → distance on its lane or lane link.
    fn get_vehicle_distance<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        for (id, x) in self.world.vehicle_distances() {
            d.set_item(id, x)?;
        }
        Ok(d)
    }

    /// `get_vehicle_info(vehicle_id)`: CityFlow's string dict (`running`; when running also
    /// `distance`, `speed`, `drivable`, `road`, `intersection`, `route`).
    fn get_vehicle_info<'py>(
        &self,
        py: Python<'py>,
        vehicle_id: &str,
    ) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        for (k, v) in self.world.vehicle_info(vehicle_id).map_err(api_err)? {
            d.set_item(k, v)?;
        }
        Ok(d)
    }

    /// `get_leader(vehicle_id)`: the id of the vehicle ahead, `""` if none.
    fn get_leader(&self, vehicle_id: &str) -> PyResult<String> {
        self.world.leader(vehicle_id).map_err(api_err)
    }

    /// `get_average_travel_time()`: CityFlow's ATT (unfinished vehicles at their age).
    fn get_average_travel_time(&self) -> f64 {
        self.world.average_travel_time()
    }

    /// `set_tl_phase(intersection_id, phase_id)`: the phase shown from the next step on
    /// (with `rlTrafficLight` false CityFlow prints a warning and ignores it; so does this).
    fn set_tl_phase(&mut self, intersection_id: &str, phase_id: i64) -> PyResult<()> {
        if let Some(w) = self
            .world
            .set_tl_phase(intersection_id, phase_id)
            .map_err(api_err)?
        {
            eprintln!("{}", w.message());
        }
        Ok(())
    }

    /// `set_vehicle_speed(vehicle_id, speed)`: the vehicle's speed in its next step (capped
    /// by what car following allows behind a leader, and by its acceleration limits).
    fn set_vehicle_speed(&mut self, vehicle_id: &str, speed: f64) -> PyResult<()> {
        if !speed.is_finite() {
            return Err(PyValueError::new_err(format!(
                "speed must be finite, got {speed}"
            )));
        }
        self.world
            .set_vehicle_speed(vehicle_id, speed)
            .map_err(api_err)
    }

    /// `set_vehicle_route(vehicle_id, route)`: true if the vehicle now drives from its
    /// current road through the anchor roads `route`.
    fn set_vehicle_route(&mut self, vehicle_id: &str, route: Vec<String>) -> bool {
        self.world.set_vehicle_route(vehicle_id, &route)
    }

    /// `push_vehicle(info, roads)`: a new vehicle `manually_pushed_<k>` (CityFlow's
    /// `VehicleInfo` keys in `info`, defaults for the rest) on the route through `roads`;
    /// returns its id (CityFlow returns None).
    fn push_vehicle(&mut self, info: Bound<'_, PyDict>, roads: Vec<String>) -> PyResult<String> {
        let mut pairs = Vec::with_capacity(info.len());
        for (k, v) in info.iter() {
            let k: String = k.extract()?;
            let v: f64 = v.extract().map_err(|_| {
                PyValueError::new_err(format!("push_vehicle: {k} must be a number"))
            })?;
            pairs.push((k, v));
        }
        self.world.push_vehicle(&pairs, &roads).map_err(api_err)
    }

    /// `set_replay_file(replay_file)`: the replay lines go to `dir` + `replay_file` from
    /// now on (only with `saveReplay` true in the config, as in CityFlow).
    fn set_replay_file(&mut self, replay_file: &str) -> PyResult<()> {
        if !self.replay_in_config() {
            eprintln!("saveReplay is not set to true in config file!");
            return Ok(());
        }
        let path = PathBuf::from(format!("{}{replay_file}", self.config.dir));
        let lines = Self::open_lines(&path)?;
        self.world
            .redirect_replay(lines)
            .map_err(|e| os_err(&path, "the previous replay file failed before", e))
    }

    /// `set_save_replay(open)`: pauses or resumes the replay lines (only with `saveReplay`
    /// true in the config, as in CityFlow).
    fn set_save_replay(&mut self, open: bool) {
        if !self.replay_in_config() {
            eprintln!("saveReplay is not set to true in config file!");
            return;
        }
        self.world.set_replay_lines(open);
    }

    /// `set_random_seed(seed)`: reseeds the random stream (route lanes, priorities).
    fn set_random_seed(&mut self, seed: i64) {
        // `std::mt19937::seed(int)`: the value modulo 2^32
        self.world.set_random_seed(seed as u32);
    }

    /// `reset(seed=False)`: back to time 0 with the loaded flows and signals; the random
    /// stream goes on unless `seed` is true (then it restarts from the config's seed).
    #[pyo3(signature = (seed = false))]
    fn reset(&mut self, seed: bool) {
        self.world.reset_to(&self.initial, seed);
    }

    /// `snapshot()`: the whole state, as an [`Archive`].
    fn snapshot(&self) -> Archive {
        Archive {
            snapshot: self.world.snapshot(),
        }
    }

    /// `load(archive)`: continues from the archive's state.
    fn load(&mut self, archive: PyRef<'_, Archive>) {
        self.world.load(&archive.snapshot);
    }

    /// `load_from_file(path)`: continues from an archive `Archive.dump` wrote (of an engine
    /// on the same roadnet and flows).
    fn load_from_file(&mut self, path: PathBuf) -> PyResult<()> {
        let snapshot = snapshot_file::read(&path, &self.initial)
            .map_err(|e| LoadError::new_err(e.to_string()))?;
        self.world.load(&snapshot);
        Ok(())
    }

    /// (fuzzylight) The signalised intersections a controller can take, in file order: per
    /// intersection a dict with `id`, `entering` and `exiting` (lane ids), `downstream` (per
    /// entering lane, indices into `exiting` of the lanes its movements lead to),
    /// `phase_lanes` (per roadnet phase, indices into `entering` of the lanes it serves),
    /// `greens` (the green phases, in cycle order) and `clearance` (per green, the
    /// `[phase, steps]` shown when leaving it).
    fn signals<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        let cfg = self.world.signal_config();
        let out = PyList::empty(py);
        for l in self.world.signals() {
            let d = PyDict::new(py);
            d.set_item("id", &l.id)?;
            let ids = |v: &[fuzzylight_sim_world::junction::LaneInfo]| {
                v.iter().map(|x| x.lane_id.clone()).collect::<Vec<_>>()
            };
            d.set_item("entering", ids(&l.entering))?;
            d.set_item("exiting", ids(&l.exiting))?;
            d.set_item("downstream", &l.downstream)?;
            d.set_item("phase_lanes", &l.phase_lanes)?;
            d.set_item("greens", l.plan.greens())?;
            let clearance = PyDict::new(py);
            for &g in l.plan.greens() {
                clearance.set_item(g, l.plan.clearance_stages(g, cfg))?;
            }
            d.set_item("clearance", clearance)?;
            out.append(d)?;
        }
        Ok(out)
    }

    /// (fuzzylight) The run's metrics as the CLI reports them: `log_att` (the benchmark's
    /// per-lane travel time, CITYFLOW_MODEL.md §1.13), `engine_att`, `throughput`,
    /// `vehicles`, `state_hash`, …
    fn metrics<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let m = self.world.metrics();
        let d = PyDict::new(py);
        d.set_item("log_att", m.log_att)?;
        d.set_item("engine_att", m.engine_att)?;
        d.set_item("throughput", m.throughput)?;
        d.set_item("vehicles", m.vehicles)?;
        d.set_item("stops_per_vehicle", m.stops_per_vehicle)?;
        d.set_item("mean_queue", m.mean_queue)?;
        d.set_item("clearance_violations", m.clearance_violations)?;
        d.set_item("sim_steps", m.sim_steps)?;
        d.set_item("vehicles_left", m.vehicles_left)?;
        d.set_item("state_hash", m.state_hash.to_string())?;
        Ok(d)
    }

    /// The state hash the `fuzzylight` CLI reports (16 hex digits).
    fn state_hash(&self) -> String {
        self.world.state_hash().to_string()
    }
}

/// The module `fuzzylight._native` (re-exported by the package `fuzzylight`).
#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Engine>()?;
    m.add_class::<Archive>()?;
    m.add("LoadError", m.py().get_type::<LoadError>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
