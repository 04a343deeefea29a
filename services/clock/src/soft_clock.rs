//! Clocks defined in software over the host's `CLOCK_REALTIME`, so that tests and
//! `swarm clock-eval` know the truth exactly: a vehicle clock with an injected offset and drift,
//! or a master that steps.

pub use swarm_schemas::host_now_ns;

/// `reading(h) = h + offset + drift·(h − epoch) [+ step once h ≥ step_at]` for host time `h`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SoftClock {
    /// Offset from the host clock at `epoch_host_ns` (ns).
    pub offset_ns: i64,
    /// Frequency error (parts per billion): the clock gains `drift_ppb` ns per host second.
    pub drift_ppb: f64,
    /// Host instant the drift is measured from (ns).
    pub epoch_host_ns: i64,
    /// A step of `.1` ns taken at host instant `.0`.
    pub step: Option<(i64, i64)>,
}

impl SoftClock {
    /// The host clock itself.
    pub const HOST: Self = Self { offset_ns: 0, drift_ppb: 0.0, epoch_host_ns: 0, step: None };

    /// A clock `offset_ns` off the host now, drifting by `drift_ppm`.
    pub fn with_error(offset_ns: i64, drift_ppm: f64) -> Self {
        Self { offset_ns, drift_ppb: drift_ppm * 1e3, epoch_host_ns: host_now_ns(), step: None }
    }

    /// True when it reads exactly the host clock.
    pub fn is_host(&self) -> bool {
        self.offset_ns == 0 && self.drift_ppb == 0.0 && self.step.is_none()
    }

    /// The reading at host instant `host_ns`.
    pub fn at(&self, host_ns: i64) -> i64 {
        let drift = (self.drift_ppb * 1e-9 * (host_ns - self.epoch_host_ns) as f64) as i64;
        let step = self.step.filter(|(at, _)| host_ns >= *at).map_or(0, |(_, s)| s);
        host_ns + self.offset_ns + drift + step
    }

    /// The reading now.
    pub fn now(&self) -> i64 {
        self.at(host_now_ns())
    }

    /// The host instant at which this clock reads `reading` (ignores a step within the last
    /// offset of the step instant, which only tests use).
    pub fn host_at(&self, reading: i64) -> i64 {
        let mut h = reading - self.offset_ns;
        for _ in 0..3 {
            h -= self.at(h) - reading; // fixed point: converges in one or two rounds at ppm drifts
        }
        h
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offset_drift_step_and_inverse() {
        let c =
            SoftClock { offset_ns: 250_000_000, drift_ppb: 20_000.0, epoch_host_ns: 0, step: Some((5_000_000_000, 100_000_000)) };
        assert_eq!(c.at(0), 250_000_000);
        assert_eq!(c.at(1_000_000_000), 1_250_020_000);
        assert_eq!(c.at(6_000_000_000), 6_000_000_000 + 250_000_000 + 120_000 + 100_000_000);
        for h in [0, 1_000_000_000, 4_000_000_000, 7_000_000_000] {
            assert_eq!(c.host_at(c.at(h)), h);
        }
        assert!(SoftClock::HOST.is_host() && SoftClock::HOST.at(42) == 42);
    }
}
