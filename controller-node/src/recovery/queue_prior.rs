//! Queue-structured refinement of a recovered X: waiting vehicles stand in one contiguous
//! block per lane (a queue from the stop line, or, while a green discharges it, a block that
//! starts a few cells back), cells hold 0, 1 or — where two fronts fall into one 8 m cell —
//! 2 vehicles.
//!
//! Given y' (z × m), A and a starting X (the column decoder's `X_defuzi`), this finds the
//! maximum a-posteriori X under Gaussian noise of the link's standard deviation σ and a
//! per-lane Markov prior along the cells, by block coordinate descent: for one lane at a time
//! (the others fixed) the exact optimum over all its 20 cells by dynamic programming (Viterbi
//! over the states *before the block*, *1*, *2*, *after the block*), then the next lane, until
//! a sweep changes nothing (at most [`QueuePrior::sweeps`]). The data term of cell j of lane l
//! holding s vehicles is `(s²‖a_l‖² − 2 s a_lᵀ r_j) / 2σ²`, with r_j the residual of column j
//! without lane l, so one lane costs O(m·z) and a sweep O(n·m·z) — a few microseconds.
//!
//! Every sweep lowers the posterior cost or leaves X as it is, so the result is never worse
//! under the model than the start; without noise (σ = 0) a floor σ keeps the costs finite and
//! the data dominate. IO-free.

use serde::{Deserialize, Serialize};

/// The prior's costs (negative log-probabilities, nats) and the search's bounds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct QueuePrior {
    /// Starting the block of waiting vehicles at the stop line (paid once per lane with any).
    pub enter: f64,
    /// Starting it further back (a queue whose front is discharging).
    pub enter_later: f64,
    /// Staying empty from one cell to the next before the block.
    pub empty: f64,
    /// Continuing the block into the next cell.
    pub stay: f64,
    /// A 2 in a cell (two fronts in one 8 m cell).
    pub double: f64,
    /// Ending the block before the last cell.
    pub exit: f64,
    /// A second block after the first has ended.
    pub second_block: f64,
    /// Most sweeps over the lanes.
    pub sweeps: usize,
    /// The σ used when the link is assumed noise-free.
    pub sigma_floor: f64,
}

impl Default for QueuePrior {
    fn default() -> Self {
        Self {
            enter: 1.0,
            enter_later: 4.0,
            empty: 0.05,
            stay: 0.2,
            double: 2.5,
            exit: 1.6,
            second_block: 6.0,
            sweeps: 4,
            sigma_floor: 0.05,
        }
    }
}

// States of the chain along a lane's cells.
const BEFORE: usize = 0;
const ONE: usize = 1;
const TWO: usize = 2;
const AFTER: usize = 3;
const STATES: usize = 4;

fn count(state: usize) -> u32 {
    match state {
        ONE => 1,
        TWO => 2,
        _ => 0,
    }
}

impl QueuePrior {
    /// The transition cost from `a` to `b`.
    fn step(&self, a: usize, b: usize) -> f64 {
        let in_block = |s| s == ONE || s == TWO;
        let double = if b == TWO { self.double } else { 0.0 };
        match (a, b) {
            (BEFORE, BEFORE) => self.empty,
            (AFTER, AFTER) => 0.0,
            (BEFORE, _) if in_block(b) => self.enter_later + double,
            (AFTER, _) if in_block(b) => self.second_block + double,
            (_, AFTER) if in_block(a) => self.exit,
            (_, _) if in_block(a) && in_block(b) => self.stay + double,
            _ => f64::INFINITY,
        }
    }

    /// The cost of the first cell's state (the chain starts before the block).
    fn first(&self, b: usize) -> f64 {
        match b {
            BEFORE => 0.0,
            ONE => self.enter,
            TWO => self.enter + self.double,
            _ => f64::INFINITY,
        }
    }

    /// Refines `x` (n × m counts, row-major, lane-major) in place against `y` (z × m,
    /// row-major) and `a` (z × n, row-major), assuming noise of standard deviation `sigma` on
    /// each y entry. Returns the sweeps run. A one-off convenience: a decoder that refines
    /// many measurements against one A builds a [`QueueRefiner`] once.
    ///
    /// # Panics
    /// If the slices do not have the lengths `z`, `n` and `m` imply (a caller bug).
    pub fn refine(
        &self,
        a: &[f64],
        y: &[f64],
        (z, n, m): (usize, usize, usize),
        sigma: f64,
        x: &mut [u32],
    ) -> usize {
        QueueRefiner::new(self.clone(), a, (z, n, m)).refine(y, sigma, x)
    }
}

