//! Hyperparameters of the DDPG duration agent, with METHOD.md's values as the one source of defaults.

use serde::{Deserialize, Serialize};

use super::{NUM_LANES, NUM_PHASES};

/// Ornstein–Uhlenbeck exploration noise, in seconds of green
/// (`x ← x + θ(μ − x)dt + σ√dt·N(0, 1)`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OuConfig {
    /// Mean reversion rate θ (0.15).
    pub theta: f64,
    /// Time step dt (0.01).
    pub dt: f64,
    /// Volatility σ (2).
    pub sigma: f64,
    /// Long-run mean μ (0); also the value after [`OuNoise::reset`](super::OuNoise::reset).
    pub mu: f64,
}

impl Default for OuConfig {
    fn default() -> Self {
        Self {
            theta: 0.15,
            dt: 0.01,
            sigma: 2.0,
            mu: 0.0,
        }
    }
}

/// Everything that shapes the duration agent: network variant, DDPG, duration bounds, noise.
///
/// `Default` holds METHOD.md's values; a TOML/JSON file only needs the keys it changes and
/// unknown keys are an error.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DdpgConfig {
    /// Transitions kept in the replay buffer; the oldest is evicted first (12 000).
    pub replay_capacity: usize,
    /// Transitions per update step (20).
    pub batch_size: usize,
    /// Update steps per training pass (200).
    pub updates_per_pass: usize,
    /// Discount γ (0.8).
    pub gamma: f64,
    /// Adam learning rate of the actor (1e-5).
    pub actor_lr: f64,
    /// Adam learning rate of the critic (2e-3).
    pub critic_lr: f64,
    /// Soft target update rate τ in `θ⁻ ← τθ + (1 − τ)θ⁻` (0.1).
    pub tau: f64,
    /// Seconds of green for `h = 1` (40).
    pub refer_duration: f32,
    /// Minimum green in seconds (5).
    pub low: f32,
    /// Maximum green in seconds (40).
    pub high: f32,
    /// Factor applied to [`Transition::r`](super::Transition::r) during training (0.25).
    pub reward_scale: f32,
    /// Ablation: mean of the two lane vectors instead of multi-head attention (false).
    pub no_attention: bool,
    /// The two lanes of each benchmark phase (the benchmark roadnets by default). The agent
    /// reads the chosen phase's lanes from the layout ([`super::PhaseState`]); this field
    /// stays so checkpoints written before keep loading, and tests and benches build benchmark
    /// states with it ([`super::benchmark_phase_state`]).
    pub phase_lanes: PhaseLanes,
    /// Exploration noise.
    pub ou: OuConfig,
}

impl Default for DdpgConfig {
    fn default() -> Self {
        Self {
            replay_capacity: 12_000,
            batch_size: 20,
            updates_per_pass: 200,
            gamma: 0.8,
            actor_lr: 1e-5,
            critic_lr: 2e-3,
            tau: 0.1,
            refer_duration: 40.0,
            low: 5.0,
            high: 40.0,
            reward_scale: 0.25,
            no_attention: false,
            phase_lanes: PhaseLanes::default(),
            ou: OuConfig::default(),
        }
    }
}

/// A [`DdpgConfig`] value that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    /// A field is outside its valid range.
    #[error("invalid DDPG configuration: `{field}` = {value} ({reason})")]
    OutOfRange {
        /// The field's name as written in the config file.
        field: &'static str,
        /// The offending value, formatted.
        value: String,
        /// The valid range.
        reason: &'static str,
    },
}

fn check(
    ok: bool,
    field: &'static str,
    value: impl ToString,
    reason: &'static str,
) -> Result<(), ConfigError> {
    if ok {
        Ok(())
    } else {
        Err(ConfigError::OutOfRange {
            field,
            value: value.to_string(),
            reason,
        })
    }
}

impl DdpgConfig {
    /// Checks every field's range; the agent refuses a config that fails this.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check(
            self.batch_size >= 1,
            "batch_size",
            self.batch_size,
            "must be ≥ 1",
        )?;
        check(
            self.replay_capacity >= self.batch_size,
            "replay_capacity",
            self.replay_capacity,
            "must be ≥ batch_size",
        )?;
        check(
            (0.0..=1.0).contains(&self.gamma),
            "gamma",
            self.gamma,
            "must be in [0, 1]",
        )?;
        check(
            self.actor_lr.is_finite() && self.actor_lr >= 0.0,
            "actor_lr",
            self.actor_lr,
            "must be finite and ≥ 0",
        )?;
        check(
            self.critic_lr.is_finite() && self.critic_lr >= 0.0,
            "critic_lr",
            self.critic_lr,
            "must be finite and ≥ 0",
        )?;
        check(
            self.tau > 0.0 && self.tau <= 1.0,
            "tau",
            self.tau,
            "must be in (0, 1]",
        )?;
        check(
            self.refer_duration.is_finite() && self.refer_duration > 0.0,
            "refer_duration",
            self.refer_duration,
            "must be finite and > 0",
        )?;
        check(
            self.low.is_finite() && self.low >= 0.0,
            "low",
            self.low,
            "must be finite and ≥ 0",
        )?;
        check(
            self.high.is_finite() && self.high >= self.low,
            "high",
            self.high,
            "must be finite and ≥ low",
        )?;
        check(
            self.reward_scale.is_finite(),
            "reward_scale",
            self.reward_scale,
            "must be finite",
        )?;
        check(
            self.ou.theta.is_finite() && self.ou.theta >= 0.0,
            "ou.theta",
            self.ou.theta,
            "must be finite and ≥ 0",
        )?;
        check(
            self.ou.dt.is_finite() && self.ou.dt > 0.0,
            "ou.dt",
            self.ou.dt,
            "must be finite and > 0",
        )?;
        check(
            self.ou.sigma.is_finite() && self.ou.sigma >= 0.0,
            "ou.sigma",
            self.ou.sigma,
            "must be finite and ≥ 0",
        )?;
        check(
            self.ou.mu.is_finite(),
            "ou.mu",
            self.ou.mu,
            "must be finite",
        )?;
        self.phase_lanes.validate()
    }
}

