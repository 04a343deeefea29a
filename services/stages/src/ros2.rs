//! The ROS 2 bridge stage process: ROS 2's own wire protocol (DDS/RTPS, through `ros2-client` on
//! RustDDS, no ROS installation), as a ROS 2 node named `[ros2] node_name` on domain
//! `[ros2] domain_id`.
//!
//! Out (the pipeline's topics, converted by `swarm_ros2`): every scan as `sensor_msgs/LaserScan`
//! on `<ns>/v{V}/s{S}/scan`, `swarm_msgs/DetectionArray` on `<ns>/detections`, `TrackArray` on
//! `<ns>/tracks` (and as `visualization_msgs/MarkerArray` on `<ns>/markers` for rviz),
//! `CollisionWarning` on `<ns>/collision_warning`, the ego's
//! `geometry_msgs/PoseWithCovarianceStamped` on `<ns>/pose`, and `/tf` (map → vehicle → sensor).
//! In: `sensor_msgs/LaserScan` of ROS drivers as the ego's sensors (stamped into fleet time and
//! with the vehicle's pose like every scanner's), `nav_msgs/Odometry` as the ego's odometry,
//! `geometry_msgs/PoseWithCovarianceStamped` as its own localisation.
//!
//! Two threads, as in the link stage: a DDS thread sleeps in `mio` on the subscriptions, copies
//! each decoded message into a free slot (allocated at start) and rings the stage's inbox
//! doorbell; the stage thread sleeps on that doorbell and on the pipeline's topics, checks and
//! converts, publishes. RustDDS allocates per message inside (serialisation, history cache):
//! the bridge is the edge to another middleware, and its cost is measured, not zero.
//!
//! QoS as ROS 2 gives it: scans are sensor data (best effort, keep last 5, volatile); detections,
//! tracks, the warning and the pose reliable, keep last 10; `/tf` reliable, keep last 100 (what
//! tf2 listeners ask for). A reliable writer never blocks the stage: a full send window fails
//! at once and the message is counted as dropped. Inputs are read best effort, which matches
//! either kind of writer.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crossbeam_queue::ArrayQueue;
use ros2_client::qos::{Durability, History, Reliability, WhenFull};
use ros2_client::{Context, MessageTypeName, Name, Node, NodeName, NodeOptions, QosProfile};
use rustdds::mio1::{Events, Interest, Poll, Token, Waker};
use serde::{Deserialize, Serialize};
use swarm_ros2::{Rejection, Ros2Settings};
use swarm_runtime::{topics, Doorbell, Event, FleetClock, Flow, Publisher, Stage, Subscriber};
use swarm_schemas::ros2::{self as ros, RosMessage};
use swarm_schemas::{
    CollisionWarning, DetectionSet, LaserScan, Odometry, Pose2, Ros2Status, Ros2TopicCounts, TrackSet, VehiclePose,
    MAX_ROS2_TOPICS,
};

/// Messages the inbox holds between the DDS thread and the stage thread (~140 KiB): at 25 Hz
/// with odometry at 50 Hz, 200 ms of a stalled stage.
const INBOX_SLOTS: usize = 16;

/// How often the bridge's [`Ros2Status`] is published.
const STATUS_PERIOD: Duration = Duration::from_millis(250);

/// Configuration of the process.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Ros2ProcessConfig {
    /// The ego vehicle.
    pub vehicle: u32,
    /// The streams whose scans are published (vehicle, sensor).
    pub streams: Vec<(u32, u32)>,
    /// The vehicles' outlines for the track markers: unloaded, loaded (length, width; m).
    pub outlines: [[f64; 2]; 2],
    /// `[ros2]`.
    pub ros2: Ros2Settings,
}

/// What the DDS thread hands over.
enum Incoming {
    Scan(usize, ros::LaserScan),
    Odometry(ros::Odometry),
    Pose(ros::PoseWithCovarianceStamped),
}

/// DDS thread → stage thread.
struct Inbox {
    free: ArrayQueue<Box<Incoming>>,
    full: ArrayQueue<Box<Incoming>>,
    bell: Doorbell,
    /// Per input topic (scans…, odometry, pose): messages that did not decode.
    malformed: Vec<AtomicU64>,
    /// Per input topic: messages lost because every slot was taken.
    full_drops: Vec<AtomicU64>,
    stop: AtomicBool,
}

