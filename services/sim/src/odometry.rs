//! Simulated wheel odometry: the true motion of a vehicle as its wheel encoders would report it,
//! with the two kinds of error a real drive has.
//!
//! - **Systematic** (UMBmark, Borenstein & Feng, IEEE T-RA 12(6) 1996): a differential drive's
//!   dominant systematic errors are the ratio of its wheel diameters `E_d` and its effective
//!   wheelbase `E_b`. Unequal wheels make a straight run curve; a wrong wheelbase turns every
//!   rotation by the wrong angle. A common scale error of both diameters lengthens every run.
//! - **Random**: noise whose variance grows with the distance driven and the angle turned, the
//!   structure of AMCL's α₁…α₄ motion model (Thrun et al., *Probabilistic Robotics* §5.4). AMCL
//!   applies its α's per filter update (σ² = α·δ²), which makes the noise depend on how often it
//!   is applied; here the variance is proportional to |δ| (a random walk), so it is the same
//!   whatever the odometry rate: σ²_θ = α₁|Δθ| + α₂|Δs|, σ²_s = α₃|Δs| + α₄|Δθ|.
//!
//! Vehicles the scenario drives sideways (`heading_offset`) are holonomic; their sideways motion
//! gets the scale error and the translational noise.

use rand::SeedableRng;
use serde::{Deserialize, Serialize};
use swarm_schemas::{wrap_angle, FleetStamp, Odometry, Pose2, Twist2};

/// The odometry error model of the simulated vehicles (`[odometry]` of a scenario).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OdometryErrorModel {
    /// UMBmark's `E_d`: right over left wheel diameter. 1.001: a tenth of a percent, what a
    /// vehicle calibrated once keeps (UMBmark measures a few tenths uncalibrated and about an
    /// order of magnitude less after calibration).
    pub wheel_diameter_ratio: f64,
    /// UMBmark's `E_b`: actual over nominal effective wheelbase. 1.005 (half a percent: the
    /// wheels' contact patches are centimetres wide on a 0.4 m base).
    pub wheelbase_ratio: f64,
    /// Mean wheel diameter over nominal (tyre wear, load): 0.998.
    pub scale: f64,
    /// Nominal wheelbase (m): 0.4, for a vehicle of the LivingLab's 0.7 × 0.5 m outline.
    pub wheelbase_m: f64,
    /// Random part: rotation variance per radian turned (rad²/rad): (0.01 rad)² after a radian.
    pub alpha1: f64,
    /// Rotation variance per metre driven (rad²/m): (0.1°)² after a metre.
    pub alpha2: f64,
    /// Translation variance per metre driven (m²/m): (5 mm)² after a metre.
    pub alpha3: f64,
    /// Translation variance per radian turned (m²/rad): (2 mm)² after a radian.
    pub alpha4: f64,
    /// Messages per second (50: a typical wheel-odometry rate).
    pub rate_hz: f64,
}

impl Default for OdometryErrorModel {
    fn default() -> Self {
        Self {
            wheel_diameter_ratio: 1.001,
            wheelbase_ratio: 1.005,
            scale: 0.998,
            wheelbase_m: 0.4,
            alpha1: 1e-4,
            alpha2: 3e-6,
            alpha3: 2.5e-5,
            alpha4: 4e-6,
            rate_hz: 50.0,
        }
    }
}

impl OdometryErrorModel {
    /// Perfect odometry (the truth's increments).
    pub fn perfect() -> Self {
        Self {
            wheel_diameter_ratio: 1.0,
            wheelbase_ratio: 1.0,
            scale: 1.0,
            alpha1: 0.0,
            alpha2: 0.0,
            alpha3: 0.0,
            alpha4: 0.0,
            ..Self::default()
        }
    }

