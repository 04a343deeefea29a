//! What `swarm status` shows: the status file the supervisor writes every 0.5 s (stages, clock,
//! peers, gate), where it lives (a directory only the user can write), and how it is printed.

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::Serialize;
use swarm_schemas::DetectionSet;

use super::Supervised;

/// One stage in the status file.
#[derive(Debug, Clone, Serialize, serde::Deserialize)]
pub struct StageReport {
    /// Stage name.
    pub name: String,
    /// Process id (0 when not running).
    pub pid: u32,
    /// State.
    pub state: String,
    /// Restarts so far.
    pub restarts: u32,
    /// Messages in per second.
    pub in_per_s: f64,
    /// Messages out per second.
    pub out_per_s: f64,
    /// Dropped inputs.
    pub dropped: u64,
    /// Rejected inputs.
    pub rejected: u64,
    /// Processing latency p50 (µs).
    pub p50_us: f64,
    /// Processing latency p99 (µs).
    pub p99_us: f64,
    /// Stage counters.
    pub counters: [u64; 8],
    /// Heap allocations of the stage process so far (0: not counted).
    #[serde(default)]
    pub allocations: u64,
    /// Peak resident memory of the stage process (MiB).
    #[serde(default)]
    pub max_rss_mib: f64,
}

/// The status file `swarm status` reads.
#[derive(Debug, Clone, Serialize, serde::Deserialize)]
pub struct StatusReport {
    /// iceoryx2 prefix of the instance.
    pub prefix: String,
    /// Supervisor pid.
    pub supervisor_pid: u32,
    /// Seconds since start.
    pub uptime_s: f64,
    /// Detection sets received.
    pub detection_sets: u64,
    /// Times the supervisor woke late (a machine stall; stage silence was then counted anew)
    /// and the longest lateness (ms).
    #[serde(default)]
    pub stalls: (u64, f64),
    /// Merge-gate counts (from the detect stage).
    pub gate: swarm_detect::gate::GateCounts,
    /// Foreign scans merged but not fused: their returns lay past mapped walls.
    #[serde(default)]
    pub through_map: u64,
    /// The fleet clock as the stages see it (absent when no clock stage is configured).
    #[serde(default)]
    pub clock: Option<ClockReport>,
    /// Every stage.
    pub stages: Vec<StageReport>,
    /// One row per linked peer vehicle (empty without `[link]`).
    #[serde(default)]
    pub peers: Vec<PeerReport>,
    /// Link frames dropped before they could be attributed to a peer, by reason.
    #[serde(default)]
    pub link_drops: Option<swarm_schemas::LinkDrops>,
    /// The detect stage's tracks and collision warning (absent before the first).
    #[serde(default)]
    pub tracking: Option<TrackingStatus>,
    /// The ROS 2 bridge's topics (empty without `[ros2]`).
    #[serde(default)]
    pub ros2: Vec<swarm_schemas::Ros2TopicCounts>,
}

/// The newest track set and warning, and the warning's levels so far.
#[derive(Debug, Clone, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct TrackingStatus {
    /// Tracks reported in the newest set.
    pub tracks: usize,
    /// Of them, updated by a peer's object list.
    pub known_from_peers: usize,
    /// The newest warning's level (`none`, `warning`, `protective`).
    pub level: String,
    /// The track it names (0: none).
    pub track: u32,
    /// Its time to collision (s; none: not within the horizon).
    pub time_to_collision_s: Option<f64>,
    /// Its closest approach (m) and when (s from the scan).
    pub closest_approach: (f64, f64),
    /// Warnings so far: scans at level warning, at level protective.
    pub scans_warning: u64,
    /// … protective.
    pub scans_protective: u64,
}

impl TrackingStatus {
    /// Takes a warning (every one, for the counts).
    pub fn warning(&mut self, w: &swarm_schemas::CollisionWarning) {
        use swarm_schemas::WarningLevel;
        let level = WarningLevel::from_wire(w.level);
        self.scans_warning += u64::from(level == Some(WarningLevel::Warning));
        self.scans_protective += u64::from(level == Some(WarningLevel::Protective));
        self.level = match level {
            Some(WarningLevel::None) => "none",
            Some(WarningLevel::Warning) => "warning",
            Some(WarningLevel::Protective) => "protective",
            None => "unknown",
        }
        .to_string();
        self.track = w.track_id;
        self.time_to_collision_s = (w.time_to_collision_s >= 0.0).then_some(w.time_to_collision_s);
        self.closest_approach = (w.closest_approach_m, w.closest_approach_s);
    }

