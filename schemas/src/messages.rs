//! The messages. Grouped in one file because they form one vocabulary; each type is small.

use iceoryx2_bb_derive_macros::ZeroCopySend;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;
use serde::{Deserialize, Serialize};

use crate::{
    FixedVec, MAX_BEAMS, MAX_CANDIDATES, MAX_CONTRIBUTORS, MAX_DETECTIONS, MAX_LINES, MAX_PEERS, MAX_STRUCTURES, MAX_TRACKS,
};

/// A pose in the plane: position (m) and heading (rad, counter-clockwise from x).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, ZeroCopySend, bytemuck::AnyBitPattern)]
pub struct Pose2 {
    /// x (m).
    pub x: f64,
    /// y (m).
    pub y: f64,
    /// Heading (rad).
    pub theta: f64,
}

impl Pose2 {
    /// A pose from its parts.
    pub const fn new(x: f64, y: f64, theta: f64) -> Self {
        Self { x, y, theta }
    }

    /// `self ⊕ other`: `other` (given in this pose's frame) in the frame this pose is in.
    pub fn compose(&self, other: &Pose2) -> Pose2 {
        let (c, s) = (self.theta.cos(), self.theta.sin());
        Pose2::new(self.x + c * other.x - s * other.y, self.y + s * other.x + c * other.y, wrap_angle(self.theta + other.theta))
    }

    /// The inverse pose: `p.inverse().compose(&p)` is the identity.
    pub fn inverse(&self) -> Pose2 {
        let (c, s) = (self.theta.cos(), self.theta.sin());
        Pose2::new(-c * self.x - s * self.y, s * self.x - c * self.y, wrap_angle(-self.theta))
    }

    /// `self⁻¹ ⊕ other`: `other` seen from this pose.
    pub fn between(&self, other: &Pose2) -> Pose2 {
        self.inverse().compose(other)
    }

    /// A point of this pose's frame in the frame this pose is in.
    pub fn apply(&self, x: f64, y: f64) -> (f64, f64) {
        let (c, s) = (self.theta.cos(), self.theta.sin());
        (self.x + c * x - s * y, self.y + s * x + c * y)
    }

    /// Whether every part is finite.
    pub fn is_finite(&self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.theta.is_finite()
    }
}

/// An angle in (−π, π].
pub fn wrap_angle(a: f64) -> f64 {
    let t = a.rem_euclid(std::f64::consts::TAU);
    if t > std::f64::consts::PI {
        t - std::f64::consts::TAU
    } else {
        t
    }
}

/// A point in the plane (m); `f32` is ample for scan geometry within a few hundred metres.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, ZeroCopySend, bytemuck::AnyBitPattern)]
pub struct Point2 {
    /// x (m).
    pub x: f32,
    /// y (m).
    pub y: f32,
}

impl Point2 {
    /// A point from its coordinates.
    pub const fn new(x: f32, y: f32) -> Self {
        Self { x, y }
    }
}

/// The host's `CLOCK_REALTIME` in Unix nanoseconds: the one reading of "now" that fleet time
/// (and every stamp before the clock service corrects it) starts from. 0 before 1970.
pub fn host_now_ns() -> i64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as i64)
}

/// An instant in fleet time: nanoseconds since the fleet epoch (Unix epoch when the master is
/// disciplined to UTC) and a bound on its error: the true instant lies in `ns ± error_bound_ns`.
///
/// Part of that bound can be the error of the fleet's master itself (after a failover, the new
/// master carries on the time it held as a follower, and its bound with it). Every vehicle that
/// follows the same master shares that part, so it cancels between two of their stamps:
/// [`FleetStamp::relative_bound_ns`] leaves it out when both stamps name the same master reign.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, ZeroCopySend, bytemuck::AnyBitPattern)]
pub struct FleetStamp {
    /// Fleet time (ns).
    pub ns: i64,
    /// Error bound (ns, ≥ 0). `i64::MAX` means "not synchronised".
    pub error_bound_ns: i64,
    /// The part of `error_bound_ns` that is the master's own bound (ns; 0 when none is known).
    pub master_bound_ns: i64,
    /// The master reign this stamp's time descends from ([`master_reign`]); 0: not known, and
    /// then nothing cancels.
    pub master_reign: u64,
}

/// The reign of a master: its vehicle id and the whole fleet second its reign began (seconds,
/// so that it travels exactly in an NTP reference timestamp). A vehicle's reigns are seconds
/// apart (a new one needs a failover or a reboot), so two reigns never share a value.
pub fn master_reign(master_vehicle: u16, began_fleet_s: i64) -> u64 {
    ((master_vehicle as u64 + 1) << 48) | (began_fleet_s.max(0) as u64 & ((1 << 48) - 1))
}

/// The master vehicle of a reign ([`master_reign`]); `None` for 0 (no reign known).
pub fn reign_master(reign: u64) -> Option<u16> {
    ((reign >> 48) as u16).checked_sub(1)
}

impl FleetStamp {
    /// Error bound of a stamp taken without any synchronisation.
    pub const UNSYNCHRONISED: i64 = i64::MAX;

    /// A stamp with no known master share.
    pub const fn new(ns: i64, error_bound_ns: i64) -> Self {
        Self { ns, error_bound_ns, master_bound_ns: 0, master_reign: 0 }
    }

    /// True when the clock that took this stamp was synchronised.
    pub fn is_synchronised(&self) -> bool {
        self.error_bound_ns >= 0 && self.error_bound_ns != Self::UNSYNCHRONISED
    }

    /// The part of the bound that is this vehicle's own (the whole bound when no master share
    /// is known).
    pub fn own_bound_ns(&self) -> i64 {
        self.error_bound_ns.saturating_sub(self.master_share_ns())
    }

    /// The master's share, within 0 … the bound (a larger claim is taken as the whole bound).
    fn master_share_ns(&self) -> i64 {
        self.master_bound_ns.clamp(0, self.error_bound_ns.max(0))
    }

