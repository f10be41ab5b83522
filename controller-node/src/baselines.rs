//! The non-learning baselines of the FuzzyLight paper, on the reference 15 s decision protocol
//! (CITYFLOW_MODEL.md, "Reference protocol"): FixedTime, MaxPressure, Efficient-MP and
//! Advanced-MP. Pure decision code: features and the signal's status in, a phase request out.

use fuzzylight_proto::{Features, Header, PhaseIndex, PhaseRequest, SensorLayout, SignalStatus};
use serde::{Deserialize, Serialize};

/// Which baseline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum BaselineKind {
    /// The layout's greens in turn (1→2→3→4 on the benchmark), switching when the current
    /// green has lasted the fixed time.
    FixedTime,
    /// Argmax of the phase pressure (own waiting minus the downstream sum).
    MaxPressure,
    /// Argmax of the efficient pressure (own waiting minus the downstream mean).
    EfficientMp,
    /// Efficient pressure, but keep the current phase while its running vehicles outnumber
    /// every phase's pressure.
    AdvancedMp,
}

impl BaselineKind {
    /// All baselines, in the order results tables list them.
    pub const ALL: [BaselineKind; 4] = [
        Self::FixedTime,
        Self::MaxPressure,
        Self::EfficientMp,
        Self::AdvancedMp,
    ];

    /// The command-line name (`fixed-time`, `max-pressure`, `efficient-mp`, `advanced-mp`).
    pub fn name(self) -> &'static str {
        match self {
            Self::FixedTime => "fixed-time",
            Self::MaxPressure => "max-pressure",
            Self::EfficientMp => "efficient-mp",
            Self::AdvancedMp => "advanced-mp",
        }
    }
}

/// Tunables of the baselines (defaults: the reference protocol).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BaselineConfig {
    /// FixedTime switches at a decision point once the green has lasted this many steps.
    pub fixed_time_steps: u32,
}

impl Default for BaselineConfig {
    fn default() -> Self {
        Self {
            fixed_time_steps: 15,
        }
    }
}

/// The fixed plan a controller runs while its sensor data is gone: FixedTime, which reads
/// only the signal's status.
#[derive(Debug, Clone)]
pub struct FallbackPlan(Baseline);

impl FallbackPlan {
    /// The plan of an intersection with `layout`.
    pub fn new(config: BaselineConfig, layout: &SensorLayout) -> Self {
        Self(Baseline::new(BaselineKind::FixedTime, config, layout))
    }

    /// The request at `step` on `status` (its intersection and time).
    pub fn request(&mut self, step: u64, status: &SignalStatus) -> PhaseRequest {
        let header = Header {
            intersection: status.header.intersection,
            seq: step,
            sim_time: status.header.sim_time,
            epoch: 0,
        };
        let no_data = Features {
            header,
            waiting: Vec::new(),
            running: Vec::new(),
            pressure: Vec::new(),
            efficient_pressure: Vec::new(),
        };
        PhaseRequest {
            header,
            phase: self.0.decide(&no_data, status),
            green: None,
        }
    }
}

/// One intersection's baseline controller.
#[derive(Debug, Clone)]
pub struct Baseline {
    kind: BaselineKind,
    config: BaselineConfig,
    phase_lanes: Vec<Vec<u8>>,
    /// The roadnet index of each of the layout's greens, in cycle order.
    phases: Vec<PhaseIndex>,
    decided_once: bool,
}

impl Baseline {
    /// A controller for an intersection with `layout` (its green phases and their lanes).
    pub fn new(kind: BaselineKind, config: BaselineConfig, layout: &SensorLayout) -> Self {
        Self {
            kind,
            config,
            phase_lanes: layout.phases.iter().map(|p| p.lanes.clone()).collect(),
            phases: layout.phases.iter().map(|p| PhaseIndex(p.index)).collect(),
            decided_once: false,
        }
    }

    /// The roadnet phase of the best score (the first on ties).
    fn best(&self, scores: &[f64]) -> PhaseIndex {
        self.phases[usize::from(argmax(scores).0 - 1)]
    }

    /// Which baseline this is.
    pub fn kind(&self) -> BaselineKind {
        self.kind
    }

    /// Decides the phase for the next 15 s window from the features and the signal's status.
    /// Non-finite feature values count as 0, so a corrupted message cannot produce a NaN
    /// argmax; a features message of the wrong size is treated the same way lane by lane.
    pub fn decide(&mut self, features: &Features, signal: &SignalStatus) -> PhaseIndex {
        let first = !self.decided_once;
        self.decided_once = true;
        match self.kind {
            BaselineKind::FixedTime => {
                if signal.in_clearance {
                    signal.requested
                } else if signal.elapsed_steps >= self.config.fixed_time_steps {
                    let k = self.phases.iter().position(|&p| p == signal.current_green);
                    self.phases[k.map_or(0, |k| (k + 1) % self.phases.len())]
                } else {
                    signal.current_green
                }
            }
            BaselineKind::MaxPressure => self.best(&self.scores(&features.pressure)),
            BaselineKind::EfficientMp => self.best(&self.scores(&features.efficient_pressure)),
            BaselineKind::AdvancedMp => {
                let pressure = self.scores(&features.efficient_pressure);
                if first {
                    return self.best(&pressure);
                }
                let running = self.scores(&features.running);
                let max_pressure = pressure.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                let current = self.phases.iter().position(|&p| p == signal.current_green);
                match current.and_then(|k| running.get(k)) {
                    Some(&d) if d >= max_pressure => signal.current_green,
                    _ => self.best(&pressure),
                }
            }
        }
    }

