//! Every integration test of fuzzylight-runtime, in one test binary: zenoh over mutual TLS with
//! the router's generated access control, on loopback (`tls_acl`).

mod tls_acl;
