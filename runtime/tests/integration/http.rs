//! The nodes' HTTP face on loopback: `/metrics`, `/healthz`, `/readyz`, and its bounds (the
//! connection limit, the request-head size and time limits, GET only). Every wait has a
//! deadline.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::{Duration, Instant};

use fuzzylight_runtime::Shutdown;
use fuzzylight_runtime::http::{self, HEAD_TIMEOUT, MAX_CONNECTIONS, MAX_HEAD_BYTES};

/// Sends `request` and reads the whole answer (the server closes after one request).
fn exchange(addr: SocketAddr, request: &[u8]) -> std::io::Result<String> {
    let mut s = TcpStream::connect(addr)?;
    s.set_read_timeout(Some(Duration::from_secs(10)))?;
    s.write_all(request)?;
    let mut out = Vec::new();
    s.read_to_end(&mut out)?;
    Ok(String::from_utf8_lossy(&out).into_owned())
}

fn get(addr: SocketAddr, path: &str) -> String {
    exchange(
        addr,
        format!("GET {path} HTTP/1.1\r\nHost: x\r\n\r\n").as_bytes(),
    )
    .unwrap_or_else(|e| panic!("GET {path}: {e}"))
}

fn status(answer: &str) -> u16 {
    answer
        .split_whitespace()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("no status line in {answer:?}"))
}

