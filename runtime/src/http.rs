//! A node's HTTP face: `/metrics` (the Prometheus text format of the process's
//! [`crate::metrics`] registry), `/healthz` and `/readyz`, plus the routes a node adds (the
//! world's dashboard). Off unless `metrics.listen` is set.
//!
//! It is an input like any other, so it is bounded: at most [`MAX_CONNECTIONS`] connections at
//! once (more are closed at accept), request heads of at most [`MAX_HEAD_BYTES`] read within
//! [`HEAD_TIMEOUT`], HTTP/1.1 only, one request per connection (nothing idles on an open one),
//! GET only (a body is never read). Long-lived responses (the dashboard's event stream) count
//! against the connection limit like any other.
//!
//! With an [`AccessToken`] (`token_file`), every route answers 401 to a request that does not
//! carry it — as `Authorization: Bearer <token>`, as `?token=<token>` (a browser's first visit;
//! the answer then sets an `HttpOnly`, `SameSite=Strict` cookie that carries it after) or as
//! that cookie. `fuzzylight run` makes one per run, in its private directory, so that its
//! loopback ports are no more open to other local users than its zenoh socket.

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use axum::Router;
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing;
use hyper_util::rt::{TokioIo, TokioTimer};
use serde::{Deserialize, Serialize};
use tokio::net::TcpListener;
use tokio::sync::Semaphore;
use tracing::{info, warn};

use crate::Shutdown;

/// Connections served at once; more are closed as they are accepted.
pub const MAX_CONNECTIONS: usize = 32;
/// The largest request head read (request line and headers).
pub const MAX_HEAD_BYTES: usize = 16 * 1024;
/// A request head must arrive within this time.
pub const HEAD_TIMEOUT: Duration = Duration::from_secs(5);

/// `[metrics]` of every node's configuration.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MetricsConfig {
    /// Serve `/metrics`, `/healthz` and `/readyz` on this address (e.g. `127.0.0.1:9464`;
    /// port 0 picks one and logs it). Unset: no HTTP server.
    pub listen: Option<SocketAddr>,
    /// A file holding the access token every request must carry (a private file: mode 0600,
    /// the node's user's; at least [`MIN_TOKEN_CHARS`] characters). Unset: no token.
    pub token_file: Option<std::path::PathBuf>,
}

impl MetricsConfig {
    /// The access token, if `token_file` is set (an error names the file and the fault).
    pub fn token(&self) -> Result<Option<AccessToken>, String> {
        self.token_file
            .as_deref()
            .map(|p| AccessToken::load(p, "metrics.token_file"))
            .transpose()
    }
}

/// The shortest access token taken.
pub const MIN_TOKEN_CHARS: usize = 16;
/// The longest token file read.
const MAX_TOKEN_FILE: u64 = 4096;
/// The cookie that carries the token after a `?token=` visit.
const TOKEN_COOKIE: &str = "fuzzylight_token";

/// The secret an HTTP server requires of every request.
#[derive(Clone)]
pub struct AccessToken(Arc<str>);

impl std::fmt::Debug for AccessToken {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("AccessToken(<hidden>)")
    }
}

/// How a request showed the token.
enum Shown {
    /// It did not.
    No,
    /// In the `Authorization` header or the cookie.
    Header,
    /// In the query: the answer sets the cookie.
    Query,
}

impl AccessToken {
    /// A token from its text (trimmed): printable ASCII without spaces, at least
    /// [`MIN_TOKEN_CHARS`] characters.
    pub fn new(text: &str) -> Result<Self, String> {
        let t = text.trim();
        if t.len() < MIN_TOKEN_CHARS || !t.bytes().all(|b| b.is_ascii_graphic() && b != b';') {
            return Err(format!(
                "an access token is at least {MIN_TOKEN_CHARS} printable characters without \
                 spaces or ';'"
            ));
        }
        Ok(Self(t.into()))
    }

    /// Reads the token from a private file; `what` names the setting in errors.
    pub fn load(path: &std::path::Path, what: &str) -> Result<Self, String> {
        let text = crate::files::read_private(path, MAX_TOKEN_FILE)
            .map_err(|e| format!("{what} {}: {e}", path.display()))?;
        Self::new(&text).map_err(|e| format!("{what} {}: {e}", path.display()))
    }

    /// The token's text (to hand to a client).
    pub fn as_str(&self) -> &str {
        &self.0
    }

    fn equals(&self, candidate: &str) -> bool {
        let (a, b) = (self.0.as_bytes(), candidate.as_bytes());
        // Constant time in the candidate's content.
        a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
    }

