//! The per-lane features the non-learning baselines read, computed from detections the way the
//! reference protocol defines them (CITYFLOW_MODEL.md, "Reference protocol"): waiting counts,
//! MaxPressure and Efficient-MP pressures, and Advanced-MP's effective running vehicles.

use fuzzylight_proto::{Detection, Features, Header, SensorLayout};
use serde::{Deserialize, Serialize};

/// How features are computed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FeatureConfig {
    /// A vehicle is waiting when its speed is strictly below this (m/s).
    pub waiting_speed: f64,
    /// Advanced-MP's running range: a vehicle counts when its distance along the lane is at
    /// least `road_length − running_range` (the reference code measures from the untrimmed road
    /// length, so this is 152 m from the stop line on boundary approaches and 137 m on
    /// interior ones with the default 167 m).
    pub running_range: f64,
    /// Advanced-MP's running count leaves out vehicles at or below this speed (m/s).
    pub running_speed: f64,
}

impl Default for FeatureConfig {
    fn default() -> Self {
        Self {
            waiting_speed: 0.1,
            running_range: 167.0,
            running_speed: 0.1,
        }
    }
}

/// Computes the features of one intersection from its detections.
///
/// Detections on lanes outside the layout or with non-finite values are ignored (a detector
/// glitch must not sink the decision); the layout must be [`SensorLayout::validate`]d.
pub fn compute_features(
    header: Header,
    detections: &[Detection],
    layout: &SensorLayout,
    cfg: &FeatureConfig,
) -> Features {
    let shares = movement_shares(layout);
    compute_features_with(header, detections, layout, &shares, cfg)
}

/// [`compute_features`] with the layout's [`movement_shares`] computed once beforehand (a
/// sensor computes them when it gets its layout, not per message).
pub fn compute_features_with(
    header: Header,
    detections: &[Detection],
    layout: &SensorLayout,
    shares: &[u32],
    cfg: &FeatureConfig,
) -> Features {
    let lanes = layout.entering.len();
    let exiting = layout.exiting.len();
    let mut waiting_in = vec![0u32; lanes];
    let mut waiting_out = vec![0u32; exiting];
    let mut running = vec![0u32; lanes];
    for d in detections {
        if !d.to_stop_line.is_finite() || !d.speed.is_finite() {
            continue;
        }
        let lane = usize::from(d.lane.0);
        if lane < lanes {
            if d.speed < cfg.waiting_speed {
                waiting_in[lane] += 1;
            }
            let geometry = &layout.entering[lane];
            let along = geometry.length - d.to_stop_line;
            if along >= geometry.road_length - cfg.running_range && d.speed > cfg.running_speed {
                running[lane] += 1;
            }
        } else if lane < lanes + exiting && d.speed < cfg.waiting_speed {
            waiting_out[lane - lanes] += 1;
        }
    }
    let mut pressure = Vec::with_capacity(lanes);
    let mut efficient = Vec::with_capacity(lanes);
    for (lane, down) in layout.downstream.iter().enumerate() {
        let downstream: u32 = down.iter().map(|&k| waiting_out[usize::from(k)]).sum();
        let own = f64::from(waiting_in[lane]);
        let share = f64::from(shares.get(lane).copied().unwrap_or(1).max(1));
        pressure.push(own - f64::from(downstream) / share);
        // A lane that leads nowhere (no downstream lane) has no downstream mean to subtract.
        let mean = if down.is_empty() {
            0.0
        } else {
            f64::from(downstream) / down.len() as f64
        };
        efficient.push(own - mean / share);
    }
    Features {
        header,
        waiting: waiting_in.iter().map(|&w| f64::from(w)).collect(),
        running: running.iter().map(|&r| f64::from(r)).collect(),
        pressure,
        efficient_pressure: efficient,
    }
}

