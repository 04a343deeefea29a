"""The contract of a swarm plug-in, in Python, against the `iceoryx2` package (0.10).

A plug-in is any executable the supervisor starts from `[[plugins]]` (see the README's plug-in
guide). It reads its configuration (TOML) from `SWARM_STAGE_CONFIG`, joins the instance named by
`SWARM_IOX2_PREFIX`, publishes `LaserScan`s on `v{vehicle}/s{sensor}/scan`, rings that topic's
doorbell after each send, and heartbeats a `StageStatus` on `status/<name>` at least every 200 ms.

The ctypes structures below mirror `schemas/src/messages.rs` (`#[repr(C)]`, the same field order,
so the same size and alignment; iceoryx2 refuses a service whose type name, size or alignment
differs). `tests/plugins.rs` checks them against the Rust types through a running pipeline.
"""

import ctypes
import mmap
import os
import time
import tomllib

import iceoryx2 as iox2

MAX_BEAMS = 1081


class FleetStamp(ctypes.Structure):
    # master_bound_ns / master_reign: the master's share of the bound and its reign (0, 0 when
    # the stamp is not from the fleet clock: the whole bound counts).
    _fields_ = [
        ("ns", ctypes.c_int64),
        ("error_bound_ns", ctypes.c_int64),
        ("master_bound_ns", ctypes.c_int64),
        ("master_reign", ctypes.c_uint64),
    ]

    def set(self, ns, error_bound_ns):
        """A stamp of this process's own clock: no master share."""
        self.ns, self.error_bound_ns, self.master_bound_ns, self.master_reign = ns, error_bound_ns, 0, 0


class Pose2(ctypes.Structure):
    _fields_ = [("x", ctypes.c_double), ("y", ctypes.c_double), ("theta", ctypes.c_double)]


class Twist2(ctypes.Structure):
    _fields_ = [("vx", ctypes.c_double), ("vy", ctypes.c_double), ("omega", ctypes.c_double)]


class Header(ctypes.Structure):
    _fields_ = [
        ("vehicle_id", ctypes.c_uint32),
        ("sensor_id", ctypes.c_uint32),
        ("sequence", ctypes.c_uint64),
        ("stamp", FleetStamp),
        ("sensor_mount", Pose2),
        ("vehicle_pose", Pose2),
        ("vehicle_twist", Twist2),
        ("pose_covariance", ctypes.c_double * 9),
        ("localisation", ctypes.c_uint8),  # LocalisationState: 0 unknown, 1 initialising, 2 tracking, 3 lost
        ("pose_source", ctypes.c_uint8),  # PoseSource: 0 unknown, 1 simulator, 2 localisation, 3 odometry, 4 external
        ("reserved", ctypes.c_uint8 * 6),
    ]


class FloatBeams(ctypes.Structure):
    """`FixedVec<f32, MAX_BEAMS>`: a length, then the fixed-capacity array."""

    _fields_ = [("len", ctypes.c_uint32), ("items", ctypes.c_float * MAX_BEAMS)]


class FlagBeams(ctypes.Structure):
    """`FixedVec<u8, MAX_BEAMS>`."""

    _fields_ = [("len", ctypes.c_uint32), ("items", ctypes.c_uint8 * MAX_BEAMS)]


class LaserScan(ctypes.Structure):
    _fields_ = [
        ("header", Header),
        ("angle_min", ctypes.c_float),
        ("angle_increment", ctypes.c_float),
        ("time_increment", ctypes.c_float),
        ("scan_time", ctypes.c_float),
        ("range_min", ctypes.c_float),
        ("range_max", ctypes.c_float),
        ("ranges", FloatBeams),
        ("intensities", FloatBeams),
        ("flags", FlagBeams),
    ]

    @staticmethod
    def type_name() -> str:
        return "swarm::LaserScan"


