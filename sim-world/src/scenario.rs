//! CityFlow-format scenario generator: grids identical in layout to the public benchmark grids,
//! heterogeneous networks (any lanes per direction, road lengths per block, three-way junctions,
//! 9-, 5- or 8-phase plans, several parts in one roadnet: [`NetSpec`]), the embedded City1 and
//! City2 ([`Embedded`]), plus Poisson flows.
//!
//! No IO happens here: [`generate_roadnet`] and [`generate_flows`] return compact JSON strings
//! (the CLI writes them). The roadnet reproduces the conventions of the benchmark files
//! `jinan_3_4/roadnet_3_4.json` and `hangzhou_4_4/roadnet_4_4.json` (checked by the tests:
//! same ids, points, links, phases; lane-link points within 1e-6).
//!
//! Terminology and conventions:
//! - **node** `(x, y)`: column `x ∈ 0..=cols+1` (grows east), row `y ∈ 0..=rows+1` (grows north).
//!   The four corners do not exist. `1..=cols × 1..=rows` are **signalised** intersections
//!   (`width: 15`, 12 road links, 9 phases); the other nodes are **virtual** boundary intersections
//!   (`width: 0`, `"virtual": true`, no road links, 9 phases with empty `availableRoadLinks`).
//! - **intersection id** `intersection_{x}_{y}` at point `((x-1)·ew_length, (y-1)·ns_length)`, so
//!   `intersection_1_1` is the origin and the virtual nodes sit one spacing outside the grid
//!   (the benchmark's layout). `ew_length` is the spacing between columns, `ns_length` between rows.
//!   A benchmark `roadnet_R_C` has R rows and C columns (JiNan 3_4: rows 3, cols 4, 400 m × 800 m).
//! - **heading** `d`: 0 east, 1 north, 2 west, 3 south.
//! - **road id** `road_{x}_{y}_{d}`: one-way road starting at node `(x, y)` heading `d`; it exists
//!   iff one of its ends is signalised. Points: the two node centres. 3 lanes `{width: 4,
//!   maxSpeed: 11.111}`, lane 0 innermost (left). An **approach** (entering road) runs from a virtual
//!   to a signalised node; an **exit road** the other way.
//! - **listing order**: intersections and roads x-major, then y, then d (numerically). An
//!   intersection's `roads`: incoming by heading 0..4 then outgoing by heading 0..4 (virtual: `[in, out]`).
//! - **road link** at a signalised node from incoming heading `a` to outgoing heading `b` (no U-turn):
//!   `go_straight` (b = a), `turn_left` (b = a+1), `turn_right` (b = a+3 mod 4); `"direction": a`.
//!   Listed by `a` then `b`, giving indices 0 W-through, 1 W-left, 2 W-right, 3 S-right, 4 S-through,
//!   5 S-left, 6 E-right, 7 E-through, 8 E-left, 9 N-left, 10 N-right, 11 N-through (W = the approach
//!   from the west, i.e. heading east).
//! - **lane link**: start lane 0 for left, 1 for through, 2 for right, to each of the 3 lanes of the
//!   end road; 11 points of a cubic Hermite curve from `P_a` to `P_b` with tangents `15·u_a`, `15·u_b`,
//!   where `P_a` is 15 m before the centre on the incoming lane and `P_b` 15 m after it on the outgoing
//!   lane (lane centre `4·i + 2` m right of the road axis), `u` the unit heading.
//! - **phases** (`availableRoadLinks`, exactly as the benchmark lists them): 0 = the four right turns
//!   (5 s); 1 W+E through; 2 S+N through; 3 W+E left; 4 S+N left; 5 W only; 6 E only; 7 S only;
//!   8 N only (30 s each, each with the four right turns).
//! - **heterogeneous networks** ([`NetSpec`]) keep these conventions and change only what they
//!   name: a road's lanes, its length, the arms of a three-way junction (its road links are
//!   listed in the same order, without the missing ones), the phase plan ([`PhasePlan`]), and
//!   an offset added to every node's column and row in the ids of a part.
//! - **flow**: one vehicle per entry (`interval: 1.0`, `startTime == endTime`, integer seconds), the
//!   benchmark's vehicle parameters, route = approach → … → exit road, sorted by start time.

use std::sync::OnceLock;

use crate::flow::VehicleJson;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize, Serializer};

/// Width of every signalised intersection, m (the benchmark's value).
const INTERSECTION_WIDTH: f64 = 15.0;
const LANE_WIDTH: f64 = 4.0;
const LANES: usize = 3;
const LANE_MAX_SPEED: f64 = 11.111;
/// Number of curve segments per lane link (11 points).
const CURVE_SEGMENTS: u32 = 10;
/// Largest accepted number of rows or columns.
pub const MAX_GRID_SIDE: usize = 100;
/// Largest accepted spacing, m.
pub const MAX_SPACING: f64 = 100_000.0;
/// A demand whose expected vehicle count exceeds this is rejected.
pub const MAX_EXPECTED_VEHICLES: f64 = 5_000_000.0;
/// Route draws per vehicle before giving up (see [`generate_flows`]).
const MAX_ROUTE_ATTEMPTS: usize = 1000;
/// Unit vector of each heading.
const UNIT: [(f64, f64); 4] = [(1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0)];
/// The benchmark's 9 phases: (duration s, road-link indices in the benchmark's order).
const PHASES: [(u32, &[usize]); 9] = [
    (5, &[10, 2, 3, 6]),
    (30, &[0, 2, 3, 6, 7, 10]),
    (30, &[2, 3, 4, 6, 10, 11]),
    (30, &[1, 2, 3, 6, 8, 10]),
    (30, &[2, 3, 5, 6, 9, 10]),
    (30, &[0, 1, 2, 3, 6, 10]),
    (30, &[2, 3, 6, 7, 8, 10]),
    (30, &[2, 3, 4, 5, 6, 10]),
    (30, &[2, 3, 6, 9, 10, 11]),
];

/// Errors of the scenario generator; every message names the offending field or input.
#[derive(thiserror::Error, Debug)]
pub enum ScenarioError {
    #[error("invalid grid spec: `{field}` = {value}: {reason}")]
    InvalidGrid {
        field: &'static str,
        value: String,
        reason: String,
    },
    #[error("invalid demand profile: `{field}`: {reason}")]
    InvalidDemand { field: String, reason: String },
    #[error(
        "cannot parse demand profile item `{item}`: {reason} (compact form: \
         `START-END:VEH_PER_HOUR,...[;left=L,through=T,right=R]`, e.g. `0-1200:600,1200-2400:300`)"
    )]
    ParseDemand { item: String, reason: String },
    #[error("invalid demand profile JSON: {0}")]
    DemandJson(#[source] serde_json::Error),
    #[error(
        "the demand would create about {expected:.0} vehicles, more than the limit of {limit:.0}"
    )]
    TooManyVehicles { expected: f64, limit: f64 },
    #[error(
        "could not draw a route from `{entry}` of at most {max_roads} roads in {attempts} attempts; \
         check the turn shares"
    )]
    RouteTooLong {
        entry: String,
        max_roads: usize,
        attempts: usize,
    },
    #[error("JSON serialisation failed: {0}")]
    Serialize(#[source] serde_json::Error),
}

