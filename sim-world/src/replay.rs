//! CityFlow's replay output (`saveReplay: true`): the roadnet log its web viewer draws
//! (`roadnetLogFile`) and one line per step of vehicles and signal lights (`replayLogFile`),
//! in the formats CityFlow's engine writes them (`RoadNet::convertToJson`, `Engine::updateLog`).
//! IO-free: this module formats text; the caller owns the files.
//!
//! - **Roadnet log**: `{"static": {"nodes": [...], "edges": [...]}}`. A node is an
//!   intersection: `id`, `point` `[x, y]`, `virtual`, `width` (not for virtual ones) and
//!   `outline` (the flattened convex hull of its centre, its roads' mouths and a few metres of
//!   each road, as CityFlow computes it). An edge is a road: `id`, `from`, `to`, `points`
//!   (`[[x, y], ...]`), `nLane`, `laneWidths`.
//! - **Replay line** (after each step): every running vehicle in CityFlow's pool order (by
//!   priority), `x y angle id laneChange length width,`; then `;`; then every road that does
//!   not end at a virtual intersection, `id` and per lane ` g` (all its lane links green),
//!   ` r`, or ` i` when the intersection has at most one phase, followed by `,`.
//!   Numbers are written as CityFlow's `double2string` (milo's dtoa) writes them: the shortest
//!   digits that read back to the same double, `3.0` for integers, exponents past 21 digits or
//!   below 1e-6.

use std::fmt::Write as _;

use crate::geometry::{Point, cross, direction_at, point_at};
use crate::roadnet::RoadNet;

/// `double2string`: milo's dtoa format on the shortest round-trip digits.
pub fn double2string(x: f64) -> String {
    let mut out = String::new();
    write_double(&mut out, x);
    out
}

fn write_double(out: &mut String, x: f64) {
    if x == 0.0 {
        out.push_str("0.0");
        return;
    }
    if !x.is_finite() {
        // dtoa_milo does not handle these; keep the line readable.
        let _ = write!(out, "{x}");
        return;
    }
    if x < 0.0 {
        out.push('-');
    }
    // Rust's `{:e}` gives the shortest round-trip digits: `d.ddddde±k`.
    let e = format!("{:e}", x.abs());
    let (mantissa, exp) = e.split_once('e').unwrap_or((&e, "0"));
    let digits: String = mantissa.chars().filter(char::is_ascii_digit).collect();
    let exp: i32 = exp.parse().unwrap_or(0);
    let length = digits.len() as i32;
    // value = 0.digits × 10^kk, as milo's Prettify counts.
    let kk = exp + 1;
    if length <= kk && kk <= 21 {
        out.push_str(&digits);
        out.extend(std::iter::repeat_n('0', (kk - length) as usize));
        out.push_str(".0");
    } else if 0 < kk && kk <= 21 {
        out.push_str(&digits[..kk as usize]);
        out.push('.');
        out.push_str(&digits[kk as usize..]);
    } else if -6 < kk && kk <= 0 {
        out.push_str("0.");
        out.extend(std::iter::repeat_n('0', (-kk) as usize));
        out.push_str(&digits);
    } else {
        out.push_str(&digits[..1]);
        if length > 1 {
            out.push('.');
            out.push_str(&digits[1..]);
        }
        let _ = write!(out, "e{}", kk - 1);
    }
}

/// `Intersection::getOutline`: the convex hull (Graham scan, as CityFlow runs it) of the
/// intersection's centre and, for each of its roads, the two corners of the road's mouth and,
/// when the road is long enough, two points a few metres further along it.
fn outline(net: &RoadNet, i: usize) -> Vec<Point> {
    let it = &net.intersections[i];
    let mut points = vec![it.point];
    for &r in &it.roads {
        let road = &net.roads[r as usize];
        let start = net.intersections[road.start as usize].point;
        let end = net.intersections[road.end as usize].point;
        let mut direct = (end - start).unit();
        let normal = direct.normal();
        if road.start as usize == i {
            direct = -direct;
        }
        let lanes = road.lanes();
        let road_width: f64 = lanes.clone().map(|l| net.lanes[l as usize].width).sum();
        let n = road.n_lanes.max(1) as f64;
        let average_length: f64 = lanes.map(|l| net.lanes[l as usize].length).sum::<f64>() / n;
        let delta = crate::geometry::max2(0.5 * crate::geometry::min2(it.width, road_width), 5.0);
        let a = it.point - direct.scale(it.width);
        let b = a - normal.scale(road_width);
        points.push(a);
        points.push(b);
        if delta < average_length {
            points.push(a - direct.scale(delta));
            points.push(b - direct.scale(delta));
        }
    }
    // The lowest y (the first of equals), then the others by angle around it.
    let mut lowest = 0;
    for (k, p) in points.iter().enumerate() {
        if p.y < points[lowest].y {
            lowest = k;
        }
    }
    let p0 = points.remove(lowest);
    let angle = |p: &Point| {
        let d = *p - p0;
        d.y.atan2(d.x)
    };
    crate::cxx::sort(&mut points, &|a: &Point, b: &Point| angle(a) < angle(b));
    // CityFlow's scan: a point equal to the only one on the stack is skipped; otherwise the
    // stack gives up every point that does not turn strictly left (collinear points and
    // repeats leave), the closing edge back to p0 unchecked.
    let mut stack = vec![p0];
    for &point in &points {
        let mut p2 = stack[stack.len() - 1];
        if stack.len() < 2 {
            if point.x != p2.x || point.y != p2.y {
                stack.push(point);
            }
            continue;
        }
        let mut p1 = stack[stack.len() - 2];
        while stack.len() > 1 && cross(point - p2, p2 - p1) >= 0.0 {
            p2 = p1;
            stack.pop();
            if stack.len() > 1 {
                p1 = stack[stack.len() - 2];
            }
        }
        stack.push(point);
    }
    stack
}

