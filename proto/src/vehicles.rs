//! The vehicle matrix X: the one type the sensor builds (waiting vehicles per lane and cell)
//! and the controller recovers (X_defuzi, the rounded non-negative estimate).

use serde::{Deserialize, Serialize};

/// The sparse vehicle matrix X: `lanes × cells` counts, row-major (`counts[lane * cells +
/// cell]`). Row `l` is entering lane `l`; column `j` is the cell `[j·cell, (j+1)·cell)` from
/// the stop line.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct VehicleMatrix {
    lanes: usize,
    cells: usize,
    counts: Vec<u32>,
}

impl VehicleMatrix {
    /// An all-zero `lanes × cells` matrix. The caller bounds the shape (a layout's lanes, a
    /// sparse config's cells); it is not taken from a message.
    pub fn zeros(lanes: usize, cells: usize) -> Self {
        Self {
            lanes,
            cells,
            counts: vec![0; lanes * cells],
        }
    }

    /// A matrix from row-major counts; `None` if `counts.len() != lanes * cells`.
    pub fn from_counts(lanes: usize, cells: usize, counts: Vec<u32>) -> Option<Self> {
        (lanes.checked_mul(cells) == Some(counts.len())).then_some(Self {
            lanes,
            cells,
            counts,
        })
    }

    /// Rows: entering lanes (n).
    pub fn lanes(&self) -> usize {
        self.lanes
    }

    /// Columns: cells per lane (m).
    pub fn cells(&self) -> usize {
        self.cells
    }

    /// `X[lane, cell]`; `None` outside the matrix.
    pub fn get(&self, lane: usize, cell: usize) -> Option<u32> {
        (lane < self.lanes && cell < self.cells).then(|| self.counts[lane * self.cells + cell])
    }

    /// Row `lane` (m counts); `None` outside the matrix.
    pub fn lane(&self, lane: usize) -> Option<&[u32]> {
        self.counts.get(lane * self.cells..(lane + 1) * self.cells)
    }

    /// All counts, row-major.
    pub fn counts(&self) -> &[u32] {
        &self.counts
    }

    /// All counts, row-major, to fill in place.
    pub fn counts_mut(&mut self) -> &mut [u32] {
        &mut self.counts
    }

    /// Total vehicles in the matrix.
    pub fn total(&self) -> u64 {
        self.counts.iter().map(|&c| u64::from(c)).sum()
    }

    /// Adds one vehicle at `X[lane, cell]` (saturating); `false` outside the matrix.
    pub fn increment(&mut self, lane: usize, cell: usize) -> bool {
        if lane >= self.lanes || cell >= self.cells {
            return false;
        }
        let c = &mut self.counts[lane * self.cells + cell];
        *c = c.saturating_add(1);
        true
    }
}

#[cfg(test)]
mod tests {
    use super::VehicleMatrix;

    #[test]
    fn shape_is_checked_and_entries_are_row_major() {
        assert!(VehicleMatrix::from_counts(2, 3, vec![0; 5]).is_none());
        let mut x = VehicleMatrix::zeros(2, 3);
        assert!(x.increment(1, 2));
        assert!(!x.increment(2, 0));
        assert_eq!(x.get(1, 2), Some(1));
        assert_eq!(x.get(0, 3), None);
        assert_eq!(x.lane(1), Some(&[0, 0, 1][..]));
        assert_eq!(x.counts(), &[0, 0, 0, 0, 0, 1]);
        assert_eq!(x.total(), 1);
    }
}
