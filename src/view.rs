//! Pipeline messages in Foxglove's well-known schemas: a live view (`swarm view`, the Foxglove
//! WebSocket protocol) and Foxglove-readable MCAP (`swarm export-foxglove`), from one conversion.
//!
//! Everything is drawn in the `map` frame, so that no frame-transform timing can misplace it:
//!
//! | topic | schema | what |
//! |---|---|---|
//! | `/v{V}/s{S}/scan` | `foxglove.LaserScan` | each vehicle's raw scan, in frame `v{V}/s{S}` |
//! | `/tf` | `foxglove.FrameTransforms` | `map → v{V}` (vehicle pose) and `v{V} → v{V}/s{S}` (mount) |
//! | `/ego/points` | `foxglove.PointCloud` | every fused scan's points (x, y, range) |
//! | `/ego/lines` | `foxglove.SceneUpdate` | extracted lines, one entity per scan |
//! | `/ego/candidates` | `foxglove.SceneUpdate` | vehicle candidates (outline boxes, by shape) |
//! | `/ego/detections` | `foxglove.SceneUpdate` | verified vehicles: outline, identity, contributors |
//! | `/clock/state`, `/ego/gate`, `/link/status`, `/status/*` | JSON | counters and states, for Foxglove's raw-message and plot panels |
//!
//! Every schema type has a form here; the status types have no geometry, so JSON it is.

use std::collections::BTreeMap;
use std::sync::Arc;

use foxglove::messages as fg;
use foxglove::{Channel, Context, PartialMetadata, RawChannel};
use swarm_classify::ClassifyConfig;
use swarm_schemas::topics::MessageKind;
use swarm_schemas::*;

/// Fleet stamp (ns) as a Foxglove timestamp (clamped to what it can hold).
pub fn timestamp(ns: i64) -> fg::Timestamp {
    let ns = ns.max(0) as u64;
    fg::Timestamp::new((ns / 1_000_000_000).min(u32::MAX as u64) as u32, (ns % 1_000_000_000) as u32)
}

/// A planar pose as a 3D pose at height `z` (yaw about z).
pub fn pose3(p: &Pose2, z: f64) -> fg::Pose {
    let half = p.theta / 2.0;
    fg::Pose {
        position: Some(fg::Vector3 { x: p.x, y: p.y, z }),
        orientation: Some(fg::Quaternion { x: 0.0, y: 0.0, z: half.sin(), w: half.cos() }),
    }
}

fn color(r: f64, g: f64, b: f64, a: f64) -> Option<fg::Color> {
    Some(fg::Color { r, g, b, a })
}

/// The frame of a vehicle's sensor.
pub fn sensor_frame(h: &Header) -> String {
    format!("v{}/s{}", h.vehicle_id, h.sensor_id)
}

/// A raw scan in its sensor's frame.
pub fn laser_scan(s: &LaserScan) -> fg::LaserScan {
    let n = s.ranges.len();
    fg::LaserScan {
        timestamp: Some(timestamp(s.header.stamp.ns)),
        frame_id: sensor_frame(&s.header),
        pose: Some(pose3(&Pose2::default(), 0.0)),
        start_angle: s.angle_min as f64,
        end_angle: s.angle_min as f64 + s.angle_increment as f64 * n.saturating_sub(1) as f64,
        ranges: s.ranges.iter().map(|&r| r as f64).collect(),
        intensities: s.intensities.iter().map(|&i| i as f64).collect(),
    }
}

/// `map → v{V}` and `v{V} → v{V}/s{S}` of a scan's header.
pub fn transforms(h: &Header) -> fg::FrameTransforms {
    let t = |parent: String, child: String, p: &Pose2| {
        let pose = pose3(p, 0.0);
        fg::FrameTransform {
            timestamp: Some(timestamp(h.stamp.ns)),
            parent_frame_id: parent,
            child_frame_id: child,
            translation: pose.position,
            rotation: pose.orientation,
        }
    };
    let vehicle = format!("v{}", h.vehicle_id);
    fg::FrameTransforms {
        transforms: vec![t("map".into(), vehicle.clone(), &h.vehicle_pose), t(vehicle, sensor_frame(h), &h.sensor_mount)],
    }
}

/// The fused points of one scan, in the map frame (fields x, y, range: float32).
pub fn point_cloud(p: &PointScan) -> fg::PointCloud {
    let mut data = Vec::with_capacity(p.points.len() * 12);
    for q in p.points.iter() {
        for v in [q.position.x, q.position.y, q.range] {
            data.extend_from_slice(&v.to_le_bytes());
        }
    }
    let field = |name: &str, offset| fg::PackedElementField {
        name: name.into(),
        offset,
        r#type: fg::packed_element_field::NumericType::Float32 as i32,
    };
    fg::PointCloud {
        timestamp: Some(timestamp(p.header.stamp.ns)),
        frame_id: "map".into(),
        pose: Some(pose3(&p.frame_pose, 0.0)),
        point_stride: 12,
        fields: vec![field("x", 0), field("y", 4), field("range", 8)],
        data: data.into(),
    }
}

