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
use crate::notify::ReadyGate;
use crate::presence::Presence;
use crate::query::ask_until;

/// What each intersection's task of a node gets: the node's presence view and its ready gate
/// (the node says READY once every intersection has opened it).
#[derive(Clone)]
pub struct Shared {
    /// The scope's live set of nodes.
    pub presence: Arc<Presence>,
    /// Opened once per intersection when it serves.
    pub gate: Arc<ReadyGate>,
}

/// Serves each of `ids` with `serve` as its own task, in a span `role` with the intersection's
/// id; the first failure triggers `shutdown` and is returned (with `"<role> of <id>"` as its
/// context) once every task has ended.
pub async fn serve_each<F, Fut>(
    session: &zenoh::Session,
    topics: &Topics,
    role: &'static str,
    ids: &[u32],
    shutdown: &Shutdown,
    serve: F,
) -> Result<()>
where
    F: Fn(IntersectionId, Shared) -> Fut,
    Fut: Future<Output = Result<()>> + Send + 'static,
{
    let shared = Shared {
        presence: Arc::new(
            Presence::follow(session, topics)
                .await
                .map_err(anyhow::Error::from_boxed)?,
        ),
        gate: Arc::new(ReadyGate::new(
            ids.len(),
            format!("{role} serving intersections {ids:?}"),
        )),
    };
    let mut tasks = tokio::task::JoinSet::new();
    for &id in ids {
        let id = IntersectionId(id);
        let task = serve(id, shared.clone());
        tasks.spawn(
            async move { task.await.with_context(|| format!("{role} of {id}")) }
                .instrument(info_span!("serve", role, intersection = id.0)),
        );
    }
    let mut result = Ok(());
    while let Some(joined) = tasks.join_next().await {
        if let Err(e) = joined.map_err(anyhow::Error::from).and_then(|r| r) {
            shutdown.trigger();
            if result.is_ok() {
                result = Err(e);
            }
        }
    }
    result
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
    Ok(ask_until(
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
    .await?)
}