    /// A bound on the error of `other.ns − self.ns` as a time difference (both synchronised):
    /// the two bounds summed; for two stamps of the same master reign, their own parts summed
    /// and the change of the master's bound between them (its error moves at most that much),
    /// since the master's error is in both and cancels.
    pub fn relative_bound_ns(&self, other: &FleetStamp) -> i64 {
        if self.master_reign != 0 && self.master_reign == other.master_reign {
            let moved = self.master_share_ns().abs_diff(other.master_share_ns()).min(i64::MAX as u64) as i64;
            self.own_bound_ns().saturating_add(other.own_bound_ns()).saturating_add(moved)
        } else {
            self.error_bound_ns.saturating_add(other.error_bound_ns)
        }
    }
}

/// Header carried by every sensor-derived message.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, ZeroCopySend, bytemuck::AnyBitPattern)]
pub struct Header {
    /// Vehicle that acquired the data.
    pub vehicle_id: u32,
    /// Sensor on that vehicle.
    pub sensor_id: u32,
    /// Per-sensor sequence number, incremented by one per scan.
    pub sequence: u64,
    /// Acquisition instant in fleet time: the first beam's (every source: `sim` its simulated
    /// instant, `s300` per telegram from its arrival back over wire time and sweep, `file` the
    /// tick back over the sweep, `mcap` the recorded stamp shifted to the replay's start).
    pub stamp: FleetStamp,
    /// Sensor mount pose in the vehicle frame.
    pub sensor_mount: Pose2,
    /// Vehicle pose in the map frame at the first beam (from localisation).
    pub vehicle_pose: Pose2,
    /// Vehicle velocity in its own frame at the first beam: beam `i` was taken
    /// `i × time_increment` later, from the pose this twist moves the vehicle to (deskew).
    pub vehicle_twist: Twist2,
    /// Covariance of `vehicle_pose` (x, y, θ; row-major; m², m·rad, rad²).
    pub pose_covariance: [f64; 9],
    /// [`LocalisationState`] of `vehicle_pose` as `u8` (0: not stated).
    pub localisation: u8,
    /// [`PoseSource`] of `vehicle_pose` as `u8`.
    pub pose_source: u8,
    /// Padding, always 0.
    pub reserved: [u8; 6],
}

/// The covariance of a pose nobody knows: (1000 km)² and (1000 rad)² on the diagonal — finite,
/// so that it survives JSON (which has no infinity), and beyond every bound.
pub const UNKNOWN_POSE_COVARIANCE: [f64; 9] = [1e12, 0.0, 0.0, 0.0, 1e12, 0.0, 0.0, 0.0, 1e6];

impl Header {
    /// Largest standard deviation of the position in `pose_covariance` (m): the square root of
    /// the covariance's larger eigenvalue; `f64::INFINITY` when it is not finite.
    pub fn position_sigma(&self) -> f64 {
        position_sigma(&self.pose_covariance)
    }
}

/// Largest standard deviation of the position of a row-major (x, y, θ) covariance (m).
pub fn position_sigma(c: &[f64; 9]) -> f64 {
    let (a, b, d) = (c[0], 0.5 * (c[1] + c[3]), c[4]);
    if !(a.is_finite() && b.is_finite() && d.is_finite()) {
        return f64::INFINITY;
    }
    let mean = 0.5 * (a + d);
    let spread = (0.25 * (a - d) * (a - d) + b * b).sqrt();
    (mean + spread).max(0.0).sqrt()
}

/// A velocity in the plane, in the moving body's own frame (REP 103: x forward, y left).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, ZeroCopySend, bytemuck::AnyBitPattern)]
pub struct Twist2 {
    /// Forward speed (m/s).
    pub vx: f64,
    /// Leftward speed (m/s).
    pub vy: f64,
    /// Yaw rate (rad/s, counter-clockwise).
    pub omega: f64,
}

impl Twist2 {
    /// The motion over `dt` seconds at this constant twist (the SE(2) exponential), as a pose
    /// in the body frame at the start.
    pub fn motion(&self, dt: f64) -> Pose2 {
        let th = self.omega * dt;
        let (dx, dy) = (self.vx * dt, self.vy * dt);
        // sin(θ)/θ and (1 − cos θ)/θ, by their series near 0.
        let (a, b) = if th.abs() < 1e-6 { (1.0 - th * th / 6.0, th / 2.0) } else { (th.sin() / th, (1.0 - th.cos()) / th) };
        Pose2::new(a * dx - b * dy, b * dx + a * dy, th)
    }

    /// The constant twist that moves by `motion` (body frame at the start) in `dt` seconds: the
    /// inverse of [`Twist2::motion`] (the SE(2) logarithm).
    pub fn from_motion(motion: &Pose2, dt: f64) -> Twist2 {
        let th = motion.theta;
        let (a, b) = if th.abs() < 1e-6 { (1.0 - th * th / 6.0, th / 2.0) } else { (th.sin() / th, (1.0 - th.cos()) / th) };
        let det = a * a + b * b;
        let (ux, uy) = ((a * motion.x + b * motion.y) / det, (-b * motion.x + a * motion.y) / det);
        Twist2 { vx: ux / dt, vy: uy / dt, omega: th / dt }
    }

    /// Whether every part is finite.
    pub fn is_finite(&self) -> bool {
        self.vx.is_finite() && self.vy.is_finite() && self.omega.is_finite()
    }
}

/// How far a vehicle's localisation has come.
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum LocalisationState {
    /// Nothing stated (a source without localisation, a recording from before it existed).
    Unknown = 0,
    /// Starting: no match against the map confirmed the pose yet.
    Initialising = 1,
    /// The pose follows the map.
    Tracking = 2,
    /// The scans no longer fit the map around the pose: the pose must not be used.
    Lost = 3,
}

impl LocalisationState {
    /// Decodes the wire value.
    pub fn from_u8(value: u8) -> Option<Self> {
        match value {
            0 => Some(Self::Unknown),
            1 => Some(Self::Initialising),
            2 => Some(Self::Tracking),
            3 => Some(Self::Lost),
            _ => None,
        }
    }
}

/// Where a vehicle pose comes from.
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum PoseSource {
    /// Not stated.
    Unknown = 0,
    /// The simulator's truth (`--truth-poses`, a simulated scanner without localisation).
    SimulatorTruth = 1,
    /// This project's localisation stage (scan-to-map matching on odometry).
    Localisation = 2,
    /// Odometry alone, dead reckoning from the last estimate.
    Odometry = 3,
    /// A plug-in: the vehicle's own localisation.
    External = 4,
}

