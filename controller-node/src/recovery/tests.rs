//! Tests of the recovery as a whole: input validation, the accuracy sweep over z and noise for
//! BPDN, FISTA and least squares, FISTA-vs-BPDN agreement, and (ignored) the full sweep, the λ
//! sweep and the timing benchmark.
//!
//! The measurement and the noise are generated here (y = A·X in f64, Box–Muller on a seeded
//! ChaCha8) so the controller's tests need no other node; the formulas are the sensor's and
//! the channel's.

use std::time::Instant;

use fuzzylight_proto::{
    Header, IntersectionId, MatrixSpec, Measurement, NoiseModel, Seconds, SensingMatrix,
};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::*;
use crate::phase_rule::choose_benchmark_phase;

const N: usize = 12;
const M: usize = 20;
const ID: IntersectionId = IntersectionId(4);

fn matrix(z: u16, epoch: u32) -> SensingMatrix {
    SensingMatrix::generate(MatrixSpec {
        z,
        n: N as u16,
        m: M as u16,
        epoch,
        seed: 0xF0221,
    })
    .unwrap()
}

/// Random realistic X: lane l has q_l ~ U{0..=8} waiting vehicles in cells 0..q_l.
fn random_x(rng: &mut ChaCha8Rng) -> Vec<u32> {
    let mut x = vec![0u32; N * M];
    for l in 0..N {
        let q: usize = rng.random_range(0..=8);
        for j in 0..q {
            x[l * M + j] = 1;
        }
    }
    x
}

/// y = A·X (z × m row-major), accumulated in f64 in lane order, as the sensor does.
fn measure(a: &SensingMatrix, x: &[u32]) -> Vec<f32> {
    let z = a.rows();
    let mut y = Vec::with_capacity(z * M);
    for r in 0..z {
        for j in 0..M {
            let acc: f64 = (0..N)
                .map(|l| f64::from(a.get(r, l).unwrap()) * f64::from(x[l * M + j]))
                .sum();
            y.push(acc as f32);
        }
    }
    y
}

