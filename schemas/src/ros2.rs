//! ROS 2 messages as they travel over DDS (CDR, field for field the `.msg` definitions), for the
//! `ros2` bridge stage: the standard ones it speaks (`sensor_msgs/LaserScan`,
//! `geometry_msgs/PoseWithCovarianceStamped`, `nav_msgs/Odometry`, `tf2_msgs/TFMessage`) and the
//! project's own `swarm_msgs` (their `.msg` files are in `ros2/swarm_msgs/msg/`, for a ROS user to
//! build).
//!
//! Like every message here they hold their data inline with a fixed capacity: a sequence or
//! string longer than the capacity is a decoding error (the bridge drops and counts the message),
//! never a truncation, and decoding one allocates nothing. Field names and order are the `.msg`
//! files'; the serde derive order is the CDR order.

use core::fmt;

use serde::de::{SeqAccess, Visitor};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::{FixedVec, MAX_BEAMS, MAX_DETECTIONS, MAX_TRACKS};

/// Bytes a frame id or other ROS string may hold here (`v12/s3`, `map`, `base_link`, …).
pub const MAX_ROS_STRING: usize = 64;
/// Transforms in one `/tf` message: the map → vehicle one and one per sensor.
pub const MAX_TRANSFORMS: usize = 16;

/// A ROS `string` of at most `N` bytes of UTF-8, stored inline.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct RosString<const N: usize> {
    len: u8,
    bytes: [u8; N],
}

impl<const N: usize> Default for RosString<N> {
    fn default() -> Self {
        Self { len: 0, bytes: [0; N] }
    }
}

impl<const N: usize> RosString<N> {
    /// `text`, or `None` when it is longer than `N` bytes.
    pub fn new(text: &str) -> Option<Self> {
        const { assert!(N <= u8::MAX as usize) };
        let mut s = Self::default();
        let b = text.as_bytes();
        s.bytes.get_mut(..b.len())?.copy_from_slice(b);
        s.len = b.len() as u8;
        Some(s)
    }

    /// The text.
    pub fn as_str(&self) -> &str {
        // Only `new` and the deserializer write it, both from a whole `&str`.
        core::str::from_utf8(&self.bytes[..self.len as usize]).unwrap_or("")
    }
}

impl<const N: usize> fmt::Debug for RosString<N> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Debug::fmt(self.as_str(), f)
    }
}

impl<const N: usize> Serialize for RosString<N> {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_str(self.as_str())
    }
}

impl<'de, const N: usize> Deserialize<'de> for RosString<N> {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct StrVisitor<const N: usize>;
        impl<'de, const N: usize> Visitor<'de> for StrVisitor<N> {
            type Value = RosString<N>;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                write!(f, "a string of at most {N} bytes")
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<Self::Value, E> {
                RosString::new(v).ok_or_else(|| E::invalid_length(v.len(), &self))
            }
        }
        deserializer.deserialize_str(StrVisitor::<N>)
    }
}

/// A frame id.
pub type FrameId = RosString<MAX_ROS_STRING>;

/// A ROS fixed-size array `float64[36]` (a 6 × 6 covariance, row-major: x, y, z, rotation about
/// x, y, z). CDR writes a fixed array without a length.
#[derive(Clone, Copy, PartialEq)]
pub struct Covariance6(pub [f64; 36]);

impl Default for Covariance6 {
    fn default() -> Self {
        Self([0.0; 36])
    }
}

impl fmt::Debug for Covariance6 {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Debug::fmt(&self.0[..], f)
    }
}

impl Serialize for Covariance6 {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeTuple;
        let mut t = serializer.serialize_tuple(36)?;
        for v in &self.0 {
            t.serialize_element(v)?;
        }
        t.end()
    }
}

impl<'de> Deserialize<'de> for Covariance6 {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct ArrayVisitor;
        impl<'de> Visitor<'de> for ArrayVisitor {
            type Value = Covariance6;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("36 float64")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Self::Value, A::Error> {
                let mut out = [0.0; 36];
                for (i, v) in out.iter_mut().enumerate() {
                    *v = seq.next_element()?.ok_or_else(|| serde::de::Error::invalid_length(i, &self))?;
                }
                Ok(Covariance6(out))
            }
        }
        deserializer.deserialize_tuple(36, ArrayVisitor)
    }
}

