//! Non-negative LASSO by FISTA: `min ½‖A x − y‖² + λ Σx  s.t. x ≥ 0`, per column.
//!
//! Per epoch, [`Fista::new`] computes Aᵀ, the Gram matrix G = AᵀA and the step 1/L with L the
//! largest eigenvalue of G; per column a solve costs one `Aᵀy` (z·n) and `n²` per iteration.
//! The iteration is FISTA (Beck & Teboulle 2009) with the proximal step
//! `x⁺ = max(v − (G v − Aᵀy + λ)/L, 0)` and O'Donoghue–Candès gradient restart (momentum is
//! reset when `(v − x⁺)·(x⁺ − x) > 0`), from `x = 0`, stopping when no coordinate moved by
//! more than `tol · max(1, ‖x‖∞)` or after `max_iter` iterations.
//!
//! λ is `max(lambda_per_std · σ_y · √z, lambda_min)` with σ_y the per-entry noise standard
//! deviation of y. The √z makes λ track ‖Aᵀη‖∞ (each column of A has norm ≈ √z).

use fuzzylight_proto::SensingMatrix;
use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use super::{ColumnDecoder, RecoveryStats, SetupError, a_f64};

/// FISTA settings.
///
/// The default λ was chosen by a measured comparison with clarabel's BPDN
/// (`recovery::tests::lambda_sweep`, 60 decisions per cell, z ∈ {4, 6, 8, 12, 16, 20},
/// Gaussian and uniform noise at scale 1, random queues): the defuzzified matrices of the two
/// agree best at `lambda_per_std` ≈ 1.0–1.1 (97.7–99.2 % of entries, 73–93 % of phase
/// decisions), where FISTA's own exact-entry rate is within ±0.01 of BPDN's — the same answer
/// quality, as METHOD.md asks of a faster default. 1.0 is the default. Smaller λ departs from
/// BPDN but decides *better*: at 0.5, z = 20, Gaussian 1, 95.3 % exact entries and 83 %
/// correct phases against BPDN's 91.7 % and 60 % (BPDN's δ = 1.1·σ·√z shrinks hard); that is a
/// method choice, left to configuration. `lambda_min = 0.01` gives 99.7 % agreement without
/// noise at z ≤ 8 and converges within `max_iter` on all but ~1.5 % of columns at z = 4; its
/// bias costs 0.2 % of entries on ill-conditioned square A (z = n = 12; 0.003 halves that
/// but leaves 4 % of z = 4 columns at the iteration limit).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FistaConfig {
    /// λ per unit of σ_y·√z.
    pub lambda_per_std: f64,
    /// Smallest λ (the noise-free case).
    pub lambda_min: f64,
    /// Iteration limit per column.
    pub max_iter: u32,
    /// Relative step tolerance.
    pub tol: f64,
}

impl Default for FistaConfig {
    fn default() -> Self {
        Self {
            lambda_per_std: 1.0,
            lambda_min: 0.01,
            max_iter: 2000,
            tol: 1e-6,
        }
    }
}

impl FistaConfig {
    /// λ for a z-row A and noise standard deviation σ_y.
    pub fn lambda(&self, z: usize, y_std: f64) -> f64 {
        (self.lambda_per_std * y_std * (z as f64).sqrt()).max(self.lambda_min)
    }

    fn validate(&self) -> Result<(), SetupError> {
        let nonneg = |what, value: f64| {
            if value.is_finite() && value >= 0.0 {
                Ok(())
            } else {
                Err(SetupError::Config {
                    what,
                    value,
                    expected: "finite and >= 0",
                })
            }
        };
        nonneg("fista.lambda_per_std", self.lambda_per_std)?;
        nonneg("fista.lambda_min", self.lambda_min)?;
        if !(self.tol.is_finite() && self.tol > 0.0) {
            return Err(SetupError::Config {
                what: "fista.tol",
                value: self.tol,
                expected: "finite and > 0",
            });
        }
        if self.max_iter == 0 {
            return Err(SetupError::Config {
                what: "fista.max_iter",
                value: 0.0,
                expected: ">= 1",
            });
        }
        Ok(())
    }
}

/// The per-epoch FISTA state for one A: Aᵀ, G = AᵀA, 1/L, λ, and work buffers.
#[derive(Debug, Clone)]
pub struct Fista {
    z: usize,
    n: usize,
    /// Aᵀ, n × z row-major.
    at: Vec<f64>,
    /// G = AᵀA, n × n row-major.
    gram: Vec<f64>,
    inv_l: f64,
    lambda: f64,
    /// λ's rule ([`FistaConfig::lambda`]): per unit of σ_y·√z, and its floor.
    lambda_per_std: f64,
    lambda_min: f64,
    max_iter: u32,
    tol: f64,
    b: Vec<f64>,
    x: Vec<f64>,
    v: Vec<f64>,
    x_new: Vec<f64>,
}

/// How one FISTA solve ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FistaOutcome {
    /// Iterations run.
    pub iterations: u32,
    /// True if the tolerance was met before the limit.
    pub converged: bool,
}