/// The roadnet log (`roadnetLogFile`) of `net`, as CityFlow writes it for its viewer.
pub fn roadnet_log(net: &RoadNet) -> String {
    let mut out = String::from(r#"{"static":{"nodes":["#);
    for (i, it) in net.intersections.iter().enumerate() {
        if i > 0 {
            out.push(',');
        }
        out.push_str(r#"{"id":"#);
        out.push_str(&serde_json::Value::String(it.id.clone()).to_string());
        out.push_str(r#","point":["#);
        write_double(&mut out, it.point.x);
        out.push(',');
        write_double(&mut out, it.point.y);
        let _ = write!(out, r#"],"virtual":{}"#, it.is_virtual);
        if !it.is_virtual {
            out.push_str(r#","width":"#);
            write_double(&mut out, it.width);
        }
        out.push_str(r#","outline":["#);
        for (k, p) in outline(net, i).iter().enumerate() {
            if k > 0 {
                out.push(',');
            }
            write_double(&mut out, p.x);
            out.push(',');
            write_double(&mut out, p.y);
        }
        out.push_str("]}");
    }
    out.push_str(r#"],"edges":["#);
    for (r, road) in net.roads.iter().enumerate() {
        if r > 0 {
            out.push(',');
        }
        let id = |i: u32| serde_json::Value::String(net.intersections[i as usize].id.clone());
        let _ = write!(
            out,
            r#"{{"id":{},"from":{},"to":{},"points":["#,
            serde_json::Value::String(road.id.clone()),
            id(road.start),
            id(road.end)
        );
        for (k, p) in road.points.iter().enumerate() {
            if k > 0 {
                out.push(',');
            }
            out.push('[');
            write_double(&mut out, p.x);
            out.push(',');
            write_double(&mut out, p.y);
            out.push(']');
        }
        let _ = write!(out, r#"],"nLane":{},"laneWidths":["#, road.n_lanes);
        for (k, l) in road.lanes().enumerate() {
            if k > 0 {
                out.push(',');
            }
            write_double(&mut out, net.lanes[l as usize].width);
        }
        out.push_str("]}");
    }
    out.push_str("]}}");
    out
}

/// One running vehicle as the replay line shows it.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ReplayVehicle<'a> {
    /// The points of its drivable.
    pub points: &'a [Point],
    /// Distance along it.
    pub distance: f64,
    /// Its length and width.
    pub length: f64,
    pub width: f64,
    /// Its last lane change's direction (−1 inner, 1 outer, 0 none).
    pub lane_change: i32,
    /// While it moves sideways: the points of the lane it moves to and the fraction of the way
    /// there (`Vehicle::getPoint`).
    pub toward: Option<(&'a [Point], f64)>,
}

/// Appends one step's replay line (with its newline): `vehicles` are the running vehicles in
/// CityFlow's pool order with their ids; `green(link)` tells whether a lane link may go.
pub(crate) fn write_step<'a>(
    out: &mut String,
    net: &RoadNet,
    vehicles: impl Iterator<Item = (String, ReplayVehicle<'a>)>,
    phase_of: &dyn Fn(usize) -> usize,
) {
    for (id, v) in vehicles {
        let mut p = point_at(v.points, v.distance);
        if let Some((points, share)) = v.toward {
            let q = point_at(points, v.distance);
            p = Point {
                x: q.x * share + p.x * (1.0 - share),
                y: q.y * share + p.y * (1.0 - share),
            };
        }
        let d = direction_at(v.points, v.distance);
        write_double(out, p.x);
        out.push(' ');
        write_double(out, p.y);
        out.push(' ');
        write_double(out, d.y.atan2(d.x));
        out.push(' ');
        out.push_str(&id);
        out.push(' ');
        let _ = write!(out, "{}", v.lane_change);
        out.push(' ');
        write_double(out, v.length);
        out.push(' ');
        write_double(out, v.width);
        out.push(',');
    }
    out.push(';');
    for road in &net.roads {
        let end = &net.intersections[road.end as usize];
        if end.is_virtual {
            continue;
        }
        out.push_str(&road.id);
        let phase = end.phases.get(phase_of(road.end as usize));
        for l in road.lanes() {
            if end.phases.len() <= 1 {
                out.push_str(" i");
                continue;
            }
            let go = net.lanes[l as usize].links.iter().all(|&k| {
                let rl = &net.road_links[net.links[k as usize].road_link as usize];
                phase.is_some_and(|ph| ph.green.get(rl.index as usize) == Some(&true))
            });
            out.push_str(if go { " g" } else { " r" });
        }
        out.push(',');
    }
    out.push('\n');
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_are_written_as_milos_dtoa_writes_them() {
        for (x, s) in [
            (0.0, "0.0"),
            (3.0, "3.0"),
            (-400.0, "-400.0"),
            (11.111, "11.111"),
            (0.1, "0.1"),
            (1234.5678, "1234.5678"),
            (0.000_001_5, "0.0000015"),
            (1.5e-7, "1.5e-7"),
            (1e-7, "1e-7"),
            (1e20, "100000000000000000000.0"),
            (1e21, "1e21"),
            (1.25e22, "1.25e22"),
            (-std::f64::consts::FRAC_PI_2, "-1.5707963267948966"),
        ] {
            assert_eq!(double2string(x), s, "{x}");
            if x != 0.0 {
                assert_eq!(double2string(x).parse::<f64>().unwrap(), x);
            }
        }
    }
}
