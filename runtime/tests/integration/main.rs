//! Every integration test of fuzzylight-runtime, in one test binary: zenoh over mutual TLS with
//! the router's generated access control, on loopback (`tls_acl`); the nodes' HTTP face and
//! its bounds (`http`).

mod http;
mod tls_acl;
