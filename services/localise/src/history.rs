//! A vehicle's pose history: "where was the vehicle at fleet time t?", from its localisation's
//! estimates and its wheel odometry, as ROS composes `map → odom` (localisation) with
//! `odom → base_link` (odometry).
//!
//! The newest estimate anchors the odometry: the pose at `t` is the estimate moved on by the
//! odometry between the estimate's instant and `t` (interpolated between odometry messages), its
//! covariance the estimate's carried along plus the odometry's own. Past the newest odometry the
//! pose is extrapolated at its twist for at most `max_extrapolation_s`, the covariance growing
//! at `extrapolation_sigma_mps`; beyond that, or before the oldest odometry kept, it is refused.
//! Everything is preallocated: adding and asking allocate nothing.

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};
use swarm_schemas::{LocalisationState, Odometry, Pose2, PoseSource, Twist2, VehiclePose};

/// Odometry messages kept: 5 s at 50 Hz.
pub const ODOMETRY_KEPT: usize = 256;

/// Parameters of a pose history.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HistoryConfig {
    /// How far past the newest odometry (or, without odometry, the newest estimate) a pose may
    /// be extrapolated (s): 0.25 s, a few odometry periods and one scan period lost.
    pub max_extrapolation_s: f64,
    /// σ of the speed error while extrapolating (m/s): the covariance grows by (σ·Δt)² — a
    /// hall vehicle's braking or accelerating by 0.5 m/s within the extrapolated time.
    pub extrapolation_sigma_mps: f64,
    /// Fastest a vehicle drives (m/s): odometry implying more between two messages is a jump
    /// (an odometry reset or a corrupt message), not motion. 3 m/s, twice the hall's limit.
    pub max_speed_mps: f64,
    /// Fastest a vehicle turns (rad/s): 3 rad/s.
    pub max_yaw_rate: f64,
    /// Odometry stamped further ahead of the receiver's clock than this is refused (s).
    pub max_future_s: f64,
}

impl Default for HistoryConfig {
    fn default() -> Self {
        Self {
            max_extrapolation_s: 0.25,
            extrapolation_sigma_mps: 0.5,
            max_speed_mps: 3.0,
            max_yaw_rate: 3.0,
            max_future_s: 0.05,
        }
    }
}

impl HistoryConfig {
    /// Refuses values the history cannot work with, naming the key.
    pub fn validate(&self) -> Result<(), String> {
        for (key, v) in [
            ("max_extrapolation_s", self.max_extrapolation_s),
            ("extrapolation_sigma_mps", self.extrapolation_sigma_mps),
            ("max_speed_mps", self.max_speed_mps),
            ("max_yaw_rate", self.max_yaw_rate),
            ("max_future_s", self.max_future_s),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("history.{key} = {v}: must be a number ≥ 0"));
            }
        }
        Ok(())
    }
}

/// Why a pose cannot be given.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum PoseError {
    /// No estimate yet (localisation initialising and no initial pose).
    #[error("no pose estimate yet")]
    NoEstimate,
    /// Before the oldest odometry kept.
    #[error("{by_s:.3} s before the history kept")]
    BeforeHistory {
        /// How far before (s).
        by_s: f64,
    },
    /// Further past the newest data than the extrapolation allows.
    #[error("{by_s:.3} s past the newest odometry or estimate (at most {max_s} s)")]
    TooFarAhead {
        /// How far past (s).
        by_s: f64,
        /// The limit (s).
        max_s: f64,
    },
}

/// Why an odometry message was refused (each reason has its counter in [`HistoryCounters`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum OdometryRejection {
    /// NaN or infinite pose, twist or covariance.
    #[error("non-finite odometry")]
    NotFinite,
    /// Not newer than the newest message.
    #[error("odometry stamp out of order")]
    OutOfOrder,
    /// Stamped ahead of the receiver's clock.
    #[error("odometry stamp from the future")]
    FromTheFuture,
    /// Another vehicle's.
    #[error("odometry of another vehicle")]
    WrongVehicle,
}

/// What the history refused or did, by reason.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct HistoryCounters {
    /// Odometry messages taken.
    pub odometry: u64,
    /// Refused: not finite.
    pub not_finite: u64,
    /// Refused: out of order.
    pub out_of_order: u64,
    /// Refused: from the future.
    pub from_the_future: u64,
    /// Refused: another vehicle's.
    pub wrong_vehicle: u64,
    /// Jumps (motion faster than a vehicle drives between two messages): the odometry frame
    /// starts anew there, and the estimate before it no longer carries over through odometry.
    pub jumps: u64,
    /// Estimates taken.
    pub estimates: u64,
    /// Estimates refused (not finite, unknown state).
    pub estimates_refused: u64,
}

