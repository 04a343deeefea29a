//! The link stage process.
//!
//! Two threads meet in a lock-free inbox: Zenoh's network threads copy each arriving frame into a
//! free slot (fixed-size buffers allocated at start) and ring the stage's inbox doorbell; the
//! stage thread sleeps on that doorbell and on its own sensors' scan topics. It sends own scans
//! (encode, sign, put) and decides on arrived frames ([`Receiver`]) before decoding an accepted
//! one straight into a loaned iceoryx2 sample on `v<peer>/s<sensor>/scan`. Nothing from the
//! network reaches shared memory unchecked.
//!
//! It also shares the ego's tracks: each `ego/tracks` set passes the object inclusion rules
//! (`swarm_track::share::Generation`, `[link.share]`) and what is due goes out as one object-list
//! frame on `…/v<id>/objects`, signed like a scan; a peer's list that passes the same checks is
//! republished on `v<peer>/tracks` for the detect stage to fuse. The ego's collision warning goes
//! out on `…/v<id>/warning` when its level or track changes, else once per `refresh_s`, for fleet
//! views (`swarm fleet-view`); vehicles do not subscribe to warnings.
//!
//! Zenoh QoS for scans: congestion control **Drop** (a stale scan is worth nothing; never block
//! the stage behind a slow link), **express** (no batching delay), priority **RealTime** (scans are
//! the fleet's most time-critical data). Object lists: Drop and express too, priority
//! **InteractiveHigh**, one below the scans (a list is refreshed within a second; a scan's place
//! in the merge window is gone in 10 ms). Warnings: Drop, priority **InteractiveLow** (a view).

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crossbeam_queue::ArrayQueue;
use swarm_runtime::{topics, Doorbell, Event, FleetClock, Flow, Publisher, Stage, Subscriber};
use swarm_schemas::{CollisionWarning, FixedVec, LaserScan, LinkStatus, Pose2, TrackSet, MAX_TRACKS};
use swarm_track::share::Generation;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::Locality;
use zenoh::Wait;

use swarm_link::auth::{fleet_id, FleetKey, Keyring};
use swarm_link::config::LinkProcessConfig;
use swarm_link::objects::{decode_objects, encode_objects};
use swarm_link::receiver::Receiver;
use swarm_link::warning::{encode_warning, WarningGeneration};
use swarm_link::wire::{decode_scan, encode_scan, Sender, KIND_OBJECTS, MAX_FRAME};
use swarm_link::zone::Zone;
use swarm_link::{objects_key, scan_key, vehicle_of_key, warning_key, zone_key, zone_objects_key};

/// Frames the inbox holds between the network threads and the stage thread (~1.3 MiB of
/// buffers): at 25 Hz per peer, 32 peers fill it in 160 ms if the stage stalls that long.
const INBOX_SLOTS: usize = 128;

/// How often the link's [`LinkStatus`] is published.
const STATUS_PERIOD: Duration = Duration::from_millis(250);

struct Slot {
    len: usize,
    key_vehicle: Option<u32>,
    bytes: [u8; MAX_FRAME],
}

/// Network thread → stage thread.
struct Inbox {
    free: ArrayQueue<Box<Slot>>,
    full: ArrayQueue<Box<Slot>>,
    bell: Doorbell,
    oversized: AtomicU64,
    full_drops: AtomicU64,
}

impl Inbox {
    fn new(bell: Doorbell) -> Self {
        let free = ArrayQueue::new(INBOX_SLOTS);
        for _ in 0..INBOX_SLOTS {
            let _ = free.push(Box::new(Slot { len: 0, key_vehicle: None, bytes: [0; MAX_FRAME] }));
        }
        Self { free, full: ArrayQueue::new(INBOX_SLOTS), bell, oversized: AtomicU64::new(0), full_drops: AtomicU64::new(0) }
    }

