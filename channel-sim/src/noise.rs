//! Value noise on what crosses the link: Gaussian or uniform at a scale (METHOD.md, "Transmission"
//! and "Noise for controllers that do not recover").
//!
//! - On a [`Measurement`] (y): every one of the z·m values gets `η ~ N(0, (s·σ0)²)` or
//!   `η ~ U(−s·a0, s·a0)`, with σ0 = [`SIGMA0`] = 1 and a0 = [`A0`] = 1.
//! - On [`Features`]: every value that crosses the link — `waiting`, `running`, `pressure`,
//!   `efficient_pressure`, in that order, each in lane order — gets the same kind of noise
//!   with σ_b = s · `feature_sigma_per_scale` (default [`FEATURE_SIGMA_PER_SCALE`] = 7; the
//!   Gaussian σ, or the uniform half-width). The channel does not clip: a noisy count may be
//!   negative or fractional, as a corrupted reading would be.
//! - Other messages are not touched.
//!
//! Each message's draws come from its own keyed stream ([`crate::keyed`]): seed, intersection,
//! stream kind and sequence number from the header, so the same message gets the same noise in
//! any process and any order. y values are corrupted as `(v as f64 + η) as f32`, feature values (f64) as `v + η`.

use fuzzylight_proto::noise::{A0, NoiseModel, SIGMA0};
use fuzzylight_proto::{Features, Measurement, Message, StreamKind};
use serde::{Deserialize, Serialize};

use crate::keyed::{DrawKey, Normals, Purpose, keyed_rng, unit};

/// Default feature-noise σ (or half-width) per unit of scale (METHOD.md: σ_b = S · 7).
pub const FEATURE_SIGMA_PER_SCALE: f64 = 7.0;

/// Value-noise configuration of a channel.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NoiseConfig {
    /// Kind and scale.
    pub model: NoiseModel,
    /// Feature noise σ_b (or half-width) per unit of scale (default 7; 1 models "the same
    /// noise per transmitted number").
    pub feature_sigma_per_scale: f64,
    /// The run seed the draws are keyed by.
    pub seed: u64,
}

impl Default for NoiseConfig {
    fn default() -> Self {
        Self {
            model: NoiseModel::None,
            feature_sigma_per_scale: FEATURE_SIGMA_PER_SCALE,
            seed: 0,
        }
    }
}

/// Why a [`NoiseConfig`] is unusable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NoiseConfigError {
    /// The scale is negative or not finite (a hand-built model, not a parsed one).
    #[error("noise config: scale {0} must be finite and >= 0")]
    BadScale(f64),
    /// `feature_sigma_per_scale` is negative or not finite.
    #[error("noise config: feature_sigma_per_scale {0} must be finite and >= 0")]
    BadFeatureSigma(f64),
}

/// Adds keyed value noise to messages. Stateless: each call depends only on the config and
/// the message's key.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Noise {
    cfg: NoiseConfig,
}

impl Noise {
    /// A validated noise source.
    pub fn new(cfg: NoiseConfig) -> Result<Self, NoiseConfigError> {
        let s = cfg.model.scale();
        if !(s.is_finite() && s >= 0.0) {
            return Err(NoiseConfigError::BadScale(s));
        }
        let b = cfg.feature_sigma_per_scale;
        if !(b.is_finite() && b >= 0.0) {
            return Err(NoiseConfigError::BadFeatureSigma(b));
        }
        Ok(Self { cfg })
    }

    /// The configuration.
    pub fn config(&self) -> &NoiseConfig {
        &self.cfg
    }

    /// The `len` noise values η for the message with this key, at the given magnitude
    /// (Gaussian σ or uniform half-width), in draw order.
    pub fn draws(&self, key: DrawKey, magnitude: f64, len: usize) -> Vec<f64> {
        let rng = keyed_rng(self.cfg.seed, key, Purpose::Noise);
        match self.cfg.model {
            NoiseModel::None => vec![0.0; len],
            NoiseModel::Gaussian { .. } => {
                let mut n = Normals::new(rng);
                (0..len).map(|_| magnitude * n.next_normal()).collect()
            }
            NoiseModel::Uniform { .. } => {
                let mut rng = rng;
                (0..len)
                    .map(|_| magnitude * (2.0 * unit(&mut rng) - 1.0))
                    .collect()
            }
        }
    }

