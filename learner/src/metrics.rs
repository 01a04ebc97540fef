//! Latency histograms (hdrhistogram) and their percentile summaries.

use hdrhistogram::Histogram;
use std::time::Duration;

/// Percentiles of one latency, in microseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Percentiles {
    /// Samples recorded.
    pub count: u64,
    /// Median.
    pub p50: f64,
    /// 90th percentile.
    pub p90: f64,
    /// 99th percentile.
    pub p99: f64,
    /// 99.9th percentile.
    pub p999: f64,
    /// Largest sample.
    pub max: f64,
    /// Sum of all samples, in the same unit (exact, not from the histogram).
    pub sum: f64,
}

/// A latency histogram in nanoseconds (1 ns to 1 hour, 3 significant digits).
#[derive(Debug, Clone)]
pub struct Latency {
    hist: Histogram<u64>,
    sum: u64,
}

impl Default for Latency {
    fn default() -> Self {
        Self::new()
    }
}

impl Latency {
    /// An empty histogram.
    pub fn new() -> Self {
        Self {
            hist: Histogram::new_with_bounds(1, 3_600_000_000_000, 3)
                .expect("static histogram bounds are valid"),
            sum: 0,
        }
    }

    /// Records one duration (clamped into the histogram's range).
    #[inline]
    pub fn record(&mut self, d: Duration) {
        self.record_nanos(d.as_nanos().min(u128::from(u64::MAX)) as u64);
    }

    /// Records one value in nanoseconds.
    #[inline]
    pub fn record_nanos(&mut self, nanos: u64) {
        self.hist.saturating_record(nanos.max(1));
        self.sum = self.sum.saturating_add(nanos);
    }

    /// The percentiles, in microseconds.
    pub fn percentiles(&self) -> Percentiles {
        scaled(&self.hist, self.sum, 1e3)
    }
}

/// A histogram of plain counts (e.g. policy lag in versions), 3 significant digits.
#[derive(Debug, Clone)]
pub struct Counts {
    hist: Histogram<u64>,
    sum: u64,
}

impl Default for Counts {
    fn default() -> Self {
        Self::new()
    }
}

impl Counts {
    /// An empty histogram of values 0..=2^40.
    pub fn new() -> Self {
        Self {
            hist: Histogram::new_with_bounds(1, 1 << 40, 3)
                .expect("static histogram bounds are valid"),
            sum: 0,
        }
    }

    /// Records one value.
    #[inline]
    pub fn record(&mut self, v: u64) {
        self.hist.saturating_record(v);
        self.sum = self.sum.saturating_add(v);
    }

    /// The percentiles, in the recorded unit.
    pub fn percentiles(&self) -> Percentiles {
        scaled(&self.hist, self.sum, 1.0)
    }
}

fn scaled(hist: &Histogram<u64>, sum: u64, div: f64) -> Percentiles {
    let at = |q: f64| hist.value_at_quantile(q) as f64 / div;
    Percentiles {
        count: hist.len(),
        p50: at(0.5),
        p90: at(0.9),
        p99: at(0.99),
        p999: at(0.999),
        max: hist.max() as f64 / div,
        sum: sum as f64 / div,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_in_microseconds() {
        let mut l = Latency::new();
        for us in 1..=1000u64 {
            l.record(Duration::from_micros(us));
        }
        let p = l.percentiles();
        assert_eq!(p.count, 1000);
        assert!((p.p50 - 500.0).abs() < 1.0, "{p:?}");
        assert!((p.p99 - 990.0).abs() < 2.0, "{p:?}");
        assert!((p.max - 1000.0).abs() < 1.0, "{p:?}");
        assert!((p.sum - 500_500.0).abs() < 1e-6, "{p:?}");
    }
}