    /// Called on a Zenoh thread for every sample: copy, hand over, ring. Never blocks.
    fn deliver(&self, sample: &zenoh::sample::Sample) {
        let payload = sample.payload();
        if payload.len() > MAX_FRAME {
            self.oversized.fetch_add(1, Ordering::Relaxed);
            return;
        }
        let Some(mut slot) = self.free.pop() else {
            self.full_drops.fetch_add(1, Ordering::Relaxed);
            return;
        };
        let mut at = 0;
        for part in payload.slices() {
            slot.bytes[at..at + part.len()].copy_from_slice(part);
            at += part.len();
        }
        slot.len = at;
        slot.key_vehicle = vehicle_of_key(sample.key_expr().as_str());
        if let Err(slot) = self.full.push(slot) {
            // Cannot happen (as many slots as places), but never lose a buffer.
            self.full_drops.fetch_add(1, Ordering::Relaxed);
            let _ = self.free.push(slot);
            return;
        }
        self.bell.ring();
    }
}

type ZenohError = Box<dyn std::error::Error + Send + Sync>;

/// The Zenoh side: session, own publishers (one per sensor, in the current zone) and the
/// subscriptions to the zones around.
struct Fleet {
    session: zenoh::Session,
    fleet: String,
    vehicle: u32,
    sensors: Vec<u32>,
    zone_edge_m: f64,
    zone: Option<Zone>,
    publishers: Vec<zenoh::pubsub::Publisher<'static>>,
    /// The object lists' publisher in the current zone.
    objects: Option<zenoh::pubsub::Publisher<'static>>,
    /// The collision warning's publisher in the current zone (for fleet views).
    warning: Option<zenoh::pubsub::Publisher<'static>>,
    /// Per zone around: its scans' and its object lists' subscriptions.
    subscriptions: Vec<(Zone, [zenoh::pubsub::Subscriber<()>; 2])>,
    inbox: Arc<Inbox>,
}

impl Fleet {
    /// Moves publishers and subscriptions to the zone of `pose` if it changed (rare: a zone is
    /// `range_m` wide).
    fn follow(&mut self, pose: &Pose2) -> Result<(), ZenohError> {
        let zone = Zone::of(pose.x, pose.y, self.zone_edge_m);
        if self.zone == Some(zone) {
            return Ok(());
        }
        self.publishers.clear();
        for &sensor in &self.sensors {
            let p = self
                .session
                .declare_publisher(scan_key(&self.fleet, zone, self.vehicle, sensor))
                .congestion_control(CongestionControl::Drop)
                .priority(Priority::RealTime)
                .express(true)
                .allowed_destination(Locality::Remote) // our own subscriptions never want our frames
                .wait()?;
            self.publishers.push(p);
        }
        self.objects = Some(
            self.session
                .declare_publisher(objects_key(&self.fleet, zone, self.vehicle))
                .congestion_control(CongestionControl::Drop)
                .priority(Priority::InteractiveHigh)
                .express(true)
                .allowed_destination(Locality::Remote)
                .wait()?,
        );
        self.warning = Some(
            self.session
                .declare_publisher(warning_key(&self.fleet, zone, self.vehicle))
                .congestion_control(CongestionControl::Drop)
                .priority(Priority::InteractiveLow)
                .allowed_destination(Locality::Remote)
                .wait()?,
        );
        let wanted = zone.neighbourhood();
        self.subscriptions.retain(|(z, _)| wanted.contains(z)); // dropping one undeclares it
        for z in wanted {
            if self.subscriptions.iter().any(|(have, _)| *have == z) {
                continue;
            }
            let subscribe = |key: String| {
                let inbox = Arc::clone(&self.inbox);
                self.session
                    .declare_subscriber(key)
                    .allowed_origin(Locality::Remote)
                    .callback(move |sample| inbox.deliver(&sample))
                    .wait()
            };
            self.subscriptions.push((z, [subscribe(zone_key(&self.fleet, z))?, subscribe(zone_objects_key(&self.fleet, z))?]));
        }
        tracing::debug!("link: now in zone {zone}, subscribed to {} zones", self.subscriptions.len());
        self.zone = Some(zone);
        Ok(())
    }
}

/// Stage counters: times the key file was read again after a change, and times it could not be
/// (the keys before stay in force).
pub const KEY_RELOADS: usize = 4;
/// See [`KEY_RELOADS`].
pub const KEY_RELOAD_FAILURES: usize = 5;

