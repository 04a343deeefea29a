//! Shared object lists (collective perception): which tracks a vehicle sends its peers, what a
//! receiver accepts, and how it fuses them with its own.
//!
//! **Generation** follows the object inclusion rules of ETSI's Collective Perception Service (TS
//! 103 324): an object goes out when it is new, has moved more than a distance, changed its speed
//! more than a step or its heading more than an angle since it last went, or a refresh time has
//! passed; a list goes out at most every `min_interval_s`. ETSI's distance and speed steps (4 m,
//! 0.5 m/s) are for road vehicles about 4.5 m long; scaled to a hall vehicle by its length
//! (0.7 m ÷ 4.5 m ≈ 0.16) they are 0.6 m and 0.08 m/s. Angles and times do not scale: 4°, 1 s,
//! 100 ms.
//!
//! **Acceptance** ([`check_shared`]): a list with an object whose pose, velocity or covariance is
//! not finite, that moves faster than the hall's fastest vehicle plus three of its speed σ's, or
//! that names an id twice is dropped whole (its sender is not to be trusted with the rest), and
//! counted by reason. Stale and future stamps are the link's to refuse (its freshness check).
//!
//! **Fusion** ([`Tracker::fuse_shared`](crate::Tracker::fuse_shared)): each foreign object,
//! predicted to the tracker's time, is matched to the nearest own track inside the gate; a match
//! is fused by covariance intersection (Julier and Uhlmann 1997), which never counts the same
//! information twice: the peer's track may already hold this vehicle's own scans, fused over the
//! link. An object without a match starts a track known from that peer, so a vehicle knows the
//! vehicles only its neighbours see, also beyond its own grid. An object where the ego itself
//! stands is the ego seen by the peer, and left out.

use serde::{Deserialize, Serialize};
use swarm_schemas::{FixedVec, Track, MAX_TRACKS};

/// Parameters of the object lists a vehicle sends (`[share]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ShareConfig {
    /// Send object lists at all.
    pub enabled: bool,
    /// Shortest time between two lists (s): 0.1, ETSI's.
    pub min_interval_s: f64,
    /// An object goes out at least this often (s): 1, ETSI's.
    pub refresh_s: f64,
    /// … or when it moved this far since (m): 0.6, ETSI's 4 m scaled by vehicle length.
    pub moved_m: f64,
    /// … or its speed changed this much (m/s): 0.08, ETSI's 0.5 m/s scaled alike.
    pub speed_change: f64,
    /// … or its heading this much (degrees): 4, ETSI's.
    pub heading_change_deg: f64,
}

impl Default for ShareConfig {
    fn default() -> Self {
        Self { enabled: true, min_interval_s: 0.1, refresh_s: 1.0, moved_m: 0.6, speed_change: 0.08, heading_change_deg: 4.0 }
    }
}

impl ShareConfig {
    /// Refuses values the rules cannot work with, naming the key.
    pub fn validate(&self) -> Result<(), String> {
        swarm_schemas::validate::positive(
            "share.",
            &[
                ("min_interval_s", self.min_interval_s),
                ("refresh_s", self.refresh_s),
                ("moved_m", self.moved_m),
                ("speed_change", self.speed_change),
                ("heading_change_deg", self.heading_change_deg),
            ],
        )?;
        if self.refresh_s < self.min_interval_s {
            return Err("share: refresh_s must be at least min_interval_s".into());
        }
        Ok(())
    }
}

/// What was last sent of one object.
#[derive(Debug, Clone, Copy, Default)]
struct Sent {
    id: u32,
    at_ns: i64,
    x: f64,
    y: f64,
    speed: f64,
    heading: f64,
}

/// The sending side's memory of what went out.
#[derive(Debug, Clone)]
pub struct Generation {
    config: ShareConfig,
    last_list_ns: Option<i64>,
    sent: FixedVec<Sent, MAX_TRACKS>,
    kept: FixedVec<Sent, MAX_TRACKS>,
}

impl Generation {
    /// With `config`.
    pub fn new(config: ShareConfig) -> Self {
        Self { config, last_list_ns: None, sent: FixedVec::default(), kept: FixedVec::default() }
    }

