//! Compressed-sensing recovery of the vehicle matrix X from a noisy measurement y' = A·X + η,
//! and its defuzzification `X_defuzi = round(max(X̂, 0))` (METHOD.md, Stage 1).
//!
//! Three decoders share one contract ([`Recovery`]): given A (per epoch) and y' (z × m,
//! row-major), return X̂ (n × m, row-major), column by column — column j of X (one cell
//! position across all lanes) from column j of y'.
//!
//! - [`Method::Bpdn`]: basis pursuit denoising with clarabel, `min Σx s.t. ‖y_j − A x‖₂ ≤ δ,
//!   x ≥ 0`, the reference ([`bpdn`]).
//! - [`Method::Fista`]: non-negative LASSO by FISTA, `½‖Ax − y_j‖² + λ Σx, x ≥ 0`, the fast
//!   default, validated against BPDN in the tests ([`fista`]).
//! - [`Method::LeastSquares`]: the minimum-norm least-squares solution `A⁺ y_j`, the
//!   comparison that shows what compressed sensing adds ([`least_squares`]).
//!
//! Inputs are validated before any solve: the measurement's intersection, epoch, fingerprint
//! and shape must match A, and every value must be finite and at most
//! [`RecoveryConfig::max_abs_value`] in magnitude; otherwise a typed [`RecoveryError`] comes
//! back, never a panic or a decision built on garbage.
//!
//! **Fusion.** A sensor measures every sensing period, a controller decides every few
//! seconds: [`Recovery::push`] keeps the last [`Fusion::steps`] measurements (by sequence
//! number) and [`Recovery::recover_fused`] decodes their weighted mean
//! `ȳ = Σ w_k y_k / Σ w_k`, `w_k = decay^(newest − seq_k)`, whose noise has the standard
//! deviation `σ · √(Σ w²) / Σ w` (that σ sets FISTA's λ and BPDN's δ for a full window and
//! the queue prior's likelihood for the window at hand). Waiting vehicles stand still, so
//! their cells add up coherently while the independent noise of each measurement averages
//! out; `steps = 1` is the paper's single-shot decoder, bit for bit.
//!
//! All arithmetic on the decision path is plain `f64` loops in a fixed order (no BLAS, no
//! runtime CPU dispatch), so FISTA and least squares give the same bits on every machine;
//! clarabel is deterministic on one build.

pub mod bpdn;
pub mod fista;
pub mod least_squares;
pub mod queue_prior;
#[cfg(test)]
mod tests;

use fuzzylight_proto::{IntersectionId, Measurement, NoiseModel, SensingMatrix};
use serde::{Deserialize, Serialize};

pub use bpdn::{Bpdn, BpdnConfig};
pub use fista::{Fista, FistaConfig};
pub use least_squares::LeastSquares;
pub use queue_prior::{QueuePrior, QueueRefiner};

use std::collections::VecDeque;

/// Largest [`Fusion::steps`] accepted (a window longer than a few minutes of one-second
/// measurements describes another traffic state).
pub const MAX_FUSE_STEPS: u32 = 600;

/// How many successive measurements one recovery fuses, and how fast older ones fade.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Fusion {
    /// Measurements fused: those with a sequence number greater than the newest's minus
    /// `steps` (1 = single-shot, the paper's decoder).
    pub steps: u32,
    /// Weight factor per step of age, in (0, 1] (1 = a plain mean).
    pub decay: f64,
    /// The change test, per column of y (one cell position across the lanes): κ > 0 fuses
    /// only the newest measurements that agree with each other — going back from the newest,
    /// a measurement joins the run while, for every lane l, `|a_lᵀ (y_k − ȳ_run)|` stays
    /// within `κ σ ‖a_l‖ √(1 + 1/run)` (what the noise alone gives; a vehicle more or less in
    /// that cell adds `‖a_l‖²`) — so a column whose queue edge moved uses the measurements
    /// since, a standing one the whole window, and each column is decoded for the noise of its
    /// own mean. 0 fuses the whole window in every column.
    pub change_test: f64,
    /// The change test runs only while one vehicle is worth at least this many standard
    /// deviations of one measurement's noise, `√z / σ ≥ change_test_min_snr` (beyond, it
    /// could not see a vehicle and would only cut windows on false alarms); 0: always.
    pub change_test_min_snr: f64,
}

impl Default for Fusion {
    /// The controllers' default, [`Fusion::DEFAULT`].
    fn default() -> Self {
        Self::DEFAULT
    }
}