async fn start() -> (SocketAddr, http::Server, Shutdown) {
    let stop = Shutdown::new();
    let server = http::serve(
        "metrics.listen",
        "127.0.0.1:0".parse().unwrap(),
        http::health_routes(),
        stop.clone(),
    )
    .await
    .expect("serve");
    (server.addr, server, stop)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn metrics_health_and_readiness_answer() {
    let (addr, _server, stop) = start().await;
    let things = fuzzylight_runtime::metrics::counters(
        "fuzzylight_http_test_things",
        "Things the HTTP test counted.",
    );
    fuzzylight_runtime::metrics::raise_to(
        &things.get_or_create(&fuzzylight_runtime::metrics::of(4)),
        11,
    );
    let answers = tokio::task::spawn_blocking(move || {
        (
            get(addr, "/metrics"),
            get(addr, "/healthz"),
            get(addr, "/readyz"),
            get(addr, "/nothing"),
            exchange(
                addr,
                b"POST /metrics HTTP/1.1\r\nHost: x\r\nContent-Length: 5\r\n\r\nhello",
            )
            .unwrap(),
        )
    })
    .await
    .unwrap();
    let (metrics, healthz, readyz, missing, post) = answers;
    assert_eq!(status(&metrics), 200, "{metrics}");
    assert!(
        metrics.contains("text/plain; version=0.0.4"),
        "Prometheus text format: {metrics}"
    );
    assert!(
        metrics.contains("fuzzylight_http_test_things_total{intersection=\"4\"} 11"),
        "{metrics}"
    );
    assert_eq!(status(&healthz), 200, "{healthz}");
    assert!(healthz.ends_with("ok\n"), "{healthz}");
    // Nothing in this test binary says READY: not ready yet.
    assert!(!fuzzylight_runtime::notify::is_ready());
    assert_eq!(status(&readyz), 503, "{readyz}");
    assert_eq!(status(&missing), 404, "{missing}");
    assert_eq!(status(&post), 405, "GET only: {post}");
    stop.trigger();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_server_is_bounded_and_serves_again_after_an_attack() {
    let (addr, server, stop) = start().await;
    let stats = server.stats.clone();
    let outcome = tokio::task::spawn_blocking(move || {
        // An oversized request head is refused, not buffered.
        let big = format!(
            "GET /metrics HTTP/1.1\r\nHost: x\r\nX-Pad: {}\r\n\r\n",
            "a".repeat(MAX_HEAD_BYTES * 4)
        );
        let oversized = exchange(addr, big.as_bytes()).unwrap_or_default();
        // Fill every slot with connections that never send a request...
        let idle: Vec<TcpStream> = (0..MAX_CONNECTIONS)
            .map(|_| TcpStream::connect(addr).expect("connect"))
            .collect();
        // ...until the server has accepted them all: one more is closed at accept.
        let until = Instant::now() + Duration::from_secs(10);
        let mut refused = None;
        while Instant::now() < until {
            let mut extra = TcpStream::connect(addr).expect("connect");
            extra
                .set_read_timeout(Some(Duration::from_secs(2)))
                .unwrap();
            let _ = extra.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n");
            let mut buf = Vec::new();
            let _ = extra.read_to_end(&mut buf);
            if buf.is_empty() {
                refused = Some(());
                break;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        // The idle ones are dropped by the head timeout; then the server serves again.
        std::thread::sleep(HEAD_TIMEOUT + Duration::from_secs(1));
        let after = get(addr, "/healthz");
        drop(idle);
        (oversized, refused, after)
    })
    .await
    .unwrap();
    let (oversized, refused, after) = outcome;
    assert!(
        oversized.is_empty() || status(&oversized) == 431,
        "an oversized head is refused: {oversized:.200}"
    );
    assert!(
        refused.is_some(),
        "the connection past the limit was served"
    );
    assert!(stats.refused.load(std::sync::atomic::Ordering::Relaxed) >= 1);
    assert_eq!(status(&after), 200, "serves again: {after}");
    stop.trigger();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_address_in_use_is_a_listen_error_naming_the_key() {
    let (addr, _server, stop) = start().await;
    let e = http::serve("metrics.listen", addr, http::health_routes(), stop.clone())
        .await
        .expect_err("the port is taken");
    let text = e.to_string();
    assert!(
        text.contains("metrics.listen") && text.contains(&addr.to_string()),
        "{text}"
    );
    stop.trigger();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_server_with_a_token_answers_only_requests_that_carry_it() {
    let stop = Shutdown::new();
    let token = http::AccessToken::new("0123456789abcdef0123456789abcdef").unwrap();
    let server = http::serve(
        "metrics.listen",
        "127.0.0.1:0".parse().unwrap(),
        http::guarded(http::health_routes(), Some(token)),
        stop.clone(),
    )
    .await
    .expect("serve");
    let addr = server.addr;
    let with = move |headers: &str, path: &str| {
        exchange(
            addr,
            format!("GET {path} HTTP/1.1\r\nHost: x\r\n{headers}\r\n").as_bytes(),
        )
        .unwrap()
    };
    let answers = tokio::task::spawn_blocking(move || {
        let good = "0123456789abcdef0123456789abcdef";
        (
            with("", "/healthz"),
            with(
                "Authorization: Bearer 0123456789abcdef0123456789abcdeX\r\n",
                "/metrics",
            ),
            with("Authorization: Bearer 0123456789abcdef\r\n", "/metrics"),
            with(&format!("Authorization: Bearer {good}\r\n"), "/metrics"),
            with("", &format!("/healthz?token={good}")),
            with(
                &format!("Cookie: a=b; fuzzylight_token={good}\r\n"),
                "/readyz",
            ),
            with("Cookie: fuzzylight_token=nope\r\n", "/healthz"),
        )
    })
    .await
    .unwrap();
    let (none, wrong, short, bearer, query, cookie, bad_cookie) = answers;
    for refused in [&none, &wrong, &short, &bad_cookie] {
        assert_eq!(status(refused), 401, "{refused}");
        assert!(refused.contains("access token"), "{refused}");
        assert!(!refused.contains("ok\n"), "{refused}");
    }
    assert_eq!(status(&bearer), 200, "{bearer}");
    assert!(bearer.contains("text/plain; version=0.0.4"), "{bearer}");
    assert_eq!(status(&query), 200, "{query}");
    assert!(
        query
            .to_ascii_lowercase()
            .contains("set-cookie: fuzzylight_token=0123456789abcdef0123456789abcdef; httponly; samesite=strict"),
        "{query}"
    );
    assert_ne!(status(&cookie), 401, "{cookie}");
    // Tokens too short or with spaces are refused when configured.
    assert!(http::AccessToken::new("short").is_err());
    assert!(http::AccessToken::new("0123456789 abcdef0123").is_err());
    stop.trigger();
}