    /// Magnitude of the noise on y: s·σ0 or s·a0.
    pub fn y_magnitude(&self) -> f64 {
        match self.cfg.model {
            NoiseModel::None => 0.0,
            NoiseModel::Gaussian { scale } => scale * SIGMA0,
            NoiseModel::Uniform { scale } => scale * A0,
        }
    }

    /// Magnitude of the noise on features: s · `feature_sigma_per_scale`.
    pub fn feature_magnitude(&self) -> f64 {
        self.cfg.model.scale() * self.cfg.feature_sigma_per_scale
    }

    /// Corrupts y in place; returns the number of values perturbed.
    pub fn corrupt_measurement(&self, m: &mut Measurement) -> usize {
        if self.cfg.model.is_silent() {
            return 0;
        }
        let key = DrawKey {
            intersection: m.header.intersection,
            stream: StreamKind::Measurement,
            seq: m.header.seq,
        };
        let eta = self.draws(key, self.y_magnitude(), m.values.len());
        add(&mut m.values, &eta);
        m.values.len()
    }

    /// Corrupts every feature value in place (waiting, running, pressure,
    /// efficient_pressure, in that draw order); returns the number of values perturbed.
    pub fn corrupt_features(&self, f: &mut Features) -> usize {
        if self.cfg.model.is_silent() || self.cfg.feature_sigma_per_scale == 0.0 {
            return 0;
        }
        let key = DrawKey {
            intersection: f.header.intersection,
            stream: StreamKind::Features,
            seq: f.header.seq,
        };
        let len = f.waiting.len() + f.running.len() + f.pressure.len() + f.efficient_pressure.len();
        let eta = self.draws(key, self.feature_magnitude(), len);
        let mut rest = eta.as_slice();
        for v in [
            &mut f.waiting,
            &mut f.running,
            &mut f.pressure,
            &mut f.efficient_pressure,
        ] {
            let (now, later) = rest.split_at(v.len());
            for (x, e) in v.iter_mut().zip(now) {
                *x += e;
            }
            rest = later;
        }
        len
    }

    /// Corrupts a message's payload values if it is a measurement or features; other messages
    /// pass untouched. Returns the number of values perturbed.
    pub fn corrupt(&self, message: &mut Message) -> usize {
        match message {
            Message::Measurement(m) => self.corrupt_measurement(m),
            Message::Features(f) => self.corrupt_features(f),
            _ => 0,
        }
    }
}

