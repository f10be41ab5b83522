//! `/metrics`, `/healthz` and `/readyz` of every node of a real deployment (`run --metrics`):
//! scraped while the run goes on, a controller's decision counter rises, and the report lists
//! every node's address. In a private run (the default) each request needs the run's access
//! token: one without it gets 401.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::{Duration, Instant};

use fuzzylight_deploy::launcher::{ChildRole, Deployment};

use crate::common::{options, progress_from};

/// `GET path` with the access token `token` (none: without one).
fn get_with(addr: SocketAddr, path: &str, token: Option<&str>) -> String {
    let mut s = TcpStream::connect_timeout(&addr, Duration::from_secs(2))
        .unwrap_or_else(|e| panic!("connecting to {addr}: {e}"));
    s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    let auth = token.map_or(String::new(), |t| format!("Authorization: Bearer {t}\r\n"));
    s.write_all(format!("GET {path} HTTP/1.1\r\nHost: x\r\n{auth}\r\n").as_bytes())
        .unwrap();
    let mut out = String::new();
    s.read_to_string(&mut out).unwrap();
    out
}

/// The sum of a family's samples for intersection 0 (e.g. both decision modes).
fn total(text: &str, family: &str) -> u64 {
    text.lines()
        .filter(|l| l.starts_with(&format!("{family}{{")) && l.contains("intersection=\"0\""))
        .filter_map(|l| l.rsplit(' ').next()?.parse::<u64>().ok())
        .sum()
}

#[test]
fn every_node_serves_metrics_and_a_controllers_decisions_rise() {
    let mut o = options(900, "max-pressure");
    o.metrics = true;
    o.min_step_ms = 8.0;
    o.in_process = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(180);
    let mut d = Deployment::start(o).expect("deployment");
    let controller = d
        .metrics_addr(ChildRole::Controller(0))
        .expect("an address");
    let token = d.http_token().expect("a private run's access token");
    let get = |addr: SocketAddr, path: &str| get_with(addr, path, Some(&token));
    d.wait_line(deadline, progress_from(150)).unwrap();
    let first = get(controller, "/metrics");
    d.wait_line(deadline, progress_from(600)).unwrap();
    let second = get(controller, "/metrics");
    let (a, b) = (
        total(&first, "fuzzylight_controller_decisions_total"),
        total(&second, "fuzzylight_controller_decisions_total"),
    );
    assert!(a > 0 && b > a, "decisions rise: {a} then {b}\n{second}");
    assert!(second.contains("fuzzylight_controller_decision_seconds_bucket"));
    assert!(second.contains("fuzzylight_controller_handshake_epoch{intersection=\"0\"}"));
    for role in [
        ChildRole::World,
        ChildRole::Channel,
        ChildRole::Sensor(0),
        ChildRole::Controller(0),
    ] {
        let addr = d.metrics_addr(role).unwrap();
        for path in ["/metrics", "/healthz", "/readyz"] {
            let refused = get_with(addr, path, None);
            assert!(
                refused.starts_with("HTTP/1.1 401"),
                "{role} {path} without the token: {refused}"
            );
            let wrong = get_with(addr, path, Some("0123456789abcdef0123456789abcdef"));
            assert!(wrong.starts_with("HTTP/1.1 401"), "{role} {path}: {wrong}");
        }
        for path in ["/healthz", "/readyz"] {
            let answer = get(addr, path);
            assert!(
                answer.starts_with("HTTP/1.1 200"),
                "{role} {path}: {answer}"
            );
        }
    }
    let world = get(d.metrics_addr(ChildRole::World).unwrap(), "/metrics");
    assert!(world.contains("fuzzylight_world_step "), "{world}");
    let sensor = get(d.metrics_addr(ChildRole::Sensor(0)).unwrap(), "/metrics");
    assert!(
        total(&sensor, "fuzzylight_sensor_observations_total") > 0,
        "{sensor}"
    );
    let report = d.finish(Duration::from_secs(120)).expect("report");
    assert!(report.world.completed);
    for name in [
        "sim-world",
        "channel-sim",
        "sensor-node-0",
        "controller-node-0",
    ] {
        assert!(report.metrics.contains_key(name), "{:?}", report.metrics);
    }
}