    fn shown(&self, req: &axum::extract::Request) -> Shown {
        let headers = req.headers();
        let bearer = headers
            .get_all(header::AUTHORIZATION)
            .iter()
            .filter_map(|v| v.to_str().ok())
            .filter_map(|v| v.strip_prefix("Bearer "))
            .any(|t| self.equals(t.trim()));
        let cookie = headers
            .get_all(header::COOKIE)
            .iter()
            .filter_map(|v| v.to_str().ok())
            .flat_map(|v| v.split(';'))
            .filter_map(|kv| kv.trim().strip_prefix(TOKEN_COOKIE)?.strip_prefix('='))
            .any(|t| self.equals(t));
        if bearer || cookie {
            return Shown::Header;
        }
        let query = req
            .uri()
            .query()
            .unwrap_or("")
            .split('&')
            .filter_map(|kv| kv.strip_prefix("token="))
            .any(|t| self.equals(t));
        if query { Shown::Query } else { Shown::No }
    }
}

/// `routes`, each answering 401 to a request without `token` (none: `routes` unchanged).
pub fn guarded(routes: Router, token: Option<AccessToken>) -> Router {
    let Some(token) = token else {
        return routes;
    };
    routes.layer(axum::middleware::from_fn(
        move |req: axum::extract::Request, next: axum::middleware::Next| {
            let token = token.clone();
            async move {
                match token.shown(&req) {
                    Shown::No => (
                        StatusCode::UNAUTHORIZED,
                        [(header::WWW_AUTHENTICATE, "Bearer")],
                        "401: this server needs its access token (Authorization: Bearer, or \
                         ?token=)\n",
                    )
                        .into_response(),
                    Shown::Header => next.run(req).await,
                    Shown::Query => {
                        let mut answer = next.run(req).await;
                        let cookie = format!(
                            "{TOKEN_COOKIE}={}; HttpOnly; SameSite=Strict; Path=/",
                            token.as_str()
                        );
                        if let Ok(v) = header::HeaderValue::from_str(&cookie) {
                            answer.headers_mut().insert(header::SET_COOKIE, v);
                        }
                        answer
                    }
                }
            }
        },
    ))
}

/// Why the server could not start (the node's configuration: exit 2).
#[derive(Debug, thiserror::Error)]
#[error("{what}: cannot listen on {addr}: {source}")]
pub struct ListenError {
    /// The config key or flag.
    pub what: String,
    /// The address.
    pub addr: SocketAddr,
    /// The cause.
    pub source: std::io::Error,
}

/// What the server counted, for tests and the node's own report.
#[derive(Debug, Default)]
pub struct ServerStats {
    /// Connections accepted and served.
    pub served: AtomicU64,
    /// Connections closed at accept because [`MAX_CONNECTIONS`] were open.
    pub refused: AtomicU64,
}

/// A running server: its bound address and counters.
#[derive(Debug, Clone)]
pub struct Server {
    /// The address it listens on.
    pub addr: SocketAddr,
    /// Its counters.
    pub stats: Arc<ServerStats>,
}

/// The routes every node serves: `/metrics`, `/healthz`, `/readyz`.
pub fn health_routes() -> Router {
    Router::new()
        .route("/metrics", routing::get(metrics))
        .route("/healthz", routing::get(healthz))
        .route("/readyz", routing::get(readyz))
}

async fn metrics() -> Response {
    (
        [(header::CONTENT_TYPE, crate::metrics::CONTENT_TYPE)],
        crate::metrics::encode(),
    )
        .into_response()
}

async fn healthz() -> &'static str {
    "ok\n"
}

async fn readyz() -> Response {
    if crate::notify::is_ready() {
        (StatusCode::OK, "ready\n").into_response()
    } else {
        (
            StatusCode::SERVICE_UNAVAILABLE,
            "not ready: waiting for the router, the world or a handshake\n",
        )
            .into_response()
    }
}

