//! Plane geometry of the static map: points, polylines, lane offsets, lane-link curves and cross points.
//!
//! Every formula follows CityFlow's `roadnet.cpp`/`utility.cpp` operation by operation, so that
//! lengths and cross distances agree with the reference loader to the last bits that matter.

/// A point or vector in the plane (metres).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Point {
    /// x coordinate.
    pub x: f64,
    /// y coordinate.
    pub y: f64,
}

/// CityFlow's `Point::eps`.
const EPS: f64 = 1e-8;

impl Point {
    /// A point from its coordinates.
    pub const fn new(x: f64, y: f64) -> Self {
        Point { x, y }
    }
    /// Euclidean length.
    pub fn len(self) -> f64 {
        (self.x * self.x + self.y * self.y).sqrt()
    }
    /// The vector divided by its length.
    pub fn unit(self) -> Point {
        let l = self.len();
        Point::new(self.x / l, self.y / l)
    }
    /// The left normal `(-y, x)`.
    pub fn normal(self) -> Point {
        Point::new(-self.y, self.x)
    }
    /// `self * k`.
    pub fn scale(self, k: f64) -> Point {
        Point::new(self.x * k, self.y * k)
    }
}

impl std::ops::Add for Point {
    type Output = Point;
    fn add(self, o: Point) -> Point {
        Point::new(self.x + o.x, self.y + o.y)
    }
}

impl std::ops::Sub for Point {
    type Output = Point;
    fn sub(self, o: Point) -> Point {
        Point::new(self.x - o.x, self.y - o.y)
    }
}

impl std::ops::Neg for Point {
    type Output = Point;
    fn neg(self) -> Point {
        Point::new(-self.x, -self.y)
    }
}

/// z component of the cross product.
pub fn cross(a: Point, b: Point) -> f64 {
    a.x * b.y - a.y * b.x
}

/// Dot product.
pub fn dot(a: Point, b: Point) -> f64 {
    a.x * b.x + a.y * b.y
}

/// CityFlow's `Point::sign`: 0 within 1e-8 of zero.
pub fn sign(x: f64) -> i32 {
    i32::from(x + EPS > 0.0) - i32::from(x < EPS)
}

/// Length of a polyline.
pub fn polyline_length(points: &[Point]) -> f64 {
    let mut length = 0.0;
    for w in points.windows(2) {
        length += (w[1] - w[0]).len();
    }
    length
}

/// The point at distance `dis` along a polyline (clamped to its ends).
pub fn point_at(points: &[Point], dis: f64) -> Point {
    let total = polyline_length(points);
    let mut dis = min2(max2(dis, 0.0), total);
    if dis <= 0.0 {
        return points[0];
    }
    for i in 1..points.len() {
        let len = (points[i - 1] - points[i]).len();
        if dis > len {
            dis -= len;
        } else {
            return points[i - 1] + (points[i] - points[i - 1]).scale(dis / len);
        }
    }
    points[points.len() - 1]
}

/// The unit direction of the segment at distance `dis` along a polyline.
pub fn direction_at(points: &[Point], dis: f64) -> Point {
    let mut remain = dis;
    for i in 0..points.len() - 1 {
        let len = (points[i + 1] - points[i]).len();
        if remain < len {
            return (points[i + 1] - points[i]).unit();
        }
        remain -= len;
    }
    (points[points.len() - 1] - points[points.len() - 2]).unit()
}

/// Finite and > 0.
pub fn positive(x: f64) -> bool {
    x.is_finite() && x > 0.0
}

/// CityFlow's `min2double`.
#[inline]
pub fn min2(x: f64, y: f64) -> f64 {
    if x < y { x } else { y }
}

/// CityFlow's `max2double`.
#[inline]
pub fn max2(x: f64, y: f64) -> f64 {
    if x > y { x } else { y }
}

/// The centre lines of a road's lanes (`Road::initLanesPoints`).
///
/// `trim_start`/`trim_end` are the widths of the end intersections that are not virtual
/// (0 for virtual ones). Lane i is offset to the right by the sum of the widths of the lanes
/// inside it plus half its own width.
pub fn lane_polylines(
    road_points: &[Point],
    widths: &[f64],
    trim_start: f64,
    trim_end: f64,
) -> Vec<Vec<Point>> {
    let mut pts = road_points.to_vec();
    let n = pts.len();
    if trim_start != 0.0 {
        let (p1, p2) = (pts[0], pts[1]);
        pts[0] = p1 + (p2 - p1).unit().scale(trim_start);
    }
    if trim_end != 0.0 {
        let (p1, p2) = (pts[n - 2], pts[n - 1]);
        pts[n - 1] = p2 - (p2 - p1).unit().scale(trim_end);
    }
    let mut out = Vec::with_capacity(widths.len());
    let mut dsum = 0.0;
    for &w in widths {
        let dmin = dsum;
        let dmax = dsum + w;
        let off = (dmin + dmax) / 2.0;
        let mut lane = Vec::with_capacity(n);
        for j in 0..n {
            let u = if j == 0 {
                (pts[1] - pts[0]).unit()
            } else if j + 1 == n {
                (pts[j] - pts[j - 1]).unit()
            } else {
                let u1 = (pts[j + 1] - pts[j]).unit();
                let u2 = (pts[j] - pts[j - 1]).unit();
                (u1 + u2).unit()
            };
            let v = -u.normal();
            lane.push(pts[j] + v.scale(off));
        }
        out.push(lane);
        dsum += w;
    }
    out
}

