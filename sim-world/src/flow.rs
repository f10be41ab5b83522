//! Flows: the flow-file schema, validation, and the per-step vehicle generation of CityFlow's `Flow::nextStep`.

use serde::{Deserialize, Serialize, Serializer};

use crate::error::{LoadError, LoadErrorKind, parse_json};
use crate::roadnet::RoadNet;
use crate::route;
use crate::vehicle::VehicleParams;

/// A flow's `vehicle` object, as the flow files write it.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(rename_all = "camelCase")]
pub(crate) struct VehicleJson {
    pub length: f64,
    pub width: f64,
    pub max_pos_acc: f64,
    pub max_neg_acc: f64,
    pub usual_pos_acc: f64,
    pub usual_neg_acc: f64,
    pub min_gap: f64,
    pub max_speed: f64,
    /// The benchmark files write a whole number here (`"headwayTime":2`).
    #[serde(serialize_with = "whole_if_integral")]
    pub headway_time: f64,
}

impl VehicleJson {
    /// The vehicle of every benchmark flow file.
    pub(crate) const BENCHMARK: VehicleJson = VehicleJson {
        length: 5.0,
        width: 2.0,
        max_pos_acc: 2.0,
        max_neg_acc: 4.5,
        usual_pos_acc: 2.0,
        usual_neg_acc: 4.5,
        min_gap: 2.5,
        max_speed: 11.111,
        headway_time: 2.0,
    };

    /// The engine's parameters (CityFlow's fixed yield distance and turn speed).
    pub(crate) fn params(&self) -> VehicleParams {
        VehicleParams {
            len: self.length,
            width: self.width,
            max_pos_acc: self.max_pos_acc,
            max_neg_acc: self.max_neg_acc,
            usual_pos_acc: self.usual_pos_acc,
            usual_neg_acc: self.usual_neg_acc,
            min_gap: self.min_gap,
            max_speed: self.max_speed,
            headway_time: self.headway_time,
            yield_distance: 5.0,
            turn_speed: 8.3333,
        }
    }
}

fn whole_if_integral<S: Serializer>(x: &f64, s: S) -> Result<S::Ok, S::Error> {
    if x.fract() == 0.0 && x.abs() < 1e15 {
        s.serialize_i64(*x as i64)
    } else {
        s.serialize_f64(*x)
    }
}

#[derive(Deserialize)]
#[serde(rename_all = "camelCase")]
struct FlowJson {
    vehicle: VehicleJson,
    route: Vec<String>,
    interval: f64,
    #[serde(default)]
    start_time: Option<serde_json::Value>,
    #[serde(default)]
    end_time: Option<serde_json::Value>,
}

/// CityFlow reads `startTime`/`endTime` as `int`: anything else (even `5.0`) means the default.
fn int_or(v: &Option<serde_json::Value>, default: i32) -> i32 {
    v.as_ref()
        .and_then(serde_json::Value::as_i64)
        .and_then(|x| i32::try_from(x).ok())
        .unwrap_or(default)
}

/// One flow and its generator state.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Flow {
    /// Vehicle template.
    pub params: VehicleParams,
    /// The expanded route (roads), or `None` when it cannot be driven (Dijkstra failed, a
    /// single road, or no first lane reaches the second road).
    pub route: Option<Vec<u32>>,
    /// Seconds between vehicles.
    pub interval: f64,
    /// First generation time (int).
    pub start_time: i32,
    /// Last generation time, −1 for none.
    pub end_time: i32,
    /// CityFlow's `nowTime`.
    pub now_time: f64,
    /// Vehicles generated so far (the next `k`).
    pub count: u32,
    /// False once a vehicle of it was dropped for an invalid route.
    pub valid: bool,
    /// Drivable paths already computed for this flow: (first lane, offset, length, complete).
    pub paths: Vec<(u32, u32, u32, bool)>,
    /// The first anchor road (where new vehicles queue for route planning).
    pub first_road: u32,
}

/// Parses and validates a flow file against `net`.
pub fn parse_flows(text: &str, file: &str, net: &RoadNet) -> Result<Vec<Flow>, LoadError> {
    let json: Vec<FlowJson> = parse_json(text, file)?;
    if json.is_empty() {
        return Err(LoadError::new(file, "", LoadErrorKind::EmptyFlows));
    }
    let mut flows = Vec::with_capacity(json.len());
    for (i, f) in json.iter().enumerate() {
        let err = |place: String, kind| LoadError::new(file, place, kind);
        if f.route.is_empty() {
            return Err(err(
                format!("[{i}].route"),
                LoadErrorKind::Invalid("a route needs at least one road".into()),
            ));
        }
        let mut anchors = Vec::with_capacity(f.route.len());
        for (k, r) in f.route.iter().enumerate() {
            anchors.push(net.road_by_id(r).ok_or_else(|| {
                err(
                    format!("[{i}].route[{k}]"),
                    LoadErrorKind::UnknownRoad(r.clone()),
                )
            })?);
        }
        let v = &f.vehicle;
        for (name, value) in [
            ("maxNegAcc", v.max_neg_acc),
            ("usualNegAcc", v.usual_neg_acc),
            ("usualPosAcc", v.usual_pos_acc),
            ("maxSpeed", v.max_speed),
        ] {
            if !crate::geometry::positive(value) {
                return Err(err(
                    format!("[{i}].vehicle.{name}"),
                    LoadErrorKind::Invalid(format!("{name} must be positive, got {value}")),
                ));
            }
        }
        for (name, value) in [
            ("length", v.length),
            ("maxPosAcc", v.max_pos_acc),
            ("minGap", v.min_gap),
            ("headwayTime", v.headway_time),
        ] {
            if !value.is_finite() || value < 0.0 {
                return Err(err(
                    format!("[{i}].vehicle.{name}"),
                    LoadErrorKind::Invalid(format!("{name} must be non-negative, got {value}")),
                ));
            }
        }
        let start_time = int_or(&f.start_time, 0);
        let end_time = int_or(&f.end_time, -1);
        if !crate::geometry::positive(f.interval) || (f.interval < 1.0 && start_time != end_time) {
            return Err(err(
                format!("[{i}].interval"),
                LoadErrorKind::Invalid(format!(
                    "interval must be ≥ 1 unless startTime = endTime, got {}",
                    f.interval
                )),
            ));
        }
        let route = route::expand(net, &anchors).filter(|r| {
            r.len() >= 2
                && net.roads[r[0] as usize]
                    .lanes()
                    .any(|l| net.lane_reaches(l, r[1]))
        });
        flows.push(Flow {
            params: v.params(),
            route,
            interval: f.interval,
            start_time,
            end_time,
            now_time: f.interval,
            count: 0,
            valid: true,
            paths: Vec::new(),
            first_road: anchors[0],
        });
    }
    Ok(flows)
}
