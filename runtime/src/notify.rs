//! Telling the service manager how a node is doing: systemd's notification protocol
//! (`sd_notify`, unit `Type=notify`) and, for containers, a heartbeat file that a healthcheck
//! reads.
//!
//! - **READY=1** once the node serves ([`ready`], or [`ReadyGate`] for a node of several
//!   intersections: ready when the last one is). A node is "serving" when it has announced its
//!   liveliness token(s); the world when its layout service and feeds are up.
//! - **WATCHDOG=1** every half of `WATCHDOG_USEC` (set by systemd for `WatchdogSec=`), from a
//!   task on the node's tokio runtime ([`start_watchdog`], called by
//!   [`run_node`](crate::cli::run_node)): a runtime that stops scheduling stops the pings, and
//!   systemd restarts the unit.
//! - **STOPPING=1** when the node starts shutting down ([`stopping`]).
//! - **Heartbeat file** (`FUZZYLIGHT_HEALTH_FILE`): written at READY and rewritten every
//!   [`HEARTBEAT_PERIOD`] after; `<node> --healthcheck` exits 0 while it is fresh (containers
//!   have no systemd: their healthcheck runs that).
//!
//! Without `NOTIFY_SOCKET` / `WATCHDOG_USEC` / `FUZZYLIGHT_HEALTH_FILE` each part does nothing.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::{Duration, SystemTime};

use sd_notify::NotifyState;
use tracing::{info, warn};

/// The variable naming the heartbeat file.
pub const HEALTH_FILE_ENV: &str = "FUZZYLIGHT_HEALTH_FILE";
/// How often the heartbeat file is rewritten once the node is ready.
pub const HEARTBEAT_PERIOD: Duration = Duration::from_secs(2);
/// A heartbeat older than this is unhealthy.
pub const HEARTBEAT_MAX_AGE: Duration = Duration::from_secs(10);

static READY: AtomicBool = AtomicBool::new(false);

fn send(states: &[NotifyState]) {
    if let Err(e) = sd_notify::notify(states) {
        warn!("sd_notify {states:?}: {e}");
    }
}

fn health_file() -> Option<PathBuf> {
    std::env::var_os(HEALTH_FILE_ENV)
        .filter(|v| !v.is_empty())
        .map(PathBuf::from)
}

fn beat() {
    if let Some(path) = health_file() {
        let stamp = SystemTime::now()
            .duration_since(SystemTime::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        if let Err(e) = std::fs::write(&path, format!("ready {stamp}\n")) {
            warn!("writing the heartbeat file {}: {e}", path.display());
        }
    }
}

/// Tells the service manager the node serves (once; later calls do nothing) and starts the
/// heartbeat file.
pub fn ready(status: &str) {
    if READY.swap(true, Ordering::SeqCst) {
        return;
    }
    info!(status, "ready");
    // The heartbeat first, so that whoever hears READY finds the node healthy.
    beat();
    send(&[NotifyState::Ready, NotifyState::Status(status)]);
}

/// True once [`ready`] was called in this process.
pub fn is_ready() -> bool {
    READY.load(Ordering::SeqCst)
}

/// Tells the service manager the node is shutting down.
pub fn stopping() {
    send(&[NotifyState::Stopping, NotifyState::Status("stopping")]);
    if let Some(path) = health_file() {
        let _ = std::fs::remove_file(path);
    }
}

/// READY once `n` parts (e.g. the intersections of a node) have each arrived.
#[derive(Debug)]
pub struct ReadyGate {
    remaining: AtomicUsize,
    status: String,
}

impl ReadyGate {
    /// A gate of `n` parts; `status` is sent with READY.
    pub fn new(n: usize, status: impl Into<String>) -> Self {
        let gate = Self {
            remaining: AtomicUsize::new(n),
            status: status.into(),
        };
        if n == 0 {
            ready(&gate.status);
        }
        gate
    }

    /// One part is ready; the last one makes the node ready.
    pub fn arrive(&self) {
        let before = self
            .remaining
            .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |r| r.checked_sub(1));
        if before == Ok(1) {
            ready(&self.status);
        }
    }
}

/// The watchdog period systemd asked for (`WATCHDOG_USEC`, for this process).
pub fn watchdog_period() -> Option<Duration> {
    sd_notify::watchdog_enabled().filter(|d| !d.is_zero())
}

/// Starts the watchdog pings (every half of `WATCHDOG_USEC`) and the heartbeat file (once
/// ready) on the current tokio runtime; both stop when `shutdown` fires.
pub fn start_watchdog(shutdown: &crate::Shutdown) {
    let shutdown = shutdown.clone();
    if let Some(period) = watchdog_period() {
        let half = (period / 2).max(Duration::from_millis(1));
        info!(?period, "systemd watchdog: pinging every {half:?}");
        let stop = shutdown.clone();
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(half);
            tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
            loop {
                tokio::select! {
                    _ = tick.tick() => send(&[NotifyState::Watchdog]),
                    _ = stop.wait() => break,
                }
            }
        });
    }
    if health_file().is_some() {
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(HEARTBEAT_PERIOD);
            loop {
                tokio::select! {
                    _ = tick.tick() => if is_ready() { beat() },
                    _ = shutdown.wait() => break,
                }
            }
        });
    }
}

/// `--healthcheck`: Ok while the heartbeat file exists and is younger than
/// [`HEARTBEAT_MAX_AGE`].
pub fn check_health() -> Result<(), String> {
    let path = health_file().ok_or_else(|| format!("{HEALTH_FILE_ENV} is not set"))?;
    let modified = std::fs::metadata(&path)
        .and_then(|m| m.modified())
        .map_err(|e| format!("{}: {e} (not ready yet?)", path.display()))?;
    let age = SystemTime::now()
        .duration_since(modified)
        .unwrap_or(Duration::ZERO);
    if age > HEARTBEAT_MAX_AGE {
        return Err(format!(
            "{}: last heartbeat {:.1} s ago (more than {} s)",
            path.display(),
            age.as_secs_f64(),
            HEARTBEAT_MAX_AGE.as_secs()
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gate_opens_on_the_last_arrival_only() {
        // READY is process-global, so this test only checks the counting.
        let gate = ReadyGate::new(2, "test");
        assert_eq!(gate.remaining.load(Ordering::SeqCst), 2);
        gate.arrive();
        assert_eq!(gate.remaining.load(Ordering::SeqCst), 1);
        gate.arrive();
        assert_eq!(gate.remaining.load(Ordering::SeqCst), 0);
        gate.arrive();
        assert_eq!(gate.remaining.load(Ordering::SeqCst), 0, "no underflow");
    }
}
