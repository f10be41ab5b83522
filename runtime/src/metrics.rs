//! The process's metrics: one registry (`prometheus-client`) that the node registers its
//! families in once, served in the Prometheus text format (0.0.4) by [`crate::http`] on
//! `/metrics`.
//!
//! Every family of a per-intersection node is labelled `intersection` (the index) and, where
//! it helps, a second label (`reason`, `mode`, `stream`). Names start `fuzzylight_<node>_`;
//! the operator's guide (deploy/systemd/README.md, "Metrics and health") lists them.

use std::sync::{Mutex, OnceLock};

use prometheus_client::encoding::prometheus_text;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::{Histogram, exponential_buckets};
use prometheus_client::registry::{Metric, Registry};

/// A family's labels: `(name, value)` pairs.
pub type Labels = Vec<(&'static str, String)>;
/// Counters by labels.
pub type Counters = Family<Labels, Counter>;
/// Gauges by labels (integers).
pub type Gauges = Family<Labels, Gauge>;
/// Gauges by labels (floats).
pub type FloatGauges = Family<Labels, Gauge<f64, std::sync::atomic::AtomicU64>>;
/// Histograms by labels.
pub type Histograms = Family<Labels, Histogram, fn() -> Histogram>;

fn registry() -> &'static Mutex<Registry> {
    static REGISTRY: OnceLock<Mutex<Registry>> = OnceLock::new();
    REGISTRY.get_or_init(|| Mutex::new(Registry::default()))
}

/// Registers `metric` under `name` (the encoder adds `_total` to a counter's name).
pub fn register<M: Metric + Clone>(name: &str, help: &str, metric: M) -> M {
    registry()
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
        .register(name, help, metric.clone());
    metric
}

/// A counter family.
pub fn counters(name: &str, help: &str) -> Counters {
    register(name, help, Counters::default())
}

/// An integer gauge family.
pub fn gauges(name: &str, help: &str) -> Gauges {
    register(name, help, Gauges::default())
}

/// A float gauge family.
pub fn float_gauges(name: &str, help: &str) -> FloatGauges {
    register(name, help, FloatGauges::default())
}

fn latency_buckets() -> Histogram {
    // 50 µs … 1.6 s.
    Histogram::new(exponential_buckets(5e-5, 2.0, 16))
}

/// A latency histogram family, seconds, buckets from 50 µs to 1.6 s.
pub fn latencies(name: &str, help: &str) -> Histograms {
    register(
        name,
        help,
        Histograms::new_with_constructor(latency_buckets as fn() -> Histogram),
    )
}

/// The labels of intersection `i`.
pub fn of(i: u32) -> Labels {
    vec![("intersection", i.to_string())]
}

/// The labels of intersection `i` with one more.
pub fn of_with(i: u32, name: &'static str, value: impl Into<String>) -> Labels {
    vec![("intersection", i.to_string()), (name, value.into())]
}

/// Raises a counter to `total` (a node's own monotone count): adds what is new since the last
/// call. A `total` below the counter (a restart of the count) adds nothing.
pub fn raise_to(counter: &Counter, total: u64) {
    let now = counter.get();
    if total > now {
        counter.inc_by(total - now);
    }
}

/// The `Content-Type` of [`encode`]'s text.
pub const CONTENT_TYPE: &str = prometheus_text::CONTENT_TYPE;

/// The registry in the Prometheus text format.
pub fn encode() -> String {
    let mut out = String::new();
    let registry = registry()
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner());
    if let Err(e) = prometheus_text::encode(&mut out, &registry) {
        tracing::warn!("encoding the metrics: {e}");
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counters_raise_to_a_total_and_encode_with_labels() {
        let c = counters("fuzzylight_test_things", "Things seen.");
        raise_to(&c.get_or_create(&of(3)), 5);
        raise_to(&c.get_or_create(&of(3)), 7);
        raise_to(&c.get_or_create(&of(3)), 6);
        let text = encode();
        assert!(
            text.contains("fuzzylight_test_things_total{intersection=\"3\"} 7"),
            "{text}"
        );
        assert!(
            text.contains("# TYPE fuzzylight_test_things_total counter"),
            "{text}"
        );
    }
}