fn lerp(p1: Point, p2: Point, a: f64) -> Point {
    Point::new((p2.x - p1.x) * a + p1.x, (p2.y - p1.y) * a + p1.y)
}

/// The generated curve of a lane link that has no `points` in the JSON.
///
/// `start_lane`/`end_lane` are the lane polylines as CityFlow sees them at that moment of
/// loading: **not yet trimmed** (its first `initLanesPoints` pass runs before the intersection
/// widths are read). `width` is the intersection's width. Includes the sign quirk of the second
/// control point when the chord is short.
pub fn bezier_link(start_lane: &[Point], end_lane: &[Point], width: f64) -> Vec<Point> {
    let start_len = polyline_length(start_lane);
    let start = point_at(start_lane, start_len - width);
    let end = point_at(end_lane, 0.0 + width);
    let len = Point::new(end.x - start.x, end.y - start.y).len();
    let sd = direction_at(start_lane, start_len - width);
    let ed = direction_at(end_lane, 0.0 + width);
    let min_gap = 5.0;
    let mut g1 = Point::new(sd.x * len * 0.5, sd.y * len * 0.5);
    let mut g2 = Point::new(-ed.x * len * 0.5, -ed.y * len * 0.5);
    if g1.x * g1.x + g1.y * g1.y < 25.0 && width >= 5.0 {
        g1 = Point::new(min_gap * sd.x, min_gap * sd.y);
    }
    if g2.x * g2.x + g2.y * g2.y < 25.0 && width >= 5.0 {
        g2 = Point::new(min_gap * ed.x, min_gap * ed.y);
    }
    let mid1 = Point::new(start.x + g1.x, start.y + g1.y);
    let mid2 = Point::new(end.x + g2.x, end.y + g2.y);
    let n = 10;
    (0..=n)
        .map(|i| {
            let t = i as f64 / n as f64;
            let p1 = lerp(start, mid1, t);
            let p2 = lerp(mid1, mid2, t);
            let p3 = lerp(mid2, end, t);
            let p4 = lerp(p1, p2, t);
            let p5 = lerp(p2, p3, t);
            lerp(p4, p5, t)
        })
        .collect()
}

fn on_segment(a: Point, b: Point, p: Point) -> bool {
    let v1 = cross(b - a, p - a);
    let v2 = dot(p - a, p - b);
    sign(v1) == 0 && sign(v2) <= 0
}

/// The first cross point of two lane-link polylines (`Intersection::initCrosses`), as the
/// distances along `a` and along `b`.
///
/// Quirk kept: a segment of `b` parallel to the current segment of `a` is skipped *without*
/// adding its length to the distance along `b`.
pub fn first_cross(va: &[Point], vb: &[Point]) -> Option<(f64, f64)> {
    let mut disa = 0.0;
    for ia in 0..va.len().saturating_sub(1) {
        let mut disb = 0.0;
        for ib in 0..vb.len().saturating_sub(1) {
            let (a1, a2) = (va[ia], va[ia + 1]);
            let (b1, b2) = (vb[ib], vb[ib + 1]);
            if sign(cross(a2 - a1, b2 - b1)) == 0 {
                continue;
            }
            let u = a2 - a1;
            let v = b2 - b1;
            let p = a1 + u.scale(cross(b1 - a1, v) / cross(u, v));
            if on_segment(a1, a2, p) && on_segment(b1, b2, p) {
                return Some((disa + (p - a1).len(), disb + (p - b1).len()));
            }
            disb += (vb[ib + 1] - vb[ib]).len();
        }
        disa += (va[ia + 1] - va[ia]).len();
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn straight_road_lanes_are_offset_and_trimmed() {
        let road = [Point::new(0.0, 0.0), Point::new(400.0, 0.0)];
        let lanes = lane_polylines(&road, &[4.0, 4.0, 4.0], 0.0, 15.0);
        assert_eq!(lanes[0][0], Point::new(0.0, -2.0));
        assert_eq!(lanes[2][1], Point::new(385.0, -10.0));
        assert_eq!(polyline_length(&lanes[1]), 385.0);
    }

    #[test]
    fn crossing_segments_meet_once() {
        let a = [Point::new(0.0, 0.0), Point::new(10.0, 0.0)];
        let b = [Point::new(5.0, -5.0), Point::new(5.0, 5.0)];
        let (da, db) = first_cross(&a, &b).unwrap();
        assert!((da - 5.0).abs() < 1e-12 && (db - 5.0).abs() < 1e-12);
        let c = [Point::new(0.0, 1.0), Point::new(10.0, 1.0)];
        assert!(first_cross(&a, &c).is_none());
    }

    #[test]
    fn bezier_has_eleven_points_from_lane_end_to_lane_start() {
        let s = [Point::new(0.0, 0.0), Point::new(100.0, 0.0)];
        let e = [Point::new(100.0, 0.0), Point::new(100.0, 100.0)];
        let pts = bezier_link(&s, &e, 15.0);
        assert_eq!(pts.len(), 11);
        assert_eq!(pts[0], Point::new(85.0, 0.0));
        assert!((pts[10].x - 100.0).abs() < 1e-12 && (pts[10].y - 15.0).abs() < 1e-12);
    }
}
