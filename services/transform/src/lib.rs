//! Transform stage (seed §3, "transformed into the coordinate system of the vehicle"): turns the
//! valid beams of an own or foreign [`LaserScan`] into points of the ego vehicle frame.
//!
//! `p_ego = T_map←ego⁻¹ · T_map←vehicle · M(t_i) · T_vehicle←sensor · (r cos φ, r sin φ)`, with the
//! vehicle poses from the scan headers and `M(t_i)` the vehicle's motion from the first beam to
//! beam `i` ([`sweep`]: motion compensation by the header's twist). Invalid beams (NaN, ±∞, ≤ 0, below `range_min`, above
//! `range_max`) are skipped and counted by reason in [`PointScan::invalid`]; they never become points.
#![deny(missing_docs)]

pub mod align;
pub mod sweep;

pub use align::{AlignConfig, Alignment, MapAligner};
pub use sweep::Sweep;

use nalgebra::{Isometry2, Point2 as NPoint2, Vector2};
use swarm_schemas::{InvalidBeams, LaserScan, Point2, PointScan, Pose2, ScanPoint, MAX_BEAMS};

/// A scan that cannot be transformed at all.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum TransformError {
    /// The beam count field is beyond the fixed capacity (corrupt message).
    #[error("scan claims {claimed} beams, capacity is {MAX_BEAMS}")]
    TooManyBeams {
        /// Beam count found in the message.
        claimed: usize,
    },
    /// Angles or range limits are not usable.
    #[error("invalid scan geometry: angle_min {angle_min}, angle_increment {angle_increment}, range_min {range_min}, range_max {range_max}")]
    InvalidGeometry {
        /// Offending field values.
        angle_min: f32,
        /// Offending field values.
        angle_increment: f32,
        /// Offending field values.
        range_min: f32,
        /// Offending field values.
        range_max: f32,
    },
    /// A pose in the header is not finite.
    #[error("non-finite pose in the scan header or ego pose")]
    InvalidPose,
}

/// SE(2) isometry of a schema pose.
pub fn isometry(pose: &Pose2) -> Isometry2<f64> {
    Isometry2::new(Vector2::new(pose.x, pose.y), pose.theta)
}

/// Schema pose of an SE(2) isometry.
pub fn pose_of(iso: &Isometry2<f64>) -> Pose2 {
    Pose2::new(iso.translation.x, iso.translation.y, iso.rotation.angle())
}

fn finite(p: &Pose2) -> bool {
    p.x.is_finite() && p.y.is_finite() && p.theta.is_finite()
}

/// Classifies one range reading: true when it is a valid return, else counts its reason.
pub fn check_range(range: f32, range_min: f32, range_max: f32, counts: &mut InvalidBeams) -> bool {
    if range.is_nan() {
        counts.nan += 1;
    } else if range.is_infinite() {
        counts.infinite += 1;
    } else if range <= 0.0 {
        counts.non_positive += 1;
    } else if range < range_min {
        counts.below_min += 1;
    } else if range > range_max {
        counts.above_max += 1;
    } else {
        return true;
    }
    false
}

/// Transforms scans into the ego frame. Keeps a cos/sin table of the last scan geometry so the
/// per-scan work is one multiply-add per beam; the table is allocated once, at construction.
pub struct ScanTransformer {
    table: Vec<(f64, f64)>,
    table_key: (f32, f32, usize),
    /// Scan-to-map alignment of each scan's vehicle pose; none without a map.
    aligner: Option<MapAligner>,
    /// The last alignment and the scan it was for (vehicle, sensor, sequence, stamp).
    last: Option<((u32, u32, u64, i64), Alignment)>,
}

impl Default for ScanTransformer {
    fn default() -> Self {
        Self::new()
    }
}

impl ScanTransformer {
    /// A transformer with room for [`MAX_BEAMS`] beams.
    pub fn new() -> Self {
        Self { table: Vec::with_capacity(MAX_BEAMS), table_key: (f32::NAN, f32::NAN, 0), aligner: None, last: None }
    }

