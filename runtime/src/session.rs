//! The zenoh session of a node: its typed config (mode, explicit endpoints, multicast scouting
//! off by default, a short lease so a hung peer is noticed within about a second), TLS with
//! mutual authentication and the router's access control ([`crate::tls`]), and opening.

use serde::{Deserialize, Serialize};

use crate::tls::{AccessControl, TlsConfig, TlsError};

/// The zenoh role of a process.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ZenohMode {
    /// Talks to peers directly (and routes nothing).
    Peer,
    /// Talks through one router.
    Client,
    /// Routes for clients and peers; the world process is the router of a one-box deployment.
    Router,
}

impl ZenohMode {
    fn as_str(self) -> &'static str {
        match self {
            Self::Peer => "peer",
            Self::Client => "client",
            Self::Router => "router",
        }
    }
}

/// How a node joins the zenoh network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ZenohConfig {
    /// `peer`, `client` or `router`.
    pub mode: ZenohMode,
    /// Endpoints to connect to, e.g. `tcp/127.0.0.1:7447`.
    pub connect: Vec<String>,
    /// Endpoints to listen on (routers and peers), e.g. `tcp/127.0.0.1:7447`. Empty: zenoh's
    /// default for the mode.
    pub listen: Vec<String>,
    /// Multicast scouting (off: explicit endpoints only, as in tests and deployments).
    pub multicast_scouting: bool,
    /// Gossip scouting between peers.
    pub gossip: bool,
    /// Lease of a link, ms: a peer silent this long is considered gone.
    pub lease_ms: u64,
    /// Keep-alive messages per lease.
    pub keep_alive: u32,
    /// How long to keep retrying the connect endpoints at start, ms (-1: forever).
    pub connect_timeout_ms: i64,
    /// TLS on the links (`[zenoh.tls]`): CA, this node's certificate and key, mTLS. The
    /// endpoints must then be `tls/host:port`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tls: Option<TlsConfig>,
    /// The access control of a router (`[zenoh.access_control]`): a policy generated from the
    /// scope and intersections, or a zenoh json5 file.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub access_control: Option<AccessControl>,
    /// Largest zenoh message this node takes from a link, bytes (zenoh's
    /// `transport/link/rx/max_message_size`; zenoh's own default is 1 GiB): a larger one is
    /// dropped as it arrives, so no peer can make a process buffer more per link. The default,
    /// 2 MiB, is twice the largest message the protocol accepts
    /// (`fuzzylight_proto::MAX_MESSAGE_BYTES`); 64 KiB to 1 GiB.
    pub max_message_size: u64,
    /// Extra zenoh settings as `path=json5` pairs (e.g. `transport/link/tls/so_sndbuf=65536`),
    /// applied last; for what this struct does not name.
    pub extra: Vec<String>,
}

impl Default for ZenohConfig {
    fn default() -> Self {
        Self {
            mode: ZenohMode::Peer,
            connect: Vec::new(),
            listen: Vec::new(),
            multicast_scouting: false,
            gossip: true,
            lease_ms: 1000,
            keep_alive: 4,
            connect_timeout_ms: 30_000,
            tls: None,
            access_control: None,
            max_message_size: DEFAULT_MAX_MESSAGE_SIZE,
            extra: Vec::new(),
        }
    }
}

/// The default of [`ZenohConfig::max_message_size`]: twice the largest protocol message.
pub const DEFAULT_MAX_MESSAGE_SIZE: u64 = 2 * fuzzylight_proto::MAX_MESSAGE_BYTES as u64;

/// The range [`ZenohConfig::max_message_size`] may take.
pub const MAX_MESSAGE_SIZE_RANGE: std::ops::RangeInclusive<u64> = (64 << 10)..=(1 << 30);

/// Why a zenoh config or session could not be made.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    /// A setting was refused by zenoh.
    #[error("zenoh setting {key} = {value}: {message}")]
    Setting {
        /// The zenoh config path.
        key: String,
        /// The json5 value.
        value: String,
        /// zenoh's message.
        message: String,
    },
    /// The TLS or access-control section is unusable (a file missing or of the wrong kind, ...).
    #[error(transparent)]
    Tls(#[from] TlsError),
    /// An `extra` entry is not `path=json5`.
    #[error("zenoh.extra entry {0:?} is not path=json5")]
    BadExtra(String),
    /// Opening the session failed (no endpoint reachable, port taken, ...).
    #[error(
        "opening the zenoh session ({mode}, connect {connect:?}, listen {listen:?}): {message}"
    )]
    Open {
        /// Mode.
        mode: &'static str,
        /// Connect endpoints.
        connect: Vec<String>,
        /// Listen endpoints.
        listen: Vec<String>,
        /// zenoh's message.
        message: String,
    },
}

