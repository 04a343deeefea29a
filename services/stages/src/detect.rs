//! The detect stage process: pairs points with candidates, keeps the latest frame of every
//! foreign stream, and for every ego frame merges the foreign frames the merge gate admits,
//! re-based onto the ego pose, verifies and publishes detections.
//!
//! When the ego frame completes and some stream's latest frame is too old to merge, the frame is
//! held until that stream delivers a newer frame or `hold_ms` passes (a computed wake-up, no
//! polling); then it merges what the gate admits. Streams that are silent cost at most `hold_ms`
//! of latency.

use std::time::Instant;

use serde::{Deserialize, Serialize};
use swarm_runtime::{key_of, topics, Event, Flow, Pairing, Passage, Stage, Tracer};
use swarm_schemas::{
    CandidateSet, CollisionWarning, DetectionSet, GateStatus, PointScan, StreamGateCounts, TraceStage, TrackSet,
    MAX_CONTRIBUTORS, MAX_PEERS,
};
use swarm_track::ego::EgoFilter;
use swarm_track::warning::WarningConfig;
use swarm_track::{TrackConfig, Tracker};

use swarm_detect::gate::{GateCounts, MergeGate};
use swarm_detect::{rebase, ScanInput, Verifier, VerifyConfig};

/// A foreign (or secondary ego) scan stream to merge.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Stream {
    /// Vehicle.
    pub vehicle: u32,
    /// Sensor.
    pub sensor: u32,
}

/// Configuration of the process: the supervisor fills it in and serialises it, the stage reads it
/// back — one type, so a renamed key does not compile rather than being silently lost.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectProcessConfig {
    /// The ego vehicle.
    pub ego_vehicle: u32,
    /// The ego sensor whose scans trigger detection.
    #[serde(default)]
    pub ego_sensor: u32,
    /// Other streams to merge: the ego's other sensors and the peers' scanners.
    #[serde(default)]
    pub streams: Vec<Stream>,
    /// Merge-gate tolerance (ms), seed §2.1.
    #[serde(default = "default_tolerance_ms")]
    pub merge_tolerance_ms: f64,
    /// Largest position σ of a sender's pose whose scans are merged (m).
    #[serde(default = "default_max_pose_sigma_m")]
    pub max_pose_sigma_m: f64,
    /// Longest wait for foreign frames after an ego frame completes (ms).
    #[serde(default = "default_hold_ms")]
    pub hold_ms: f64,
    /// A stream that delivered nothing for this long is silent: not waited for (ms). A dead or
    /// out-of-range peer then costs no latency from the next ego frame on.
    #[serde(default = "default_silent_after_ms")]
    pub silent_after_ms: f64,
    /// Verification parameters.
    #[serde(default)]
    pub verify: VerifyConfig,
    /// Static map prior (map frame); empty: none.
    #[serde(default)]
    pub static_map: Vec<swarm_detect::MapSegment>,
    /// An occupancy map (ROS `map_server` YAML) for the same prior.
    #[serde(default)]
    pub static_map_file: Option<std::path::PathBuf>,
    /// The tracker.
    #[serde(default)]
    pub track: TrackConfig,
    /// The collision warning.
    #[serde(default)]
    pub warning: WarningConfig,
}

impl DetectProcessConfig {
    /// Refuses values the stage cannot run with, naming the key.
    pub fn validate(&self) -> Result<(), String> {
        if self.streams.len() > MAX_PEERS {
            return Err(format!("at most {MAX_PEERS} foreign streams, {} configured", self.streams.len()));
        }
        swarm_schemas::validate::positive(
            "",
            &[
                ("merge_tolerance_ms", self.merge_tolerance_ms),
                ("silent_after_ms", self.silent_after_ms),
                ("max_pose_sigma_m", self.max_pose_sigma_m),
            ],
        )?;
        self.track.validate()?;
        self.warning.validate()?;
        if !(self.hold_ms.is_finite() && self.hold_ms >= 0.0) {
            return Err(format!("hold_ms = {}: must be ≥ 0", self.hold_ms));
        }
        self.verify.validate().map_err(|e| format!("verify.{e}"))?;
        for (i, m) in self.static_map.iter().enumerate() {
            if ![m.x0, m.y0, m.x1, m.y1].iter().all(|v| v.is_finite()) {
                return Err(format!("static_map[{i}]: coordinates must be numbers"));
            }
        }
        Ok(())
    }
}

