//! The ego's own motion for the collision warning: the same interacting multiple model the
//! tracks have (a hall vehicle drives like the others), measured by the localised map pose and
//! by the odometry's twist.
//!
//! The twist in a scan header is one odometry period's increment (20 ms at 50 Hz): its speed
//! jitters by a few cm/s, and over a warning's few seconds that moves the predicted outline by
//! as much as the decision hinges on. Its noise is not in the header, so it is estimated as it
//! comes: half the mean square of the change between successive twists (white noise differences
//! carry twice its variance; a hall vehicle's acceleration adds less than 3 cm/s per scan), over
//! the last second of scans. Fused with the poses (which carry their own σ), the velocity is as
//! steady as a track's and still follows a stop within a scan or two. Where the pose is unknown (no
//! localisation, a σ beyond a vehicle length) the filter starts over and the twist is used as it is.

use nalgebra::{Matrix2, Matrix4, Vector2, Vector4};
use swarm_schemas::{Header, Pose2};

use crate::warning::EgoMotion;
use crate::{correct_pair, correct_position, position_sigma, predict, State, TrackConfig};

/// Smallest σ of a localised position (m): the S300's 1 cm range resolution, below which no
/// scan match places a vehicle.
const MIN_POSE_SIGMA: f64 = 0.01;

/// Filters the ego's header poses into its velocity.
#[derive(Debug, Clone)]
pub struct EgoFilter {
    config: TrackConfig,
    state: Option<State>,
    last_ns: i64,
    /// The last twist's map-frame velocity and the estimated variance of a twist's (m²/s²).
    last_twist: Option<(f64, f64)>,
    twist_variance: f64,
}

/// Scans over which the twist's noise is averaged: one second at the S300's 25 Hz.
const TWIST_NOISE_SCANS: f64 = 25.0;

impl EgoFilter {
    /// With the tracks' motion model.
    pub fn new(config: TrackConfig) -> Self {
        // Until measured, a twist is as uncertain as a new track's velocity.
        Self { config, state: None, last_ns: 0, last_twist: None, twist_variance: (0.5 * config.max_speed).powi(2) }
    }

    /// The ego at `pose` (its map pose at the scan, aligned) with the header's stamp, pose σ and
    /// twist: its pose and filtered map-frame velocity.
    pub fn update(&mut self, pose: Pose2, header: &Header) -> EgoMotion {
        let now = header.stamp.ns;
        let sigma = header.position_sigma();
        let raw = EgoMotion::from_twist(pose, header.vehicle_twist);
        if let Some(last) = self.last_twist.filter(|_| raw.velocity.0.is_finite() && raw.velocity.1.is_finite()) {
            let change = (raw.velocity.0 - last.0).powi(2) + (raw.velocity.1 - last.1).powi(2);
            // Two axes, each difference twice a twist's variance.
            self.twist_variance += (change / 4.0 - self.twist_variance) / TWIST_NOISE_SCANS;
        }
        self.last_twist = Some(raw.velocity).filter(|v| v.0.is_finite() && v.1.is_finite());
        // A pose σ beyond a track's (a vehicle length) is no localisation (or the unknown one).
        if !(sigma <= self.config.max_position_sigma && pose.is_finite()) {
            self.state = None;
            return raw;
        }
        let r = sigma.max(MIN_POSE_SIGMA).powi(2);
        let z = Vector2::new(pose.x, pose.y);
        match &mut self.state {
            Some(s) if now > self.last_ns => {
                predict(s, (now - self.last_ns) as f64 * 1e-9, &self.config);
                // A relocalisation jump beyond the gate: start over where the ego now is.
                let innovation = z - s.x.fixed_rows::<2>(0);
                let cov = s.p.fixed_view::<2, 2>(0, 0).into_owned() + Matrix2::from_diagonal_element(r);
                let inside =
                    cov.try_inverse().is_some_and(|inv| (innovation.transpose() * inv * innovation)[0] <= self.config.gate);
                if inside {
                    correct_position(s, z, r);
                    if let Some(v) = self.last_twist {
                        correct_pair(s, 2, Vector2::new(v.0, v.1), self.twist_variance.max(1e-6));
                    }
                } else {
                    self.state = Some(start(pose, r, &raw, &self.config));
                }
            }
            Some(_) => return self.motion(pose).unwrap_or(raw),
            None => self.state = Some(start(pose, r, &raw, &self.config)),
        }
        self.last_ns = now;
        self.motion(pose).unwrap_or(raw)
    }