impl Fusion {
    /// The controllers' default: the last 8 measurements (one per second since the last
    /// decision at the 5 s minimum green plus the clearance), weight 0.8 per second of age,
    /// the change test at κ = 3 while √z / σ ≥ 2. Measured with `fuzzylight bench-recovery
    /// --fuse-sweep` (README: "Fusion").
    pub const DEFAULT: Fusion = Fusion {
        steps: 8,
        decay: 0.8,
        change_test: 3.0,
        change_test_min_snr: 2.0,
    };

    /// Single-shot decoding (the paper's).
    pub const SINGLE: Fusion = Fusion {
        steps: 1,
        decay: 1.0,
        change_test: 0.0,
        change_test_min_snr: 0.0,
    };

    /// A window of `steps` measurements, weight `decay` per step of age, no change test.
    pub const fn window(steps: u32, decay: f64) -> Fusion {
        Fusion {
            steps,
            decay,
            change_test: 0.0,
            change_test_min_snr: 0.0,
        }
    }

    /// The weight of a measurement `age` sequence numbers older than the newest.
    pub fn weight(&self, age: u64) -> f64 {
        if age == 0 {
            1.0
        } else {
            self.decay.powi(i32::try_from(age).unwrap_or(i32::MAX))
        }
    }

    /// The factor `√(Σ w²) / Σ w` by which a full window reduces the noise's standard
    /// deviation (exactly 1 for one step).
    pub fn full_window_std_factor(&self) -> f64 {
        std_factor((0..u64::from(self.steps)).map(|age| self.weight(age)))
    }

    /// True when the change test runs for z measurement rows under noise σ.
    pub fn tests_changes(&self, z: usize, sigma: f64) -> bool {
        self.change_test > 0.0
            && (sigma <= 0.0 || (z as f64).sqrt() / sigma >= self.change_test_min_snr)
    }

    /// Checks the ranges (a [`RecoveryError::BadConfig`] naming the field).
    pub fn validate(&self) -> Result<(), RecoveryError> {
        if !(1..=MAX_FUSE_STEPS).contains(&self.steps) {
            return Err(RecoveryError::BadConfig {
                what: "fuse.steps",
                value: f64::from(self.steps),
                expected: "1 ..= 600",
            });
        }
        if !(self.decay.is_finite() && self.decay > 0.0 && self.decay <= 1.0) {
            return Err(RecoveryError::BadConfig {
                what: "fuse.decay",
                value: self.decay,
                expected: "in (0, 1]",
            });
        }
        for (what, value) in [
            ("fuse.change_test", self.change_test),
            ("fuse.change_test_min_snr", self.change_test_min_snr),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(RecoveryError::BadConfig {
                    what,
                    value,
                    expected: "finite and >= 0",
                });
            }
        }
        Ok(())
    }
}

/// `√(Σ w²) / Σ w` over the weights.
fn std_factor(weights: impl Iterator<Item = f64>) -> f64 {
    let (sum, sq) = weights.fold((0.0, 0.0), |(s, q), w| (s + w, q + w * w));
    sq.sqrt() / sum
}

/// Which decoder to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
pub enum Method {
    /// BPDN with clarabel (the reference).
    Bpdn,
    /// Non-negative LASSO by FISTA (the default: same decisions, ~40× faster).
    #[default]
    Fista,
    /// Minimum-norm least squares (no sparsity, no sign constraint).
    LeastSquares,
}

/// Recovery configuration of one controller.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RecoveryConfig {
    /// The decoder.
    pub method: Method,
    /// The noise the link is assumed to add to y (sets BPDN's δ and FISTA's λ).
    pub noise: NoiseModel,
    /// BPDN settings.
    pub bpdn: BpdnConfig,
    /// FISTA settings (also BPDN's fallback).
    pub fista: FistaConfig,
    /// Largest |y| accepted; a larger value is rejected as implausible (|A·X| is a few
    /// hundred at most for real queues).
    pub max_abs_value: f64,
    /// Refine the decoder's X_defuzi under the queue-structure prior ([`QueuePrior`]: one
    /// contiguous block of waiting vehicles per lane; on by default with its default costs);
    /// `None` keeps the column decoder's result. In a config file `queue_prior = false` turns
    /// it off, `queue_prior = true` or a `[fuzzy.recovery.queue_prior]` table turns it on.
    #[serde(with = "queue_prior::toggle")]
    pub queue_prior: Option<QueuePrior>,
    /// How many successive measurements a recovery fuses, and how ([`Fusion`];
    /// [`Fusion::DEFAULT`] by default).
    pub fuse: Fusion,
}