    /// Takes the newest track set.
    pub fn tracks(&mut self, t: &swarm_schemas::TrackSet) {
        self.tracks = t.tracks.len();
        self.known_from_peers = t.tracks.as_slice().iter().filter(|t| t.known_from != swarm_schemas::NOT_SHARED).count();
    }
}

/// One peer vehicle in the status file: what the link received from it and what the merge gate
/// made of its scans.
#[derive(Debug, Clone, Default, Serialize, serde::Deserialize)]
pub struct PeerReport {
    /// The peer.
    pub vehicle: u32,
    /// `active` (its scans reach the detect stage), `silent` (none for `silent_after_ms`).
    pub state: String,
    /// Authenticated frames received per second.
    pub received_per_s: f64,
    /// Scans merged by the gate (all its sensors).
    pub merged: u64,
    /// Gate rejections: too old, from the future, clock not synchronised.
    pub gate_rejected: [u64; 3],
    /// Link drops: replayed, stale, out of range, malformed.
    pub link_rejected: [u64; 4],
    /// Frames missing in its sequence.
    pub lost: u64,
    /// Link age p50 / p99 / max (ms).
    pub age_ms: [f64; 3],
    /// Bytes received per second.
    pub bytes_per_s: f64,
    /// Seconds since its newest scan arrived (none: never).
    pub last_seen_s: Option<f64>,
}

/// Turns the newest link and gate reports into peer rows (rates over the last interval).
#[derive(Default)]
pub(super) struct PeerTable {
    pub(super) link: Option<swarm_schemas::LinkStatus>,
    pub(super) gate: Option<swarm_schemas::GateStatus>,
    previous: Vec<(u32, Instant, u64, u64)>,
    rates: Vec<(u32, f64, f64)>,
}

impl PeerTable {
    pub(super) fn rows(&mut self, now_fleet_ns: i64) -> Vec<PeerReport> {
        let Some(link) = &self.link else { return Vec::new() };
        let now = Instant::now();
        let mut rows = Vec::new();
        for p in link.peers.iter() {
            let v = p.vehicle_id;
            match self.previous.iter_mut().find(|e| e.0 == v) {
                Some(prev) => {
                    let dt = now.duration_since(prev.1).as_secs_f64();
                    if dt >= 1.0 {
                        let rate = (p.received.saturating_sub(prev.2) as f64 / dt, p.bytes.saturating_sub(prev.3) as f64 / dt);
                        *prev = (v, now, p.received, p.bytes);
                        match self.rates.iter_mut().find(|r| r.0 == v) {
                            Some(r) => *r = (v, rate.0, rate.1),
                            None => self.rates.push((v, rate.0, rate.1)),
                        }
                    }
                }
                None => self.previous.push((v, now, p.received, p.bytes)),
            }
            let (received_per_s, bytes_per_s) = self.rates.iter().find(|r| r.0 == v).map_or((0.0, 0.0), |r| (r.1, r.2));
            let streams: Vec<&swarm_schemas::StreamGateCounts> =
                self.gate.iter().flat_map(|g| g.streams.iter()).filter(|s| s.vehicle_id == v).collect();
            let sum = |f: fn(&swarm_schemas::StreamGateCounts) -> u64| streams.iter().map(|s| f(s)).sum::<u64>();
            rows.push(PeerReport {
                vehicle: v,
                state: if streams.iter().any(|s| s.active == 1) { "active" } else { "silent" }.to_string(),
                received_per_s,
                merged: sum(|s| s.merged),
                gate_rejected: [sum(|s| s.too_old), sum(|s| s.from_the_future), sum(|s| s.clock_not_synchronised)],
                link_rejected: [p.replayed, p.stale, p.out_of_range, p.malformed],
                lost: p.lost,
                age_ms: p.age_ns.map(|ns| ns as f64 / 1e6),
                bytes_per_s,
                last_seen_s: (p.last_seen_ns > 0).then(|| (now_fleet_ns - p.last_seen_ns) as f64 / 1e9),
            });
        }
        rows
    }
}

