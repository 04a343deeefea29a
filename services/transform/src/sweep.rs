//! Motion compensation ("deskew"): a scanner's mirror sweeps its beams one after another
//! (`sensor_msgs/LaserScan`: beam `i` at `stamp + i × time_increment`; an S300 takes 30 ms for
//! its 270°), and the vehicle moves meanwhile. At 1 m/s the last beam leaves from 3 cm further
//! on, and at 0.5 rad/s 0.9° turned: 8 cm at 5 m. Each beam is placed from the vehicle's pose at
//! its own instant: the pose at the first beam moved on by the vehicle's twist (constant over
//! the sweep, as KISS-ICP and Cartographer assume between odometry readings).

use swarm_schemas::{LaserScan, Pose2, Twist2};

/// The vehicle's motion during one sweep.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Sweep {
    /// Velocity in the vehicle frame (at the first beam).
    pub twist: Twist2,
    /// Time between beams (s).
    pub time_increment: f64,
}

impl Sweep {
    /// The sweep of `scan`: its header's twist and its `time_increment`. A non-finite or
    /// negative value (a corrupt header) counts as no motion.
    pub fn of(scan: &LaserScan) -> Self {
        let dt = scan.time_increment as f64;
        let twist = scan.header.vehicle_twist;
        if !(dt.is_finite() && dt > 0.0 && twist.is_finite()) {
            return Self::default();
        }
        Self { twist, time_increment: dt }
    }

    /// Whether the vehicle stands still during the sweep (every beam from the first beam's pose).
    pub fn is_still(&self) -> bool {
        self.time_increment == 0.0 || (self.twist.vx == 0.0 && self.twist.vy == 0.0 && self.twist.omega == 0.0)
    }

    /// The vehicle's pose at beam `beam`, in its frame at the first beam.
    pub fn motion(&self, beam: usize) -> Pose2 {
        let t = beam as f64 * self.time_increment;
        let th = self.twist.omega * t;
        let (dx, dy) = (self.twist.vx * t, self.twist.vy * t);
        // sin θ/θ and (1 − cos θ)/θ: a sweep turns a few hundredths of a radian, where the
        // series are exact to 1e-12 and cost no trigonometry per beam.
        // (Multiplications by the reciprocals: a division per term costs more than the rest.)
        let (a, b) = if th.abs() < 0.1 {
            let t2 = th * th;
            (1.0 - t2 * (1.0 / 6.0) * (1.0 - t2 * (1.0 / 20.0)), th * 0.5 * (1.0 - t2 * (1.0 / 12.0) * (1.0 - t2 * (1.0 / 30.0))))
        } else {
            (th.sin() / th, (1.0 - th.cos()) / th)
        };
        Pose2::new(a * dx - b * dy, b * dx + a * dy, th)
    }

    /// `cos` and `sin` of the heading change at beam `beam` (series for small angles).
    pub fn rotation(&self, beam: usize) -> (f64, f64) {
        let th = self.twist.omega * beam as f64 * self.time_increment;
        if th.abs() < 0.1 {
            let t2 = th * th;
            (
                1.0 - t2 * 0.5 * (1.0 - t2 * (1.0 / 12.0) * (1.0 - t2 * (1.0 / 30.0))),
                th * (1.0 - t2 * (1.0 / 6.0) * (1.0 - t2 * (1.0 / 20.0))),
            )
        } else {
            (th.cos(), th.sin())
        }
    }

    /// A point `(x, y)` seen at beam `beam` from the vehicle frame of that instant, in the
    /// vehicle frame of the first beam.
    pub fn place(&self, beam: usize, x: f64, y: f64) -> (f64, f64) {
        let m = self.motion(beam);
        let (c, s) = self.rotation(beam);
        (m.x + c * x - s * y, m.y + s * x + c * y)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_series_agree_with_the_exponential() {
        let sweep = Sweep { twist: Twist2 { vx: 1.2, vy: -0.3, omega: 0.9 }, time_increment: 30e-3 / 540.0 };
        for beam in [0, 1, 270, 540] {
            let (exact, series) = (sweep.twist.motion(beam as f64 * sweep.time_increment), sweep.motion(beam));
            assert!((exact.x - series.x).abs() < 1e-12 && (exact.y - series.y).abs() < 1e-12, "{beam}");
            let (c, s) = sweep.rotation(beam);
            assert!((c - exact.theta.cos()).abs() < 1e-12 && (s - exact.theta.sin()).abs() < 1e-12);
        }
        // A fast spin uses the trigonometry.
        let fast = Sweep { twist: Twist2 { vx: 0.0, vy: 0.0, omega: 20.0 }, time_increment: 1e-4 };
        assert!((fast.motion(500).theta - 1.0).abs() < 1e-12 && (fast.rotation(500).0 - 1f64.cos()).abs() < 1e-12);
    }

    #[test]
    fn a_point_ahead_of_a_vehicle_driving_at_it_is_placed_where_it_is() {
        // 1 m/s towards a wall 5 m ahead: the last beam (30 ms later) reads 3 cm less, from 3 cm on.
        let sweep = Sweep { twist: Twist2 { vx: 1.0, vy: 0.0, omega: 0.0 }, time_increment: 0.03 / 540.0 };
        let (x, y) = sweep.place(540, 5.0 - 0.03, 0.0);
        assert!((x - 5.0).abs() < 1e-9 && y.abs() < 1e-12);
        assert!(Sweep::default().is_still());
        let mut scan = LaserScan { time_increment: f32::NAN, ..Default::default() };
        scan.header.vehicle_twist.vx = 1.0;
        assert!(Sweep::of(&scan).is_still(), "a corrupt time_increment is no motion");
    }
}
