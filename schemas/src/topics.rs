//! Topic names of the pipeline and the message type each one carries.
//!
//! Lives beside the messages (not in the runtime, which knows no perception): the stages, the
//! supervisor and the tools (`swarm record`, `echo`, `hz`, `topics`) all name topics from here,
//! and a tool that finds a topic in a running instance learns its type with [`MessageKind::of_topic`].

/// Raw scans of vehicle `vehicle`, sensor `sensor`.
pub fn scan(vehicle: u32, sensor: u32) -> String {
    format!("v{vehicle}/s{sensor}/scan")
}
/// Wheel odometry ([`Odometry`](crate::Odometry)) of vehicle `vehicle`.
pub fn odom(vehicle: u32) -> String {
    format!("v{vehicle}/odom")
}
/// Map pose ([`VehiclePose`](crate::VehiclePose)) of vehicle `vehicle`.
pub fn pose(vehicle: u32) -> String {
    format!("v{vehicle}/pose")
}
/// The object list ([`TrackSet`](crate::TrackSet)) peer `vehicle` shared over the link,
/// republished here by the link stage.
pub fn shared_tracks(vehicle: u32) -> String {
    format!("v{vehicle}/tracks")
}
/// The vehicle of a topic `v{vehicle}/{leaf}`.
pub fn parse_vehicle_topic(topic: &str, leaf: &str) -> Option<u32> {
    let vehicle = topic.strip_prefix('v')?.strip_suffix(leaf)?.strip_suffix('/')?;
    if vehicle.is_empty() || !vehicle.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    vehicle.parse().ok()
}
/// Points of all scans in the ego frame.
pub const POINTS: &str = "ego/points";
/// Lines of all scans.
pub const LINES: &str = "ego/lines";
/// Candidates of all scans.
pub const CANDIDATES: &str = "ego/candidates";
/// Verified detections.
pub const DETECTIONS: &str = "ego/detections";
/// The ego's tracks ([`TrackSet`](crate::TrackSet)).
pub const TRACKS: &str = "ego/tracks";
/// The ego's collision warning ([`CollisionWarning`](crate::CollisionWarning)).
pub const WARNING: &str = "ego/warning";
/// The clock service's [`ClockState`](crate::ClockState).
pub const CLOCK: &str = "clock/state";
/// The link stage's [`LinkStatus`](crate::LinkStatus).
pub const LINK_STATUS: &str = "link/status";
/// The link stage's inbox doorbell (network thread → stage thread; no iceoryx2 service).
pub const LINK_INBOX: &str = "link/inbox";
/// The ROS 2 bridge's [`Ros2Status`](crate::Ros2Status): per ROS topic what went out and came
/// in. Not a [`MessageKind`]: `swarm status` shows it, the recorder leaves it alone.
pub const ROS2_STATUS: &str = "ros2/status";
/// The ROS 2 bridge's inbox doorbell (DDS thread → stage thread; no iceoryx2 service).
pub const ROS2_INBOX: &str = "ros2/inbox";
/// The detect stage's per-stream [`GateStatus`](crate::GateStatus).
pub const GATE: &str = "ego/gate";
/// Heartbeat and counters of stage `name`.
pub fn status(name: &str) -> String {
    format!("status/{name}")
}

/// The [`StageTrace`](crate::StageTrace)s of stage `name`: one per scan it passed on. Not a
/// [`MessageKind`]: the recorder and the tools leave it alone, it is the benchmark's.
pub fn trace(name: &str) -> String {
    format!("trace/{name}")
}

/// `(vehicle, sensor)` of a scan topic `v{vehicle}/s{sensor}/scan`.
pub fn parse_scan(topic: &str) -> Option<(u32, u32)> {
    let rest = topic.strip_prefix('v')?.strip_suffix("/scan")?;
    let (vehicle, sensor) = rest.split_once("/s")?;
    let number = |s: &str| if s.bytes().all(|b| b.is_ascii_digit()) { s.parse().ok() } else { None };
    Some((number(vehicle)?, number(sensor)?))
}