fn json_strings(values: &[String]) -> String {
    serde_json::to_string(values).unwrap_or_else(|_| "[]".into())
}

impl ZenohConfig {
    /// Checks what needs no file: with `tls`, some endpoint must be secured by it, `quic/...`
    /// (preferred) or `tls/...` (nodes call this when their config is loaded, so a mismatch is
    /// a refused configuration).
    pub fn check(&self) -> Result<(), SessionError> {
        if !MAX_MESSAGE_SIZE_RANGE.contains(&self.max_message_size) {
            return Err(SessionError::Setting {
                key: "zenoh.max_message_size".into(),
                value: self.max_message_size.to_string(),
                message: format!(
                    "must be {} to {} bytes",
                    MAX_MESSAGE_SIZE_RANGE.start(),
                    MAX_MESSAGE_SIZE_RANGE.end()
                ),
            });
        }
        if self.tls.is_some() {
            let endpoints: Vec<String> = self.listen.iter().chain(&self.connect).cloned().collect();
            if !endpoints.iter().any(|e| is_secured(e)) {
                return Err(TlsError::NoTlsEndpoint(endpoints).into());
            }
        }
        Ok(())
    }

    /// The zenoh configuration this describes.
    pub fn to_zenoh(&self) -> Result<zenoh::Config, SessionError> {
        self.check()?;
        let mut c = zenoh::Config::default();
        let mut set = |key: &str, value: String| {
            c.insert_json5(key, &value)
                .map_err(|e| SessionError::Setting {
                    key: key.to_owned(),
                    value: value.clone(),
                    message: e.to_string(),
                })
        };
        set("mode", format!("\"{}\"", self.mode.as_str()))?;
        set("connect/endpoints", json_strings(&self.connect))?;
        if !self.listen.is_empty() {
            set("listen/endpoints", json_strings(&self.listen))?;
        } else if self.mode == ZenohMode::Client {
            set("listen/endpoints", "[]".into())?;
        }
        set("connect/timeout_ms", self.connect_timeout_ms.to_string())?;
        set(
            "scouting/multicast/enabled",
            self.multicast_scouting.to_string(),
        )?;
        set("scouting/gossip/enabled", self.gossip.to_string())?;
        set("transport/link/tx/lease", self.lease_ms.to_string())?;
        set("transport/link/tx/keep_alive", self.keep_alive.to_string())?;
        set(
            "transport/link/rx/max_message_size",
            self.max_message_size.to_string(),
        )?;
        if let Some(tls) = &self.tls {
            for (key, value) in tls.zenoh_settings()? {
                set(&key, value)?;
            }
        }
        if let Some(acl) = &self.access_control {
            set("access_control", acl.to_json5()?)?;
        }
        for entry in &self.extra {
            let (key, value) = entry
                .split_once('=')
                .ok_or_else(|| SessionError::BadExtra(entry.clone()))?;
            set(key.trim(), value.trim().to_owned())?;
        }
        Ok(c)
    }

    /// A config for one-box tests and the launcher: `mode` with multicast off, connecting to
    /// or listening on `tcp/127.0.0.1:<port>`.
    pub fn loopback(mode: ZenohMode, port: u16) -> Self {
        Self::on_endpoint(mode, format!("tcp/127.0.0.1:{port}"))
    }

    /// `mode` with multicast off, connecting to (client, peer) or listening on (router) the
    /// one `endpoint`, e.g. a [`unix_socket_endpoint`].
    pub fn on_endpoint(mode: ZenohMode, endpoint: String) -> Self {
        let mut c = Self {
            mode,
            ..Self::default()
        };
        match mode {
            ZenohMode::Router => c.listen = vec![endpoint],
            ZenohMode::Client | ZenohMode::Peer => c.connect = vec![endpoint],
        }
        c
    }

