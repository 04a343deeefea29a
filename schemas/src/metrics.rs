//! Fixed-size latency histogram: log-spaced buckets from 1 µs to ~100 s, no allocation. Here,
//! beside the status messages it fills, so pure crates (the link's receiver) use it without IPC.

/// Buckets grow by 2^(1/8) (~9 %), so a percentile is read to within about 9 %.
const BUCKETS: usize = 8 * 27;
const FIRST_NS: f64 = 1000.0;

/// Latency histogram.
#[derive(Clone)]
pub struct LatencyHistogram {
    counts: [u64; BUCKETS],
    total: u64,
    max_ns: u64,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self { counts: [0; BUCKETS], total: 0, max_ns: 0 }
    }
}

impl LatencyHistogram {
    fn bucket(ns: u64) -> usize {
        if (ns as f64) < FIRST_NS {
            return 0;
        }
        (((ns as f64 / FIRST_NS).log2() * 8.0) as usize + 1).min(BUCKETS - 1)
    }

    fn upper_ns(bucket: usize) -> u64 {
        (FIRST_NS * 2f64.powf(bucket as f64 / 8.0)) as u64
    }

    /// Records one latency.
    pub fn record(&mut self, ns: u64) {
        self.counts[Self::bucket(ns)] += 1;
        self.total += 1;
        self.max_ns = self.max_ns.max(ns);
    }

    /// Samples recorded.
    pub fn count(&self) -> u64 {
        self.total
    }

    /// Largest latency recorded (ns).
    pub fn max_ns(&self) -> u64 {
        self.max_ns
    }

    /// Upper bound of the bucket holding percentile `p` (0–100), in ns; 0 when empty.
    pub fn percentile_ns(&self, p: f64) -> u64 {
        if self.total == 0 {
            return 0;
        }
        let rank = ((p / 100.0) * self.total as f64).ceil().max(1.0) as u64;
        let mut seen = 0;
        for (i, &c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= rank {
                return Self::upper_ns(i).min(self.max_ns);
            }
        }
        self.max_ns
    }

    /// Forgets everything.
    pub fn clear(&mut self) {
        *self = Self::default();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_within_a_bucket() {
        let mut h = LatencyHistogram::default();
        for i in 1..=1000u64 {
            h.record(i * 1000); // 1 µs … 1 ms
        }
        let p50 = h.percentile_ns(50.0) as f64;
        assert!((p50 / 500_000.0 - 1.0).abs() < 0.1, "{p50}");
        let p99 = h.percentile_ns(99.0) as f64;
        assert!((p99 / 990_000.0 - 1.0).abs() < 0.1, "{p99}");
        assert_eq!(h.max_ns(), 1_000_000);
        assert_eq!(h.percentile_ns(100.0), 1_000_000);
        assert_eq!(LatencyHistogram::default().percentile_ns(50.0), 0);
    }
}
