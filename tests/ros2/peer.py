"""The "other ROS 2 node" of tests/ros2.rs, on Cyclone DDS (Python `cyclonedds`): nothing of it
comes from this project but the message definitions, written here again from the .msg files.

On domain DRIVER it takes a simulated vehicle's scans and pose as a ROS 2 driver stack would
have them (`/driver/v0/s0/scan`, `/driver/pose`, `/tf`); on domain BRIDGE it publishes them as
a ROS 2 laser driver, wheel odometry and a localiser do (`/scan`, `/odom`, `/amcl_pose`), then
a set of bad messages, and it subscribes to every topic the bridge under test publishes and
decodes every field. At the end it prints one JSON line: what it sent, received and found wrong.

    python3 peer.py DRIVER_DOMAIN BRIDGE_DOMAIN SECONDS
"""

import json
import math
import sys
import time
from dataclasses import dataclass, field

from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import array, float32, float64, int32, int64, sequence, uint8, uint16, uint32
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32
    nanosec: uint32


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time
    frame_id: str


@dataclass
class LaserScan(IdlStruct, typename="sensor_msgs::msg::dds_::LaserScan_"):
    header: Header
    angle_min: float32
    angle_max: float32
    angle_increment: float32
    time_increment: float32
    scan_time: float32
    range_min: float32
    range_max: float32
    ranges: sequence[float32]
    intensities: sequence[float32]


@dataclass
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: float64
    y: float64
    z: float64


@dataclass
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: float64
    y: float64
    z: float64


@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: float64
    y: float64
    z: float64
    w: float64


@dataclass
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point
    orientation: Quaternion


@dataclass
class PoseWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::PoseWithCovariance_"):
    pose: Pose
    covariance: array[float64, 36]


@dataclass
class PoseWithCovarianceStamped(IdlStruct, typename="geometry_msgs::msg::dds_::PoseWithCovarianceStamped_"):
    header: Header
    pose: PoseWithCovariance


@dataclass
class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    linear: Vector3
    angular: Vector3


@dataclass
class TwistWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::TwistWithCovariance_"):
    twist: Twist
    covariance: array[float64, 36]


@dataclass
class Odometry(IdlStruct, typename="nav_msgs::msg::dds_::Odometry_"):
    header: Header
    child_frame_id: str
    pose: PoseWithCovariance
    twist: TwistWithCovariance


@dataclass
class Transform(IdlStruct, typename="geometry_msgs::msg::dds_::Transform_"):
    translation: Vector3
    rotation: Quaternion


@dataclass
class TransformStamped(IdlStruct, typename="geometry_msgs::msg::dds_::TransformStamped_"):
    header: Header
    child_frame_id: str
    transform: Transform


@dataclass
class TFMessage(IdlStruct, typename="tf2_msgs::msg::dds_::TFMessage_"):
    transforms: sequence[TransformStamped]


# swarm_msgs, as ros2/swarm_msgs/msg/*.msg define them.
@dataclass
class FleetStamp(IdlStruct, typename="swarm_msgs::msg::dds_::FleetStamp_"):
    ns: int64
    error_bound_ns: int64


@dataclass
class Detection(IdlStruct, typename="swarm_msgs::msg::dds_::Detection_"):
    track_id: uint32
    pose: PoseWithCovariance
    identity: float32
    loaded: bool
    heading_resolved: bool
    contributors: sequence[uint32]


@dataclass
class DetectionArray(IdlStruct, typename="swarm_msgs::msg::dds_::DetectionArray_"):
    header: Header
    fleet_stamp: FleetStamp
    merged_scans: uint32
    detections: sequence[Detection]


@dataclass
class Track(IdlStruct, typename="swarm_msgs::msg::dds_::Track_"):
    id: uint32
    vehicle: uint32
    pose: PoseWithCovariance
    twist: TwistWithCovariance
    existence: float64
    age: float64
    heading_resolved: bool
    missed: uint16


@dataclass
class TrackArray(IdlStruct, typename="swarm_msgs::msg::dds_::TrackArray_"):
    header: Header
    tracks: sequence[Track]


@dataclass
class CollisionWarning(IdlStruct, typename="swarm_msgs::msg::dds_::CollisionWarning_"):
    header: Header
    level: uint8
    track_id: uint32
    time_to_collision: float64
    closest_approach_time: float64
    closest_approach_distance: float64
    protective_length: float64
    warning_length: float64
    ego_speed: float64


# visualization_msgs/Marker as ROS 2 Jazzy defines it.
@dataclass
class ColorRGBA(IdlStruct, typename="std_msgs::msg::dds_::ColorRGBA_"):
    r: float32
    g: float32
    b: float32
    a: float32


