//! The merge gate (seed §2.1, §3.4): foreign data is fused with an ego scan only when both share
//! the time base closely enough. A foreign scan is merged when
//! `|t_foreign − t_ego| + bound_foreign + bound_ego ≤ tolerance` (10 ms by default): the worst case
//! of the two stamps' true difference. Everything else is rejected and counted by reason — never
//! merged silently.
//!
//! The sender's pose is judged too: a scan is placed in the ego frame by its vehicle's map pose,
//! so a scan whose vehicle is lost (or still initialising) or whose pose is uncertain by more than
//! `max_pose_sigma_m` would put its beams in the wrong place, and is refused.

use swarm_schemas::{FleetStamp, Header, LocalisationState};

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
    /// The sender's localisation is lost or still initialising.
    PoseLost,
    /// The sender's position σ exceeds `max_pose_sigma_m`.
    PoseUncertain,
}

impl Rejection {
    /// Refused only for its time: its beams cannot be merged with the ego's, but the sender's
    /// pose in its header is still a report of where it was (the tracker moves it on).
    pub fn only_for_time(self) -> bool {
        matches!(self, Self::TooOld | Self::FromTheFuture)
    }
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
    /// Rejected: the sender is lost or initialising.
    #[serde(default)]
    pub pose_lost: u64,
    /// Rejected: the sender's pose is too uncertain.
    #[serde(default)]
    pub pose_uncertain: u64,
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
            Err(Rejection::PoseLost) => self.pose_lost += 1,
            Err(Rejection::PoseUncertain) => self.pose_uncertain += 1,
        }
    }

    /// All rejections.
    pub fn rejected(&self) -> u64 {
        self.too_old
            + self.from_the_future
            + self.clock_not_synchronised
            + self.unknown_vehicle
            + self.pose_lost
            + self.pose_uncertain
    }

    /// As the stage-specific counters of a [`StageStatus`](swarm_schemas::StageStatus).
    pub fn to_counters(&self) -> [u64; 7] {
        [
            self.merged,
            self.too_old,
            self.from_the_future,
            self.clock_not_synchronised,
            self.unknown_vehicle,
            self.pose_lost,
            self.pose_uncertain,
        ]
    }

    /// From the stage-specific counters of a [`StageStatus`](swarm_schemas::StageStatus).
    pub fn from_counters(c: &[u64]) -> Self {
        let get = |i: usize| c.get(i).copied().unwrap_or(0);
        Self {
            merged: get(0),
            too_old: get(1),
            from_the_future: get(2),
            clock_not_synchronised: get(3),
            unknown_vehicle: get(4),
            pose_lost: get(5),
            pose_uncertain: get(6),
        }
    }
}

/// The gate's rule.
#[derive(Debug, Clone, PartialEq)]
pub struct MergeGate {
    /// Tolerance (ns).
    pub tolerance_ns: i64,
    /// Vehicles whose scans may be merged.
    pub peers: Vec<u32>,
    /// Largest position σ (m) of a sender's pose whose scans are merged.
    pub max_pose_sigma_m: f64,
}

impl MergeGate {
    /// Default tolerance: 10 ms (seed §2.1).
    pub const DEFAULT_TOLERANCE_NS: i64 = 10_000_000;
    /// Default bound of a sender's position σ: 5 cm. Fused beams 2.5σ off land beyond the
    /// verifier's free ring (0.12 m outside an outline) and contradict the ego's.
    pub const DEFAULT_MAX_POSE_SIGMA_M: f64 = 0.05;
    /// The `motion` rule's hall: its fastest vehicle (m/s), the LivingLab's top speed.
    pub const DEFAULT_MAX_OBJECT_SPEED_MPS: f64 = 1.0;
    /// The `motion` rule's bound on how far an observed vehicle may move between two merged
    /// scans (m): half a 5 cm grid cell.
    pub const DEFAULT_MAX_DISPLACEMENT_M: f64 = 0.025;

    /// The `motion` rule's tolerance (ns): the time in which a vehicle at `max_speed_mps`
    /// moves `max_displacement_m` (25 ms with the defaults).
    pub fn motion_tolerance_ns(max_displacement_m: f64, max_speed_mps: f64) -> i64 {
        (max_displacement_m / max_speed_mps * 1e9).round() as i64
    }

    /// A gate with the default pose bound.
    pub fn new(tolerance_ns: i64, peers: Vec<u32>) -> Self {
        Self { tolerance_ns, peers, max_pose_sigma_m: Self::DEFAULT_MAX_POSE_SIGMA_M }
    }

    /// Decides on a foreign scan with `header` for the ego scan with header `ego`: the stamps
    /// ([`MergeGate::check`]), then both vehicles' poses ([`MergeGate::check_pose`]): a lost ego
    /// cannot place a foreign scan in its frame any more than a lost sender can.
    pub fn check_scan(&self, ego: &Header, header: &Header) -> Result<(), Rejection> {
        self.check(&ego.stamp, header.vehicle_id, &header.stamp)?;
        self.check_pose(ego)?;
        self.check_pose(header)
    }

