//! Between the pipeline's messages and ROS 2's (`swarm_schemas::ros2`): what the `ros2` bridge
//! stage publishes, built from the pipeline's, and what it takes from ROS 2 drivers, checked
//! before anything reaches shared memory. Pure: no DDS, no IPC; the stage
//! (`swarm_stages::ros2`) moves the bytes.
//!
//! Frames (REP 105 names where they exist): `map`; each vehicle's body `v{V}`; each sensor
//! `v{V}/s{S}` (the frames of `swarm view`); a vehicle's odometry frame `v{V}/odom`.
//!
//! Time: ROS time is the system clock (Unix epoch) of the machine that stamped; fleet time is
//! Unix nanoseconds too, kept within its bound of the fleet's master. Outgoing stamps are fleet
//! time as it is. An incoming stamp is taken as an instant of this computer's clock (a driver on
//! this computer stamps with it) and mapped to fleet time by the vehicle's fleet clock
//! (`FleetClock::at`); its bound is the clock's plus [`Ros2Settings::stamp_error_ms`], what the
//! driver's own stamping may be off by (a driver that stamps on receipt is late by its
//! transfer; one that takes the sensor's clock, by that clock's sync).

use serde::{Deserialize, Serialize};
use swarm_schemas::ros2 as ros;
use swarm_schemas::{
    CollisionWarning, DetectionSet, FleetStamp, LaserScan, LocalisationState, Odometry, Pose2, PoseSource, TrackSet, Twist2,
    VehiclePose, MAX_BEAMS,
};

/// `[ros2]`: the ROS 2 bridge (its own stage). Every key has a default but `scans` and
/// `odometry`/`pose` inputs, which exist only when named.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Ros2Settings {
    /// DDS domain (`ROS_DOMAIN_ID`): 0, as ROS 2's default.
    #[serde(default)]
    pub domain_id: u16,
    /// Namespace of every topic the bridge publishes (`/tf` excepted: it is global): `""` puts
    /// them at the root. Default `/swarm`, so that they do not collide with a vehicle's own.
    #[serde(default = "default_namespace")]
    pub namespace: String,
    /// The ROS node's name.
    #[serde(default = "default_node_name")]
    pub node_name: String,
    /// Which ROS 2 nodes the bridge finds and talks to, as ROS 2 Jazzy's
    /// `ROS_AUTOMATIC_DISCOVERY_RANGE`: `subnet` (ROS 2's default: every interface, multicast
    /// discovery) or `localhost` (this computer only, over loopback: no multicast, no frame on
    /// the wire; what a vehicle computer whose ROS stack runs on it wants, and a fifth cheaper).
    #[serde(default)]
    pub discovery_range: DiscoveryRange,
    /// What the driver's stamps may be off by beyond the fleet clock's bound (ms): 1 ms, the
    /// order of a USB or Ethernet driver's receive delay.
    #[serde(default = "default_stamp_error_ms")]
    pub stamp_error_ms: f64,
    /// An incoming message older than this (s) is stale: dropped and counted. 0.5 s: older than
    /// what the merge gate (10 ms) or the localisation's pose history keeps.
    #[serde(default = "default_max_age_s")]
    pub max_age_s: f64,
    /// An incoming stamp later than now by more than this (ms) beyond `stamp_error_ms` is from
    /// the future: dropped and counted. 5 ms.
    #[serde(default = "default_max_ahead_ms")]
    pub max_ahead_ms: f64,
    /// ROS 2 laser scanners whose scans enter the pipeline as sensors of the ego.
    #[serde(default)]
    pub scans: Vec<ScanInput>,
    /// `nav_msgs/Odometry` topic that becomes the ego's odometry (`v{ego}/odom`); none: not taken.
    #[serde(default)]
    pub odometry: Option<String>,
    /// `geometry_msgs/PoseWithCovarianceStamped` topic (map frame) that becomes the ego's own
    /// localisation (`v{ego}/pose`, source external), e.g. Nav2 AMCL's `/amcl_pose`; none: not taken.
    #[serde(default)]
    pub pose: Option<String>,
    /// Publish every stream's scans (own and peers'); false: the ego's own sensors only.
    #[serde(default = "yes")]
    pub publish_all_scans: bool,
    /// Odometry increment model for drivers that leave the twist covariance at 0 (most do):
    /// AMCL's α₁…α₄ (rad²/rad, rad²/m, m²/m, m²/rad), by default those of a calibrated
    /// differential drive (the simulator's model, UMBmark): (0.01 rad)² per radian turned,
    /// (0.1°)² per metre, (5 mm)² per metre, (2 mm)² per radian.
    #[serde(default = "default_alphas")]
    pub odometry_alphas: [f64; 4],
}

