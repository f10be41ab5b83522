//! The sparse vehicle matrix X (entering lanes × cells of waiting vehicles) built from
//! detections, and the compressed measurement y = A·X the sensor sends.
//!
//! Terms (METHOD.md, Stage 1):
//! - **cell** (slice): `cell` metres of lane, counted from the stop line; cell `j` holds the
//!   fronts at distance `d` with `j ≤ d / cell < j + 1`.
//! - **effective range** `ER`: how far from the stop line the detector is calibrated to see;
//!   `m = ER / cell` cells per lane (160 / 8 = 20 by default).
//! - **X**: `n × m` counts of *waiting* vehicles (speed < [`WAITING_SPEED`]) per lane and cell,
//!   row-major ([`VehicleMatrix`]).
//! - **y = A·X**: `z × m`, row-major `f32`, accumulated in `f64` in a fixed order
//!   ([`measure`]).

use fuzzylight_proto::{Detection, Header, Measurement, SensingMatrix};
use serde::{Deserialize, Serialize};

/// A vehicle slower than this (m/s) is waiting (METHOD.md).
pub const WAITING_SPEED: f64 = 0.1;

/// Geometry of the sparse matrix: how far the detector sees and how long a cell is.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SparseConfig {
    /// Effective range from the stop line, metres (default 160).
    pub effective_range: f64,
    /// Cell length `v_l + safe_l`, metres (default 6 + 2 = 8).
    pub cell: f64,
}

impl Default for SparseConfig {
    fn default() -> Self {
        Self {
            effective_range: 160.0,
            cell: 8.0,
        }
    }
}

/// Why a [`SparseConfig`] or an input is unusable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SparseError {
    /// `effective_range` or `cell` is not a positive finite number.
    #[error("sparse config: {what} = {value} must be a positive finite number of metres")]
    BadLength {
        /// Which field.
        what: &'static str,
        /// The value given.
        value: f64,
    },
    /// `effective_range / cell` is not a whole number of cells in 1..=65535.
    #[error(
        "sparse config: effective_range {effective_range} m / cell {cell} m = {ratio} is not a whole number of cells in 1..=65535"
    )]
    NotWholeCells {
        /// Effective range given.
        effective_range: f64,
        /// Cell length given.
        cell: f64,
        /// Their ratio.
        ratio: f64,
    },
    /// No entering lane, or more lanes than a lane index can name.
    #[error(
        "sparse matrix: {n_lanes} entering and {exiting} exiting lanes asked for, expected at \
         least 1 entering and at most {max} in all"
    )]
    BadLaneCount {
        /// Entering lanes asked for.
        n_lanes: usize,
        /// Exiting lanes asked for.
        exiting: usize,
        /// The most lanes an intersection's layout has.
        max: usize,
    },
}

impl SparseConfig {
    /// Cells per lane `m = ER / cell`, validated to be a whole number ≥ 1 (within a relative
    /// 1e-9, so 160 / 8 and 100 / 0.1 both work).
    pub fn cells(&self) -> Result<usize, SparseError> {
        for (what, value) in [
            ("effective_range", self.effective_range),
            ("cell", self.cell),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(SparseError::BadLength { what, value });
            }
        }
        let ratio = self.effective_range / self.cell;
        let m = ratio.round();
        let whole = (ratio - m).abs() <= 1e-9 * ratio.max(1.0);
        if !whole || m < 1.0 || m > f64::from(u16::MAX) {
            return Err(SparseError::NotWholeCells {
                effective_range: self.effective_range,
                cell: self.cell,
                ratio,
            });
        }
        Ok(m as usize)
    }
}

pub use fuzzylight_proto::VehicleMatrix;

/// What [`build_x`] did with each detection. Every detection lands in exactly one field.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct SparseStats {
    /// Waiting vehicles counted into X.
    pub counted: u32,
    /// On a counted lane and in range but moving (speed ≥ [`WAITING_SPEED`]).
    pub moving: u32,
    /// On an exiting lane (ignored by design).
    pub exiting: u32,
    /// On a lane index beyond the layout's entering and exiting lanes.
    pub unknown_lane: u32,
    /// Front behind the stop line (d < 0) or at/after the effective range (cell ≥ m).
    pub out_of_range: u32,
    /// Distance or speed is NaN or infinite.
    pub non_finite: u32,
}

impl SparseStats {
    /// Detections seen.
    pub fn total(&self) -> u32 {
        self.counted
            + self.moving
            + self.exiting
            + self.unknown_lane
            + self.out_of_range
            + self.non_finite
    }
}