    /// The objects of `tracks` (all reported ones, at `now_ns`) to send now, written to `out`:
    /// of those detected in the newest frame (`missed` 0), the ones the inclusion rules make due;
    /// false when no list is due (too soon after the last, or nothing to include).
    pub fn select(&mut self, now_ns: i64, tracks: &[Track], out: &mut FixedVec<Track, MAX_TRACKS>) -> bool {
        out.clear();
        let c = self.config;
        if !c.enabled || self.last_list_ns.is_some_and(|last| ((now_ns - last) as f64) < c.min_interval_s * 1e9 - 1e6) {
            return false;
        }
        self.kept.clear();
        // Only what this vehicle perceives now: a track it did not detect in its newest frame
        // is its prediction, or what a peer told it. Shared, two vehicles would keep a vehicle
        // that neither sees alive by echoing each other's lists (a live fleet showed it).
        for t in tracks.iter().filter(|t| t.missed == 0) {
            let speed = t.velocity_x.hypot(t.velocity_y);
            let now = Sent { id: t.id, at_ns: now_ns, x: t.pose.x, y: t.pose.y, speed, heading: t.pose.theta };
            let last = self.sent.as_slice().iter().find(|s| s.id == t.id).copied();
            let due = match last {
                None => true,
                Some(s) => {
                    (now_ns - s.at_ns) as f64 >= c.refresh_s * 1e9 - 1e6
                        || (now.x - s.x).hypot(now.y - s.y) > c.moved_m
                        || (now.speed - s.speed).abs() > c.speed_change
                        || swarm_schemas::wrap_angle(now.heading - s.heading).abs() > c.heading_change_deg.to_radians()
                }
            };
            let record = if due {
                let _ = out.push(*t);
                now
            } else {
                last.expect("not due only when sent before")
            };
            let _ = self.kept.push(record);
        }
        // Objects no longer tracked are forgotten; a vehicle seen again goes out as new.
        std::mem::swap(&mut self.sent, &mut self.kept);
        if out.is_empty() {
            return false;
        }
        self.last_list_ns = Some(now_ns);
        true
    }
}

/// Why a foreign object list was dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SharedListError {
    /// An object's pose, velocity, covariance or existence is not finite.
    NotFinite,
    /// An object moves faster than the hall's fastest vehicle plus three of its speed σ's.
    AbsurdVelocity,
    /// Two objects name the same id.
    DuplicateId,
}