    /// Aligns every scan's vehicle pose to the map `segments` `[x0, y0, x1, y1]` (map frame)
    /// before transforming it ([`align`]); no segments or `enabled = false`: the header's pose.
    pub fn set_map(&mut self, segments: &[[f64; 4]], config: AlignConfig) {
        let aligner = MapAligner::new(segments, config);
        self.aligner = (config.enabled && !aligner.is_empty()).then_some(aligner);
        self.last = None;
    }

    /// Whether scans are aligned to a map.
    pub fn aligns(&self) -> bool {
        self.aligner.is_some()
    }

    /// The alignment of the last scan asked for, if it was aligned.
    pub fn last_alignment(&self) -> Option<Alignment> {
        self.last.map(|(_, a)| a)
    }

    /// The map pose of the vehicle that took `scan`: the header's, aligned to the map when one
    /// is set (computed once per scan). A caller transforming the ego's scans into their own
    /// frame passes this as the ego pose.
    pub fn vehicle_pose(&mut self, scan: &LaserScan) -> Pose2 {
        let h = &scan.header;
        if self.aligner.is_none() {
            return h.vehicle_pose;
        }
        let key = (h.vehicle_id, h.sensor_id, h.sequence, h.stamp.ns);
        if let Some((k, a)) = self.last {
            if k == key {
                return a.pose;
            }
        }
        if !scan.ranges.is_consistent() || !finite(&h.vehicle_pose) || !finite(&h.sensor_mount) {
            return h.vehicle_pose; // transform refuses it
        }
        let ranges = scan.ranges.as_slice();
        self.prepare_table(scan.angle_min, scan.angle_increment, ranges.len());
        let (min, max) = (scan.range_min, scan.range_max);
        let mut skipped = InvalidBeams::default(); // transform counts them
        let beams = ranges
            .iter()
            .zip(self.table.iter())
            .enumerate()
            .filter(|&(_, (&r, _))| check_range(r, min, max, &mut skipped))
            .map(|(i, (&r, &(c, s)))| (i, r as f64, c, s));
        let Some(aligner) = self.aligner.as_mut() else { return h.vehicle_pose };
        let a = aligner.align(&h.vehicle_pose, &h.sensor_mount, &Sweep::of(scan), beams);
        self.last = Some((key, a));
        a.pose
    }