/// Binds `addr` and serves `routes` until `shutdown`. `what` names the setting in errors.
pub async fn serve(
    what: &str,
    addr: SocketAddr,
    routes: Router,
    shutdown: Shutdown,
) -> Result<Server, ListenError> {
    let listener = TcpListener::bind(addr)
        .await
        .map_err(|source| ListenError {
            what: what.to_owned(),
            addr,
            source,
        })?;
    let bound = listener.local_addr().map_err(|source| ListenError {
        what: what.to_owned(),
        addr,
        source,
    })?;
    info!(%bound, what, "HTTP: serving");
    let stats = Arc::new(ServerStats::default());
    let server = Server {
        addr: bound,
        stats: stats.clone(),
    };
    let slots = Arc::new(Semaphore::new(MAX_CONNECTIONS));
    let mut warn_full = crate::RateLimited::default();
    tokio::spawn(async move {
        loop {
            let accepted = tokio::select! {
                a = listener.accept() => a,
                _ = shutdown.wait() => break,
            };
            let (stream, peer) = match accepted {
                Ok(a) => a,
                Err(e) => {
                    // Out of descriptors and the like: wait a little rather than spin.
                    warn!("HTTP: accept: {e}");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
            };
            let Ok(slot) = slots.clone().try_acquire_owned() else {
                stats.refused.fetch_add(1, Ordering::Relaxed);
                if let Some(n) = warn_full.hit() {
                    warn!(%peer, occurrences = n, "HTTP: {MAX_CONNECTIONS} connections open: closed a new one");
                }
                drop(stream);
                continue;
            };
            stats.served.fetch_add(1, Ordering::Relaxed);
            let service = hyper_util::service::TowerToHyperService::new(routes.clone());
            let stop = shutdown.clone();
            tokio::spawn(async move {
                let _slot = slot;
                // One request per connection: nothing idles on an open connection.
                let connection = hyper::server::conn::http1::Builder::new()
                    .timer(TokioTimer::new())
                    .header_read_timeout(HEAD_TIMEOUT)
                    .max_buf_size(MAX_HEAD_BYTES)
                    .keep_alive(false)
                    .serve_connection(TokioIo::new(stream), service);
                let mut connection = std::pin::pin!(connection);
                tokio::select! {
                    _ = connection.as_mut() => return,
                    _ = stop.wait() => {}
                }
                connection.as_mut().graceful_shutdown();
                let _ = tokio::time::timeout(Duration::from_secs(1), connection).await;
            });
        }
    });
    Ok(server)
}

/// The largest answer [`get`] reads.
pub const MAX_ANSWER_BYTES: u64 = 8 * 1024 * 1024;

/// Why [`get`] failed.
#[derive(Debug, thiserror::Error)]
pub enum GetError {
    /// Not `http://HOST:PORT/PATH`.
    #[error("{0:?} is not an http://HOST:PORT/PATH URL")]
    Url(String),
    /// Connecting, sending or reading.
    #[error("{url}: {source}")]
    Io {
        /// The URL.
        url: String,
        /// The cause.
        source: std::io::Error,
    },
    /// No HTTP status line in the answer.
    #[error("{0}: not an HTTP answer")]
    NotHttp(String),
}

/// `GET url` (plain `http://HOST:PORT/PATH`, one request, `timeout` for each of connect and
/// read): the status and the body. For `--scrape` in containers without a client of their own.
pub fn get(url: &str, timeout: Duration) -> Result<(u16, String), GetError> {
    use std::io::{Read, Write};
    use std::net::ToSocketAddrs;
    let rest = url
        .strip_prefix("http://")
        .ok_or_else(|| GetError::Url(url.to_owned()))?;
    let (authority, path) = match rest.find('/') {
        Some(i) => (&rest[..i], &rest[i..]),
        None => (rest, "/"),
    };
    if authority.is_empty() || !authority.contains(':') {
        return Err(GetError::Url(url.to_owned()));
    }
    let io = |source| GetError::Io {
        url: url.to_owned(),
        source,
    };
    let addr = authority
        .to_socket_addrs()
        .map_err(io)?
        .next()
        .ok_or_else(|| GetError::Url(url.to_owned()))?;
    let mut stream = std::net::TcpStream::connect_timeout(&addr, timeout).map_err(io)?;
    stream.set_read_timeout(Some(timeout)).map_err(io)?;
    stream.set_write_timeout(Some(timeout)).map_err(io)?;
    write!(
        stream,
        "GET {path} HTTP/1.1\r\nHost: {authority}\r\nConnection: close\r\n\r\n"
    )
    .map_err(io)?;
    let mut answer = Vec::new();
    stream
        .take(MAX_ANSWER_BYTES)
        .read_to_end(&mut answer)
        .map_err(io)?;
    let text = String::from_utf8_lossy(&answer);
    let status = text
        .strip_prefix("HTTP/1.1 ")
        .or_else(|| text.strip_prefix("HTTP/1.0 "))
        .and_then(|s| s.get(..3))
        .and_then(|s| s.parse::<u16>().ok())
        .ok_or_else(|| GetError::NotHttp(url.to_owned()))?;
    let body = text
        .split_once("\r\n\r\n")
        .map_or(String::new(), |(_, b)| b.to_owned());
    Ok((status, body))
}