/// The vehicle's pose at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseAt {
    /// Map pose.
    pub pose: Pose2,
    /// Covariance (x, y, θ; row-major).
    pub covariance: [f64; 9],
    /// Velocity in the vehicle frame.
    pub twist: Twist2,
    /// The localisation's state at the estimate it comes from.
    pub state: LocalisationState,
    /// The estimate's source; [`PoseSource::Odometry`] when dead-reckoned more than 0.1 s past it.
    pub source: PoseSource,
}

impl PoseAt {
    /// Writes this pose into a scan header: pose, covariance, twist, state and source.
    pub fn stamp(&self, h: &mut swarm_schemas::Header) {
        h.vehicle_pose = self.pose;
        h.pose_covariance = self.covariance;
        h.vehicle_twist = self.twist;
        h.localisation = self.state as u8;
        h.pose_source = self.source as u8;
    }
}

#[derive(Debug, Clone, Copy)]
struct OdomSample {
    t: i64,
    pose: Pose2,
    twist: Twist2,
    /// Covariance accumulated since the odometry frame began (odometry frame, first order).
    cumulative: [f64; 9],
}

#[derive(Debug, Clone, Copy)]
struct Estimate {
    message: VehiclePose,
    /// The odometry at the estimate's instant, when it had odometry around it.
    anchor: Option<OdomSample>,
}

/// One vehicle's pose history.
#[derive(Debug, Clone)]
pub struct PoseHistory {
    config: HistoryConfig,
    vehicle: u32,
    odometry: VecDeque<OdomSample>,
    estimate: Option<Estimate>,
    counters: HistoryCounters,
}

/// Odometry dead-reckoned this long past its estimate reports [`PoseSource::Odometry`].
const DEAD_RECKONING_NS: i64 = 100_000_000;

impl PoseHistory {
    /// An empty history of `vehicle`.
    pub fn new(vehicle: u32, config: HistoryConfig) -> Self {
        Self { config, vehicle, odometry: VecDeque::with_capacity(ODOMETRY_KEPT), estimate: None, counters: Default::default() }
    }

    /// Parameters.
    pub fn config(&self) -> &HistoryConfig {
        &self.config
    }

    /// What was taken and refused so far.
    pub fn counters(&self) -> &HistoryCounters {
        &self.counters
    }

    /// The newest estimate.
    pub fn latest_estimate(&self) -> Option<&VehiclePose> {
        self.estimate.as_ref().map(|e| &e.message)
    }

    /// Takes an odometry message; `now_ns` is the receiver's fleet time.
    pub fn add_odometry(&mut self, o: &Odometry, now_ns: i64) -> Result<(), OdometryRejection> {
        let c = &mut self.counters;
        if o.vehicle_id != self.vehicle {
            c.wrong_vehicle += 1;
            return Err(OdometryRejection::WrongVehicle);
        }
        if !(o.pose.is_finite() && o.twist.is_finite() && o.increment_covariance.iter().all(|v| v.is_finite())) {
            c.not_finite += 1;
            return Err(OdometryRejection::NotFinite);
        }
        if o.stamp.ns > now_ns.saturating_add((self.config.max_future_s * 1e9) as i64) {
            c.from_the_future += 1;
            return Err(OdometryRejection::FromTheFuture);
        }
        let last = self.odometry.back().copied();
        if last.is_some_and(|l| o.stamp.ns <= l.t) {
            c.out_of_order += 1;
            return Err(OdometryRejection::OutOfOrder);
        }
        let mut cumulative = [0.0; 9];
        if let Some(l) = last {
            let dt = (o.stamp.ns - l.t) as f64 * 1e-9;
            let d = l.pose.between(&o.pose);
            // 5 cm and 0.05 rad of slack for quantised encoders over a short interval.
            let jump =
                d.x.hypot(d.y) > self.config.max_speed_mps * dt + 0.05 || d.theta.abs() > self.config.max_yaw_rate * dt + 0.05;
            if jump {
                c.jumps += 1;
                self.odometry.clear();
                if let Some(e) = &mut self.estimate {
                    e.anchor = None;
                }
            } else {
                cumulative = l.cumulative;
                let rotated = rotate(&o.increment_covariance, l.pose.theta);
                for (a, b) in cumulative.iter_mut().zip(rotated) {
                    *a += b;
                }
            }
        }
        if self.odometry.len() == ODOMETRY_KEPT {
            self.odometry.pop_front();
        }
        self.odometry.push_back(OdomSample { t: o.stamp.ns, pose: o.pose, twist: o.twist, cumulative });
        c.odometry += 1;
        Ok(())
    }

