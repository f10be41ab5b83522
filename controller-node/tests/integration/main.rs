//! Every integration test of fuzzylight-controller-node, in one test binary: hostile input to
//! the controller's pipeline (`hostile`), and what a liveliness token can and cannot do
//! (`liveliness`).

mod hostile;
mod liveliness;