/// Adds i.i.d. noise of the model to y.
fn add_noise(y: &mut [f32], noise: NoiseModel, rng: &mut ChaCha8Rng) {
    for v in y.iter_mut() {
        let eta = match noise {
            NoiseModel::None => 0.0,
            NoiseModel::Gaussian { scale } => {
                let u1: f64 = 1.0 - rng.random::<f64>();
                let u2: f64 = rng.random::<f64>();
                scale * (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
            }
            NoiseModel::Uniform { scale } => scale * (2.0 * rng.random::<f64>() - 1.0),
        };
        *v = (f64::from(*v) + eta) as f32;
    }
}

fn truth(x: &[u32]) -> VehicleMatrix {
    VehicleMatrix::from_counts(N, M, x.to_vec()).unwrap()
}

fn config(method: Method, noise: NoiseModel) -> RecoveryConfig {
    RecoveryConfig {
        method,
        noise,
        ..RecoveryConfig::default()
    }
}

fn header(seq: u64, epoch: u32) -> Header {
    Header {
        intersection: ID,
        seq,
        sim_time: Seconds(seq as f64),
        epoch,
    }
}

// ------------------------------------------------------------------ validation

#[test]
fn rejects_bad_measurements_with_typed_errors() {
    let a = matrix(20, 3);
    let mut rec = Recovery::new(ID, &a, &RecoveryConfig::default()).unwrap();
    let good = Measurement {
        header: header(1, 3),
        fingerprint: a.fingerprint(),
        z: 20,
        m: 20,
        values: vec![0.0; 400],
    };
    assert!(rec.recover(&good).is_ok());

    let wrong_id = Measurement {
        header: Header {
            intersection: IntersectionId(5),
            ..good.header
        },
        ..good.clone()
    };
    assert_eq!(
        rec.recover(&wrong_id),
        Err(RecoveryError::WrongIntersection {
            expected: ID,
            found: IntersectionId(5)
        })
    );

    let wrong_epoch = Measurement {
        header: header(2, 4),
        ..good.clone()
    };
    assert_eq!(
        rec.recover(&wrong_epoch),
        Err(RecoveryError::WrongEpoch {
            intersection: ID,
            seq: 2,
            found: 4,
            expected: 3
        })
    );

    let other = matrix(20, 3 + 100);
    let wrong_fp = Measurement {
        fingerprint: other.fingerprint(),
        ..good.clone()
    };
    assert_eq!(
        rec.recover(&wrong_fp),
        Err(RecoveryError::WrongFingerprint {
            intersection: ID,
            seq: 1
        })
    );

    for (z, m, len) in [
        (19u16, 20u16, 380usize),
        (20, 19, 380),
        (20, 20, 399),
        (20, 20, 401),
        (0, 0, 0),
    ] {
        let bad = Measurement {
            z,
            m,
            values: vec![0.0; len],
            ..good.clone()
        };
        assert!(
            matches!(rec.recover(&bad), Err(RecoveryError::WrongShape { .. })),
            "{z} {m} {len}"
        );
    }

    for (i, v) in [
        (0usize, f32::NAN),
        (17, f32::INFINITY),
        (399, f32::NEG_INFINITY),
        (5, 2e6),
        (6, -3e38),
    ] {
        let mut values = vec![1.0; 400];
        values[i] = v;
        let bad = Measurement {
            values,
            ..good.clone()
        };
        match rec.recover(&bad) {
            Err(RecoveryError::BadValue { index, .. }) => assert_eq!(index, i),
            other => panic!("value {v} at {i}: {other:?}"),
        }
    }
    assert!(matches!(
        rec.recover_values(&[0.0; 10]),
        Err(RecoveryError::WrongShape { len: 10, .. })
    ));
    assert_eq!(rec.totals().measurements, 1);
}

#[test]
fn rejects_bad_configs() {
    let a = matrix(8, 1);
    let cfg = RecoveryConfig {
        max_abs_value: 0.0,
        ..RecoveryConfig::default()
    };
    assert!(matches!(
        Recovery::new(ID, &a, &cfg),
        Err(RecoveryError::BadConfig {
            what: "max_abs_value",
            ..
        })
    ));
    let cfg = RecoveryConfig {
        noise: NoiseModel::Gaussian {
            scale: f64::INFINITY,
        },
        ..RecoveryConfig::default()
    };
    assert!(matches!(
        Recovery::new(ID, &a, &cfg),
        Err(RecoveryError::BadConfig {
            what: "noise scale",
            ..
        })
    ));
    let cfg = RecoveryConfig {
        fista: FistaConfig {
            tol: 0.0,
            ..FistaConfig::default()
        },
        ..RecoveryConfig::default()
    };
    assert!(matches!(
        Recovery::new(ID, &a, &cfg),
        Err(RecoveryError::BadConfig {
            what: "fista.tol",
            ..
        })
    ));
    let cfg = RecoveryConfig {
        method: Method::Bpdn,
        bpdn: BpdnConfig {
            max_iter: 0,
            ..BpdnConfig::default()
        },
        ..RecoveryConfig::default()
    };
    assert!(matches!(
        Recovery::new(ID, &a, &cfg),
        Err(RecoveryError::BadConfig {
            what: "bpdn.max_iter",
            ..
        })
    ));
}

#[test]
fn defuzzify_rounds_and_clips() {
    let x =
        RecoveredMatrix::from_values(1, 7, vec![-3.0, 0.49, 0.5, 1.49, 2.51, -0.0, 1e30]).unwrap();
    assert_eq!(x.defuzzify().counts(), &[0, 0, 1, 1, 3, 0, u32::MAX]);
    assert_eq!(defuzzify_value(f64::NAN), 0);
    assert!(RecoveredMatrix::from_values(2, 3, vec![0.0; 5]).is_none());
}

/// Every method, noise-free, z = 20: X is recovered exactly and the decision matches the
/// truth; the column layout (y column j ↔ X column j) is right.
#[test]
fn every_method_is_exact_without_noise_at_z20() {
    let a = matrix(20, 9);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for method in [Method::Bpdn, Method::Fista, Method::LeastSquares] {
        let mut rec = Recovery::new(ID, &a, &config(method, NoiseModel::None)).unwrap();
        for seq in 0..5 {
            let x = random_x(&mut rng);
            let msg = Measurement {
                header: header(seq, 9),
                fingerprint: a.fingerprint(),
                z: 20,
                m: 20,
                values: measure(&a, &x),
            };
            let out = rec.recover(&msg).unwrap();
            assert_eq!(out.x_defuzi, truth(&x), "{method:?}");
            assert_eq!(out.stats.columns, 20);
            assert_eq!(out.stats.bpdn_fallbacks, 0);
            for (got, want) in out.x_hat.values().iter().zip(&x) {
                assert!(
                    (got - f64::from(*want)).abs() < 0.05,
                    "{method:?}: {got} vs {want}"
                );
            }
        }
    }
}

mod hostile {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]

        /// Any values (NaN, infinities, huge, subnormal) give a typed error or a recovery
        /// with finite X̂ — never a panic.
        #[test]
        fn any_values_error_or_finite(
            values in prop::collection::vec(
                prop_oneof![any::<f32>(), -1e6f32..1e6, Just(0.0f32), -50f32..50.0],
                8 * 20,
            ),
            method in prop_oneof![Just(Method::Bpdn), Just(Method::Fista), Just(Method::LeastSquares)],
        ) {
            let a = matrix(8, 2);
            let mut rec = Recovery::new(ID, &a, &config(method, NoiseModel::Gaussian { scale: 1.0 })).unwrap();
            match rec.recover_values(&values) {
                Ok(out) => {
                    prop_assert!(out.x_hat.values().iter().all(|v| v.is_finite()));
                    prop_assert!(choose_benchmark_phase(&out.x_defuzi).is_ok());
                }
                Err(RecoveryError::BadValue { index, .. }) => {
                    let v = values[index];
                    prop_assert!(!v.is_finite() || f64::from(v.abs()) > 1e6);
                }
                Err(e) => prop_assert!(false, "unexpected {e}"),
            }
        }
    }
}

