//! `swarm fleet-view`: the fleet-wide picture a fleet manager looks at, served to Foxglove.
//!
//! It joins the fleet's Zenoh network like a vehicle (from any machine that reaches it, e.g.
//! through a Zenoh router), subscribes to everything the fleet publishes (`swarm/<fleet>/**`)
//! and passes each frame through the same checks a vehicle's link does ([`Receiver`]: fleet,
//! tag, sender, roster, layout, replay window), so a forged or garbled frame is counted, never
//! drawn; an object list that a vehicle would refuse for its content (`check_shared`) is
//! counted and not drawn either. From what passes:
//!
//! | topic | schema | what |
//! |---|---|---|
//! | `/fleet/vehicles` | `foxglove.SceneUpdate` | each vehicle at its own pose (its scans' headers), coloured by its warning level |
//! | `/fleet/tracks` | `foxglove.SceneUpdate` | each vehicle's shared tracks (its object lists) |
//! | `/fleet/warnings` | JSON | each vehicle's collision warning as it sent it |
//! | `/fleet/status` | JSON | per vehicle: frames by kind, last stamp; the checks' refusals |
//!
//! The fleet is the roster of the configuration given: its vehicle and `[link] peers`. Frame
//! freshness is not judged (a viewer need not run on fleet time); stamps are shown as sent.

use std::collections::BTreeMap;
use std::sync::Arc;

use foxglove::messages as fg;
use foxglove::{Channel, Context, PartialMetadata, RawChannel};
use serde::Serialize;
use swarm_classify::ClassifyConfig;
use swarm_link::objects::decode_objects;
use swarm_link::receiver::{Accepted, Receiver};
use swarm_link::warning::decode_warning;
use swarm_link::wire::{scan_summary, KIND_OBJECTS, KIND_SCAN, KIND_WARNING};
use swarm_schemas::{CollisionWarning, Pose2, TrackSet, WarningLevel};
use zenoh::Wait;

use crate::view::{pose3, timestamp};

/// What the view knows of one vehicle.
#[derive(Debug, Clone, Default, Serialize)]
pub struct VehicleSeen {
    /// Scan frames received.
    pub scans: u64,
    /// Object lists received.
    pub object_lists: u64,
    /// Warnings received.
    pub warnings: u64,
    /// The newest pose it reported (map frame) and its stamp (fleet ns).
    pub pose: Option<(Pose2, i64)>,
    /// Tracks in its newest object list.
    pub tracks: usize,
    /// Its newest warning's level (wire value).
    pub level: Option<u8>,
}

/// The fleet picture: every vehicle's newest pose, tracks and warning.
#[derive(Debug, Default, Serialize)]
pub struct FleetPicture {
    /// By vehicle id.
    pub vehicles: BTreeMap<u32, VehicleSeen>,
    /// Frames refused by the link's checks.
    pub refused: u64,
    /// Object lists refused for what they hold (a non-finite value, an absurd speed, an id
    /// named twice: `swarm_track::share::check_shared`, as a vehicle's detect stage refuses
    /// them): not drawn.
    pub bad_lists: u64,
}

/// Foxglove channels of the fleet view.
struct Channels {
    vehicles: Channel<fg::SceneUpdate>,
    tracks: Channel<fg::SceneUpdate>,
    warnings: Arc<RawChannel>,
    status: Arc<RawChannel>,
}

