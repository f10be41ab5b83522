//! placeholder crate root
pub mod baselines;
pub mod duration;
pub mod phase_rule;
pub mod recovery;