    /// Whether the header of a scan of `header`'s sender is a report of its pose the tracker may
    /// take with the ego scan `ego`: from a known peer, both clocks synchronised, the sender's pose
    /// trusted ([`check_pose`](Self::check_pose)); its time is the tracker's to judge (it moves
    /// the pose on, within its horizon).
    pub fn admits_report(&self, ego: &Header, header: &Header) -> bool {
        match self.check(&ego.stamp, header.vehicle_id, &header.stamp) {
            Ok(()) => {}
            Err(e) if e.only_for_time() => {}
            Err(_) => return false,
        }
        self.check_pose(header).is_ok()
    }

    /// Whether the sender's pose may be trusted: not lost or initialising (a sender that states
    /// nothing — a recording from before localisation, a source without it — is taken at its
    /// word), a finite covariance whose position σ is within the bound.
    pub fn check_pose(&self, header: &Header) -> Result<(), Rejection> {
        match LocalisationState::from_u8(header.localisation) {
            Some(LocalisationState::Tracking) => {}
            Some(LocalisationState::Unknown) if header.pose_covariance == [0.0; 9] => return Ok(()),
            Some(LocalisationState::Unknown) => {}
            Some(LocalisationState::Lost | LocalisationState::Initialising) | None => return Err(Rejection::PoseLost),
        }
        if header.position_sigma() > self.max_pose_sigma_m {
            return Err(Rejection::PoseUncertain);
        }
        Ok(())
    }

    /// Decides whether a scan of `vehicle` stamped `foreign` may be merged with the ego scan
    /// stamped `ego`: whether |Δt| plus the bound on Δt's error
    /// ([`FleetStamp::relative_bound_ns`]) is within the tolerance.
    pub fn check(&self, ego: &FleetStamp, vehicle: u32, foreign: &FleetStamp) -> Result<(), Rejection> {
        if !self.peers.contains(&vehicle) {
            return Err(Rejection::UnknownVehicle);
        }
        if !ego.is_synchronised() || !foreign.is_synchronised() {
            return Err(Rejection::ClockNotSynchronised);
        }
        let diff = foreign.ns.saturating_sub(ego.ns);
        // Both bounds, less the master's share when both clocks follow the same master.
        let worst = diff.saturating_abs().saturating_add(ego.relative_bound_ns(foreign));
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
        FleetStamp::new((ms * 1e6) as i64, (bound_ms * 1e6) as i64)
    }

    #[test]
    fn merges_within_tolerance_including_both_bounds() {
        let gate = MergeGate::new(MergeGate::DEFAULT_TOLERANCE_NS, vec![1, 2]);
        let ego = stamp(1000.0, 1.0);
        assert_eq!(gate.check(&ego, 1, &stamp(1003.0, 1.0)), Ok(()));
        assert_eq!(gate.check(&ego, 1, &stamp(992.0, 0.0)), Ok(())); // 8 + 1 + 0 = 9 ms
        assert_eq!(gate.check(&ego, 1, &stamp(991.5, 1.0)), Err(Rejection::TooOld)); // 8.5 + 2
        assert_eq!(gate.check(&ego, 2, &stamp(1015.0, 0.1)), Err(Rejection::FromTheFuture));
        assert_eq!(gate.check(&ego, 9, &stamp(1000.0, 0.1)), Err(Rejection::UnknownVehicle));
        let unsynced = FleetStamp::new(1_000_000_000, FleetStamp::UNSYNCHRONISED);
        assert_eq!(gate.check(&ego, 1, &unsynced), Err(Rejection::ClockNotSynchronised));
        let negative = FleetStamp::new(1_000_000_000, -5);
        assert_eq!(gate.check(&ego, 1, &negative), Err(Rejection::ClockNotSynchronised));
        // Extreme stamps saturate instead of overflowing.
        assert_eq!(gate.check(&ego, 1, &FleetStamp::new(i64::MAX, 0)), Err(Rejection::FromTheFuture));
        assert_eq!(gate.check(&ego, 1, &FleetStamp::new(i64::MIN, 0)), Err(Rejection::TooOld));
    }