/// `builtin_interfaces/Time`: seconds and nanoseconds since the Unix epoch (ROS time is the
/// host's system clock unless a `/clock` says otherwise).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Time {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds, 0 … 999 999 999.
    pub nanosec: u32,
}

impl Time {
    /// The time of `ns` since the epoch (clamped to what `sec: i32` holds).
    pub fn from_ns(ns: i64) -> Self {
        let sec = ns.div_euclid(1_000_000_000).clamp(i32::MIN as i64, i32::MAX as i64);
        Self { sec: sec as i32, nanosec: ns.rem_euclid(1_000_000_000) as u32 }
    }

    /// Nanoseconds since the epoch; `None` when `nanosec` is not below 10⁹ (not a ROS time).
    pub fn to_ns(&self) -> Option<i64> {
        (self.nanosec < 1_000_000_000).then(|| self.sec as i64 * 1_000_000_000 + self.nanosec as i64)
    }
}

/// `std_msgs/Header`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// When the data were taken.
    pub stamp: Time,
    /// The frame they are in.
    pub frame_id: FrameId,
}

/// `sensor_msgs/LaserScan`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct LaserScan {
    /// Stamp of the first beam; frame of the sensor.
    pub header: Header,
    /// Angle of the first beam (rad).
    pub angle_min: f32,
    /// Angle of the last beam (rad).
    pub angle_max: f32,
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
    /// Intensities (device units), empty when none.
    pub intensities: FixedVec<f32, MAX_BEAMS>,
}

/// `geometry_msgs/Point`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Point {
    /// x (m).
    pub x: f64,
    /// y (m).
    pub y: f64,
    /// z (m).
    pub z: f64,
}

/// `geometry_msgs/Vector3`.
pub type Vector3 = Point;

/// `geometry_msgs/Quaternion`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w.
    pub w: f64,
}

impl Default for Quaternion {
    fn default() -> Self {
        Self { x: 0.0, y: 0.0, z: 0.0, w: 1.0 }
    }
}

impl Quaternion {
    /// A rotation by `yaw` (rad) about z.
    pub fn from_yaw(yaw: f64) -> Self {
        let (s, c) = (0.5 * yaw).sin_cos();
        Self { x: 0.0, y: 0.0, z: s, w: c }
    }

    /// The rotation about z (rad) of this quaternion (its tilt, if any, left out).
    pub fn yaw(&self) -> f64 {
        (2.0 * (self.w * self.z + self.x * self.y)).atan2(1.0 - 2.0 * (self.y * self.y + self.z * self.z))
    }
}

/// `geometry_msgs/Pose`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Position.
    pub position: Point,
    /// Orientation.
    pub orientation: Quaternion,
}

/// `geometry_msgs/PoseWithCovariance`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseWithCovariance {
    /// Pose.
    pub pose: Pose,
    /// Covariance of (x, y, z, roll, pitch, yaw).
    pub covariance: Covariance6,
}

/// `geometry_msgs/PoseWithCovarianceStamped`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseWithCovarianceStamped {
    /// Stamp and frame (`map`).
    pub header: Header,
    /// The pose.
    pub pose: PoseWithCovariance,
}

/// `geometry_msgs/Twist`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Twist {
    /// Linear velocity (m/s).
    pub linear: Vector3,
    /// Angular velocity (rad/s).
    pub angular: Vector3,
}

/// `geometry_msgs/TwistWithCovariance`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct TwistWithCovariance {
    /// Twist.
    pub twist: Twist,
    /// Covariance of (vx, vy, vz, ωx, ωy, ωz).
    pub covariance: Covariance6,
}