/// `[ros2] discovery_range`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DiscoveryRange {
    /// Every interface, discovery by multicast (ROS 2's default).
    #[default]
    Subnet,
    /// The loopback interface only: ROS 2 nodes of this computer.
    Localhost,
}

/// One ROS 2 laser scanner of the ego (`[[ros2.scans]]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScanInput {
    /// Its `sensor_msgs/LaserScan` topic, e.g. `/scan` (absolute, or relative to the root).
    pub topic: String,
    /// The sensor id it becomes on the ego (`v{ego}/s{sensor}/scan`).
    pub sensor: u32,
    /// Where it sits on the vehicle (x, y, θ in the vehicle frame; m, rad).
    #[serde(default)]
    pub mount: [f64; 3],
}

fn default_namespace() -> String {
    "/swarm".into()
}
fn default_node_name() -> String {
    "swarm_bridge".into()
}
fn default_stamp_error_ms() -> f64 {
    1.0
}
fn default_max_age_s() -> f64 {
    0.5
}
fn default_max_ahead_ms() -> f64 {
    5.0
}
fn yes() -> bool {
    true
}
fn default_alphas() -> [f64; 4] {
    [1e-4, 3e-6, 2.5e-5, 4e-6]
}

impl Default for Ros2Settings {
    fn default() -> Self {
        Self {
            domain_id: 0,
            namespace: default_namespace(),
            node_name: default_node_name(),
            discovery_range: DiscoveryRange::Subnet,
            stamp_error_ms: default_stamp_error_ms(),
            max_age_s: default_max_age_s(),
            max_ahead_ms: default_max_ahead_ms(),
            scans: Vec::new(),
            odometry: None,
            pose: None,
            publish_all_scans: true,
            odometry_alphas: default_alphas(),
        }
    }
}

impl Ros2Settings {
    /// Refuses values the bridge cannot run with, naming the key.
    pub fn validate(&self) -> Result<(), String> {
        // DDS maps a domain to UDP ports 7400 + 250 · domain; above 232 they pass 65535.
        if self.domain_id > 232 {
            return Err(format!("[ros2] domain_id = {}: DDS domains are 0–232", self.domain_id));
        }
        for (key, v) in [("stamp_error_ms", self.stamp_error_ms), ("max_age_s", self.max_age_s), ("max_ahead_ms", self.max_ahead_ms)]
        {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("[ros2] {key} = {v}: must be ≥ 0"));
            }
        }
        if self.odometry_alphas.iter().any(|a| !(a.is_finite() && *a >= 0.0)) {
            return Err("[ros2] odometry_alphas: must be ≥ 0".into());
        }
        let name_ok = |n: &str| !n.is_empty() && n.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '/');
        if !self.namespace.is_empty() && !(self.namespace.starts_with('/') && name_ok(&self.namespace)) {
            return Err(format!("[ros2] namespace = {:?}: a ROS namespace is empty or /[A-Za-z0-9_/]", self.namespace));
        }
        if !(name_ok(&self.node_name) && !self.node_name.contains('/')) {
            return Err(format!("[ros2] node_name = {:?}: use [A-Za-z0-9_]", self.node_name));
        }
        let topics = self.scans.iter().map(|s| s.topic.as_str()).chain(self.odometry.as_deref()).chain(self.pose.as_deref());
        for t in topics {
            if !name_ok(t) || t.ends_with('/') || t.contains("//") {
                return Err(format!("[ros2] topic {t:?}: a ROS topic name is [A-Za-z0-9_/]"));
            }
        }
        let mut sensors: Vec<u32> = self.scans.iter().map(|s| s.sensor).collect();
        sensors.sort_unstable();
        if sensors.windows(2).any(|w| w[0] == w[1]) {
            return Err("[ros2] scans: a sensor id is given twice".into());
        }
        if self.scans.iter().any(|s| s.mount.iter().any(|v| !v.is_finite())) {
            return Err("[ros2] scans: mount must be finite".into());
        }
        Ok(())
    }

    /// A topic name split as ROS 2 does (`/a/b/c` → namespace `/a/b`, name `c`); relative names
    /// are taken from the root.
    pub fn split_topic(topic: &str) -> (String, String) {
        let absolute = if topic.starts_with('/') { topic.to_string() } else { format!("/{topic}") };
        let (ns, name) = absolute.rsplit_once('/').unwrap_or(("", &absolute));
        (if ns.is_empty() { "/".into() } else { ns.into() }, name.into())
    }
}