/// [`QueuePrior::refine`] for one A: the columns of A and their squared norms computed once
/// (per epoch), the scratch of the dynamic programme kept between calls, so refining one
/// measurement allocates nothing.
#[derive(Debug, Clone)]
pub struct QueueRefiner {
    prior: QueuePrior,
    z: usize,
    n: usize,
    m: usize,
    /// Column l of A (length z) at `cols[l * z..(l + 1) * z]`.
    cols: Vec<f64>,
    norms: Vec<f64>,
    res: Vec<f64>,
    cost: Vec<[f64; STATES]>,
    back: Vec<[usize; STATES]>,
    g: Vec<f64>,
    /// 1 / 2σ_j² per column.
    inv: Vec<f64>,
}

impl QueueRefiner {
    /// The refiner of `prior` for `a` (z × n, row-major) and measurements of m columns.
    ///
    /// # Panics
    /// If `a` does not hold z·n entries (a caller bug).
    pub fn new(prior: QueuePrior, a: &[f64], (z, n, m): (usize, usize, usize)) -> Self {
        assert_eq!(a.len(), z * n, "queue prior: A's shape");
        let mut cols = vec![0.0; z * n];
        for l in 0..n {
            for r in 0..z {
                cols[l * z + r] = a[r * n + l];
            }
        }
        let norms = (0..n)
            .map(|l| cols[l * z..(l + 1) * z].iter().map(|v| v * v).sum())
            .collect();
        Self {
            prior,
            z,
            n,
            m,
            cols,
            norms,
            res: vec![0.0; z * m],
            cost: vec![[0.0; STATES]; m],
            back: vec![[0; STATES]; m],
            g: vec![0.0; m],
            inv: vec![0.0; m],
        }
    }

    /// Refines `x` (n × m counts) in place against `y` (z × m) assuming noise of standard
    /// deviation `sigma` on each y entry; returns the sweeps run.
    ///
    /// # Panics
    /// If `y` or `x` do not have the lengths z·m and n·m (a caller bug).
    pub fn refine(&mut self, y: &[f64], sigma: f64, x: &mut [u32]) -> usize {
        let sigma = sigma.max(self.prior.sigma_floor);
        let inv = 1.0 / (2.0 * sigma * sigma);
        self.inv.clear();
        self.inv.resize(self.m, inv);
        self.refine_inner(y, x)
    }

    /// [`Self::refine`] with noise of standard deviation `sigmas[j]` on column `j` of y.
    ///
    /// # Panics
    /// If `sigmas` does not hold m values, or on the shapes of [`Self::refine`].
    pub fn refine_columns(&mut self, y: &[f64], sigmas: &[f64], x: &mut [u32]) -> usize {
        assert_eq!(sigmas.len(), self.m, "queue prior: one sigma per column");
        self.inv.clear();
        for &s in sigmas {
            let s = s.max(self.prior.sigma_floor);
            self.inv.push(1.0 / (2.0 * s * s));
        }
        self.refine_inner(y, x)
    }

    fn refine_inner(&mut self, y: &[f64], x: &mut [u32]) -> usize {
        let (z, n, m) = (self.z, self.n, self.m);
        assert_eq!((y.len(), x.len()), (z * m, n * m), "queue prior: shapes");
        if m == 0 || n == 0 {
            return 0;
        }
        let prior = &self.prior;
        let inv = &self.inv;
        // Residual R = Y − A X, z × m row-major.
        let res = &mut self.res;
        res.copy_from_slice(y);
        for l in 0..n {
            let col = &self.cols[l * z..(l + 1) * z];
            for j in 0..m {
                let s = f64::from(x[l * m + j]);
                if s != 0.0 {
                    for (r, &c) in col.iter().enumerate() {
                        res[r * m + j] -= c * s;
                    }
                }
            }
        }
        let (cost, back, g) = (&mut self.cost, &mut self.back, &mut self.g);
        let mut sweeps = 0;
        while sweeps < prior.sweeps {
            sweeps += 1;
            let mut changed = false;
            for l in 0..n {
                let col = &self.cols[l * z..(l + 1) * z];
                let norm = self.norms[l];
                // g_j = a_lᵀ r_j without lane l.
                for (j, gj) in g.iter_mut().enumerate() {
                    let s = f64::from(x[l * m + j]);
                    let dot: f64 = col
                        .iter()
                        .enumerate()
                        .map(|(r, &c)| c * res[r * m + j])
                        .sum();
                    *gj = dot + norm * s;
                }
                let data = |j: usize, state: usize| {
                    let s = f64::from(count(state));
                    (s * s * norm - 2.0 * s * g[j]) * inv[j]
                };
                for (b, c) in cost[0].iter_mut().enumerate() {
                    *c = prior.first(b) + data(0, b);
                }
                for j in 1..m {
                    for b in 0..STATES {
                        let (best, arg) = (0..STATES)
                            .map(|p| (cost[j - 1][p] + prior.step(p, b), p))
                            .fold(
                                (f64::INFINITY, 0),
                                |acc, c| if c.0 < acc.0 { c } else { acc },
                            );
                        cost[j][b] = best + data(j, b);
                        back[j][b] = arg;
                    }
                }
                let mut state = (0..STATES)
                    .fold((f64::INFINITY, 0), |acc, b| {
                        if cost[m - 1][b] < acc.0 {
                            (cost[m - 1][b], b)
                        } else {
                            acc
                        }
                    })
                    .1;
                for j in (0..m).rev() {
                    let new = count(state);
                    let old = x[l * m + j];
                    if new != old {
                        changed = true;
                        let d = f64::from(new) - f64::from(old);
                        for (r, &c) in col.iter().enumerate() {
                            res[r * m + j] -= c * d;
                        }
                        x[l * m + j] = new;
                    }
                    if j > 0 {
                        state = back[j][state];
                    }
                }
            }
            if !changed {
                break;
            }
        }
        sweeps
    }
}