fn json_channel(context: &Arc<Context>, topic: &str, schema: &str) -> Result<Arc<RawChannel>, String> {
    let schema = foxglove::Schema::new(schema, "jsonschema", br#"{"type":"object"}"#.as_slice());
    context.channel_builder(topic).message_encoding("json").schema(schema).build_raw().map_err(|e| format!("{topic}: {e}"))
}

fn color(level: Option<u8>) -> Option<fg::Color> {
    let (r, g, b) = match level.and_then(WarningLevel::from_wire) {
        Some(WarningLevel::Protective) => (0.9, 0.15, 0.1),
        Some(WarningLevel::Warning) => (0.95, 0.65, 0.1),
        _ => (0.2, 0.7, 0.3),
    };
    Some(fg::Color { r, g, b, a: 0.8 })
}

fn label(pose: &Pose2, text: String) -> fg::TextPrimitive {
    fg::TextPrimitive {
        pose: Some(pose3(pose, 0.9)),
        billboard: true,
        font_size: 14.0,
        scale_invariant: true,
        color: Some(fg::Color { r: 1.0, g: 1.0, b: 1.0, a: 1.0 }),
        text,
    }
}

fn cube(pose: &Pose2, outline: &swarm_classify::Outline, color: Option<fg::Color>) -> fg::CubePrimitive {
    fg::CubePrimitive {
        pose: Some(pose3(pose, 0.25)),
        size: Some(fg::Vector3 { x: outline.length, y: outline.width, z: 0.5 }),
        color,
    }
}

/// A scene entity in the map frame that stands for `lifetime_s` unless replaced.
fn entity(id: String, stamp_ns: i64, lifetime_s: f64) -> fg::SceneEntity {
    fg::SceneEntity {
        timestamp: Some(timestamp(stamp_ns)),
        frame_id: "map".into(),
        id,
        lifetime: Some(fg::Duration::new(lifetime_s as i32, ((lifetime_s.fract()) * 1e9) as u32)),
        ..Default::default()
    }
}

impl FleetPicture {
    /// The scene of vehicle `id` at `pose`, coloured by its warning.
    pub fn vehicle_scene(&self, id: u32, pose: &Pose2, stamp_ns: i64, outlines: &ClassifyConfig) -> fg::SceneUpdate {
        let seen = self.vehicles.get(&id);
        let level = seen.and_then(|v| v.level);
        // A vehicle is drawn for 2 s after its last report: long enough across a lost frame or two.
        let mut e = entity(format!("vehicle/{id}"), stamp_ns, 2.0);
        e.cubes.push(cube(pose, &outlines.unloaded, color(level)));
        let state = match level.and_then(WarningLevel::from_wire) {
            Some(WarningLevel::Protective) => "protective",
            Some(WarningLevel::Warning) => "warning",
            _ => "clear",
        };
        e.texts.push(label(pose, format!("v{id} · {state} · {} tracks", seen.map_or(0, |v| v.tracks))));
        fg::SceneUpdate { entities: vec![e], ..Default::default() }
    }

    /// The scene of vehicle `list`'s sender's shared tracks.
    pub fn tracks_scene(list: &TrackSet, outlines: &ClassifyConfig) -> fg::SceneUpdate {
        let sender = list.header.vehicle_id;
        // A list is refreshed at least every second ([link.share] refresh_s).
        let mut e = entity(format!("tracks/{sender}"), list.header.stamp.ns, 1.5);
        for t in list.tracks.iter() {
            let o = if t.loaded != 0 { &outlines.loaded } else { &outlines.unloaded };
            e.cubes.push(cube(&t.pose, o, Some(fg::Color { r: 0.3, g: 0.55, b: 0.95, a: 0.5 })));
            e.texts.push(label(&t.pose, format!("v{sender}: track {} {:.2} m/s", t.id, t.velocity_x.hypot(t.velocity_y))));
        }
        fg::SceneUpdate { entities: vec![e], ..Default::default() }
    }
}

/// Options of `swarm fleet-view`.
pub struct FleetViewOptions {
    /// Zenoh endpoints to connect to.
    pub connect: Vec<String>,
    /// Foxglove server address.
    pub host: String,
    /// … and port (0: any free one).
    pub port: u16,
    /// Stop after this long.
    pub end: Option<std::time::Instant>,
    /// The hall's fastest vehicle (m/s, `[track] max_speed`): a list with an object faster
    /// (plus its σ's) is refused.
    pub max_speed: f64,
}

/// Runs the fleet view of the fleet `link` describes (roster: vehicle `own` with sensors
/// `own_sensors`, and `link.peers`) until `end` or a signal; `on_ready` gets the bound port.
/// Tracks are drawn with `outlines`.
pub fn serve(
    link: &swarm_link::config::LinkSettings,
    own: u32,
    own_sensors: &[u32],
    outlines: ClassifyConfig,
    options: &FleetViewOptions,
    signals: Option<&crate::TerminationSignals>,
    on_ready: impl FnOnce(u16),
) -> Result<FleetPicture, String> {
    let key = swarm_link::auth::Keyring::from_file(&link.key_file, link.key_overlap_s).map_err(|e| e.to_string())?;
    let fleet_id = swarm_link::auth::fleet_id(&link.fleet);
    let mut vehicles: Vec<u32> = std::iter::once(own).chain(link.peers.iter().map(|p| p.vehicle)).collect();
    vehicles.sort_unstable();
    vehicles.dedup();
    let streams: Vec<(u32, u32)> = own_sensors.iter().map(|&s| (own, s)).chain(link.streams()).collect();
    // No vehicle of the roster is this viewer (u32::MAX), no range, no freshness bound.
    let mut receiver = Receiver::new(fleet_id, key, u32::MAX, &vehicles, &streams, f64::INFINITY, f64::MAX);

    let mut zc = zenoh::Config::default();
    let list = |v: &[String]| format!("[{}]", v.iter().map(|e| format!("{e:?}")).collect::<Vec<_>>().join(","));
    for (k, v) in [
        ("mode", "\"peer\"".to_string()),
        ("connect/endpoints", list(&options.connect)),
        ("listen/endpoints", "[]".to_string()),
        ("scouting/multicast/enabled", link.multicast_scouting.to_string()),
    ] {
        zc.insert_json5(k, &v).map_err(|e| format!("zenoh config {k} = {v}: {e}"))?;
    }
    let session = zenoh::open(zc).wait().map_err(|e| format!("zenoh: {e}"))?;
    let (tx, rx) = std::sync::mpsc::sync_channel::<(Option<u32>, Vec<u8>)>(1024);
    let _subscriber = session
        .declare_subscriber(swarm_link::fleet_key(&link.fleet))
        .callback(move |sample| {
            let key_vehicle = swarm_link::vehicle_of_key(sample.key_expr().as_str());
            // A full queue drops (the view is behind; the next frame replaces it).
            let _ = tx.try_send((key_vehicle, sample.payload().to_bytes().into_owned()));
        })
        .wait()
        .map_err(|e| format!("zenoh subscriber: {e}"))?;

    let context = Context::new();
    let server = foxglove::WebSocketServer::new()
        .name(format!("swarm fleet {}", link.fleet))
        .bind(&options.host, options.port)
        .context(&context)
        .start_blocking()
        .map_err(|e| format!("foxglove server on {}:{}: {e}", options.host, options.port))?;
    on_ready(server.port());
    let channels = Channels {
        vehicles: context.channel_builder("/fleet/vehicles").build(),
        tracks: context.channel_builder("/fleet/tracks").build(),
        warnings: json_channel(&context, "/fleet/warnings", "swarm.CollisionWarning")?,
        status: json_channel(&context, "/fleet/status", "swarm.FleetPicture")?,
    };
    let mut picture = FleetPicture::default();
    let (mut list, mut warning) = (Box::<TrackSet>::default(), CollisionWarning::default());
    let mut last_status = std::time::Instant::now();
    loop {
        if options.end.is_some_and(|e| std::time::Instant::now() >= e) || signals.is_some_and(|s| s.pending()) {
            break;
        }
        let frame = match rx.recv_timeout(std::time::Duration::from_millis(100)) {
            Ok(f) => Some(f),
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => None,
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => break,
        };
        if let Some((key_vehicle, bytes)) = frame {
            match receiver.accept(key_vehicle, &bytes, None, 0) {
                Some(accepted) => {
                    if !picture.take(&accepted, &bytes, &channels, &outlines, options.max_speed, &mut list, &mut warning) {
                        receiver.malformed(&accepted);
                        picture.refused += 1;
                    }
                }
                None => picture.refused += 1,
            }
        }
        if last_status.elapsed() >= std::time::Duration::from_secs(1) {
            last_status = std::time::Instant::now();
            let json = serde_json::to_vec(&picture).map_err(|e| e.to_string())?;
            channels.status.log_with_meta(&json, PartialMetadata::default());
        }
    }
    server.stop().wait_blocking();
    Ok(picture)
}

/// `swarm fleet-view --config FILE`: the fleet of the vehicle configuration `cfg` (its `[link]`),
/// reached through `options.connect` or, when none is given, the configuration's own listen and
/// connect endpoints (a viewer beside that vehicle). Prints the Foxglove address first and a
/// summary line last.
pub fn run(
    cfg: &crate::supervisor::config::VehicleConfig,
    mut options: FleetViewOptions,
    signals: &crate::TerminationSignals,
) -> Result<FleetPicture, String> {
    use std::io::Write;
    let link = cfg.link.as_ref().ok_or("the configuration has no [link]: no fleet to view")?;
    if options.connect.is_empty() {
        // A listen endpoint on every address is reached here through the loopback.
        options.connect =
            link.listen.iter().map(|e| e.replace("0.0.0.0", "127.0.0.1")).chain(link.connect.iter().cloned()).collect();
    }
    let own = cfg.vehicle.id;
    let sensors: Vec<u32> = cfg.scanners.iter().filter(|s| s.vehicle == own).map(|s| s.sensor).collect();
    let host = options.host.clone();
    let picture = serve(link, own, &sensors, cfg.classify, &options, Some(signals), |port| {
        println!("foxglove: ws://{host}:{port} (Foxglove: Open connection → Foxglove WebSocket)");
    })?;
    let seen = |f: fn(&VehicleSeen) -> u64| picture.vehicles.values().map(f).sum::<u64>();
    let _ = writeln!(
        std::io::stdout(),
        "fleet-view: {} vehicles seen; {} scans, {} object lists, {} warnings taken; {} frames refused, {} lists refused for their content",
        picture.vehicles.len(),
        seen(|v| v.scans),
        seen(|v| v.object_lists),
        seen(|v| v.warnings),
        picture.refused,
        picture.bad_lists
    );
    Ok(picture)
}

impl FleetPicture {
    /// Takes one accepted frame: updates the picture and logs what it shows. False when its
    /// body does not decode.
    fn take(
        &mut self,
        accepted: &Accepted,
        bytes: &[u8],
        channels: &Channels,
        outlines: &ClassifyConfig,
        max_speed: f64,
        list: &mut TrackSet,
        warning: &mut CollisionWarning,
    ) -> bool {
        let h = &accepted.header;
        let sender = h.sender;
        let (pose, stamp) = match h.kind {
            KIND_SCAN => match scan_summary(h, bytes) {
                Ok(s) => {
                    self.vehicles.entry(sender).or_default().scans += 1;
                    (s.vehicle_pose, s.stamp.ns)
                }
                Err(_) => return false,
            },
            KIND_OBJECTS => {
                if decode_objects(h, bytes, list).is_err() {
                    return false;
                }
                if swarm_track::share::check_shared(list.tracks.as_slice(), max_speed).is_err() {
                    self.bad_lists += 1;
                    return true; // well-formed, authentic, and not drawn
                }
                let v = self.vehicles.entry(sender).or_default();
                (v.object_lists, v.tracks) = (v.object_lists + 1, list.tracks.len());
                channels.tracks.log_with_time(&Self::tracks_scene(list, outlines), list.header.stamp.ns.max(0) as u64);
                (list.header.vehicle_pose, list.header.stamp.ns)
            }
            KIND_WARNING => {
                if decode_warning(h, bytes, warning).is_err() {
                    return false;
                }
                let v = self.vehicles.entry(sender).or_default();
                (v.warnings, v.level) = (v.warnings + 1, Some(warning.level));
                if let Ok(json) = serde_json::to_vec(&*warning) {
                    channels
                        .warnings
                        .log_with_meta(&json, PartialMetadata { log_time: Some(warning.header.stamp.ns.max(0) as u64) });
                }
                (warning.header.vehicle_pose, warning.header.stamp.ns)
            }
            _ => return false,
        };
        let v = self.vehicles.entry(sender).or_default();
        if v.pose.is_none_or(|(_, at)| at <= stamp) {
            v.pose = Some((pose, stamp));
            channels.vehicles.log_with_time(&self.vehicle_scene(sender, &pose, stamp, outlines), stamp.max(0) as u64);
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use swarm_schemas::Track;

    #[test]
    fn a_vehicle_is_drawn_at_its_pose_in_its_warning_colour_with_its_tracks() {
        let mut picture = FleetPicture::default();
        picture.vehicles.insert(3, VehicleSeen { level: Some(WarningLevel::Protective as u8), tracks: 2, ..Default::default() });
        let outlines = ClassifyConfig::default();
        let scene = picture.vehicle_scene(3, &Pose2::new(4.0, 5.0, 0.0), 1_000_000_000, &outlines);
        let e = &scene.entities[0];
        assert_eq!(e.id, "vehicle/3");
        let c = e.cubes[0].color.unwrap();
        assert!(c.r > 0.8 && c.g < 0.3, "protective is red: {c:?}");
        assert_eq!(e.texts[0].text, "v3 · protective · 2 tracks");
        let p = e.cubes[0].pose.unwrap().position.unwrap();
        assert_eq!((p.x, p.y), (4.0, 5.0));

        let mut list = TrackSet::default();
        list.header.vehicle_id = 3;
        list.tracks
            .push(Track { id: 9, pose: Pose2::new(1.0, 2.0, 0.0), velocity_x: 0.6, velocity_y: 0.8, ..Default::default() })
            .unwrap();
        let scene = FleetPicture::tracks_scene(&list, &outlines);
        assert_eq!(scene.entities[0].id, "tracks/3");
        assert_eq!(scene.entities[0].texts[0].text, "v3: track 9 1.00 m/s");
    }
}