/// The key file and the ring read from it; read again when the file changes (checked with every
/// status tick, so a rotation needs no restart).
struct KeyFile {
    path: std::path::PathBuf,
    overlap_s: f64,
    modified: Option<std::time::SystemTime>,
    ring: Keyring,
    reloads: u64,
    failures: u64,
}

impl KeyFile {
    fn open(path: &std::path::Path, overlap_s: f64) -> Result<Self, swarm_link::auth::KeyError> {
        let modified = std::fs::metadata(path).and_then(|m| m.modified()).ok();
        let ring = Keyring::from_file(path, overlap_s)?;
        Ok(Self { path: path.to_path_buf(), overlap_s, modified, ring, reloads: 0, failures: 0 })
    }

    /// True when the file changed and its new keys are in force; a file that cannot be read is
    /// said once per change and the keys before stay.
    fn reload_if_changed(&mut self) -> bool {
        let modified = std::fs::metadata(&self.path).and_then(|m| m.modified()).ok();
        if modified == self.modified {
            return false;
        }
        self.modified = modified;
        match Keyring::from_file(&self.path, self.overlap_s) {
            Ok(ring) => {
                tracing::info!("link: key file {} read again: {} keys", self.path.display(), ring.len());
                self.ring = ring;
                self.reloads += 1;
                true
            }
            Err(e) => {
                tracing::warn!("link: {e}; the keys before stay in force");
                self.failures += 1;
                false
            }
        }
    }
}

/// Signs `frame` and puts it: counted (frames, bytes) in each of `counts`, or as a drop.
fn sign_and_put(
    key: &FleetKey,
    publisher: &zenoh::pubsub::Publisher<'static>,
    frame: &mut Vec<u8>,
    counts: &mut [&mut (u64, u64)],
    c: &mut swarm_runtime::StageCounters,
    start: Instant,
) {
    key.sign_into(frame);
    match publisher.put(&frame[..]).wait() {
        Ok(()) => {
            for count in counts.iter_mut() {
                (count.0, count.1) = (count.0 + 1, count.1 + frame.len() as u64);
            }
            c.published(start);
        }
        Err(_) => c.dropped += 1,
    }
}