/// The fleet clock in the status file.
#[derive(Debug, Clone, Serialize, serde::Deserialize)]
pub struct ClockReport {
    /// unsynchronised, synchronising, synchronised or holdover.
    pub status: String,
    /// Fleet time − host clock (ms).
    pub offset_ms: f64,
    /// Drift of the host clock to fleet time (ppm).
    pub drift_ppm: f64,
    /// Error bound now (ms; null when unsynchronised).
    pub error_bound_ms: Option<f64>,
    /// The master's share of that bound (ms), which cancels against the stamps of every vehicle
    /// following the same master reign; null when no reign is known.
    #[serde(default)]
    pub master_share_ms: Option<f64>,
    /// The vehicle whose reign this vehicle's fleet time descends from.
    #[serde(default)]
    pub master_vehicle: Option<u32>,
}

pub(super) fn clock_report(clock: &mut swarm_runtime::FleetClock) -> Option<ClockReport> {
    let state = clock.state()?;
    let now = clock.now();
    Some(ClockReport {
        status: format!("{:?}", now.status.unwrap_or(swarm_schemas::ClockStatus::Unsynchronised)).to_lowercase(),
        offset_ms: state.offset_ns as f64 / 1e6,
        drift_ppm: state.drift_ppb / 1e3,
        error_bound_ms: now.stamp.is_synchronised().then(|| now.stamp.error_bound_ns as f64 / 1e6),
        master_share_ms: (now.stamp.master_reign != 0).then(|| now.stamp.master_bound_ns as f64 / 1e6),
        master_vehicle: swarm_schemas::reign_master(now.stamp.master_reign).map(u32::from),
    })
}

/// Where the status file of instance `prefix` lives: in [`status_dir`].
pub fn status_path(prefix: &str) -> PathBuf {
    status_dir().join(format!("{prefix}status.json"))
}

/// The directory of status files: `$XDG_RUNTIME_DIR/swarm` (per user, on a tmpfs only the user
/// can enter), else `<temp dir>/swarm-<uid>` — never one shared path that another user could
/// create first or point elsewhere.
pub fn status_dir() -> PathBuf {
    match std::env::var_os("XDG_RUNTIME_DIR").filter(|d| !d.is_empty()) {
        Some(d) => PathBuf::from(d).join("swarm"),
        // SAFETY: geteuid has no preconditions.
        None => std::env::temp_dir().join(format!("swarm-{}", unsafe { libc::geteuid() })),
    }
}

/// Creates `dir` (mode 0700) if missing, and refuses it unless it is a real directory (not a
/// symlink) owned by this user that nobody else may enter.
pub fn ensure_private_dir(dir: &Path) -> std::io::Result<()> {
    use std::os::unix::fs::{DirBuilderExt, MetadataExt, PermissionsExt};
    match std::fs::DirBuilder::new().mode(0o700).create(dir) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
        Err(e) => return Err(std::io::Error::new(e.kind(), format!("cannot create {}: {e}", dir.display()))),
    }
    let m = std::fs::symlink_metadata(dir)?;
    let refuse = |why: &str| Err(std::io::Error::new(std::io::ErrorKind::PermissionDenied, format!("{}: {why}", dir.display())));
    if m.file_type().is_symlink() {
        return refuse("is a symbolic link; refusing to write status files through it");
    }
    if !m.is_dir() {
        return refuse("is not a directory");
    }
    // SAFETY: geteuid has no preconditions.
    if m.uid() != unsafe { libc::geteuid() } {
        return refuse("belongs to another user");
    }
    if m.permissions().mode() & 0o077 != 0 {
        return refuse("is open to other users (want mode 0700)");
    }
    Ok(())
}

