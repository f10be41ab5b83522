//! Every integration test of fuzzylight-sim-world, in one test binary; `common` holds what
//! they share (the data files through `data::require`, the conformance plan).

mod benchmark;
mod common;
mod compressed;
mod conformance;
mod errors;
mod foreign;
mod junctions;
mod lane_change;
mod scenarios;
mod signals;
mod spat;
