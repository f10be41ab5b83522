//! placeholder: the engine helper owns this file (see the task prompt); `scenario` is owned separately.
pub mod scenario;
