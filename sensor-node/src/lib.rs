//! placeholder crate root (lead owns it)
pub mod features;
pub mod sparse;
