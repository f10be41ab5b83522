//! The world node's final report: the run's [`Metrics`] (the keys of `fuzzylight bench
//! --json`, flattened) and the deployment's own counts. Plain data, no IO: the world node
//! prints it and the launcher reads it back (fuzzylight-deploy's `DeploymentReport` embeds it).

use fuzzylight_proto::TimeMode;
use serde::{Deserialize, Serialize};

use crate::metrics::Metrics;
use crate::signal_side::SignalCounts;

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
    /// The signal side's counts: decisions, refusals, missed deadlines, fallbacks, and the
    /// controllers' own counts as they report them (flattened).
    #[serde(flatten)]
    pub signals: SignalCounts,
    /// Wall-clock time of the episode (s), from step 0.
    pub wall_seconds: f64,
    /// `lockstep` or `realtime`.
    pub mode: TimeMode,
    /// False when the run was stopped before its last step.
    pub completed: bool,
    /// Lockstep: times a step's inputs were sent again while an answer was missing.
    pub retransmissions: u64,
    /// Detections left out of full iceoryx2 frames.
    pub truncated_detections: u64,
    /// Lockstep: frames of steps between decision rounds sent with a round
    /// (`lockstep.frames_per_round` > 1).
    #[serde(default)]
    pub frames_between_rounds: u64,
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
            signals: SignalCounts::default(),
            wall_seconds: 0.0,
            mode,
            completed: false,
            retransmissions: 0,
            truncated_detections: 0,
            frames_between_rounds: 0,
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
