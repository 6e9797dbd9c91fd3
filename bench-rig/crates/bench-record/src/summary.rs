//! What every run summary shares: the monitor-path latency from its HDR histogram.

use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};

/// Monitor-path latency t_pub(verdict k) − t_pub(plant k), µs.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Latency {
    pub samples: u64,
    pub p50_us: f64,
    pub p99_us: f64,
    pub p999_us: f64,
    pub max_us: f64,
}

/// The percentiles of a histogram of ns.
pub fn latency_of(hist: &Histogram<u64>) -> Latency {
    let us = |q: f64| hist.value_at_quantile(q) as f64 / 1000.0;
    Latency {
        samples: hist.len(),
        p50_us: us(0.5),
        p99_us: us(0.99),
        p999_us: us(0.999),
        max_us: hist.max() as f64 / 1000.0,
    }
}