    /// Takes an estimate of the vehicle's map pose (the localisation's, or an external one).
    /// Returns false, counted, for one that is not finite or has no known state.
    pub fn add_estimate(&mut self, e: &VehiclePose) -> bool {
        let state = LocalisationState::from_u8(e.state);
        if e.vehicle_id != self.vehicle
            || !e.pose.is_finite()
            || !e.twist.is_finite()
            || !e.covariance.iter().all(|v| v.is_finite())
            || state.is_none()
            || PoseSource::from_u8(e.source).is_none()
        {
            self.counters.estimates_refused += 1;
            return false;
        }
        let anchor = self.odometry_at(e.stamp.ns).ok();
        self.estimate = Some(Estimate { message: *e, anchor });
        self.counters.estimates += 1;
        true
    }

    /// Takes `e` as the map pose of the odometry frame's origin: the pose where the odometry
    /// started (an initial pose), which holds through odometry at any later instant.
    pub fn set_odometry_origin(&mut self, e: &VehiclePose) -> bool {
        if !self.add_estimate(e) {
            return false;
        }
        let origin = OdomSample { t: e.stamp.ns, pose: Pose2::default(), twist: Twist2::default(), cumulative: [0.0; 9] };
        if let Some(est) = &mut self.estimate {
            est.anchor = Some(origin);
        }
        true
    }

    /// Forgets every estimate (the vehicle was moved by hand; a localisation that starts anew).
    pub fn forget_estimate(&mut self) {
        self.estimate = None;
    }

    /// The odometry at `t`: interpolated between messages, extrapolated past the newest.
    fn odometry_at(&self, t: i64) -> Result<OdomSample, PoseError> {
        let (Some(first), Some(last)) = (self.odometry.front(), self.odometry.back()) else {
            return Err(PoseError::NoEstimate);
        };
        if t < first.t {
            // A little before the first message (a stamp's own error, a scan taken just before
            // odometry began): back along its twist, as far as the extrapolation allows ahead.
            let dt = (first.t - t) as f64 * 1e-9;
            if self.odometry.len() < ODOMETRY_KEPT && dt <= self.config.max_extrapolation_s {
                let mut cumulative = first.cumulative;
                let grow = (self.config.extrapolation_sigma_mps * dt).powi(2);
                cumulative[0] += grow;
                cumulative[4] += grow;
                return Ok(OdomSample { t, pose: first.pose.compose(&first.twist.motion(-dt)), twist: first.twist, cumulative });
            }
            return Err(PoseError::BeforeHistory { by_s: dt });
        }
        if t >= last.t {
            let dt = (t - last.t) as f64 * 1e-9;
            if dt > self.config.max_extrapolation_s {
                return Err(PoseError::TooFarAhead { by_s: dt, max_s: self.config.max_extrapolation_s });
            }
            let mut cumulative = last.cumulative;
            let grow = (self.config.extrapolation_sigma_mps * dt).powi(2);
            cumulative[0] += grow;
            cumulative[4] += grow;
            cumulative[8] += (0.5 * dt).powi(2);
            return Ok(OdomSample { t, pose: last.pose.compose(&last.twist.motion(dt)), twist: last.twist, cumulative });
        }
        let i = self.odometry.partition_point(|s| s.t <= t); // 1 ≤ i < len
        let (a, b) = (self.odometry[i - 1], self.odometry[i]);
        let f = (t - a.t) as f64 / (b.t - a.t) as f64;
        let d = a.pose.between(&b.pose);
        let step = Pose2::new(d.x * f, d.y * f, d.theta * f);
        let mut cumulative = a.cumulative;
        for (c, (x, y)) in cumulative.iter_mut().zip(a.cumulative.iter().zip(b.cumulative)) {
            *c = x + f * (y - x);
        }
        Ok(OdomSample { t, pose: a.pose.compose(&step), twist: if f < 0.5 { a.twist } else { b.twist }, cumulative })
    }