    #[test]
    fn the_masters_share_cancels_only_between_stamps_of_one_reign() {
        let gate = MergeGate::new(MergeGate::DEFAULT_TOLERANCE_NS, vec![1]);
        // Two followers of a master that took over after failovers and claims 3.6 ms; each adds
        // 0.2 ms of its own. 4 ms apart: 4 + 3.8 + 3.8 > 10 counted whole, 4 + 0.4 within.
        let reign = swarm_schemas::master_reign(2, 1_766_000_000);
        let follower = |ms: f64| FleetStamp { master_bound_ns: 3_600_000, master_reign: reign, ..stamp(ms, 3.8) };
        assert_eq!(gate.check(&follower(1000.0), 1, &follower(1004.0)), Ok(()));
        assert_eq!(follower(1000.0).relative_bound_ns(&follower(1004.0)), 400_000);
        // Another reign (a follower still in holdover of the lost master): both bounds whole.
        let other = FleetStamp { master_reign: swarm_schemas::master_reign(0, 1_765_999_000), ..follower(1004.0) };
        assert_eq!(gate.check(&follower(1000.0), 1, &other), Err(Rejection::FromTheFuture));
        // No reign known: whole bounds, as a stamp from a fixed server's client.
        assert_eq!(
            gate.check(&follower(1000.0), 1, &FleetStamp { master_reign: 0, ..follower(1004.0) }),
            Err(Rejection::FromTheFuture)
        );
        // The master's share moved between the stamps (its bound grew): that change counts.
        let grown = FleetStamp { master_bound_ns: 4_100_000, ..stamp(1004.0, 4.3) };
        let grown = FleetStamp { master_reign: reign, ..grown };
        assert_eq!(follower(1000.0).relative_bound_ns(&grown), 200_000 + 200_000 + 500_000);
        // A share larger than the bound (garbage) is clamped to it: never a negative own part.
        let garbage = FleetStamp { master_bound_ns: i64::MAX, ..follower(1000.0) };
        assert_eq!(garbage.own_bound_ns(), 0);
        assert!(garbage.relative_bound_ns(&follower(1000.0)) >= 0);
    }

    #[test]
    fn a_sender_that_is_lost_or_uncertain_is_refused() {
        let gate = MergeGate::new(MergeGate::DEFAULT_TOLERANCE_NS, vec![1]);
        let mut ego = Header { stamp: stamp(1000.0, 0.1), ..Default::default() };
        let mut h = Header { vehicle_id: 1, stamp: stamp(1001.0, 0.1), ..Default::default() };
        assert_eq!(gate.check_scan(&ego, &h), Ok(()), "a sender that states nothing");
        h.localisation = LocalisationState::Tracking as u8;
        h.pose_covariance = [1e-4, 0.0, 0.0, 0.0, 1e-4, 0.0, 0.0, 0.0, 1e-4];
        assert_eq!(gate.check_scan(&ego, &h), Ok(()));
        h.pose_covariance[4] = 0.06 * 0.06;
        assert_eq!(gate.check_scan(&ego, &h), Err(Rejection::PoseUncertain));
        h.pose_covariance[4] = f64::NAN;
        assert_eq!(gate.check_scan(&ego, &h), Err(Rejection::PoseUncertain));
        for state in [LocalisationState::Lost as u8, LocalisationState::Initialising as u8, 77] {
            h.localisation = state;
            assert_eq!(gate.check_scan(&ego, &h), Err(Rejection::PoseLost), "{state}");
        }
        // A lost ego merges nothing.
        h.localisation = LocalisationState::Tracking as u8;
        h.pose_covariance[4] = 1e-4;
        assert_eq!(gate.check_scan(&ego, &h), Ok(()));
        ego.localisation = LocalisationState::Lost as u8;
        assert_eq!(gate.check_scan(&ego, &h), Err(Rejection::PoseLost));
        let mut counts = GateCounts::default();
        counts.count(Err(Rejection::PoseLost));
        counts.count(Err(Rejection::PoseUncertain));
        assert_eq!(GateCounts::from_counters(&counts.to_counters()), counts);
        assert_eq!(counts.rejected(), 2);
    }

    #[test]
    fn a_pose_report_needs_a_trusted_pose_not_the_merge_tolerance() {
        let gate = MergeGate::new(MergeGate::DEFAULT_TOLERANCE_NS, vec![1]);
        let ego = Header { stamp: stamp(1000.0, 0.1), localisation: LocalisationState::Lost as u8, ..Default::default() };
        let mut h = Header {
            vehicle_id: 1,
            stamp: stamp(975.0, 0.1),
            localisation: LocalisationState::Tracking as u8,
            ..Default::default()
        };
        h.pose_covariance = [1e-4, 0.0, 0.0, 0.0, 1e-4, 0.0, 0.0, 0.0, 1e-4];
        assert_eq!(gate.check_scan(&ego, &h), Err(Rejection::TooOld));
        assert!(gate.admits_report(&ego, &h), "25 ms old: not merged, but a report (the ego's own pose does not matter)");
        h.localisation = LocalisationState::Lost as u8;
        assert!(!gate.admits_report(&ego, &h), "a lost sender reports nothing");
        h.localisation = LocalisationState::Tracking as u8;
        h.vehicle_id = 2;
        assert!(!gate.admits_report(&ego, &h), "an unknown vehicle");
        h.vehicle_id = 1;
        h.stamp.error_bound_ns = -1;
        assert!(!gate.admits_report(&ego, &h), "an unsynchronised clock");
    }
}