fn entity(id: String, stamp_ns: i64) -> fg::SceneEntity {
    fg::SceneEntity {
        timestamp: Some(timestamp(stamp_ns)),
        frame_id: "map".into(),
        id,
        // A scan's entity stands until the same scan stream's next one replaces it.
        lifetime: Some(fg::Duration::new(0, 200_000_000)),
        ..Default::default()
    }
}

/// One scan's lines as a line list, in the map frame.
pub fn lines_scene(l: &LineScan) -> fg::SceneUpdate {
    let mut e = entity(format!("lines/{}", sensor_frame(&l.header)), l.header.stamp.ns);
    let points =
        l.lines.iter().flat_map(|s| [s.start, s.end]).map(|p| fg::Point3 { x: p.x as f64, y: p.y as f64, z: 0.02 }).collect();
    e.lines.push(fg::LinePrimitive {
        r#type: fg::line_primitive::Type::LineList as i32,
        pose: Some(pose3(&l.frame_pose, 0.0)),
        thickness: 0.04,
        points,
        color: color(0.2, 0.6, 1.0, 1.0),
        ..Default::default()
    });
    fg::SceneUpdate { entities: vec![e], ..Default::default() }
}

/// One scan's candidates as outline boxes (blue: one side, green: L, orange: partial or occluded).
pub fn candidates_scene(c: &CandidateSet) -> fg::SceneUpdate {
    let mut e = entity(format!("candidates/{}", sensor_frame(&c.header)), c.header.stamp.ns);
    for k in c.candidates.iter() {
        let rgb = match CandidateShape::from_u8(k.shape) {
            Some(CandidateShape::LShape) => (0.2, 0.9, 0.3),
            Some(CandidateShape::SingleSide) => (0.2, 0.5, 1.0),
            _ => (1.0, 0.6, 0.1),
        };
        e.cubes.push(fg::CubePrimitive {
            pose: Some(pose3(&c.frame_pose.compose(&k.pose), 0.05)),
            size: Some(fg::Vector3 { x: k.length as f64, y: k.width as f64, z: 0.1 }),
            color: color(rgb.0, rgb.1, rgb.2, 0.35),
        });
    }
    fg::SceneUpdate { entities: vec![e], ..Default::default() }
}

/// Verified vehicles: their outline at the map pose, and a label with identity and contributors.
pub fn detections_scene(d: &DetectionSet, outlines: &ClassifyConfig) -> fg::SceneUpdate {
    let mut e = entity(format!("detections/v{}", d.header.vehicle_id), d.header.stamp.ns);
    for v in d.detections.iter() {
        let o = if v.loaded != 0 { outlines.loaded } else { outlines.unloaded };
        let (r, g, b) = if v.loaded != 0 { (0.95, 0.3, 0.2) } else { (0.95, 0.85, 0.2) };
        e.cubes.push(fg::CubePrimitive {
            pose: Some(pose3(&v.map_pose, 0.25)),
            size: Some(fg::Vector3 { x: o.length, y: o.width, z: 0.5 }),
            color: color(r, g, b, 0.6),
        });
        let by: Vec<String> = v.contributors.iter().map(|c| c.to_string()).collect();
        e.texts.push(fg::TextPrimitive {
            pose: Some(pose3(&v.map_pose, 0.8)),
            billboard: true,
            font_size: 14.0,
            scale_invariant: true,
            color: color(1.0, 1.0, 1.0, 1.0),
            text: format!("{} id {:.2} by [{}]", if v.loaded != 0 { "loaded" } else { "unloaded" }, v.identity, by.join(", ")),
        });
    }
    fg::SceneUpdate { entities: vec![e], ..Default::default() }
}

/// Foxglove channels in one context, logged to whatever sinks it has (a WebSocket server, an
/// MCAP writer). Channels are made on first use.
pub struct FoxgloveOut {
    context: Arc<Context>,
    outlines: ClassifyConfig,
    scans: BTreeMap<String, Channel<fg::LaserScan>>,
    tf: Channel<fg::FrameTransforms>,
    points: Channel<fg::PointCloud>,
    scenes: BTreeMap<&'static str, Channel<fg::SceneUpdate>>,
    json: BTreeMap<String, Arc<RawChannel>>,
}