impl ScenarioError {
    fn grid(field: &'static str, value: impl ToString, reason: impl Into<String>) -> Self {
        let (value, reason) = (value.to_string(), reason.into());
        ScenarioError::InvalidGrid {
            field,
            value,
            reason,
        }
    }
    fn demand(field: impl Into<String>, reason: impl Into<String>) -> Self {
        let (field, reason) = (field.into(), reason.into());
        ScenarioError::InvalidDemand { field, reason }
    }
    fn parse(item: &str, reason: impl Into<String>) -> Self {
        let (item, reason) = (item.to_string(), reason.into());
        ScenarioError::ParseDemand { item, reason }
    }
}

/// Grid dimensions and spacings. Default = City1: 2 rows × 2 columns, 400 m between columns, 800 m between rows.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridSpec {
    /// Number of signalised rows (y = 1..=rows).
    pub rows: usize,
    /// Number of signalised columns (x = 1..=cols).
    pub cols: usize,
    /// Spacing between columns (length of east-west roads), m.
    pub ew_length: f64,
    /// Spacing between rows (length of north-south roads), m.
    pub ns_length: f64,
}

impl Default for GridSpec {
    fn default() -> Self {
        let (ew_length, ns_length) = (400.0, 800.0);
        GridSpec {
            rows: 2,
            cols: 2,
            ew_length,
            ns_length,
        }
    }
}

impl GridSpec {
    /// Checks `1 ≤ rows, cols ≤ MAX_GRID_SIDE` and spacings finite, > 30 m (two intersection widths) and ≤ `MAX_SPACING`.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        for (field, n) in [("rows", self.rows), ("cols", self.cols)] {
            if !(1..=MAX_GRID_SIDE).contains(&n) {
                let reason = format!("must be between 1 and {MAX_GRID_SIDE}");
                return Err(ScenarioError::grid(field, n, reason));
            }
        }
        for (field, v) in [("ew_length", self.ew_length), ("ns_length", self.ns_length)] {
            if !(v.is_finite() && v > 2.0 * INTERSECTION_WIDTH && v <= MAX_SPACING) {
                let reason = format!(
                    "must be a finite length in metres, > {} (twice the intersection width) and ≤ {MAX_SPACING}",
                    2.0 * INTERSECTION_WIDTH
                );
                return Err(ScenarioError::grid(field, v, reason));
            }
        }
        Ok(())
    }
}

/// A constant-rate demand period `[start, end)` in seconds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Period {
    pub start: u32,
    pub end: u32,
    /// Poisson arrival rate per entering approach, vehicles per hour.
    pub vehicles_per_hour: f64,
}

/// Probabilities of turning left / going through / turning right at each signalised intersection.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TurnShares {
    pub left: f64,
    pub through: f64,
    pub right: f64,
}

impl Default for TurnShares {
    fn default() -> Self {
        let (left, through, right) = (0.2, 0.6, 0.2);
        TurnShares {
            left,
            through,
            right,
        }
    }
}

/// Demand: periods and turn shares. Deserialises from JSON/TOML as
/// `{ "periods": [{"start": 0, "end": 1200, "vehicles_per_hour": 600}], "turns": {"left": .., "through": .., "right": ..} }`
/// (`turns` optional); call [`DemandProfile::validate`] after deserialising it yourself.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DemandProfile {
    pub periods: Vec<Period>,
    #[serde(default)]
    pub turns: TurnShares,
}

impl Default for DemandProfile {
    /// The City1 profile: 0–1200 s 600/h, 1200–2400 s 300/h, 2400–3600 s 120/h per approach; 0.2/0.6/0.2.
    fn default() -> Self {
        let periods = vec![
            period(0, 1200, 600.0),
            period(1200, 2400, 300.0),
            period(2400, 3600, 120.0),
        ];
        DemandProfile {
            periods,
            turns: TurnShares::default(),
        }
    }
}

const fn period(start: u32, end: u32, vehicles_per_hour: f64) -> Period {
    Period {
        start,
        end,
        vehicles_per_hour,
    }
}

impl DemandProfile {
    /// Parses and validates a demand profile given either as JSON (an object as described on
    /// [`DemandProfile`], or a bare array of periods) or in the compact form
    /// `0-1200:600,1200-2400:300,2400-3600:120` optionally followed by `;left=0.2,through=0.6,right=0.2`
    /// (all three shares required when given; default 0.2/0.6/0.2).
    pub fn parse(text: &str) -> Result<DemandProfile, ScenarioError> {
        let text = text.trim();
        let profile = if text.starts_with('{') {
            serde_json::from_str(text).map_err(ScenarioError::DemandJson)?
        } else if text.starts_with('[') {
            let periods = serde_json::from_str(text).map_err(ScenarioError::DemandJson)?;
            DemandProfile {
                periods,
                turns: TurnShares::default(),
            }
        } else {
            parse_compact(text)?
        };
        profile.validate()?;
        Ok(profile)
    }

    /// Checks: at least one period; `start < end`; rates finite and ≥ 0; periods not overlapping;
    /// shares finite, ≥ 0 and summing to 1 within 1e-6.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        let bad = |field: String, reason: String| Err(ScenarioError::demand(field, reason));
        if self.periods.is_empty() {
            return bad("periods".into(), "at least one period is required".into());
        }
        for (i, p) in self.periods.iter().enumerate() {
            if p.start >= p.end {
                let reason = format!("start {} must be before end {}", p.start, p.end);
                return bad(format!("periods[{i}]"), reason);
            }
            if !(p.vehicles_per_hour.is_finite() && p.vehicles_per_hour >= 0.0) {
                let reason = format!("must be finite and ≥ 0, got {}", p.vehicles_per_hour);
                return bad(format!("periods[{i}].vehicles_per_hour"), reason);
            }
        }
        let mut order: Vec<usize> = (0..self.periods.len()).collect();
        order.sort_by_key(|&i| self.periods[i].start);
        for w in order.windows(2) {
            let (a, b) = (self.periods[w[0]], self.periods[w[1]]);
            if b.start < a.end {
                let (i, j) = (w[0], w[1]);
                let reason = format!(
                    "{}-{} overlaps periods[{i}] ({}-{})",
                    b.start, b.end, a.start, a.end
                );
                return bad(format!("periods[{j}]"), reason);
            }
        }
        let t = self.turns;
        for (name, v) in [("left", t.left), ("through", t.through), ("right", t.right)] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(
                    format!("turns.{name}"),
                    format!("must be finite and ≥ 0, got {v}"),
                );
            }
        }
        let sum = t.left + t.through + t.right;
        if (sum - 1.0).abs() > 1e-6 {
            let reason = format!("left + through + right must be 1 (±1e-6), got {sum}");
            return bad("turns".into(), reason);
        }
        Ok(())
    }
}

/// Parses `s` as a `T`, else fails with "`{what}` `{s}` is not {expected}" for `item`.
fn parse_field<T: std::str::FromStr>(
    item: &str,
    s: &str,
    what: &str,
    expected: &str,
) -> Result<T, ScenarioError> {
    let s = s.trim();
    s.parse()
        .map_err(|_| ScenarioError::parse(item, format!("{what} `{s}` is not {expected}")))
}