impl RecoveryConfig {
    /// The paper's single-shot decoder, the controllers' default before issue 16: the column
    /// decoder alone on the newest measurement (no queue prior, one fused step). The golden
    /// values recorded before the fused default reproduce under it (`--fuse 1 --queue-prior
    /// off`).
    pub fn single_shot() -> Self {
        Self {
            queue_prior: None,
            fuse: Fusion::SINGLE,
            ..Self::default()
        }
    }

    /// Checks the settings and the solver parameters they give any A the protocol admits (at
    /// most [`fuzzylight_proto::matrix::MAX_ENTRIES`] entries, so as many rows at most): a
    /// noise scale so large that FISTA's λ or BPDN's δ is not finite is refused here, when a
    /// node or a run is configured, not at its first handshake.
    pub fn validate(&self) -> Result<(), RecoveryError> {
        if !(self.max_abs_value.is_finite() && self.max_abs_value > 0.0) {
            return Err(RecoveryError::BadConfig {
                what: "max_abs_value",
                value: self.max_abs_value,
                expected: "finite and > 0",
            });
        }
        let y_std = self.noise.y_std();
        if !(y_std.is_finite() && y_std >= 0.0) {
            return Err(RecoveryError::BadConfig {
                what: "noise scale",
                value: y_std,
                expected: "finite and >= 0",
            });
        }
        self.fuse.validate()?;
        if let Some(p) = &self.queue_prior {
            for (what, value) in [
                ("queue_prior.enter", p.enter),
                ("queue_prior.enter_later", p.enter_later),
                ("queue_prior.empty", p.empty),
                ("queue_prior.stay", p.stay),
                ("queue_prior.double", p.double),
                ("queue_prior.exit", p.exit),
                ("queue_prior.second_block", p.second_block),
                ("queue_prior.sigma_floor", p.sigma_floor),
            ] {
                if !(value.is_finite() && value >= 0.0) {
                    return Err(RecoveryError::BadConfig {
                        what,
                        value,
                        expected: "finite and >= 0",
                    });
                }
            }
            if p.sigma_floor == 0.0 {
                return Err(RecoveryError::BadConfig {
                    what: "queue_prior.sigma_floor",
                    value: 0.0,
                    expected: "> 0",
                });
            }
        }
        let rows = fuzzylight_proto::matrix::MAX_ENTRIES;
        for (what, value) in [
            (
                "FISTA's lambda for this noise scale",
                self.fista.lambda(rows, y_std),
            ),
            (
                "BPDN's delta for this noise scale",
                self.bpdn.delta(rows, y_std),
            ),
        ] {
            if !value.is_finite() {
                return Err(RecoveryError::BadConfig {
                    what,
                    value,
                    expected: "finite: the noise scale is too large",
                });
            }
        }
        Ok(())
    }
}

impl Default for RecoveryConfig {
    fn default() -> Self {
        Self {
            method: Method::default(),
            noise: NoiseModel::None,
            bpdn: BpdnConfig::default(),
            fista: FistaConfig::default(),
            max_abs_value: 1e6,
            queue_prior: Some(QueuePrior::default()),
            fuse: Fusion::DEFAULT,
        }
    }
}