    /// The vehicle's map pose at fleet time `t_ns`.
    pub fn pose_at(&self, t_ns: i64) -> Result<PoseAt, PoseError> {
        let e = self.estimate.as_ref().ok_or(PoseError::NoEstimate)?;
        let m = &e.message;
        let state = LocalisationState::from_u8(m.state).unwrap_or(LocalisationState::Unknown);
        let est_source = PoseSource::from_u8(m.source).unwrap_or(PoseSource::Unknown);
        let source = if (t_ns - m.stamp.ns).abs() > DEAD_RECKONING_NS { PoseSource::Odometry } else { est_source };
        let through_odometry = match e.anchor {
            Some(a) => Some((a, self.odometry_at(t_ns)?)),
            None => None,
        };
        let (rel, odometry_covariance, twist) = match through_odometry {
            Some((a, o)) => {
                let rel = a.pose.between(&o.pose);
                // The odometry's covariance between the two instants, whichever comes first.
                let sign = if o.t >= a.t { 1.0 } else { -1.0 };
                let mut q = [0.0; 9];
                for (k, v) in q.iter_mut().enumerate() {
                    *v = sign * (o.cumulative[k] - a.cumulative[k]);
                }
                // Odometry frame → the estimate's vehicle frame, then into the map by the estimate.
                (rel, rotate(&q, m.pose.theta - a.pose.theta), o.twist)
            }
            None => {
                let dt = (t_ns - m.stamp.ns) as f64 * 1e-9;
                let max = self.config.max_extrapolation_s;
                if dt.abs() > max {
                    return Err(PoseError::TooFarAhead { by_s: dt.abs(), max_s: max });
                }
                let grow = (self.config.extrapolation_sigma_mps * dt).powi(2);
                (m.twist.motion(dt), [grow, 0.0, 0.0, 0.0, grow, 0.0, 0.0, 0.0, (0.5 * dt).powi(2)], m.twist)
            }
        };
        let pose = m.pose.compose(&rel);
        // The estimate's own uncertainty carried along: its heading error swings the lever arm.
        let (dx, dy) = (pose.x - m.pose.x, pose.y - m.pose.y);
        let j = nalgebra::Matrix3::new(1.0, 0.0, -dy, 0.0, 1.0, dx, 0.0, 0.0, 1.0);
        let p = nalgebra::Matrix3::from_row_slice(&m.covariance);
        let carried = j * p * j.transpose() + nalgebra::Matrix3::from_row_slice(&odometry_covariance);
        let mut covariance = [0.0; 9];
        for r in 0..3 {
            for c in 0..3 {
                covariance[3 * r + c] = carried[(r, c)];
            }
        }
        Ok(PoseAt { pose, covariance, twist, state, source })
    }
}

