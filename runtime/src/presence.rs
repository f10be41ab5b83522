//! Presence: each node declares a liveliness token `fuzzylight/<scope>/alive/<role>/<id>` once
//! it is ready; [`Presence`] follows the set of tokens of a scope. A killed process vanishes
//! from the set as soon as its link closes (milliseconds), a hung one when its lease expires.

use std::collections::BTreeSet;
use std::time::Duration;

use fuzzylight_proto::topics::{Role, Topics};
use tokio::sync::watch;
use zenoh::sample::SampleKind;

/// One present node.
pub type Member = (Role, u32);

/// The live set of nodes of a scope.
pub struct Presence {
    rx: watch::Receiver<BTreeSet<Member>>,
    _subscriber: zenoh::pubsub::Subscriber<()>,
}

impl Presence {
    /// Starts following `alive/**` of the scope (with history, so tokens declared before are
    /// seen too).
    pub async fn follow(session: &zenoh::Session, topics: &Topics) -> zenoh::Result<Self> {
        let (tx, rx) = watch::channel(BTreeSet::new());
        let t = topics.clone();
        let subscriber = session
            .liveliness()
            .declare_subscriber(topics.alive_all())
            .history(true)
            .callback(move |sample| {
                let Some(key) = t.parse_alive(sample.key_expr().as_str()) else {
                    return;
                };
                let member = (key.role, key.id);
                tx.send_modify(|set| match sample.kind() {
                    SampleKind::Put => {
                        set.insert(member);
                    }
                    SampleKind::Delete => {
                        set.remove(&member);
                    }
                });
            })
            .await?;
        Ok(Self {
            rx,
            _subscriber: subscriber,
        })
    }

    /// True while the node is present.
    pub fn contains(&self, role: Role, id: u32) -> bool {
        self.rx.borrow().contains(&(role, id))
    }

    /// The present nodes now.
    pub fn members(&self) -> BTreeSet<Member> {
        self.rx.borrow().clone()
    }

    /// A receiver that wakes on every change.
    pub fn subscribe(&self) -> watch::Receiver<BTreeSet<Member>> {
        self.rx.clone()
    }

    /// Waits until `pred` holds for the present set, at most `timeout`; returns whether it
    /// held.
    pub async fn wait_until(
        &self,
        timeout: Duration,
        pred: impl FnMut(&BTreeSet<Member>) -> bool,
    ) -> bool {
        let mut rx = self.rx.clone();
        matches!(
            tokio::time::timeout(timeout, rx.wait_for(pred)).await,
            Ok(Ok(_))
        )
    }
}

/// Declares this node's token; keep the returned token alive as long as the node is ready.
pub async fn announce(
    session: &zenoh::Session,
    topics: &Topics,
    role: Role,
    id: u32,
) -> zenoh::Result<zenoh::liveliness::LivelinessToken> {
    session
        .liveliness()
        .declare_token(topics.alive(role, id))
        .await
}