impl Inbox {
    fn deliver(&self, input: usize, fill: impl FnOnce(&mut Incoming)) {
        let Some(mut slot) = self.free.pop() else {
            self.full_drops[input].fetch_add(1, Ordering::Relaxed);
            return;
        };
        fill(&mut slot);
        if let Err(slot) = self.full.push(slot) {
            // Cannot happen (as many places as slots), but never lose a buffer.
            self.full_drops[input].fetch_add(1, Ordering::Relaxed);
            let _ = self.free.push(slot);
            return;
        }
        self.bell.ring();
    }
}

/// One row of the status: a ROS topic and its counts.
struct Counted {
    topic: String,
    incoming: bool,
    counts: Ros2TopicCounts,
}

impl Counted {
    fn new(topic: String, incoming: bool) -> Self {
        Self { topic, incoming, counts: Ros2TopicCounts::default() }
    }

    fn reject(&mut self, why: Rejection) {
        self.counts.rejected[why as usize] += 1;
    }
}

fn qos_sensor_data() -> QosProfile {
    QosProfile::subscription_default().history(History::KeepLast { depth: 5 })
}

fn qos_reliable(depth: usize) -> QosProfile {
    QosProfile::subscription_default()
        .reliability(Reliability::Reliable { when_full: WhenFull::Fail })
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth })
}

type BoxError = Box<dyn std::error::Error + Send + Sync>;

/// A topic of this node: `ns`, then `path` (`v3/s0/scan`; `/tf` is absolute).
fn name(namespace: &str, path: &str) -> Result<Name, BoxError> {
    let full = if path.starts_with('/') { path.to_string() } else { format!("{}/{path}", namespace.trim_end_matches('/')) };
    let (ns, base) = Ros2Settings::split_topic(&full);
    Name::new(&ns, &base).map_err(|e| format!("ROS name {full:?}: {e:?}").into())
}

fn publisher<M: RosMessage + Serialize>(
    node: &mut Node,
    topic: &Name,
    qos: QosProfile,
) -> Result<ros2_client::Publisher<M>, BoxError> {
    let t = node.create_topic(topic, MessageTypeName::new(M::PACKAGE, M::TYPE), &qos)?;
    Ok(node.create_publisher::<M>(&t, None)?)
}

fn subscription<M: RosMessage + 'static>(node: &mut Node, topic: &str) -> Result<ros2_client::Subscription<M>, BoxError> {
    let (ns, base) = Ros2Settings::split_topic(topic);
    let name = Name::new(&ns, &base).map_err(|e| format!("ROS name {topic:?}: {e:?}"))?;
    let t = node.create_topic(&name, MessageTypeName::new(M::PACKAGE, M::TYPE), &qos_sensor_data())?;
    Ok(node.create_subscription::<M>(&t, None)?)
}

/// Takes everything a subscription holds: each decoded message delivered, each that did not
/// decode counted.
fn drain<M: serde::de::DeserializeOwned + 'static>(
    sub: &ros2_client::Subscription<M>,
    inbox: &Inbox,
    input: usize,
    wrap: impl Fn(M) -> Incoming,
) {
    loop {
        match sub.take() {
            Ok(Some((m, _info))) => inbox.deliver(input, |slot| *slot = wrap(m)),
            Ok(None) => break,
            Err(_) => {
                inbox.malformed[input].fetch_add(1, Ordering::Relaxed);
            }
        }
    }
}

/// The DDS thread: sleeps in mio on the subscriptions until the stage says stop.
fn receive(
    mut poll: Poll,
    scans: Vec<ros2_client::Subscription<ros::LaserScan>>,
    odometry: Option<ros2_client::Subscription<ros::Odometry>>,
    pose: Option<ros2_client::Subscription<ros::PoseWithCovarianceStamped>>,
    inbox: Arc<Inbox>,
) {
    let (odometry_input, pose_input) = (scans.len(), scans.len() + 1);
    let mut events = Events::with_capacity(16);
    while !inbox.stop.load(Ordering::Relaxed) {
        if poll.poll(&mut events, None).is_err() {
            continue; // EINTR
        }
        // Edge-triggered: after any event, take everything that has arrived anywhere.
        for (i, sub) in scans.iter().enumerate() {
            drain(sub, &inbox, i, |m| Incoming::Scan(i, m));
        }
        if let Some(sub) = &odometry {
            drain(sub, &inbox, odometry_input, Incoming::Odometry);
        }
        if let Some(sub) = &pose {
            drain(sub, &inbox, pose_input, Incoming::Pose);
        }
    }
}