/// Why an incoming ROS message did not enter the pipeline.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(usize)]
pub enum Rejection {
    /// Its bytes are not the type's CDR: truncated, another type on the topic, a sequence or
    /// string beyond the capacity (`MAX_BEAMS` beams, 64-byte frame ids).
    Malformed = 0,
    /// A stamp that is not a ROS time (nanoseconds ≥ 10⁹).
    BadStamp = 1,
    /// Older than `max_age_s`.
    Stale = 2,
    /// Later than now by more than `stamp_error_ms` plus `max_ahead_ms`.
    Future = 3,
    /// A scan's geometry is not one (angles, limits or times not finite, increment 0, limits
    /// inverted, intensities of another length).
    Geometry = 4,
    /// No beam of the scan holds a finite range: nothing to see.
    NoValidBeam = 5,
    /// A pose, twist or covariance that is not finite, or an orientation of no length.
    NotFinite = 6,
    /// Not after the previous message of its topic.
    OutOfOrder = 7,
}

impl Rejection {
    /// Every reason, in counter order.
    pub const ALL: [Rejection; 8] = [
        Self::Malformed,
        Self::BadStamp,
        Self::Stale,
        Self::Future,
        Self::Geometry,
        Self::NoValidBeam,
        Self::NotFinite,
        Self::OutOfOrder,
    ];

    /// Its name in `swarm status`.
    pub fn name(self) -> &'static str {
        ["malformed", "bad stamp", "stale", "future", "geometry", "no valid beam", "not finite", "out of order"][self as usize]
    }
}

/// Checks an incoming stamp against now (both instants of this computer's clock, ns: the fleet
/// clock's bound does not enter, only the driver's own error) and gives it in ns.
pub fn check_stamp(stamp: &ros::Time, now_ns: i64, settings: &Ros2Settings) -> Result<i64, Rejection> {
    let ns = stamp.to_ns().ok_or(Rejection::BadStamp)?;
    if ns < now_ns - (settings.max_age_s * 1e9) as i64 {
        return Err(Rejection::Stale);
    }
    let ahead = (settings.stamp_error_ms + settings.max_ahead_ms) * 1e6;
    if ns > now_ns.saturating_add(ahead as i64) {
        return Err(Rejection::Future);
    }
    Ok(ns)
}

/// The bound of an incoming stamp: the fleet clock's plus the driver's stamping error.
pub fn incoming_bound(clock: &FleetStamp, settings: &Ros2Settings) -> FleetStamp {
    let mut s = *clock;
    if s.is_synchronised() {
        s.error_bound_ns = s.error_bound_ns.saturating_add((settings.stamp_error_ms * 1e6) as i64);
    }
    s
}

/// A ROS frame id (`map`, `v3`, `v3/s0`, `v3/odom`), formatted without allocating. Frames here
/// are built from ids and fit; one that would not comes out empty.
pub fn frame(text: std::fmt::Arguments<'_>) -> ros::FrameId {
    use std::io::Write;
    let mut bytes = [0u8; ros::MAX_ROS_STRING];
    let mut cursor = std::io::Cursor::new(&mut bytes[..]);
    if cursor.write_fmt(text).is_err() {
        return ros::FrameId::default();
    }
    let len = cursor.position() as usize;
    core::str::from_utf8(&bytes[..len]).ok().and_then(ros::FrameId::new).unwrap_or_default()
}

