//! Shared helpers of the integration tests: where the datasets and conformance files are.

#![allow(dead_code)]

use std::path::PathBuf;

use fuzzylight_sim_world::data::{self, Dataset};

/// A conformance file (`rel` names the plain file, e.g. `cityflow/series_jinan1_fixed30y5.csv`)
/// through [`data::require`]: `None` (SKIPPED) when missing, a panic under `CI=true`.
pub fn conformance(rel: &str, what: &str) -> Option<PathBuf> {
    data::require(data::conformance_file(rel), what)
}

/// A benchmark dataset's roadnet and flow files through [`data::require`].
pub fn dataset(d: Dataset) -> Option<(PathBuf, PathBuf)> {
    d.require()
}

/// The conformance plan: k = s mod 140, phase 1 + ⌊k/35⌋ if k mod 35 < 30, else 0.
pub fn plan(s: u64) -> usize {
    let k = s % 140;
    if k % 35 < 30 {
        1 + (k / 35) as usize
    } else {
        0
    }
}