fn add(values: &mut [f32], eta: &[f64]) {
    for (v, e) in values.iter_mut().zip(eta) {
        *v = (f64::from(*v) + e) as f32;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use fuzzylight_proto::{Header, IntersectionId, Seconds};
    use proptest::prelude::*;

    fn header(i: u32, seq: u64) -> Header {
        Header {
            intersection: IntersectionId(i),
            seq,
            sim_time: Seconds(0.0),
            epoch: 1,
        }
    }

    fn measurement(i: u32, seq: u64, values: Vec<f32>) -> Measurement {
        Measurement {
            header: header(i, seq),
            fingerprint: [0; 32],
            z: 20,
            m: 20,
            values,
        }
    }

    fn noise(model: NoiseModel, seed: u64) -> Noise {
        Noise::new(NoiseConfig {
            model,
            seed,
            ..NoiseConfig::default()
        })
        .unwrap()
    }

    #[test]
    fn bad_configs_are_rejected() {
        let cfg = NoiseConfig {
            model: NoiseModel::Gaussian { scale: -1.0 },
            ..NoiseConfig::default()
        };
        assert_eq!(Noise::new(cfg), Err(NoiseConfigError::BadScale(-1.0)));
        let cfg = NoiseConfig {
            feature_sigma_per_scale: f64::NAN,
            ..NoiseConfig::default()
        };
        assert!(matches!(
            Noise::new(cfg),
            Err(NoiseConfigError::BadFeatureSigma(_))
        ));
    }

    fn stats(v: &[f64]) -> (f64, f64) {
        let n = v.len() as f64;
        let mean = v.iter().sum::<f64>() / n;
        let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
        (mean, var.sqrt())
    }

    /// Noise actually added to y over many messages: Gaussian mean ≈ 0, std ≈ s·σ0.
    #[test]
    fn gaussian_statistics_on_y() {
        for s in [0.5, 1.0, 3.0] {
            let ch = noise(NoiseModel::Gaussian { scale: s }, 7);
            let mut eta = Vec::new();
            for seq in 0..200 {
                let mut m = measurement(1, seq, vec![10.0; 400]);
                assert_eq!(ch.corrupt_measurement(&mut m), 400);
                eta.extend(m.values.iter().map(|&v| f64::from(v) - 10.0));
            }
            let (mean, std) = stats(&eta);
            assert!(mean.abs() < 0.01 * s, "s={s} mean {mean}");
            assert!((std / s - 1.0).abs() < 0.01, "s={s} std {std}");
            // Tails: P(|η| > 2σ) ≈ 4.55 %.
            let tail = eta.iter().filter(|e| e.abs() > 2.0 * s).count() as f64 / eta.len() as f64;
            assert!((tail - 0.0455).abs() < 0.003, "tail {tail}");
        }
    }

    /// Uniform: within ±s·a0, mean ≈ 0, std ≈ s·a0/√3, and both ends reached.
    #[test]
    fn uniform_statistics_on_y() {
        let s = 5.0;
        let ch = noise(NoiseModel::Uniform { scale: s }, 7);
        let eta = (0..200u64)
            .flat_map(|seq| {
                ch.draws(
                    DrawKey {
                        intersection: IntersectionId(0),
                        stream: StreamKind::Measurement,
                        seq,
                    },
                    ch.y_magnitude(),
                    400,
                )
            })
            .collect::<Vec<_>>();
        assert!(eta.iter().all(|e| e.abs() <= s * A0));
        let (mean, std) = stats(&eta);
        assert!(mean.abs() < 0.02, "mean {mean}");
        assert!((std / (s / 3f64.sqrt()) - 1.0).abs() < 0.01, "std {std}");
        let max = eta.iter().cloned().fold(f64::MIN, f64::max);
        let min = eta.iter().cloned().fold(f64::MAX, f64::min);
        assert!(max > 0.999 * s && min < -0.999 * s, "range {min}..{max}");
    }

    /// Features get σ_b = s·7 by default, and every field is perturbed in order.
    #[test]
    fn feature_noise_scale_and_fields() {
        let ch = noise(NoiseModel::Gaussian { scale: 1.0 }, 3);
        let mut eta = Vec::new();
        for seq in 0..500 {
            let mut f = Features {
                header: header(2, seq),
                waiting: vec![0.0; 12],
                running: vec![0.0; 12],
                pressure: vec![0.0; 12],
                efficient_pressure: vec![0.0; 12],
            };
            assert_eq!(ch.corrupt_features(&mut f), 48);
            for v in [&f.waiting, &f.running, &f.pressure, &f.efficient_pressure] {
                assert!(v.iter().all(|&x| x != 0.0));
            }
            let key = DrawKey {
                intersection: IntersectionId(2),
                stream: StreamKind::Features,
                seq,
            };
            let want = ch.draws(key, 7.0, 48);
            assert_eq!(f.running[0], want[12]);
            assert_eq!(f.efficient_pressure[11], want[47]);
            eta.extend(f.waiting.iter().chain(&f.pressure).copied());
        }
        let (mean, std) = stats(&eta);
        assert!(mean.abs() < 0.2, "mean {mean}");
        assert!((std / 7.0 - 1.0).abs() < 0.03, "std {std}");
        // Configurable σ_b per scale.
        let ch1 = Noise::new(NoiseConfig {
            model: NoiseModel::Uniform { scale: 2.0 },
            feature_sigma_per_scale: 1.0,
            seed: 0,
        })
        .unwrap();
        assert_eq!(ch1.feature_magnitude(), 2.0);
    }

    #[test]
    fn other_messages_and_silent_models_untouched() {
        let ch = noise(NoiseModel::Gaussian { scale: 1.0 }, 1);
        let mut msg = Message::PhaseRequest(fuzzylight_proto::PhaseRequest {
            header: header(0, 0),
            phase: fuzzylight_proto::PhaseIndex(1),
            green: Some(Seconds(10.0)),
        });
        let before = msg.clone();
        assert_eq!(ch.corrupt(&mut msg), 0);
        assert_eq!(msg, before);
        let mut m = Message::Measurement(measurement(0, 0, vec![1.0; 400]));
        assert_eq!(ch.corrupt(&mut m), 400);
        for silent in [
            NoiseModel::None,
            NoiseModel::Gaussian { scale: 0.0 },
            NoiseModel::Uniform { scale: 0.0 },
        ] {
            let ch = noise(silent, 1);
            let mut m = measurement(0, 0, vec![1.5; 400]);
            assert_eq!(ch.corrupt_measurement(&mut m), 0);
            assert!(m.values.iter().all(|&v| v == 1.5));
        }
    }

    #[test]
    fn serde_as_string() {
        #[derive(Debug, PartialEq, Serialize, Deserialize)]
        struct W {
            noise: NoiseModel,
        }
        let w = W {
            noise: NoiseModel::Uniform { scale: 2.5 },
        };
        let bytes = postcard::to_allocvec(&w).unwrap();
        // Serialised as the spec string.
        assert_eq!(&bytes[1..], b"uniform:2.5");
        assert_eq!(postcard::from_bytes::<W>(&bytes).unwrap(), w);
        let bad = postcard::to_allocvec(&"gaussian:-3".to_string()).unwrap();
        assert!(postcard::from_bytes::<NoiseModel>(&bad).is_err());
    }

    proptest! {
        /// No noise ⇒ identity, bit for bit.
        #[test]
        fn no_noise_is_identity(values in prop::collection::vec(any::<f32>(), 0..500), seq in any::<u64>(), seed in any::<u64>()) {
            let ch = noise(NoiseModel::None, seed);
            let mut m = measurement(3, seq, values.clone());
            ch.corrupt_measurement(&mut m);
            let before: Vec<u32> = values.iter().map(|v| v.to_bits()).collect();
            let after: Vec<u32> = m.values.iter().map(|v| v.to_bits()).collect();
            prop_assert_eq!(before, after);
        }

        /// The same key ⇒ the same noise, whatever else was drawn before; another key ⇒ other
        /// noise.
        #[test]
        fn same_key_same_noise(seed in any::<u64>(), i in 0u32..100, seq in any::<u64>(), other in any::<u64>(), uniform in any::<bool>()) {
            let model = if uniform { NoiseModel::Uniform { scale: 1.0 } } else { NoiseModel::Gaussian { scale: 1.0 } };
            let ch = noise(model, seed);
            let mut a = measurement(i, seq, vec![0.0; 40]);
            ch.corrupt_measurement(&mut a);
            // Unrelated draws in between (another process, another order).
            let mut x = measurement(i, other, vec![0.0; 40]);
            ch.corrupt_measurement(&mut x);
            let mut b = measurement(i, seq, vec![0.0; 40]);
            noise(model, seed).corrupt_measurement(&mut b);
            prop_assert_eq!(&a.values, &b.values);
            if other != seq {
                prop_assert_ne!(&a.values, &x.values);
            }
            let mut c = measurement(i, seq, vec![0.0; 40]);
            noise(model, seed ^ 1).corrupt_measurement(&mut c);
            prop_assert_ne!(&a.values, &c.values);
        }
    }
}