impl PoseSource {
    /// Decodes the wire value.
    pub fn from_u8(value: u8) -> Option<Self> {
        match value {
            0 => Some(Self::Unknown),
            1 => Some(Self::SimulatorTruth),
            2 => Some(Self::Localisation),
            3 => Some(Self::Odometry),
            4 => Some(Self::External),
            _ => None,
        }
    }
}

/// Wheel odometry of one vehicle (`nav_msgs/Odometry` style): the pose integrated from the
/// wheels in the odometry frame (its origin where odometry started), the velocity, and the
/// covariance of the motion since the previous message.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, ZeroCopySend, bytemuck::AnyBitPattern)]
#[type_name("swarm::Odometry")]
pub struct Odometry {
    /// Vehicle.
    pub vehicle_id: u32,
    /// Padding, always 0.
    pub reserved: u32,
    /// Per-vehicle sequence number, incremented by one per message.
    pub sequence: u64,
    /// Instant of the reading in fleet time.
    pub stamp: FleetStamp,
    /// Pose in the odometry frame (dead reckoning since the start).
    pub pose: Pose2,
    /// Velocity in the vehicle frame.
    pub twist: Twist2,
    /// Covariance (x, y, θ; row-major) of the motion since the previous message, in the vehicle
    /// frame of the previous message.
    pub increment_covariance: [f64; 9],
}

/// A vehicle's map pose as its localisation estimates it (`geometry_msgs/PoseWithCovarianceStamped`
/// plus the localisation's state).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, ZeroCopySend, bytemuck::AnyBitPattern)]
#[type_name("swarm::VehiclePose")]
pub struct VehiclePose {
    /// Vehicle.
    pub vehicle_id: u32,
    /// [`LocalisationState`] as `u8`.
    pub state: u8,
    /// [`PoseSource`] as `u8`.
    pub source: u8,
    /// Padding, always 0.
    pub reserved: [u8; 2],
    /// Instant the pose holds for (the first beam of the scan it was matched with).
    pub stamp: FleetStamp,
    /// Sequence number of that scan (0 when not from a scan).
    pub scan_sequence: u64,
    /// Map pose.
    pub pose: Pose2,
    /// Covariance (x, y, θ; row-major).
    pub covariance: [f64; 9],
    /// Velocity in the vehicle frame (from odometry).
    pub twist: Twist2,
    /// Share of the used beams that lay on the map after the match (0–1): the match quality.
    pub match_share: f32,
    /// Beams matched.
    pub matched: u32,
}

/// Flag bits per beam in [`LaserScan::flags`] (SICK S300 distance-word bits 13–15).
pub mod beam_flags {
    /// Retro-reflector seen.
    pub const REFLECTOR: u8 = 1 << 0;
    /// Inside the warning field.
    pub const WARNING_FIELD: u8 = 1 << 1;
    /// Inside the protective field.
    pub const PROTECTIVE_FIELD: u8 = 1 << 2;
}

/// A planar laser scan, `sensor_msgs/LaserScan` style. Beam `i` points at
/// `angle_min + i·angle_increment` in the sensor frame. A range that is NaN, infinite, below
/// `range_min` or above `range_max` is "no valid return" and is skipped (and counted) downstream.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, ZeroCopySend, bytemuck::AnyBitPattern)]
#[type_name("swarm::LaserScan")]
pub struct LaserScan {
    /// Origin of the data.
    pub header: Header,
    /// Angle of the first beam (rad).
    pub angle_min: f32,
    /// Angle between beams (rad).
    pub angle_increment: f32,
    /// Time between beams (s).
    pub time_increment: f32,
    /// Time between scans (s).
    pub scan_time: f32,
    /// Smallest valid range (m).
    pub range_min: f32,
    /// Largest valid range (m).
    pub range_max: f32,
    /// Ranges (m).
    pub ranges: FixedVec<f32, MAX_BEAMS>,
    /// Intensities, empty when the sensor reports none.
    pub intensities: FixedVec<f32, MAX_BEAMS>,
    /// Per-beam [`beam_flags`], empty when the sensor reports none.
    pub flags: FixedVec<u8, MAX_BEAMS>,
}

impl LaserScan {
    /// Angle (rad) of beam `index` in the sensor frame.
    pub fn beam_angle(&self, index: usize) -> f32 {
        self.angle_min + index as f32 * self.angle_increment
    }
}

/// Counts of beams that were not turned into points, by reason.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, ZeroCopySend, bytemuck::AnyBitPattern)]
pub struct InvalidBeams {
    /// NaN ranges.
    pub nan: u32,
    /// ±∞ ranges (no return).
    pub infinite: u32,
    /// Zero or negative ranges (many scanners' "no return").
    pub non_positive: u32,
    /// Positive but below `range_min`.
    pub below_min: u32,
    /// Above `range_max`.
    pub above_max: u32,
}

impl InvalidBeams {
    /// Sum over all reasons.
    pub fn total(&self) -> u32 {
        self.nan + self.infinite + self.non_positive + self.below_min + self.above_max
    }

    /// Adds `other` to `self`.
    pub fn add(&mut self, other: &InvalidBeams) {
        self.nan += other.nan;
        self.infinite += other.infinite;
        self.non_positive += other.non_positive;
        self.below_min += other.below_min;
        self.above_max += other.above_max;
    }
}

/// One valid beam turned into a point of a target frame.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, ZeroCopySend, bytemuck::AnyBitPattern)]
pub struct ScanPoint {
    /// Position in the target frame (m).
    pub position: Point2,
    /// Range from the scan's `sensor_pose` (m): the measured range, or with motion compensation
    /// the distance from the first beam's origin to where the beam met the surface.
    pub range: f32,
    /// Beam index in the source scan; a jump in consecutive indices marks skipped beams.
    pub beam: u16,
    /// Padding, always 0.
    pub reserved: u16,
}