/// Builds X from one instant's detections.
///
/// X has one row per entering lane (`0..n_lanes`, lane indices as the layout numbers them:
/// entering `0..n_lanes`, then `exiting` exiting lanes). It counts waiting vehicles (speed
/// < 0.1 m/s) on entering lanes whose front is at distance `d` (from the real stop line) in
/// cell `j = ⌊d / cell⌋ < m`; on a lane shorter than the effective range the cells beyond its
/// end stay empty. Exiting lanes, unknown lanes, out-of-range and non-finite detections are
/// skipped and counted in the returned [`SparseStats`]. Fails only on a bad config or lane
/// count.
pub fn build_x(
    detections: &[Detection],
    n_lanes: usize,
    exiting: usize,
    cfg: &SparseConfig,
) -> Result<(VehicleMatrix, SparseStats), SparseError> {
    let m = cfg.cells()?;
    let max = usize::from(u8::MAX);
    if n_lanes == 0 || n_lanes + exiting > max {
        return Err(SparseError::BadLaneCount {
            n_lanes,
            exiting,
            max,
        });
    }
    let mut x = VehicleMatrix::zeros(n_lanes, m);
    let mut stats = SparseStats::default();
    for det in detections {
        if !(det.to_stop_line.is_finite() && det.speed.is_finite()) {
            stats.non_finite += 1;
            continue;
        }
        let lane = usize::from(det.lane.0);
        if lane >= n_lanes + exiting {
            stats.unknown_lane += 1;
            continue;
        }
        if lane >= n_lanes {
            stats.exiting += 1;
            continue;
        }
        let j = (det.to_stop_line / cfg.cell).floor();
        if det.to_stop_line < 0.0 || j >= m as f64 {
            stats.out_of_range += 1;
            continue;
        }
        if det.speed >= WAITING_SPEED {
            stats.moving += 1;
            continue;
        }
        x.increment(lane, j as usize);
        stats.counted += 1;
    }
    Ok((x, stats))
}

/// Why y = A·X could not be formed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MeasureError {
    /// A's shape or spec does not fit X.
    #[error(
        "y = A X: A is {a_rows} x {a_cols} for m = {spec_m} cells (epoch {epoch}), X is {x_lanes} x {x_cells}"
    )]
    ShapeMismatch {
        /// Rows of A (z).
        a_rows: usize,
        /// Columns of A (n).
        a_cols: usize,
        /// Cells per lane in A's spec.
        spec_m: usize,
        /// A's epoch.
        epoch: u32,
        /// Lanes of X.
        x_lanes: usize,
        /// Cells of X.
        x_cells: usize,
    },
}

/// `y = A·X`, `z × m` row-major: `y[r·m + j] = Σ_l A[r, l] · X[l, j]`, each sum accumulated
/// in `f64` over `l = 0..n` in order and rounded once to `f32`, so the result is bit-identical
/// on every platform (Rust never contracts to FMA implicitly).
pub fn measure(a: &SensingMatrix, x: &VehicleMatrix) -> Result<Vec<f32>, MeasureError> {
    let (z, n, m) = (a.rows(), a.cols(), x.cells());
    if n != x.lanes() || usize::from(a.spec().m) != m {
        return Err(MeasureError::ShapeMismatch {
            a_rows: z,
            a_cols: n,
            spec_m: usize::from(a.spec().m),
            epoch: a.spec().epoch,
            x_lanes: x.lanes(),
            x_cells: m,
        });
    }
    let entries = a.entries();
    let counts = x.counts();
    let mut y = Vec::with_capacity(z * m);
    for r in 0..z {
        let a_row = &entries[r * n..(r + 1) * n];
        for j in 0..m {
            let mut acc = 0.0f64;
            for (l, &a_rl) in a_row.iter().enumerate() {
                acc += f64::from(a_rl) * f64::from(counts[l * m + j]);
            }
            y.push(acc as f32);
        }
    }
    Ok(y)
}

