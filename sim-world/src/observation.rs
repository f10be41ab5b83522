//! What a detector at an intersection sees: per watched lane the vehicles front first with distance, distance to the stop line and speed, and the waiting count.

/// One vehicle on a watched lane.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct VehicleObservation {
    /// Distance x along the lane.
    pub distance: f64,
    /// `L − x`.
    pub to_stop_line: f64,
    /// Speed.
    pub speed: f64,
}

/// One watched lane.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct LaneObservation {
    /// Vehicles on the lane (not on links), front first.
    pub vehicles: Vec<VehicleObservation>,
    /// Vehicles with speed < 0.1 m/s.
    pub waiting: u32,
}

/// The observation of one intersection after a step.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct IntersectionObservation {
    /// Engine time.
    pub time: f64,
    /// The 12 entering lanes, in layout order.
    pub entering: Vec<LaneObservation>,
    /// The 12 exiting lanes, in layout order.
    pub exiting: Vec<LaneObservation>,
}