/// `nav_msgs/Odometry`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Odometry {
    /// Stamp and the pose's frame (`odom`).
    pub header: Header,
    /// The twist's frame (the vehicle's, `base_link`).
    pub child_frame_id: FrameId,
    /// Pose in `header.frame_id`.
    pub pose: PoseWithCovariance,
    /// Velocity in `child_frame_id`.
    pub twist: TwistWithCovariance,
}

/// `geometry_msgs/Transform`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Transform {
    /// Translation (m).
    pub translation: Vector3,
    /// Rotation.
    pub rotation: Quaternion,
}

/// `geometry_msgs/TransformStamped`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct TransformStamped {
    /// Stamp and parent frame.
    pub header: Header,
    /// Child frame.
    pub child_frame_id: FrameId,
    /// The child frame's pose in the parent's.
    pub transform: Transform,
}

/// `tf2_msgs/TFMessage`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct TfMessage {
    /// Transforms.
    pub transforms: FixedVec<TransformStamped, MAX_TRANSFORMS>,
}

/// `swarm_msgs/FleetStamp`: fleet time with its error bound (`ros2/swarm_msgs/msg/FleetStamp.msg`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct FleetStamp {
    /// Fleet time (ns since the Unix epoch).
    pub ns: i64,
    /// Error bound (ns); `i64::MAX`: not synchronised.
    pub error_bound_ns: i64,
}

/// `swarm_msgs/Detection`: a verified vehicle.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Detection {
    /// Track id (0: not tracked).
    pub track_id: u32,
    /// Pose in the map frame; the heading is modulo π unless `heading_resolved`.
    pub pose: PoseWithCovariance,
    /// Identity feature in [0, 1].
    pub identity: f32,
    /// True when the loaded outline matched best.
    pub loaded: bool,
    /// True when front and back were told apart.
    pub heading_resolved: bool,
    /// Vehicles whose scans saw it.
    pub contributors: FixedVec<u32, { crate::MAX_CONTRIBUTORS }>,
}

/// `swarm_msgs/DetectionArray`: the verified vehicles of one ego scan.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct DetectionArray {
    /// The ego scan's stamp, frame `map`.
    pub header: Header,
    /// The same stamp in fleet time with its bound.
    pub fleet_stamp: FleetStamp,
    /// Foreign scans merged into the grid.
    pub merged_scans: u32,
    /// The detections.
    pub detections: FixedVec<Detection, MAX_DETECTIONS>,
}

/// `swarm_msgs/Track`: a tracked vehicle.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Track {
    /// Identity, stable while the track lives.
    pub id: u32,
    /// The fleet member it is (`UNKNOWN_VEHICLE` = 4294967295: known only by perception).
    pub vehicle: u32,
    /// Map pose (covariance: x, y, yaw).
    pub pose: PoseWithCovariance,
    /// Velocity in the map frame, yaw rate (covariance: vx, vy).
    pub twist: TwistWithCovariance,
    /// Probability that it exists.
    pub existence: f64,
    /// Seconds since it began.
    pub age: f64,
    /// True when front and back are told apart.
    pub heading_resolved: bool,
    /// Scans in a row without a detection of it.
    pub missed: u16,
}

/// `swarm_msgs/TrackArray`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct TrackArray {
    /// The ego scan's stamp, frame `map`.
    pub header: Header,
    /// Tracks.
    pub tracks: FixedVec<Track, MAX_TRACKS>,
}

/// `swarm_msgs/CollisionWarning`: advisory; the safety laser scanner stays the safety function.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct CollisionWarning {
    /// The ego scan's stamp, frame `map`.
    pub header: Header,
    /// 0 none, 1 warning, 2 protective.
    pub level: u8,
    /// The most severe track (0: none).
    pub track_id: u32,
    /// Time until the outlines would touch (s); negative: not within the horizon.
    pub time_to_collision: f64,
    /// When they come closest (s from the stamp).
    pub closest_approach_time: f64,
    /// How close they come (m).
    pub closest_approach_distance: f64,
    /// Protective field length at the ego's speed (m).
    pub protective_length: f64,
    /// Warning field length (m).
    pub warning_length: f64,
    /// The ego's speed (m/s).
    pub ego_speed: f64,
}