// ------------------------------------------------------------------ the sweep

#[derive(Debug, Default, Clone, Copy)]
struct Score {
    exact_entries: usize,
    entries: usize,
    phase_ok: usize,
    decisions: usize,
    fallbacks: u64,
    unconverged: u64,
}

impl Score {
    fn exact(&self) -> f64 {
        self.exact_entries as f64 / self.entries as f64
    }
    fn phase(&self) -> f64 {
        self.phase_ok as f64 / self.decisions as f64
    }
}

#[derive(Debug, Default, Clone, Copy)]
struct CaseResult {
    bpdn: Score,
    fista: Score,
    ls: Score,
    /// FISTA vs BPDN: equal entries of X_defuzi, equal phase decisions.
    agree_entries: usize,
    agree_phase: usize,
}

fn evaluate(
    z: u16,
    noise: NoiseModel,
    trials: usize,
    seed: u64,
    fista: &FistaConfig,
) -> CaseResult {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ (u64::from(z) << 32));
    let mut res = CaseResult::default();
    for t in 0..trials {
        // A new epoch (new A) every 5 decisions.
        let a = matrix(z, (t / 5) as u32);
        let x = random_x(&mut rng);
        let mut y = measure(&a, &x);
        add_noise(&mut y, noise, &mut rng);
        let truth = truth(&x);
        let want = choose_benchmark_phase(&truth).unwrap().phase;
        let mut decoded = Vec::new();
        for (method, score) in [
            (Method::Bpdn, &mut res.bpdn),
            (Method::Fista, &mut res.fista),
            (Method::LeastSquares, &mut res.ls),
        ] {
            let cfg = RecoveryConfig {
                fista: fista.clone(),
                ..config(method, noise)
            };
            let mut rec = Recovery::new(ID, &a, &cfg).unwrap();
            let out = rec.recover_values(&y).unwrap();
            score.exact_entries += out
                .x_defuzi
                .counts()
                .iter()
                .zip(truth.counts())
                .filter(|(a, b)| a == b)
                .count();
            score.entries += N * M;
            let got = choose_benchmark_phase(&out.x_defuzi).unwrap().phase;
            score.phase_ok += usize::from(got == want);
            score.decisions += 1;
            score.fallbacks += out.stats.bpdn_fallbacks;
            score.unconverged += out.stats.fista_unconverged;
            decoded.push((out.x_defuzi, got));
        }
        res.agree_entries += decoded[0]
            .0
            .counts()
            .iter()
            .zip(decoded[1].0.counts())
            .filter(|(a, b)| a == b)
            .count();
        res.agree_phase += usize::from(decoded[0].1 == decoded[1].1);
    }
    res
}

const NOISES: [(&str, NoiseModel); 3] = [
    ("none", NoiseModel::None),
    ("gaussian:1", NoiseModel::Gaussian { scale: 1.0 }),
    ("uniform:1", NoiseModel::Uniform { scale: 1.0 }),
];
const ZS: [u16; 6] = [4, 6, 8, 12, 16, 20];