/// Why a decoder could not be built or a measurement could not be recovered.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RecoveryError {
    /// A configuration value is out of range.
    #[error("recovery config: {what} = {value} is out of range ({expected})")]
    BadConfig {
        /// Which field.
        what: &'static str,
        /// The value.
        value: f64,
        /// What is accepted.
        expected: &'static str,
    },
    /// A is unusable for this decoder (e.g. its Gram matrix has no positive eigenvalue).
    #[error("{intersection}: sensing matrix (epoch {epoch}) unusable: {reason}")]
    BadMatrix {
        /// The intersection.
        intersection: IntersectionId,
        /// A's epoch.
        epoch: u32,
        /// What went wrong.
        reason: String,
    },
    /// The measurement is about another intersection.
    #[error("{expected}: measurement is about {found}")]
    WrongIntersection {
        /// This decoder's intersection.
        expected: IntersectionId,
        /// The message's intersection.
        found: IntersectionId,
    },
    /// The measurement belongs to another epoch.
    #[error("{intersection}: measurement seq {seq} is from epoch {found}, expected {expected}")]
    WrongEpoch {
        /// The intersection.
        intersection: IntersectionId,
        /// The message's sequence number.
        seq: u64,
        /// The message's epoch.
        found: u32,
        /// A's epoch.
        expected: u32,
    },
    /// The measurement was made with another matrix.
    #[error("{intersection}: measurement seq {seq} was made with another sensing matrix")]
    WrongFingerprint {
        /// The intersection.
        intersection: IntersectionId,
        /// The message's sequence number.
        seq: u64,
    },
    /// The shape does not match A and the cells per lane.
    #[error(
        "{intersection}: measurement is {z} x {m} with {len} values, expected {expected_z} x {expected_m}"
    )]
    WrongShape {
        /// The intersection.
        intersection: IntersectionId,
        /// Rows claimed.
        z: usize,
        /// Columns claimed.
        m: usize,
        /// Values present.
        len: usize,
        /// Rows of A.
        expected_z: usize,
        /// Cells per lane of the spec.
        expected_m: usize,
    },
    /// A value is NaN, infinite or implausibly large.
    #[error("{intersection}: measurement value #{index} = {value} is not finite or exceeds {max}")]
    BadValue {
        /// The intersection.
        intersection: IntersectionId,
        /// Its row-major index.
        index: usize,
        /// The value.
        value: f32,
        /// The magnitude limit.
        max: f64,
    },
    /// [`Recovery::recover_fused`] before any measurement was pushed.
    #[error("{intersection}: no measurement to recover from (epoch {epoch})")]
    NoMeasurement {
        /// The intersection.
        intersection: IntersectionId,
        /// A's epoch.
        epoch: u32,
    },
}

/// The recovered matrix X̂ (lanes × cells, row-major `f64`), before defuzzification.
#[derive(Debug, Clone, PartialEq)]
pub struct RecoveredMatrix {
    lanes: usize,
    cells: usize,
    values: Vec<f64>,
}

impl RecoveredMatrix {
    /// A matrix from row-major values; `None` if the length does not match.
    pub fn from_values(lanes: usize, cells: usize, values: Vec<f64>) -> Option<Self> {
        (lanes.checked_mul(cells) == Some(values.len())).then_some(Self {
            lanes,
            cells,
            values,
        })
    }

    /// Rows (n lanes).
    pub fn lanes(&self) -> usize {
        self.lanes
    }

    /// Columns (m cells).
    pub fn cells(&self) -> usize {
        self.cells
    }

    /// `X̂[lane, cell]`.
    pub fn get(&self, lane: usize, cell: usize) -> Option<f64> {
        (lane < self.lanes && cell < self.cells).then(|| self.values[lane * self.cells + cell])
    }

    /// All values, row-major.
    pub fn values(&self) -> &[f64] {
        &self.values
    }

    /// `X_defuzi = round(max(X̂, 0))` (half away from zero; saturating at `u32::MAX`).
    pub fn defuzzify(&self) -> VehicleMatrix {
        let mut x = VehicleMatrix::zeros(self.lanes, self.cells);
        for (count, &v) in x.counts_mut().iter_mut().zip(&self.values) {
            *count = defuzzify_value(v);
        }
        x
    }
}

/// `round(max(v, 0))` as a count (NaN maps to 0; decoders never produce one).
pub fn defuzzify_value(v: f64) -> u32 {
    // `as` saturates and maps NaN to 0.
    v.max(0.0).round() as u32
}

/// The defuzzified vehicle matrix X_defuzi (lanes × cells counts, row-major): what the phase
/// rule, the Stage 2 state and the reward read. The same type as the sensor's X.
pub use fuzzylight_proto::VehicleMatrix;

/// What happened while recovering one measurement.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct RecoveryStats {
    /// Measurements recovered.
    pub measurements: u64,
    /// Columns solved.
    pub columns: u64,
    /// BPDN re-solves with a larger δ (infeasible or failed solves).
    pub bpdn_retries: u64,
    /// BPDN columns that fell back to the FISTA estimate after all retries.
    pub bpdn_fallbacks: u64,
    /// FISTA solves that hit the iteration limit before the tolerance.
    pub fista_unconverged: u64,
}

impl RecoveryStats {
    fn add(&mut self, other: &RecoveryStats) {
        self.measurements += other.measurements;
        self.columns += other.columns;
        self.bpdn_retries += other.bpdn_retries;
        self.bpdn_fallbacks += other.bpdn_fallbacks;
        self.fista_unconverged += other.fista_unconverged;
    }
}

