//! The controller side of one intersection: compressed-sensing recovery of X, the fuzzy phase
//! rule, DDPG duration inference, and the non-learning baselines as alternative strategies.
//!
//! Terminology:
//! - **X̂ / X_defuzi**: the recovered vehicle matrix and its rounding to non-negative counts.
//! - **WV_p**: waiting vehicles on phase p's two lanes, the fuzzy phase rule's score.
//! - **decision**: one choice of phase (and, for FuzzyLight, green duration).
//! - **baseline**: FixedTime, MaxPressure, Efficient-MP, Advanced-MP (15 s protocol).

pub mod baselines;
pub mod control;
pub mod duration;
pub mod fuzzylight;
#[cfg(feature = "node")]
pub mod node;
pub mod phase_rule;
pub mod pipeline;
pub mod recovery;
#[doc(hidden)]
pub mod testing;

pub use baselines::{Baseline, BaselineConfig, BaselineKind, FallbackPlan};
pub use control::{Control, FallbackConfig};
pub use pipeline::{
    ControllerConfig, ControllerPipeline, ControllerStats, HandshakeError, MatrixConfig, Rejection,
    StrategyConfig,
};