/// Checks a foreign object list (see the module's "Acceptance"); `max_speed` is the hall's
/// fastest vehicle (m/s, `[track] max_speed`).
pub fn check_shared(tracks: &[Track], max_speed: f64) -> Result<(), SharedListError> {
    for (i, t) in tracks.iter().enumerate() {
        let finite = t.pose.is_finite()
            && t.velocity_x.is_finite()
            && t.velocity_y.is_finite()
            && t.yaw_rate.is_finite()
            && t.covariance.iter().all(|v| v.is_finite())
            && t.existence.is_finite()
            && t.heading_sigma.is_finite();
        if !finite {
            return Err(SharedListError::NotFinite);
        }
        let speed_sigma = (0.5 * (t.covariance[10] + t.covariance[15])).max(0.0).sqrt();
        if t.velocity_x.hypot(t.velocity_y) > max_speed + 3.0 * speed_sigma {
            return Err(SharedListError::AbsurdVelocity);
        }
        if tracks[..i].iter().any(|o| o.id == t.id) {
            return Err(SharedListError::DuplicateId);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use swarm_schemas::Pose2;

    fn track(id: u32, x: f64, vx: f64) -> Track {
        let mut covariance = [0.0; 16];
        for k in [0, 5] {
            covariance[k] = 0.0004;
        }
        for k in [10, 15] {
            covariance[k] = 0.0009;
        }
        Track { id, pose: Pose2::new(x, 0.0, 0.0), velocity_x: vx, covariance, existence: 0.99, ..Default::default() }
    }

    #[test]
    fn objects_go_out_new_moved_or_refreshed_and_lists_at_most_every_100_ms() {
        let mut g = Generation::new(ShareConfig::default());
        let mut out = FixedVec::default();
        let ms = 1_000_000i64;
        // t = 0: both new.
        assert!(g.select(0, &[track(1, 0.0, 1.0), track(2, 5.0, 0.0)], &mut out));
        assert_eq!(out.len(), 2);
        // 40 ms later: too soon for any list.
        assert!(!g.select(40 * ms, &[track(1, 0.04, 1.0), track(2, 5.0, 0.0)], &mut out));
        // 120 ms: nothing changed enough.
        assert!(!g.select(120 * ms, &[track(1, 0.12, 1.0), track(2, 5.0, 0.0)], &mut out));
        // 640 ms: vehicle 1 moved 0.64 m.
        assert!(g.select(640 * ms, &[track(1, 0.64, 1.0), track(2, 5.0, 0.0)], &mut out));
        assert_eq!(out.as_slice().iter().map(|t| t.id).collect::<Vec<_>>(), [1]);
        // 760 ms: vehicle 2 starts (speed step 0.1 > 0.08).
        assert!(g.select(760 * ms, &[track(1, 0.76, 1.0), track(2, 5.0, 0.1)], &mut out));
        assert_eq!(out.as_slice().iter().map(|t| t.id).collect::<Vec<_>>(), [2]);
        // 1 s after it last went, vehicle 1 is refreshed; a new one goes at once.
        assert!(g.select(1640 * ms, &[track(1, 1.2, 1.0), track(2, 5.0, 0.1), track(3, 9.0, 0.0)], &mut out));
        assert_eq!(out.as_slice().iter().map(|t| t.id).collect::<Vec<_>>(), [1, 3]);
        // A vehicle no longer tracked is forgotten, and new when it comes back.
        assert!(g.select(1760 * ms, &[track(2, 5.0, 0.1)], &mut out));
        assert_eq!(out.as_slice().iter().map(|t| t.id).collect::<Vec<_>>(), [2], "refreshed");
        assert!(g.select(1900 * ms, &[track(1, 1.5, 1.0), track(2, 5.0, 0.1)], &mut out));
        assert_eq!(out.as_slice().iter().map(|t| t.id).collect::<Vec<_>>(), [1]);
        // A track coasting (not detected in the newest frame), or one only a peer's list keeps
        // (which this vehicle does not detect either), is not this vehicle's to share.
        let coasting = Track { missed: 3, ..track(4, 12.0, 0.5) };
        let echoed = Track { missed: 1, known_from: 7, ..track(5, 15.0, 0.5) };
        assert!(!g.select(2100 * ms, &[coasting, echoed], &mut out) && out.is_empty());
        // Off: never.
        let mut off = Generation::new(ShareConfig { enabled: false, ..Default::default() });
        assert!(!off.select(0, &[track(1, 0.0, 1.0)], &mut out));
    }

    #[test]
    fn lists_with_nan_absurd_speed_or_duplicate_ids_are_refused() {
        assert_eq!(check_shared(&[track(1, 0.0, 1.0), track(2, 1.0, 2.05)], 2.0), Ok(()));
        let mut nan = track(1, 0.0, 1.0);
        nan.pose.y = f64::NAN;
        assert_eq!(check_shared(&[nan], 2.0), Err(SharedListError::NotFinite));
        let mut cov = track(1, 0.0, 1.0);
        cov.covariance[3] = f64::INFINITY;
        assert_eq!(check_shared(&[cov], 2.0), Err(SharedListError::NotFinite));
        assert_eq!(check_shared(&[track(1, 0.0, 40.0)], 2.0), Err(SharedListError::AbsurdVelocity));
        assert_eq!(check_shared(&[track(1, 0.0, 1.0), track(1, 3.0, 1.0)], 2.0), Err(SharedListError::DuplicateId));
        ShareConfig::default().validate().unwrap();
        assert!(ShareConfig { refresh_s: 0.05, ..Default::default() }.validate().is_err());
    }
}