/// The result of one recovery.
#[derive(Debug, Clone, PartialEq)]
pub struct Recovered {
    /// X̂.
    pub x_hat: RecoveredMatrix,
    /// X_defuzi = round(max(X̂, 0)).
    pub x_defuzi: VehicleMatrix,
    /// What this recovery needed (retries, fallbacks).
    pub stats: RecoveryStats,
}

/// A per-column decoder: the contract every method implements.
///
/// `solve_column` receives one column `y_j` (length z, finite, validated) and writes `x̂_j`
/// (length n) into `out`; it must always write finite values and never panic, and it
/// records retries and fallbacks in `stats`.
pub trait ColumnDecoder {
    /// Recovers one column.
    fn solve_column(&mut self, y: &[f64], out: &mut [f64], stats: &mut RecoveryStats);
    /// Tunes the decoder to noise of standard deviation `y_std` on y (FISTA's λ, BPDN's δ)
    /// for the columns that follow; a decoder without such a knob ignores it.
    fn set_noise_std(&mut self, _y_std: f64) {}
}

#[derive(Debug)]
enum Solver {
    Bpdn(Box<Bpdn>),
    Fista(Fista),
    LeastSquares(LeastSquares),
}

impl Solver {
    fn column(&mut self) -> &mut dyn ColumnDecoder {
        match self {
            Self::Bpdn(s) => s.as_mut(),
            Self::Fista(s) => s,
            Self::LeastSquares(s) => s,
        }
    }
}

/// The recovery of one intersection for one epoch: A's per-epoch precomputation and the
/// chosen decoder. Build a new one when the epoch rotates.
#[derive(Debug)]
pub struct Recovery {
    intersection: IntersectionId,
    epoch: u32,
    fingerprint: [u8; 32],
    z: usize,
    n: usize,
    m: usize,
    max_abs_value: f64,
    solver: Solver,
    totals: RecoveryStats,
    /// The queue-structure refinement (A's columns precomputed).
    refine: Option<QueueRefiner>,
    /// σ of one measurement's noise on y.
    y_std: f64,
    fuse: Fusion,
    /// The fused measurements, oldest first: (seq, y as f64, z × m row-major).
    window: VecDeque<(u64, Vec<f64>)>,
    /// Scratch: the fused ȳ.
    y_fused: Vec<f64>,
    /// Scratch: each column's noise σ after the change test.
    col_std: Vec<f64>,
    /// σ the decoders were built for (one measurement's times the full window's factor).
    tuned_std: f64,
    /// Under the change test: A's columns (lane l at `l * z..`) and their norms.
    lanes: Option<(Vec<f64>, Vec<f64>)>,
}

/// A's entries as `f64`, row-major z × n (exact: every `f32` is an `f64`).
pub(crate) fn a_f64(a: &SensingMatrix) -> Vec<f64> {
    a.entries().iter().map(|&v| f64::from(v)).collect()
}

impl Recovery {
    /// Precomputes what the method needs from A (once per epoch).
    pub fn new(
        intersection: IntersectionId,
        a: &SensingMatrix,
        cfg: &RecoveryConfig,
    ) -> Result<Self, RecoveryError> {
        cfg.validate()?;
        let single_std = cfg.noise.y_std();
        // The decoders are tuned to the noise of a full window's mean (σ itself for one step).
        let y_std = single_std * cfg.fuse.full_window_std_factor();
        let bad_matrix = |reason: String| RecoveryError::BadMatrix {
            intersection,
            epoch: a.spec().epoch,
            reason,
        };
        let solver = match cfg.method {
            Method::Bpdn => Solver::Bpdn(Box::new(
                Bpdn::new(a, &cfg.bpdn, &cfg.fista, y_std).map_err(|e| e.into_error(bad_matrix))?,
            )),
            Method::Fista => Solver::Fista(
                Fista::new(a, &cfg.fista, y_std).map_err(|e| e.into_error(bad_matrix))?,
            ),
            Method::LeastSquares => {
                Solver::LeastSquares(LeastSquares::new(a).map_err(|e| e.into_error(bad_matrix))?)
            }
        };
        Ok(Self {
            intersection,
            epoch: a.spec().epoch,
            fingerprint: a.fingerprint(),
            z: a.rows(),
            n: a.cols(),
            m: usize::from(a.spec().m),
            max_abs_value: cfg.max_abs_value,
            solver,
            totals: RecoveryStats::default(),
            refine: cfg.queue_prior.clone().map(|p| {
                QueueRefiner::new(p, &a_f64(a), (a.rows(), a.cols(), usize::from(a.spec().m)))
            }),
            y_std: single_std,
            fuse: cfg.fuse,
            window: VecDeque::with_capacity(cfg.fuse.steps as usize),
            y_fused: Vec::new(),
            col_std: Vec::new(),
            tuned_std: y_std,
            lanes: (cfg.fuse.steps > 1 && cfg.fuse.tests_changes(a.rows(), single_std)).then(
                || {
                    let (z, n) = (a.rows(), a.cols());
                    let af = a_f64(a);
                    let cols: Vec<f64> = (0..n)
                        .flat_map(|l| (0..z).map(move |r| (r, l)))
                        .map(|(r, l)| af[r * n + l])
                        .collect();
                    let norms = (0..n)
                        .map(|l| {
                            cols[l * z..(l + 1) * z]
                                .iter()
                                .map(|v| v * v)
                                .sum::<f64>()
                                .sqrt()
                        })
                        .collect();
                    (cols, norms)
                },
            ),
        })
    }