fn default_tolerance_ms() -> f64 {
    10.0
}

fn default_hold_ms() -> f64 {
    12.0
}

/// A stream silent this long is not waited for (ms).
pub const DEFAULT_SILENT_AFTER_MS: f64 = 150.0;

fn default_silent_after_ms() -> f64 {
    DEFAULT_SILENT_AFTER_MS
}

/// How often the per-stream gate counts are published.
const GATE_STATUS_PERIOD: std::time::Duration = std::time::Duration::from_millis(250);

struct Frame {
    points: Box<PointScan>,
    candidates: Box<CandidateSet>,
    /// Holds a frame (for `latest`), or was admitted by the gate (for `merged`).
    valid: bool,
    /// When it arrived (for `latest`).
    arrived: Option<Instant>,
}

impl Frame {
    fn new() -> Self {
        Self { points: Box::default(), candidates: Box::default(), valid: false, arrived: None }
    }

    /// Holds a frame that arrived within `silent_after` of `now`.
    fn active(&self, now: Instant, silent_after: std::time::Duration) -> bool {
        self.valid && self.arrived.is_some_and(|t| now.duration_since(t) <= silent_after)
    }
}

struct Fusion {
    gate: MergeGate,
    counts: GateCounts,
    per_stream: Vec<StreamGateCounts>,
    verifier: Verifier,
    latest: Vec<Frame>,
    merged: Vec<Frame>,
    silent_after: std::time::Duration,
    tracker: Tracker,
    /// The fleet members' reports of their poses with this ego frame: the newest header of each
    /// peer's streams (capacity one per stream).
    reports: Vec<swarm_schemas::Header>,
    /// The ego's velocity for the warning: its poses filtered as a track's.
    ego: EgoFilter,
    warning: WarningConfig,
}

/// Where the detect stage's outputs go.
struct Outputs {
    detections: swarm_runtime::Publisher<DetectionSet>,
    tracks: swarm_runtime::Publisher<TrackSet>,
    warning: swarm_runtime::Publisher<CollisionWarning>,
    /// Each ego frame's passage (taken, ready when its foreign frames were in, sent).
    tracer: Tracer,
}

/// The peers' object lists (`v<peer>/tracks`, republished by the link stage): each list is
/// fused into the tracks with the next ego frame. They do not wake the stage: the tracks move
/// at the ego's scan rate.
struct SharedLists {
    inputs: Vec<swarm_runtime::Subscriber<TrackSet>>,
    /// Lists received since the last ego frame (at most one per peer: a newer one replaces it).
    pending: Vec<(Box<TrackSet>, bool)>,
    /// The newest stamp fused per peer (a list no newer is stale).
    newest_ns: Vec<i64>,
}

impl SharedLists {
    /// Takes what arrived; counts lists that come out of order as dropped.
    fn receive(&mut self, c: &mut swarm_runtime::StageCounters) -> Result<(), swarm_runtime::RuntimeError> {
        for ((input, (list, fresh)), newest) in self.inputs.iter().zip(self.pending.iter_mut()).zip(&self.newest_ns) {
            while let Some(l) = input.receive()? {
                c.messages_in += 1;
                if l.header.stamp.ns <= *newest || (*fresh && l.header.stamp.ns <= list.header.stamp.ns) {
                    c.dropped += 1;
                    continue;
                }
                **list = *l;
                *fresh = true;
            }
        }
        Ok(())
    }
}

impl Fusion {
    /// True when every active stream has either a frame the gate admits for `ego` or a newer
    /// one. Silent streams are not waited for.
    fn resolved(&self, ego: &swarm_schemas::Header) -> bool {
        let now = Instant::now();
        self.latest.iter().all(|f| {
            !f.active(now, self.silent_after)
                || f.points.header.stamp.ns > ego.stamp.ns
                // Admitted, or refused for a pose that waiting will not make trusted.
                || matches!(
                    self.gate.check_scan(ego, &f.points.header),
                    Ok(()) | Err(swarm_detect::gate::Rejection::PoseLost | swarm_detect::gate::Rejection::PoseUncertain)
                )
        })
    }