pub(super) fn report(prefix: &str, started: Instant, detection_sets: u64, stages: &mut [Supervised]) -> StatusReport {
    let now = Instant::now();
    let mut gate = swarm_detect::gate::GateCounts::default();
    let mut through_map = 0;
    let reports = stages
        .iter_mut()
        .map(|s| {
            let st = s.status.unwrap_or_default();
            let (t0, in0, out0, _, _) = s.rates;
            let dt = now.duration_since(t0).as_secs_f64();
            if dt >= 1.0 {
                s.rates = (
                    now,
                    st.messages_in,
                    st.messages_out,
                    st.messages_in.saturating_sub(in0) as f64 / dt,
                    st.messages_out.saturating_sub(out0) as f64 / dt,
                );
            }
            if s.spec.name == "detect" {
                gate = swarm_detect::gate::GateCounts::from_counters(&st.counters);
                through_map = st.counters[swarm_stages::detect::THROUGH_MAP_COUNTER];
            }
            StageReport {
                name: s.spec.name.clone(),
                pid: s.child.as_ref().map_or(0, |c| c.id()),
                state: format!("{:?}", s.state).to_lowercase(),
                restarts: s.restarts,
                in_per_s: s.rates.3,
                out_per_s: s.rates.4,
                dropped: st.dropped,
                rejected: st.rejected,
                p50_us: st.latency_ns[0] as f64 / 1e3,
                p99_us: st.latency_ns[1] as f64 / 1e3,
                counters: st.counters,
                allocations: st.allocations,
                max_rss_mib: st.max_resident_bytes as f64 / (1024.0 * 1024.0),
            }
        })
        .collect();
    StatusReport {
        prefix: prefix.to_string(),
        supervisor_pid: std::process::id(),
        uptime_s: started.elapsed().as_secs_f64(),
        detection_sets,
        stalls: (0, 0.0),
        gate,
        through_map,
        clock: None,
        stages: reports,
        peers: Vec::new(),
        link_drops: None,
        tracking: None,
        ros2: Vec::new(),
    }
}

pub(super) fn print_detections(d: &DetectionSet, started: Instant) {
    let mut line = format!(
        "t={:7.2}s vehicle {} scan {}: {} vehicles",
        started.elapsed().as_secs_f64(),
        d.header.vehicle_id,
        d.header.sequence,
        d.detections.len()
    );
    for det in d.detections.iter() {
        line.push_str(&format!(
            " | ({:.2}, {:.2}) m {:.0}° {} id {:.2} by {:?}",
            det.pose.x,
            det.pose.y,
            det.pose.theta.to_degrees(),
            if det.loaded == 1 { "loaded" } else { "unloaded" },
            det.identity,
            det.contributors.as_slice()
        ));
    }
    println!("{line}");
}

