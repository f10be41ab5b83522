//! The world node's final report: the run's [`Metrics`] (the keys of `fuzzylight bench
//! --json`, flattened) and the deployment's own counts. Plain data, no IO: the world node
//! prints it and the launcher reads it back (fuzzylight-deploy's `DeploymentReport` embeds it).

use fuzzylight_proto::TimeMode;
use serde::{Deserialize, Serialize};

use crate::metrics::Metrics;

/// What a run of the world node measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WorldReport {
    /// Scenario name (`city1-default` or the flow file's stem).
    pub scenario: String,
    /// World seed.
    pub seed: u32,
    /// The run's metrics at the end (with the state hash).
    #[serde(flatten)]
    pub metrics: Metrics,
    /// Phase requests applied (controllers' and the signals' own fixed plan).
    pub decisions: u64,
    /// Wall-clock time of the episode (s), from step 0.
    pub wall_seconds: f64,
    /// `lockstep` or `realtime`.
    pub mode: TimeMode,
    /// False when the run was stopped before its last step.
    pub completed: bool,
    /// Lockstep: due answers that did not arrive before the step deadline.
    pub missed_deadlines: u64,
    /// Lockstep: times a step's inputs were sent again while an answer was missing.
    pub retransmissions: u64,
    /// Times a signal switched to its own fixed plan (controller gone or silent).
    pub signal_fallbacks: u64,
    /// Phase requests the signals' own fixed plan made.
    pub signal_fallback_decisions: u64,
    /// Times controllers entered their fallback (sensor data gone or stale), as they report.
    pub controller_fallbacks: u64,
    /// Decisions controllers took by their fixed plan, as they report.
    pub controller_fallback_decisions: u64,
    /// Phase requests the world refused (bad phase, wrong intersection) or could not decode.
    pub rejected_requests: u64,
    /// Messages the controllers rejected (sensor data and, keyed, signal status), as they report.
    pub controller_rejected: u64,
    /// Detections left out of full iceoryx2 frames.
    pub truncated_detections: u64,
    /// Lockstep: median wall time from writing a due step's detections to receiving its
    /// controller's answer (detector feed → sensor → channel → controller → world), ms.
    pub answer_p50_ms: f64,
    /// Lockstep: 99th percentile of the same, ms.
    pub answer_p99_ms: f64,
}

impl WorldReport {
    /// A report of nothing yet: every count zero.
    pub fn new(scenario: String, seed: u32, mode: TimeMode) -> Self {
        Self {
            scenario,
            seed,
            metrics: Metrics::default(),
            decisions: 0,
            wall_seconds: 0.0,
            mode,
            completed: false,
            missed_deadlines: 0,
            retransmissions: 0,
            signal_fallbacks: 0,
            signal_fallback_decisions: 0,
            controller_fallbacks: 0,
            controller_fallback_decisions: 0,
            rejected_requests: 0,
            controller_rejected: 0,
            truncated_detections: 0,
            answer_p50_ms: 0.0,
            answer_p99_ms: 0.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::StateHash;

    #[test]
    fn the_metrics_are_flat_and_the_hash_is_hex() {
        let mut r = WorldReport::new("s".into(), 3, TimeMode::Realtime);
        r.metrics.log_att = 1.5;
        r.metrics.state_hash = StateHash(0x50784627f855f64f);
        let v = serde_json::to_value(&r).unwrap();
        assert_eq!(v["log_att"], 1.5);
        assert_eq!(v["state_hash"], "50784627f855f64f");
        assert_eq!(v["mode"], "realtime");
        assert!(v.get("metrics").is_none());
        let back: WorldReport = serde_json::from_value(v).unwrap();
        assert_eq!(back, r);
    }

    #[test]
    fn state_hashes_are_sixteen_lower_case_hex_digits() {
        assert_eq!(StateHash(0xab).to_string(), "00000000000000ab");
        assert_eq!("00000000000000ab".parse(), Ok(StateHash(0xab)));
        assert!("ab".parse::<StateHash>().is_err());
        assert!("+000000000000000".parse::<StateHash>().is_err());
        assert!(serde_json::from_str::<StateHash>("5798461657723565647").is_err());
    }
}
