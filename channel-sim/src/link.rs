//! Link faults as a pure state machine: loss, delay with jitter (hence reordering),
//! duplication and disconnection, all drawn from per-message keyed streams.
//!
//! Contract of [`Link`]:
//! - [`Link::push`] at time `now` decides the message's fate from its own keyed stream
//!   ([`crate::keyed`], purpose `Link`): four uniforms `u_loss, u_dup, u_jit1, u_jit2` drawn in
//!   that order whatever the outcome. The message is dropped if the link is disconnected at
//!   `now` (see below), else lost if `u_loss < loss`; otherwise it is due at
//!   `now + delay + jitter · u_jit1`, and if `u_dup < duplicate` a second copy is due at
//!   `now + delay + jitter · u_jit2`.
//! - [`Link::pop_ready`] at `now` returns every copy due at or before `now`, ordered by due
//!   time, ties by push order. A copy whose due time falls inside a disconnection window is
//!   dropped instead. With `jitter = 0` and nondecreasing push times the order is the push
//!   order; with jitter a later message may overtake an earlier one (reordering).
//! - Disconnected means: `now` inside a configured window `[start, end)`, or
//!   [`Link::set_connected`]`(false)` in force. Switching the link off drops everything in
//!   flight.
//! - Nothing depends on how often `pop_ready` is called or on what else was pushed: the fate
//!   of a message is a function of (config, seed, key, push time).

use fuzzylight_proto::Seconds;
use serde::{Deserialize, Serialize};

use crate::keyed::{DrawKey, Purpose, keyed_rng, unit};

/// A time interval `[start, end)` in seconds during which the link is down.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Window {
    /// First second of the outage.
    pub start: f64,
    /// First second after it.
    pub end: f64,
}

impl Window {
    /// True when `t` is inside `[start, end)`.
    pub fn contains(&self, t: f64) -> bool {
        self.start <= t && t < self.end
    }
}

/// Fault configuration of a link (all off by default).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LinkConfig {
    /// Probability that a message is lost, in [0, 1].
    pub loss: f64,
    /// Fixed delay, seconds ≥ 0.
    pub delay: f64,
    /// Extra delay uniform in `[0, jitter)`, seconds ≥ 0.
    pub jitter: f64,
    /// Probability that a delivered message is delivered twice, in [0, 1].
    pub duplicate: f64,
    /// Outages.
    pub disconnections: Vec<Window>,
    /// The run seed the draws are keyed by.
    pub seed: u64,
}

impl Default for LinkConfig {
    fn default() -> Self {
        Self {
            loss: 0.0,
            delay: 0.0,
            jitter: 0.0,
            duplicate: 0.0,
            disconnections: Vec::new(),
            seed: 0,
        }
    }
}

/// Why a [`LinkConfig`] or a call is unusable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LinkError {
    /// A probability outside [0, 1] (or NaN).
    #[error("link config: {what} = {value} is not a probability in [0, 1]")]
    BadProbability {
        /// Which field.
        what: &'static str,
        /// The value.
        value: f64,
    },
    /// A delay that is negative or not finite.
    #[error("link config: {what} = {value} s must be finite and >= 0")]
    BadDelay {
        /// Which field.
        what: &'static str,
        /// The value.
        value: f64,
    },
    /// A disconnection window with non-finite ends or `start > end`.
    #[error("link config: disconnection window #{index} [{start}, {end}) is not a finite interval")]
    BadWindow {
        /// Its position in the list.
        index: usize,
        /// Start given.
        start: f64,
        /// End given.
        end: f64,
    },
    /// A clock reading that is not finite.
    #[error("link: time {0} s is not finite")]
    BadTime(f64),
}

impl LinkConfig {
    /// Checks ranges.
    pub fn validate(&self) -> Result<(), LinkError> {
        for (what, value) in [("loss", self.loss), ("duplicate", self.duplicate)] {
            if !(0.0..=1.0).contains(&value) {
                return Err(LinkError::BadProbability { what, value });
            }
        }
        for (what, value) in [("delay", self.delay), ("jitter", self.jitter)] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(LinkError::BadDelay { what, value });
            }
        }
        for (index, w) in self.disconnections.iter().enumerate() {
            if !(w.start.is_finite() && w.end.is_finite() && w.start <= w.end) {
                return Err(LinkError::BadWindow {
                    index,
                    start: w.start,
                    end: w.end,
                });
            }
        }
        Ok(())
    }
}

