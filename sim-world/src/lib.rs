//! A CityFlow-compatible microscopic traffic simulator (with CityFlow's lane-change model on request): roadnet and flow loading, dynamics, signals with clearance, metrics.
//!
//! It ports CityFlow's engine (`/work/shared/docs/CITYFLOW_MODEL.md`) rule by rule, quirks
//! included, so that runs reproduce the reference engine's traces and benchmark numbers.
//!
//! # Terminology
//! - **drivable**: a lane or a lane link; vehicles move along drivables. Numbered lanes first,
//!   then lane links.
//! - **lane**: one lane of a road, `<roadId>_<index>`; index 0 is the innermost (leftmost).
//! - **roadLink**: one movement (straight, left, right) from a road to a road at an
//!   intersection; a phase turns roadLinks green.
//! - **lane link**: a drivable of a roadLink from one lane to one lane, `<lane>_TO_<lane>`.
//! - **cross**: the conflict point of two lane links of one intersection.
//! - **signal**: a non-virtual intersection a controller takes (one with something to decide,
//!   [`junction`]); its index is its rank among them in file order. The others run their own
//!   plan ([`World::uncontrolled`]).
//! - **phase**: an index into the roadnet's `lightphases`; green or clearance by
//!   [`junction`]'s rule (the benchmark's phase 0 is its clearance phase).
//! - **clearance**: the clearance phases a signal shows between two greens, the last for
//!   `clearance_steps` ([`SignalPlan`]).
//! - **waiting buffer**: the queue of vehicles that have a route but have not entered their
//!   first lane yet.
//! - **log-ATT**: the benchmark's travel time, measured on entering lanes only (§1.13).
//! - **engine ATT**: CityFlow's `get_average_travel_time`.
//!
//! The static map ([`roadnet::RoadNet`]) is built once; the mutable state lives in
//! [`engine::Engine`]; [`World`] is the public face.
pub mod api;
pub mod config;
pub mod convert;
pub mod cxx;
pub mod data;
pub mod engine;
pub mod error;
pub mod event_log;
pub mod files;
pub mod fixed_plan;
pub mod flow;
pub mod frame_ring;
pub mod geometry;
pub mod junction;
pub mod layout;
pub mod live;
pub mod metrics;
#[cfg(feature = "node")]
pub mod node;
pub mod observation;
pub mod replay;
pub mod report;
pub mod roadnet;
pub mod route;
pub mod scenario;
pub mod signal;
pub mod signal_side;
pub mod source;
pub mod spat;
pub mod vehicle;
pub mod world;

pub use engine::StepPart;
pub use error::{LayoutError, LoadError, LoadErrorKind, SignalError};
pub use files::read_text;
pub use junction::{Junction, JunctionMovement, JunctionPhase, LaneInfo, PhaseKind};
pub use layout::{IntersectionLayout, JunctionReport};
pub use metrics::{BadStateHash, Metrics, StateHash};
pub use observation::{IntersectionObservation, LaneObservation, VehicleObservation};
pub use report::WorldReport;
pub use signal::{PhaseTiming, SignalConfig, SignalPlan, SignalState, Termination};
pub use signal_side::{
    Command, PlanReason, Refusal, SignalCounts, SignalEvent, SignalSideConfig, SignalSides,
};
pub use source::{Scenario, SourceError};
pub use world::snapshot_file;
pub use world::{GeometryReport, LaneGeometry, LinkGeometry, VehicleSnapshot, World, WorldOptions};