/// The map frame.
pub fn map_frame() -> ros::FrameId {
    frame(format_args!("map"))
}

/// The ROS header of a fleet stamp in `frame_id`.
pub fn header(stamp: &FleetStamp, frame_id: ros::FrameId) -> ros::Header {
    ros::Header { stamp: ros::Time::from_ns(stamp.ns), frame_id }
}

/// A planar pose as a ROS pose.
pub fn pose(p: &Pose2) -> ros::Pose {
    ros::Pose { position: ros::Point { x: p.x, y: p.y, z: 0.0 }, orientation: ros::Quaternion::from_yaw(p.theta) }
}

/// A row-major (x, y, θ) covariance into ROS's 6 × 6 (x, y, z, roll, pitch, yaw); the axes a
/// planar vehicle does not move in stay 0, as Nav2 AMCL publishes them.
pub fn covariance6(c: &[f64; 9]) -> ros::Covariance6 {
    let mut out = [0.0; 36];
    let axis = [0, 1, 5];
    for (i, &a) in axis.iter().enumerate() {
        for (j, &b) in axis.iter().enumerate() {
            out[a * 6 + b] = c[i * 3 + j];
        }
    }
    ros::Covariance6(out)
}

/// The (x, y, θ) part of a ROS 6 × 6 covariance.
pub fn covariance3(c: &ros::Covariance6) -> [f64; 9] {
    let axis = [0, 1, 5];
    let mut out = [0.0; 9];
    for (i, &a) in axis.iter().enumerate() {
        for (j, &b) in axis.iter().enumerate() {
            out[i * 3 + j] = c.0[a * 6 + b];
        }
    }
    out
}

/// A pipeline scan as `sensor_msgs/LaserScan` in its sensor's frame.
pub fn scan_out(scan: &LaserScan, out: &mut ros::LaserScan) {
    let n = scan.ranges.len();
    let h = &scan.header;
    out.header = header(&h.stamp, frame(format_args!("v{}/s{}", h.vehicle_id, h.sensor_id)));
    out.angle_min = scan.angle_min;
    out.angle_max = scan.angle_min + n.saturating_sub(1) as f32 * scan.angle_increment;
    out.angle_increment = scan.angle_increment;
    out.time_increment = scan.time_increment;
    out.scan_time = scan.scan_time;
    out.range_min = scan.range_min;
    out.range_max = scan.range_max;
    // Same capacity on both sides: nothing can be cut.
    let _ = out.ranges.copy_from_slice(scan.ranges.as_slice());
    let _ = out.intensities.copy_from_slice(scan.intensities.as_slice());
}

/// A vehicle's pose as `geometry_msgs/PoseWithCovarianceStamped` in `map`.
pub fn pose_out(p: &VehiclePose) -> ros::PoseWithCovarianceStamped {
    ros::PoseWithCovarianceStamped {
        header: header(&p.stamp, map_frame()),
        pose: ros::PoseWithCovariance { pose: pose(&p.pose), covariance: covariance6(&p.covariance) },
    }
}

/// A transform `parent → child` placing `child` at `p` in `parent`.
pub fn transform(stamp: &FleetStamp, parent: ros::FrameId, child: ros::FrameId, p: &Pose2) -> ros::TransformStamped {
    ros::TransformStamped {
        header: header(stamp, parent),
        child_frame_id: child,
        transform: ros::Transform {
            translation: ros::Point { x: p.x, y: p.y, z: 0.0 },
            rotation: ros::Quaternion::from_yaw(p.theta),
        },
    }
}

