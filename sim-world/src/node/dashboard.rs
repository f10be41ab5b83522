//! The world node's live dashboard (`[ui] listen`, `fuzzylight run --ui ADDR`): one page with
//! its script and style embedded in the binary (no CDN, no network), the road network drawn
//! from the roadnet's geometry, each signal's phase, queues per approach, link and fallback
//! state, and a split monitor from the event log ([`crate::live`]), updated by server-sent
//! events.
//!
//! Routes: `/` (the page), `/api/roadnet` (the roadnet drawing, CityFlow's viewer format),
//! `/api/state` (the newest [`crate::live::Snapshot`] as JSON), `/api/events` (the snapshots
//! as server-sent events, at most `ui.updates_per_s` a second), and the node's `/metrics`,
//! `/healthz`, `/readyz`. The server is [`fuzzylight_runtime::http`]'s, with its bounds.

use std::convert::Infallible;
use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::Router;
use axum::http::header;
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::get;
use serde::{Deserialize, Serialize};
use tokio::sync::watch;

use crate::World;
use crate::live::LiveView;
use crate::signal_side::SignalSides;

const PAGE: &str = include_str!("dashboard/index.html");

/// `[ui]` of the world node.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct UiConfig {
    /// Serve the dashboard on this address (e.g. `127.0.0.1:8080`; port 0 picks one and logs
    /// it). Unset: no dashboard.
    pub listen: Option<std::net::SocketAddr>,
    /// Snapshots sent a second at most (the page shows the newest).
    pub updates_per_s: f64,
    /// A file holding the access token every request must carry (open the page as
    /// `http://ADDR/?token=<token>`; a private file, mode 0600). Unset: no token.
    pub token_file: Option<std::path::PathBuf>,
}

impl Default for UiConfig {
    fn default() -> Self {
        Self {
            listen: None,
            updates_per_s: 10.0,
            token_file: None,
        }
    }
}

impl UiConfig {
    /// Checks what the types cannot.
    pub fn validate(&self) -> anyhow::Result<()> {
        if !(self.updates_per_s.is_finite() && self.updates_per_s > 0.0) {
            anyhow::bail!(
                "ui.updates_per_s must be a positive number, got {}",
                self.updates_per_s
            );
        }
        Ok(())
    }
}

/// The world's side of the dashboard: the live view and the newest snapshot's JSON.
pub struct Dashboard {
    live: LiveView,
    tx: watch::Sender<Arc<String>>,
    every: Duration,
    last: Option<Instant>,
}

impl Dashboard {
    /// Starts serving the dashboard of `world` on `config.listen`.
    pub async fn start(
        config: &UiConfig,
        world: &World,
        sides: &SignalSides,
        shutdown: fuzzylight_runtime::Shutdown,
    ) -> anyhow::Result<Option<Self>> {
        let Some(addr) = config.listen else {
            return Ok(None);
        };
        let mut live = LiveView::new(world);
        let first = serde_json::to_string(&live.snapshot(world, sides))?;
        let (tx, rx) = watch::channel(Arc::new(first));
        let roadnet = Arc::new(crate::replay::roadnet_log(world.roadnet()));
        let token = config
            .token_file
            .as_deref()
            .map(|p| fuzzylight_runtime::http::AccessToken::load(p, "ui.token_file"))
            .transpose()
            .map_err(|e| {
                anyhow::Error::new(fuzzylight_runtime::cli::BadInput(anyhow::Error::msg(e)))
            })?;
        let routes = fuzzylight_runtime::http::guarded(routes(roadnet, rx), token);
        let server = fuzzylight_runtime::http::serve("ui.listen", addr, routes, shutdown)
            .await
            .map_err(|e| {
                anyhow::Error::new(fuzzylight_runtime::cli::BadInput(anyhow::Error::new(e)))
            })?;
        tracing::info!(url = %format!("http://{}/", server.addr), "dashboard serving");
        Ok(Some(Self {
            live,
            tx,
            every: Duration::from_secs_f64(1.0 / config.updates_per_s),
            last: None,
        }))
    }

    /// After each world step: the live view takes the step; a snapshot goes out when one is
    /// due (`force`: now, e.g. at the end of the episode).
    pub fn after_step(&mut self, world: &World, sides: &SignalSides, force: bool) {
        self.live.after_step(world);
        let due = force || self.last.is_none_or(|t| t.elapsed() >= self.every);
        if !due {
            return;
        }
        self.last = Some(Instant::now());
        match serde_json::to_string(&self.live.snapshot(world, sides)) {
            Ok(json) => {
                self.tx.send_replace(Arc::new(json));
            }
            Err(e) => tracing::warn!("dashboard snapshot: {e}"),
        }
    }
}

fn json(body: String) -> Response {
    ([(header::CONTENT_TYPE, "application/json")], body).into_response()
}

fn routes(roadnet: Arc<String>, rx: watch::Receiver<Arc<String>>) -> Router {
    let state_rx = rx.clone();
    Router::new()
        .route("/", get(|| async { Html(PAGE) }))
        .route(
            "/api/roadnet",
            get(move || {
                let roadnet = roadnet.clone();
                async move { json(roadnet.as_str().to_owned()) }
            }),
        )
        .route(
            "/api/state",
            get(move || {
                let rx = state_rx.clone();
                async move { json(rx.borrow().as_str().to_owned()) }
            }),
        )
        .route(
            "/api/events",
            get(move || {
                let rx = rx.clone();
                async move { events(rx) }
            }),
        )
        .merge(fuzzylight_runtime::http::health_routes())
}

/// The snapshots as server-sent events: the newest at once, then each new one.
fn events(
    mut rx: watch::Receiver<Arc<String>>,
) -> Sse<impl futures_util::Stream<Item = Result<Event, Infallible>>> {
    rx.mark_changed();
    let stream = futures_util::stream::unfold(rx, |mut rx| async move {
        rx.changed().await.ok()?;
        let data = rx.borrow_and_update().clone();
        Some((Ok(Event::default().event("state").data(data.as_str())), rx))
    });
    Sse::new(stream).keep_alive(KeepAlive::new().interval(Duration::from_secs(10)))
}