impl FoxgloveOut {
    /// Channels in `context`; detections are drawn with `outlines`.
    pub fn new(context: &Arc<Context>, outlines: ClassifyConfig) -> Self {
        let scene = |topic: &'static str| (topic, context.channel_builder(format!("/{topic}")).build::<fg::SceneUpdate>());
        Self {
            context: context.clone(),
            outlines,
            scans: BTreeMap::new(),
            tf: context.channel_builder("/tf").build(),
            points: context.channel_builder(format!("/{}", topics::POINTS)).build(),
            scenes: [scene(topics::LINES), scene(topics::CANDIDATES), scene(topics::DETECTIONS)].into_iter().collect(),
            json: BTreeMap::new(),
        }
    }

    /// Converts one message of `topic` (CDR, as a tap or a recording gives it) and logs it.
    pub fn log(&mut self, topic: &str, cdr: &[u8], log_time_ns: u64) -> Result<(), String> {
        let kind = MessageKind::of_topic(topic).ok_or_else(|| format!("{topic}: no known type"))?;
        let decode_error = |e: swarm_record::RecordError| format!("{topic}: {e}");
        match kind {
            MessageKind::LaserScan => {
                let s: LaserScan = swarm_record::decode(cdr).map_err(decode_error)?;
                let channel = match self.scans.get(topic) {
                    Some(c) => c,
                    None => {
                        let c = self.context.channel_builder(format!("/{topic}")).build();
                        self.scans.entry(topic.to_string()).or_insert(c)
                    }
                };
                channel.log_with_time(&laser_scan(&s), log_time_ns);
                self.tf.log_with_time(&transforms(&s.header), log_time_ns);
            }
            MessageKind::PointScan => {
                let p: PointScan = swarm_record::decode(cdr).map_err(decode_error)?;
                self.points.log_with_time(&point_cloud(&p), log_time_ns);
            }
            MessageKind::LineScan => {
                let l: LineScan = swarm_record::decode(cdr).map_err(decode_error)?;
                self.scenes[topics::LINES].log_with_time(&lines_scene(&l), log_time_ns);
            }
            MessageKind::CandidateSet => {
                let c: CandidateSet = swarm_record::decode(cdr).map_err(decode_error)?;
                self.scenes[topics::CANDIDATES].log_with_time(&candidates_scene(&c), log_time_ns);
            }
            MessageKind::DetectionSet => {
                let d: DetectionSet = swarm_record::decode(cdr).map_err(decode_error)?;
                self.scenes[topics::DETECTIONS].log_with_time(&detections_scene(&d, &self.outlines), log_time_ns);
            }
            MessageKind::ClockState
            | MessageKind::LinkStatus
            | MessageKind::GateStatus
            | MessageKind::StageStatus
            | MessageKind::Odometry
            | MessageKind::VehiclePose
            | MessageKind::TrackSet
            | MessageKind::CollisionWarning => {
                let json = crate::tap::cdr_to_json(kind, cdr)?;
                let channel = match self.json.get(topic) {
                    Some(c) => c,
                    None => {
                        let schema = foxglove::Schema::new(
                            format!("swarm.{}", kind.name()),
                            "jsonschema",
                            br#"{"type":"object"}"#.as_slice(),
                        );
                        let c = self
                            .context
                            .channel_builder(format!("/{topic}"))
                            .message_encoding("json")
                            .schema(schema)
                            .build_raw()
                            .map_err(|e| format!("{topic}: {e}"))?;
                        self.json.entry(topic.to_string()).or_insert(c)
                    }
                };
                channel.log_with_meta(json.as_bytes(), PartialMetadata { log_time: Some(log_time_ns) });
            }
        }
        Ok(())
    }
}

/// `swarm view`: serves instance `prefix` to Foxglove on `host:port` (0: any free port) until
/// `end`, a signal, or the instance ends; `on_ready` gets the bound port. Returns messages sent.
pub fn serve(
    prefix: &str,
    host: &str,
    port: u16,
    outlines: ClassifyConfig,
    end: Option<std::time::Instant>,
    signals: Option<&crate::TerminationSignals>,
    on_ready: impl FnOnce(u16),
) -> Result<u64, String> {
    let context = Context::new();
    let server = foxglove::WebSocketServer::new()
        .name(format!("swarm {prefix}"))
        .bind(host, port)
        .context(&context)
        .start_blocking()
        .map_err(|e| format!("foxglove server on {host}:{port}: {e}"))?;
    on_ready(server.port());
    let mut out = FoxgloveOut::new(&context, outlines);
    let mut sent = 0u64;
    let result = crate::tap::joined(prefix, "view", |runtime| {
        let mut clock = swarm_runtime::FleetClock::new(runtime, 1_000_000).map_err(|e| e.to_string())?;
        crate::tap::follow_all(runtime, &[], end, signals, |tap, cdr, tapped| {
            let log_time = tapped.stamp_ns.unwrap_or_else(|| clock.now().stamp.ns).max(0) as u64;
            sent += 1;
            out.log(&tap.topic, cdr, log_time)
        })
    });
    server.stop().wait_blocking();
    result.map(|()| sent)
}