fn sweep(trials: usize, fista: &FistaConfig) -> Vec<(u16, &'static str, CaseResult)> {
    let mut rows = Vec::new();
    println!(
        "recovery sweep: {trials} decisions per cell, n = {N}, m = {M}, queues q_l ~ U{{0..=8}} from the stop line"
    );
    println!(
        "exact = fraction of X_defuzi entries equal to X; phase = fraction of decisions equal to the rule on the true X"
    );
    println!(
        "agree = FISTA vs BPDN (entries / phases); fb = BPDN fallbacks to FISTA; unconv = FISTA columns at the iteration limit"
    );
    println!(
        "{:>3} {:>11} | {:>7} {:>7} | {:>7} {:>7} | {:>7} {:>7} | {:>7} {:>7} | {:>4} {:>6}",
        "z",
        "noise",
        "bpdn",
        "phase",
        "fista",
        "phase",
        "lsq",
        "phase",
        "agree",
        "agreeP",
        "fb",
        "unconv"
    );
    for z in ZS {
        for (name, noise) in NOISES {
            let r = evaluate(z, noise, trials, 17, fista);
            let e = (trials * N * M) as f64;
            println!(
                "{z:>3} {name:>11} | {:>7.4} {:>7.3} | {:>7.4} {:>7.3} | {:>7.4} {:>7.3} | {:>7.4} {:>7.3} | {:>4} {:>6}",
                r.bpdn.exact(),
                r.bpdn.phase(),
                r.fista.exact(),
                r.fista.phase(),
                r.ls.exact(),
                r.ls.phase(),
                r.agree_entries as f64 / e,
                r.agree_phase as f64 / trials as f64,
                r.bpdn.fallbacks,
                r.fista.unconverged,
            );
            rows.push((z, name, r));
        }
    }
    rows
}

/// The accuracy table at a test-sized sample, with lower bounds well below what was measured
/// (see the crate report), so a regression in any decoder fails here.
#[test]
fn accuracy_sweep_lower_bounds() {
    let rows = sweep(30, &FistaConfig::default());
    let get = |z: u16, noise: &str| rows.iter().find(|r| r.0 == z && r.1 == noise).unwrap().2;

    // Noise-free: exact for every method once z ≥ n, except that FISTA's λ_min = 0.01 bias
    // shows on the rare ill-conditioned square A (z = n = 12: 99.78 % over 300 decisions).
    for z in [12, 16, 20] {
        let r = get(z, "none");
        assert_eq!(r.bpdn.exact(), 1.0, "bpdn z={z}");
        assert_eq!(r.ls.exact(), 1.0, "ls z={z}");
        if z == 12 {
            assert!(r.fista.exact() >= 0.995, "fista z={z}: {r:?}");
        } else {
            assert_eq!(r.fista.exact(), 1.0, "fista z={z}");
        }
    }
    // z = 8 < n: the columns near the stop line hold 10–11 vehicles of 12 lanes (not sparse),
    // so even noise-free recovery is only ~92 % exact (measured).
    let r = get(8, "none");
    assert!(r.bpdn.exact() >= 0.9 && r.fista.exact() >= 0.9, "{r:?}");

    // Gaussian 1: at z = 20 high accuracy; at z = 12 and 16 CS is far ahead of least
    // squares (measured 0.88 vs 0.70 and 0.89 vs 0.77).
    let r = get(20, "gaussian:1");
    assert!(r.bpdn.exact() >= 0.9 && r.fista.exact() >= 0.9, "{r:?}");
    assert!(r.fista.phase() >= 0.65 && r.bpdn.phase() >= 0.65, "{r:?}");
    for z in [12, 16] {
        let r = get(z, "gaussian:1");
        assert!(
            r.bpdn.exact() > r.ls.exact() + 0.05 && r.fista.exact() > r.ls.exact() + 0.05,
            "z={z}: {r:?}"
        );
    }
    let r = get(20, "uniform:1");
    assert!(r.bpdn.exact() >= 0.95 && r.fista.exact() >= 0.95, "{r:?}");

    // FISTA agrees with BPDN: ≥ 99 % of entries without noise (z ≥ 8), ≥ 96 % with noise
    // (measured 97.7–99.2 % over 60 decisions), and on most phase decisions.
    for (z, noise, r) in &rows {
        let e = (30 * N * M) as f64;
        let agree = r.agree_entries as f64 / e;
        let (min, min_phase) = if *noise == "none" {
            (if *z >= 8 { 0.99 } else { 0.98 }, 0.9)
        } else {
            (0.96, 0.6)
        };
        assert!(
            agree >= min,
            "z={z} {noise}: FISTA/BPDN agree on {agree:.4} of entries"
        );
        let agree_phase = r.agree_phase as f64 / 30.0;
        assert!(
            agree_phase >= min_phase,
            "z={z} {noise}: FISTA/BPDN agree on {agree_phase:.3} of phases"
        );
        // At most 2 % of columns at the iteration limit (only at z ≤ 6 without noise).
        assert!(
            r.fista.unconverged <= 12,
            "z={z} {noise}: {} columns unconverged",
            r.fista.unconverged
        );
        assert_eq!(r.bpdn.fallbacks, 0, "z={z} {noise}");
    }
}