    /// Per phase: the sum of `values` over the lanes it serves, in lane-list order.
    fn scores(&self, values: &[f64]) -> Vec<f64> {
        let get = |lane: &u8| {
            let v = values.get(usize::from(*lane)).copied().unwrap_or(0.0);
            if v.is_finite() { v } else { 0.0 }
        };
        self.phase_lanes
            .iter()
            .map(|lanes| match lanes.split_first() {
                Some((first, rest)) => rest.iter().fold(get(first), |s, l| s + get(l)),
                None => 0.0,
            })
            .collect()
    }
}

/// The phase (1-based) with the largest score, the first (lowest) on ties.
pub(crate) fn argmax(scores: &[f64]) -> PhaseIndex {
    let mut best = 0;
    for (k, &s) in scores.iter().enumerate() {
        if s > scores[best] {
            best = k;
        }
    }
    PhaseIndex(best as u8 + 1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::layout;
    use fuzzylight_proto::Header;

    fn features(pressure: [f64; 12], running: [f64; 12]) -> Features {
        Features {
            header: Header::default(),
            waiting: vec![0.0; 12],
            running: running.to_vec(),
            pressure: pressure.to_vec(),
            efficient_pressure: pressure.to_vec(),
        }
    }

    fn status(current: u8, in_clearance: bool, requested: u8, elapsed: u32) -> SignalStatus {
        SignalStatus {
            header: Header::default(),
            current_green: PhaseIndex(current),
            in_clearance,
            requested: PhaseIndex(requested),
            elapsed_steps: elapsed,
        }
    }

    #[test]
    fn fixed_time_cycles_after_fifteen_steps_and_keeps_pending_requests() {
        let mut b = Baseline::new(
            BaselineKind::FixedTime,
            BaselineConfig::default(),
            &layout(),
        );
        let f = features([0.0; 12], [0.0; 12]);
        assert_eq!(b.decide(&f, &status(1, false, 1, 14)), PhaseIndex(1));
        assert_eq!(b.decide(&f, &status(1, false, 1, 15)), PhaseIndex(2));
        assert_eq!(b.decide(&f, &status(4, false, 4, 25)), PhaseIndex(1));
        assert_eq!(b.decide(&f, &status(2, true, 3, 2)), PhaseIndex(3));
    }

    #[test]
    fn max_pressure_takes_the_argmax_first_on_ties() {
        let mut b = Baseline::new(
            BaselineKind::MaxPressure,
            BaselineConfig::default(),
            &layout(),
        );
        let mut p = [0.0; 12];
        p[6] = 2.0; // N left
        p[9] = 1.5; // S left → phase 4 scores 3.5
        p[1] = 3.5; // W through → phase 1 scores 3.5 as well: tie → phase 1
        assert_eq!(
            b.decide(&features(p, [0.0; 12]), &status(2, false, 2, 15)),
            PhaseIndex(1)
        );
        p[1] = 3.0;
        assert_eq!(
            b.decide(&features(p, [0.0; 12]), &status(2, false, 2, 15)),
            PhaseIndex(4)
        );
        p[1] = f64::NAN;
        assert_eq!(
            b.decide(&features(p, [0.0; 12]), &status(2, false, 2, 15)),
            PhaseIndex(4)
        );
    }

    #[test]
    fn advanced_mp_keeps_the_phase_while_running_vehicles_dominate() {
        let mut b = Baseline::new(
            BaselineKind::AdvancedMp,
            BaselineConfig::default(),
            &layout(),
        );
        let mut p = [0.0; 12];
        p[7] = 4.0; // phase 2 has the pressure
        let mut r = [0.0; 12];
        r[1] = 2.0;
        r[4] = 2.0; // phase 1 has 4 running vehicles
        // first decision: argmax P regardless of running vehicles
        assert_eq!(
            b.decide(&features(p, r), &status(1, false, 1, 0)),
            PhaseIndex(2)
        );
        // afterwards: D(current = 1) = 4 >= max P = 4 → keep
        assert_eq!(
            b.decide(&features(p, r), &status(1, false, 1, 15)),
            PhaseIndex(1)
        );
        r[4] = 1.0;
        assert_eq!(
            b.decide(&features(p, r), &status(1, false, 1, 15)),
            PhaseIndex(2)
        );
    }
}