/// The [`Measurement`] message for X under A: y with A's fingerprint and shape. The header's
/// epoch is set to A's epoch.
pub fn measurement(
    header: Header,
    a: &SensingMatrix,
    x: &VehicleMatrix,
) -> Result<Measurement, MeasureError> {
    let values = measure(a, x)?;
    Ok(Measurement {
        header: Header {
            epoch: a.spec().epoch,
            ..header
        },
        fingerprint: a.fingerprint(),
        z: a.spec().z,
        m: a.spec().m,
        values,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use fuzzylight_proto::{IntersectionId, LaneIndex, MatrixSpec, Seconds};
    use proptest::prelude::*;

    fn det(lane: u8, d: f64, v: f64) -> Detection {
        Detection {
            lane: LaneIndex(lane),
            to_stop_line: d,
            speed: v,
        }
    }

    fn spec(z: u16) -> MatrixSpec {
        MatrixSpec {
            z,
            n: 12,
            m: 20,
            epoch: 5,
            seed: 9,
        }
    }

    #[test]
    fn default_config_has_20_cells() {
        assert_eq!(SparseConfig::default().cells(), Ok(20));
        assert_eq!(
            SparseConfig {
                effective_range: 100.0,
                cell: 0.1
            }
            .cells(),
            Ok(1000)
        );
        assert_eq!(
            SparseConfig {
                effective_range: 8.0,
                cell: 8.0
            }
            .cells(),
            Ok(1)
        );
    }

    #[test]
    fn bad_configs_are_typed_errors() {
        let e = SparseConfig {
            effective_range: 150.0,
            cell: 8.0,
        }
        .cells();
        assert!(matches!(e, Err(SparseError::NotWholeCells { ratio, .. }) if ratio == 18.75));
        let e = SparseConfig {
            effective_range: 4.0,
            cell: 8.0,
        }
        .cells();
        assert!(matches!(e, Err(SparseError::NotWholeCells { .. })));
        let e = SparseConfig {
            effective_range: 160.0,
            cell: 0.0,
        }
        .cells();
        assert_eq!(
            e,
            Err(SparseError::BadLength {
                what: "cell",
                value: 0.0
            })
        );
        let e = SparseConfig {
            effective_range: f64::NAN,
            cell: 8.0,
        }
        .cells();
        assert!(matches!(
            e,
            Err(SparseError::BadLength {
                what: "effective_range",
                ..
            })
        ));
        let e = SparseConfig {
            effective_range: 1e9,
            cell: 1.0,
        }
        .cells();
        assert!(matches!(e, Err(SparseError::NotWholeCells { .. })));
        let cfg = SparseConfig::default();
        assert_eq!(
            build_x(&[], 0, 12, &cfg),
            Err(SparseError::BadLaneCount {
                n_lanes: 0,
                exiting: 12,
                max: 255
            })
        );
        assert_eq!(
            build_x(&[], 200, 56, &cfg),
            Err(SparseError::BadLaneCount {
                n_lanes: 200,
                exiting: 56,
                max: 255
            })
        );
    }

    #[test]
    fn cells_lanes_and_filters() {
        let cfg = SparseConfig::default();
        let dets = [
            det(1, 0.0, 0.0),       // lane 1 cell 0
            det(1, 7.999, 0.05),    // lane 1 cell 0 again
            det(1, 8.0, 0.0),       // lane 1 cell 1
            det(4, 159.99, 0.0),    // lane 4 cell 19
            det(4, 160.0, 0.0),     // out of range (cell 20)
            det(4, -0.5, 0.0),      // behind the stop line
            det(7, 20.0, 0.1),      // moving (speed not < 0.1)
            det(7, 20.0, 5.0),      // moving
            det(13, 3.0, 0.0),      // exiting
            det(23, 3.0, 0.0),      // exiting
            det(11, f64::NAN, 0.0), // non-finite
            det(11, 3.0, f64::INFINITY),
            det(11, -0.0, -0.0), // -0 is the stop line: lane 11 cell 0
        ];
        let (x, stats) = build_x(&dets, 12, 12, &cfg).unwrap();
        assert_eq!((x.lanes(), x.cells()), (12, 20));
        assert_eq!(x.get(1, 0), Some(2));
        assert_eq!(x.get(1, 1), Some(1));
        assert_eq!(x.get(4, 19), Some(1));
        assert_eq!(x.get(11, 0), Some(1));
        assert_eq!(x.total(), 5);
        assert_eq!(
            stats,
            SparseStats {
                counted: 5,
                moving: 2,
                exiting: 2,
                unknown_lane: 0,
                out_of_range: 2,
                non_finite: 2
            }
        );
        assert_eq!(stats.total() as usize, dets.len());

        // With 8 entering and 8 exiting lanes, lane 11 is exiting, 23 is unknown, and lane 7
        // still only moving.
        let (x8, s8) = build_x(&dets, 8, 8, &cfg).unwrap();
        assert_eq!(x8.lanes(), 8);
        assert_eq!((s8.exiting, s8.unknown_lane), (2, 1));
        assert_eq!(x8.total(), 4);
    }

    #[test]
    fn measure_matches_a_direct_product() {
        let a = SensingMatrix::generate(spec(6)).unwrap();
        let mut counts = vec![0u32; 12 * 20];
        counts[3 * 20 + 2] = 1;
        counts[3 * 20 + 3] = 2;
        counts[10 * 20 + 2] = 1;
        let x = VehicleMatrix::from_counts(12, 20, counts).unwrap();
        let y = measure(&a, &x).unwrap();
        assert_eq!(y.len(), 6 * 20);
        for r in 0..6 {
            let a3 = f64::from(a.get(r, 3).unwrap());
            let a10 = f64::from(a.get(r, 10).unwrap());
            assert_eq!(y[r * 20 + 2], (a3 + a10) as f32);
            assert_eq!(y[r * 20 + 3], (2.0 * a3) as f32);
            assert_eq!(y[r * 20], 0.0);
        }
    }

    #[test]
    fn measure_rejects_mismatched_shapes() {
        let a = SensingMatrix::generate(spec(6)).unwrap();
        let e = measure(&a, &VehicleMatrix::zeros(11, 20));
        assert!(matches!(
            e,
            Err(MeasureError::ShapeMismatch { x_lanes: 11, .. })
        ));
        let e = measure(&a, &VehicleMatrix::zeros(12, 19));
        assert!(matches!(
            e,
            Err(MeasureError::ShapeMismatch {
                x_cells: 19,
                spec_m: 20,
                ..
            })
        ));
    }

    #[test]
    fn measurement_carries_fingerprint_and_epoch() {
        let a = SensingMatrix::generate(spec(20)).unwrap();
        let header = Header {
            intersection: IntersectionId(2),
            seq: 9,
            sim_time: Seconds(1.0),
            epoch: 0,
        };
        let msg = measurement(header, &a, &VehicleMatrix::zeros(12, 20)).unwrap();
        assert_eq!(msg.header.epoch, 5);
        assert_eq!(msg.header.seq, 9);
        assert_eq!(msg.fingerprint, a.fingerprint());
        assert_eq!((msg.z, msg.m, msg.values.len()), (20, 20, 400));
        assert!(msg.values.iter().all(|&v| v == 0.0));
    }

    /// Golden: y for a fixed A and X is pinned bit for bit (the f64 accumulation order is
    /// part of the wire contract).
    #[test]
    fn measure_is_bit_pinned() {
        let a = SensingMatrix::generate(spec(20)).unwrap();
        let mut x = VehicleMatrix::zeros(12, 20);
        for l in 0..12 {
            for j in 0..(l % 5) {
                x.increment(l, j);
            }
        }
        let y = measure(&a, &x).unwrap();
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        for v in &y {
            for b in v.to_le_bytes() {
                h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
            }
        }
        assert_eq!(h, 0xDAC5_765F_275F_3F86, "fnv-1a of y");
    }

    proptest! {
        /// Every detection is accounted for once; X's total equals the counted field; no panic
        /// on any float.
        #[test]
        fn stats_account_for_every_detection(
            raw in prop::collection::vec((any::<u8>(), any::<f64>(), any::<f64>()), 0..200),
            n_lanes in 1usize..=40,
            exiting in 0usize..=40,
        ) {
            let dets: Vec<_> = raw.iter().map(|&(l, d, v)| det(l % 90, d, v)).collect();
            let (x, stats) = build_x(&dets, n_lanes, exiting, &SparseConfig::default()).unwrap();
            prop_assert_eq!(stats.total() as usize, dets.len());
            prop_assert_eq!(x.total(), u64::from(stats.counted));
        }

        /// Queues from the stop line land in cells 0..q.
        #[test]
        fn queues_fill_leading_cells(q in prop::collection::vec(0usize..=20, 12)) {
            let mut dets = Vec::new();
            for (l, &ql) in q.iter().enumerate() {
                for k in 0..ql {
                    dets.push(det(l as u8, 8.0 * k as f64 + 0.5, 0.0));
                }
            }
            let (x, _) = build_x(&dets, 12, 12, &SparseConfig::default()).unwrap();
            for (l, &ql) in q.iter().enumerate() {
                let row = x.lane(l).unwrap();
                prop_assert!(row[..ql].iter().all(|&c| c == 1));
                prop_assert!(row[ql..].iter().all(|&c| c == 0));
            }
        }
    }
}
