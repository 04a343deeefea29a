//! The merge gate (seed §2.1, §3.4): foreign data is fused with an ego scan only when both share
//! the time base closely enough. A foreign scan is merged when
//! `|t_foreign − t_ego| + bound_foreign + bound_ego ≤ tolerance` (10 ms by default): the worst case
//! of the two stamps' true difference. Everything else is rejected and counted by reason — never
//! merged silently.

use swarm_schemas::FleetStamp;

/// Why a foreign scan was not merged.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rejection {
    /// Older than the ego scan by more than the tolerance allows.
    TooOld,
    /// Newer than the ego scan by more than the tolerance allows.
    FromTheFuture,
    /// One of the two clocks is not synchronised.
    ClockNotSynchronised,
    /// From a vehicle that is not a known peer.
    UnknownVehicle,
}

/// Rejection counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct GateCounts {
    /// Merged.
    pub merged: u64,
    /// Rejected: too old.
    pub too_old: u64,
    /// Rejected: from the future.
    pub from_the_future: u64,
    /// Rejected: clock not synchronised.
    pub clock_not_synchronised: u64,
    /// Rejected: unknown vehicle.
    pub unknown_vehicle: u64,
}

impl GateCounts {
    /// Counts one decision.
    pub fn count(&mut self, decision: Result<(), Rejection>) {
        match decision {
            Ok(()) => self.merged += 1,
            Err(Rejection::TooOld) => self.too_old += 1,
            Err(Rejection::FromTheFuture) => self.from_the_future += 1,
            Err(Rejection::ClockNotSynchronised) => self.clock_not_synchronised += 1,
            Err(Rejection::UnknownVehicle) => self.unknown_vehicle += 1,
        }
    }

    /// All rejections.
    pub fn rejected(&self) -> u64 {
        self.too_old + self.from_the_future + self.clock_not_synchronised + self.unknown_vehicle
    }

    /// As the stage-specific counters of a [`StageStatus`](swarm_schemas::StageStatus).
    pub fn to_counters(&self) -> [u64; 5] {
        [self.merged, self.too_old, self.from_the_future, self.clock_not_synchronised, self.unknown_vehicle]
    }

    /// From the stage-specific counters of a [`StageStatus`](swarm_schemas::StageStatus).
    pub fn from_counters(c: &[u64]) -> Self {
        let get = |i: usize| c.get(i).copied().unwrap_or(0);
        Self { merged: get(0), too_old: get(1), from_the_future: get(2), clock_not_synchronised: get(3), unknown_vehicle: get(4) }
    }
}

/// The gate's rule.
#[derive(Debug, Clone, PartialEq)]
pub struct MergeGate {
    /// Tolerance (ns).
    pub tolerance_ns: i64,
    /// Vehicles whose scans may be merged.
    pub peers: Vec<u32>,
}

impl MergeGate {
    /// Default tolerance: 10 ms (seed §2.1).
    pub const DEFAULT_TOLERANCE_NS: i64 = 10_000_000;

    /// Decides whether a scan of `vehicle` stamped `foreign` may be merged with the ego scan
    /// stamped `ego`.
    pub fn check(&self, ego: &FleetStamp, vehicle: u32, foreign: &FleetStamp) -> Result<(), Rejection> {
        if !self.peers.contains(&vehicle) {
            return Err(Rejection::UnknownVehicle);
        }
        if !ego.is_synchronised() || !foreign.is_synchronised() {
            return Err(Rejection::ClockNotSynchronised);
        }
        let diff = foreign.ns.saturating_sub(ego.ns);
        let worst = diff.saturating_abs().saturating_add(ego.error_bound_ns).saturating_add(foreign.error_bound_ns);
        if worst <= self.tolerance_ns {
            Ok(())
        } else if diff < 0 {
            Err(Rejection::TooOld)
        } else {
            Err(Rejection::FromTheFuture)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stamp(ms: f64, bound_ms: f64) -> FleetStamp {
        FleetStamp { ns: (ms * 1e6) as i64, error_bound_ns: (bound_ms * 1e6) as i64 }
    }

    #[test]
    fn merges_within_tolerance_including_both_bounds() {
        let gate = MergeGate { tolerance_ns: MergeGate::DEFAULT_TOLERANCE_NS, peers: vec![1, 2] };
        let ego = stamp(1000.0, 1.0);
        assert_eq!(gate.check(&ego, 1, &stamp(1003.0, 1.0)), Ok(()));
        assert_eq!(gate.check(&ego, 1, &stamp(992.0, 0.0)), Ok(())); // 8 + 1 + 0 = 9 ms
        assert_eq!(gate.check(&ego, 1, &stamp(991.5, 1.0)), Err(Rejection::TooOld)); // 8.5 + 2
        assert_eq!(gate.check(&ego, 2, &stamp(1015.0, 0.1)), Err(Rejection::FromTheFuture));
        assert_eq!(gate.check(&ego, 9, &stamp(1000.0, 0.1)), Err(Rejection::UnknownVehicle));
        let unsynced = FleetStamp { ns: 1_000_000_000, error_bound_ns: FleetStamp::UNSYNCHRONISED };
        assert_eq!(gate.check(&ego, 1, &unsynced), Err(Rejection::ClockNotSynchronised));
        let negative = FleetStamp { ns: 1_000_000_000, error_bound_ns: -5 };
        assert_eq!(gate.check(&ego, 1, &negative), Err(Rejection::ClockNotSynchronised));
        // Extreme stamps saturate instead of overflowing.
        assert_eq!(gate.check(&ego, 1, &FleetStamp { ns: i64::MAX, error_bound_ns: 0 }), Err(Rejection::FromTheFuture));
        assert_eq!(gate.check(&ego, 1, &FleetStamp { ns: i64::MIN, error_bound_ns: 0 }), Err(Rejection::TooOld));
    }
}
