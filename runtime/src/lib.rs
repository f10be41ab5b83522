//! What every FuzzyLight node process shares: layered configuration, zenoh sessions,
//! presence (liveliness), shutdown on SIGTERM/SIGINT, tracing, rate-limited warnings, and the
//! iceoryx2 detector channel of one host.
//!
//! Terminology:
//! - **scope**: the name of one deployment; every key starts with `fuzzylight/<scope>/`
//!   ([`fuzzylight_proto::topics`]).
//! - **session**: one zenoh session per process ([`session`]); tests and the launcher use
//!   explicit `tcp/127.0.0.1:<port>` endpoints with multicast scouting off.
//! - **presence**: the set of liveliness tokens of a scope ([`presence`]); a killed process
//!   disappears from it within milliseconds, a hung one after the lease.
//! - **detector feed**: the iceoryx2 publish–subscribe service through which a detector source
//!   hands one intersection's detections to its sensor node on the same host ([`detector`]).
//! - **TLS and access control**: `[zenoh.tls]` puts a node's links under TLS with mutual
//!   authentication, `[zenoh.access_control]` makes a router let each certificate CN publish
//!   only its own keys; [`tls::CertAuthority`] makes the certificates ([`tls`]).
//! - **readiness**: READY/WATCHDOG/STOPPING to systemd and a heartbeat file for container
//!   healthchecks ([`notify`]).
//! - **metrics and health**: `/metrics`, `/healthz`, `/readyz` on `metrics.listen`, bounded
//!   ([`http`]); the process's registry ([`metrics`]).
//! - **layered config**: defaults, then a TOML file, then environment, then flags
//!   ([`config`]); unknown keys are errors.
//!
//! Nothing here knows about sensors or controllers: the node crates call it.

pub mod cli;
pub mod config;
pub mod detector;
pub mod files;
pub mod http;
pub mod keys;
pub mod metrics;
pub mod notify;
pub mod ports;
pub mod presence;
pub mod query;
pub mod serve;
pub mod session;
pub mod shutdown;
pub mod telemetry;
#[doc(hidden)]
pub mod testing;
pub mod tls;
pub mod warn;

pub use cli::CommonArgs;
pub use config::{ConfigError, load_config};
pub use session::{ZenohConfig, ZenohMode, open_session};
pub use shutdown::Shutdown;
pub use warn::RateLimited;