impl Fista {
    /// Precomputes Aᵀ, AᵀA and the step for the λ of `cfg` at noise σ_y.
    pub fn new(a: &SensingMatrix, cfg: &FistaConfig, y_std: f64) -> Result<Self, SetupError> {
        cfg.validate()?;
        Self::with_lambda(a, cfg, cfg.lambda(a.rows(), y_std))
    }

    /// Like [`Fista::new`] with an explicit λ (≥ 0; 0 gives non-negative least squares).
    pub fn with_lambda(
        a: &SensingMatrix,
        cfg: &FistaConfig,
        lambda: f64,
    ) -> Result<Self, SetupError> {
        cfg.validate()?;
        if !(lambda.is_finite() && lambda >= 0.0) {
            return Err(SetupError::Config {
                what: "fista lambda",
                value: lambda,
                expected: "finite and >= 0",
            });
        }
        let (z, n) = (a.rows(), a.cols());
        let af = a_f64(a);
        let mut at = vec![0.0; n * z];
        for r in 0..z {
            for c in 0..n {
                at[c * z + r] = af[r * n + c];
            }
        }
        let mut gram = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..n {
                let mut acc = 0.0;
                for r in 0..z {
                    acc += at[i * z + r] * at[j * z + r];
                }
                gram[i * n + j] = acc;
            }
        }
        let g = DMatrix::from_row_slice(n, n, &gram);
        let l = g
            .symmetric_eigenvalues()
            .iter()
            .cloned()
            .fold(0.0f64, f64::max);
        if !(l.is_finite() && l > 0.0) {
            return Err(SetupError::Matrix(format!(
                "largest eigenvalue of AᵀA is {l}"
            )));
        }
        // A hair above λ_max so rounding in the eigen-solver never gives a too-long step.
        let inv_l = 1.0 / (l * (1.0 + 1e-9));
        Ok(Self {
            z,
            n,
            at,
            gram,
            inv_l,
            lambda,
            lambda_per_std: cfg.lambda_per_std,
            lambda_min: cfg.lambda_min,
            max_iter: cfg.max_iter,
            tol: cfg.tol,
            b: vec![0.0; n],
            x: vec![0.0; n],
            v: vec![0.0; n],
            x_new: vec![0.0; n],
        })
    }

    /// The λ in use.
    pub fn lambda(&self) -> f64 {
        self.lambda
    }

    /// The step 1/L.
    pub fn step(&self) -> f64 {
        self.inv_l
    }

    /// Solves one column: `y` has z entries, `out` receives n.
    ///
    /// # Panics
    /// If `y.len() != z` or `out.len() != n` (a caller bug; [`super::Recovery`] checks shapes).
    pub fn solve(&mut self, y: &[f64], out: &mut [f64]) -> FistaOutcome {
        let (z, n) = (self.z, self.n);
        assert_eq!(
            (y.len(), out.len()),
            (z, n),
            "FISTA column shapes (y, x) vs (z, n)"
        );
        for i in 0..n {
            let row = &self.at[i * z..(i + 1) * z];
            self.b[i] = row.iter().zip(y).map(|(a, y)| a * y).sum();
        }
        self.x.fill(0.0);
        self.v.fill(0.0);
        let mut t = 1.0f64;
        let mut outcome = FistaOutcome {
            iterations: self.max_iter,
            converged: false,
        };
        for k in 0..self.max_iter {
            let mut moved = 0.0f64;
            let mut size = 1.0f64;
            let mut restart = 0.0f64;
            for i in 0..n {
                let g_row = &self.gram[i * n..(i + 1) * n];
                let gv: f64 = g_row.iter().zip(&self.v).map(|(g, v)| g * v).sum();
                let xi = (self.v[i] - self.inv_l * (gv - self.b[i] + self.lambda)).max(0.0);
                self.x_new[i] = xi;
                moved = moved.max((xi - self.x[i]).abs());
                size = size.max(xi);
                restart += (self.v[i] - xi) * (xi - self.x[i]);
            }
            let (t_next, beta) = if restart > 0.0 {
                (1.0, 0.0)
            } else {
                let t_next = 0.5 * (1.0 + (1.0 + 4.0 * t * t).sqrt());
                (t_next, (t - 1.0) / t_next)
            };
            for i in 0..n {
                self.v[i] = self.x_new[i] + beta * (self.x_new[i] - self.x[i]);
            }
            std::mem::swap(&mut self.x, &mut self.x_new);
            t = t_next;
            if moved <= self.tol * size {
                outcome = FistaOutcome {
                    iterations: k + 1,
                    converged: true,
                };
                break;
            }
        }
        out.copy_from_slice(&self.x);
        outcome
    }
}

impl ColumnDecoder for Fista {
    fn solve_column(&mut self, y: &[f64], out: &mut [f64], stats: &mut RecoveryStats) {
        if !self.solve(y, out).converged {
            stats.fista_unconverged += 1;
        }
    }

