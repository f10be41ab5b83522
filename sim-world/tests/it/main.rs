//! All integration tests of sim-world, in one test binary.

mod benchmark;
mod common;
mod compressed;
mod conformance;
mod errors;
mod scenarios;
mod signals;
