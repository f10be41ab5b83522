//! The zenoh ports the nodes declare, with the project's quality of service in one place:
//! every per-intersection publisher blocks rather than drops under congestion and is sent
//! express (not batched), at the priority of its stream; subscribers and queryables queue
//! into zenoh's default FIFO channel for the node's `select!` loop.

use anyhow::Result;
use zenoh::qos::{CongestionControl, Priority};

/// zenoh's FIFO channel handler.
pub type Fifo<T> = zenoh::handlers::FifoChannelHandler<T>;
/// A publisher on one key.
pub type Publisher = zenoh::pubsub::Publisher<'static>;
/// A subscriber queueing its samples.
pub type Subscriber = zenoh::pubsub::Subscriber<Fifo<zenoh::sample::Sample>>;
/// A queryable queueing its queries.
pub type Queryable = zenoh::query::Queryable<Fifo<zenoh::query::Query>>;

/// How urgent a publisher's stream is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Urgency {
    /// What the signals act on and the lockstep clock waits for: answers, commands, status,
    /// ticks (zenoh's `RealTime`).
    Control,
    /// Measurements and detections (zenoh's `DataHigh`).
    Data,
}

/// Declares a publisher on `key` (blocking congestion control, express).
pub async fn publisher(
    session: &zenoh::Session,
    key: String,
    urgency: Urgency,
) -> Result<Publisher> {
    let priority = match urgency {
        Urgency::Control => Priority::RealTime,
        Urgency::Data => Priority::DataHigh,
    };
    session
        .declare_publisher(key)
        .priority(priority)
        .congestion_control(CongestionControl::Block)
        .express(true)
        .await
        .map_err(anyhow::Error::from_boxed)
}

/// Declares a subscriber on `key` (a key expression, wildcards allowed).
pub async fn subscriber(session: &zenoh::Session, key: String) -> Result<Subscriber> {
    session
        .declare_subscriber(key)
        .await
        .map_err(anyhow::Error::from_boxed)
}

/// Declares a queryable on `key`.
pub async fn queryable(session: &zenoh::Session, key: String) -> Result<Queryable> {
    session
        .declare_queryable(key)
        .await
        .map_err(anyhow::Error::from_boxed)
}