fn parse_compact(text: &str) -> Result<DemandProfile, ScenarioError> {
    let (periods_text, turns_text) = match text.split_once(';') {
        Some((p, t)) => (p, Some(t)),
        None => (text, None),
    };
    let mut periods = Vec::new();
    for item in periods_text.split(',').map(str::trim) {
        let missing = |what: &str| ScenarioError::parse(item, format!("missing {what}"));
        if item.is_empty() {
            return Err(ScenarioError::parse(item, "empty period"));
        }
        let (range, rate) = item
            .split_once(':')
            .ok_or_else(|| missing("`:` before the rate"))?;
        let (start, end) = range
            .split_once('-')
            .ok_or_else(|| missing("`-` between start and end"))?;
        let secs = "a whole number of seconds";
        periods.push(period(
            parse_field(item, start, "start", secs)?,
            parse_field(item, end, "end", secs)?,
            parse_field(item, rate, "rate", "a number of vehicles per hour")?,
        ));
    }
    let Some(turns_text) = turns_text else {
        return Ok(DemandProfile {
            periods,
            turns: TurnShares::default(),
        });
    };
    let mut shares = [None; 3];
    for item in turns_text.split(',').map(str::trim) {
        let (key, value) = item.split_once('=').ok_or_else(|| {
            ScenarioError::parse(item, "expected `left=`, `through=` or `right=`")
        })?;
        let slot = match key.trim() {
            "left" => 0,
            "through" => 1,
            "right" => 2,
            other => {
                let reason = format!("unknown turn `{other}` (expected left, through or right)");
                return Err(ScenarioError::parse(item, reason));
            }
        };
        if shares[slot]
            .replace(parse_field(item, value, "share", "a number")?)
            .is_some()
        {
            return Err(ScenarioError::parse(
                item,
                format!("turn `{}` given twice", key.trim()),
            ));
        }
    }
    let [Some(left), Some(through), Some(right)] = shares else {
        let reason = "all of left=, through= and right= are required";
        return Err(ScenarioError::parse(turns_text.trim(), reason));
    };
    Ok(DemandProfile {
        periods,
        turns: TurnShares {
            left,
            through,
            right,
        },
    })
}

// ---------------------------------------------------------------- heterogeneous networks

/// A compass arm of a generated intersection (the generator's heading `d`: 0 east, 1 north,
/// 2 west, 3 south).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Arm {
    East,
    North,
    West,
    South,
}

impl Arm {
    const ALL: [Arm; 4] = [Arm::East, Arm::North, Arm::West, Arm::South];

    fn heading(self) -> usize {
        self as usize
    }

    /// `east`, `north`, `west` or `south`.
    pub fn name(self) -> &'static str {
        ["east", "north", "west", "south"][self as usize]
    }
}

impl std::str::FromStr for Arm {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Arm::ALL
            .into_iter()
            .find(|a| a.name() == s.trim())
            .ok_or_else(|| format!("`{s}` is not an arm (east, north, west or south)"))
    }
}

/// A three-way junction: signalised node `(x, y)` of its part without its `missing` arm (no
/// road enters or leaves it that way).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ThreeWay {
    pub x: usize,
    pub y: usize,
    pub missing: Arm,
}

impl std::str::FromStr for ThreeWay {
    type Err = String;
    /// `X:Y:ARM`, e.g. `3:1:north`.
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("`{s}` is not X:Y:ARM (e.g. 3:1:north)");
        let mut it = s.trim().split(':');
        let (Some(x), Some(y), Some(arm), None) = (it.next(), it.next(), it.next(), it.next())
        else {
            return Err(bad());
        };
        Ok(ThreeWay {
            x: x.trim().parse().map_err(|_| bad())?,
            y: y.trim().parse().map_err(|_| bad())?,
            missing: arm.parse()?,
        })
    }
}

/// How a generated intersection's phases are arranged. Greens last 30 s, clearances 5 s; a
/// clearance serves the right turns alone, and every green serves them too. Where an approach
/// turns left and goes straight from one lane (1 lane, or 2), its axis is split: the paired
/// greens of that axis become its single-approach greens (W and E, or S and N). At a
/// three-way junction a green that would serve nothing but right turns, or the same movements
/// as an earlier green, is left out (with its clearance, under `alternating`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PhasePlan {
    /// The benchmark files' 9 phases: the clearance, the four paired greens (1 W+E through,
    /// 2 S+N through, 3 W+E left, 4 S+N left) and the four single-approach greens (5 W, 6 E,
    /// 7 S, 8 N).
    #[default]
    Benchmark,
    /// 5 phases: the clearance and the four paired greens.
    Paired,
    /// 8 phases: each paired green followed by its own clearance, as CityFlow's example
    /// roadnet alternates green and clearance.
    Alternating,
}

impl PhasePlan {
    /// `benchmark`, `paired` or `alternating`.
    pub fn name(self) -> &'static str {
        ["benchmark", "paired", "alternating"][self as usize]
    }
}

impl std::str::FromStr for PhasePlan {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        [
            PhasePlan::Benchmark,
            PhasePlan::Paired,
            PhasePlan::Alternating,
        ]
        .into_iter()
        .find(|p| p.name() == s.trim())
        .ok_or_else(|| {
            format!("`{s}` is not a phase plan (benchmark: 9 phases, paired: 5, alternating: 8)")
        })
    }
}

/// A grid of any lanes, road lengths, three-way junctions and phase plan: the benchmark grid
/// ([`GridSpec`]) is the case of 3 lanes, one spacing per axis, four arms and the benchmark plan,
/// and generates the same file. Lists of one value apply everywhere.
///
/// Lanes per approach (lane 0 innermost): the left turn starts from lane 0 and the right turn
/// from the last lane, the through movement from the lanes between them (every lane when there
/// is none between); without a through movement the lanes are split, the inner half turning
/// left. One lane carries every movement. Every lane link reaches every lane of its end road.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NetSpec {
    /// Rows of signalised intersections.
    pub rows: usize,
    /// Columns of signalised intersections.
    pub cols: usize,
    /// Lengths of the east–west roads west to east, m: one value, or `cols + 1` (the first and
    /// the last reach the boundary).
    pub ew_lengths: Vec<f64>,
    /// Lengths of the north–south roads south to north, m: one value, or `rows + 1`.
    pub ns_lengths: Vec<f64>,
    /// Lanes of the east–west roads: one value, or one per row (south to north).
    pub ew_lanes: Vec<usize>,
    /// Lanes of the north–south roads: one value, or one per column (west to east).
    pub ns_lanes: Vec<usize>,
    /// Three-way junctions.
    #[serde(default)]
    pub three_way: Vec<ThreeWay>,
    /// The phases of every signalised intersection.
    #[serde(default)]
    pub plan: PhasePlan,
    /// Added to every node's column and row in the ids (parts of one network must not share a
    /// node).
    #[serde(default)]
    pub node_offset: (usize, usize),
    /// Added to every point, m.
    #[serde(default)]
    pub origin: (f64, f64),
}

/// Most lanes per generated road.
pub const MAX_GENERATED_LANES: usize = 6;
/// Largest node offset of a part.
pub const MAX_NODE_OFFSET: usize = 10_000;

impl From<GridSpec> for NetSpec {
    fn from(g: GridSpec) -> Self {
        NetSpec {
            rows: g.rows,
            cols: g.cols,
            ew_lengths: vec![g.ew_length],
            ns_lengths: vec![g.ns_length],
            ew_lanes: vec![LANES],
            ns_lanes: vec![LANES],
            three_way: Vec::new(),
            plan: PhasePlan::Benchmark,
            node_offset: (0, 0),
            origin: (0.0, 0.0),
        }
    }
}

/// One value for all, or the `i`th.
fn pick<T: Copy>(values: &[T], i: usize) -> T {
    if values.len() == 1 {
        values[0]
    } else {
        values[i]
    }
}