/// The full sweep with more decisions per cell.
/// `cargo test -p fuzzylight-controller-node --release -- --ignored full_sweep --nocapture`
#[test]
#[ignore = "long; prints the full accuracy table"]
fn full_sweep() {
    sweep(300, &FistaConfig::default());
}

/// How FISTA's λ was chosen: agreement with BPDN and own accuracy over λ per σ√z.
/// `cargo test -p fuzzylight-controller-node --release -- --ignored lambda_sweep --nocapture`
#[test]
#[ignore = "long; prints the λ comparison"]
fn lambda_sweep() {
    let trials = 60;
    println!(
        "{:>6} {:>3} {:>11} | {:>7} {:>7} | {:>7} {:>7} | {:>7} {:>7} | {:>6}",
        "λ/σ√z", "z", "noise", "fista", "phase", "bpdn", "phase", "agree", "agreeP", "unconv"
    );
    for per in [0.25, 0.5, 0.75, 0.9, 1.0, 1.1, 1.25, 1.5, 2.0] {
        for z in ZS {
            for (name, noise) in &NOISES[1..] {
                let cfg = FistaConfig {
                    lambda_per_std: per,
                    ..FistaConfig::default()
                };
                let r = evaluate(z, *noise, trials, 99, &cfg);
                let e = (trials * N * M) as f64;
                println!(
                    "{per:>6} {z:>3} {name:>11} | {:>7.4} {:>7.3} | {:>7.4} {:>7.3} | {:>7.4} {:>7.3} | {:>6}",
                    r.fista.exact(),
                    r.fista.phase(),
                    r.bpdn.exact(),
                    r.bpdn.phase(),
                    r.agree_entries as f64 / e,
                    r.agree_phase as f64 / trials as f64,
                    r.fista.unconverged
                );
            }
        }
    }
    for min in [0.001, 0.003, 0.01, 0.03, 0.1] {
        for z in [4u16, 6, 8] {
            let cfg = FistaConfig {
                lambda_min: min,
                ..FistaConfig::default()
            };
            let r = evaluate(z, NoiseModel::None, trials, 99, &cfg);
            let e = (trials * N * M) as f64;
            println!(
                "λmin {min:>6} z={z:>2} none | fista {:>7.4} bpdn {:>7.4} | agree {:>7.4} | unconv {}",
                r.fista.exact(),
                r.bpdn.exact(),
                r.agree_entries as f64 / e,
                r.fista.unconverged
            );
        }
    }
}

/// This thread's CPU time (Linux `/proc/thread-self/schedstat`, ns on CPU), so the timing is
/// not inflated by other processes on a shared machine; `None` elsewhere.
fn thread_cpu_seconds() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    let ns: f64 = s.split_whitespace().next()?.parse().ok()?;
    Some(ns * 1e-9)
}

/// µs per decision (20 columns) for each method, after the per-epoch setup: wall time and
/// this thread's CPU time.
/// `cargo test -p fuzzylight-controller-node --release -- --ignored decision_timing --nocapture`
#[test]
#[ignore = "timing; run in release"]
fn decision_timing() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    println!(
        "µs per decision (m = 20 columns), wall / thread CPU; setup = per-epoch precomputation"
    );
    for z in [8u16, 20] {
        for (name, noise) in NOISES {
            let a = matrix(z, 1);
            let inputs: Vec<Vec<f32>> = (0..50)
                .map(|_| {
                    let mut y = measure(&a, &random_x(&mut rng));
                    add_noise(&mut y, noise, &mut rng);
                    y
                })
                .collect();
            let mut line = format!("z={z:>2} {name:>11}:");
            for method in [Method::Bpdn, Method::Fista, Method::LeastSquares] {
                let t0 = Instant::now();
                let mut rec = Recovery::new(ID, &a, &config(method, noise)).unwrap();
                let setup = t0.elapsed();
                let reps = if method == Method::Bpdn { 2 } else { 20 };
                let (t1, c1) = (Instant::now(), thread_cpu_seconds());
                for _ in 0..reps {
                    for y in &inputs {
                        std::hint::black_box(rec.recover_values(y).unwrap());
                    }
                }
                let count = (reps * inputs.len()) as f64;
                let wall = t1.elapsed().as_secs_f64() * 1e6 / count;
                let cpu = match (c1, thread_cpu_seconds()) {
                    (Some(a), Some(b)) => (b - a) * 1e6 / count,
                    _ => f64::NAN,
                };
                line += &format!(
                    "  {method:?} {wall:>7.1} / {cpu:>7.1} (setup {:>5.1})",
                    setup.as_secs_f64() * 1e6
                );
            }
            println!("{line}");
        }
    }
}
