//! Fixed-size latency histogram: constant memory however long the daemon runs (a resident-memory goal),
//! no allocation per sample, percentiles within 1/64 (~1.6 %) relative error. Values below 64 are exact;
//! above, each power of two is split into 64 equal buckets, and a percentile reports the bucket's
//! midpoint (clamped to the exact minimum and maximum seen).

use serde::Serialize;

/// Sub-buckets per power of two (precision 1/64).
const SUB_BITS: u32 = 6;
const SUB: usize = 1 << SUB_BITS;
/// Buckets for the full u64 range: exact values 0..64, then 64 per exponent 6..=63.
const BUCKETS: usize = SUB + (64 - SUB_BITS as usize) * SUB;

/// A histogram of u64 samples (nanoseconds, by convention of its users).
#[derive(Clone)]
pub struct Histogram {
    counts: Box<[u64; BUCKETS]>,
    count: u64,
    min: u64,
    max: u64,
    sum: u128,
}

impl Default for Histogram {
    fn default() -> Self {
        Histogram {
            counts: Box::new([0; BUCKETS]),
            count: 0,
            min: u64::MAX,
            max: 0,
            sum: 0,
        }
    }
}

/// Percentile summary in microseconds, as the CLIs print it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LatencySummary {
    /// Number of samples recorded.
    pub count: u64,
    /// Median [µs], within the histogram's 1/64 relative error.
    pub p50: f64,
    /// 90th percentile [µs], within the histogram's 1/64 relative error.
    pub p90: f64,
    /// 99th percentile [µs], within the histogram's 1/64 relative error.
    pub p99: f64,
    /// Largest sample [µs], exact.
    pub max: f64,
    /// Arithmetic mean [µs] (of whole nanoseconds); 0 without samples.
    pub mean: f64,
}

fn bucket_of(v: u64) -> usize {
    if v < SUB as u64 {
        return v as usize;
    }
    let exp = 63 - v.leading_zeros();
    let sub = ((v >> (exp - SUB_BITS)) as usize) & (SUB - 1);
    SUB + (exp - SUB_BITS) as usize * SUB + sub
}

/// The [low, high) range of values that fall into bucket `b`.
fn bucket_range(b: usize) -> (u64, u64) {
    if b < SUB {
        return (b as u64, b as u64 + 1);
    }
    let exp = (b - SUB) / SUB + SUB_BITS as usize;
    let sub = ((b - SUB) % SUB) as u64;
    let width = 1u64 << (exp - SUB_BITS as usize);
    let low = (1u64 << exp) + sub * width;
    (low, low.saturating_add(width))
}

impl Histogram {
    /// Records one sample.
    pub fn record(&mut self, v: u64) {
        self.counts[bucket_of(v)] += 1;
        self.count += 1;
        self.min = self.min.min(v);
        self.max = self.max.max(v);
        self.sum += v as u128;
    }

    /// Number of samples recorded.
    pub fn count(&self) -> u64 {
        self.count
    }

    /// Largest sample, or 0 when empty.
    pub fn max(&self) -> u64 {
        self.max
    }

    /// The value at quantile `q` in [0, 1] (nearest-rank), or 0 when empty. Exact below 64; otherwise the
    /// midpoint of the bucket holding the rank, clamped to [min, max]; the top rank is the exact maximum.
    pub fn quantile(&self, q: f64) -> u64 {
        if self.count == 0 {
            return 0;
        }
        let rank = ((q.clamp(0.0, 1.0) * self.count as f64).ceil() as u64).max(1);
        if rank >= self.count {
            return self.max;
        }
        let mut seen = 0;
        for (b, &c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= rank {
                let (low, high) = bucket_range(b);
                let mid = if high - low == 1 {
                    low
                } else {
                    low + (high - low) / 2
                };
                return mid.clamp(self.min, self.max);
            }
        }
        self.max
    }

    /// Percentiles converted from nanoseconds to microseconds.
    pub fn summary_us(&self) -> LatencySummary {
        let us = |ns: u64| ns as f64 / 1000.0;
        let mean = if self.count == 0 {
            0.0
        } else {
            (self.sum / self.count as u128) as f64 / 1000.0
        };
        LatencySummary {
            count: self.count,
            p50: us(self.quantile(0.50)),
            p90: us(self.quantile(0.90)),
            p99: us(self.quantile(0.99)),
            max: us(self.max),
            mean,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_histogram_reports_zero() {
        let h = Histogram::default();
        assert_eq!((h.count(), h.quantile(0.5), h.max()), (0, 0, 0));
        assert_eq!(h.summary_us().mean, 0.0);
    }

    #[test]
    fn one_sample_is_every_quantile() {
        let mut h = Histogram::default();
        h.record(123_456);
        for q in [0.0, 0.5, 0.99, 1.0] {
            assert_eq!(h.quantile(q), 123_456);
        }
    }

    #[test]
    fn small_values_are_exact() {
        let mut h = Histogram::default();
        for v in 0..64 {
            h.record(v);
        }
        assert_eq!(h.quantile(0.5), 31);
        assert_eq!(h.quantile(1.0), 63);
    }

    #[test]
    fn extreme_values_do_not_overflow() {
        let mut h = Histogram::default();
        h.record(u64::MAX);
        h.record(0);
        assert_eq!(h.quantile(1.0), u64::MAX);
        assert_eq!(h.quantile(0.5), 0);
    }

    #[test]
    fn buckets_cover_the_range_contiguously() {
        for b in 1..BUCKETS - 1 {
            assert_eq!(
                bucket_range(b - 1).1,
                bucket_range(b).0,
                "gap before bucket {b}"
            );
        }
        for v in [64u64, 65, 127, 128, 1_000_000, 1 << 40, u64::MAX] {
            let (low, high) = bucket_range(bucket_of(v));
            assert!(
                low <= v && (v < high || high == u64::MAX),
                "{v} not in [{low}, {high})"
            );
        }
    }

    #[test]
    fn percentiles_are_within_relative_precision() {
        let mut h = Histogram::default();
        for v in 1..=10_000u64 {
            h.record(v * 1000);
        }
        for (q, exact) in [(0.5, 5_000_000.0), (0.9, 9_000_000.0), (0.99, 9_900_000.0)] {
            let got = h.quantile(q) as f64;
            assert!(
                (got - exact).abs() / exact < 1.0 / 64.0,
                "q{q}: {got} vs {exact}"
            );
        }
        assert_eq!(h.max(), 10_000_000);
    }
}