impl NetSpec {
    /// Checks the grid as [`GridSpec::validate`] does, each list's length (1 or one per
    /// road/row/column), lanes in `1..=MAX_GENERATED_LANES`, every three-way junction on a
    /// signalised node keeping at least three arms, and the offsets.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        for (field, n) in [("rows", self.rows), ("cols", self.cols)] {
            if !(1..=MAX_GRID_SIDE).contains(&n) {
                let reason = format!("must be between 1 and {MAX_GRID_SIDE}");
                return Err(ScenarioError::grid(field, n, reason));
            }
        }
        let lists: [(&'static str, usize, &str); 4] = [
            ("ew_lengths", self.ew_lengths.len(), "cols + 1"),
            ("ns_lengths", self.ns_lengths.len(), "rows + 1"),
            ("ew_lanes", self.ew_lanes.len(), "rows"),
            ("ns_lanes", self.ns_lanes.len(), "cols"),
        ];
        let wanted = [self.cols + 1, self.rows + 1, self.rows, self.cols];
        for ((field, len, what), want) in lists.into_iter().zip(wanted) {
            if len != 1 && len != want {
                let reason = format!("give one value or {what} = {want}");
                return Err(ScenarioError::grid(field, format!("{len} values"), reason));
            }
        }
        for (field, values) in [
            ("ew_lengths", &self.ew_lengths),
            ("ns_lengths", &self.ns_lengths),
        ] {
            for &v in values {
                if !(v.is_finite() && v > 2.0 * INTERSECTION_WIDTH && v <= MAX_SPACING) {
                    let reason = format!(
                        "must be a finite length in metres, > {} (twice the intersection width) and ≤ {MAX_SPACING}",
                        2.0 * INTERSECTION_WIDTH
                    );
                    return Err(ScenarioError::grid(field, v, reason));
                }
            }
        }
        for (field, values) in [("ew_lanes", &self.ew_lanes), ("ns_lanes", &self.ns_lanes)] {
            for &n in values {
                if !(1..=MAX_GENERATED_LANES).contains(&n) {
                    let reason =
                        format!("lanes per road must be between 1 and {MAX_GENERATED_LANES}");
                    return Err(ScenarioError::grid(field, n, reason));
                }
            }
        }
        let (ox, oy) = self.node_offset;
        if ox > MAX_NODE_OFFSET || oy > MAX_NODE_OFFSET {
            let reason = format!("each offset must be at most {MAX_NODE_OFFSET}");
            return Err(ScenarioError::grid(
                "node_offset",
                format!("{ox}, {oy}"),
                reason,
            ));
        }
        if !(self.origin.0.is_finite() && self.origin.1.is_finite())
            || self.origin.0.abs().max(self.origin.1.abs()) > 1e9
        {
            let (x, y) = self.origin;
            let reason = "must be finite and within 1e9 m";
            return Err(ScenarioError::grid("origin", format!("{x}, {y}"), reason));
        }
        for t in &self.three_way {
            let at = format!("{}:{}:{}", t.x, t.y, t.missing.name());
            if !self.is_signalised(t.x, t.y) {
                let reason = format!(
                    "({}, {}) is not a signalised node (columns 1..={}, rows 1..={})",
                    t.x, t.y, self.cols, self.rows
                );
                return Err(ScenarioError::grid("three_way", at, reason));
            }
        }
        for x in 1..=self.cols {
            for y in 1..=self.rows {
                let arms = (0..4).filter(|&d| self.road_end(x, y, d).is_some()).count();
                if arms < 3 {
                    let reason = format!(
                        "intersection_{}_{} would keep {arms} arms; a junction needs at least 3",
                        x + ox,
                        y + oy
                    );
                    let given = self
                        .three_way
                        .iter()
                        .filter(|t| (t.x, t.y) == (x, y))
                        .map(|t| t.missing.name())
                        .collect::<Vec<_>>()
                        .join(", ");
                    return Err(ScenarioError::grid("three_way", given, reason));
                }
            }
        }
        Ok(())
    }

    fn is_signalised(&self, x: usize, y: usize) -> bool {
        (1..=self.cols).contains(&x) && (1..=self.rows).contains(&y)
    }

    /// In the node range and not a corner.
    fn in_grid(&self, x: usize, y: usize) -> bool {
        let x_edge = x == 0 || x == self.cols + 1;
        let y_edge = y == 0 || y == self.rows + 1;
        x <= self.cols + 1 && y <= self.rows + 1 && !(x_edge && y_edge)
    }

    fn arm_missing(&self, x: usize, y: usize, d: usize) -> bool {
        self.three_way
            .iter()
            .any(|t| (t.x, t.y) == (x, y) && t.missing.heading() == d)
    }

    fn node_exists(&self, x: usize, y: usize) -> bool {
        self.in_grid(x, y)
            && (self.is_signalised(x, y) || (0..4).any(|d| self.road_end(x, y, d).is_some()))
    }

    /// End node of road `(x, y, d)`, if that road exists: both nodes in the grid, one of them
    /// signalised, and neither end's arm missing.
    fn road_end(&self, x: usize, y: usize, d: usize) -> Option<(usize, usize)> {
        let (ex, ey) = step_checked(x, y, d)?;
        let (s, e) = (self.is_signalised(x, y), self.is_signalised(ex, ey));
        let exists = self.in_grid(x, y)
            && self.in_grid(ex, ey)
            && (s || e)
            && !(s && self.arm_missing(x, y, d))
            && !(e && self.arm_missing(ex, ey, (d + 2) % 4));
        exists.then_some((ex, ey))
    }

    fn lanes(&self, x: usize, y: usize, d: usize) -> usize {
        if d.is_multiple_of(2) {
            pick(&self.ew_lanes, y.saturating_sub(1))
        } else {
            pick(&self.ns_lanes, x.saturating_sub(1))
        }
    }

    /// Node positions along one axis (`n` signalised nodes, one virtual each side).
    fn axis(lengths: &[f64], n: usize) -> Vec<f64> {
        if let [l] = lengths {
            return (0..n + 2).map(|k| (k as f64 - 1.0) * l).collect();
        }
        let mut pos = vec![0.0; n + 2];
        pos[0] = -lengths[0];
        for k in 1..n + 1 {
            pos[k + 1] = pos[k] + lengths[k];
        }
        pos
    }

    fn points(&self) -> (Vec<f64>, Vec<f64>) {
        let shift = |v: Vec<f64>, o: f64| {
            if o == 0.0 {
                v
            } else {
                v.into_iter().map(|p| p + o).collect()
            }
        };
        (
            shift(Self::axis(&self.ew_lengths, self.cols), self.origin.0),
            shift(Self::axis(&self.ns_lengths, self.rows), self.origin.1),
        )
    }

    fn road_id(&self, x: usize, y: usize, d: usize) -> String {
        road_id(x + self.node_offset.0, y + self.node_offset.1, d)
    }

    fn intersection_id(&self, x: usize, y: usize) -> String {
        intersection_id(x + self.node_offset.0, y + self.node_offset.1)
    }

    /// The entering approaches in roadnet order: (road id, first signalised node, heading).
    fn approaches(&self, part: usize) -> Vec<Approach> {
        let mut out = Vec::with_capacity(2 * (self.rows + self.cols));
        for x in 0..self.cols + 2 {
            for y in 0..self.rows + 2 {
                if self.is_signalised(x, y) {
                    continue;
                }
                for d in 0..4 {
                    if let Some((ex, ey)) = self.road_end(x, y, d) {
                        let (id, node, heading) = (self.road_id(x, y, d), (ex, ey), d);
                        out.push(Approach {
                            part,
                            id,
                            node,
                            heading,
                        });
                    }
                }
            }
        }
        out
    }
}