/// A scan's valid beams as points in the frame of vehicle `frame_vehicle_id` (the ego vehicle).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, ZeroCopySend, bytemuck::AnyBitPattern)]
#[type_name("swarm::PointScan")]
pub struct PointScan {
    /// Header of the source scan.
    pub header: Header,
    /// Vehicle whose frame the points are in.
    pub frame_vehicle_id: u32,
    /// Beams in the source scan.
    pub beam_count: u32,
    /// Map pose of the target frame (the ego vehicle's pose it was transformed with), so that
    /// data can be re-based onto the ego pose of another instant.
    pub frame_pose: Pose2,
    /// Sensor pose in the target frame, at the first beam (the origin every beam's ray is drawn
    /// from; a moving vehicle's later beams left from up to its sweep's travel further on).
    pub sensor_pose: Pose2,
    /// Angle of the source scan's first beam in the sensor frame (rad).
    pub angle_min: f32,
    /// Angle between beams (rad).
    pub angle_increment: f32,
    /// Largest valid range of the source scan (m).
    pub range_max: f32,
    /// Beams skipped, by reason.
    pub invalid: InvalidBeams,
    /// The valid points, in beam order.
    pub points: FixedVec<ScanPoint, MAX_BEAMS>,
}

/// A straight line fitted to consecutive points of one segment (cluster).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, ZeroCopySend, bytemuck::AnyBitPattern)]
pub struct LineSegment {
    /// First end point (projection of the first point on the fitted line).
    pub start: Point2,
    /// Second end point.
    pub end: Point2,
    /// Index of the first point in [`PointScan::points`].
    pub first_point: u16,
    /// Index of the last point (inclusive).
    pub last_point: u16,
    /// Segment (cluster) this line belongs to.
    pub segment: u16,
    /// Padding, always 0.
    pub reserved: u16,
    /// Root mean square orthogonal distance of the points to the line (m).
    pub rms: f32,
}

impl LineSegment {
    /// Length (m).
    pub fn length(&self) -> f32 {
        ((self.end.x - self.start.x).powi(2) + (self.end.y - self.start.y).powi(2)).sqrt()
    }

    /// Number of points the line was fitted to.
    pub fn point_count(&self) -> usize {
        (self.last_point as usize + 1).saturating_sub(self.first_point as usize)
    }
}

/// A contiguous run of points between two breakpoints.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, ZeroCopySend, bytemuck::AnyBitPattern)]
pub struct SegmentRange {
    /// Index of the first point.
    pub first_point: u16,
    /// Index of the last point (inclusive).
    pub last_point: u16,
}

/// Line extraction result of one scan.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, ZeroCopySend, bytemuck::AnyBitPattern)]
#[type_name("swarm::LineScan")]
pub struct LineScan {
    /// Header of the source scan.
    pub header: Header,
    /// Vehicle whose frame the lines are in.
    pub frame_vehicle_id: u32,
    /// Padding, always 0.
    pub reserved: u32,
    /// Map pose of the target frame.
    pub frame_pose: Pose2,
    /// Sensor pose in the target frame, at the first beam (the origin every beam's ray is drawn
    /// from; a moving vehicle's later beams left from up to its sweep's travel further on).
    pub sensor_pose: Pose2,
    /// Segments (clusters) between breakpoints.
    pub segments: FixedVec<SegmentRange, MAX_LINES>,
    /// Fitted lines.
    pub lines: FixedVec<LineSegment, MAX_LINES>,
}

/// Which geometric evidence produced a candidate.
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum CandidateShape {
    /// One line matching a full side.
    SingleSide = 0,
    /// Two roughly perpendicular lines meeting in a convex corner.
    LShape = 1,
    /// One line with one free end, cut by the field of view at the other: anchored at the free end.
    PartialSide = 2,
    /// One line with one free end, cut by an occluder at the other: anchored at the free end.
    OccludedSide = 3,
}

impl CandidateShape {
    /// Decodes the wire value.
    pub fn from_u8(value: u8) -> Option<Self> {
        match value {
            0 => Some(Self::SingleSide),
            1 => Some(Self::LShape),
            2 => Some(Self::PartialSide),
            3 => Some(Self::OccludedSide),
            _ => None,
        }
    }
}

/// A possible vehicle (seed §3.3: generous; wrong ones are expected and removed by verification).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, ZeroCopySend, bytemuck::AnyBitPattern)]
pub struct VehicleCandidate {
    /// Centre and heading of the footprint in the target frame.
    pub pose: Pose2,
    /// Footprint length along the heading (m).
    pub length: f32,
    /// Footprint width (m).
    pub width: f32,
    /// 1 when the footprint is the loaded outline, 0 for unloaded.
    pub loaded: u8,
    /// [`CandidateShape`] as `u8`.
    pub shape: u8,
    /// Padding, always 0.
    pub reserved: u16,
    /// Vehicle whose scan produced the candidate.
    pub source_vehicle: u32,
    /// Lines (indices into the source [`LineScan`]) the candidate was built from; the second is
    /// `u16::MAX` for a single side.
    pub lines: [u16; 2],
    /// Standard deviation of the position (m), from the line fit.
    pub position_sigma: f32,
    /// Standard deviation of the heading (rad), from the line fit.
    pub heading_sigma: f32,
    /// How well the length of the side seen fits this outline's side: the log-likelihood (≤ 0)
    /// of the length missing beyond its two free ends, against the length that beam spacing
    /// leaves unseen on average. 0: a perfect fit, or not judged (a side cut at one end, an
    /// L-shape). It tells a vehicle's 0.7 m side from a 0.6 m end where both are seen as one
    /// face of nine beams: the 0.6 m outline would need both corners right on the outermost
    /// returns.
    pub size_fit_log: f32,
}

/// All candidates from one scan.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, ZeroCopySend, bytemuck::AnyBitPattern)]
#[type_name("swarm::CandidateSet")]
pub struct CandidateSet {
    /// Header of the source scan.
    pub header: Header,
    /// Vehicle whose frame the candidates are in.
    pub frame_vehicle_id: u32,
    /// Padding, always 0.
    pub reserved: u32,
    /// Map pose of the target frame.
    pub frame_pose: Pose2,
    /// The candidates.
    pub candidates: FixedVec<VehicleCandidate, MAX_CANDIDATES>,
    /// Sides of the scan too long to belong to a vehicle (walls, racks, pallets), as joined
    /// across gaps: `first_point`/`last_point` span the side, `rms` is its lines' largest.
    /// Longest first when more were seen than fit.
    pub structures: FixedVec<LineSegment, MAX_STRUCTURES>,
}

