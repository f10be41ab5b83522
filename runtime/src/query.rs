//! Asking a queryable, with retries: the layout service of the world and the handshake of a
//! controller may not be up yet when a node starts, so a node asks again until it gets an
//! answer it accepts or its deadline passes.

use std::time::{Duration, Instant};

use crate::Shutdown;

/// Why asking failed.
#[derive(Debug, thiserror::Error)]
pub enum AskError {
    /// No acceptable answer before the deadline.
    #[error(
        "no acceptable answer from {key} within {waited_ms} ms ({attempts} attempts; last problem: {last})"
    )]
    Timeout {
        /// The key asked.
        key: String,
        /// How long we tried.
        waited_ms: u128,
        /// Attempts made.
        attempts: u32,
        /// The last reason an answer was missing or refused.
        last: String,
    },
    /// Shut down while asking.
    #[error("shut down while asking {0}")]
    Shutdown(String),
    /// The queryable answered that it never will (an error reply starting with [`REFUSAL`]):
    /// asking again cannot help, so the asker stops at once instead of at its deadline.
    #[error("{key} refused: {reason}")]
    Refused {
        /// The key asked.
        key: String,
        /// The queryable's reason.
        reason: String,
    },
}

/// The start of an error reply that is final: e.g. the world asked for the layout of an
/// intersection it does not have. Other error replies are retried until the deadline.
pub const REFUSAL: &str = "refused: ";

/// Asks `key` (with `payload`) every `retry` until `accept` takes one of the answers (returns
/// `Ok`), at most `total`. `accept` returns `Err(reason)` to refuse an answer.
pub async fn ask_until<T>(
    session: &zenoh::Session,
    key: &str,
    payload: Option<Vec<u8>>,
    retry: Duration,
    total: Duration,
    shutdown: &Shutdown,
    mut accept: impl FnMut(&[u8]) -> Result<T, String>,
) -> Result<T, AskError> {
    let started = Instant::now();
    let mut attempts = 0u32;
    let mut last = String::from("no answer");
    loop {
        attempts += 1;
        let mut get = session.get(key).timeout(retry);
        if let Some(p) = &payload {
            get = get.payload(p.clone());
        }
        match get.await {
            Ok(replies) => loop {
                let next = tokio::select! {
                    r = replies.recv_async() => r,
                    _ = shutdown.wait() => return Err(AskError::Shutdown(key.to_owned())),
                };
                let Ok(reply) = next else { break };
                match reply.result() {
                    Ok(sample) => match accept(&sample.payload().to_bytes()) {
                        Ok(v) => return Ok(v),
                        Err(why) => last = why,
                    },
                    Err(e) => {
                        let text = String::from_utf8_lossy(&e.payload().to_bytes()).into_owned();
                        if let Some(reason) = text.strip_prefix(REFUSAL) {
                            return Err(AskError::Refused {
                                key: key.to_owned(),
                                reason: reason.to_owned(),
                            });
                        }
                        last = format!("error reply: {text}")
                    }
                }
            },
            Err(e) => last = e.to_string(),
        }
        if started.elapsed() >= total {
            return Err(AskError::Timeout {
                key: key.to_owned(),
                waited_ms: started.elapsed().as_millis(),
                attempts,
                last,
            });
        }
        // The query itself waited up to `retry`; pause briefly only when it failed at once.
        tokio::select! {
            _ = tokio::time::sleep(retry.min(Duration::from_millis(50))) => {}
            _ = shutdown.wait() => return Err(AskError::Shutdown(key.to_owned())),
        }
    }
}
