//! Basis pursuit denoising with clarabel, per column:
//! `min Σx  s.t. ‖y_j − A x‖₂ ≤ δ, x ≥ 0` (with x ≥ 0, ‖x‖₁ = Σx).
//!
//! In clarabel's form `min qᵀx s.t. Ãx + s = b, s ∈ K`: `q = 1`, `Ã = [0; A; −I]`,
//! `b = [δ; y_j; 0]`, `K = SOC(z + 1) × R₊ⁿ` — the cone element `(δ, y_j − A x)` and the
//! nonnegativity of `x`. One problem per column (never all columns in one problem); the
//! solver is set up once per epoch and only `b` changes between columns.
//!
//! δ = κ · σ_y · √z (κ = 1.1; σ_y = s·σ0 for Gaussian noise, s·a0/√3 for uniform), at least
//! `delta_floor_per_sqrt_z · √z` (the noise-free case). If the problem is infeasible or the
//! solver fails, δ grows by `delta_growth` up to `max_retries` times; then the column falls
//! back to the FISTA estimate, and both are counted.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use fuzzylight_proto::SensingMatrix;
use serde::{Deserialize, Serialize};

use super::fista::{Fista, FistaConfig};
use super::{ColumnDecoder, RecoveryStats, SetupError, a_f64};

/// METHOD.md's κ: δ = κ · σ_y · √z.
pub const KAPPA: f64 = 1.1;

/// BPDN settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BpdnConfig {
    /// κ in δ = κ · σ_y · √z.
    pub kappa: f64,
    /// δ is at least this times √z (the noise-free case: y is rounded to f32).
    pub delta_floor_per_sqrt_z: f64,
    /// Factor δ grows by on an infeasible or failed solve.
    pub delta_growth: f64,
    /// Re-solves with a larger δ before falling back to FISTA.
    pub max_retries: u32,
    /// clarabel's iteration limit.
    pub max_iter: u32,
}

impl Default for BpdnConfig {
    fn default() -> Self {
        Self {
            kappa: KAPPA,
            delta_floor_per_sqrt_z: 1e-3,
            delta_growth: 1.5,
            max_retries: 4,
            max_iter: 100,
        }
    }
}

impl BpdnConfig {
    /// δ for a z-row A and noise standard deviation σ_y.
    pub fn delta(&self, z: usize, y_std: f64) -> f64 {
        (self.kappa * y_std).max(self.delta_floor_per_sqrt_z) * (z as f64).sqrt()
    }

    fn validate(&self) -> Result<(), SetupError> {
        let check = |what, value: f64, ok: bool, expected| {
            if ok {
                Ok(())
            } else {
                Err(SetupError::Config {
                    what,
                    value,
                    expected,
                })
            }
        };
        check(
            "bpdn.kappa",
            self.kappa,
            self.kappa.is_finite() && self.kappa > 0.0,
            "finite and > 0",
        )?;
        let f = self.delta_floor_per_sqrt_z;
        check(
            "bpdn.delta_floor_per_sqrt_z",
            f,
            f.is_finite() && f > 0.0,
            "finite and > 0",
        )?;
        let g = self.delta_growth;
        check(
            "bpdn.delta_growth",
            g,
            g.is_finite() && g > 1.0,
            "finite and > 1",
        )?;
        check(
            "bpdn.max_iter",
            f64::from(self.max_iter),
            self.max_iter > 0,
            ">= 1",
        )?;
        Ok(())
    }
}

/// How one BPDN column ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BpdnOutcome {
    /// clarabel's status of the last attempt.
    pub status: SolverStatus,
    /// Attempts with a larger δ after the first.
    pub retries: u32,
    /// The δ of the accepted solve (or of the last attempt when it fell back).
    pub delta: f64,
    /// True when the FISTA estimate was used.
    pub fell_back: bool,
}

/// The per-epoch BPDN state for one A.
pub struct Bpdn {
    z: usize,
    n: usize,
    p: CscMatrix<f64>,
    q: Vec<f64>,
    a: CscMatrix<f64>,
    cones: Vec<SupportedConeT<f64>>,
    settings: DefaultSettings<f64>,
    cfg: BpdnConfig,
    delta: f64,
    b: Vec<f64>,
    solver: Option<DefaultSolver<f64>>,
    fallback: Fista,
}

impl std::fmt::Debug for Bpdn {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Bpdn")
            .field("z", &self.z)
            .field("n", &self.n)
            .field("delta", &self.delta)
            .field("cfg", &self.cfg)
            .finish()
    }
}