/// The message types that travel on topics.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum MessageKind {
    /// [`LaserScan`](crate::LaserScan) on `v*/s*/scan`.
    LaserScan,
    /// [`PointScan`](crate::PointScan) on [`POINTS`].
    PointScan,
    /// [`LineScan`](crate::LineScan) on [`LINES`].
    LineScan,
    /// [`CandidateSet`](crate::CandidateSet) on [`CANDIDATES`].
    CandidateSet,
    /// [`DetectionSet`](crate::DetectionSet) on [`DETECTIONS`].
    DetectionSet,
    /// [`ClockState`](crate::ClockState) on [`CLOCK`].
    ClockState,
    /// [`LinkStatus`](crate::LinkStatus) on [`LINK_STATUS`].
    LinkStatus,
    /// [`GateStatus`](crate::GateStatus) on [`GATE`].
    GateStatus,
    /// [`StageStatus`](crate::StageStatus) on `status/*`.
    StageStatus,
    /// [`Odometry`](crate::Odometry) on `v*/odom`.
    Odometry,
    /// [`VehiclePose`](crate::VehiclePose) on `v*/pose`.
    VehiclePose,
    /// [`TrackSet`](crate::TrackSet) on [`TRACKS`] and `v*/tracks` (peers' object lists).
    TrackSet,
    /// [`CollisionWarning`](crate::CollisionWarning) on [`WARNING`].
    CollisionWarning,
}

impl MessageKind {
    /// Every kind.
    pub const ALL: [MessageKind; 13] = [
        Self::LaserScan,
        Self::PointScan,
        Self::LineScan,
        Self::CandidateSet,
        Self::DetectionSet,
        Self::ClockState,
        Self::LinkStatus,
        Self::GateStatus,
        Self::StageStatus,
        Self::Odometry,
        Self::VehiclePose,
        Self::TrackSet,
        Self::CollisionWarning,
    ];

    /// The type a topic carries; `None` for a name the pipeline does not use.
    pub fn of_topic(topic: &str) -> Option<Self> {
        Some(match topic {
            POINTS => Self::PointScan,
            LINES => Self::LineScan,
            CANDIDATES => Self::CandidateSet,
            DETECTIONS => Self::DetectionSet,
            TRACKS => Self::TrackSet,
            WARNING => Self::CollisionWarning,
            CLOCK => Self::ClockState,
            LINK_STATUS => Self::LinkStatus,
            GATE => Self::GateStatus,
            t if t.starts_with("status/") && t.len() > "status/".len() => Self::StageStatus,
            t if parse_scan(t).is_some() => Self::LaserScan,
            t if parse_vehicle_topic(t, "odom").is_some() => Self::Odometry,
            t if parse_vehicle_topic(t, "pose").is_some() => Self::VehiclePose,
            t if parse_vehicle_topic(t, "tracks").is_some() => Self::TrackSet,
            _ => return None,
        })
    }

    /// The Rust type's name (as in `swarm_schemas`).
    pub fn name(self) -> &'static str {
        match self {
            Self::LaserScan => "LaserScan",
            Self::PointScan => "PointScan",
            Self::LineScan => "LineScan",
            Self::CandidateSet => "CandidateSet",
            Self::DetectionSet => "DetectionSet",
            Self::ClockState => "ClockState",
            Self::LinkStatus => "LinkStatus",
            Self::GateStatus => "GateStatus",
            Self::StageStatus => "StageStatus",
            Self::Odometry => "Odometry",
            Self::VehiclePose => "VehiclePose",
            Self::TrackSet => "TrackSet",
            Self::CollisionWarning => "CollisionWarning",
        }
    }

    /// The kind whose [`name`](Self::name) is `name`.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_pipeline_topic_has_its_kind() {
        assert_eq!(MessageKind::of_topic(&scan(12, 3)), Some(MessageKind::LaserScan));
        assert_eq!(parse_scan(&scan(12, 3)), Some((12, 3)));
        assert_eq!(MessageKind::of_topic(&status("detect")), Some(MessageKind::StageStatus));
        assert_eq!(MessageKind::of_topic(DETECTIONS), Some(MessageKind::DetectionSet));
        assert_eq!(MessageKind::of_topic(TRACKS), Some(MessageKind::TrackSet));
        assert_eq!(MessageKind::of_topic(&shared_tracks(4)), Some(MessageKind::TrackSet));
        assert_eq!(MessageKind::of_topic(WARNING), Some(MessageKind::CollisionWarning));
        assert_eq!(MessageKind::of_topic(LINK_INBOX), None);
        assert_eq!(MessageKind::of_topic(&odom(4)), Some(MessageKind::Odometry));
        assert_eq!(MessageKind::of_topic(&pose(12)), Some(MessageKind::VehiclePose));
        for bad in ["v/odom", "vx/pose", "v1/s0/pose", "v1pose"] {
            assert_eq!(MessageKind::of_topic(bad), None, "{bad}");
        }
        for bad in ["v/s0/scan", "v1/s/scan", "v1/s2/scans", "vx/s0/scan", "v+1/s0/scan", "status/"] {
            assert_eq!(MessageKind::of_topic(bad), None, "{bad}");
        }
        for k in MessageKind::ALL {
            assert_eq!(MessageKind::from_name(k.name()), Some(k));
        }
    }
}
