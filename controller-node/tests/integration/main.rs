//! Every integration test of fuzzylight-controller-node, in one test binary: hostile input to
//! the controller's pipeline (`hostile`).

mod hostile;