    /// Writes the valid beams of `scan` as points of the frame of vehicle `ego_vehicle`, whose map
    /// pose is `ego_pose`, into `out` (overwritten).
    pub fn transform(
        &mut self,
        scan: &LaserScan,
        ego_vehicle: u32,
        ego_pose: &Pose2,
        out: &mut PointScan,
    ) -> Result<(), TransformError> {
        if !scan.ranges.is_consistent() {
            return Err(TransformError::TooManyBeams { claimed: scan.ranges.len() });
        }
        // Angles of one turn around the sensor, give or take a turn (ROS allows either sign of
        // the increment); beyond that a field is corrupt, not a scanner's.
        let turn = std::f32::consts::TAU;
        let last_angle = scan.angle_min + scan.angle_increment * scan.ranges.len().saturating_sub(1) as f32;
        let geometry_ok = scan.angle_min.is_finite()
            && scan.angle_min.abs() <= turn
            && scan.angle_increment.is_finite()
            && scan.angle_increment != 0.0
            && scan.angle_increment.abs() <= turn
            && last_angle.abs() <= 2.0 * turn
            && scan.range_min.is_finite()
            && scan.range_min >= 0.0
            && scan.range_max.is_finite()
            && scan.range_max > scan.range_min;
        if !geometry_ok {
            return Err(TransformError::InvalidGeometry {
                angle_min: scan.angle_min,
                angle_increment: scan.angle_increment,
                range_min: scan.range_min,
                range_max: scan.range_max,
            });
        }
        let h = &scan.header;
        if !finite(&h.vehicle_pose) || !finite(&h.sensor_mount) || !finite(ego_pose) {
            return Err(TransformError::InvalidPose);
        }
        let ranges = scan.ranges.as_slice();
        self.prepare_table(scan.angle_min, scan.angle_increment, ranges.len());

        let vehicle_pose = self.vehicle_pose(scan);
        let vehicle_in_ego = isometry(ego_pose).inverse() * isometry(&vehicle_pose);
        let sensor_in_ego = vehicle_in_ego * isometry(&h.sensor_mount);
        let sweep = Sweep::of(scan);
        out.header = *h;
        out.frame_vehicle_id = ego_vehicle;
        out.frame_pose = *ego_pose;
        out.beam_count = ranges.len() as u32;
        out.sensor_pose = pose_of(&sensor_in_ego);
        out.angle_min = scan.angle_min;
        // Downstream stages model beam `i` as a ray from `sensor_pose` (the first beam's) at
        // `angle_min + i × angle_increment`. A vehicle turning during the sweep turns the beams
        // with it, so the world's spacing between beams is the mirror's plus the turn per beam.
        out.angle_increment = if sweep.is_still() {
            scan.angle_increment
        } else {
            (scan.angle_increment as f64 + sweep.twist.omega * sweep.time_increment) as f32
        };
        let (origin_x, origin_y) = (out.sensor_pose.x, out.sensor_pose.y);
        let (mount_cos, mount_sin) = (h.sensor_mount.theta.cos(), h.sensor_mount.theta.sin());
        out.range_max = scan.range_max;
        out.invalid = InvalidBeams::default();
        out.points.clear();
        for (beam, (&range, &(c, s))) in ranges.iter().zip(self.table.iter()).enumerate() {
            if !check_range(range, scan.range_min, scan.range_max, &mut out.invalid) {
                continue;
            }
            let r = range as f64;
            let (p, range) = if sweep.is_still() {
                (sensor_in_ego * NPoint2::new(r * c, r * s), range)
            } else {
                let (u, v) = (r * c, r * s);
                let (x, y) = (h.sensor_mount.x + mount_cos * u - mount_sin * v, h.sensor_mount.y + mount_sin * u + mount_cos * v);
                let (turn_cos, turn_sin) = sweep.rotation(beam);
                let m = sweep.motion(beam);
                let (x, y) = (m.x + turn_cos * x - turn_sin * y, m.y + turn_sin * x + turn_cos * y);
                let p = vehicle_in_ego * NPoint2::new(x, y);
                // Placed where the beam met the surface. Its range is given from the first beam's
                // origin (`sensor_pose`), from where later stages draw its ray: the verifier draws
                // it through the point (`swarm_detect`), so the ray ends on the return; the part
                // nearer the sensor is off by at most the sweep's travel (3 cm at 1 m/s).
                (p, ((p.x - origin_x).hypot(p.y - origin_y)) as f32)
            };
            // Cannot overflow: at most `ranges.len() ≤ MAX_BEAMS` points.
            let _ = out.points.push(ScanPoint {
                position: Point2::new(p.x as f32, p.y as f32),
                range,
                beam: beam as u16,
                reserved: 0,
            });
        }
        Ok(())
    }

