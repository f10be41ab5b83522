//! Shared helpers of the integration tests: where the datasets and conformance files are.

#![allow(dead_code)]

use std::path::PathBuf;

/// `FUZZYLIGHT_DATASETS`, default `<workspace>/../shared/datasets`.
pub fn datasets() -> PathBuf {
    std::env::var_os("FUZZYLIGHT_DATASETS")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/datasets"))
}

/// `FUZZYLIGHT_CONFORMANCE`, default `<workspace>/../shared/conformance`.
pub fn conformance() -> PathBuf {
    std::env::var_os("FUZZYLIGHT_CONFORMANCE")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/conformance")
        })
}

/// The path if it exists; otherwise prints a loud SKIPPED line and returns `None`.
pub fn require(path: PathBuf, what: &str) -> Option<PathBuf> {
    if path.exists() {
        Some(path)
    } else {
        eprintln!("SKIPPED: {what} not found at {}", path.display());
        None
    }
}

/// The JiNan roadnet and a JiNan flow file.
pub fn jinan(flow: &str) -> Option<(PathBuf, PathBuf)> {
    let d = datasets().join("cityflow/jinan_3_4");
    let r = require(d.join("roadnet_3_4.json"), "JiNan roadnet")?;
    let f = require(d.join(flow), "JiNan flow")?;
    Some((r, f))
}

/// The HangZhou roadnet and a HangZhou flow file.
pub fn hangzhou(flow: &str) -> Option<(PathBuf, PathBuf)> {
    let d = datasets().join("cityflow/hangzhou_4_4");
    let r = require(d.join("roadnet_4_4.json"), "HangZhou roadnet")?;
    let f = require(d.join(flow), "HangZhou flow")?;
    Some((r, f))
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
