//! Rate-limited warnings: bad input from the network is counted every time and logged at most
//! once per interval, with the number of occurrences not logged since.

use std::time::{Duration, Instant};

/// A counter that says when it is time to log again.
#[derive(Debug, Clone)]
pub struct RateLimited {
    interval: Duration,
    last: Option<Instant>,
    total: u64,
    since_log: u64,
}

impl RateLimited {
    /// At most one log line per `interval`.
    pub fn new(interval: Duration) -> Self {
        Self {
            interval,
            last: None,
            total: 0,
            since_log: 0,
        }
    }

    /// Counts one occurrence; `Some(n)` when the caller should log now, `n` being the
    /// occurrences since the previous log line (this one included).
    pub fn hit(&mut self) -> Option<u64> {
        self.total += 1;
        self.since_log += 1;
        let now = Instant::now();
        match self.last {
            Some(t) if now.duration_since(t) < self.interval => None,
            _ => {
                self.last = Some(now);
                let n = self.since_log;
                self.since_log = 0;
                Some(n)
            }
        }
    }

    /// Occurrences counted so far.
    pub fn total(&self) -> u64 {
        self.total
    }
}

impl Default for RateLimited {
    fn default() -> Self {
        Self::new(Duration::from_secs(5))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn logs_first_then_holds_back_but_counts_everything() {
        let mut r = RateLimited::new(Duration::from_secs(3600));
        assert_eq!(r.hit(), Some(1));
        assert_eq!(r.hit(), None);
        assert_eq!(r.hit(), None);
        assert_eq!(r.total(), 3);
        let mut r = RateLimited::new(Duration::ZERO);
        assert_eq!(r.hit(), Some(1));
        assert_eq!(r.hit(), Some(1));
    }
}
