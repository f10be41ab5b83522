//! The least-squares decoder `x̂_j = A⁺ y_j`: for z ≥ n the least-squares fit, for z < n the
//! minimum-norm solution of `A x = y_j`. No sparsity prior and no sign constraint — the
//! comparison that shows what compressed sensing adds.
//!
//! A⁺ (n × z) is computed once per epoch from nalgebra's SVD, singular values below
//! `1e-10 · σ_max` treated as zero; the per-column product is a plain fixed-order loop.

use fuzzylight_proto::SensingMatrix;
use nalgebra::DMatrix;

use super::{ColumnDecoder, RecoveryStats, SetupError, a_f64};

/// The per-epoch pseudo-inverse of A.
#[derive(Debug, Clone)]
pub struct LeastSquares {
    z: usize,
    n: usize,
    /// A⁺, n × z row-major.
    pinv: Vec<f64>,
}

impl LeastSquares {
    /// Computes A⁺.
    pub fn new(a: &SensingMatrix) -> Result<Self, SetupError> {
        let (z, n) = (a.rows(), a.cols());
        let m = DMatrix::from_row_slice(z, n, &a_f64(a));
        let svd = m.svd(true, true);
        let s_max = svd.singular_values.iter().cloned().fold(0.0f64, f64::max);
        if !(s_max.is_finite() && s_max > 0.0) {
            return Err(SetupError::Matrix(format!(
                "largest singular value of A is {s_max}"
            )));
        }
        let p = svd
            .pseudo_inverse(1e-10 * s_max)
            .map_err(|e| SetupError::Matrix(format!("pseudo-inverse: {e}")))?;
        let mut pinv = vec![0.0; n * z];
        for i in 0..n {
            for r in 0..z {
                pinv[i * z + r] = p[(i, r)];
            }
        }
        if pinv.iter().any(|v| !v.is_finite()) {
            return Err(SetupError::Matrix(
                "pseudo-inverse has non-finite entries".into(),
            ));
        }
        Ok(Self { z, n, pinv })
    }

    /// `out = A⁺ y`.
    ///
    /// # Panics
    /// If `y.len() != z` or `out.len() != n` (a caller bug; [`super::Recovery`] checks shapes).
    pub fn solve(&self, y: &[f64], out: &mut [f64]) {
        assert_eq!(
            (y.len(), out.len()),
            (self.z, self.n),
            "least-squares column shapes (y, x) vs (z, n)"
        );
        for (i, o) in out.iter_mut().enumerate().take(self.n) {
            *o = self.pinv[i * self.z..(i + 1) * self.z]
                .iter()
                .zip(y)
                .map(|(p, y)| p * y)
                .sum();
        }
    }
}

impl ColumnDecoder for LeastSquares {
    fn solve_column(&mut self, y: &[f64], out: &mut [f64], _stats: &mut RecoveryStats) {
        self.solve(y, out);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{ax, seeded_matrix};

    /// The seed of these tests' sensing matrices.
    const SEED: u64 = 3;

    #[test]
    fn exact_when_overdetermined() {
        let a = seeded_matrix(20, SEED);
        let ls = LeastSquares::new(&a).unwrap();
        let x: Vec<f64> = (0..12).map(|i| (i % 3) as f64).collect();
        let mut out = vec![0.0; 12];
        ls.solve(&ax(&a, &x), &mut out);
        for i in 0..12 {
            assert!((out[i] - x[i]).abs() < 1e-9, "{out:?}");
        }
    }

    /// For z < n the answer fits y exactly and has the minimum norm: it lies in the row space
    /// of A, so a sparse X is smeared over all lanes (not recovered).
    #[test]
    fn minimum_norm_when_underdetermined() {
        let a = seeded_matrix(6, SEED);
        let ls = LeastSquares::new(&a).unwrap();
        let mut x = vec![0.0; 12];
        x[2] = 1.0;
        let y = ax(&a, &x);
        let mut out = vec![0.0; 12];
        ls.solve(&y, &mut out);
        let fit = ax(&a, &out);
        for (f, y) in fit.iter().zip(&y) {
            assert!((f - y).abs() < 1e-9);
        }
        let norm = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
        assert!(norm(&out) < norm(&x));
        assert!(
            (out[2] - 1.0).abs() > 0.1,
            "LS should not recover the sparse x here: {out:?}"
        );
    }
}