/// Runs the process until SIGINT/SIGTERM.
pub fn run(stage_name: &str, config: &str) -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
    let cfg: LinkProcessConfig = toml::from_str(config)?;
    cfg.validate()?;
    let mut keys = KeyFile::open(&cfg.link.key_file, cfg.link.key_overlap_s)?;
    let fleet_id = fleet_id(&cfg.link.fleet);
    let streams: Vec<(u32, u32)> = cfg.link.streams().collect();
    let peer_ids: Vec<u32> = cfg.link.peers.iter().map(|p| p.vehicle).collect();
    let mut receiver =
        Receiver::new(fleet_id, keys.ring.clone(), cfg.vehicle, &peer_ids, &streams, cfg.link.range(), cfg.link.max_age_ms);

    let mut stage = Stage::new(stage_name)?;
    let own: Vec<Subscriber<LaserScan>> = cfg
        .sensors
        .iter()
        .map(|&s| stage.runtime().subscriber::<LaserScan>(&topics::scan(cfg.vehicle, s)))
        .collect::<Result<_, _>>()?;
    let republish: Vec<Publisher<LaserScan>> =
        streams.iter().map(|&(v, s)| stage.runtime().publisher::<LaserScan>(&topics::scan(v, s))).collect::<Result<_, _>>()?;
    let own_tracks = stage.runtime().subscriber::<TrackSet>(topics::TRACKS)?;
    let own_warning = stage.runtime().subscriber::<CollisionWarning>(topics::WARNING)?;
    let mut warning_generation = WarningGeneration::new(cfg.link.share.refresh_s);
    let shared_out: Vec<Publisher<TrackSet>> =
        peer_ids.iter().map(|&v| stage.runtime().publisher::<TrackSet>(&topics::shared_tracks(v))).collect::<Result<_, _>>()?;
    let mut generation = Generation::new(cfg.link.share);
    let mut selected: Box<FixedVec<swarm_schemas::Track, MAX_TRACKS>> = Box::default();
    let status_out = stage.runtime().publisher::<LinkStatus>(topics::LINK_STATUS)?;
    let inbox = Arc::new(Inbox::new(Doorbell::open(stage.runtime().prefix(), topics::LINK_INBOX)?));
    let mut clock = FleetClock::new(stage.runtime(), 1_000_000)?;

    let mut zenoh_config = zenoh::Config::default();
    for (k, v) in cfg.zenoh_json5() {
        zenoh_config.insert_json5(k, &v).map_err(|e| format!("zenoh config {k} = {v}: {e}"))?;
    }
    let session = zenoh::open(zenoh_config).wait()?;
    tracing::info!(
        "link: vehicle {} in fleet {:?}, zenoh id {}, listening on {:?}, connecting to {:?}, {} peers, range {:.1} m",
        cfg.vehicle,
        cfg.link.fleet,
        session.zid(),
        cfg.link.listen,
        cfg.link.connect,
        peer_ids.len(),
        cfg.link.range()
    );
    let mut fleet = Fleet {
        session,
        fleet: cfg.link.fleet.clone(),
        vehicle: cfg.vehicle,
        sensors: cfg.sensors.clone(),
        zone_edge_m: cfg.link.range(),
        zone: None,
        publishers: Vec::new(),
        objects: None,
        warning: None,
        subscriptions: Vec::new(),
        inbox: Arc::clone(&inbox),
    };

    // Boot epoch: this start's instant; a restarted stage starts a new epoch, so its sequence
    // numbers begin again without looking like replays.
    let sender = Sender { fleet_id, vehicle: cfg.vehicle, epoch: swarm_runtime::clock::host_now_ns() as u64 };
    let mut sequence = 0u64;
    let mut frame = Vec::with_capacity(MAX_FRAME);
    let mut own_pose: Option<Pose2> = None;
    // Frames and bytes sent: all, object lists, warnings.
    let (mut sent, mut sent_objects, mut sent_warnings) = ((0u64, 0u64), (0u64, 0u64), (0u64, 0u64));

    let mut bells: Vec<&Doorbell> = own.iter().map(|s| s.doorbell()).collect();
    bells.push(&inbox.bell);
    let inbox_input = own.len();
    bells.push(own_tracks.doorbell());
    let tracks_input = own.len() + 1;
    bells.push(own_warning.doorbell());
    let warning_input = own.len() + 2;
    stage.run(&bells, Some(STATUS_PERIOD), |event, c| {
        match event {
            Event::Input(i) if i < inbox_input => {
                while let Some(scan) = own[i].receive()? {
                    c.messages_in += 1;
                    let start = Instant::now();
                    own_pose = Some(scan.header.vehicle_pose);
                    if let Err(e) = fleet.follow(&scan.header.vehicle_pose) {
                        tracing::warn!("link: cannot declare zenoh publishers/subscribers: {e}");
                        c.dropped += 1;
                        continue;
                    }
                    sequence += 1;
                    encode_scan(&sender, sequence, &scan, &mut frame);
                    let key = keys.ring.signing(clock.now().stamp.ns);
                    sign_and_put(key, &fleet.publishers[i], &mut frame, &mut [&mut sent], c, start);
                }
            }
            Event::Input(i) if i == tracks_input => {
                while let Some(set) = own_tracks.receive()? {
                    c.messages_in += 1;
                    let start = Instant::now();
                    if !generation.select(set.header.stamp.ns, set.tracks.as_slice(), &mut selected) {
                        continue;
                    }
                    let Some(publisher) = &fleet.objects else { continue }; // no own scan yet: no zone
                    sequence += 1;
                    encode_objects(&sender, sequence, &set.header, selected.as_slice(), &mut frame);
                    let key = keys.ring.signing(clock.now().stamp.ns);
                    sign_and_put(key, publisher, &mut frame, &mut [&mut sent, &mut sent_objects], c, start);
                }
            }
            Event::Input(i) if i == warning_input => {
                while let Some(w) = own_warning.receive()? {
                    c.messages_in += 1;
                    let start = Instant::now();
                    let Some(publisher) = &fleet.warning else { continue };
                    if !warning_generation.due(&w) {
                        continue;
                    }
                    sequence += 1;
                    encode_warning(&sender, sequence, &w, &mut frame);
                    let key = keys.ring.signing(clock.now().stamp.ns);
                    sign_and_put(key, publisher, &mut frame, &mut [&mut sent, &mut sent_warnings], c, start);
                }
            }
            Event::Input(_) => {
                while let Some(slot) = inbox.full.pop() {
                    c.messages_in += 1;
                    let start = Instant::now();
                    let bytes = &slot.bytes[..slot.len];
                    match receiver.accept(slot.key_vehicle, bytes, own_pose, clock.now().stamp.ns) {
                        Some(accepted) => {
                            let mut decoded = false;
                            if accepted.header.kind == KIND_OBJECTS {
                                shared_out[accepted.stream].publish(|list| {
                                    decoded = decode_objects(&accepted.header, bytes, list).is_ok();
                                    decoded
                                })?;
                            } else {
                                republish[accepted.stream].publish(|scan| {
                                    decoded = decode_scan(&accepted.header, bytes, scan).is_ok();
                                    decoded
                                })?;
                            }
                            if decoded {
                                receiver.republished(&accepted, clock.now().stamp.ns);
                                c.published(start);
                            } else {
                                receiver.malformed(&accepted);
                                c.rejected += 1;
                            }
                        }
                        None => c.rejected += 1,
                    }
                    let _ = inbox.free.push(slot);
                }
            }
            Event::Tick => {
                if keys.reload_if_changed() {
                    receiver.set_keys(keys.ring.clone());
                }
                (c.counters[KEY_RELOADS], c.counters[KEY_RELOAD_FAILURES]) = (keys.reloads, keys.failures);
                let zone = fleet.zone.unwrap_or(Zone { x: 0, y: 0 });
                let mut drops = 0;
                status_out.publish(|s| {
                    s.vehicle_id = cfg.vehicle;
                    s.zone = [zone.x, zone.y];
                    (s.sent_frames, s.sent_bytes) = sent;
                    (s.sent_object_frames, s.sent_object_bytes) = sent_objects;
                    (s.sent_warning_frames, s.sent_warning_bytes) = sent_warnings;
                    receiver.fill_status(s);
                    // Dropped on the network thread, before the receiver saw them.
                    s.drops.oversized += inbox.oversized.load(Ordering::Relaxed);
                    s.drops.inbox_full += inbox.full_drops.load(Ordering::Relaxed);
                    drops = s.drops.total();
                    true
                })?;
                let republished: u64 = receiver.peer_stats().map(|p| p.republished).sum();
                c.counters[..4].copy_from_slice(&[sent.0, sent.1, republished, drops]);
            }
            Event::Deadline => {}
        }
        Ok(Flow::Continue)
    })?;
    let Fleet { session, publishers, subscriptions, .. } = fleet;
    drop(publishers);
    drop(subscriptions);
    let _ = session.close().wait();
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every key the link sets, in either mode, is one Zenoh takes with its value (a misspelt
    /// key or a malformed object would make the stage fail at start).
    #[test]
    fn zenoh_takes_every_key_of_a_peer_and_of_a_client() {
        for mode in ["peer", "client"] {
            let text = format!(
                "vehicle = 0\nsensors = [0]\n[link]\nkey_file = \"/k\"\nmode = \"{mode}\"\nlisten = []\nconnect = [\"tcp/127.0.0.1:7447\"]\npeers = [{{ vehicle = 1 }}]\n"
            );
            let cfg: LinkProcessConfig = toml::from_str(&text).unwrap();
            let mut zenoh_config = zenoh::Config::default();
            for (k, v) in cfg.zenoh_json5() {
                zenoh_config.insert_json5(k, &v).unwrap_or_else(|e| panic!("{mode}: {k} = {v}: {e}"));
            }
            // A peer keeps Zenoh's 10 s lease (docs/fleet-time.md: 2 s was tried), a client 1 s.
            let lease = if mode == "peer" { "10000" } else { "1000" };
            assert_eq!(zenoh_config.get_json("transport/link/tx/lease").unwrap(), lease, "{mode}");
        }
    }
}