/// What happened to a pushed message.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Fate {
    /// Dropped: the link was down at push time.
    Disconnected,
    /// Lost.
    Lost,
    /// In flight: due at the first time, and a duplicate at the second if any.
    Sent {
        /// When the copy is due.
        due: Seconds,
        /// When the duplicate is due.
        duplicate: Option<Seconds>,
    },
}

/// Counters of a link since it was made.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct LinkStats {
    /// Messages pushed.
    pub pushed: u64,
    /// Lost by the loss probability.
    pub lost: u64,
    /// Duplicates created.
    pub duplicated: u64,
    /// Copies dropped because the link was down (at push, at delivery, or when switched off).
    pub disconnected: u64,
    /// Copies delivered by `pop_ready`.
    pub delivered: u64,
}

#[derive(Debug, Clone)]
struct InFlight<T> {
    due: f64,
    order: u64,
    item: T,
}

/// A faulty link carrying payloads of type `T` (see the module docs for the contract).
#[derive(Debug, Clone)]
pub struct Link<T> {
    cfg: LinkConfig,
    connected: bool,
    in_flight: Vec<InFlight<T>>,
    next_order: u64,
    stats: LinkStats,
}

impl<T: Clone> Link<T> {
    /// A connected link with a validated config.
    pub fn new(cfg: LinkConfig) -> Result<Self, LinkError> {
        cfg.validate()?;
        Ok(Self {
            cfg,
            connected: true,
            in_flight: Vec::new(),
            next_order: 0,
            stats: LinkStats::default(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &LinkConfig {
        &self.cfg
    }

    /// Switches the link on or off. Off drops everything in flight and every push until it
    /// is switched on again.
    pub fn set_connected(&mut self, connected: bool) {
        if !connected {
            self.stats.disconnected += self.in_flight.len() as u64;
            self.in_flight.clear();
        }
        self.connected = connected;
    }

    /// True when the link carries messages at time `t` (switched on and outside every window).
    pub fn is_up(&self, t: Seconds) -> bool {
        self.connected && !self.in_window(t.0)
    }

    fn in_window(&self, t: f64) -> bool {
        self.cfg.disconnections.iter().any(|w| w.contains(t))
    }

    /// Sends `item`, keyed by `key`, at time `now`.
    pub fn push(&mut self, now: Seconds, key: DrawKey, item: T) -> Result<Fate, LinkError> {
        if !now.0.is_finite() {
            return Err(LinkError::BadTime(now.0));
        }
        self.stats.pushed += 1;
        let mut rng = keyed_rng(self.cfg.seed, key, Purpose::Link);
        let (u_loss, u_dup, u_jit1, u_jit2) = (
            unit(&mut rng),
            unit(&mut rng),
            unit(&mut rng),
            unit(&mut rng),
        );
        if !self.is_up(now) {
            self.stats.disconnected += 1;
            return Ok(Fate::Disconnected);
        }
        if u_loss < self.cfg.loss {
            self.stats.lost += 1;
            return Ok(Fate::Lost);
        }
        let due = now.0 + self.cfg.delay + self.cfg.jitter * u_jit1;
        let duplicate = (u_dup < self.cfg.duplicate)
            .then_some(now.0 + self.cfg.delay + self.cfg.jitter * u_jit2);
        if let Some(d) = duplicate {
            self.stats.duplicated += 1;
            self.enqueue(d, item.clone());
        }
        self.enqueue(due, item);
        Ok(Fate::Sent {
            due: Seconds(due),
            duplicate: duplicate.map(Seconds),
        })
    }

    fn enqueue(&mut self, due: f64, item: T) {
        self.in_flight.push(InFlight {
            due,
            order: self.next_order,
            item,
        });
        self.next_order += 1;
    }

    /// Everything due at or before `now`, by due time then push order; copies due inside a
    /// disconnection window are dropped. A non-finite `now` delivers nothing.
    pub fn pop_ready(&mut self, now: Seconds) -> Vec<T> {
        if !now.0.is_finite() {
            return Vec::new();
        }
        let (mut ready, waiting): (Vec<_>, Vec<_>) = std::mem::take(&mut self.in_flight)
            .into_iter()
            .partition(|f| f.due <= now.0);
        self.in_flight = waiting;
        ready.sort_by(|a, b| a.due.total_cmp(&b.due).then(a.order.cmp(&b.order)));
        let mut out = Vec::with_capacity(ready.len());
        for f in ready {
            if self.in_window(f.due) {
                self.stats.disconnected += 1;
            } else {
                out.push(f.item);
            }
        }
        self.stats.delivered += out.len() as u64;
        out
    }

    /// The earliest due time in flight, for a timer-driven runtime.
    pub fn next_due(&self) -> Option<Seconds> {
        self.in_flight
            .iter()
            .map(|f| f.due)
            .min_by(f64::total_cmp)
            .map(Seconds)
    }

    /// Copies in flight.
    pub fn in_flight(&self) -> usize {
        self.in_flight.len()
    }

    /// Counters since creation.
    pub fn stats(&self) -> LinkStats {
        self.stats
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use fuzzylight_proto::IntersectionId;
    use fuzzylight_proto::StreamKind;
    use proptest::prelude::*;

    fn key(seq: u64) -> DrawKey {
        DrawKey {
            intersection: IntersectionId(1),
            stream: StreamKind::Measurement,
            seq,
        }
    }

    fn link(cfg: LinkConfig) -> Link<u64> {
        Link::new(cfg).unwrap()
    }

    /// Pushes seq 0..count at 1 s intervals, pops every 0.25 s until all is out.
    fn run(l: &mut Link<u64>, count: u64) -> Vec<(f64, u64)> {
        let mut out = Vec::new();
        let mut t = 0.0;
        let end = count as f64 + l.config().delay + l.config().jitter + 2.0;
        while t <= end {
            if t.fract() == 0.0 && (t as u64) < count {
                l.push(Seconds(t), key(t as u64), t as u64).unwrap();
            }
            out.extend(l.pop_ready(Seconds(t)).into_iter().map(|v| (t, v)));
            t += 0.25;
        }
        out
    }

    #[test]
    fn default_link_is_identity() {
        let mut l = link(LinkConfig::default());
        let out = run(&mut l, 100);
        assert_eq!(
            out.iter().map(|p| p.1).collect::<Vec<_>>(),
            (0..100).collect::<Vec<_>>()
        );
        assert!(out.iter().all(|&(t, v)| t == v as f64));
        assert_eq!(
            l.stats(),
            LinkStats {
                pushed: 100,
                delivered: 100,
                ..LinkStats::default()
            }
        );
    }

    #[test]
    fn bad_configs_are_typed_errors() {
        let e = Link::<u8>::new(LinkConfig {
            loss: 1.5,
            ..LinkConfig::default()
        })
        .unwrap_err();
        assert_eq!(
            e,
            LinkError::BadProbability {
                what: "loss",
                value: 1.5
            }
        );
        let e = Link::<u8>::new(LinkConfig {
            duplicate: f64::NAN,
            ..LinkConfig::default()
        })
        .unwrap_err();
        assert!(matches!(
            e,
            LinkError::BadProbability {
                what: "duplicate",
                ..
            }
        ));
        let e = Link::<u8>::new(LinkConfig {
            jitter: -1.0,
            ..LinkConfig::default()
        })
        .unwrap_err();
        assert_eq!(
            e,
            LinkError::BadDelay {
                what: "jitter",
                value: -1.0
            }
        );
        let e = Link::<u8>::new(LinkConfig {
            disconnections: vec![
                Window {
                    start: 0.0,
                    end: 1.0,
                },
                Window {
                    start: 5.0,
                    end: 4.0,
                },
            ],
            ..LinkConfig::default()
        })
        .unwrap_err();
        assert!(matches!(e, LinkError::BadWindow { index: 1, .. }));
        let mut l = link(LinkConfig::default());
        assert!(
            matches!(l.push(Seconds(f64::NAN), key(0), 0), Err(LinkError::BadTime(t)) if t.is_nan())
        );
        assert_eq!(l.stats().pushed, 0);
        assert!(l.pop_ready(Seconds(f64::INFINITY)).is_empty());
    }

    #[test]
    fn fixed_delay_shifts_delivery() {
        let mut l = link(LinkConfig {
            delay: 1.5,
            ..LinkConfig::default()
        });
        assert_eq!(
            l.push(Seconds(10.0), key(0), 7).unwrap(),
            Fate::Sent {
                due: Seconds(11.5),
                duplicate: None
            }
        );
        assert_eq!(l.next_due(), Some(Seconds(11.5)));
        assert!(l.pop_ready(Seconds(11.49)).is_empty());
        assert_eq!(l.pop_ready(Seconds(11.5)), vec![7]);
        assert_eq!(l.in_flight(), 0);
        assert_eq!(l.next_due(), None);
    }

    #[test]
    fn loss_rate_matches_probability() {
        for p in [0.05, 0.3, 0.9] {
            let mut l = link(LinkConfig {
                loss: p,
                seed: 11,
                ..LinkConfig::default()
            });
            let n = 20_000u64;
            for s in 0..n {
                l.push(Seconds(0.0), key(s), s).unwrap();
            }
            let delivered = l.pop_ready(Seconds(0.0)).len() as f64;
            let rate = 1.0 - delivered / n as f64;
            let tol = 4.0 * (p * (1.0 - p) / n as f64).sqrt();
            assert!((rate - p).abs() < tol, "p={p} rate={rate}");
            assert_eq!(l.stats().lost as f64, n as f64 - delivered);
        }
        let mut all = link(LinkConfig {
            loss: 1.0,
            ..LinkConfig::default()
        });
        assert_eq!(all.push(Seconds(0.0), key(0), 0).unwrap(), Fate::Lost);
    }

    #[test]
    fn duplication_rate_and_copies() {
        let mut l = link(LinkConfig {
            duplicate: 0.25,
            jitter: 0.5,
            seed: 5,
            ..LinkConfig::default()
        });
        let n = 8000u64;
        for s in 0..n {
            l.push(Seconds(s as f64), key(s), s).unwrap();
        }
        let out = l.pop_ready(Seconds(1e9));
        let dups = out.len() as u64 - n;
        assert_eq!(dups, l.stats().duplicated);
        let rate = dups as f64 / n as f64;
        assert!((rate - 0.25).abs() < 0.02, "dup rate {rate}");
    }

    #[test]
    fn jitter_reorders_sometimes() {
        let mut l = link(LinkConfig {
            delay: 0.1,
            jitter: 3.0,
            seed: 2,
            ..LinkConfig::default()
        });
        let out: Vec<u64> = run(&mut l, 200).into_iter().map(|p| p.1).collect();
        let mut sorted = out.clone();
        sorted.sort();
        assert_eq!(sorted, (0..200).collect::<Vec<_>>());
        let inversions = out.windows(2).filter(|w| w[0] > w[1]).count();
        assert!(
            inversions > 10,
            "expected reordering, got {inversions} inversions"
        );
    }

    #[test]
    fn disconnection_windows_drop_at_push_and_at_delivery() {
        let cfg = LinkConfig {
            delay: 2.0,
            disconnections: vec![Window {
                start: 10.0,
                end: 20.0,
            }],
            ..LinkConfig::default()
        };
        let mut l = link(cfg);
        let out: Vec<u64> = run(&mut l, 30).into_iter().map(|p| p.1).collect();
        // Pushed 10..20 dropped at push; pushed 8, 9 are due at 10, 11: dropped at delivery.
        let want: Vec<u64> = (0..8).chain(20..30).collect();
        assert_eq!(out, want);
        assert_eq!(l.stats().disconnected, 12);
        assert!(!l.is_up(Seconds(10.0)) && l.is_up(Seconds(20.0)) && l.is_up(Seconds(9.99)));
    }

    #[test]
    fn switching_off_drops_in_flight_and_pushes() {
        let mut l = link(LinkConfig {
            delay: 5.0,
            ..LinkConfig::default()
        });
        l.push(Seconds(0.0), key(0), 0).unwrap();
        l.set_connected(false);
        assert_eq!(l.in_flight(), 0);
        assert_eq!(l.push(Seconds(1.0), key(1), 1).unwrap(), Fate::Disconnected);
        l.set_connected(true);
        l.push(Seconds(2.0), key(2), 2).unwrap();
        assert_eq!(l.pop_ready(Seconds(100.0)), vec![2]);
        assert_eq!(l.stats().disconnected, 2);
    }

    proptest! {
        /// The fate of a message depends only on its key and push time, not on other traffic.
        #[test]
        fn fate_is_keyed(seed in any::<u64>(), seq in any::<u64>(), others in prop::collection::vec(any::<u64>(), 0..20)) {
            let cfg = LinkConfig { loss: 0.3, delay: 0.5, jitter: 2.0, duplicate: 0.3, seed, ..LinkConfig::default() };
            let mut a = link(cfg.clone());
            let fa = a.push(Seconds(3.0), key(seq), 0).unwrap();
            let mut b = link(cfg);
            for o in others {
                b.push(Seconds(1.0), key(o), 1).unwrap();
            }
            let fb = b.push(Seconds(3.0), key(seq), 0).unwrap();
            prop_assert_eq!(fa, fb);
        }

        /// Without duplication every message arrives at most once; with it at most twice, and
        /// only duplicated ones twice. Nothing arrives that was not sent.
        #[test]
        fn at_most_once_unless_duplicated(
            seed in any::<u64>(), loss in 0.0f64..1.0, dup in prop_oneof![Just(0.0), 0.0f64..1.0],
            jitter in 0.0f64..5.0, n in 1u64..200,
        ) {
            let mut l = link(LinkConfig { loss, duplicate: dup, jitter, delay: 0.3, seed, ..LinkConfig::default() });
            let mut duplicated = std::collections::HashSet::new();
            for s in 0..n {
                if let Fate::Sent { duplicate: Some(_), .. } = l.push(Seconds(s as f64 * 0.5), key(s), s).unwrap() {
                    duplicated.insert(s);
                }
            }
            let out = l.pop_ready(Seconds(1e6));
            let mut count = std::collections::HashMap::new();
            for v in &out {
                *count.entry(*v).or_insert(0u32) += 1;
            }
            for (v, c) in count {
                prop_assert!(v < n);
                prop_assert!(c == 1 || (c == 2 && duplicated.contains(&v)), "{} arrived {} times", v, c);
            }
            if dup == 0.0 {
                prop_assert!(duplicated.is_empty());
            }
            let st = l.stats();
            prop_assert_eq!(st.delivered, out.len() as u64);
            prop_assert_eq!(st.pushed - st.lost + st.duplicated, st.delivered);
        }

        /// Order is preserved when there is no jitter, whatever the fixed delay, loss,
        /// duplication and pop cadence.
        #[test]
        fn order_preserved_without_jitter(
            seed in any::<u64>(), loss in 0.0f64..0.5, dup in 0.0f64..0.5, delay in 0.0f64..10.0,
            gaps in prop::collection::vec(0.0f64..2.0, 1..100), pop_every in 1usize..5,
        ) {
            let mut l = link(LinkConfig { loss, duplicate: dup, delay, seed, ..LinkConfig::default() });
            let mut t = 0.0;
            let mut out = Vec::new();
            for (s, g) in gaps.iter().enumerate() {
                t += g;
                l.push(Seconds(t), key(s as u64), s as u64).unwrap();
                if s % pop_every == 0 {
                    out.extend(l.pop_ready(Seconds(t)));
                }
            }
            out.extend(l.pop_ready(Seconds(t + delay + 1.0)));
            prop_assert!(out.windows(2).all(|w| w[0] <= w[1]), "{:?}", out);
        }
    }
}