/// `/tf` for one scan: map → vehicle at the scan's first beam (when its pose is known) and
/// vehicle → sensor (the mount).
pub fn tf_of_scan(scan: &LaserScan, out: &mut ros::TfMessage) {
    let h = &scan.header;
    out.transforms.clear();
    let vehicle = frame(format_args!("v{}", h.vehicle_id));
    let known = !matches!(LocalisationState::from_u8(h.localisation), Some(LocalisationState::Lost) | Some(LocalisationState::Initialising));
    if known && h.position_sigma().is_finite() && h.position_sigma() < 1e5 {
        let _ = out.transforms.push(transform(&h.stamp, map_frame(), vehicle, &h.vehicle_pose));
    }
    let _ = out.transforms.push(transform(&h.stamp, vehicle, frame(format_args!("v{}/s{}", h.vehicle_id, h.sensor_id)), &h.sensor_mount));
}

/// Verified detections as `swarm_msgs/DetectionArray` (map frame).
pub fn detections_out(set: &DetectionSet, out: &mut ros::DetectionArray) {
    out.header = header(&set.header.stamp, map_frame());
    out.fleet_stamp = ros::FleetStamp { ns: set.header.stamp.ns, error_bound_ns: set.header.stamp.error_bound_ns };
    out.merged_scans = set.merged_scans;
    out.detections.clear();
    for d in set.detections.as_slice() {
        let (sp, sh) = (d.position_sigma as f64, d.heading_sigma as f64);
        let c = [sp * sp, 0.0, 0.0, 0.0, sp * sp, 0.0, 0.0, 0.0, sh * sh];
        let mut contributors = swarm_schemas::FixedVec::default();
        let _ = contributors.copy_from_slice(d.contributors.as_slice());
        // Same capacity (MAX_DETECTIONS) on both sides.
        let _ = out.detections.push(ros::Detection {
            track_id: d.track_id,
            pose: ros::PoseWithCovariance { pose: pose(&d.map_pose), covariance: covariance6(&c) },
            identity: d.identity,
            loaded: d.loaded != 0,
            heading_resolved: d.heading_resolved != 0,
            contributors,
        });
    }
}

/// Tracks as `swarm_msgs/TrackArray` (map frame).
pub fn tracks_out(set: &TrackSet, out: &mut ros::TrackArray) {
    out.header = header(&set.header.stamp, map_frame());
    out.tracks.clear();
    for t in set.tracks.as_slice() {
        let c = &t.covariance; // [x, y, vx, vy] row-major
        let hs = t.heading_sigma * t.heading_sigma;
        let pose_c = [c[0], c[1], 0.0, c[4], c[5], 0.0, 0.0, 0.0, hs];
        let mut twist_c = [0.0; 36];
        (twist_c[0], twist_c[1], twist_c[6], twist_c[7]) = (c[10], c[11], c[14], c[15]);
        let _ = out.tracks.push(ros::Track {
            id: t.id,
            vehicle: t.vehicle,
            pose: ros::PoseWithCovariance { pose: pose(&t.pose), covariance: covariance6(&pose_c) },
            twist: ros::TwistWithCovariance {
                twist: ros::Twist {
                    linear: ros::Point { x: t.velocity_x, y: t.velocity_y, z: 0.0 },
                    angular: ros::Point { x: 0.0, y: 0.0, z: t.yaw_rate },
                },
                covariance: ros::Covariance6(twist_c),
            },
            existence: t.existence,
            age: t.age_s,
            heading_resolved: t.heading_resolved != 0,
            missed: t.missed,
        });
    }
}