class StageStatus(ctypes.Structure):
    _fields_ = [
        ("name", ctypes.c_uint8 * 32),
        ("pid", ctypes.c_uint32),
        ("beat", ctypes.c_uint32),
        ("monotonic_ns", ctypes.c_int64),
        ("messages_in", ctypes.c_uint64),
        ("messages_out", ctypes.c_uint64),
        ("dropped", ctypes.c_uint64),
        ("rejected", ctypes.c_uint64),
        ("latency_ns", ctypes.c_uint64 * 3),
        ("counters", ctypes.c_uint64 * 8),
        ("allocations", ctypes.c_uint64),
        ("max_resident_bytes", ctypes.c_uint64),
    ]

    @staticmethod
    def type_name() -> str:
        return "swarm::StageStatus"


class Odometry(ctypes.Structure):
    """`swarm_schemas::Odometry` on `v<id>/odom`: the vehicle's wheel odometry."""

    _fields_ = [
        ("vehicle_id", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32),
        ("sequence", ctypes.c_uint64),
        ("stamp", FleetStamp),
        ("pose", Pose2),  # odometry frame: dead reckoning since the start
        ("twist", Twist2),  # vehicle frame
        ("increment_covariance", ctypes.c_double * 9),  # of the motion since the previous message
    ]

    @staticmethod
    def type_name() -> str:
        return "swarm::Odometry"