/// The two entering lanes (indices into W, E, N, S × left, through, right) of each of the
/// phases 1..4.
///
/// The default is the benchmark roadnets': phase 1 = W and E through (lanes 1, 4), phase 2 =
/// N and S through (7, 10), phase 3 = W and E left (0, 3), phase 4 = N and S left (6, 9).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct PhaseLanes(pub [[usize; 2]; NUM_PHASES]);

impl Default for PhaseLanes {
    fn default() -> Self {
        Self([[1, 4], [7, 10], [0, 3], [6, 9]])
    }
}

impl PhaseLanes {
    /// From a sensor layout's `phase_lanes` (`[[u8; 2]]`, one pair per phase 1..4).
    pub fn from_layout(phase_lanes: &[[u8; 2]]) -> Result<Self, ConfigError> {
        let pairs: [[u8; 2]; NUM_PHASES] =
            phase_lanes
                .try_into()
                .map_err(|_| ConfigError::OutOfRange {
                    field: "phase_lanes",
                    value: format!("{phase_lanes:?}"),
                    reason: "exactly 4 phases are needed",
                })?;
        let lanes = Self(pairs.map(|p| p.map(usize::from)));
        lanes.validate()?;
        Ok(lanes)
    }

    /// Every lane index must be below [`NUM_LANES`].
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.0.iter().flatten().all(|&l| l < NUM_LANES) {
            Ok(())
        } else {
            Err(ConfigError::OutOfRange {
                field: "phase_lanes",
                value: format!("{:?}", self.0),
                reason: "lane indices must be < 12",
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_method_md_values() {
        let c = DdpgConfig::default();
        assert_eq!(
            (c.replay_capacity, c.batch_size, c.updates_per_pass),
            (12_000, 20, 200)
        );
        assert_eq!(
            (c.gamma, c.actor_lr, c.critic_lr, c.tau),
            (0.8, 1e-5, 2e-3, 0.1)
        );
        assert_eq!(
            (c.refer_duration, c.low, c.high, c.reward_scale),
            (40.0, 5.0, 40.0, 0.25)
        );
        assert_eq!((c.ou.theta, c.ou.dt, c.ou.sigma), (0.15, 0.01, 2.0));
        assert!(!c.no_attention);
        c.validate().unwrap();
    }

    #[test]
    fn partial_json_keeps_defaults_and_unknown_keys_fail() {
        let c: DdpgConfig =
            serde_json::from_str(r#"{"gamma": 0.5, "ou": {"sigma": 1.0}}"#).unwrap();
        assert_eq!(c.gamma, 0.5);
        assert_eq!(c.ou.sigma, 1.0);
        assert_eq!(c.ou.theta, 0.15);
        assert_eq!(c.batch_size, 20);
        assert!(serde_json::from_str::<DdpgConfig>(r#"{"gama": 0.5}"#).is_err());
        assert!(serde_json::from_str::<DdpgConfig>(r#"{"ou": {"sigm": 1.0}}"#).is_err());
    }

    #[test]
    fn validate_rejects_bad_values() {
        let bad = DdpgConfig {
            high: 1.0,
            ..DdpgConfig::default()
        };
        assert!(matches!(
            bad.validate(),
            Err(ConfigError::OutOfRange { field: "high", .. })
        ));
        let bad = DdpgConfig {
            replay_capacity: 3,
            ..DdpgConfig::default()
        };
        assert!(matches!(
            bad.validate(),
            Err(ConfigError::OutOfRange {
                field: "replay_capacity",
                ..
            })
        ));
        let bad = DdpgConfig {
            phase_lanes: PhaseLanes([[1, 4], [7, 12], [0, 3], [6, 9]]),
            ..DdpgConfig::default()
        };
        assert!(matches!(
            bad.validate(),
            Err(ConfigError::OutOfRange {
                field: "phase_lanes",
                ..
            })
        ));
    }
}