    fn motion(&self, pose: Pose2) -> Option<EgoMotion> {
        let s = self.state.as_ref()?;
        (position_sigma(&s.p).is_finite()).then_some(EgoMotion { pose, velocity: (s.x[2], s.x[3]) })
    }
}

/// A filter at `pose` moving at the twist's velocity, that velocity as uncertain as a new
/// track's (half the hall's fastest speed).
fn start(pose: Pose2, r: f64, raw: &EgoMotion, c: &TrackConfig) -> State {
    let v_var = (0.5 * c.max_speed).powi(2);
    let x = Vector4::new(pose.x, pose.y, raw.velocity.0, raw.velocity.1);
    let p = Matrix4::from_diagonal(&Vector4::new(r, r, v_var, v_var));
    State { turn: Matrix2::identity(), heading_resolved: true, ..State::born(0, x, p, pose.theta, 1.0, 1.0, 0) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use swarm_schemas::{FleetStamp, Twist2};

    fn header(k: i64, vx: f64) -> Header {
        let mut h = Header { stamp: FleetStamp::new(k * 40_000_000, 1_000_000), ..Default::default() };
        h.vehicle_twist = Twist2 { vx, vy: 0.0, omega: 0.0 };
        h.pose_covariance = [0.0004, 0.0, 0.0, 0.0, 0.0004, 0.0, 0.0, 0.0, 0.0001];
        h
    }

    #[test]
    fn a_jittering_twist_is_steadied_by_the_poses() {
        // The ego drives x at 1 m/s; its poses are exact, its twist jitters by ±0.1 m/s.
        let mut f = EgoFilter::new(TrackConfig::default());
        let mut last = EgoMotion::default();
        for k in 0..100 {
            let t = k as f64 * 0.04;
            let jitter = if k % 2 == 0 { 0.1 } else { -0.1 };
            last = f.update(Pose2::new(t, 0.0, 0.0), &header(k, 1.0 + jitter));
        }
        assert!((last.velocity.0 - 1.0).abs() < 0.02 && last.velocity.1.abs() < 0.02, "{:?}", last.velocity);
    }

    #[test]
    fn a_lost_pose_falls_back_to_the_twist_and_a_jump_starts_over() {
        let mut f = EgoFilter::new(TrackConfig::default());
        for k in 0..50 {
            f.update(Pose2::new(k as f64 * 0.04, 0.0, 0.0), &header(k, 1.0));
        }
        let mut lost = header(50, 0.7);
        lost.pose_covariance = swarm_schemas::UNKNOWN_POSE_COVARIANCE;
        assert_eq!(f.update(Pose2::new(2.0, 0.0, 0.0), &lost).velocity, (0.7, 0.0));
        // Relocalised 5 m away: the filter starts from the twist there.
        let m = f.update(Pose2::new(7.0, 0.0, 0.0), &header(51, 0.9));
        assert_eq!(m.velocity, (0.9, 0.0));
    }

    #[test]
    fn a_sudden_stop_is_followed_within_a_few_scans() {
        // 1 m/s with a jittering twist, then standing: poses and twist say so at once.
        let mut f = EgoFilter::new(TrackConfig::default());
        let mut x = 0.0;
        let mut v = Vec::new();
        for k in 0..150 {
            let moving = k < 100;
            let jitter = if k % 2 == 0 { 0.03 } else { -0.03 };
            if moving {
                x += 0.04;
            }
            let twist = if moving { 1.0 + jitter } else { jitter };
            v.push(f.update(Pose2::new(x, 0.0, 0.0), &header(k, twist)).velocity.0);
        }
        assert!((v[99] - 1.0).abs() < 0.02, "{}", v[99]);
        assert!(v[103].abs() < 0.1, "4 scans after the stop: {:?}", &v[99..110]);
    }
}