/// Per entering lane: how many lanes share its movement ([`SensorLayout::lane_movements`]),
/// itself included. A phase's pressure counts a movement's downstream queue once, so each of
/// its lanes subtracts its share; on the benchmark's shape every share is 1.
pub fn movement_shares(layout: &SensorLayout) -> Vec<u32> {
    let movements = layout.lane_movements();
    movements
        .iter()
        .map(|m| movements.iter().filter(|k| *k == m).count().max(1) as u32)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use fuzzylight_proto::{LaneGeometry, LaneIndex};

    fn layout() -> SensorLayout {
        // One road per lane: every lane its own movement, as on the benchmark.
        let lane = |i: usize, road_length: f64| LaneGeometry {
            lane_id: format!("road{i}_0"),
            length: road_length - 15.0,
            road_length,
        };
        SensorLayout {
            name: "intersection_1_1".into(),
            entering: (0..12).map(|i| lane(i, 400.0)).collect(),
            exiting: (0..12).map(|i| lane(i + 12, 800.0)).collect(),
            downstream: (0..12)
                .map(|i| {
                    let r = ((i / 3 + 1) % 4 * 3) as u8;
                    vec![r, r + 1, r + 2]
                })
                .collect(),
            phases: SensorLayout::benchmark_phases(&SensorLayout::BENCHMARK_PHASE_LANES),
        }
    }

    fn det(lane: u8, to_stop_line: f64, speed: f64) -> Detection {
        Detection {
            lane: LaneIndex(lane),
            to_stop_line,
            speed,
        }
    }

    #[test]
    fn waiting_and_pressures_follow_the_reference_definitions() {
        let l = layout();
        l.validate().unwrap();
        // lane 1 (W through) leads to exiting lanes 3..6; put 2 waiting there and 3 at lane 1.
        let dets = vec![
            det(1, 0.5, 0.0),
            det(1, 8.0, 0.05),
            det(1, 16.0, 0.09),
            det(1, 40.0, 5.0), // moving: not waiting
            det(1, 60.0, 0.1), // exactly 0.1: not waiting (strict)
            det(15, 300.0, 0.0),
            det(16, 200.0, 0.0),
        ];
        let f = compute_features(Header::default(), &dets, &l, &FeatureConfig::default());
        assert_eq!(f.waiting[1], 3.0);
        assert_eq!(f.pressure[1], 1.0);
        assert!((f.efficient_pressure[1] - (3.0 - 2.0 / 3.0)).abs() < 1e-6);
        assert_eq!(f.waiting.iter().sum::<f64>(), 3.0);
    }

    #[test]
    fn lanes_of_one_movement_share_its_downstream_queue() {
        // Lanes 0 and 1 of road `w` both go straight on to exiting lanes 0..3 (a three-way
        // junction's through lanes); lane 2 of `w` turns right; lane 3 (road `s`) also ends
        // in 0..3 but is another movement.
        let lane = |id: &str| LaneGeometry {
            lane_id: id.into(),
            length: 385.0,
            road_length: 400.0,
        };
        let mut l = layout();
        l.entering = ["w_0", "w_1", "w_2", "s_0"].map(lane).to_vec();
        l.exiting = ["e_0", "e_1", "e_2", "n_0"].map(lane).to_vec();
        l.downstream = vec![vec![0, 1, 2], vec![0, 1, 2], vec![3], vec![0, 1, 2]];
        l.phases = SensorLayout::benchmark_phases(&[[0, 1], [2, 3]]);
        assert_eq!(movement_shares(&l), [2, 2, 1, 1]);
        // 3 + 1 waiting on the through lanes, 2 waiting downstream.
        let dets = vec![
            det(0, 1.0, 0.0),
            det(0, 9.0, 0.0),
            det(0, 17.0, 0.0),
            det(1, 1.0, 0.0),
            det(4, 1.0, 0.0),
            det(5, 1.0, 0.0),
        ];
        let f = compute_features(Header::default(), &dets, &l, &FeatureConfig::default());
        // The movement's pressure: 4 waiting minus its 2 downstream once.
        assert_eq!(f.pressure[0] + f.pressure[1], 2.0);
        assert_eq!(f.pressure[3], -2.0);
        let mean = 2.0 / 3.0;
        assert!((f.efficient_pressure[0] + f.efficient_pressure[1] - (4.0 - mean)).abs() < 1e-12);
    }

    #[test]
    fn running_range_is_measured_from_the_untrimmed_road_length() {
        let l = layout();
        // length 385, road 400: range starts at x = 233, i.e. 152 m from the stop line.
        let dets = vec![
            det(0, 151.9, 5.0), // inside
            det(0, 152.1, 5.0), // outside
            det(0, 10.0, 0.1),  // inside but not running (speed <= 0.1)
            det(0, 10.0, 0.11), // inside and running
        ];
        let f = compute_features(Header::default(), &dets, &l, &FeatureConfig::default());
        assert_eq!(f.running[0], 2.0);
    }

    #[test]
    fn garbage_detections_are_ignored() {
        let l = layout();
        let dets = vec![
            det(200, 1.0, 0.0),
            det(0, f64::NAN, 0.0),
            det(0, 1.0, f64::INFINITY),
        ];
        let f = compute_features(Header::default(), &dets, &l, &FeatureConfig::default());
        assert!(
            f.waiting
                .iter()
                .chain(&f.running)
                .chain(&f.pressure)
                .all(|&v| v == 0.0)
        );
    }
}