@dataclass
class Duration(IdlStruct, typename="builtin_interfaces::msg::dds_::Duration_"):
    sec: int32
    nanosec: uint32


@dataclass
class CompressedImage(IdlStruct, typename="sensor_msgs::msg::dds_::CompressedImage_"):
    header: Header
    format: str
    data: sequence[uint8]


@dataclass
class UVCoordinate(IdlStruct, typename="visualization_msgs::msg::dds_::UVCoordinate_"):
    u: float32
    v: float32


@dataclass
class MeshFile(IdlStruct, typename="visualization_msgs::msg::dds_::MeshFile_"):
    filename: str
    data: sequence[uint8]


@dataclass
class Marker(IdlStruct, typename="visualization_msgs::msg::dds_::Marker_"):
    header: Header
    ns: str
    id: int32
    type: int32
    action: int32
    pose: Pose
    scale: Vector3
    color: ColorRGBA
    lifetime: Duration
    frame_locked: bool
    points: sequence[Point]
    colors: sequence[ColorRGBA]
    texture_resource: str
    texture: CompressedImage
    uv_coordinates: sequence[UVCoordinate]
    text: str
    mesh_resource: str
    mesh_file: MeshFile
    mesh_use_embedded_materials: bool


@dataclass
class MarkerArray(IdlStruct, typename="visualization_msgs::msg::dds_::MarkerArray_"):
    markers: sequence[Marker]


# Bad input: a LaserScan cut after its header, and one with float64 ranges under the LaserScan
# type name (what a driver built against another definition sends): 1200 of them, more beams
# than a scan holds here, so that its bytes cannot pass for a scan either.
@dataclass
class CutScan(IdlStruct, typename="sensor_msgs::msg::dds_::LaserScan_"):
    header: Header


@dataclass
class DoubleScan(IdlStruct, typename="sensor_msgs::msg::dds_::LaserScan_"):
    header: Header
    angle_min: float32
    angle_max: float32
    angle_increment: float32
    time_increment: float32
    scan_time: float32
    range_min: float32
    range_max: float32
    ranges: sequence[float64]
    intensities: sequence[float64]


SENSOR = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(5), Policy.Durability.Volatile)
RELIABLE_IN = Qos(Policy.Reliability.Reliable(0), Policy.History.KeepAll, Policy.Durability.Volatile)
BEST_EFFORT_IN = Qos(Policy.Reliability.BestEffort, Policy.History.KeepAll, Policy.Durability.Volatile)


def finite(*values):
    return all(math.isfinite(v) for v in values)


def stamp_ns(h):
    return h.stamp.sec * 1_000_000_000 + h.stamp.nanosec


def quaternion_ok(q):
    return finite(q.x, q.y, q.z, q.w) and abs(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w - 1.0) < 1e-6


def pose_ok(p):
    return finite(p.pose.position.x, p.pose.position.y, p.pose.position.z) and quaternion_ok(p.pose.orientation) \
        and len(p.covariance) == 36 and finite(*p.covariance)


def check_scan(m, frame):
    n = len(m.ranges)
    return (m.header.frame_id == frame and n == 541 and len(m.intensities) in (0, n)
            and finite(m.angle_min, m.angle_max, m.angle_increment, m.range_min, m.range_max, m.scan_time)
            and abs(m.angle_min + (n - 1) * m.angle_increment - m.angle_max) < 1e-4
            and m.header.stamp.nanosec < 1_000_000_000 and m.range_min < m.range_max)


def check_detections(m):
    return (m.header.frame_id == "map" and m.fleet_stamp.ns == stamp_ns(m.header)
            and all(pose_ok(d.pose) and 0.0 <= d.identity <= 1.0 and len(d.contributors) >= 1 for d in m.detections))


def check_tracks(m):
    return m.header.frame_id == "map" and all(
        pose_ok(t.pose) and len(t.twist.covariance) == 36 and finite(t.twist.twist.linear.x, t.twist.twist.linear.y)
        and 0.0 <= t.existence <= 1.0 and t.age >= 0.0 and t.id > 0 for t in m.tracks)


def check_warning(m):
    return m.header.frame_id == "map" and m.level in (0, 1, 2) and finite(
        m.time_to_collision, m.closest_approach_time, m.closest_approach_distance, m.protective_length, m.warning_length,
        m.ego_speed)


def check_markers(m):
    """A clearing marker, then a box and a label per track."""
    rest = m.markers[1:]
    return (len(m.markers) >= 1 and m.markers[0].action == 3 and len(rest) % 2 == 0
            and all(k.header.frame_id == "map" and k.action == 0 and quaternion_ok(k.pose.orientation) for k in rest)
            and all(b.type == 1 and b.scale.x > 0 and b.scale.y > 0 and t.type == 9 and t.text.startswith(("#", "v"))
                    and b.id == t.id for b, t in zip(rest[0::2], rest[1::2])))