/// Checks every part and that no two share a node.
fn validate_parts(parts: &[NetSpec]) -> Result<(), ScenarioError> {
    if parts.is_empty() {
        return Err(ScenarioError::grid(
            "parts",
            0,
            "a network needs at least one part",
        ));
    }
    for (i, p) in parts.iter().enumerate() {
        p.validate()?;
        let span = |p: &NetSpec| {
            let (ox, oy) = p.node_offset;
            (ox..=ox + p.cols + 1, oy..=oy + p.rows + 1)
        };
        for (j, q) in parts[..i].iter().enumerate() {
            let ((ax, ay), (bx, by)) = (span(p), span(q));
            let overlap = |a: &std::ops::RangeInclusive<usize>,
                           b: &std::ops::RangeInclusive<usize>| {
                a.start() <= b.end() && b.start() <= a.end()
            };
            if overlap(&ax, &bx) && overlap(&ay, &by) {
                let reason = format!("part {i}'s nodes overlap part {j}'s; move it by node_offset");
                let (ox, oy) = p.node_offset;
                return Err(ScenarioError::grid(
                    "node_offset",
                    format!("{ox}, {oy}"),
                    reason,
                ));
            }
        }
    }
    Ok(())
}

// ---------------------------------------------------------------- roadnet

/// Serialises a coordinate as an integer when it is one (as the benchmark's road points are), else as a float.
#[derive(Clone, Copy)]
struct Coord(f64);

impl Serialize for Coord {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        if self.0.fract() == 0.0 && self.0.abs() < 9.0e15 {
            s.serialize_i64(self.0 as i64)
        } else {
            s.serialize_f64(self.0)
        }
    }
}

#[derive(Serialize)]
struct NodePoint {
    x: Coord,
    y: Coord,
}

fn node_point((x, y): (f64, f64)) -> NodePoint {
    NodePoint {
        x: Coord(x),
        y: Coord(y),
    }
}

#[derive(Serialize)]
struct CurvePoint {
    x: f64,
    y: f64,
}

const LANE: Lane = Lane {
    width: Coord(LANE_WIDTH),
    max_speed: LANE_MAX_SPEED,
};
static ROAD_LANES: [Lane; MAX_GENERATED_LANES] = [LANE; MAX_GENERATED_LANES];

#[derive(Serialize)]
struct Lane {
    width: Coord,
    #[serde(rename = "maxSpeed")]
    max_speed: f64,
}

#[derive(Serialize)]
#[serde(rename_all = "camelCase")]
struct RoadJson {
    id: String,
    points: [NodePoint; 2],
    lanes: &'static [Lane],
    start_intersection: String,
    end_intersection: String,
}

#[derive(Serialize)]
#[serde(rename_all = "camelCase")]
struct LaneLink {
    start_lane_index: usize,
    end_lane_index: usize,
    points: Vec<CurvePoint>,
}

#[derive(Serialize)]
#[serde(rename_all = "camelCase")]
struct RoadLink {
    #[serde(rename = "type")]
    kind: &'static str,
    start_road: String,
    end_road: String,
    direction: usize,
    lane_links: Vec<LaneLink>,
}

#[derive(Serialize)]
#[serde(rename_all = "camelCase")]
struct LightPhase {
    time: u32,
    available_road_links: Vec<usize>,
}

#[derive(Serialize)]
#[serde(rename_all = "camelCase")]
struct TrafficLight {
    road_link_indices: Vec<usize>,
    lightphases: Vec<LightPhase>,
}

#[derive(Serialize)]
#[serde(rename_all = "camelCase")]
struct IntersectionJson {
    id: String,
    point: NodePoint,
    width: Coord,
    roads: Vec<String>,
    road_links: Vec<RoadLink>,
    traffic_light: TrafficLight,
    #[serde(rename = "virtual")]
    is_virtual: bool,
}

#[derive(Serialize)]
struct RoadnetJson {
    intersections: Vec<IntersectionJson>,
    roads: Vec<RoadJson>,
}

fn road_id(x: usize, y: usize, d: usize) -> String {
    format!("road_{x}_{y}_{d}")
}

fn intersection_id(x: usize, y: usize) -> String {
    format!("intersection_{x}_{y}")
}

fn step_checked(x: usize, y: usize, d: usize) -> Option<(usize, usize)> {
    match d {
        0 => Some((x + 1, y)),
        1 => Some((x, y + 1)),
        2 => Some((x.checked_sub(1)?, y)),
        _ => Some((x, y.checked_sub(1)?)),
    }
}

/// Centre of lane `lane` measured from the road axis, to the right of the heading.
fn lane_shift(lane: usize) -> f64 {
    lane as f64 * LANE_WIDTH + 0.5 * LANE_WIDTH
}

/// The 11 lane-link points at an intersection centred at `c` from lane `la` of the incoming road
/// (heading `a`) to lane `lb` of the outgoing road (heading `b`): cubic Hermite curve
/// `h00·P_a + h10·w·u_a + h01·P_b + h11·w·u_b` at `t = k/10`, evaluated with the basis scaled by
/// 1000 (integer-valued) and one final division, so integral inputs give correctly rounded points.
fn lane_link_points(c: (f64, f64), a: usize, la: usize, b: usize, lb: usize) -> Vec<CurvePoint> {
    let w = INTERSECTION_WIDTH;
    let ((uax, uay), (ubx, uby)) = (UNIT[a], UNIT[b]);
    let (sa, sb) = (lane_shift(la), lane_shift(lb));
    let pa = (c.0 - uax * w + uay * sa, c.1 - uay * w - uax * sa);
    let pb = (c.0 + ubx * w + uby * sb, c.1 + uby * w - ubx * sb);
    (0..=CURVE_SEGMENTS)
        .map(|k| {
            let k = f64::from(k);
            let (k2, k3) = (k * k, k * k * k);
            let h = [
                2.0 * k3 - 30.0 * k2 + 1000.0,
                k3 - 20.0 * k2 + 100.0 * k,
                -2.0 * k3 + 30.0 * k2,
                k3 - 10.0 * k2,
            ];
            let f = |p: f64, ma: f64, q: f64, mb: f64| {
                (h[0] * p + h[1] * ma + h[2] * q + h[3] * mb) / 1000.0
            };
            CurvePoint {
                x: f(pa.0, uax * w, pb.0, ubx * w),
                y: f(pa.1, uay * w, pb.1, uby * w),
            }
        })
        .collect()
}

/// The start lanes of the left, through and right movements of an `n`-lane approach whose
/// available turns are `has` (left, through, right), by [`NetSpec`]'s rule.
fn turn_lanes(n: usize, has: [bool; 3]) -> [Vec<usize>; 3] {
    let [l, t, r] = has;
    let mut out: [Vec<usize>; 3] = Default::default();
    if n == 1 {
        for (k, lanes) in out.iter_mut().enumerate() {
            if has[k] {
                lanes.push(0);
            }
        }
        return out;
    }
    if t {
        let first = usize::from(l);
        let last = if r { n - 1 } else { n };
        out[1] = if first < last {
            (first..last).collect()
        } else {
            (0..n).collect()
        };
        if l {
            out[0] = vec![0];
        }
        if r {
            out[2] = vec![n - 1];
        }
    } else {
        match (l, r) {
            (true, true) => {
                let half = (n / 2).max(1);
                out[0] = (0..half).collect();
                out[2] = (half..n).collect();
            }
            (true, false) => out[0] = (0..n).collect(),
            (false, true) => out[2] = (0..n).collect(),
            (false, false) => {}
        }
    }
    out
}