    /// Merges the admitted foreign frames into the ego frame, verifies, publishes; `passage` is the
    /// ego frame's, ready now.
    fn detect(
        &mut self,
        ego_points: &PointScan,
        ego_candidates: &CandidateSet,
        out: &Outputs,
        shared: &mut SharedLists,
        c: &mut swarm_runtime::StageCounters,
        mut passage: Passage,
    ) -> Result<(), swarm_runtime::RuntimeError> {
        passage.ready_ns = swarm_schemas::host_now_ns().max(passage.taken_ns);
        shared.receive(c)?;
        let h = ego_points.header;
        let mut n = 0;
        let now = Instant::now();
        let silent_after = self.silent_after;
        for ((f, m), counts) in self.latest.iter().zip(self.merged.iter_mut()).zip(self.per_stream.iter_mut()) {
            m.valid = false;
            // A silent stream's last frame is not judged again with every ego frame: the peer is
            // gone (shown as silent), not late.
            if !f.active(now, silent_after) {
                continue;
            }
            let decision = self.gate.check_scan(&h, &f.points.header);
            if decision.is_ok() && n + 1 >= MAX_CONTRIBUTORS {
                counts.over_capacity += 1; // admitted, but one detection fuses at most 8 scans
                continue;
            }
            self.counts.count(decision);
            match decision {
                Ok(()) => counts.merged += 1,
                Err(swarm_detect::gate::Rejection::TooOld) => counts.too_old += 1,
                Err(swarm_detect::gate::Rejection::FromTheFuture) => counts.from_the_future += 1,
                Err(swarm_detect::gate::Rejection::ClockNotSynchronised) => counts.clock_not_synchronised += 1,
                Err(swarm_detect::gate::Rejection::UnknownVehicle) => {}
                Err(swarm_detect::gate::Rejection::PoseLost) => counts.pose_lost += 1,
                Err(swarm_detect::gate::Rejection::PoseUncertain) => counts.pose_uncertain += 1,
            }
            if let Err(why) = decision {
                let fh = f.points.header;
                tracing::debug!(
                    "not merged: vehicle {} sensor {} seq {} at {:+.3} ms: {why:?}",
                    fh.vehicle_id,
                    fh.sensor_id,
                    fh.sequence,
                    (fh.stamp.ns - h.stamp.ns) as f64 / 1e6
                );
            }
            if decision.is_ok() {
                *m.points = *f.points;
                *m.candidates = *f.candidates;
                rebase(&mut m.points, &mut m.candidates, &ego_points.frame_pose);
                m.valid = true;
                n += 1;
            }
        }
        c.counters[..7].copy_from_slice(&self.counts.to_counters());
        self.reports.clear();
        for f in self.latest.iter().filter(|f| f.active(now, silent_after)) {
            let fh = &f.points.header;
            if fh.vehicle_id == h.vehicle_id || !self.gate.admits_report(&h, fh) {
                continue;
            }
            // One vehicle's sensors carry one localisation: its newest header only.
            match self.reports.iter_mut().find(|r| r.vehicle_id == fh.vehicle_id) {
                Some(r) if r.stamp.ns < fh.stamp.ns => *r = *fh,
                Some(_) => {}
                None => self.reports.push(*fh),
            }
        }
        let mut chosen = self.merged.iter().filter(|m| m.valid);
        let inputs: [ScanInput<'_>; MAX_CONTRIBUTORS] = std::array::from_fn(|i| {
            let foreign = if i == 0 { None } else { chosen.next() };
            match foreign {
                Some(m) => ScanInput { points: &m.points, candidates: &m.candidates },
                None => ScanInput { points: ego_points, candidates: ego_candidates }, // ego, or unused filler
            }
        });
        let ego_pose = ego_points.frame_pose;
        let ego = self.ego.update(ego_pose, &h);
        let (verifier, tracker, warning, reports) = (&mut self.verifier, &mut self.tracker, &self.warning, &self.reports);
        let (mut refused, mut through_map) = (0, 0);
        let mut published = Ok(false);
        let radius = warning.other.map_or(0.35, |o| 0.5 * o.length);
        let ego_length = warning.ego.map_or(0.7, |o| o.length);
        let mut shared_refused = 0;
        let grid_half = 0.5 * verifier.config().grid.size;
        out.detections.publish_passing(&mut passage, |d| {
            let stats = verifier.verify(&ego_pose, &inputs[..n + 1], d);
            (refused, through_map) = (stats.refused_outlines, stats.through_map);
            verifier.remember(&ego_pose, d); // the next frame's ranking prior
            published = out.tracks.publish(|tracks| {
                let fused = inputs[..n + 1].iter().map(|i| i.points);
                tracker.update(d, |at| swarm_track::visibility_in(fused.clone(), at, radius, grid_half), tracks);
                tracker.observe_peers(reports.iter(), tracks);
                tracker.label(d);
                for ((list, fresh), newest) in shared.pending.iter_mut().zip(shared.newest_ns.iter_mut()) {
                    if std::mem::take(fresh) {
                        let refused = tracker.counters().shared_refused;
                        let h = &list.header;
                        tracker.fuse_shared(h.vehicle_id, h.stamp.ns, list.tracks.as_slice(), &ego_pose, ego_length, tracks);
                        shared_refused += tracker.counters().shared_refused - refused;
                        *newest = h.stamp.ns;
                    }
                }
                out.warning
                    .publish(|w| {
                        w.header = h;
                        swarm_track::warning::warn(warning, &ego, tracks.tracks.as_slice(), w);
                        true
                    })
                    .is_ok()
            });
            true
        })?;
        published?;
        out.tracer.passed(&h, &passage)?;
        c.rejected += refused as u64; // candidates with outlines no vehicle has (a corrupt sample)
        c.rejected += shared_refused; // peers' object lists with a NaN, an absurd speed or a repeated id
        c.counters[THROUGH_MAP_COUNTER] += through_map as u64;
        c.messages_out += 1;
        Ok(())
    }
}

