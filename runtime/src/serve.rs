//! What every per-intersection node does around its own logic: follow the scope's presence,
//! fetch each intersection's layout from the world, and serve each intersection as its own
//! task, the first failure stopping the rest.

use std::future::Future;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result};
use fuzzylight_proto::IntersectionId;
use fuzzylight_proto::lockstep::{self, Coordination, LayoutReply};
use fuzzylight_proto::topics::{Stream, Topics};
use tracing::{Instrument, info_span};

use crate::Shutdown;
use crate::cli::BadInput;
use crate::notify::ReadyGate;
use crate::presence::Presence;
use crate::query::{AskError, ask_until};

/// Where one intersection's task of a node runs: the node's session, topics and shutdown, the
/// intersection, the node's presence view and its ready gate (the node says READY once every
/// intersection has opened it).
#[derive(Clone)]
pub struct Site {
    /// The node's zenoh session.
    pub session: zenoh::Session,
    /// The scope's key expressions.
    pub topics: Topics,
    /// The intersection served.
    pub id: IntersectionId,
    /// The scope's live set of nodes.
    pub presence: Arc<Presence>,
    /// Opened once per intersection when it serves.
    pub gate: Arc<ReadyGate>,
    /// The node's shutdown.
    pub shutdown: Shutdown,
}

impl Site {
    /// Fetches this intersection's layout from the world, asking every `retry_ms` for at most
    /// `timeout_ms`.
    /// Once it has it, the task's span names the intersection by its roadnet id too
    /// (`roadnet_id`, beside the index `intersection`), so every later log line does.
    pub async fn fetch_layout(&self, retry_ms: u64, timeout_ms: u64) -> Result<LayoutReply> {
        let reply = fetch_layout(
            &self.session,
            &self.topics,
            self.id,
            Duration::from_millis(retry_ms),
            Duration::from_millis(timeout_ms),
            &self.shutdown,
        )
        .await?;
        tracing::Span::current().record("roadnet_id", reply.layout.name.as_str());
        tracing::info!(
            intersection = self.id.0,
            roadnet_id = %reply.layout.name,
            "layout fetched"
        );
        Ok(reply)
    }
}

/// Serves each of `ids` of `scope` with `serve` as its own task, in a span `role` with the
/// intersection's id; the first failure triggers `shutdown` and is returned (with
/// `"<role> of <id>"` as its context) once every task has ended.
pub async fn serve_each<C, F, Fut>(
    session: zenoh::Session,
    shutdown: Shutdown,
    role: &'static str,
    (scope, ids): (&str, Vec<u32>),
    config: C,
    serve: F,
) -> Result<()>
where
    C: Clone,
    F: Fn(Site, C) -> Fut,
    Fut: Future<Output = Result<()>> + Send + 'static,
{
    let topics = Topics::new(scope).context("scope")?;
    let presence = Presence::follow(&session, &topics)
        .await
        .map_err(anyhow::Error::from_boxed)?;
    let gate = ReadyGate::new(ids.len(), format!("{role} serving intersections {ids:?}"));
    let (presence, gate) = (Arc::new(presence), Arc::new(gate));
    let mut tasks = tokio::task::JoinSet::new();
    for &id in &ids {
        let id = IntersectionId(id);
        let site = Site {
            session: session.clone(),
            topics: topics.clone(),
            id,
            presence: presence.clone(),
            gate: gate.clone(),
            shutdown: shutdown.clone(),
        };
        let task = serve(site, config.clone());
        tasks.spawn(
            async move { task.await.with_context(|| format!("{role} of {id}")) }.instrument(
                info_span!(
                    "serve",
                    role,
                    intersection = id.0,
                    roadnet_id = tracing::field::Empty
                ),
            ),
        );
    }
    let mut result = Ok(());
    while let Some(joined) = tasks.join_next().await {
        if let Err(e) = joined.map_err(anyhow::Error::from).and_then(|r| r) {
            if stopped_while_asking(&e) {
                // Stopped while waiting for the world or a handshake: a clean stop.
                tracing::info!("{e:#}");
                continue;
            }
            shutdown.trigger();
            if result.is_ok() {
                result = Err(e);
            }
        }
    }
    result
}

/// True when `e` is a shutdown that came while the node was still asking (for its layout or
/// a handshake).
fn stopped_while_asking(e: &anyhow::Error) -> bool {
    e.chain()
        .any(|c| matches!(c.downcast_ref::<AskError>(), Some(AskError::Shutdown(_))))
}

/// Checks a per-intersection node's `intersections`: at least one, none twice.
pub fn check_intersections(ids: &[u32], node: &str) -> Result<()> {
    if ids.is_empty() {
        anyhow::bail!("intersections is empty: {node} serves at least one");
    }
    let mut seen = std::collections::BTreeSet::new();
    if let Some(id) = ids.iter().find(|&&id| !seen.insert(id)) {
        anyhow::bail!("intersections lists intersection {id} twice");
    }
    Ok(())
}

/// Fetches the layout of `id` from the world, asking every `retry` for at most `timeout`.
pub async fn fetch_layout(
    session: &zenoh::Session,
    topics: &Topics,
    id: IntersectionId,
    retry: Duration,
    timeout: Duration,
    shutdown: &Shutdown,
) -> Result<LayoutReply> {
    let key = topics.intersection(id, Stream::Layout);
    ask_until(
        session,
        &key,
        None,
        retry,
        timeout,
        shutdown,
        |bytes| match lockstep::decode(bytes) {
            Ok(Coordination::Layout(l)) if l.intersection == id => Ok(l),
            Ok(_) => Err("not a layout of this intersection".into()),
            Err(e) => Err(e.to_string()),
        },
    )
    .await
    .map_err(|e| match e {
        // An index the world does not have is the node's configuration: exit 2, not a
        // restart into the same refusal.
        AskError::Refused { .. } => anyhow::Error::new(BadInput(anyhow::Error::new(e))),
        e => anyhow::Error::new(e),
    })
}