    fn prepare_table(&mut self, angle_min: f32, increment: f32, beams: usize) {
        let key = (angle_min, increment, beams);
        if self.table_key == key {
            return;
        }
        self.table.clear();
        for i in 0..beams {
            let a = angle_min as f64 + i as f64 * increment as f64;
            self.table.push((a.cos(), a.sin()));
        }
        self.table_key = key;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scan(ranges: &[f32]) -> LaserScan {
        let mut s = LaserScan {
            angle_min: -std::f32::consts::FRAC_PI_2,
            angle_increment: std::f32::consts::FRAC_PI_2,
            range_min: 0.05,
            range_max: 30.0,
            ..Default::default()
        };
        s.ranges.copy_from_slice(ranges).unwrap();
        s
    }

    #[test]
    fn own_scan_applies_the_mount_pose() {
        let mut s = scan(&[1.0, 2.0, 3.0]);
        s.header.sensor_mount = Pose2::new(0.3, 0.0, 0.0);
        s.header.vehicle_pose = Pose2::new(5.0, 5.0, 1.0);
        let mut out = PointScan::default();
        ScanTransformer::new().transform(&s, 0, &Pose2::new(5.0, 5.0, 1.0), &mut out).unwrap();
        let p: Vec<_> = out.points.iter().map(|p| (p.position.x, p.position.y)).collect();
        assert!((p[0].0 - 0.3).abs() < 1e-5 && (p[0].1 + 1.0).abs() < 1e-5);
        assert!((p[1].0 - 2.3).abs() < 1e-5 && p[1].1.abs() < 1e-5);
        assert!((p[2].0 - 0.3).abs() < 1e-5 && (p[2].1 - 3.0).abs() < 1e-5);
    }

    #[test]
    fn foreign_scan_lands_in_the_ego_frame() {
        // Foreign vehicle 4 m ahead of the ego, facing it; its beam straight ahead hits a point
        // 1 m in front of it, i.e. 3 m ahead of the ego.
        let mut s = scan(&[9.0, 1.0, 9.0]);
        s.header.vehicle_pose = Pose2::new(4.0, 0.0, std::f64::consts::PI);
        let mut out = PointScan::default();
        ScanTransformer::new().transform(&s, 7, &Pose2::default(), &mut out).unwrap();
        assert_eq!(out.frame_vehicle_id, 7);
        let p = out.points[1].position;
        assert!((p.x - 3.0).abs() < 1e-5 && p.y.abs() < 1e-5, "{p:?}");
        assert!((out.sensor_pose.x - 4.0).abs() < 1e-9);
    }

    #[test]
    fn invalid_beams_are_skipped_and_counted() {
        let s = scan(&[f32::NAN, f32::INFINITY, -1.0, 0.0, 0.01, 31.0, 2.0]);
        let mut out = PointScan::default();
        let mut s2 = s;
        s2.angle_increment = 0.1;
        ScanTransformer::new().transform(&s2, 0, &Pose2::default(), &mut out).unwrap();
        assert_eq!(out.points.len(), 1);
        assert_eq!(out.points[0].beam, 6);
        let i = out.invalid;
        assert_eq!((i.nan, i.infinite, i.non_positive, i.below_min, i.above_max), (1, 1, 2, 1, 1));
        assert_eq!(out.beam_count, 7);
    }

    #[test]
    fn empty_scan_and_bad_geometry() {
        let mut out = PointScan::default();
        let mut t = ScanTransformer::new();
        t.transform(&scan(&[]), 0, &Pose2::default(), &mut out).unwrap();
        assert!(out.points.is_empty());
        let mut bad = scan(&[1.0]);
        bad.angle_increment = f32::NAN;
        assert!(matches!(t.transform(&bad, 0, &Pose2::default(), &mut out), Err(TransformError::InvalidGeometry { .. })));
        // Finite but no scanner's (found by fuzzing: the verifier then spun on the angle).
        for (angle_min, increment) in [(-3.27e37, 0.0087), (0.0, 7.0), (6.0, 0.5)] {
            let mut far = scan(&[1.0; 40]);
            (far.angle_min, far.angle_increment) = (angle_min, increment);
            let r = t.transform(&far, 0, &Pose2::default(), &mut out);
            assert!(matches!(r, Err(TransformError::InvalidGeometry { .. })), "{angle_min} {increment}: {r:?}");
        }
        let mut bad_pose = scan(&[1.0]);
        bad_pose.header.vehicle_pose.x = f64::NAN;
        assert_eq!(t.transform(&bad_pose, 0, &Pose2::default(), &mut out), Err(TransformError::InvalidPose));
    }
}
