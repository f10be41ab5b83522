//! Typed errors: loading files (with the file and the JSON path of the fault), signal requests, layouts.

use std::fmt;

/// Why a roadnet, flow or config file could not be loaded.
///
/// `Display` names the file, the place in it (a JSON path such as
/// `intersections[5].roadLinks[2].endRoad`, empty when the fault concerns the whole file) and why.
#[derive(Debug)]
pub struct LoadError {
    /// The file (its path, or the name the caller gave it).
    pub file: String,
    /// JSON path of the offending value; empty for whole-file problems.
    pub place: String,
    /// What is wrong.
    pub kind: LoadErrorKind,
}

/// The reason inside a [`LoadError`].
#[derive(Debug, thiserror::Error)]
pub enum LoadErrorKind {
    /// The file could not be read.
    #[error("cannot read the file: {0}")]
    Io(#[source] std::io::Error),
    /// A `.gz` file that is not valid gzip (a bad header, a corrupt or truncated stream).
    #[error("not valid gzip: {0}")]
    Gzip(#[source] std::io::Error),
    /// The file's bytes (after decompression) are not UTF-8 text.
    #[error("not UTF-8 text: {0}")]
    NotUtf8(#[source] std::str::Utf8Error),
    /// Not valid JSON, or a value of the wrong type or a missing field.
    #[error("{0}")]
    Json(#[source] serde_json::Error),
    /// A road id that the roadnet does not define.
    #[error("no road with id {0:?}")]
    UnknownRoad(String),
    /// An intersection id that the roadnet does not define.
    #[error("no intersection with id {0:?}")]
    UnknownIntersection(String),
    /// A lane index outside the road's lanes.
    #[error("lane index {index} out of range: road {road:?} has {lanes} lanes")]
    LaneIndexOutOfRange {
        /// The index given.
        index: i64,
        /// The road.
        road: String,
        /// How many lanes it has.
        lanes: usize,
    },
    /// A phase refers to a roadLink the intersection does not have.
    #[error("roadLink index {index} out of range: the intersection has {road_links} roadLinks")]
    PhaseIndexOutOfRange {
        /// The index given.
        index: i64,
        /// How many roadLinks there are.
        road_links: usize,
    },
    /// A polyline with fewer than 2 points.
    #[error("a polyline needs at least 2 points, found {0}")]
    TooFewPoints(usize),
    /// The flow file has no flows.
    #[error("the flow file holds no flows")]
    EmptyFlows,
    /// A value that parses but makes no sense (e.g. a non-positive deceleration).
    #[error("invalid value: {0}")]
    Invalid(String),
    /// A setting this simulator does not implement.
    #[error("unsupported: {0}")]
    Unsupported(String),
}

impl fmt::Display for LoadError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.place.is_empty() {
            write!(f, "{}: {}", self.file, self.kind)
        } else {
            write!(f, "{}: at {}: {}", self.file, self.place, self.kind)
        }
    }
}

/// The message already holds the kind and its cause (the JSON error, the IO error), so no
/// source is chained: a caller that prints the chain (`{:#}`) shows each once.
impl std::error::Error for LoadError {}

impl LoadError {
    /// An error at `place` in `file`.
    pub fn new(file: &str, place: impl Into<String>, kind: LoadErrorKind) -> Self {
        LoadError {
            file: file.to_string(),
            place: place.into(),
            kind,
        }
    }
}

/// Parses `text` as `T`, turning a failure into a [`LoadError`] with the JSON path.
pub(crate) fn parse_json<T: serde::de::DeserializeOwned>(
    text: &str,
    file: &str,
) -> Result<T, LoadError> {
    let mut de = serde_json::Deserializer::from_str(text);
    let value: T = serde_path_to_error::deserialize(&mut de).map_err(|e| {
        let place = e.path().to_string();
        let place = if place == "." { String::new() } else { place };
        LoadError::new(file, place, LoadErrorKind::Json(e.into_inner()))
    })?;
    de.end()
        .map_err(|e| LoadError::new(file, "", LoadErrorKind::Json(e)))?;
    Ok(value)
}

/// A controller's phase request that the signal refuses.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SignalError {
    /// No signalised intersection with this index.
    #[error("no signal with index {index} (there are {count})")]
    NoSuchSignal {
        /// The index given.
        index: usize,
        /// How many signals exist.
        count: usize,
    },
    /// A clearance phase (the benchmark's phase 0): the signal inserts it itself.
    #[error("signal {signal:?}: phase {phase} is a clearance phase and cannot be requested")]
    ClearancePhase {
        /// The intersection id.
        signal: String,
        /// The phase requested.
        phase: usize,
    },
    /// The roadnet defines fewer phases.
    #[error("signal {signal:?}: phase {phase} out of range (the roadnet defines {num_phases})")]
    PhaseOutOfRange {
        /// The intersection id.
        signal: String,
        /// The phase asked for.
        phase: usize,
        /// Phases defined.
        num_phases: usize,
    },
    /// The world runs the roadnet's own plan: no request changes a phase (as CityFlow's
    /// `set_tl_phase` with `rlTrafficLight` false).
    #[error("signal {signal:?}: the world runs the roadnet's own plan, which takes no requests")]
    RoadnetPlan {
        /// The intersection id.
        signal: String,
    },
}

/// Why no controller takes a signalised intersection (it runs its own plan).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("intersection {intersection:?} has nothing for a controller to decide: {reason}")]
pub struct LayoutError {
    /// The intersection id.
    pub intersection: String,
    /// What does not fit.
    pub reason: String,
}