impl Bpdn {
    /// Sets up the conic problem for A and the FISTA fallback.
    pub fn new(
        a: &SensingMatrix,
        cfg: &BpdnConfig,
        fista: &FistaConfig,
        y_std: f64,
    ) -> Result<Self, SetupError> {
        cfg.validate()?;
        let fallback = Fista::new(a, fista, y_std)?;
        let (z, n) = (a.rows(), a.cols());
        let af = a_f64(a);
        // Ã = [0; A; −I], (1 + z + n) × n, column by column.
        let mut colptr = Vec::with_capacity(n + 1);
        let mut rowval = Vec::with_capacity(n * (z + 1));
        let mut nzval = Vec::with_capacity(n * (z + 1));
        colptr.push(0);
        for c in 0..n {
            for r in 0..z {
                rowval.push(1 + r);
                nzval.push(af[r * n + c]);
            }
            rowval.push(1 + z + c);
            nzval.push(-1.0);
            colptr.push(rowval.len());
        }
        let a_csc = CscMatrix::new(1 + z + n, n, colptr, rowval, nzval);
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .max_iter(cfg.max_iter)
            .presolve_enable(false)
            .build()
            .map_err(|e| SetupError::Matrix(format!("clarabel settings: {e}")))?;
        Ok(Self {
            z,
            n,
            p: CscMatrix::zeros((n, n)),
            q: vec![1.0; n],
            a: a_csc,
            cones: vec![
                SupportedConeT::SecondOrderConeT(z + 1),
                SupportedConeT::NonnegativeConeT(n),
            ],
            settings,
            cfg: cfg.clone(),
            delta: cfg.delta(z, y_std),
            b: vec![0.0; 1 + z + n],
            solver: None,
            fallback,
        })
    }

    /// The initial δ.
    pub fn delta(&self) -> f64 {
        self.delta
    }

    /// One clarabel solve at `delta`; `out` is written when the status is `Solved` or
    /// `AlmostSolved` with a finite x (a non-finite "solution" is reported as a numerical error).
    fn attempt(&mut self, y: &[f64], delta: f64, out: &mut [f64]) -> SolverStatus {
        self.b[0] = delta;
        self.b[1..=self.z].copy_from_slice(y);
        let reuse = match self.solver.as_mut() {
            Some(s) => s.update_b(&self.b).is_ok(),
            None => false,
        };
        if !reuse {
            match DefaultSolver::new(
                &self.p,
                &self.q,
                &self.a,
                &self.b,
                &self.cones,
                self.settings.clone(),
            ) {
                Ok(s) => self.solver = Some(s),
                Err(_) => return SolverStatus::NumericalError,
            }
        }
        let Some(solver) = self.solver.as_mut() else {
            return SolverStatus::NumericalError;
        };
        solver.solve();
        let status = solver.solution.status;
        let x = &solver.solution.x;
        let accepted = matches!(status, SolverStatus::Solved | SolverStatus::AlmostSolved)
            && x.len() == self.n
            && x.iter().all(|v| v.is_finite());
        if accepted {
            out.copy_from_slice(x);
            status
        } else if status == SolverStatus::Solved || status == SolverStatus::AlmostSolved {
            SolverStatus::NumericalError
        } else {
            status
        }
    }

    /// Solves one column with retries and the FISTA fallback.
    ///
    /// # Panics
    /// If `y.len() != z` or `out.len() != n` (a caller bug; [`super::Recovery`] checks shapes).
    pub fn solve(&mut self, y: &[f64], out: &mut [f64]) -> BpdnOutcome {
        assert_eq!(
            (y.len(), out.len()),
            (self.z, self.n),
            "BPDN column shapes (y, x) vs (z, n)"
        );
        let mut delta = self.delta;
        let mut retries = 0;
        loop {
            let status = self.attempt(y, delta, out);
            if matches!(status, SolverStatus::Solved | SolverStatus::AlmostSolved) {
                return BpdnOutcome {
                    status,
                    retries,
                    delta,
                    fell_back: false,
                };
            }
            if retries == self.cfg.max_retries {
                self.fallback.solve(y, out);
                return BpdnOutcome {
                    status,
                    retries,
                    delta,
                    fell_back: true,
                };
            }
            retries += 1;
            delta *= self.cfg.delta_growth;
        }
    }
}

impl ColumnDecoder for Bpdn {
    fn solve_column(&mut self, y: &[f64], out: &mut [f64], stats: &mut RecoveryStats) {
        let o = self.solve(y, out);
        stats.bpdn_retries += u64::from(o.retries);
        if o.fell_back {
            stats.bpdn_fallbacks += 1;
        }
    }