    /// [`Self::loopback`] over TLS: `quic/127.0.0.1:<port>` (UDP) with `tls` (a certificate
    /// whose SANs hold `127.0.0.1` for the router, [`crate::tls::CertAuthority::issue`]).
    pub fn loopback_tls(mode: ZenohMode, port: u16, tls: TlsConfig) -> Self {
        let mut c = Self::loopback(mode, port);
        for e in c.listen.iter_mut().chain(c.connect.iter_mut()) {
            *e = format!("quic/127.0.0.1:{port}");
        }
        c.tls = Some(tls);
        c
    }
}

/// The longest path a Unix socket address holds (`sun_path` is 108 bytes with its NUL).
pub const MAX_UNIX_SOCKET_PATH: usize = 107;

/// The zenoh endpoint of a Unix socket at `path` (`unixsock-stream/<path>`), checked: an
/// absolute path of at most [`MAX_UNIX_SOCKET_PATH`] bytes, UTF-8, without the characters
/// that end an endpoint's address (`?`, `#`, `;`).
pub fn unix_socket_endpoint(path: &std::path::Path) -> Result<String, String> {
    let Some(text) = path.to_str() else {
        return Err(format!("{}: not UTF-8", path.display()));
    };
    if !path.is_absolute() {
        return Err(format!(
            "{text}: a Unix socket endpoint needs an absolute path"
        ));
    }
    if text.len() > MAX_UNIX_SOCKET_PATH {
        return Err(format!(
            "{text}: {} bytes, longer than a Unix socket address holds ({MAX_UNIX_SOCKET_PATH})",
            text.len()
        ));
    }
    if let Some(c) = text.chars().find(|c| matches!(c, '?' | '#' | ';')) {
        return Err(format!(
            "{text}: {c:?} cannot appear in a zenoh endpoint's address"
        ));
    }
    Ok(format!("unixsock-stream/{text}"))
}

/// True for an endpoint TLS secures: `quic/` (TLS 1.3 inside QUIC) or `tls/` (over TCP).
pub fn is_secured(endpoint: &str) -> bool {
    endpoint.starts_with("quic/") || endpoint.starts_with("tls/")
}

/// Opens a session (call inside a multi-threaded tokio runtime).
pub async fn open_session(config: &ZenohConfig) -> Result<zenoh::Session, SessionError> {
    let z = config.to_zenoh()?;
    let tls_over_tcp: Vec<&String> = config
        .listen
        .iter()
        .chain(&config.connect)
        .filter(|e| e.starts_with("tls/"))
        .collect();
    if !tls_over_tcp.is_empty() {
        // zenoh-link-tls 1.10 reads and writes one rustls stream from two tasks at once
        // (eclipse-zenoh/zenoh#2557): under load a node can abort. quic/ has no such flaw.
        tracing::warn!(
            endpoints = ?tls_over_tcp,
            "tls/ links of zenoh 1.10 can crash under load (eclipse-zenoh/zenoh#2557): use quic/ endpoints"
        );
    }
    zenoh::open(z).await.map_err(|e| SessionError::Open {
        mode: config.mode.as_str(),
        connect: config.connect.clone(),
        listen: config.listen.clone(),
        message: e.to_string(),
    })
}

/// How often a node still waiting for its router says so again.
pub const WAITING_NOTICE_PERIOD: std::time::Duration = std::time::Duration::from_secs(10);