/// `swarm status`: prints the status file of instance `prefix`.
pub fn print_status(prefix: &str) -> Result<(), Box<dyn std::error::Error>> {
    let path = status_path(prefix);
    let text = std::fs::read_to_string(&path)
        .map_err(|e| format!("no running instance with prefix {prefix:?} ({}: {e})", path.display()))?;
    let r: StatusReport = serde_json::from_str(&text)?;
    println!(
        "instance {} (supervisor pid {}), up {:.1} s, {} detection sets",
        r.prefix, r.supervisor_pid, r.uptime_s, r.detection_sets
    );
    if r.stalls.0 > 0 {
        println!("the supervisor woke late {} times (machine stalls), the longest {:.0} ms late", r.stalls.0, r.stalls.1);
    }
    println!(
        "merge gate: {} merged; rejected {} too old, {} from the future, {} clock not synchronised, {} unknown vehicle, {} sender lost, {} pose uncertain",
        r.gate.merged,
        r.gate.too_old,
        r.gate.from_the_future,
        r.gate.clock_not_synchronised,
        r.gate.unknown_vehicle,
        r.gate.pose_lost,
        r.gate.pose_uncertain
    );
    if r.through_map > 0 {
        println!("verifier: {} merged foreign scans not fused, their returns past mapped walls", r.through_map);
    }
    if let Some(t) = &r.tracking {
        println!(
            "tracks: {} reported ({} known from peers); warning: {}{}; {} scans at warning, {} protective so far",
            t.tracks,
            t.known_from_peers,
            t.level,
            if t.track == 0 {
                String::new()
            } else {
                format!(
                    " (track {}, {}, closest {:.2} m in {:.1} s)",
                    t.track,
                    t.time_to_collision_s
                        .map_or("no collision within the horizon".to_string(), |s| format!("touching in {s:.2} s")),
                    t.closest_approach.0,
                    t.closest_approach.1
                )
            },
            t.scans_warning,
            t.scans_protective
        );
    }
    if let Some(c) = &r.clock {
        println!(
            "fleet clock: {}, offset {:+.3} ms, drift {:+.3} ppm, error bound {}{}",
            c.status,
            c.offset_ms,
            c.drift_ppm,
            c.error_bound_ms.map_or("none".to_string(), |b| format!("{b:.3} ms")),
            match (c.master_vehicle, c.master_share_ms) {
                (Some(v), Some(m)) => format!(" ({m:.3} ms of it vehicle {v}'s as the master)"),
                _ => String::new(),
            }
        );
    }
    println!(
        "{:<14} {:>7} {:<10} {:>8} {:>8} {:>8} {:>8} {:>8} {:>9} {:>9} {:>8} {:>8}",
        "stage", "pid", "state", "restarts", "in/s", "out/s", "dropped", "rejected", "p50 µs", "p99 µs", "allocs", "rss MiB"
    );
    for s in &r.stages {
        println!(
            "{:<14} {:>7} {:<10} {:>8} {:>8.1} {:>8.1} {:>8} {:>8} {:>9.1} {:>9.1} {:>8} {:>8.1}",
            s.name,
            s.pid,
            s.state,
            s.restarts,
            s.in_per_s,
            s.out_per_s,
            s.dropped,
            s.rejected,
            s.p50_us,
            s.p99_us,
            s.allocations,
            s.max_rss_mib
        );
    }
    if let Some(d) = &r.link_drops {
        println!(
            "link drops: {} truncated, {} oversized, {} garbage, {} wrong version, {} wrong fleet, {} bad tag, {} id mismatch, {} unknown peer, {} inbox full",
            d.truncated, d.oversized, d.garbage, d.wrong_version, d.wrong_fleet, d.bad_tag, d.id_mismatch, d.unknown_peer, d.inbox_full
        );
    }
    if !r.ros2.is_empty() {
        println!("{:<40} {:<4} {:>9} {:>8}  rejected", "ROS 2 topic", "dir", "messages", "dropped");
        for t in &r.ros2 {
            let why: Vec<String> = swarm_ros2::Rejection::ALL
                .iter()
                .filter(|&&w| t.rejected[w as usize] > 0)
                .map(|&w| format!("{} {}", t.rejected[w as usize], w.name()))
                .collect();
            let dir = if t.incoming == 1 { "in" } else { "out" };
            println!("{:<40} {:<4} {:>9} {:>8}  {}", t.topic(), dir, t.messages, t.dropped, why.join(", "));
        }
    }
    if !r.peers.is_empty() {
        println!(
            "{:<5} {:<7} {:>7} {:>7} {:>17} {:>19} {:>6} {:>15} {:>8} {:>9}",
            "peer",
            "state",
            "recv/s",
            "merged",
            "gate old/fut/uns",
            "link rep/sta/rng/bad",
            "lost",
            "age p50/p99 ms",
            "kB/s",
            "seen s ago"
        );
        for p in &r.peers {
            let [old, fut, uns] = p.gate_rejected;
            let [rep, sta, rng, bad] = p.link_rejected;
            println!(
                "v{:<4} {:<7} {:>7.1} {:>7} {:>17} {:>19} {:>6} {:>15} {:>8.1} {:>9}",
                p.vehicle,
                p.state,
                p.received_per_s,
                p.merged,
                format!("{old}/{fut}/{uns}"),
                format!("{rep}/{sta}/{rng}/{bad}"),
                p.lost,
                format!("{:.2}/{:.2}", p.age_ms[0], p.age_ms[1]),
                p.bytes_per_s / 1e3,
                p.last_seen_s.map_or("never".to_string(), |s| format!("{s:.1}"))
            );
        }
    }
    Ok(())
}