/// Index of road link (incoming heading `a`, outgoing heading `b`) at a four-way node: links are
/// listed by `a`, then `b` (no U-turn).
fn benchmark_link(a: usize, b: usize) -> usize {
    let u_turn = (a + 2) % 4;
    3 * a + (0..4).filter(|&k| k != u_turn && k < b).count()
}

/// The lightphases of a signalised node whose road links are `remap[benchmark index]`;
/// `split[axis]` (0 east–west, 1 north–south) when an approach of that axis turns left and goes
/// straight from one lane.
fn lightphases(plan: PhasePlan, remap: &[Option<usize>; 12], split: [bool; 2]) -> Vec<LightPhase> {
    let links = |k: usize| -> Vec<usize> { PHASES[k].1.iter().filter_map(|&b| remap[b]).collect() };
    let clearance = links(0);
    let phase = |k: usize, links: Vec<usize>| LightPhase {
        time: PHASES[k].0,
        available_road_links: links,
    };
    // A left turn sharing a lane with the through movement cannot have its own green (the
    // lane's first vehicle would block the other movement's): that axis is split, each
    // approach's movements green together (phases 5, 6 east–west, 7, 8 north–south).
    let greens: Vec<usize> = match plan {
        PhasePlan::Benchmark => (1..=8)
            .filter(|&k| !(k <= 4 && split[(k + 1) % 2]))
            .collect(),
        PhasePlan::Paired | PhasePlan::Alternating => [1, 2, 3, 4]
            .map(|k| match (k, split) {
                (1, [true, _]) => 5,
                (3, [true, _]) => 6,
                (2, [_, true]) => 7,
                (4, [_, true]) => 8,
                _ => k,
            })
            .to_vec(),
    };
    let mut kept: Vec<Vec<usize>> = Vec::new();
    for k in greens {
        let set = links(k);
        let serves = set.iter().any(|l| !clearance.contains(l));
        if serves
            && !kept.iter().any(|s| {
                let mut a = s.clone();
                let mut b = set.clone();
                a.sort_unstable();
                b.sort_unstable();
                a == b
            })
        {
            kept.push(set);
        }
    }
    // PHASES[0] is the clearance (5 s), every green lasts PHASES[1]'s 30 s.
    let mut out = Vec::with_capacity(2 * kept.len() + 1);
    if plan != PhasePlan::Alternating {
        out.push(phase(0, clearance.clone()));
    }
    for set in kept {
        out.push(phase(1, set));
        if plan == PhasePlan::Alternating {
            out.push(phase(0, clearance.clone()));
        }
    }
    out
}

fn intersection(spec: &NetSpec, xs: &[f64], ys: &[f64], x: usize, y: usize) -> IntersectionJson {
    let c = (xs[x], ys[y]);
    let signalised = spec.is_signalised(x, y);
    let mut roads = Vec::with_capacity(8);
    let mut road_links = Vec::new();
    let mut lightphases_json = Vec::new();
    if signalised {
        // Incoming by heading a (from the node behind), outgoing by heading d.
        let incoming: Vec<Option<(usize, usize)>> = (0..4)
            .map(|a| {
                let (sx, sy) = step_checked(x, y, (a + 2) % 4)?;
                spec.road_end(sx, sy, a).map(|_| (sx, sy))
            })
            .collect();
        let outgoing: Vec<bool> = (0..4).map(|d| spec.road_end(x, y, d).is_some()).collect();
        let mut in_slot = [usize::MAX; 4];
        let mut out_slot = [usize::MAX; 4];
        for (a, from) in incoming.iter().enumerate() {
            if let Some((sx, sy)) = *from {
                in_slot[a] = roads.len();
                roads.push(spec.road_id(sx, sy, a));
            }
        }
        for (d, &exists) in outgoing.iter().enumerate() {
            if exists {
                out_slot[d] = roads.len();
                roads.push(spec.road_id(x, y, d));
            }
        }
        let mut remap = [None; 12];
        let mut split = [false; 2];
        for a in (0..4).filter(|&a| incoming[a].is_some()) {
            let n_in = spec.lanes(x, y, a);
            // Left, through, right headings.
            let turns = [(a + 1) % 4, a, (a + 3) % 4];
            let has = turns.map(|b| outgoing[b]);
            let starts = turn_lanes(n_in, has);
            split[a % 2] |= starts[0].iter().any(|l| starts[1].contains(l));
            for b in (0..4).filter(|&b| b != (a + 2) % 4 && outgoing[b]) {
                let (kind, k) = match (b + 4 - a) % 4 {
                    0 => ("go_straight", 1),
                    1 => ("turn_left", 0),
                    _ => ("turn_right", 2),
                };
                let n_out = spec.lanes(x, y, b);
                let lane_links = starts[k]
                    .iter()
                    .flat_map(|&la| {
                        (0..n_out).map(move |lb| LaneLink {
                            start_lane_index: la,
                            end_lane_index: lb,
                            points: lane_link_points(c, a, la, b, lb),
                        })
                    })
                    .collect();
                remap[benchmark_link(a, b)] = Some(road_links.len());
                road_links.push(RoadLink {
                    kind,
                    start_road: roads[in_slot[a]].clone(),
                    end_road: roads[out_slot[b]].clone(),
                    direction: a,
                    lane_links,
                });
            }
        }
        lightphases_json = lightphases(spec.plan, &remap, split);
    } else {
        if let Some(d) = (0..4).find(|&d| spec.road_end(x, y, d).is_some()) {
            let (nx, ny) = step_checked(x, y, d).unwrap_or((x, y));
            roads.push(spec.road_id(nx, ny, (d + 2) % 4));
            roads.push(spec.road_id(x, y, d));
        }
        for &(time, _) in &PHASES {
            let available_road_links = Vec::new();
            lightphases_json.push(LightPhase {
                time,
                available_road_links,
            });
        }
    }
    IntersectionJson {
        id: spec.intersection_id(x, y),
        point: node_point(c),
        width: Coord(if signalised { INTERSECTION_WIDTH } else { 0.0 }),
        roads,
        traffic_light: TrafficLight {
            road_link_indices: (0..road_links.len()).collect(),
            lightphases: lightphases_json,
        },
        road_links,
        is_virtual: !signalised,
    }
}

/// Generates the roadnet JSON (compact) of a `spec.rows × spec.cols` grid in the benchmark's format.
pub fn generate_roadnet(spec: &GridSpec) -> Result<String, ScenarioError> {
    spec.validate()?;
    generate_network_roadnet(&[NetSpec::from(*spec)])
}