/// [`open_session`], said aloud and stoppable: a node that connects to endpoints logs at once
/// that it is waiting for them (`waiting for the zenoh router`, with the endpoints and the
/// timeout), then every [`WAITING_NOTICE_PERIOD`] while it still waits, and `Ok(None)` when
/// `shutdown` comes first (a SIGTERM to a node whose router is unreachable under
/// `connect_timeout_ms = -1` stops it at once instead of never).
pub async fn open_session_until(
    config: &ZenohConfig,
    shutdown: &crate::Shutdown,
) -> Result<Option<zenoh::Session>, SessionError> {
    let started = std::time::Instant::now();
    let timeout = match config.connect_timeout_ms {
        t if t < 0 => "forever".to_owned(),
        t => format!("{t} ms"),
    };
    // Its own task: zenoh's open can hold the thread that polls it while it retries, so the
    // stop must not wait on the same task.
    let owned = config.clone();
    let mut open = tokio::spawn(async move { open_session(&owned).await });
    let waiting = !config.connect.is_empty();
    if waiting {
        tracing::info!(
            connect = ?config.connect,
            mode = config.mode.as_str(),
            timeout = %timeout,
            "waiting for the zenoh router"
        );
    }
    let mut notices = tokio::time::interval_at(
        tokio::time::Instant::now() + WAITING_NOTICE_PERIOD,
        WAITING_NOTICE_PERIOD,
    );
    loop {
        tokio::select! {
            opened = &mut open => {
                let opened = opened.unwrap_or_else(|e| {
                    Err(SessionError::Open {
                        mode: config.mode.as_str(),
                        connect: config.connect.clone(),
                        listen: config.listen.clone(),
                        message: format!("the opening task failed: {e}"),
                    })
                });
                if waiting && opened.is_ok() {
                    tracing::info!(
                        connect = ?config.connect,
                        waited_ms = started.elapsed().as_millis() as u64,
                        "zenoh session open"
                    );
                }
                return opened.map(Some);
            }
            _ = shutdown.wait() => {
                tracing::info!(
                    connect = ?config.connect,
                    waited_ms = started.elapsed().as_millis() as u64,
                    "stopped while waiting for the zenoh router"
                );
                open.abort();
                return Ok(None);
            }
            _ = notices.tick(), if waiting => tracing::warn!(
                connect = ?config.connect,
                timeout = %timeout,
                waited_s = started.elapsed().as_secs(),
                "still waiting for the zenoh router: no connect endpoint reachable"
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_and_loopback_configs_are_accepted_by_zenoh() {
        ZenohConfig::default().to_zenoh().unwrap();
        for mode in [ZenohMode::Peer, ZenohMode::Client, ZenohMode::Router] {
            ZenohConfig::loopback(mode, 7447).to_zenoh().unwrap();
        }
    }

    #[test]
    fn bad_settings_are_errors_naming_the_key() {
        let c = ZenohConfig {
            connect: vec!["not an endpoint".into()],
            ..ZenohConfig::default()
        };
        let err = c.to_zenoh().unwrap_err().to_string();
        assert!(err.contains("connect/endpoints"), "{err}");
        let c = ZenohConfig {
            extra: vec!["no-equals".into()],
            ..ZenohConfig::default()
        };
        assert!(matches!(c.to_zenoh(), Err(SessionError::BadExtra(_))));
        for size in [0, (64 << 10) - 1, (1 << 30) + 1] {
            let c = ZenohConfig {
                max_message_size: size,
                ..ZenohConfig::default()
            };
            let err = c.to_zenoh().unwrap_err().to_string();
            assert!(err.contains("zenoh.max_message_size"), "{err}");
        }
    }

    /// Security issue (#20), item 3: every session bounds what it reassembles from a link.
    #[test]
    fn every_session_bounds_the_messages_it_takes() {
        let c = ZenohConfig::loopback(ZenohMode::Router, 7447)
            .to_zenoh()
            .unwrap();
        let value = c.get_json("transport/link/rx/max_message_size").unwrap();
        assert_eq!(value, DEFAULT_MAX_MESSAGE_SIZE.to_string());
        let c = ZenohConfig {
            max_message_size: 1 << 20,
            ..ZenohConfig::default()
        }
        .to_zenoh()
        .unwrap();
        assert_eq!(
            c.get_json("transport/link/rx/max_message_size").unwrap(),
            (1u64 << 20).to_string()
        );
    }

    #[test]
    fn tls_without_a_tls_endpoint_is_refused_before_any_file_is_read() {
        let c = ZenohConfig {
            tls: Some(TlsConfig::from_dir(
                std::path::Path::new("/nonexistent"),
                "sensor-0",
            )),
            ..ZenohConfig::loopback(ZenohMode::Client, 7447)
        };
        let err = c.to_zenoh().unwrap_err();
        assert!(
            matches!(err, SessionError::Tls(TlsError::NoTlsEndpoint(_))),
            "{err}"
        );
        // Over tls/ the missing files are the error, named.
        let c = ZenohConfig::loopback_tls(
            ZenohMode::Client,
            7447,
            TlsConfig::from_dir(std::path::Path::new("/nonexistent"), "sensor-0"),
        );
        let err = c.to_zenoh().unwrap_err().to_string();
        assert!(err.contains("/nonexistent/ca.pem"), "{err}");
    }
}