    /// Refuses values the model cannot work with, naming the key.
    pub fn validate(&self) -> Result<(), String> {
        swarm_schemas::validate::positive(
            "odometry.",
            &[
                ("wheel_diameter_ratio", self.wheel_diameter_ratio),
                ("wheelbase_ratio", self.wheelbase_ratio),
                ("scale", self.scale),
                ("wheelbase_m", self.wheelbase_m),
                ("rate_hz", self.rate_hz),
            ],
        )?;
        for (key, v) in [("alpha1", self.alpha1), ("alpha2", self.alpha2), ("alpha3", self.alpha3), ("alpha4", self.alpha4)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("odometry.{key} = {v}: must be ≥ 0"));
            }
        }
        Ok(())
    }

    /// The covariance (x, y, θ; row-major, in the frame at its start) of the random error of a
    /// measured increment `d`: what a recorded log's odometry is published with, as no log
    /// states its own.
    pub fn increment_covariance(&self, d: &Pose2) -> [f64; 9] {
        let travel = d.x.hypot(d.y);
        let var_theta = self.alpha1 * d.theta.abs() + self.alpha2 * travel;
        let var_s = self.alpha3 * travel + self.alpha4 * d.theta.abs();
        [var_s, 0.0, 0.0, 0.0, var_s, 0.0, 0.0, 0.0, var_theta]
    }

    /// The measured increment `(Δs forward, Δy sideways, Δθ)` of a true one, and the variances
    /// of its random part `(σ²_s, σ²_θ)`.
    fn measure(&self, ds: f64, dy: f64, dtheta: f64) -> ((f64, f64, f64), (f64, f64)) {
        // True wheel travel, then what the encoders report through the nominal diameters.
        let b_true = self.wheelbase_m * self.wheelbase_ratio;
        let (right, left) = (ds + b_true * dtheta / 2.0, ds - b_true * dtheta / 2.0);
        let root = self.wheel_diameter_ratio.sqrt();
        let (right_m, left_m) = (right / (self.scale * root), left * root / self.scale);
        let measured = ((right_m + left_m) / 2.0, dy / self.scale, (right_m - left_m) / self.wheelbase_m);
        let travel = ds.hypot(dy);
        let var_theta = self.alpha1 * dtheta.abs() + self.alpha2 * travel;
        let var_s = self.alpha3 * travel + self.alpha4 * dtheta.abs();
        (measured, (var_s, var_theta))
    }
}

/// One vehicle's simulated odometer: integrates the true motion in steps of at most one
/// odometry period and reports it as the wheels would.
#[derive(Debug, Clone)]
pub struct SimOdometer {
    model: OdometryErrorModel,
    vehicle: u32,
    rng: rand::rngs::StdRng,
    /// True pose at `time_s`.
    truth: Pose2,
    time_s: f64,
    /// Dead-reckoned pose (odometry frame: the identity at the start).
    pose: Pose2,
    twist: Twist2,
    sequence: u64,
    /// Covariance accumulated since the last message (vehicle frame of that message).
    pending: [f64; 9],
    /// Vehicle frame of the last message, relative to the odometry frame.
    at_last_message: Pose2,
    /// Extra motion the wheels report but the vehicle did not make (a slip), pending.
    slip: Pose2,
}

impl SimOdometer {
    /// An odometer of `vehicle` that starts at `truth` at `time_s`, its noise seeded by `seed`.
    pub fn new(model: OdometryErrorModel, vehicle: u32, seed: u64, truth: Pose2, time_s: f64) -> Self {
        Self {
            model,
            vehicle,
            rng: rand::rngs::StdRng::seed_from_u64(seed ^ (vehicle as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F) ^ 0x0D0E),
            truth,
            time_s,
            pose: Pose2::default(),
            twist: Twist2::default(),
            sequence: 0,
            pending: [0.0; 9],
            at_last_message: Pose2::default(),
            slip: Pose2::default(),
        }
    }