/// Tracks for rviz as `visualization_msgs/MarkerArray` (map frame): the markers of the set before
/// cleared, then per track a box of its outline (`outlines`: unloaded, loaded; length × width
/// in metres) and a label `#id` above it (`v{V} #id` for a fleet member). Fleet members are blue,
/// vehicles known only by perception orange, the track `warned` names (its level ≥ 1) red; the
/// opacity is the track's existence.
pub fn markers_out(set: &TrackSet, outlines: [[f64; 2]; 2], warned: Option<u32>, out: &mut ros::MarkerArray) {
    out.markers.clear();
    let header = header(&set.header.stamp, map_frame());
    let named = |ns: &str| ros::RosString::new(ns).unwrap_or_default();
    let _ = out.markers.push(ros::Marker { header, ns: named("tracks"), action: 3, ..Default::default() });
    for t in set.tracks.as_slice() {
        let [length, width] = outlines[(t.loaded != 0) as usize];
        let member = t.vehicle != swarm_schemas::UNKNOWN_VEHICLE;
        let (r, g, b) = if warned == Some(t.id) {
            (0.9, 0.1, 0.1)
        } else if member {
            (0.2, 0.4, 0.9)
        } else {
            (1.0, 0.6, 0.1)
        };
        let mut body = pose(&t.pose);
        body.position.z = 0.25;
        let id = t.id.min(i32::MAX as u32) as i32;
        let _ = out.markers.push(ros::Marker {
            header,
            ns: named("tracks"),
            id,
            r#type: 1,
            pose: body,
            scale: ros::Point { x: length, y: width, z: 0.5 },
            color: ros::ColorRgba { r, g, b, a: (0.3 + 0.7 * t.existence.clamp(0.0, 1.0)) as f32 },
            ..Default::default()
        });
        let mut above = body;
        above.position.z = 0.8;
        let text = if member { frame(format_args!("v{} #{}", t.vehicle, t.id)) } else { frame(format_args!("#{}", t.id)) };
        let _ = out.markers.push(ros::Marker {
            header,
            ns: named("labels"),
            id,
            r#type: 9,
            pose: above,
            scale: ros::Point { x: 0.0, y: 0.0, z: 0.25 },
            color: ros::ColorRgba { r: 1.0, g: 1.0, b: 1.0, a: 1.0 },
            text: ros::RosString::new(text.as_str()).unwrap_or_default(),
            ..Default::default()
        });
    }
}

/// The collision warning as `swarm_msgs/CollisionWarning`.
pub fn warning_out(w: &CollisionWarning) -> ros::CollisionWarning {
    ros::CollisionWarning {
        header: header(&w.header.stamp, map_frame()),
        level: w.level,
        track_id: w.track_id,
        time_to_collision: w.time_to_collision_s,
        closest_approach_time: w.closest_approach_s,
        closest_approach_distance: w.closest_approach_m,
        protective_length: w.protective_length_m,
        warning_length: w.warning_length_m,
        ego_speed: w.ego_speed,
    }
}

/// A ROS driver's scan into the pipeline's `out` (its header's ids, sequence and mount set;
/// the pose is the stamper's). `stamp` is its fleet stamp ([`check_stamp`], [`incoming_bound`]).
pub fn scan_in(msg: &ros::LaserScan, stamp: FleetStamp, out: &mut LaserScan) -> Result<(), Rejection> {
    let n = msg.ranges.len();
    let finite = [msg.angle_min, msg.angle_max, msg.angle_increment, msg.time_increment, msg.scan_time, msg.range_min, msg.range_max];
    if n == 0 || finite.iter().any(|v| !v.is_finite()) || msg.angle_increment == 0.0 {
        return Err(Rejection::Geometry);
    }
    if !(msg.range_min >= 0.0 && msg.range_min < msg.range_max && msg.time_increment >= 0.0 && msg.scan_time >= 0.0) {
        return Err(Rejection::Geometry);
    }
    // angle_max is the last beam's angle: a driver that disagrees with its own count by more
    // than one beam describes another scan.
    let last = msg.angle_min + (n - 1) as f32 * msg.angle_increment;
    if (last - msg.angle_max).abs() > msg.angle_increment.abs() * 1.01 {
        return Err(Rejection::Geometry);
    }
    if !msg.intensities.is_empty() && msg.intensities.len() != n {
        return Err(Rejection::Geometry);
    }
    // NaN and ±∞ beams are legal (REP 117: erroneous, no return); the transform skips and counts
    // them per beam as for every source. A scan of nothing else carries nothing.
    if !msg.ranges.as_slice().iter().any(|r| r.is_finite()) {
        return Err(Rejection::NoValidBeam);
    }
    debug_assert!(n <= MAX_BEAMS);
    out.header.stamp = stamp;
    out.angle_min = msg.angle_min;
    out.angle_increment = msg.angle_increment;
    out.time_increment = msg.time_increment;
    out.scan_time = msg.scan_time;
    out.range_min = msg.range_min;
    out.range_max = msg.range_max;
    out.flags.clear();
    let _ = out.ranges.copy_from_slice(msg.ranges.as_slice());
    let _ = out.intensities.copy_from_slice(msg.intensities.as_slice());
    Ok(())
}

