//! Ornstein–Uhlenbeck exploration noise ε (seconds of green), seeded.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::config::OuConfig;

/// One OU process: `x ← x + θ(μ − x)dt + σ√dt·ξ`, ξ ~ N(0, 1), starting at μ.
///
/// Give every intersection its own process (its own seed) when exploring in parallel.
#[derive(Debug, Clone)]
pub struct OuNoise {
    config: OuConfig,
    x: f64,
    rng: ChaCha8Rng,
}

impl OuNoise {
    /// A process at `x = μ` whose draws come from ChaCha8 seeded with `seed`.
    pub fn new(config: OuConfig, seed: u64) -> Self {
        Self {
            config,
            x: config.mu,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// Advances one step and returns the new value.
    pub fn sample(&mut self) -> f32 {
        let OuConfig {
            theta,
            dt,
            sigma,
            mu,
        } = self.config;
        self.x += theta * (mu - self.x) * dt + sigma * dt.sqrt() * self.standard_normal();
        self.x as f32
    }

    /// The current value (without advancing).
    pub fn value(&self) -> f32 {
        self.x as f32
    }

    /// Back to `x = μ` (at the start of an episode); the random stream continues.
    pub fn reset(&mut self) {
        self.x = self.config.mu;
    }

    /// Box–Muller from two uniforms (one normal per call).
    fn standard_normal(&mut self) -> f64 {
        let u1 = 1.0 - self.rng.random::<f64>(); // (0, 1]
        let u2 = self.rng.random::<f64>();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mean_var(v: &[f64]) -> (f64, f64) {
        let n = v.len() as f64;
        let m = v.iter().sum::<f64>() / n;
        (m, v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n)
    }

    #[test]
    fn increments_have_the_right_drift_and_spread() {
        let cfg = OuConfig::default();
        let mut ou = OuNoise::new(cfg, 42);
        let mut innovations = Vec::new();
        let mut prev = f64::from(ou.value());
        for _ in 0..100_000 {
            let x = f64::from(ou.sample());
            innovations.push(x - prev - cfg.theta * (cfg.mu - prev) * cfg.dt);
            prev = x;
        }
        let (m, var) = mean_var(&innovations);
        // σ√dt = 0.2, so the variance is 0.04.
        assert!(m.abs() < 0.003, "mean {m}");
        assert!((var - 0.04).abs() < 0.04 * 0.03, "variance {var}");
    }

    #[test]
    fn stationary_spread_and_mean_reversion() {
        // Stationary variance σ²dt / (1 − (1 − θdt)²) ≈ σ²/(2θ) = 13.3 s²; many independent chains.
        let cfg = OuConfig::default();
        let mut finals = Vec::new();
        for seed in 0..400 {
            let mut ou = OuNoise::new(cfg, seed);
            let mut x = 0.0;
            for _ in 0..4000 {
                x = f64::from(ou.sample());
            }
            finals.push(x);
        }
        let (m, var) = mean_var(&finals);
        let a = 1.0 - cfg.theta * cfg.dt;
        let want = cfg.sigma.powi(2) * cfg.dt * (1.0 - a.powi(8000)) / (1.0 - a * a);
        assert!(m.abs() < 0.6, "mean {m}");
        assert!(
            (var / want - 1.0).abs() < 0.2,
            "variance {var}, expected {want}"
        );
        // Without noise the process decays towards μ.
        let mut ou = OuNoise::new(
            OuConfig {
                sigma: 0.0,
                mu: 3.0,
                ..cfg
            },
            1,
        );
        ou.x = 10.0;
        let v = ou.sample();
        assert!((f64::from(v) - (10.0 - 0.15 * 7.0 * 0.01)).abs() < 1e-6);
    }

    #[test]
    fn seeded_and_reset() {
        let cfg = OuConfig::default();
        let a: Vec<f32> = {
            let mut ou = OuNoise::new(cfg, 5);
            (0..10).map(|_| ou.sample()).collect()
        };
        let mut ou = OuNoise::new(cfg, 5);
        let b: Vec<f32> = (0..10).map(|_| ou.sample()).collect();
        assert_eq!(a, b);
        let mut other = OuNoise::new(cfg, 6);
        assert_ne!(a[0], other.sample());
        assert_ne!(ou.value(), 0.0);
        ou.reset();
        assert_eq!(ou.value(), 0.0);
    }
}