/// A verified vehicle.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, ZeroCopySend, bytemuck::AnyBitPattern)]
pub struct Detection {
    /// Pose in the ego vehicle frame. Front and back look alike (seed §3.2): `theta` is only
    /// determined modulo π unless `heading_resolved` is 1.
    pub pose: Pose2,
    /// Pose in the map frame (ego vehicle pose composed with `pose`).
    pub map_pose: Pose2,
    /// Standard deviation of the position (m).
    pub position_sigma: f32,
    /// Standard deviation of the heading (rad).
    pub heading_sigma: f32,
    /// Identity feature in [0, 1] (seed §3.4): how well grid and beams support the vehicle.
    pub identity: f32,
    /// 1 when the loaded outline matched best.
    pub loaded: u8,
    /// 1 when front and back were told apart; 0 means `theta` is modulo π.
    pub heading_resolved: u8,
    /// Padding, always 0.
    pub reserved: u16,
    /// The ego tracker's track this detection updated or started ([`Track::id`]); 0: not
    /// tracked (a set the tracker has not seen, or a detection it refused).
    pub track_id: u32,
    /// Vehicles whose scans saw it.
    pub contributors: FixedVec<u32, MAX_CONTRIBUTORS>,
}

/// Detections for one ego scan.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, ZeroCopySend, bytemuck::AnyBitPattern)]
#[type_name("swarm::DetectionSet")]
pub struct DetectionSet {
    /// Header of the ego scan the detections belong to.
    pub header: Header,
    /// Foreign scans merged into the grid.
    pub merged_scans: u32,
    /// Padding, always 0.
    pub reserved: u32,
    /// The verified vehicles.
    pub detections: FixedVec<Detection, MAX_DETECTIONS>,
}

/// A tracked vehicle: one identity across frames and occlusions, its motion and how sure its
/// existence is.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, ZeroCopySend, bytemuck::AnyBitPattern)]
pub struct Track {
    /// Identity, stable while the track lives; never reused by this tracker.
    pub id: u32,
    /// 1 when front and back are told apart (by motion or by the detections); 0: `pose.theta`
    /// is modulo π.
    pub heading_resolved: u8,
    /// 1 when the loaded outline matched best at the last detection.
    pub loaded: u8,
    /// Scans in a row without a detection of it.
    pub missed: u16,
    /// Pose in the map frame, at the set's stamp.
    pub pose: Pose2,
    /// Velocity in the map frame (m/s).
    pub velocity_x: f64,
    /// … its y part (m/s).
    pub velocity_y: f64,
    /// Yaw rate (rad/s, counter-clockwise).
    pub yaw_rate: f64,
    /// Covariance of `[x, y, velocity_x, velocity_y]`, row-major (m², m²/s, m²/s²).
    pub covariance: [f64; 16],
    /// σ of the heading (rad).
    pub heading_sigma: f64,
    /// Probability that the vehicle exists (the existence model's).
    pub existence: f64,
    /// Seconds since the track began.
    pub age_s: f64,
    /// The peer whose object list last updated it ([`NOT_SHARED`]: only this vehicle's
    /// detections have).
    pub known_from: u32,
    /// The fleet member this track is, by that vehicle's own reports of its pose (the headers
    /// of the scans it shares); [`UNKNOWN_VEHICLE`]: a vehicle known only by perception.
    pub vehicle: u32,
}

impl Track {
    /// Position σ (m): the root of the mean of the x and y variances.
    pub fn position_sigma(&self) -> f64 {
        (0.5 * (self.covariance[0] + self.covariance[5])).max(0.0).sqrt()
    }
}

/// [`Track::known_from`] of a track no peer's object list has updated.
pub const NOT_SHARED: u32 = u32::MAX;

/// [`Track::vehicle`] of a track no fleet member has reported as itself.
pub const UNKNOWN_VEHICLE: u32 = u32::MAX;

/// The ego's tracks at one ego scan.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, ZeroCopySend, bytemuck::AnyBitPattern)]
#[type_name("swarm::TrackSet")]
pub struct TrackSet {
    /// Header of the ego scan whose detections last updated the tracks.
    pub header: Header,
    /// The tracks reported (existence at least the tracker's report threshold).
    pub tracks: FixedVec<Track, MAX_TRACKS>,
}

/// How close the ego is to meeting a tracked vehicle.
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
pub enum WarningLevel {
    /// No track enters the warning field or would touch the ego within the warning time.
    None = 0,
    /// A track enters the warning field, or would touch the ego within the stopping time plus
    /// the warning lead.
    Warning = 1,
    /// A track enters the protective field, or would touch the ego within its stopping time.
    Protective = 2,
}

impl WarningLevel {
    /// The level of a wire value; an unknown value is `None` (with [`CollisionWarning::level`]
    /// written only by [`WarningLevel`]s, it never is).
    pub fn from_wire(value: u8) -> Option<Self> {
        match value {
            0 => Some(Self::None),
            1 => Some(Self::Warning),
            2 => Some(Self::Protective),
            _ => None,
        }
    }
}

/// The ego's collision warning at one ego scan: its most severe track. Advisory only: the
/// vehicle's safety laser scanner stays the safety function.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, ZeroCopySend, bytemuck::AnyBitPattern)]
#[type_name("swarm::CollisionWarning")]
pub struct CollisionWarning {
    /// Header of the ego scan whose tracks were judged.
    pub header: Header,
    /// [`WarningLevel`] as its wire value.
    pub level: u8,
    /// Padding, always 0.
    pub reserved: [u8; 3],
    /// The track judged most severe (0: none).
    pub track_id: u32,
    /// Time until the two outlines would touch at their velocities (s); negative: not within
    /// the horizon.
    pub time_to_collision_s: f64,
    /// When the outlines come closest within the horizon (s from the stamp).
    pub closest_approach_s: f64,
    /// How close they come then (m; 0 when they touch).
    pub closest_approach_m: f64,
    /// Length of the protective field ahead of the ego at its speed (m).
    pub protective_length_m: f64,
    /// Length of the warning field (m).
    pub warning_length_m: f64,
    /// The ego's speed the fields are sized for (m/s): its filtered velocity's
    /// (`swarm_track::ego`), not the raw odometry twist.
    pub ego_speed: f64,
    /// Tracks judged.
    pub tracks: u32,
    /// Padding, always 0.
    pub reserved2: u32,
}