class VehiclePose(ctypes.Structure):
    """`swarm_schemas::VehiclePose` on `v<id>/pose`: the vehicle's map pose from its own
    localisation (source 4, external; state 2 while it tracks, 3 when lost)."""

    _fields_ = [
        ("vehicle_id", ctypes.c_uint32),
        ("state", ctypes.c_uint8),
        ("source", ctypes.c_uint8),
        ("reserved", ctypes.c_uint8 * 2),
        ("stamp", FleetStamp),
        ("scan_sequence", ctypes.c_uint64),
        ("pose", Pose2),
        ("covariance", ctypes.c_double * 9),
        ("twist", Twist2),
        ("match_share", ctypes.c_float),
        ("matched", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name() -> str:
        return "swarm::VehiclePose"


_libc = ctypes.CDLL(None, use_errno=True)
# syscall(SYS_futex, uaddr, FUTEX_WAKE, n, …): typed, or ctypes would pass the address as a C int.
_libc.syscall.restype = ctypes.c_long
_libc.syscall.argtypes = [ctypes.c_long, ctypes.c_void_p, ctypes.c_int, ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int]
_SYS_FUTEX = 202  # x86_64
_FUTEX_WAKE = 1


class Doorbell:
    """A topic's doorbell: `/dev/shm/<prefix>bell.<topic, / as .>`, 64 bytes, a ring counter and
    a waiter count (runtime/src/doorbell.rs). One publisher per topic, so the plain increment of
    the counter is not raced; waiters are woken with FUTEX_WAKE only when there are any."""

    def __init__(self, prefix: str, topic: str):
        path = f"/dev/shm/{prefix}bell.{topic.replace('/', '.')}"
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o600)
        try:
            if os.fstat(fd).st_size < 64:
                os.ftruncate(fd, 64)
            self._map = mmap.mmap(fd, 64)
        finally:
            os.close(fd)
        self._rings = ctypes.c_uint32.from_buffer(self._map, 0)
        self._waiters = ctypes.c_uint32.from_buffer(self._map, 4)

    def ring(self) -> None:
        self._rings.value = (self._rings.value + 1) & 0xFFFFFFFF
        if self._waiters.value > 0:
            _libc.syscall(_SYS_FUTEX, ctypes.addressof(self._rings), _FUTEX_WAKE, 0x7FFFFFFF, None, None, 0)


class Plugin:
    """Joins the instance and keeps the plug-in's topics: `publish_scan(fill)` loans a sample,
    lets `fill(scan)` write it in place, sends it and rings; `heartbeat()` when due."""

    HEARTBEAT_S = 0.2

    def __init__(self, name: str):
        self.name = name
        self.config = tomllib.loads(os.environ.get("SWARM_STAGE_CONFIG", ""))
        self.prefix = os.environ.get("SWARM_IOX2_PREFIX", "swarm_")
        self.vehicle = int(self.config["vehicle"])
        self.sensor = int(self.config["sensor"])
        config = iox2.config.default()
        config.global_cfg.prefix = iox2.FileName.new(self.prefix)
        self.node = iox2.NodeBuilder.new().name(iox2.NodeName.new(name)).config(config).create(iox2.ServiceType.Ipc)
        scan_topic = f"v{self.vehicle}/s{self.sensor}/scan"
        self.scans = self._publisher(scan_topic, LaserScan)
        self.scan_bell = Doorbell(self.prefix, scan_topic)
        self.status = self._publisher(f"status/{name}", StageStatus)
        self.status_bell = Doorbell(self.prefix, f"status/{name}")
        self.started = time.monotonic_ns()
        self.beat = 0
        self.published = 0
        self.next_beat = 0.0

    def _publisher(self, topic: str, payload):
        # The queue sizes every process of the runtime asks for (runtime/src/lib.rs, `qos`).
        service = (
            self.node.service_builder(iox2.ServiceName.new(f"swarm/{topic}"))
            .publish_subscribe(payload)
            .subscriber_max_buffer_size(128)
            .subscriber_max_borrowed_samples(8)
            .history_size(0)
            .max_publishers(8)
            .max_subscribers(16)
            .max_nodes(64)
            .enable_safe_overflow(True)
            .open_or_create()
        )
        return service.publisher_builder().create()

    def publish_scan(self, fill) -> None:
        sample = self.scans.loan_uninit()
        scan = sample.payload().contents  # the shared-memory sample itself: written in place
        ctypes.memset(ctypes.addressof(scan), 0, ctypes.sizeof(LaserScan))
        fill(scan)
        sample.assume_init().send()
        self.scan_bell.ring()
        self.published += 1

    def publish_odometry(self, fill) -> None:
        """Publishes the vehicle's wheel odometry on `v<vehicle>/odom` (`fill(odometry)` writes
        it in place); the localise stage localises on it, the scanner stages stamp with it."""
        self._publish_on(f"v{self.vehicle}/odom", Odometry, fill)

    def publish_pose(self, fill) -> None:
        """Publishes the vehicle's own map pose on `v<vehicle>/pose` (`fill(pose)` writes it in
        place): a vehicle with its own localisation, run without the `localise` stage."""
        self._publish_on(f"v{self.vehicle}/pose", VehiclePose, fill)

    def _publish_on(self, topic: str, payload, fill) -> None:
        if not hasattr(self, "_extra"):
            self._extra = {}
        if topic not in self._extra:
            self._extra[topic] = (self._publisher(topic, payload), Doorbell(self.prefix, topic))
        publisher, bell = self._extra[topic]
        sample = publisher.loan_uninit()
        message = sample.payload().contents
        ctypes.memset(ctypes.addressof(message), 0, ctypes.sizeof(payload))
        message.vehicle_id = self.vehicle
        fill(message)
        sample.assume_init().send()
        bell.ring()

    def heartbeat(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now < self.next_beat:
            return
        self.next_beat = now + self.HEARTBEAT_S
        self.beat += 1
        sample = self.status.loan_uninit()
        s = sample.payload().contents
        ctypes.memset(ctypes.addressof(s), 0, ctypes.sizeof(StageStatus))
        encoded = self.name.encode()[:32]
        ctypes.memmove(s.name, encoded, len(encoded))
        s.pid = os.getpid()
        s.beat = self.beat
        s.monotonic_ns = time.monotonic_ns() - self.started
        s.messages_out = self.published
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    s.max_resident_bytes = int(line.split()[1]) * 1024
        sample.assume_init().send()
        self.status_bell.ring()