/// Generates the roadnet JSON (compact) of a network of one or more parts, listed part by part.
pub fn generate_network_roadnet(parts: &[NetSpec]) -> Result<String, ScenarioError> {
    validate_parts(parts)?;
    let mut intersections = Vec::new();
    let mut roads = Vec::new();
    for spec in parts {
        let (xs, ys) = spec.points();
        for x in 0..spec.cols + 2 {
            for y in 0..spec.rows + 2 {
                if !spec.node_exists(x, y) {
                    continue;
                }
                intersections.push(intersection(spec, &xs, &ys, x, y));
                for d in 0..4 {
                    if let Some((ex, ey)) = spec.road_end(x, y, d) {
                        let (p, q) = ((xs[x], ys[y]), (xs[ex], ys[ey]));
                        roads.push(RoadJson {
                            id: spec.road_id(x, y, d),
                            points: [node_point(p), node_point(q)],
                            lanes: &ROAD_LANES[..spec.lanes(x, y, d)],
                            start_intersection: spec.intersection_id(x, y),
                            end_intersection: spec.intersection_id(ex, ey),
                        });
                    }
                }
            }
        }
    }
    let roadnet = RoadnetJson {
        intersections,
        roads,
    };
    serde_json::to_string(&roadnet).map_err(ScenarioError::Serialize)
}

// ---------------------------------------------------------------- flows

struct Approach {
    /// Its part of the network.
    part: usize,
    id: String,
    /// First signalised node reached.
    node: (usize, usize),
    heading: usize,
}

#[derive(Serialize)]
#[serde(rename_all = "camelCase")]
struct FlowJson<'a> {
    vehicle: &'static VehicleJson,
    route: &'a [String],
    interval: f64,
    start_time: u32,
    end_time: u32,
}

struct Arrival {
    time: u32,
    approach: usize,
    seq: usize,
    route: Vec<String>,
}

/// Uniform draw in `[0, 1)` with 53 random bits.
fn unit_closed_open(rng: &mut ChaCha8Rng) -> f64 {
    (rng.next_u64() >> 11) as f64 * (1.0 / 9_007_199_254_740_992.0)
}

/// Uniform draw strictly inside `(0, 1)`.
fn unit_open(rng: &mut ChaCha8Rng) -> f64 {
    ((rng.next_u64() >> 12) as f64 + 0.5) * (1.0 / 4_503_599_627_370_496.0)
}

/// Natural logarithm of a positive normal `x` using only IEEE basic operations, so the arrival
/// times are bit-identical on every platform (unlike the platform libm `ln`).
fn ln_det(x: f64) -> f64 {
    let bits = x.to_bits();
    let mut e = ((bits >> 52) & 0x7ff) as i64 - 1023;
    let mut m = f64::from_bits((bits & ((1 << 52) - 1)) | (1023 << 52)); // [1, 2)
    if m > std::f64::consts::SQRT_2 {
        m *= 0.5;
        e += 1;
    }
    // ln m = 2 atanh(s), s = (m-1)/(m+1), |s| ≤ 0.172: series to s^25 (error < 1e-19).
    let s = (m - 1.0) / (m + 1.0);
    let s2 = s * s;
    let mut sum = 0.0;
    for n in (0..=12).rev() {
        sum = sum * s2 + 1.0 / f64::from(2 * n + 1);
    }
    e as f64 * std::f64::consts::LN_2 + 2.0 * s * sum
}

/// The turn a draw `u ∈ [0, 1)` picks at a node where `has` (left, through, right) are
/// available: the shares `shares` of the available turns, renormalised (equal when they are all
/// zero). With all three available the thresholds are the precomputed `cum`.
fn pick_turn(u: f64, has: [bool; 3], shares: [f64; 3], cum: (f64, f64)) -> usize {
    if has == [true; 3] {
        if u < cum.0 {
            0
        } else if u < cum.1 {
            1
        } else {
            2
        }
    } else {
        let mut w: Vec<(usize, f64)> = (0..3).filter(|&k| has[k]).map(|k| (k, shares[k])).collect();
        let mut total: f64 = w.iter().map(|&(_, s)| s).sum();
        if total <= 0.0 {
            w.iter_mut().for_each(|e| e.1 = 1.0);
            total = w.len() as f64;
        }
        let mut acc = 0.0;
        let mut pick = w.last().map_or(1, |&(k, _)| k);
        for &(k, s) in &w {
            acc += s / total;
            if u < acc {
                pick = k;
                break;
            }
        }
        pick
    }
}

/// Draws a route from approach `ap`: the approach, then one road per signalised intersection
/// (left/through/right among the turns the node has, see [`pick_turn`]), until a virtual node is
/// reached. Routes longer than `max_roads` are redrawn from the same stream, at most
/// `MAX_ROUTE_ATTEMPTS` times.
fn sample_route(
    spec: &NetSpec,
    ap: &Approach,
    turns: (TurnShares, (f64, f64)),
    rng: &mut ChaCha8Rng,
    max_roads: usize,
) -> Result<Vec<String>, ScenarioError> {
    let (t, cum) = turns;
    let shares = [t.left, t.through, t.right];
    for _ in 0..MAX_ROUTE_ATTEMPTS {
        let mut route = vec![ap.id.clone()];
        let ((mut x, mut y), mut d) = (ap.node, ap.heading);
        while route.len() < max_roads {
            let u = unit_closed_open(rng);
            let headings = [(d + 1) % 4, d, (d + 3) % 4];
            let has = headings.map(|h| spec.road_end(x, y, h).is_some());
            d = headings[pick_turn(u, has, shares, cum)];
            route.push(spec.road_id(x, y, d));
            // Steps from a signalised node always stay inside the node range.
            (x, y) = step_checked(x, y, d).unwrap_or((0, 0));
            if !spec.is_signalised(x, y) {
                return Ok(route);
            }
        }
    }
    let (entry, attempts) = (ap.id.clone(), MAX_ROUTE_ATTEMPTS);
    Err(ScenarioError::RouteTooLong {
        entry,
        max_roads,
        attempts,
    })
}

/// Generates the flow JSON (compact array, one entry per vehicle) for `demand` on the grid `spec`.
///
/// Each entering approach receives a Poisson process with each period's rate: exponential
/// inter-arrival gaps accumulated in continuous time from the period start, arrival times floored
/// to integer seconds. The random stream of (approach `i`, period starting at `s`) is
/// `ChaCha8Rng::seed_from_u64(seed)` with stream number `i << 32 | s`, so adding or removing a period
/// leaves the vehicles of the others unchanged. The same stream then draws the vehicle's turns.
/// Routes exceeding `4·(rows+cols)` roads are rejected and redrawn (a rare event unless the
/// shares make vehicles circle); after 1000 rejections for one vehicle an error is returned.
/// Output is sorted by (start time, approach in roadnet order, draw order).
pub fn generate_flows(
    spec: &GridSpec,
    demand: &DemandProfile,
    seed: u64,
) -> Result<String, ScenarioError> {
    spec.validate()?;
    generate_network_flows(&[NetSpec::from(*spec)], demand, seed)
}

