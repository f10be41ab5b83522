//! The noise model of the link as configuration: `none`, `gaussian:S` or `uniform:S`
//! (METHOD.md, "Transmission"), shared by the channel that adds the noise and the controller
//! whose recovery bound δ depends on it. The sampling lives in the channel simulator.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

/// Standard deviation of Gaussian noise on y per unit of scale.
pub const SIGMA0: f64 = 1.0;
/// Half-width of uniform noise on y per unit of scale.
pub const A0: f64 = 1.0;

/// The kind and scale of value noise. Written `none`, `gaussian:S` or `uniform:S`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum NoiseModel {
    /// No value noise.
    #[default]
    None,
    /// `η ~ N(0, (scale·σ)²)`.
    Gaussian {
        /// The scale s (1.0 is the paper's "max scale").
        scale: f64,
    },
    /// `η ~ U(−scale·a, scale·a)`.
    Uniform {
        /// The scale s.
        scale: f64,
    },
}

/// Why a noise spec string could not be parsed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NoiseParseError {
    /// The kind is not `none`, `gaussian` or `uniform`.
    #[error("noise spec {input:?}: unknown kind {kind:?} (expected none, gaussian:S or uniform:S)")]
    UnknownKind {
        /// The whole input.
        input: String,
        /// The kind found.
        kind: String,
    },
    /// `gaussian` or `uniform` without `:S`.
    #[error("noise spec {input:?}: {kind} needs a scale, e.g. {kind}:1.0")]
    MissingScale {
        /// The whole input.
        input: String,
        /// The kind.
        kind: &'static str,
    },
    /// `none` followed by a scale.
    #[error("noise spec {input:?}: none takes no scale")]
    UnexpectedScale {
        /// The whole input.
        input: String,
    },
    /// The scale is not a number.
    #[error("noise spec {input:?}: scale {scale:?} is not a number")]
    BadScale {
        /// The whole input.
        input: String,
        /// The scale text.
        scale: String,
    },
    /// The scale is negative, NaN or infinite.
    #[error("noise spec {input:?}: scale {scale} must be finite and >= 0")]
    OutOfRange {
        /// The whole input.
        input: String,
        /// The scale.
        scale: f64,
    },
}

impl FromStr for NoiseModel {
    type Err = NoiseParseError;

    fn from_str(input: &str) -> Result<Self, Self::Err> {
        let s = input.trim();
        let (kind, scale) = match s.split_once(':') {
            Some((k, v)) => (k.trim(), Some(v.trim())),
            None => (s, None),
        };
        let kind_name: &'static str = match kind.to_ascii_lowercase().as_str() {
            "none" => {
                return match scale {
                    None => Ok(Self::None),
                    Some(_) => Err(NoiseParseError::UnexpectedScale {
                        input: input.to_owned(),
                    }),
                };
            }
            "gaussian" => "gaussian",
            "uniform" => "uniform",
            _ => {
                return Err(NoiseParseError::UnknownKind {
                    input: input.to_owned(),
                    kind: kind.to_owned(),
                });
            }
        };
        let Some(scale_text) = scale.filter(|v| !v.is_empty()) else {
            return Err(NoiseParseError::MissingScale {
                input: input.to_owned(),
                kind: kind_name,
            });
        };
        let scale: f64 = scale_text.parse().map_err(|_| NoiseParseError::BadScale {
            input: input.to_owned(),
            scale: scale_text.to_owned(),
        })?;
        if !(scale.is_finite() && scale >= 0.0) {
            return Err(NoiseParseError::OutOfRange {
                input: input.to_owned(),
                scale,
            });
        }
        Ok(if kind_name == "gaussian" {
            Self::Gaussian { scale }
        } else {
            Self::Uniform { scale }
        })
    }
}

impl fmt::Display for NoiseModel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::None => f.write_str("none"),
            Self::Gaussian { scale } => write!(f, "gaussian:{scale}"),
            Self::Uniform { scale } => write!(f, "uniform:{scale}"),
        }
    }
}

impl TryFrom<String> for NoiseModel {
    type Error = NoiseParseError;
    fn try_from(s: String) -> Result<Self, Self::Error> {
        s.parse()
    }
}