/// Turns a ROS odometry stream into the pipeline's: each message's increment covariance from the
/// motion since the previous one.
#[derive(Debug, Default)]
pub struct OdometryIn {
    previous: Option<(i64, Pose2)>,
    sequence: u64,
}

impl OdometryIn {
    /// The pipeline's odometry of `msg` taken at `stamp`.
    pub fn accept(
        &mut self,
        msg: &ros::Odometry,
        vehicle: u32,
        stamp: FleetStamp,
        alphas: &[f64; 4],
    ) -> Result<Odometry, Rejection> {
        let p = &msg.pose.pose;
        let q = &p.orientation;
        let t = &msg.twist.twist;
        let values = [p.position.x, p.position.y, q.x, q.y, q.z, q.w, t.linear.x, t.linear.y, t.angular.z];
        if values.iter().any(|v| !v.is_finite()) || (q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w) < 1e-12 {
            return Err(Rejection::NotFinite);
        }
        if msg.twist.covariance.0.iter().any(|v| !v.is_finite()) {
            return Err(Rejection::NotFinite);
        }
        let pose = Pose2::new(p.position.x, p.position.y, q.yaw());
        if let Some((at, _)) = self.previous {
            if stamp.ns <= at {
                return Err(Rejection::OutOfOrder);
            }
        }
        let increment_covariance = match self.previous {
            None => [0.0; 9],
            Some((at, before)) => {
                let dt = (stamp.ns - at) as f64 * 1e-9;
                let twist_c = covariance3(&msg.twist.covariance);
                if twist_c[0] > 0.0 && twist_c[4] > 0.0 && twist_c[8] > 0.0 {
                    twist_c.map(|v| v * dt * dt)
                } else {
                    let d = before.between(&pose);
                    let (trans, rot) = (d.x.hypot(d.y), d.theta.abs());
                    let [a1, a2, a3, a4] = *alphas;
                    let (vt, vr) = (a3 * trans + a4 * rot, a1 * rot + a2 * trans);
                    [vt, 0.0, 0.0, 0.0, vt, 0.0, 0.0, 0.0, vr]
                }
            }
        };
        self.previous = Some((stamp.ns, pose));
        self.sequence += 1;
        Ok(Odometry {
            vehicle_id: vehicle,
            reserved: 0,
            sequence: self.sequence,
            stamp,
            pose,
            twist: Twist2 { vx: t.linear.x, vy: t.linear.y, omega: t.angular.z },
            increment_covariance,
        })
    }
}

/// A ROS localiser's map pose (`geometry_msgs/PoseWithCovarianceStamped`) as the vehicle's own
/// localisation (source external, state tracking).
pub fn pose_in(msg: &ros::PoseWithCovarianceStamped, vehicle: u32, stamp: FleetStamp) -> Result<VehiclePose, Rejection> {
    let p = &msg.pose.pose;
    let q = &p.orientation;
    let c = covariance3(&msg.pose.covariance);
    let values = [p.position.x, p.position.y, q.x, q.y, q.z, q.w];
    if values.iter().chain(&c).any(|v| !v.is_finite()) || (q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w) < 1e-12 {
        return Err(Rejection::NotFinite);
    }
    if c[0] < 0.0 || c[4] < 0.0 || c[8] < 0.0 {
        return Err(Rejection::NotFinite);
    }
    Ok(VehiclePose {
        vehicle_id: vehicle,
        state: LocalisationState::Tracking as u8,
        source: PoseSource::External as u8,
        stamp,
        pose: Pose2::new(p.position.x, p.position.y, q.yaw()),
        covariance: c,
        ..Default::default()
    })
}

#[cfg(test)]
mod tests;