/// Markers in one `visualization_msgs/MarkerArray`: a clearing one, then a box and a label per track.
pub const MAX_MARKERS: usize = 1 + 2 * MAX_TRACKS;

/// `std_msgs/ColorRGBA`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct ColorRgba {
    /// Red, 0–1.
    pub r: f32,
    /// Green.
    pub g: f32,
    /// Blue.
    pub b: f32,
    /// Opacity.
    pub a: f32,
}

/// `builtin_interfaces/Duration`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RosDuration {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds.
    pub nanosec: u32,
}

/// `sensor_msgs/CompressedImage` (a marker's texture; always empty here).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct CompressedImage {
    /// Header.
    pub header: Header,
    /// Format.
    pub format: RosString<8>,
    /// Data.
    pub data: FixedVec<u8, 0>,
}

/// `visualization_msgs/UVCoordinate`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct UvCoordinate {
    /// u.
    pub u: f32,
    /// v.
    pub v: f32,
}

/// `visualization_msgs/MeshFile` (always empty here).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct MeshFile {
    /// File name.
    pub filename: RosString<8>,
    /// Data.
    pub data: FixedVec<u8, 0>,
}

/// `visualization_msgs/Marker`, as ROS 2 Jazzy and later define it (Humble's lacks the texture,
/// UV and mesh-file fields: DDS names both alike, so a Humble rviz does not decode these).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Marker {
    /// Stamp and frame.
    pub header: Header,
    /// Namespace of the id.
    pub ns: RosString<16>,
    /// Id within the namespace.
    pub id: i32,
    /// 1 cube, 9 text (`TEXT_VIEW_FACING`).
    pub r#type: i32,
    /// 0 add, 3 delete all.
    pub action: i32,
    /// Pose.
    pub pose: Pose,
    /// Size (m).
    pub scale: Vector3,
    /// Colour.
    pub color: ColorRgba,
    /// How long it stays without an update (0: forever).
    pub lifetime: RosDuration,
    /// Re-transform it with its frame.
    pub frame_locked: bool,
    /// Points (line and point types; none here).
    pub points: FixedVec<Point, 0>,
    /// Colours per point (none here).
    pub colors: FixedVec<ColorRgba, 0>,
    /// Texture resource (none).
    pub texture_resource: RosString<8>,
    /// Texture (none).
    pub texture: CompressedImage,
    /// Texture coordinates (none).
    pub uv_coordinates: FixedVec<UvCoordinate, 0>,
    /// Text of a text marker.
    pub text: RosString<32>,
    /// Mesh resource (none).
    pub mesh_resource: RosString<8>,
    /// Mesh file (none).
    pub mesh_file: MeshFile,
    /// Mesh materials.
    pub mesh_use_embedded_materials: bool,
}

/// `visualization_msgs/MarkerArray`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct MarkerArray {
    /// Markers.
    pub markers: FixedVec<Marker, MAX_MARKERS>,
}

/// A message type's ROS 2 name (`package`, `Type`): DDS names it `package::msg::dds_::Type_`.
pub trait RosMessage {
    /// The package.
    const PACKAGE: &'static str;
    /// The type.
    const TYPE: &'static str;
}

macro_rules! ros_message {
    ($($t:ty => $pkg:literal / $name:literal),* $(,)?) => {
        $(impl RosMessage for $t {
            const PACKAGE: &'static str = $pkg;
            const TYPE: &'static str = $name;
        })*
    };
}

ros_message! {
    LaserScan => "sensor_msgs" / "LaserScan",
    PoseWithCovarianceStamped => "geometry_msgs" / "PoseWithCovarianceStamped",
    Odometry => "nav_msgs" / "Odometry",
    TfMessage => "tf2_msgs" / "TFMessage",
    DetectionArray => "swarm_msgs" / "DetectionArray",
    TrackArray => "swarm_msgs" / "TrackArray",
    CollisionWarning => "swarm_msgs" / "CollisionWarning",
    MarkerArray => "visualization_msgs" / "MarkerArray",
}
