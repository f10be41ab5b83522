//! The sensing matrix A: deterministic generation from a handshake spec, and its fingerprint (in progress).