def check_tf(m):
    return len(m.transforms) >= 1 and all(
        t.header.frame_id in ("map", "v0") and t.child_frame_id in ("v0", "v0/s0") and quaternion_ok(t.transform.rotation)
        for t in m.transforms)


def main():
    driver_domain, bridge_domain, seconds = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
    driver = DomainParticipant(driver_domain)
    bridge = DomainParticipant(bridge_domain)
    # The driver side: the simulated vehicle's scans and its localisation.
    source_scans = DataReader(driver, Topic(driver, "rt/driver/v0/s0/scan", LaserScan), qos=BEST_EFFORT_IN)
    source_poses = DataReader(driver, Topic(driver, "rt/driver/pose", PoseWithCovarianceStamped), qos=RELIABLE_IN)
    # What this node publishes to the bridge, as a driver, an odometry and a localiser do.
    scan_out = DataWriter(bridge, Topic(bridge, "rt/scan", LaserScan), qos=SENSOR)
    odom_out = DataWriter(bridge, Topic(bridge, "rt/odom", Odometry), qos=SENSOR)
    pose_out = DataWriter(bridge, Topic(bridge, "rt/amcl_pose", PoseWithCovarianceStamped), qos=RELIABLE_IN)
    # Everything the bridge under test publishes.
    wanted = {
        "/swarm/v0/s0/scan": (LaserScan, BEST_EFFORT_IN, lambda m: check_scan(m, "v0/s0")),
        "/swarm/v1/s0/scan": (LaserScan, BEST_EFFORT_IN, lambda m: check_scan(m, "v1/s0")),
        "/swarm/v2/s0/scan": (LaserScan, BEST_EFFORT_IN, lambda m: check_scan(m, "v2/s0")),
        "/swarm/detections": (DetectionArray, RELIABLE_IN, check_detections),
        "/swarm/tracks": (TrackArray, RELIABLE_IN, check_tracks),
        "/swarm/collision_warning": (CollisionWarning, RELIABLE_IN, check_warning),
        "/tf": (TFMessage, RELIABLE_IN, check_tf),
        "/swarm/markers": (MarkerArray, RELIABLE_IN, check_markers),
    }
    readers = {name: (DataReader(bridge, Topic(bridge, "rt" + name, t), qos=q), check) for name, (t, q, check) in wanted.items()}
    driver_pose_reader = (source_poses, lambda m: m.header.frame_id == "map" and pose_ok(m.pose))
    received = {name: 0 for name in wanted}
    received["/driver/pose"] = 0
    bad = {name: 0 for name in received}
    detections_seen = 0
    sent = {"/scan": 0, "/odom": 0, "/amcl_pose": 0}
    skipped = {"old": 0}
    published = []  # (scan stamp, when this node wrote it), both ns

    def take_all():
        nonlocal detections_seen
        for name, (reader, check) in list(readers.items()) + [("/driver/pose", driver_pose_reader)]:
            for m in reader.take(N=256):
                received[name] += 1
                if not check(m):
                    bad[name] += 1
                    if bad[name] <= 2:
                        print(f"{name}: failed its checks: {m}", file=sys.stderr)
                if name == "/swarm/detections":
                    detections_seen += len(m.detections)

    state = {"pose": None, "previous": None}

    def forward(duration):
        """Hands the driver side's scans and poses to the bridge for `duration` seconds."""
        end = time.time() + duration
        while time.time() < end:
            for p in source_poses.take(N=256):
                received["/driver/pose"] += 1
                if not (p.header.frame_id == "map" and pose_ok(p.pose)):
                    bad["/driver/pose"] += 1
                state["pose"] = p
                # A localiser's pose, as Nav2 AMCL publishes it.
                pose_out.write(PoseWithCovarianceStamped(header=Header(stamp=p.header.stamp, frame_id="map"), pose=p.pose))
                sent["/amcl_pose"] += 1
            for s in source_scans.take(N=256):
                latest, previous = state["pose"], state["previous"]
                t = stamp_ns(s.header)
                if t < time.time_ns() - 200_000_000:
                    skipped["old"] += 1  # a driver publishes its scans as they come, not a backlog
                    continue
                if latest is not None and (previous is None or t > previous[0]):
                    # Wheel odometry at the scan: the localiser's pose as the odometry frame's (no
                    # drift), its velocity from the step since the previous one.
                    q = latest.pose.pose.orientation
                    yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
                    x, y = latest.pose.pose.position.x, latest.pose.pose.position.y
                    vx = wz = 0.0
                    if previous is not None:
                        dt = (t - previous[0]) * 1e-9
                        vx = math.hypot(x - previous[1], y - previous[2]) / dt
                        wz = math.remainder(yaw - previous[3], 2 * math.pi) / dt
                    odom_out.write(Odometry(
                        header=Header(stamp=s.header.stamp, frame_id="odom"), child_frame_id="base_link",
                        pose=PoseWithCovariance(pose=latest.pose.pose, covariance=[0.0] * 36),
                        twist=TwistWithCovariance(twist=Twist(linear=Vector3(vx, 0.0, 0.0), angular=Vector3(0.0, 0.0, wz)),
                                                  covariance=[0.0] * 36)))
                    sent["/odom"] += 1
                    state["previous"] = (t, x, y, yaw)
                # The scan as a ROS 2 laser driver publishes it: its own frame, the acquisition stamp.
                s.header.frame_id = "laser"
                published.append((t, time.time_ns()))
                scan_out.write(s)
                sent["/scan"] += 1
            take_all()
            time.sleep(0.005)

    # Matched both ways before the first message: a writer sends only to the readers it knows, so
    # a message before discovery is lost to a count that is to be exact.
    deadline = time.time() + 15.0
    ends = [w.get_matched_subscriptions for w in (scan_out, odom_out, pose_out)]
    ends += [r.get_matched_publications for r, _ in readers.values()] + [source_scans.get_matched_publications]
    while not all(len(end()) > 0 for end in ends):
        if time.time() > deadline:
            sys.exit("not matched with the bridges within 15 s")
        time.sleep(0.05)
    time.sleep(0.5)
    forwarded_from = time.time_ns()
    forward(seconds)
    forwarded_until = time.time_ns()

    # Bad input, one of each, each with a fresh stamp and a pause so that each is its own sample.
    def fresh(offset_s=0.0):
        t = time.time_ns() + int(offset_s * 1e9)
        return Header(stamp=Time(t // 1_000_000_000, t % 1_000_000_000), frame_id="laser")

    def good():
        return LaserScan(header=fresh(), angle_min=-2.356, angle_max=-2.356 + 540 * 0.008727, angle_increment=0.008727,
                         time_increment=0.0, scan_time=0.04, range_min=0.1, range_max=30.0, ranges=[2.0] * 541,
                         intensities=[])

    bad_participant = DomainParticipant(bridge_domain)
    cut = DataWriter(bad_participant, Topic(bad_participant, "rt/scan", CutScan), qos=SENSOR)
    double = DataWriter(bad_participant, Topic(bad_participant, "rt/scan", DoubleScan), qos=SENSOR)
    time.sleep(1.0)  # discovery of the new writers
    sent_bad = {}

    def send_bad(name, writer, message):
        writer.write(message)
        sent_bad[name] = sent_bad.get(name, 0) + 1
        time.sleep(0.05)

    def variant(name, **changes):
        send_bad(name, scan_out, LaserScan(**{**good().__dict__, **changes}))

    send_bad("malformed", cut, CutScan(header=fresh()))
    send_bad("malformed", double, DoubleScan(header=fresh(), angle_min=-2.356, angle_max=2.356, angle_increment=0.0039,
                                             time_increment=0.0, scan_time=0.04, range_min=0.1, range_max=30.0,
                                             ranges=[2.0] * 1200, intensities=[]))
    variant("no valid beam", ranges=[float("nan")] * 541)
    variant("geometry", angle_increment=float("nan"))
    variant("future", header=fresh(10.0))
    variant("stale", header=Header(stamp=Time(100, 0), frame_id="laser"))
    send_bad("odometry not finite", odom_out, Odometry(
        header=fresh(), child_frame_id="base_link",
        pose=PoseWithCovariance(pose=Pose(Point(float("nan"), 0, 0), Quaternion(0, 0, 0, 1)), covariance=[0.0] * 36),
        twist=TwistWithCovariance(twist=Twist(Vector3(0, 0, 0), Vector3(0, 0, 0)), covariance=[0.0] * 36)))

    # The pipeline goes on after them.
    before = detections_seen
    forward(2.0)
    after_bad = detections_seen - before

    # Everything the bridge sent has arrived once its inputs are quiet: keep reading a while.
    quiet_end = time.time() + 3.0
    while time.time() < quiet_end:
        take_all()
        time.sleep(0.01)
    print(json.dumps({"sent": sent, "sent_bad": sent_bad, "skipped": skipped, "forwarded_ns": [forwarded_from, forwarded_until],
                      "published": published, "received": received, "bad": bad,
                      "detections": detections_seen, "detections_after_bad_input": after_bad}))


if __name__ == "__main__":
    main()