    /// The time (s) the odometer has reached.
    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    /// The wheels spin without the vehicle moving (or the vehicle is pushed): `extra` (vehicle
    /// frame) is added to what the odometer reports next.
    pub fn slip(&mut self, extra: Pose2) {
        self.slip = self.slip.compose(&extra);
    }

    /// The vehicle is carried to `truth` without its wheels turning (kidnapped): the odometer
    /// reports nothing of it.
    pub fn teleport(&mut self, truth: Pose2) {
        self.truth = truth;
    }

    /// Integrates the true motion `true_pose(t)` up to `t` (s) and returns the message for that
    /// instant, stamped `epoch_ns + t` with the scenario's error bound.
    pub fn advance(&mut self, t: f64, true_pose: impl Fn(f64) -> Pose2, epoch_ns: i64, error_bound_ns: i64) -> Odometry {
        self.integrate(t, true_pose);
        let message = Odometry {
            vehicle_id: self.vehicle,
            reserved: 0,
            sequence: self.sequence,
            stamp: FleetStamp::new(epoch_ns + (t * 1e9).round() as i64, error_bound_ns),
            pose: self.pose,
            twist: self.twist,
            increment_covariance: self.pending,
        };
        self.sequence += 1;
        self.pending = [0.0; 9];
        self.at_last_message = self.pose;
        message
    }

    /// Integrates the true motion up to `t` (s) without a message.
    pub fn integrate(&mut self, t: f64, true_pose: impl Fn(f64) -> Pose2) {
        let step = 1.0 / self.model.rate_hz;
        while self.time_s < t - 1e-9 {
            let next = (self.time_s + step).min(t);
            let truth = true_pose(next);
            let d = self.truth.between(&truth);
            let ((ds, dy, dth), (var_s, var_th)) = self.model.measure(d.x, d.y, d.theta);
            let mut normal = || swarm_sensor_model::standard_normal(&mut self.rng);
            let (ns, ny, nth) = (var_s.sqrt() * normal(), var_s.sqrt() * normal(), var_th.sqrt() * normal());
            let measured = Pose2::new(ds + ns, dy + ny, wrap_angle(dth + nth)).compose(&std::mem::take(&mut self.slip));
            let dt = next - self.time_s;
            self.twist = Twist2::from_motion(&measured, dt);
            // The step's covariance, moved into the frame of the last message.
            let rel = self.at_last_message.between(&self.pose);
            add_rotated(&mut self.pending, rel.theta, var_s, var_s, var_th);
            self.pose = self.pose.compose(&measured);
            self.truth = truth;
            self.time_s = next;
        }
    }
}

/// Adds `R diag(a, b, c) Rᵀ` (R a rotation by `theta` in x, y) to a row-major covariance.
pub fn add_rotated(cov: &mut [f64; 9], theta: f64, a: f64, b: f64, c: f64) {
    let (co, si) = (theta.cos(), theta.sin());
    cov[0] += co * co * a + si * si * b;
    let xy = co * si * (a - b);
    cov[1] += xy;
    cov[3] += xy;
    cov[4] += si * si * a + co * co * b;
    cov[8] += c;
}

#[cfg(test)]
mod tests {
    use super::*;

    fn drive(model: OdometryErrorModel, path: impl Fn(f64) -> Pose2, until: f64) -> (Pose2, Odometry) {
        let mut o = SimOdometer::new(model, 3, 7, path(0.0), 0.0);
        let mut last = o.advance(0.0, &path, 0, 1000);
        let mut t = 0.0;
        while t < until {
            t = (t + 0.04).min(until);
            last = o.advance(t, &path, 0, 1000);
        }
        (path(until), last)
    }

    #[test]
    fn perfect_odometry_reports_the_true_motion() {
        let arc = |t: f64| Twist2 { vx: 1.0, vy: 0.0, omega: 0.5 }.motion(t);
        let (truth, odom) = drive(OdometryErrorModel::perfect(), arc, 4.0);
        assert!((odom.pose.x - truth.x).hypot(odom.pose.y - truth.y) < 1e-9, "{odom:?} vs {truth:?}");
        assert!((odom.twist.vx - 1.0).abs() < 1e-6 && (odom.twist.omega - 0.5).abs() < 1e-6);
    }