impl From<NoiseModel> for String {
    fn from(m: NoiseModel) -> String {
        m.to_string()
    }
}

impl NoiseModel {
    /// The scale s (0 for `none`).
    pub fn scale(&self) -> f64 {
        match *self {
            Self::None => 0.0,
            Self::Gaussian { scale } | Self::Uniform { scale } => scale,
        }
    }

    /// Standard deviation of the noise on one y entry: s·σ0 (Gaussian), s·a0/√3 (uniform), 0.
    /// This is what a controller's BPDN bound δ is built from.
    pub fn y_std(&self) -> f64 {
        match *self {
            Self::None => 0.0,
            Self::Gaussian { scale } => scale * SIGMA0,
            Self::Uniform { scale } => scale * A0 / 3f64.sqrt(),
        }
    }

    /// True when the model adds nothing (`none`, or a zero scale).
    pub fn is_silent(&self) -> bool {
        self.scale() == 0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parse_and_display() {
        assert_eq!("none".parse(), Ok(NoiseModel::None));
        assert_eq!(
            " Gaussian : 1.5 ".parse(),
            Ok(NoiseModel::Gaussian { scale: 1.5 })
        );
        assert_eq!("uniform:7".parse(), Ok(NoiseModel::Uniform { scale: 7.0 }));
        assert_eq!(
            "gaussian:0".parse(),
            Ok(NoiseModel::Gaussian { scale: 0.0 })
        );
        assert_eq!(
            NoiseModel::Gaussian { scale: 0.5 }.to_string(),
            "gaussian:0.5"
        );
        assert_eq!(NoiseModel::None.to_string(), "none");
        for m in [
            NoiseModel::None,
            NoiseModel::Gaussian { scale: 3.0 },
            NoiseModel::Uniform { scale: 0.25 },
        ] {
            assert_eq!(m.to_string().parse(), Ok(m));
        }
    }

    #[test]
    fn parse_errors_are_clear() {
        let e = "laplace:1".parse::<NoiseModel>().unwrap_err();
        assert!(matches!(&e, NoiseParseError::UnknownKind { kind, .. } if kind == "laplace"));
        assert!(
            e.to_string()
                .contains("expected none, gaussian:S or uniform:S"),
            "{e}"
        );
        type Check = fn(&NoiseParseError) -> bool;
        let cases: [(&str, Check); 8] = [
            ("gaussian", |e| {
                matches!(
                    e,
                    NoiseParseError::MissingScale {
                        kind: "gaussian",
                        ..
                    }
                )
            }),
            ("uniform:", |e| {
                matches!(
                    e,
                    NoiseParseError::MissingScale {
                        kind: "uniform",
                        ..
                    }
                )
            }),
            ("none:1", |e| {
                matches!(e, NoiseParseError::UnexpectedScale { .. })
            }),
            ("gaussian:abc", |e| {
                matches!(e, NoiseParseError::BadScale { .. })
            }),
            ("gaussian:-1", |e| {
                matches!(e, NoiseParseError::OutOfRange { .. })
            }),
            ("uniform:inf", |e| {
                matches!(e, NoiseParseError::OutOfRange { .. })
            }),
            ("gaussian:NaN", |e| {
                matches!(e, NoiseParseError::OutOfRange { .. })
            }),
            ("", |e| matches!(e, NoiseParseError::UnknownKind { .. })),
        ];
        for (text, check) in cases {
            let e = text.parse::<NoiseModel>().unwrap_err();
            assert!(check(&e), "{text:?}: {e:?}");
        }
    }

    #[test]
    fn y_std_per_method() {
        assert_eq!(NoiseModel::None.y_std(), 0.0);
        assert_eq!(NoiseModel::Gaussian { scale: 2.0 }.y_std(), 2.0);
        assert!((NoiseModel::Uniform { scale: 3.0 }.y_std() - 3.0f64.sqrt()).abs() < 1e-12);
        assert!(NoiseModel::Gaussian { scale: 0.0 }.is_silent());
        assert!(!NoiseModel::Uniform { scale: 0.1 }.is_silent());
    }
}