/// Serde of `RecoveryConfig::queue_prior` in human-readable formats (TOML, JSON): `false`
/// (off), `true` (on, the default costs) or a table of [`QueuePrior`]'s fields (on, the unnamed
/// fields at their defaults); written back as `false` or the table. Binary formats (the
/// recordings' postcard) keep the plain `Option`.
pub(crate) mod toggle {
    use std::fmt;

    use super::QueuePrior;
    use serde::de::{self, MapAccess, Visitor};
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub(crate) fn serialize<S: Serializer>(
        prior: &Option<QueuePrior>,
        s: S,
    ) -> Result<S::Ok, S::Error> {
        if !s.is_human_readable() {
            return prior.serialize(s);
        }
        match prior {
            None => false.serialize(s),
            Some(p) => p.serialize(s),
        }
    }

    struct Setting;

    impl<'de> Visitor<'de> for Setting {
        type Value = Option<QueuePrior>;

        fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
            f.write_str("true, false or a table of the queue prior's costs")
        }

        fn visit_bool<E: de::Error>(self, on: bool) -> Result<Self::Value, E> {
            Ok(on.then(QueuePrior::default))
        }

        fn visit_unit<E: de::Error>(self) -> Result<Self::Value, E> {
            Ok(None)
        }

        fn visit_none<E: de::Error>(self) -> Result<Self::Value, E> {
            Ok(None)
        }

        fn visit_some<D: Deserializer<'de>>(self, d: D) -> Result<Self::Value, D::Error> {
            d.deserialize_any(Setting)
        }

        fn visit_map<A: MapAccess<'de>>(self, map: A) -> Result<Self::Value, A::Error> {
            QueuePrior::deserialize(de::value::MapAccessDeserializer::new(map)).map(Some)
        }
    }

    pub(crate) fn deserialize<'de, D: Deserializer<'de>>(
        d: D,
    ) -> Result<Option<QueuePrior>, D::Error> {
        if !d.is_human_readable() {
            return Option::<QueuePrior>::deserialize(d);
        }
        d.deserialize_any(Setting)
    }
}

#[cfg(test)]
mod tests {
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;

    fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
        // Box–Muller.
        let (u, v): (f64, f64) = (rng.random::<f64>().max(1e-12), rng.random());
        (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
    }

    /// Lanes with queues from the stop line (one with a 2 at the front, one discharging).
    fn queues(n: usize, m: usize) -> Vec<u32> {
        let mut x = vec![0u32; n * m];
        for l in 0..n {
            let (start, len) = match l % 4 {
                0 => (0, 6),
                1 => (3, 4),
                2 => (0, 0),
                _ => (0, 11),
            };
            for j in start..(start + len).min(m) {
                x[l * m + j] = 1;
            }
        }
        x[0] = 2;
        x
    }

    fn measure(a: &[f64], x: &[u32], (z, n, m): (usize, usize, usize), noise: &[f64]) -> Vec<f64> {
        let mut y = noise.to_vec();
        for r in 0..z {
            for j in 0..m {
                for l in 0..n {
                    y[r * m + j] += a[r * n + l] * f64::from(x[l * m + j]);
                }
            }
        }
        y
    }