    /// Recovers X from a received measurement after checking intersection, epoch, fingerprint,
    /// shape and values: [`Self::push`] then [`Self::recover_fused`] (with one fused step,
    /// exactly the single-shot decoder).
    pub fn recover(&mut self, msg: &Measurement) -> Result<Recovered, RecoveryError> {
        self.push(msg)?;
        self.recover_fused()
    }

    /// Adds a received measurement to the fusion window after the checks of
    /// [`Self::recover`]; a rejected one changes nothing. Measurements older than the window
    /// (by sequence number, against the newest) are dropped; a repeated sequence number
    /// replaces the earlier values.
    pub fn push(&mut self, msg: &Measurement) -> Result<(), RecoveryError> {
        let h = &msg.header;
        if h.intersection != self.intersection {
            return Err(RecoveryError::WrongIntersection {
                expected: self.intersection,
                found: h.intersection,
            });
        }
        if h.epoch != self.epoch {
            return Err(RecoveryError::WrongEpoch {
                intersection: self.intersection,
                seq: h.seq,
                found: h.epoch,
                expected: self.epoch,
            });
        }
        if msg.fingerprint != self.fingerprint {
            return Err(RecoveryError::WrongFingerprint {
                intersection: self.intersection,
                seq: h.seq,
            });
        }
        self.check_shape(usize::from(msg.z), usize::from(msg.m), msg.values.len())?;
        self.push_values(h.seq, &msg.values)
    }

    /// Adds raw y values (z × m row-major) of sequence number `seq` to the fusion window
    /// after checking length and values.
    pub fn push_values(&mut self, seq: u64, values: &[f32]) -> Result<(), RecoveryError> {
        self.check_values(values)?;
        let steps = u64::from(self.fuse.steps);
        if let Some(&(newest, _)) = self.window.back()
            && newest >= seq.saturating_add(steps)
        {
            return Ok(()); // older than the window
        }
        // Reuse the buffer of the entry that leaves (or of a replaced one).
        let at = self.window.partition_point(|(s, _)| *s < seq);
        if self.window.get(at).is_some_and(|(s, _)| *s == seq) {
            let mut slot = std::mem::take(&mut self.window[at].1);
            self.fill_entry(&mut slot, values);
            self.window[at].1 = slot;
            return Ok(());
        }
        let newest = self.window.back().map_or(seq, |&(s, _)| s.max(seq));
        let mut buf = Vec::new();
        while let Some(&(oldest, _)) = self.window.front() {
            if newest - oldest < steps {
                break;
            }
            if let Some((_, b)) = self.window.pop_front() {
                buf = b;
            }
        }
        self.fill_entry(&mut buf, values);
        let at = self.window.partition_point(|(s, _)| *s < seq);
        self.window.insert(at, (seq, buf));
        Ok(())
    }

