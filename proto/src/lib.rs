//! Every type that crosses a process boundary in FuzzyLight edge, its wire encoding, and the
//! deterministic sensing matrix of the sensor–controller handshake.
//!
//! Terminology:
//! - **intersection**: a signalised junction, identified by [`IntersectionId`] (its index in the
//!   scenario's signal order) and named in its [`SensorLayout`].
//! - **entering lane** / **exiting lane**: the lanes flowing into / out of an intersection, any
//!   number of them, in its layout's order (on the benchmark's shape: 12 each, W, E, N, S
//!   approach × lane 0 (left), 1 (through), 2 (right)). A [`LaneIndex`] below the layout's `n`
//!   entering lanes is an entering lane, the rest exiting lanes.
//! - **detection**: one vehicle seen by the detector: lane, distance to the stop line, speed.
//! - **X**: the sparse vehicle matrix (n entering lanes × m cells); **y = A·X** the measurement.
//! - **epoch**: one handshake's lifetime; every measurement carries its epoch and the
//!   fingerprint of A, so a receiver can reject data made with another matrix.
//! - **features**: the per-lane values the non-learning baselines read (waiting and running
//!   counts, pressures), computed by the sensor and sent over the same link as y.
//!
//! - **recording**: a versioned, append-only file of detections, sensor messages as received,
//!   statuses and decisions ([`recording`]: the byte format only; files are written above).
//!
//! Nothing here does IO. Encoding is postcard behind a one-byte protocol version
//! ([`codec`]); decoding never panics.

pub mod auth;
pub mod codec;
pub mod envelope;
pub mod ids;
pub mod input;
pub mod layout;
pub mod lockstep;
pub mod matrix;
pub mod messages;
pub mod noise;
pub mod recording;
pub mod stream;
pub mod time_mode;
pub mod topics;
pub mod vehicles;

pub use auth::{Admitted, AuthError, Gate, Key, MessageKey, ReplayWindow};
pub use codec::{
    DecodeError, MAX_MESSAGE_BYTES, PROTOCOL_VERSION, decode, decode_message, encode,
    encode_message, encode_plain,
};
pub use envelope::{Envelope, Sealed};
pub use ids::{IntersectionId, LaneIndex, PhaseIndex, Seconds};
pub use layout::{LaneGeometry, LayoutPhase, SensorLayout};
pub use matrix::{MatrixError, MatrixSpec, SensingMatrix};
pub use messages::{
    Detection, Detections, Features, HandshakeReply, HandshakeRequest, Header, Measurement,
    Message, PhaseRequest, SignalStatus,
};
pub use noise::{NoiseModel, NoiseParseError};
pub use stream::{StreamKind, UnknownStream};
pub use time_mode::{TimeMode, UnknownTimeMode};
pub use vehicles::VehicleMatrix;
