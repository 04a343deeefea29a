//! Fleet time for every stage: the clock service publishes [`ClockState`] (offset and drift of
//! this host's `CLOCK_REALTIME` to fleet time, with an error bound); [`FleetClock::now`] applies
//! the newest state to a host clock reading. Reading it takes no lock, no allocation and no
//! system call beyond the clock read and a non-blocking receive.

use swarm_schemas::{ClockState, ClockStatus, FleetStamp};

use crate::{topics, Runtime, RuntimeError, Subscriber};

/// An instant in fleet time and what it rests on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FleetTime {
    /// The stamp: fleet ns and error bound.
    pub stamp: FleetStamp,
    /// The clock service's state; `None` when no clock service has published (the host clock
    /// is then taken as fleet time with the caller's fallback bound).
    pub status: Option<ClockStatus>,
}

pub use swarm_schemas::host_now_ns;

/// Fleet time at host instant `host_ns` according to `state`: offset and drift extrapolated from
/// the state's reference instant, the bound grown at the state's rate over the time since. An
/// unsynchronised state, or one that cannot be decoded, gives an unsynchronised stamp.
pub fn fleet_time_at(state: &ClockState, host_ns: i64) -> FleetTime {
    let status = ClockStatus::from_u8(state.status).unwrap_or(ClockStatus::Unsynchronised);
    let dt = host_ns.saturating_sub(state.local_reference_ns);
    let drift = if state.drift_ppb.is_finite() { (state.drift_ppb * 1e-9 * dt as f64) as i64 } else { 0 };
    let ns = host_ns.saturating_add(state.offset_ns).saturating_add(drift);
    let growth = if state.bound_growth_ns_per_s.is_finite() { state.bound_growth_ns_per_s.max(0.0) } else { f64::INFINITY };
    let grown = state.error_bound_ns as f64 + growth * (dt.unsigned_abs() as f64 / 1e9);
    let bound = if status == ClockStatus::Unsynchronised || state.error_bound_ns < 0 || grown >= FleetStamp::UNSYNCHRONISED as f64
    {
        FleetStamp::UNSYNCHRONISED
    } else {
        grown as i64
    };
    let stamp = if bound == FleetStamp::UNSYNCHRONISED {
        FleetStamp::new(ns, bound)
    } else {
        // The master's share holds as sampled; the growth since is this vehicle's own.
        FleetStamp {
            ns,
            error_bound_ns: bound,
            master_bound_ns: state.master_bound_ns.clamp(0, bound),
            master_reign: state.master_reign,
        }
    };
    FleetTime { stamp, status: Some(status) }
}

/// A stage's view of fleet time: subscribes to the clock service's state.
pub struct FleetClock {
    states: Subscriber<ClockState>,
    latest: Option<ClockState>,
    fallback_bound_ns: i64,
}

impl FleetClock {
    /// Subscribes to the clock service of `runtime`. Until a state arrives, [`Self::now`] gives the
    /// host clock with `fallback_bound_ns` (what the host's own synchronisation, e.g. chrony,
    /// guarantees; [`FleetStamp::UNSYNCHRONISED`] to trust nothing).
    pub fn new(runtime: &Runtime, fallback_bound_ns: i64) -> Result<Self, RuntimeError> {
        Ok(Self { states: runtime.subscriber::<ClockState>(topics::CLOCK)?, latest: None, fallback_bound_ns })
    }

    /// Fleet time now.
    pub fn now(&mut self) -> FleetTime {
        self.at(host_now_ns())
    }

    /// Fleet time at host instant `host_ns` (e.g. a kernel receive stamp).
    pub fn at(&mut self, host_ns: i64) -> FleetTime {
        self.refresh();
        match &self.latest {
            Some(state) => fleet_time_at(state, host_ns),
            None => FleetTime { stamp: FleetStamp::new(host_ns, self.fallback_bound_ns), status: None },
        }
    }

    /// The newest state received.
    pub fn state(&mut self) -> Option<ClockState> {
        self.refresh();
        self.latest
    }

    fn refresh(&mut self) {
        // Receive errors leave the last state in place; its bound keeps growing.
        while let Ok(Some(sample)) = self.states.receive() {
            self.latest = Some(*sample);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn states_are_extrapolated_with_a_growing_bound() {
        let state = ClockState {
            vehicle_id: 0,
            status: ClockStatus::Synchronised as u8,
            reserved: [0; 3],
            local_reference_ns: 1_000_000_000_000,
            offset_ns: 250_000_000,
            drift_ppb: 20_000.0,
            error_bound_ns: 100_000,
            bound_growth_ns_per_s: 100_000.0,
            master_bound_ns: 60_000,
            master_reign: swarm_schemas::master_reign(3, 1_000),
        };
        let t = fleet_time_at(&state, 1_002_000_000_000);
        assert_eq!(t.stamp.ns, 1_002_000_000_000 + 250_000_000 + 40_000);
        assert_eq!(t.stamp.error_bound_ns, 300_000);
        // The master's share stays as sampled; the growth is this vehicle's own.
        assert_eq!((t.stamp.master_bound_ns, t.stamp.own_bound_ns()), (60_000, 240_000));
        assert_eq!(t.stamp.master_reign, state.master_reign);
        assert_eq!(t.status, Some(ClockStatus::Synchronised));
        let unsynced = ClockState { status: ClockStatus::Unsynchronised as u8, ..state };
        assert!(!fleet_time_at(&unsynced, 0).stamp.is_synchronised());
        let garbage = ClockState { status: 9, drift_ppb: f64::NAN, bound_growth_ns_per_s: f64::NAN, ..state };
        assert!(!fleet_time_at(&garbage, 1_002_000_000_000).stamp.is_synchronised());
        // A state a century old still gives a stamp, with a bound of days: no overflow.
        let far = fleet_time_at(&state, i64::MAX);
        assert!(far.stamp.error_bound_ns > 100_000_000_000_000 && far.stamp.ns == i64::MAX);
    }
}