    fn set_noise_std(&mut self, y_std: f64) {
        self.lambda = (self.lambda_per_std * y_std * (self.z as f64).sqrt()).max(self.lambda_min);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{ax, seeded_matrix};

    /// The seed of these tests' sensing matrices.
    const SEED: u64 = 77;

    #[test]
    fn recovers_a_sparse_column_exactly_without_noise() {
        for z in [8u16, 12, 20] {
            let a = seeded_matrix(z, SEED);
            let mut f = Fista::new(&a, &FistaConfig::default(), 0.0).unwrap();
            let mut x = [0.0; 12];
            x[1] = 1.0;
            x[7] = 2.0;
            let y = ax(&a, &x);
            let mut out = [0.0; 12];
            let o = f.solve(&y, &mut out);
            assert!(o.converged, "z={z} {o:?}");
            for (i, (&got, &want)) in out.iter().zip(&x).enumerate() {
                assert!(
                    (got - want).abs() < 0.05,
                    "z={z} lane {i}: {got} vs {want}: {out:?}"
                );
            }
        }
    }

    /// Where recovery fails (z = 6 for this A: the minimum-ℓ1 point is not the sparse x),
    /// FISTA with a small λ still lands where BPDN does.
    #[test]
    fn matches_bpdn_where_recovery_fails() {
        let a = seeded_matrix(6, SEED);
        let mut x = [0.0; 12];
        x[1] = 1.0;
        x[7] = 2.0;
        let y = ax(&a, &x);
        let mut f = Fista::new(&a, &FistaConfig::default(), 0.0).unwrap();
        let mut out = [0.0; 12];
        assert!(f.solve(&y, &mut out).converged);
        let mut b =
            super::super::Bpdn::new(&a, &Default::default(), &FistaConfig::default(), 0.0).unwrap();
        let mut reference = [0.0; 12];
        b.solve(&y, &mut reference);
        assert!(out[1] < 0.5, "not recovered: {out:?}");
        for i in 0..12 {
            assert!(
                (out[i] - reference[i]).abs() < 0.02,
                "lane {i}: {out:?} vs {reference:?}"
            );
        }
    }

    #[test]
    fn zero_measurement_gives_zero() {
        let a = seeded_matrix(20, SEED);
        let mut f = Fista::new(&a, &FistaConfig::default(), 1.0).unwrap();
        let mut out = [9.0; 12];
        assert!(f.solve(&[0.0; 20], &mut out).converged);
        assert_eq!(out, [0.0; 12]);
    }

    #[test]
    fn output_is_nonnegative_and_kkt_holds() {
        let a = seeded_matrix(20, SEED);
        let mut f = Fista::with_lambda(
            &a,
            &FistaConfig {
                tol: 1e-10,
                max_iter: 20_000,
                ..FistaConfig::default()
            },
            0.7,
        )
        .unwrap();
        let y: Vec<f64> = (0..20)
            .map(|i| ((i * 37 % 11) as f64 - 5.0) * 0.9)
            .collect();
        let mut x = [0.0; 12];
        assert!(f.solve(&y, &mut x).converged);
        // KKT: g = Aᵀ(Ax − y) + λ; g_i = 0 where x_i > 0, g_i ≥ 0 where x_i = 0.
        let r: Vec<f64> = ax(&a, &x).iter().zip(&y).map(|(p, y)| p - y).collect();
        let af = a_f64(&a);
        for i in 0..12 {
            let g: f64 = (0..20).map(|k| af[k * 12 + i] * r[k]).sum::<f64>() + 0.7;
            assert!(x[i] >= 0.0);
            if x[i] > 1e-6 {
                assert!(g.abs() < 1e-4, "lane {i}: x={} g={g}", x[i]);
            } else {
                assert!(g > -1e-4, "lane {i}: g={g}");
            }
        }
    }

    #[test]
    fn lambda_rule_and_config_errors() {
        let cfg = FistaConfig::default();
        assert_eq!(cfg.lambda(16, 0.0), 0.01);
        assert!((cfg.lambda(16, 2.0) - 2.0 * 4.0).abs() < 1e-12);
        let a = seeded_matrix(8, SEED);
        let bad = FistaConfig {
            max_iter: 0,
            ..cfg.clone()
        };
        assert!(matches!(
            Fista::new(&a, &bad, 0.0),
            Err(SetupError::Config {
                what: "fista.max_iter",
                ..
            })
        ));
        let bad = FistaConfig {
            lambda_per_std: f64::NAN,
            ..cfg.clone()
        };
        assert!(matches!(
            Fista::new(&a, &bad, 0.0),
            Err(SetupError::Config {
                what: "fista.lambda_per_std",
                ..
            })
        ));
        assert!(matches!(
            Fista::with_lambda(&a, &cfg, -1.0),
            Err(SetupError::Config { .. })
        ));
        let f = Fista::new(&a, &cfg, 1.0).unwrap();
        assert!(f.step() > 0.0 && f.step() < 1.0);
    }
}