/// Synchronisation state of a vehicle clock.
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ClockStatus {
    /// No usable estimate.
    Unsynchronised = 0,
    /// Collecting samples; the estimate exists but is not yet trusted.
    Synchronising = 1,
    /// Tracking the master.
    Synchronised = 2,
    /// Master lost; extrapolating with a growing error bound.
    Holdover = 3,
}

impl ClockStatus {
    /// Decodes the wire value.
    pub fn from_u8(value: u8) -> Option<Self> {
        match value {
            0 => Some(Self::Unsynchronised),
            1 => Some(Self::Synchronising),
            2 => Some(Self::Synchronised),
            3 => Some(Self::Holdover),
            _ => None,
        }
    }
}

/// The clock service's estimate of `fleet time − local monotonic time`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, ZeroCopySend, bytemuck::AnyBitPattern)]
#[type_name("swarm::ClockState")]
pub struct ClockState {
    /// Vehicle the estimate belongs to.
    pub vehicle_id: u32,
    /// [`ClockStatus`] as `u8`.
    pub status: u8,
    /// Padding, always 0.
    pub reserved: [u8; 3],
    /// Local clock reading (ns) at which the estimate was made.
    pub local_reference_ns: i64,
    /// Offset (ns): fleet = local + offset at `local_reference_ns`.
    pub offset_ns: i64,
    /// Frequency error of the local clock (parts per billion): fleet advances `1 + drift·1e-9`
    /// times as fast as local.
    pub drift_ppb: f64,
    /// Error bound (ns) at `local_reference_ns`.
    pub error_bound_ns: i64,
    /// Growth of the error bound (ns per s) while no new sample arrives.
    pub bound_growth_ns_per_s: f64,
    /// The part of `error_bound_ns` that is the master's own bound (ns; see [`FleetStamp`]).
    pub master_bound_ns: i64,
    /// The master reign the estimate descends from ([`master_reign`]; 0: not known).
    pub master_reign: u64,
}

/// A stage's heartbeat and counters, published about once a second and on every change of
/// state; the supervisor watches it for liveness and `swarm status` shows it.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, ZeroCopySend, bytemuck::AnyBitPattern)]
#[type_name("swarm::StageStatus")]
pub struct StageStatus {
    /// Stage name, UTF-8, zero-padded.
    pub name: [u8; 32],
    /// Process id.
    pub pid: u32,
    /// Heartbeat counter, incremented per status message.
    pub beat: u32,
    /// Local monotonic time of this status (ns).
    pub monotonic_ns: i64,
    /// Messages received.
    pub messages_in: u64,
    /// Messages published.
    pub messages_out: u64,
    /// Input messages dropped (overflow, no match, late).
    pub dropped: u64,
    /// Input messages rejected as invalid (bad beams, bad geometry, corrupt telegrams, …).
    pub rejected: u64,
    /// Processing latency percentiles since start (ns): p50, p99, max.
    pub latency_ns: [u64; 3],
    /// Stage-specific counters (the merge gate: merged, too old, from the future, clock not
    /// synchronised, unknown vehicle; the scanner: bad telegrams, resynchronisations, …).
    pub counters: [u64; 8],
    /// Heap allocations of the process so far (0 when its binary does not count them): flat in
    /// steady state when the per-scan path allocates nothing.
    pub allocations: u64,
    /// Peak resident set size of the process (bytes): the most memory it has held.
    pub max_resident_bytes: u64,
}

impl StageStatus {
    /// The name as a string (invalid UTF-8 shows as `?`).
    pub fn name_str(&self) -> &str {
        let len = self.name.iter().position(|&b| b == 0).unwrap_or(self.name.len());
        core::str::from_utf8(&self.name[..len]).unwrap_or("?")
    }

    /// Sets the name, cut at 32 bytes on a character boundary.
    pub fn set_name(&mut self, name: &str) {
        self.name = [0; 32];
        let mut end = name.len().min(32);
        while !name.is_char_boundary(end) {
            end -= 1;
        }
        self.name[..end].copy_from_slice(&name.as_bytes()[..end]);
    }
}

/// The pipeline stages a scan passes through, in order: what a [`StageTrace`] was recorded by.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum TraceStage {
    /// A scanner source: the scan taken and published.
    Scanner = 0,
    /// Raw scan → ego-frame points.
    Transform = 1,
    /// Points → lines.
    Segment = 2,
    /// Lines → vehicle candidates.
    Classify = 3,
    /// Candidates → verified detections (ego frames), or kept to merge (foreign frames).
    Detect = 4,
}

impl TraceStage {
    /// Every stage, in the order a scan passes them.
    pub const ALL: [TraceStage; 5] = [Self::Scanner, Self::Transform, Self::Segment, Self::Classify, Self::Detect];

    /// The stage of a [`StageTrace::stage`] value.
    pub fn from_u32(v: u32) -> Option<Self> {
        Self::ALL.get(v as usize).copied()
    }

    /// Its name (the stage process's, `scanner` for every source).
    pub fn name(self) -> &'static str {
        match self {
            Self::Scanner => "scanner",
            Self::Transform => "transform",
            Self::Segment => "segment",
            Self::Classify => "classify",
            Self::Detect => "detect",
        }
    }
}

/// One scan's passage through one stage, published on `trace/<stage>` for the latency breakdown
/// of `swarm bench` and `swarm status --latency`. Every instant is the host clock's
/// ([`host_now_ns`], Unix ns): all stages of a vehicle read the same clock, so the instants of
/// consecutive stages subtract, and the first of them from the scan's stamp.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, ZeroCopySend, bytemuck::AnyBitPattern)]
#[type_name("swarm::StageTrace")]
pub struct StageTrace {
    /// [`TraceStage`] as `u32`.
    pub stage: u32,
    /// The scan's vehicle.
    pub vehicle_id: u32,
    /// The scan's sensor.
    pub sensor_id: u32,
    /// Padding, always 0.
    pub reserved: u32,
    /// The scan's sequence number.
    pub sequence: u64,
    /// The scan's stamp (fleet time; on the host clock where the bound is 0): where its path
    /// starts.
    pub stamp_ns: i64,
    /// When the stage's wait for events last returned before it took the scan (earlier than the
    /// upstream's publishing when the stage was awake anyway).
    pub woken_ns: i64,
    /// When the stage took the scan from its queue.
    pub taken_ns: i64,
    /// When everything its output needs was in: `taken_ns`, except for an ego frame the detect
    /// stage held for foreign frames.
    pub ready_ns: i64,
    /// When its output was written, before sending.
    pub computed_ns: i64,
    /// When the output had been sent, before its doorbell rang: what the next stage's wake-up
    /// counts from (= `computed_ns` where nothing is sent: a foreign frame the detect stage keeps).
    pub published_ns: i64,
}