    #[test]
    fn noise_free_truth_is_a_fixed_point_and_a_wrong_start_is_repaired() {
        let (z, n, m) = (20, 12, 20);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let a: Vec<f64> = (0..z * n).map(|_| gaussian(&mut rng)).collect();
        let truth = queues(n, m);
        let y = measure(&a, &truth, (z, n, m), &vec![0.0; z * m]);
        let prior = QueuePrior::default();
        let mut x = truth.clone();
        assert_eq!(prior.refine(&a, &y, (z, n, m), 0.0, &mut x), 1);
        assert_eq!(x, truth);
        // From nothing at all, the data bring every vehicle back.
        let mut x = vec![0; n * m];
        prior.refine(&a, &y, (z, n, m), 0.0, &mut x);
        assert_eq!(x, truth);
    }

    #[test]
    fn under_heavy_noise_the_prior_recovers_more_queues_than_rounding_least_squares() {
        let (z, n, m) = (20, 12, 20);
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let truth = queues(n, m);
        let (mut refined_exact, mut start_exact) = (0, 0);
        for _ in 0..30 {
            let a: Vec<f64> = (0..z * n).map(|_| gaussian(&mut rng)).collect();
            let noise: Vec<f64> = (0..z * m).map(|_| 3.0 * gaussian(&mut rng)).collect();
            let y = measure(&a, &truth, (z, n, m), &noise);
            // The start: the truth with about a quarter of its cells flipped.
            let mut start: Vec<u32> = truth
                .iter()
                .map(|&t| {
                    if rng.random_range(0..4) == 0 {
                        1 - t.min(1)
                    } else {
                        t
                    }
                })
                .collect();
            start_exact += start.iter().zip(&truth).filter(|(a, b)| a == b).count();
            QueuePrior::default().refine(&a, &y, (z, n, m), 3.0, &mut start);
            refined_exact += start.iter().zip(&truth).filter(|(a, b)| a == b).count();
        }
        assert!(
            refined_exact > start_exact,
            "refined {refined_exact} vs start {start_exact} exact entries"
        );
    }
}

#[cfg(test)]
mod config_tests {
    use crate::recovery::{QueuePrior, RecoveryConfig};

    #[test]
    fn a_negative_or_non_finite_cost_is_refused_by_name() {
        for (field, prior) in [
            (
                "queue_prior.stay",
                QueuePrior {
                    stay: -1.0,
                    ..QueuePrior::default()
                },
            ),
            (
                "queue_prior.enter",
                QueuePrior {
                    enter: f64::NAN,
                    ..QueuePrior::default()
                },
            ),
            (
                "queue_prior.sigma_floor",
                QueuePrior {
                    sigma_floor: 0.0,
                    ..QueuePrior::default()
                },
            ),
        ] {
            let cfg = RecoveryConfig {
                queue_prior: Some(prior),
                ..RecoveryConfig::default()
            };
            let e = cfg.validate().unwrap_err().to_string();
            assert!(e.contains(field), "{e}");
        }
        let ok = RecoveryConfig {
            queue_prior: Some(QueuePrior::default()),
            ..RecoveryConfig::default()
        };
        ok.validate().unwrap();
    }

    #[test]
    fn a_config_turns_the_prior_off_with_false_and_on_with_true_or_a_table() {
        let parse = |text: &str| toml::from_str::<RecoveryConfig>(text).map(|c| c.queue_prior);
        assert_eq!(
            parse("").unwrap(),
            Some(QueuePrior::default()),
            "on by default"
        );
        assert_eq!(parse("queue_prior = false").unwrap(), None);
        assert_eq!(
            parse("queue_prior = true").unwrap(),
            Some(QueuePrior::default())
        );
        let table = parse("[queue_prior]\nstay = 0.5").unwrap().unwrap();
        assert_eq!(
            table,
            QueuePrior {
                stay: 0.5,
                ..QueuePrior::default()
            }
        );
        let e = parse("[queue_prior]\nstai = 0.5").unwrap_err().to_string();
        assert!(e.contains("stai"), "an unknown field is named: {e}");
        let e = parse("queue_prior = 3").unwrap_err().to_string();
        assert!(e.contains("true, false or a table"), "{e}");
        // Written back as it reads.
        for c in [RecoveryConfig::default(), RecoveryConfig::single_shot()] {
            let text = toml::to_string(&c).unwrap();
            assert_eq!(
                toml::from_str::<RecoveryConfig>(&text).unwrap(),
                c,
                "{text}"
            );
        }
    }
}