    fn set_noise_std(&mut self, y_std: f64) {
        self.delta = self.cfg.delta(self.z, y_std);
        self.fallback.set_noise_std(y_std);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{ax, seeded_matrix};

    /// The seed of these tests' sensing matrices.
    const SEED: u64 = 5;

    #[test]
    fn delta_rule() {
        let c = BpdnConfig::default();
        assert!((c.delta(16, 1.0) - 1.1 * 4.0).abs() < 1e-12);
        assert!((c.delta(16, 0.0) - 4e-3).abs() < 1e-15);
        let u = fuzzylight_proto::NoiseModel::Uniform { scale: 3.0 }.y_std();
        assert!((c.delta(4, u) - 1.1 * 3.0 / 3f64.sqrt() * 2.0).abs() < 1e-12);
    }

    #[test]
    fn exact_sparse_recovery_without_noise() {
        for z in [8u16, 12, 20] {
            let a = seeded_matrix(z, SEED);
            let mut s =
                Bpdn::new(&a, &BpdnConfig::default(), &FistaConfig::default(), 0.0).unwrap();
            let mut x = [0.0; 12];
            x[0] = 1.0;
            x[9] = 1.0;
            let y = ax(&a, &x);
            let mut out = [0.0; 12];
            let o = s.solve(&y, &mut out);
            assert!(!o.fell_back && o.retries == 0, "z={z} {o:?}");
            for i in 0..12 {
                assert!((out[i] - x[i]).abs() < 1e-2, "z={z} lane {i}: {out:?}");
            }
            // The constraint holds at the solution.
            let r: f64 = ax(&a, &out)
                .iter()
                .zip(&y)
                .map(|(p, y)| (p - y).powi(2))
                .sum::<f64>()
                .sqrt();
            assert!(
                r <= s.delta() * 1.0001,
                "residual {r} > delta {}",
                s.delta()
            );
        }
    }

    /// A measurement outside the cone of A plus the δ-ball (here y = −A·1, only reachable
    /// with negative x) is infeasible: δ grows, then the fallback answers; all counted.
    #[test]
    fn infeasible_retries_then_falls_back() {
        let a = seeded_matrix(20, SEED);
        let mut s = Bpdn::new(&a, &BpdnConfig::default(), &FistaConfig::default(), 0.0).unwrap();
        let y: Vec<f64> = ax(&a, &[-1.0; 12]);
        let mut out = [0.0; 12];
        let mut stats = RecoveryStats::default();
        s.solve_column(&y, &mut out, &mut stats);
        assert_eq!(stats.bpdn_retries, 4);
        assert_eq!(stats.bpdn_fallbacks, 1);
        assert!(out.iter().all(|v| v.is_finite() && *v >= 0.0));
    }

    /// Re-using the solver across columns (only b changes) gives the same answer as a fresh
    /// solver.
    #[test]
    fn solver_reuse_matches_fresh_setup() {
        let a = seeded_matrix(8, SEED);
        let mut reused =
            Bpdn::new(&a, &BpdnConfig::default(), &FistaConfig::default(), 1.0).unwrap();
        let cols: Vec<Vec<f64>> = (0..5)
            .map(|k| {
                let mut x = [0.0; 12];
                x[k] = 1.0;
                x[(k * 5 + 3) % 12] = 2.0;
                ax(&a, &x)
                    .iter()
                    .enumerate()
                    .map(|(i, v)| v + 0.3 * ((i + k) as f64).sin())
                    .collect()
            })
            .collect();
        for y in &cols {
            let mut o1 = [0.0; 12];
            reused.solve(y, &mut o1);
            let mut fresh =
                Bpdn::new(&a, &BpdnConfig::default(), &FistaConfig::default(), 1.0).unwrap();
            let mut o2 = [0.0; 12];
            fresh.solve(y, &mut o2);
            for i in 0..12 {
                assert!((o1[i] - o2[i]).abs() < 1e-9, "{o1:?} vs {o2:?}");
            }
        }
    }

    #[test]
    fn config_errors() {
        let a = seeded_matrix(8, SEED);
        let bad = BpdnConfig {
            delta_growth: 1.0,
            ..BpdnConfig::default()
        };
        assert!(matches!(
            Bpdn::new(&a, &bad, &FistaConfig::default(), 0.0),
            Err(SetupError::Config {
                what: "bpdn.delta_growth",
                ..
            })
        ));
        let bad = BpdnConfig {
            kappa: -1.0,
            ..BpdnConfig::default()
        };
        assert!(matches!(
            Bpdn::new(&a, &bad, &FistaConfig::default(), 0.0),
            Err(SetupError::Config {
                what: "bpdn.kappa",
                ..
            })
        ));
    }
}