/// The stage counter (after the merge gate's seven) of merged foreign scans the verifier did not
/// fuse: their returns lay past mapped walls (`[verify] map_through_share`).
pub const THROUGH_MAP_COUNTER: usize = 7;

fn default_max_pose_sigma_m() -> f64 {
    MergeGate::DEFAULT_MAX_POSE_SIGMA_M
}

/// Runs the process until SIGINT/SIGTERM.
pub fn run(stage_name: &str, config: &str) -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
    let cfg: DetectProcessConfig = toml::from_str(config)?;
    cfg.validate()?;
    let mut stage = Stage::new(stage_name)?;
    let points_in = stage.runtime().subscriber::<PointScan>(topics::POINTS)?;
    let candidates_in = stage.runtime().subscriber::<CandidateSet>(topics::CANDIDATES)?;
    let out = Outputs {
        detections: stage.runtime().publisher::<DetectionSet>(topics::DETECTIONS)?,
        tracks: stage.runtime().publisher::<TrackSet>(topics::TRACKS)?,
        warning: stage.runtime().publisher::<CollisionWarning>(topics::WARNING)?,
        tracer: stage.tracer(TraceStage::Detect)?,
    };
    let gate_out = stage.runtime().publisher::<GateStatus>(topics::GATE)?;
    let mut peers: Vec<u32> = cfg.streams.iter().map(|s| s.vehicle).filter(|&v| v != cfg.ego_vehicle).collect();
    peers.sort_unstable();
    peers.dedup();
    let mut shared = SharedLists {
        inputs: peers
            .iter()
            .map(|&v| stage.runtime().subscriber::<TrackSet>(&topics::shared_tracks(v)))
            .collect::<Result<_, _>>()?,
        pending: peers.iter().map(|_| (Box::default(), false)).collect(),
        newest_ns: vec![i64::MIN; peers.len()],
    };
    let mut gate = MergeGate::new((cfg.merge_tolerance_ms * 1e6) as i64, cfg.streams.iter().map(|s| s.vehicle).collect());
    gate.max_pose_sigma_m = cfg.max_pose_sigma_m;
    gate.peers.push(cfg.ego_vehicle);
    let mut fusion = Fusion {
        gate,
        counts: GateCounts::default(),
        per_stream: cfg
            .streams
            .iter()
            .map(|s| StreamGateCounts { vehicle_id: s.vehicle, sensor_id: s.sensor, ..Default::default() })
            .collect(),
        verifier: Verifier::new(cfg.verify),
        latest: cfg.streams.iter().map(|_| Frame::new()).collect(),
        merged: cfg.streams.iter().map(|_| Frame::new()).collect(),
        silent_after: std::time::Duration::from_secs_f64(cfg.silent_after_ms / 1000.0),
        tracker: Tracker::new(cfg.track),
        reports: Vec::with_capacity(cfg.streams.len()),
        ego: EgoFilter::new(cfg.track),
        warning: cfg.warning,
    };
    fusion.verifier.set_static_map(&cfg.static_map);
    tracing::info!("static map prior: {} segments", cfg.static_map.len());
    if let Some(file) = &cfg.static_map_file {
        let map = swarm_map::OccupancyMap::load(file)?;
        tracing::info!(
            "static map prior: {} ({} × {} cells, {} occupied)",
            file.display(),
            map.width,
            map.height,
            map.occupied()
        );
        fusion.verifier.set_static_grid(Some(&map));
    }
    // An ego frame held for late foreign frames (copied once, buffers reused).
    let mut pending = Frame::new();
    let mut pending_since: Option<(Instant, Passage)> = None;
    let hold = std::time::Duration::from_secs_f64(cfg.hold_ms / 1000.0);
    let mut points = Pairing::new(7, |p: &PointScan| key_of(&p.header));
    // Candidates alone wake the stage: their points are queued before them (see below).
    stage.run(&[candidates_in.doorbell()], Some(GATE_STATUS_PERIOD), |event, c| {
        if event == Event::Tick {
            let now = Instant::now();
            gate_out.publish(|g| {
                for (counts, f) in fusion.per_stream.iter().zip(&fusion.latest) {
                    let mut row = *counts;
                    row.active = f.active(now, fusion.silent_after) as u32;
                    let _ = g.streams.push(row); // ≤ MAX_PEERS streams (checked at start)
                }
                true
            })?;
        }
        // A scan's points are published before its candidates, so they are queued when the
        // candidates come; they are received as each candidate set asks for them.
        while let Some(cands) = candidates_in.receive()? {
            c.messages_in += 1;
            let start = Instant::now();
            let mut passage = Passage::taken(c);
            let h = cands.header;
            let (found, stale) = points.take_from(&points_in, key_of(&h))?;
            c.dropped += stale as u64;
            let Some(p) = found else {
                c.dropped += 1;
                continue;
            };
            if (h.vehicle_id, h.sensor_id) == (cfg.ego_vehicle, cfg.ego_sensor) {
                if let Some((_, held)) = pending_since.take() {
                    // The held frame is superseded: detect on it now with what is there.
                    fusion.detect(&pending.points, &pending.candidates, &out, &mut shared, c, held)?;
                }
                if fusion.resolved(&h) {
                    fusion.detect(&p, &cands, &out, &mut shared, c, passage)?;
                    c.processed(start);
                } else {
                    *pending.points = *p;
                    *pending.candidates = *cands;
                    pending_since = Some((start, passage));
                    c.wake_at = Some(start + hold);
                }
                continue;
            }
            match cfg.streams.iter().position(|s| (s.vehicle, s.sensor) == (h.vehicle_id, h.sensor_id)) {
                Some(i) => {
                    let f = &mut fusion.latest[i];
                    *f.points = *p;
                    *f.candidates = *cands;
                    f.valid = true;
                    f.arrived = Some(start);
                    passage.computed();
                    out.tracer.passed(&h, &passage)?;
                }
                None => {
                    fusion.counts.count(Err(swarm_detect::gate::Rejection::UnknownVehicle));
                    c.rejected += 1;
                }
            }
        }
        let due = event == Event::Deadline;
        if let Some((since, held)) = pending_since {
            if due || fusion.resolved(&pending.points.header) {
                fusion.detect(&pending.points, &pending.candidates, &out, &mut shared, c, held)?;
                pending_since = None;
                c.wake_at = None;
                c.processed(since);
            }
        }
        Ok(Flow::Continue)
    })?;
    Ok(())
}