    #[test]
    fn a_wrong_wheelbase_turns_by_the_wrong_angle_as_umbmark_says() {
        // Spin a quarter turn in place: the odometer reports E_b × 90°.
        let model = OdometryErrorModel { wheelbase_ratio: 1.02, ..OdometryErrorModel::perfect() };
        let spin = |t: f64| Pose2::new(0.0, 0.0, std::f64::consts::FRAC_PI_2 * t.min(1.0));
        let (_, odom) = drive(model, spin, 1.0);
        assert!((odom.pose.theta - 1.02 * std::f64::consts::FRAC_PI_2).abs() < 1e-9, "{}", odom.pose.theta);
        // Unequal wheels curve a straight run.
        let model = OdometryErrorModel { wheel_diameter_ratio: 1.002, ..OdometryErrorModel::perfect() };
        let (_, odom) = drive(model, |t| Pose2::new(t, 0.0, 0.0), 10.0);
        // Δθ per metre = (1/√E_d − √E_d)/b ≈ −0.002/0.4 rad: after 10 m −0.05 rad, y ≈ −0.25 m.
        assert!((odom.pose.theta + 0.05).abs() < 1e-3, "{}", odom.pose.theta);
        assert!(odom.pose.y < -0.2, "{}", odom.pose.y);
    }

    #[test]
    fn the_random_part_grows_with_the_distance_and_not_with_the_rate() {
        let straight = |t: f64| Pose2::new(t, 0.0, 0.0);
        let spread = |rate_hz: f64| {
            let model = OdometryErrorModel { rate_hz, ..OdometryErrorModel::perfect() };
            let model = OdometryErrorModel { alpha3: 1e-4, ..model };
            let errors: Vec<f64> = (0..400)
                .map(|seed| {
                    let mut o = SimOdometer::new(model, 0, seed, straight(0.0), 0.0);
                    o.advance(4.0, straight, 0, 0).pose.x - 4.0
                })
                .collect();
            (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt()
        };
        // σ = √(1e-4 · 4 m) = 2 cm at either rate.
        for rate in [10.0, 100.0] {
            let s = spread(rate);
            assert!((0.017..0.023).contains(&s), "{rate} Hz: σ {s}");
        }
    }

    #[test]
    fn the_reported_covariance_sums_the_steps_since_the_last_message() {
        let model = OdometryErrorModel { alpha3: 1e-4, alpha1: 0.0, alpha2: 0.0, alpha4: 0.0, ..OdometryErrorModel::default() };
        let straight = |t: f64| Pose2::new(t, 0.0, 0.0);
        let mut o = SimOdometer::new(model, 0, 1, straight(0.0), 0.0);
        let m = o.advance(0.5, straight, 0, 0);
        assert!((m.increment_covariance[0] - 0.5e-4).abs() < 1e-6, "{:?}", m.increment_covariance);
        let m = o.advance(0.6, straight, 0, 0);
        assert!((m.increment_covariance[0] - 0.1e-4).abs() < 1e-6);
        // A slip shows in the reported motion, a kidnapping does not.
        o.slip(Pose2::new(0.3, 0.0, 0.0));
        let before = m.pose.x;
        let m = o.advance(0.7, straight, 0, 0);
        assert!((m.pose.x - before - 0.4).abs() < 0.01, "{}", m.pose.x - before);
        o.teleport(Pose2::new(5.7, 0.0, 0.0));
        let m2 = o.advance(0.8, |t| Pose2::new(5.0 + t, 0.0, 0.0), 0, 0);
        assert!((m2.pose.x - m.pose.x - 0.1).abs() < 0.01);
    }
}
