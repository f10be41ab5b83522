//! Shared helpers of the integration tests: where the datasets and conformance files are.

#![allow(dead_code)]

use std::path::PathBuf;

use fuzzylight_sim_world::data::{self, Dataset};
use fuzzylight_sim_world::{SignalConfig, World, WorldOptions};

/// A conformance file (`rel` names the plain file, e.g. `cityflow/series_jinan1_fixed30y5.csv`)
/// through [`data::require`]: `None` (SKIPPED) when missing, a panic under `CI=true`.
pub fn conformance(rel: &str, what: &str) -> Option<PathBuf> {
    data::require(data::conformance_file(rel), what)
}

/// A benchmark dataset's roadnet and flow files through [`data::require`].
pub fn dataset(d: Dataset) -> Option<(PathBuf, PathBuf)> {
    d.require()
}

/// JiNan1 with `signal` (the default world options otherwise); `None` (SKIPPED) when its
/// files are missing, a panic under `CI=true`.
pub fn jinan1(signal: SignalConfig) -> Option<World> {
    let (r, f) = dataset(Dataset::JiNan1)?;
    let options = WorldOptions {
        signal,
        ..WorldOptions::default()
    };
    Some(World::from_files(&r, &f, options).unwrap())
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
