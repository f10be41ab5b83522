//! The noisy link between a sensor and its controller: value noise on what crosses it, and
//! link faults (loss, delay, jitter/reordering, duplication, disconnection), all seeded.
//!
//! Terminology:
//! - **scale** s: the noise level of `--noise gaussian:S` / `uniform:S` (1.0 is the paper's
//!   "max scale"); y gets σ = s·σ0 (Gaussian) or half-width s·a0 (uniform), σ0 = a0 = 1, and
//!   baseline features get s · `feature_sigma_per_scale` (7 by default) ([`noise`]).
//! - **key**: (run seed, intersection, stream kind, sequence number) of one message
//!   ([`keyed::DrawKey`]); every random choice about a message comes from a fresh ChaCha8
//!   stream seeded by a hash of its key, so the same message meets the same noise and the same
//!   faults in any process and any order.
//! - **link**: a pure state machine `push(now, key, item)` / `pop_ready(now)` over a payload
//!   type ([`link::Link`]); it never looks at a clock itself.
//!
//! Nothing here does IO; the channel-sim binary wires these to zenoh.

pub mod keyed;
pub mod link;
#[cfg(feature = "node")]
pub mod node;
pub mod noise;
pub mod relay;

pub use fuzzylight_proto::noise::{A0, NoiseModel, NoiseParseError, SIGMA0};
pub use keyed::DrawKey;
pub use link::{Fate, Link, LinkConfig, LinkError, LinkStats, Window};
pub use noise::{FEATURE_SIGMA_PER_SCALE, Noise, NoiseConfig, NoiseConfigError};
pub use relay::{Relay, RelayError, RelayStats, Relayed};