/// What the link stage knows of one peer vehicle: frames that passed authentication and what
/// became of them.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, ZeroCopySend, bytemuck::AnyBitPattern)]
pub struct LinkPeerStats {
    /// The peer.
    pub vehicle_id: u32,
    /// Padding, always 0.
    pub reserved: u32,
    /// Authenticated frames received.
    pub received: u64,
    /// Scans republished into the local instance.
    pub republished: u64,
    /// Frames missing in the peer's sequence (gaps not filled by late frames).
    pub lost: u64,
    /// Dropped: already seen, older than the replay window, or of an older boot epoch.
    pub replayed: u64,
    /// Dropped: stamp further than `max_age_ms` from now (either way).
    pub stale: u64,
    /// Dropped: the peer stands further than `range_m` away.
    pub out_of_range: u64,
    /// Dropped: a sensor not in the roster, or a body whose layout does not add up.
    pub malformed: u64,
    /// Bytes of the frames received.
    pub bytes: u64,
    /// Link age (fleet stamp → republished here) of the republished scans: p50, p99, max (ns).
    pub age_ns: [u64; 3],
    /// Fleet time of the newest republished scan's arrival (ns; 0: none yet).
    pub last_seen_ns: i64,
    /// Boot epochs seen (a peer's restart starts a new one).
    pub epochs: u32,
    /// Padding, always 0.
    pub reserved2: u32,
}

/// Frames the link stage dropped before they could be attributed to a peer, by reason.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, ZeroCopySend, bytemuck::AnyBitPattern)]
pub struct LinkDrops {
    /// Shorter than the framing says.
    pub truncated: u64,
    /// Longer than the framing says or than the largest frame.
    pub oversized: u64,
    /// Not a link frame.
    pub garbage: u64,
    /// A wire version or frame kind this build does not speak.
    pub wrong_version: u64,
    /// Another fleet's frame.
    pub wrong_fleet: u64,
    /// The tag does not verify (forged, bit-flipped, another key).
    pub bad_tag: u64,
    /// The sender id disagrees with the key it came under, or claims to be this vehicle.
    pub id_mismatch: u64,
    /// An authenticated sender that is not in the roster.
    pub unknown_peer: u64,
    /// The inbox between the network thread and the stage was full.
    pub inbox_full: u64,
}

impl LinkDrops {
    /// Sum over all reasons.
    pub fn total(&self) -> u64 {
        self.truncated
            + self.oversized
            + self.garbage
            + self.wrong_version
            + self.wrong_fleet
            + self.bad_tag
            + self.id_mismatch
            + self.unknown_peer
            + self.inbox_full
    }
}

/// One ROS topic of the ROS 2 bridge ([`Ros2Status`]).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ZeroCopySend, bytemuck::AnyBitPattern)]
pub struct Ros2TopicCounts {
    /// The ROS topic name, UTF-8, NUL-padded.
    #[serde(with = "topic_bytes")]
    pub topic: [u8; 64],
    /// 1: a topic the bridge subscribes to (into the pipeline); 0: one it publishes.
    pub incoming: u8,
    /// Padding, always 0.
    pub reserved: [u8; 7],
    /// Messages published (out), or taken into the pipeline (in).
    pub messages: u64,
    /// Out: writes DDS refused (a reliable reader's window full). In: lost before the stage
    /// took them (its inbox full).
    pub dropped: u64,
    /// In: refused, per reason (malformed, bad stamp, stale, future, geometry, no valid beam,
    /// not finite, out of order: `swarm_ros2::Rejection`).
    pub rejected: [u64; 8],
}

impl Default for Ros2TopicCounts {
    fn default() -> Self {
        Self { topic: [0; 64], incoming: 0, reserved: [0; 7], messages: 0, dropped: 0, rejected: [0; 8] }
    }
}

impl Ros2TopicCounts {
    /// Sets the topic name (cut at 64 bytes, on a character boundary).
    pub fn set_topic(&mut self, name: &str) {
        let mut end = name.len().min(64);
        while !name.is_char_boundary(end) {
            end -= 1;
        }
        self.topic = [0; 64];
        self.topic[..end].copy_from_slice(&name.as_bytes()[..end]);
    }

    /// The topic name.
    pub fn topic(&self) -> &str {
        let end = self.topic.iter().position(|&b| b == 0).unwrap_or(64);
        core::str::from_utf8(&self.topic[..end]).unwrap_or("?")
    }
}