    /// A window entry: y (z × m) and, under the change test, each lane's projection
    /// `a_lᵀ y_j` (n × m) after it.
    fn fill_entry(&self, buf: &mut Vec<f64>, values: &[f32]) {
        buf.clear();
        buf.extend(values.iter().map(|&v| f64::from(v)));
        if let Some((cols, _)) = &self.lanes {
            let (z, n, m) = (self.z, self.n, self.m);
            buf.resize(z * m + n * m, 0.0);
            let (y, p) = buf.split_at_mut(z * m);
            // p[l][j] = Σ_r a_l[r] · y[r][j], summed over r in order from −0.0 (as `Sum` does),
            // row by row so that the inner loop runs over contiguous j.
            p.fill(-0.0);
            for (r, y_r) in y.chunks_exact(m).enumerate() {
                for (l, p_l) in p.chunks_exact_mut(m).enumerate() {
                    let c = cols[l * z + r];
                    for (pj, &yj) in p_l.iter_mut().zip(y_r) {
                        *pj += c * yj;
                    }
                }
            }
        }
    }

    /// The measurements in the fusion window, oldest first (sequence numbers).
    pub fn window(&self) -> impl Iterator<Item = u64> + '_ {
        self.window.iter().map(|(s, _)| *s)
    }

    /// Recovers X from the fused measurements of the window; the window stays (a later
    /// measurement slides it).
    pub fn recover_fused(&mut self) -> Result<Recovered, RecoveryError> {
        let Some(&(newest, _)) = self.window.back() else {
            return Err(RecoveryError::NoMeasurement {
                intersection: self.intersection,
                epoch: self.epoch,
            });
        };
        let mut fused = std::mem::take(&mut self.y_fused);
        if self.window.len() > 1 && self.lanes.is_some() {
            let mut col_std = std::mem::take(&mut self.col_std);
            self.fuse_by_column(newest, &mut fused, &mut col_std);
            let out = self.decode_columns(&fused, self.y_std, Some(&col_std));
            self.y_fused = fused;
            self.col_std = col_std;
            return Ok(out);
        }
        let sigma = if self.window.len() == 1 {
            fused.clear();
            fused.extend_from_slice(&self.window[0].1[..self.z * self.m]);
            self.y_std
        } else {
            fused.clear();
            fused.resize(self.z * self.m, 0.0);
            let mut sum = 0.0;
            let mut sq = 0.0;
            for (seq, y) in &self.window {
                let w = self.fuse.weight(newest - seq);
                sum += w;
                sq += w * w;
                for (f, v) in fused.iter_mut().zip(y) {
                    *f += w * v;
                }
            }
            let inv = 1.0 / sum;
            for f in &mut fused {
                *f *= inv;
            }
            self.y_std * sq.sqrt() / sum
        };
        let out = self.decode(&fused, sigma);
        self.y_fused = fused;
        Ok(out)
    }

    fn check_shape(&self, z: usize, m: usize, len: usize) -> Result<(), RecoveryError> {
        if z != self.z || m != self.m || len != self.z * self.m {
            return Err(RecoveryError::WrongShape {
                intersection: self.intersection,
                z,
                m,
                len,
                expected_z: self.z,
                expected_m: self.m,
            });
        }
        Ok(())
    }

    /// Recovers X from raw y values (z × m row-major) after checking length and values,
    /// single-shot (the fusion window is neither used nor changed).
    pub fn recover_values(&mut self, values: &[f32]) -> Result<Recovered, RecoveryError> {
        self.check_values(values)?;
        let y: Vec<f64> = values.iter().map(|&v| f64::from(v)).collect();
        Ok(self.decode(&y, self.y_std))
    }

    fn check_values(&self, values: &[f32]) -> Result<(), RecoveryError> {
        self.check_shape(self.z, self.m, values.len())?;
        if let Some((index, &value)) = values
            .iter()
            .enumerate()
            .find(|(_, v)| !(v.is_finite() && f64::from(v.abs()) <= self.max_abs_value))
        {
            return Err(RecoveryError::BadValue {
                intersection: self.intersection,
                index,
                value,
                max: self.max_abs_value,
            });
        }
        Ok(())
    }

    /// The change-tested fusion ([`Fusion::change_test`]): per column, the weighted mean of
    /// the longest consistent run of measurements ending at the newest, and its noise σ.
    fn fuse_by_column(&self, newest: u64, fused: &mut Vec<f64>, col_std: &mut Vec<f64>) {
        let (z, n, m) = (self.z, self.n, self.m);
        let kappa = self.fuse.change_test;
        let sigma = self.y_std.max(1e-9);
        let len = self.window.len();
        fused.clear();
        fused.resize(z * m, 0.0);
        col_std.clear();
        let norms: &[f64] = self.lanes.as_ref().map_or(&[], |(_, n)| n);
        let mut sum = vec![0.0; n];
        for j in 0..m {
            // The run: from the newest back while each older measurement agrees, lane by lane,
            // with the run's mean (|a_lᵀ(y_k − ȳ)| ≤ κ σ ‖a_l‖ √(1 + 1/run)).
            sum.iter_mut().for_each(|v| *v = 0.0);
            let mut run = 0;
            for (_, entry) in self.window.iter().rev() {
                let p = &entry[z * m..];
                if run > 0 {
                    let k = run as f64;
                    let scale = sigma * (1.0 + 1.0 / k).sqrt();
                    let changed = (0..n)
                        .any(|l| (p[l * m + j] - sum[l] / k).abs() > kappa * scale * norms[l]);
                    if changed {
                        break;
                    }
                }
                for l in 0..n {
                    sum[l] += p[l * m + j];
                }
                run += 1;
            }
            let (mut wsum, mut wsq) = (0.0, 0.0);
            for (seq, y) in self.window.iter().skip(len - run) {
                let w = self.fuse.weight(newest - seq);
                wsum += w;
                wsq += w * w;
                for r in 0..z {
                    fused[r * m + j] += w * y[r * m + j];
                }
            }
            for r in 0..z {
                fused[r * m + j] /= wsum;
            }
            col_std.push(self.y_std * wsq.sqrt() / wsum);
        }
    }

    /// Decodes validated y (z × m, row-major) whose noise has standard deviation `sigma`.
    fn decode(&mut self, y: &[f64], sigma: f64) -> Recovered {
        self.decode_columns(y, sigma, None)
    }

    /// [`Self::decode`], each column `j` tuned to its own noise `col_std[j]` when given.
    fn decode_columns(&mut self, y: &[f64], sigma: f64, col_std: Option<&[f64]>) -> Recovered {
        let (z, n, m) = (self.z, self.n, self.m);
        let mut stats = RecoveryStats {
            measurements: 1,
            ..RecoveryStats::default()
        };
        let mut x = vec![0.0; n * m];
        let mut y_col = vec![0.0; z];
        let mut x_col = vec![0.0; n];
        let solver = self.solver.column();
        for j in 0..m {
            for (r, yc) in y_col.iter_mut().enumerate() {
                *yc = y[r * m + j];
            }
            if let Some(s) = col_std {
                solver.set_noise_std(s[j]);
            }
            solver.solve_column(&y_col, &mut x_col, &mut stats);
            stats.columns += 1;
            for (l, &v) in x_col.iter().enumerate() {
                // The decoders guarantee finite output; keep the guarantee local anyway.
                x[l * m + j] = if v.is_finite() { v } else { 0.0 };
            }
        }
        if col_std.is_some() {
            solver.set_noise_std(self.tuned_std);
        }
        self.totals.add(&stats);
        let x_hat = RecoveredMatrix {
            lanes: n,
            cells: m,
            values: x,
        };
        let mut x_defuzi = x_hat.defuzzify();
        if let Some(refiner) = &mut self.refine {
            match col_std {
                Some(s) => refiner.refine_columns(y, s, x_defuzi.counts_mut()),
                None => refiner.refine(y, sigma, x_defuzi.counts_mut()),
            };
        }
        Recovered {
            x_hat,
            x_defuzi,
            stats,
        }
    }

    /// Counters since this recovery was built.
    pub fn totals(&self) -> RecoveryStats {
        self.totals
    }

    /// The epoch of A.
    pub fn epoch(&self) -> u32 {
        self.epoch
    }
}

/// A setup failure of a decoder, turned into a [`RecoveryError`] with context by [`Recovery`].
#[derive(Debug, Clone, PartialEq)]
pub enum SetupError {
    /// A config field out of range.
    Config {
        /// Which field.
        what: &'static str,
        /// The value.
        value: f64,
        /// What is accepted.
        expected: &'static str,
    },
    /// A is unusable.
    Matrix(String),
}

impl SetupError {
    fn into_error(self, matrix: impl FnOnce(String) -> RecoveryError) -> RecoveryError {
        match self {
            Self::Config {
                what,
                value,
                expected,
            } => RecoveryError::BadConfig {
                what,
                value,
                expected,
            },
            Self::Matrix(reason) => matrix(reason),
        }
    }
}

impl std::fmt::Display for SetupError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Config {
                what,
                value,
                expected,
            } => write!(f, "{what} = {value} ({expected})"),
            Self::Matrix(r) => f.write_str(r),
        }
    }
}