/// `swarm export-foxglove`: a recording (`swarm record`) as Foxglove-schema MCAP.
pub fn export(input: &[std::path::PathBuf], output: &std::path::Path, outlines: ClassifyConfig) -> Result<u64, String> {
    let context = Context::new();
    let writer = foxglove::McapWriter::new()
        .context(&context)
        .create_new_buffered_file(output)
        .map_err(|e| format!("{}: {e}", output.display()))?;
    let mut out = FoxgloveOut::new(&context, outlines);
    let mut written = 0u64;
    for path in input {
        let recording = swarm_record::Recording::read(path).map_err(|e| e.to_string())?;
        for m in &recording.messages {
            out.log(&m.topic, &m.data, m.log_time_ns)?;
            written += 1;
        }
    }
    writer.close().map_err(|e| format!("{}: {e}", output.display()))?;
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_scan_keeps_its_geometry_and_frames() {
        let mut s = LaserScan::default();
        s.header.vehicle_id = 2;
        s.header.stamp.ns = 1_500_000_000_250_000_000;
        s.header.vehicle_pose = Pose2::new(3.0, 4.0, std::f64::consts::FRAC_PI_2);
        s.header.sensor_mount = Pose2::new(0.3, 0.0, 0.0);
        s.angle_min = -2.0;
        s.angle_increment = 0.5;
        for r in [1.0, 2.0, 3.0] {
            s.ranges.push(r).unwrap();
        }
        let f = laser_scan(&s);
        assert_eq!(f.frame_id, "v2/s0");
        assert_eq!((f.start_angle, f.end_angle), (-2.0, -1.0));
        assert_eq!(f.ranges, vec![1.0, 2.0, 3.0]);
        let ts = f.timestamp.unwrap();
        assert_eq!((ts.sec(), ts.nsec()), (1_500_000_000, 250_000_000));
        let t = transforms(&s.header);
        assert_eq!(t.transforms[0].parent_frame_id, "map");
        assert_eq!(t.transforms[0].child_frame_id, "v2");
        let q = t.transforms[0].rotation.unwrap();
        assert!((q.z - (std::f64::consts::FRAC_PI_4).sin()).abs() < 1e-12 && (q.w - q.z).abs() < 1e-12);
        assert_eq!(t.transforms[1].child_frame_id, "v2/s0");
        assert_eq!(t.transforms[1].translation.unwrap().x, 0.3);
    }

    #[test]
    fn candidates_and_detections_are_placed_in_the_map() {
        let mut c = CandidateSet::default();
        c.frame_pose = Pose2::new(10.0, 0.0, std::f64::consts::FRAC_PI_2);
        c.candidates
            .push(VehicleCandidate { pose: Pose2::new(2.0, 0.0, 0.0), length: 1.2, width: 0.8, ..Default::default() })
            .unwrap();
        let scene = candidates_scene(&c);
        let cube = scene.entities[0].cubes[0];
        let p = cube.pose.unwrap().position.unwrap();
        // 2 m ahead of a vehicle at (10, 0) facing +y: (10, 2).
        assert!((p.x - 10.0).abs() < 1e-12 && (p.y - 2.0).abs() < 1e-12, "{p:?}");
        assert_eq!(cube.size.unwrap().x, 1.2f32 as f64);

        let mut d = DetectionSet::default();
        let mut v = Detection { map_pose: Pose2::new(1.0, 2.0, 0.0), identity: 0.9, loaded: 1, ..Default::default() };
        v.contributors.push(0).unwrap();
        v.contributors.push(2).unwrap();
        d.detections.push(v).unwrap();
        let outlines = ClassifyConfig::default();
        let scene = detections_scene(&d, &outlines);
        assert_eq!(scene.entities[0].cubes[0].size.unwrap().x, outlines.loaded.length);
        assert_eq!(scene.entities[0].texts[0].text, "loaded id 0.90 by [0, 2]");
    }

    #[test]
    fn a_point_cloud_packs_three_floats_per_point() {
        let mut p = PointScan::default();
        p.points.push(ScanPoint { position: Point2::new(1.0, 2.0), range: 3.0, ..Default::default() }).unwrap();
        let cloud = point_cloud(&p);
        assert_eq!(cloud.point_stride, 12);
        assert_eq!(&cloud.data[..], [1.0f32, 2.0, 3.0].iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<_>>().as_slice());
    }
}