/// The fleet stamp of a ROS stamp (an instant of this computer's clock), checked against `now`.
fn fleet_stamp(
    clock: &mut FleetClock,
    t: &ros::Time,
    now: i64,
    settings: &Ros2Settings,
) -> Result<swarm_schemas::FleetStamp, Rejection> {
    let host_ns = swarm_ros2::check_stamp(t, now, settings)?;
    Ok(swarm_ros2::incoming_bound(&clock.at(host_ns).stamp, settings))
}

/// Runs the process until SIGINT/SIGTERM.
pub fn run(stage_name: &str, config: &str) -> Result<(), BoxError> {
    let cfg: Ros2ProcessConfig = toml::from_str(config)?;
    let settings = &cfg.ros2;
    settings.validate()?;
    let ego = cfg.vehicle;
    let mut stage = Stage::new(stage_name)?;
    let rt = stage.runtime();

    // The pipeline's side.
    let scans_in: Vec<Subscriber<LaserScan>> =
        cfg.streams.iter().map(|&(v, s)| rt.subscriber::<LaserScan>(&topics::scan(v, s))).collect::<Result<_, _>>()?;
    let detections_in = rt.subscriber::<DetectionSet>(topics::DETECTIONS)?;
    let tracks_in = rt.subscriber::<TrackSet>(topics::TRACKS)?;
    let warning_in = rt.subscriber::<CollisionWarning>(topics::WARNING)?;
    let pose_in = rt.subscriber::<VehiclePose>(&topics::pose(ego))?;
    let scans_out: Vec<Publisher<LaserScan>> =
        settings.scans.iter().map(|s| rt.publisher::<LaserScan>(&topics::scan(ego, s.sensor))).collect::<Result<_, _>>()?;
    let odometry_out = settings.odometry.as_ref().map(|_| rt.publisher::<Odometry>(&topics::odom(ego))).transpose()?;
    let pose_out = settings.pose.as_ref().map(|_| rt.publisher::<VehiclePose>(&topics::pose(ego))).transpose()?;
    let status_out = rt.publisher::<Ros2Status>(topics::ROS2_STATUS)?;
    let mut stamper = (!settings.scans.is_empty()).then(|| crate::scanner::PoseStamper::new(&stage, ego, false)).transpose()?;
    let mut clock = FleetClock::new(stage.runtime(), 1_000_000)?;
    let inbox_bell = Doorbell::open(stage.runtime().prefix(), topics::ROS2_INBOX)?;

    // The ROS 2 side.
    let mut participant = rustdds::DomainParticipantBuilder::new(settings.domain_id);
    if settings.discovery_range == swarm_ros2::DiscoveryRange::Localhost {
        // Loopback has no multicast: discovery goes to the well-known unicast ports of
        // 127.0.0.1, and every reader is reached by unicast.
        participant = participant.with_only_networks([std::net::Ipv4Addr::LOCALHOST]);
    }
    let context = Context::from_domain_participant(participant.build()?)?;
    let node_ns = if settings.namespace.is_empty() { "/" } else { settings.namespace.as_str() };
    let mut node = context.new_node(
        NodeName::new(node_ns, &settings.node_name).map_err(|e| format!("[ros2] node: {e:?}"))?,
        NodeOptions::new().enable_rosout(false),
    )?;
    let ns = settings.namespace.as_str();
    let mut rows: Vec<Counted> = Vec::new();
    let mut scan_pubs = Vec::new();
    for &(v, s) in &cfg.streams {
        let topic = name(ns, &format!("v{v}/s{s}/scan"))?;
        scan_pubs.push(publisher::<ros::LaserScan>(&mut node, &topic, qos_sensor_data())?);
        rows.push(Counted::new(format!("{}/v{v}/s{s}/scan", ns), false));
    }
    let out_row = rows.len();
    let detections_pub = publisher::<ros::DetectionArray>(&mut node, &name(ns, "detections")?, qos_reliable(10))?;
    let tracks_pub = publisher::<ros::TrackArray>(&mut node, &name(ns, "tracks")?, qos_reliable(10))?;
    let warning_pub = publisher::<ros::CollisionWarning>(&mut node, &name(ns, "collision_warning")?, qos_reliable(10))?;
    let pose_pub = publisher::<ros::PoseWithCovarianceStamped>(&mut node, &name(ns, "pose")?, qos_reliable(10))?;
    let tf_pub = publisher::<ros::TfMessage>(&mut node, &name(ns, "/tf")?, qos_reliable(100))?;
    let markers_pub = publisher::<ros::MarkerArray>(&mut node, &name(ns, "markers")?, qos_reliable(10))?;
    for t in ["detections", "tracks", "collision_warning", "pose"] {
        rows.push(Counted::new(format!("{ns}/{t}"), false));
    }
    rows.push(Counted::new("/tf".into(), false));
    rows.push(Counted::new(format!("{ns}/markers"), false));
    let (row_detections, row_tracks, row_warning, row_pose, row_tf, row_markers) =
        (out_row, out_row + 1, out_row + 2, out_row + 3, out_row + 4, out_row + 5);
    let in_row = rows.len();
    let scan_subs: Vec<_> =
        settings.scans.iter().map(|s| subscription::<ros::LaserScan>(&mut node, &s.topic)).collect::<Result<_, _>>()?;
    let odometry_sub = settings.odometry.as_deref().map(|t| subscription::<ros::Odometry>(&mut node, t)).transpose()?;
    let pose_sub = settings.pose.as_deref().map(|t| subscription::<ros::PoseWithCovarianceStamped>(&mut node, t)).transpose()?;
    for s in &settings.scans {
        rows.push(Counted::new(s.topic.clone(), true));
    }
    rows.push(Counted::new(settings.odometry.clone().unwrap_or_default(), true));
    rows.push(Counted::new(settings.pose.clone().unwrap_or_default(), true));
    if rows.len() > MAX_ROS2_TOPICS {
        return Err(format!("[ros2]: {} topics, the status holds {MAX_ROS2_TOPICS}", rows.len()).into());
    }
    let inputs = settings.scans.len() + 2;
    let inbox = Arc::new(Inbox {
        free: ArrayQueue::new(INBOX_SLOTS),
        full: ArrayQueue::new(INBOX_SLOTS),
        bell: inbox_bell,
        malformed: (0..inputs).map(|_| AtomicU64::new(0)).collect(),
        full_drops: (0..inputs).map(|_| AtomicU64::new(0)).collect(),
        stop: AtomicBool::new(false),
    });
    for _ in 0..INBOX_SLOTS {
        let _ = inbox.free.push(Box::new(Incoming::Pose(Default::default())));
    }
    let poll = Poll::new()?;
    let mut scan_subs = scan_subs;
    for (i, sub) in scan_subs.iter_mut().enumerate() {
        poll.registry().register(sub, Token(i), Interest::READABLE)?;
    }
    let mut odometry_sub = odometry_sub;
    if let Some(sub) = &mut odometry_sub {
        poll.registry().register(sub, Token(inputs - 2), Interest::READABLE)?;
    }
    let mut pose_sub = pose_sub;
    if let Some(sub) = &mut pose_sub {
        poll.registry().register(sub, Token(inputs - 1), Interest::READABLE)?;
    }
    let waker = Waker::new(poll.registry(), Token(usize::MAX))?;
    let dds_thread = {
        let inbox = Arc::clone(&inbox);
        std::thread::Builder::new()
            .name("ros2-dds".into())
            .spawn(move || receive(poll, scan_subs, odometry_sub, pose_sub, inbox))?
    };
    // ROS graph discovery (`ros2 node list`, `ros2 topic list` with node names): the node's spinner.
    let spinner = node.spinner()?;
    let spin_thread = std::thread::Builder::new().name("ros2-spin".into()).spawn(move || {
        if let Err(e) = futures::executor::block_on(spinner.spin()) {
            tracing::warn!("ros2: the node's spinner (ROS graph discovery) ended: {e:?}");
        }
    })?;
    tracing::info!(
        "ros2: node {node_ns}/{} on DDS domain {}: {} scan streams out, {} ROS scanners, odometry {:?}, pose {:?} in",
        settings.node_name,
        settings.domain_id,
        cfg.streams.len(),
        settings.scans.len(),
        settings.odometry,
        settings.pose
    );

    let mut scan_msg: Box<ros::LaserScan> = Box::default();
    let mut tf_msg: Box<ros::TfMessage> = Box::default();
    let mut detections_msg: Box<ros::DetectionArray> = Box::default();
    let mut tracks_msg: Box<ros::TrackArray> = Box::default();
    let mut markers_msg: Box<ros::MarkerArray> = Box::default();
    // The track the newest collision warning names, for its marker's colour.
    let mut warned: Option<u32> = None;
    let mut sequences = vec![0u64; settings.scans.len()];
    let mut odometry = swarm_ros2::OdometryIn::default();
    let ego_streams: Vec<bool> = cfg.streams.iter().map(|&(v, _)| v == ego).collect();

    let mut bells: Vec<&Doorbell> = scans_in.iter().map(|s| s.doorbell()).collect();
    let first = bells.len();
    bells.extend([detections_in.doorbell(), tracks_in.doorbell(), warning_in.doorbell(), pose_in.doorbell(), &inbox.bell]);
    let (detections_input, tracks_input, warning_input, pose_input) = (first, first + 1, first + 2, first + 3);
    // Sends `m` on `p`, counting it in `row` (a failed write is a drop: never wait for a reader).
    fn send<M: Serialize>(p: &ros2_client::Publisher<M>, m: M, row: &mut Counted, c: &mut swarm_runtime::StageCounters, start: Instant) {
        match p.publish(m) {
            Ok(()) => {
                row.counts.messages += 1;
                c.published(start);
            }
            Err(_) => {
                row.counts.dropped += 1;
                c.dropped += 1;
            }
        }
    }
    stage.run(&bells, Some(STATUS_PERIOD), |event, c| {
        match event {
            Event::Input(i) if i < first => {
                while let Some(scan) = scans_in[i].receive()? {
                    c.messages_in += 1;
                    let start = Instant::now();
                    swarm_ros2::scan_out(&scan, &mut scan_msg);
                    send(&scan_pubs[i], *scan_msg, &mut rows[i], c, start);
                    if ego_streams[i] {
                        swarm_ros2::tf_of_scan(&scan, &mut tf_msg);
                        send(&tf_pub, *tf_msg, &mut rows[row_tf], c, start);
                    }
                }
            }
            Event::Input(i) if i == detections_input => {
                while let Some(set) = detections_in.receive()? {
                    c.messages_in += 1;
                    let start = Instant::now();
                    swarm_ros2::detections_out(&set, &mut detections_msg);
                    send(&detections_pub, *detections_msg, &mut rows[row_detections], c, start);
                }
            }
            Event::Input(i) if i == tracks_input => {
                while let Some(set) = tracks_in.receive()? {
                    c.messages_in += 1;
                    let start = Instant::now();
                    swarm_ros2::tracks_out(&set, &mut tracks_msg);
                    send(&tracks_pub, *tracks_msg, &mut rows[row_tracks], c, start);
                    swarm_ros2::markers_out(&set, cfg.outlines, warned, &mut markers_msg);
                    send(&markers_pub, *markers_msg, &mut rows[row_markers], c, start);
                }
            }
            Event::Input(i) if i == warning_input => {
                while let Some(w) = warning_in.receive()? {
                    c.messages_in += 1;
                    warned = (w.level >= 1 && w.track_id != 0).then_some(w.track_id);
                    send(&warning_pub, swarm_ros2::warning_out(&w), &mut rows[row_warning], c, Instant::now());
                }
            }
            Event::Input(i) if i == pose_input => {
                while let Some(p) = pose_in.receive()? {
                    c.messages_in += 1;
                    // The pose this bridge took from ROS goes back to ROS as it came: not again.
                    if p.source == swarm_schemas::PoseSource::External as u8 && pose_out.is_some() {
                        continue;
                    }
                    send(&pose_pub, swarm_ros2::pose_out(&p), &mut rows[row_pose], c, Instant::now());
                }
            }
            Event::Input(_) => {
                let now = swarm_schemas::host_now_ns();
                if let Some(s) = &mut stamper {
                    s.receive(now)?;
                }
                while let Some(slot) = inbox.full.pop() {
                    c.messages_in += 1;
                    let start = Instant::now();
                    let (row, outcome) = match &*slot {
                        Incoming::Scan(k, msg) => {
                            let input = &settings.scans[*k];
                            let mut result = fleet_stamp(&mut clock, &msg.header.stamp, now, settings);
                            if let Ok(stamp) = result {
                                scans_out[*k].publish(|scan| {
                                    if let Err(why) = swarm_ros2::scan_in(msg, stamp, scan) {
                                        result = Err(why);
                                        return false;
                                    }
                                    sequences[*k] += 1;
                                    let h = &mut scan.header;
                                    (h.vehicle_id, h.sensor_id, h.sequence) = (ego, input.sensor, sequences[*k]);
                                    h.sensor_mount = Pose2::new(input.mount[0], input.mount[1], input.mount[2]);
                                    h.vehicle_twist = Default::default();
                                    h.pose_covariance = swarm_schemas::UNKNOWN_POSE_COVARIANCE;
                                    (h.localisation, h.pose_source) = (0, 0); // unknown until the stamper knows
                                    if let Some(s) = &stamper {
                                        s.stamp(h);
                                    }
                                    true
                                })?;
                            }
                            (in_row + k, result.map(|_| ()))
                        }
                        Incoming::Odometry(msg) => {
                            let result = fleet_stamp(&mut clock, &msg.header.stamp, now, settings)
                                .and_then(|stamp| odometry.accept(msg, ego, stamp, &settings.odometry_alphas));
                            if let (Ok(o), Some(out)) = (&result, &odometry_out) {
                                out.publish(|m| {
                                    *m = *o;
                                    true
                                })?;
                            }
                            (in_row + inputs - 2, result.map(|_| ()))
                        }
                        Incoming::Pose(msg) => {
                            let result = fleet_stamp(&mut clock, &msg.header.stamp, now, settings)
                                .and_then(|stamp| swarm_ros2::pose_in(msg, ego, stamp));
                            if let (Ok(p), Some(out)) = (&result, &pose_out) {
                                out.publish(|m| {
                                    *m = *p;
                                    true
                                })?;
                            }
                            (in_row + inputs - 1, result.map(|_| ()))
                        }
                    };
                    match outcome {
                        Ok(()) => {
                            rows[row].counts.messages += 1;
                            c.published(start);
                        }
                        Err(why) => {
                            rows[row].reject(why);
                            c.rejected += 1;
                        }
                    }
                    let _ = inbox.free.push(slot);
                }
            }
            Event::Tick => {
                for k in 0..inputs {
                    let row = &mut rows[in_row + k];
                    row.counts.rejected[Rejection::Malformed as usize] = inbox.malformed[k].load(Ordering::Relaxed);
                    row.counts.dropped = inbox.full_drops[k].load(Ordering::Relaxed);
                }
                status_out.publish(|s| {
                    s.vehicle_id = ego;
                    s.domain_id = settings.domain_id as u32;
                    s.topics.clear();
                    for r in rows.iter().filter(|r| !r.topic.is_empty()) {
                        let mut counts = r.counts;
                        counts.set_topic(&r.topic);
                        counts.incoming = r.incoming as u8;
                        let _ = s.topics.push(counts);
                    }
                    true
                })?;
                let sent: u64 = rows[..in_row].iter().map(|r| r.counts.messages).sum();
                let taken: u64 = rows[in_row..].iter().map(|r| r.counts.messages).sum();
                c.counters[..2].copy_from_slice(&[sent, taken]);
            }
            Event::Deadline => {}
        }
        Ok(Flow::Continue)
    })?;
    inbox.stop.store(true, Ordering::Relaxed);
    let _ = waker.wake();
    let _ = dds_thread.join();
    // The spinner owns the node's parameter services: stopped and joined before the
    // participant goes, so that they leave DDS in order (not "Cannot remove" at every stop).
    drop(node); // signals the spinner to stop
    let _ = spin_thread.join();
    Ok(())
}