/// [`generate_flows`] on a network of parts: the approaches are numbered across the parts in
/// roadnet order, a route stays in its part (at most `4·(rows+cols)` of its roads), and at a
/// three-way junction the turn shares of the turns it has are renormalised.
pub fn generate_network_flows(
    parts: &[NetSpec],
    demand: &DemandProfile,
    seed: u64,
) -> Result<String, ScenarioError> {
    validate_parts(parts)?;
    demand.validate()?;
    let approaches: Vec<Approach> = parts
        .iter()
        .enumerate()
        .flat_map(|(k, p)| p.approaches(k))
        .collect();
    let per_approach: f64 = demand
        .periods
        .iter()
        .map(|p| p.vehicles_per_hour * f64::from(p.end - p.start) / 3600.0)
        .sum();
    let expected = per_approach * approaches.len() as f64;
    if expected > MAX_EXPECTED_VEHICLES {
        let limit = MAX_EXPECTED_VEHICLES;
        return Err(ScenarioError::TooManyVehicles { expected, limit });
    }
    let t = demand.turns;
    let total = t.left + t.through + t.right;
    let cum = (t.left / total, (t.left + t.through) / total);
    let mut periods = demand.periods.clone();
    periods.sort_by_key(|p| p.start);

    let mut arrivals = Vec::with_capacity(expected as usize + 16);
    for (i, ap) in approaches.iter().enumerate() {
        let spec = &parts[ap.part];
        let max_roads = 4 * (spec.rows + spec.cols);
        let mut seq = 0;
        for p in periods.iter().filter(|p| p.vehicles_per_hour > 0.0) {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            rng.set_stream(((i as u64) << 32) | u64::from(p.start));
            let mean_gap = 3600.0 / p.vehicles_per_hour;
            let end = f64::from(p.end);
            let mut time = f64::from(p.start);
            loop {
                time += -ln_det(unit_open(&mut rng)) * mean_gap;
                if time >= end {
                    break;
                }
                let route = sample_route(spec, ap, (t, cum), &mut rng, max_roads)?;
                let (time, approach) = (time.floor() as u32, i);
                arrivals.push(Arrival {
                    time,
                    approach,
                    seq,
                    route,
                });
                seq += 1;
            }
        }
    }
    arrivals.sort_unstable_by_key(|a| (a.time, a.approach, a.seq));
    let flows: Vec<FlowJson> = arrivals
        .iter()
        .map(|a| {
            let (route, start_time, end_time) = (&a.route, a.time, a.time);
            FlowJson {
                vehicle: &VehicleJson::BENCHMARK,
                route,
                interval: 1.0,
                start_time,
                end_time,
            }
        })
        .collect();
    serde_json::to_string(&flows).map_err(ScenarioError::Serialize)
}

// ---------------------------------------------------------------- embedded scenarios

/// The embedded default scenario "City1": (roadnet, flow) for `GridSpec::default()`,
/// `DemandProfile::default()` and seed 0. Computed once; every call returns the same strings.
pub fn city1_default() -> (String, String) {
    static CITY1: OnceLock<(String, String)> = OnceLock::new();
    CITY1
        .get_or_init(|| {
            let spec = GridSpec::default();
            let roadnet = generate_roadnet(&spec).expect("the built-in City1 grid is valid");
            let flows = generate_flows(&spec, &DemandProfile::default(), 0)
                .expect("the built-in City1 demand is valid");
            (roadnet, flows)
        })
        .clone()
}

/// The seed of City2's arrivals and turns.
pub const CITY2_SEED: u64 = 2;

/// The parts of the embedded "City2", after the paper's description of its second city:
/// 18 signalised intersections on two arterials, four-way and three-way junctions, 2 or 3
/// lanes east–west and 3 lanes north–south, 400 m and 800 m roads, the paired plan (the
/// paper's four phases).
///
/// - Arterial A, 1 × 14: 3 lanes each way on the arterial, its blocks alternately 800 m and
///   400 m (800 m to the boundary), 400 m cross streets; three-way junctions at columns 3, 7
///   and 11 (no north arm) and 5 and 13 (no south arm).
/// - Arterial B, 1 × 4, 3 km north of A (its nodes in rows 3–5 of the ids): 2 lanes each way,
///   400 m blocks, 800 m cross streets; a three-way junction at column 2 (no south arm).
pub fn city2_parts() -> Vec<NetSpec> {
    let a_blocks: Vec<f64> = (0..15)
        .map(|k| if k % 2 == 0 { 800.0 } else { 400.0 })
        .collect();
    let tw = |x: usize, missing: Arm| ThreeWay { x, y: 1, missing };
    let a = NetSpec {
        rows: 1,
        cols: 14,
        ew_lengths: a_blocks,
        ns_lengths: vec![400.0],
        ew_lanes: vec![3],
        ns_lanes: vec![3],
        three_way: vec![
            tw(3, Arm::North),
            tw(5, Arm::South),
            tw(7, Arm::North),
            tw(11, Arm::North),
            tw(13, Arm::South),
        ],
        plan: PhasePlan::Paired,
        node_offset: (0, 0),
        origin: (0.0, 0.0),
    };
    let b = NetSpec {
        rows: 1,
        cols: 4,
        ew_lengths: vec![400.0],
        ns_lengths: vec![800.0],
        ew_lanes: vec![2],
        ns_lanes: vec![3],
        three_way: vec![tw(2, Arm::South)],
        plan: PhasePlan::Paired,
        node_offset: (0, 3),
        origin: (0.0, 3000.0),
    };
    vec![a, b]
}

/// The embedded "City2": (roadnet, flow) of [`city2_parts`] under City1's demand
/// (`DemandProfile::default()`: a peak, a normal and an off-peak 20 minutes of 600, 300 and
/// 120 vehicles per hour per approach) and seed [`CITY2_SEED`]. Computed once.
pub fn city2_default() -> (String, String) {
    static CITY2: OnceLock<(String, String)> = OnceLock::new();
    CITY2
        .get_or_init(|| {
            let parts = city2_parts();
            let roadnet =
                generate_network_roadnet(&parts).expect("the built-in City2 network is valid");
            let flows = generate_network_flows(&parts, &DemandProfile::default(), CITY2_SEED)
                .expect("the built-in City2 demand is valid");
            (roadnet, flows)
        })
        .clone()
}

/// An embedded scenario, by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Embedded {
    /// A 2 × 2 grid of the benchmark's intersections, one hour with a peak ([`city1_default`]).
    #[default]
    City1,
    /// Two arterials of 18 intersections of several shapes ([`city2_default`]).
    City2,
}

impl Embedded {
    /// Every embedded scenario.
    pub const ALL: [Embedded; 2] = [Embedded::City1, Embedded::City2];

    /// `city1` or `city2`.
    pub fn name(self) -> &'static str {
        match self {
            Embedded::City1 => "city1",
            Embedded::City2 => "city2",
        }
    }

    /// `City1` or `City2`, for titles and tables.
    pub fn label(self) -> &'static str {
        match self {
            Embedded::City1 => "City1",
            Embedded::City2 => "City2",
        }
    }

    /// The parts of its network.
    pub fn parts(self) -> Vec<NetSpec> {
        match self {
            Embedded::City1 => vec![NetSpec::from(GridSpec::default())],
            Embedded::City2 => city2_parts(),
        }
    }

    /// The seed of its arrivals and turns.
    pub fn seed(self) -> u64 {
        match self {
            Embedded::City1 => 0,
            Embedded::City2 => CITY2_SEED,
        }
    }

    /// Its demand: City1's (`DemandProfile::default()`) for both.
    pub fn demand(self) -> DemandProfile {
        DemandProfile::default()
    }

    /// Its (roadnet, flow) JSON.
    pub fn files(self) -> (String, String) {
        match self {
            Embedded::City1 => city1_default(),
            Embedded::City2 => city2_default(),
        }
    }
}

impl std::str::FromStr for Embedded {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Embedded::ALL
            .into_iter()
            .find(|e| e.name() == s.trim())
            .ok_or_else(|| format!("`{s}` is not an embedded scenario (city1 or city2)"))
    }
}

impl std::fmt::Display for Embedded {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
#[path = "scenario_tests.rs"]
mod tests;