/// Serde for the 64 name bytes (serde derives arrays up to 32 only): as a string.
mod topic_bytes {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(bytes: &[u8; 64], s: S) -> Result<S::Ok, S::Error> {
        let end = bytes.iter().position(|&b| b == 0).unwrap_or(64);
        s.serialize_str(core::str::from_utf8(&bytes[..end]).map_err(serde::ser::Error::custom)?)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<[u8; 64], D::Error> {
        let text = <&str>::deserialize(d)?;
        let mut out = [0; 64];
        out.get_mut(..text.len()).ok_or_else(|| serde::de::Error::invalid_length(text.len(), &"at most 64 bytes"))?.copy_from_slice(text.as_bytes());
        Ok(out)
    }
}

/// The ROS 2 bridge's report, published a few times per second on `ros2/status`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, ZeroCopySend, bytemuck::AnyBitPattern)]
#[type_name("swarm::Ros2Status")]
pub struct Ros2Status {
    /// This vehicle.
    pub vehicle_id: u32,
    /// The DDS domain.
    pub domain_id: u32,
    /// Per ROS topic.
    pub topics: FixedVec<Ros2TopicCounts, { crate::MAX_ROS2_TOPICS }>,
}

/// The link stage's report, published a few times per second on `link/status`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, ZeroCopySend, bytemuck::AnyBitPattern)]
#[type_name("swarm::LinkStatus")]
pub struct LinkStatus {
    /// This vehicle.
    pub vehicle_id: u32,
    /// Zone this vehicle publishes in (x, y).
    pub zone: [i32; 2],
    /// Padding, always 0.
    pub reserved: u32,
    /// Frames sent.
    pub sent_frames: u64,
    /// Bytes sent.
    pub sent_bytes: u64,
    /// Of the frames sent, object lists.
    pub sent_object_frames: u64,
    /// Of the bytes sent, object lists'.
    pub sent_object_bytes: u64,
    /// Of the frames sent, collision warnings (for fleet views); the rest are scans.
    pub sent_warning_frames: u64,
    /// Of the bytes sent, collision warnings'.
    pub sent_warning_bytes: u64,
    /// Drops not attributable to a peer.
    pub drops: LinkDrops,
    /// One entry per roster peer.
    pub peers: FixedVec<LinkPeerStats, MAX_PEERS>,
}

/// The merge gate's decisions for one foreign stream.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, ZeroCopySend, bytemuck::AnyBitPattern)]
pub struct StreamGateCounts {
    /// Vehicle.
    pub vehicle_id: u32,
    /// Sensor.
    pub sensor_id: u32,
    /// Merged.
    pub merged: u64,
    /// Too old.
    pub too_old: u64,
    /// From the future.
    pub from_the_future: u64,
    /// Clock not synchronised.
    pub clock_not_synchronised: u64,
    /// Admitted but not fused: more streams admitted than one detection can take.
    pub over_capacity: u64,
    /// The sender's localisation was lost or initialising.
    pub pose_lost: u64,
    /// The sender's pose was too uncertain.
    pub pose_uncertain: u64,
    /// 1 while the stream delivers, 0 once it has been silent longer than the detect stage's
    /// `silent_after_ms` (or never delivered).
    pub active: u32,
    /// Padding, always 0.
    pub reserved: u32,
}

/// The detect stage's per-stream merge-gate counts, published with its heartbeat on `ego/gate`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, ZeroCopySend, bytemuck::AnyBitPattern)]
#[type_name("swarm::GateStatus")]
pub struct GateStatus {
    /// One entry per configured foreign stream.
    pub streams: FixedVec<StreamGateCounts, MAX_PEERS>,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn round_trip<T: Serialize + for<'de> Deserialize<'de> + PartialEq + core::fmt::Debug>(value: &T) {
        let bytes = postcard::to_stdvec(value).unwrap();
        let back: T = postcard::from_bytes(&bytes).unwrap();
        assert_eq!(&back, value);
    }

    #[test]
    fn laser_scan_round_trips_through_postcard() {
        let mut scan = LaserScan::default();
        scan.header.vehicle_id = 3;
        scan.header.stamp = FleetStamp::new(1_700_000_000_123_456_789, 250_000);
        scan.angle_min = -2.356;
        scan.angle_increment = 0.5f32.to_radians();
        scan.range_max = 30.0;
        for i in 0..541 {
            scan.ranges.push(1.0 + i as f32 * 0.01).unwrap();
        }
        round_trip(&scan);
        // Postcard only carries the used beams: far less than the in-memory capacity.
        assert!(postcard::to_stdvec(&scan).unwrap().len() < 541 * 5 + 200);
    }

    #[test]
    fn detection_and_candidates_round_trip() {
        let mut set = DetectionSet::default();
        let mut d = Detection { identity: 0.9, ..Default::default() };
        d.contributors.push(1).unwrap();
        d.contributors.push(2).unwrap();
        set.detections.push(d).unwrap();
        round_trip(&set);
        let mut c = CandidateSet::default();
        c.candidates.push(VehicleCandidate { length: 0.7, width: 0.5, ..Default::default() }).unwrap();
        round_trip(&c);
    }

    #[test]
    fn poses_compose_invert_and_move() {
        let a = Pose2::new(1.0, 2.0, 0.5);
        let b = Pose2::new(-0.3, 0.7, -2.0);
        let back = a.compose(&b).between(&a.compose(&b));
        assert!(back.x.abs() < 1e-12 && back.y.abs() < 1e-12 && back.theta.abs() < 1e-12);
        let ab = a.between(&a.compose(&b));
        assert!((ab.x - b.x).abs() < 1e-12 && (ab.y - b.y).abs() < 1e-12 && (ab.theta - b.theta).abs() < 1e-12);
        assert!((wrap_angle(3.0 * std::f64::consts::PI) - std::f64::consts::PI).abs() < 1e-12);
        // A quarter circle of radius 1 at 1 m/s.
        let q = Twist2 { vx: 1.0, vy: 0.0, omega: 1.0 }.motion(std::f64::consts::FRAC_PI_2);
        assert!((q.x - 1.0).abs() < 1e-12 && (q.y - 1.0).abs() < 1e-12, "{q:?}");
        let tw = Twist2 { vx: 0.8, vy: -0.2, omega: 0.7 };
        let back = Twist2::from_motion(&tw.motion(0.3), 0.3);
        assert!((back.vx - tw.vx).abs() < 1e-12 && (back.vy - tw.vy).abs() < 1e-12 && (back.omega - tw.omega).abs() < 1e-12);
        let straight = Twist2 { vx: 1.0, vy: 0.5, omega: 0.0 }.motion(2.0);
        assert_eq!((straight.x, straight.y, straight.theta), (2.0, 1.0, 0.0));
        let c = [4e-4, 0.0, 0.0, 0.0, 1e-4, 0.0, 0.0, 0.0, 1.0];
        assert!((position_sigma(&c) - 0.02).abs() < 1e-12);
    }

    #[test]
    fn enum_wire_values_are_checked() {
        assert_eq!(ClockStatus::from_u8(3), Some(ClockStatus::Holdover));
        assert_eq!(ClockStatus::from_u8(9), None);
        assert_eq!(CandidateShape::from_u8(1), Some(CandidateShape::LShape));
        assert_eq!(CandidateShape::from_u8(4), None);
    }

    #[test]
    fn type_names_are_stable() {
        assert_eq!(unsafe { <LaserScan as ZeroCopySend>::type_name() }, "swarm::LaserScan");
        assert_eq!(unsafe { <DetectionSet as ZeroCopySend>::type_name() }, "swarm::DetectionSet");
    }
}