/// `R C Rᵀ` for a rotation by `theta` in x, y.
pub fn rotate(c: &[f64; 9], theta: f64) -> [f64; 9] {
    let (co, si) = (theta.cos(), theta.sin());
    let r = nalgebra::Matrix3::new(co, -si, 0.0, si, co, 0.0, 0.0, 0.0, 1.0);
    let m = r * nalgebra::Matrix3::from_row_slice(c) * r.transpose();
    let mut out = [0.0; 9];
    for i in 0..3 {
        for k in 0..3 {
            out[3 * i + k] = m[(i, k)];
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use swarm_schemas::FleetStamp;

    const MS: i64 = 1_000_000;

    fn odom(t_ms: i64, pose: Pose2, twist: Twist2) -> Odometry {
        Odometry {
            vehicle_id: 1,
            stamp: FleetStamp::new(t_ms * MS, 0),
            pose,
            twist,
            increment_covariance: [1e-6, 0.0, 0.0, 0.0, 1e-6, 0.0, 0.0, 0.0, 1e-6],
            ..Default::default()
        }
    }

    fn estimate(t_ms: i64, pose: Pose2) -> VehiclePose {
        VehiclePose {
            vehicle_id: 1,
            state: LocalisationState::Tracking as u8,
            source: PoseSource::Localisation as u8,
            stamp: FleetStamp::new(t_ms * MS, 0),
            pose,
            covariance: [1e-4, 0.0, 0.0, 0.0, 1e-4, 0.0, 0.0, 0.0, 1e-4],
            ..Default::default()
        }
    }

    /// Driving along odometry x at 1 m/s; the odometry frame is rotated 90° against the map.
    fn driving() -> PoseHistory {
        let mut h = PoseHistory::new(1, HistoryConfig::default());
        let tw = Twist2 { vx: 1.0, vy: 0.0, omega: 0.0 };
        for k in 0..=10 {
            h.add_odometry(&odom(k * 20, Pose2::new(k as f64 * 0.02, 0.0, 0.0), tw), 1_000 * MS).unwrap();
        }
        assert!(h.add_estimate(&estimate(100, Pose2::new(5.0, 3.0, std::f64::consts::FRAC_PI_2))));
        h
    }

    #[test]
    fn the_pose_between_and_after_odometry_is_the_estimate_moved_on() {
        let h = driving();
        // 30 ms after the estimate: 3 cm further along the map's y (the vehicle faces +y).
        let p = h.pose_at(130 * MS).unwrap();
        assert!((p.pose.x - 5.0).abs() < 1e-9 && (p.pose.y - 3.03).abs() < 1e-9, "{p:?}");
        assert_eq!(p.source, PoseSource::Localisation);
        // Before the estimate, through odometry too.
        let p = h.pose_at(50 * MS).unwrap();
        assert!((p.pose.y - 2.95).abs() < 1e-9);
        // Past the newest odometry (200 ms): extrapolated, its covariance growing, then refused.
        let near = h.pose_at(250 * MS).unwrap();
        let far = h.pose_at(400 * MS).unwrap();
        assert!((far.pose.y - 3.3).abs() < 1e-9 && far.source == PoseSource::Odometry);
        assert!(far.covariance[4] > near.covariance[4]);
        assert!(matches!(h.pose_at(460 * MS), Err(PoseError::TooFarAhead { .. })));
        // Just before the first odometry: back along its twist; long before: refused.
        assert!((h.pose_at(-10 * MS).unwrap().pose.y - 2.89).abs() < 1e-9);
        assert!(matches!(h.pose_at(-300 * MS), Err(PoseError::BeforeHistory { .. })));
        assert_eq!(PoseHistory::new(1, HistoryConfig::default()).pose_at(0), Err(PoseError::NoEstimate));
    }

    #[test]
    fn the_estimates_heading_error_swings_the_lever_arm() {
        let h = driving();
        let p = h.pose_at(200 * MS).unwrap(); // 0.1 m ahead of the estimate, along map y
                                              // x variance: the estimate's 1e-4 + (0.1 m)² × 1e-4 rad² from the heading + odometry's
                                              // five increments of 1e-6.
        assert!((p.covariance[0] - (1e-4 + 0.01 * 1e-4 + 5e-6)).abs() < 1e-9, "{:?}", p.covariance);
    }

    #[test]
    fn bad_odometry_is_refused_and_counted_and_a_jump_cuts_the_chain() {
        let mut h = driving();
        let tw = Twist2::default();
        assert_eq!(h.add_odometry(&odom(200, Pose2::default(), tw), 1_000 * MS), Err(OdometryRejection::OutOfOrder));
        assert_eq!(h.add_odometry(&odom(210, Pose2::new(f64::NAN, 0.0, 0.0), tw), 1_000 * MS), Err(OdometryRejection::NotFinite));
        assert_eq!(h.add_odometry(&odom(5_000, Pose2::default(), tw), 1_000 * MS), Err(OdometryRejection::FromTheFuture));
        let mut other = odom(220, Pose2::default(), tw);
        other.vehicle_id = 2;
        assert_eq!(h.add_odometry(&other, 1_000 * MS), Err(OdometryRejection::WrongVehicle));
        // A 4 m jump in 20 ms: the odometry restarts there, the estimate no longer reaches through.
        h.add_odometry(&odom(220, Pose2::new(4.0, 0.0, 0.0), tw), 1_000 * MS).unwrap();
        let c = *h.counters();
        assert_eq!((c.out_of_order, c.not_finite, c.from_the_future, c.wrong_vehicle, c.jumps), (1, 1, 1, 1, 1));
        // Within the extrapolation from the estimate only (its twist is zero here).
        let p = h.pose_at(300 * MS).unwrap();
        assert!((p.pose.y - 3.0).abs() < 1e-9, "{p:?}");
        let mut bad = estimate(300, Pose2::default());
        bad.state = 9;
        assert!(!h.add_estimate(&bad));
        assert_eq!(h.counters().estimates_refused, 1);
    }
}
