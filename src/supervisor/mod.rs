//! `swarm run`: the supervisor. Launches every stage as a child process in its own process
//! group (the sources last, once the rest of the pipeline listens), applies its scheduling
//! policy once its first heartbeat arrives, watches heartbeats (iceoryx2 status topics), restarts
//! dead or hung stages with exponential backoff inside a restart budget after removing their
//! stale iceoryx2 resources,
//! applies per-stage scheduling, prints detections, writes a status file for `swarm status`, and
//! on SIGINT/SIGTERM or `--duration` stops every child and cleans the instance's resources.
//!
//! The merge gate's tolerance is the supervisor's rule: it configures the detect stage with it
//! and reports the gate's counts in `swarm status`.

mod children;
pub mod config;
mod scheduling;
mod stall;
mod status;

pub use children::{children, children_at, detect_config, ChildSpec, ChildState, StageKind, StageResult};
use children::{shutdown, signal, spawn};
pub use scheduling::apply_scheduling;
use scheduling::request_cpu_dma_latency;
use status::{clock_report, print_detections, report, PeerTable};
pub use status::{
    ensure_private_dir, print_status, status_dir, status_path, ClockReport, PeerReport, StageReport, StatusReport, TrackingStatus,
};

use std::collections::VecDeque;
use std::process::Child;
use std::time::{Duration, Instant};

use config::VehicleConfig;
use swarm_runtime::iceoryx2_bb_posix::signal::SignalHandler;
use swarm_runtime::{remove_dead_nodes, topics, Runtime, Subscriber};
use swarm_schemas::{DetectionSet, StageStatus};

struct Supervised {
    spec: ChildSpec,
    child: Option<Child>,
    state: ChildState,
    started: Instant,
    last_beat: Option<Instant>,
    status: Option<StageStatus>,
    restarts: u32,
    recent: VecDeque<Instant>,
    /// Deaths in a row that came within the longest backoff of the start.
    quick_deaths: u32,
    restart_at: Option<Instant>,
    rates: (Instant, u64, u64, f64, f64),
}

/// Options of a run.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// End by itself after this long.
    pub duration: Option<Duration>,
    /// Overrides the configuration's prefix.
    pub prefix: Option<String>,
    /// End once the detection set of the ego scan with this sequence number (or a later one)
    /// has come (a replay's last ego scan).
    pub until_sequence: Option<u64>,
    /// Time 0 of the simulated hall (Unix ns) instead of the sources' start (`swarm run --sim-epoch-ns`).
    pub sim_epoch_ns: Option<i64>,
}

/// Runs the vehicle until a signal, `duration`, or an exhausted restart budget.
pub fn run(cfg: &VehicleConfig, options: &RunOptions) -> Result<(), Box<dyn std::error::Error>> {
    let prefix = options.prefix.clone().unwrap_or_else(|| cfg.runtime.prefix.clone());
    let exe = std::env::current_exe()?;
    let epoch = || options.sim_epoch_ns.unwrap_or_else(swarm_schemas::host_now_ns);
    let specs = children_at(cfg, &exe, epoch())?;
    let removed = remove_dead_nodes(&prefix)?;
    if removed > 0 {
        tracing::info!("removed the resources of {removed} dead nodes of an earlier run");
    }
    // Held open for the whole run: the kernel drops the request when the file is closed.
    let _pm_qos = cfg.runtime.cpu_dma_latency_us.and_then(request_cpu_dma_latency);
    let runtime = Runtime::new(&prefix, "supervisor")?;
    let status_subs: Vec<Subscriber<StageStatus>> =
        specs.iter().map(|s| runtime.subscriber::<StageStatus>(&topics::status(&s.name))).collect::<Result<_, _>>()?;
    let detections = runtime.subscriber::<DetectionSet>(topics::DETECTIONS)?;
    let link_status = runtime.subscriber::<swarm_schemas::LinkStatus>(topics::LINK_STATUS)?;
    let gate_status = runtime.subscriber::<swarm_schemas::GateStatus>(topics::GATE)?;
    let ros2_status = runtime.subscriber::<swarm_schemas::Ros2Status>(topics::ROS2_STATUS)?;
    let mut ros2_rows: Vec<swarm_schemas::Ros2TopicCounts> = Vec::new();
    let tracks_in = runtime.subscriber::<swarm_schemas::TrackSet>(topics::TRACKS)?;
    let warnings_in = runtime.subscriber::<swarm_schemas::CollisionWarning>(topics::WARNING)?;
    let mut tracking: Option<status::TrackingStatus> = None;
    let mut peer_table = PeerTable::default();
    let mut fleet_clock = swarm_runtime::FleetClock::new(&runtime, swarm_schemas::FleetStamp::UNSYNCHRONISED)?;
    let started = Instant::now();
    let mut stages: Vec<Supervised> = specs
        .into_iter()
        .map(|spec| Supervised {
            spec,
            child: None,
            state: ChildState::Starting,
            started,
            last_beat: None,
            status: None,
            restarts: 0,
            recent: VecDeque::new(),
            quick_deaths: 0,
            restart_at: Some(started),
            rates: (started, 0, 0, 0.0, 0.0),
        })
        .collect();

    // Rings seen per input: status topics, then detections (read before draining, so a message
    // after the drain wakes the next wait).
    let mut seen: Vec<u32> = vec![0; status_subs.len() + 1];
    let mut waits: Vec<(&swarm_runtime::Doorbell, u32)> = Vec::with_capacity(seen.len());
    let heartbeat_timeout = Duration::from_millis(cfg.runtime.heartbeat_timeout_ms);
    let startup_grace = heartbeat_timeout * 5;
    let mut silence = stall::SilenceClock::new(heartbeat_timeout, swarm_runtime::HEARTBEAT);
    let status_file = status_path(&prefix);
    if let Some(parent) = status_dir().parent() {
        std::fs::create_dir_all(parent)?;
    }
    ensure_private_dir(&status_dir())?;
    let mut next_status_write = started;
    let mut detection_sets = 0u64;
    let mut failure: Option<String> = None;
    let end = options.duration.map(|d| started + d);

    // Sources (scanners, plug-ins) start once every other stage has beaten or died, so no scan
    // goes out into a pipeline that is not listening yet (a replay would lose its first scans);
    // a stage that never beats holds them back at most `startup_grace`.
    let mut sources_started = false;

    'run: loop {
        let now = Instant::now();
        if !sources_started
            && (now >= started + startup_grace
                || stages.iter().filter(|s| !s.spec.source).all(|s| s.state != ChildState::Starting))
        {
            sources_started = true;
            // The run's time base is when its sources start.
            match children_at(cfg, &exe, epoch()) {
                Ok(fresh) => {
                    for (s, f) in stages.iter_mut().zip(fresh) {
                        if s.spec.source {
                            s.spec = f;
                        }
                    }
                }
                Err(e) => {
                    failure = Some(e);
                    break 'run;
                }
            }
        }
        // Launch what is due.
        for s in stages.iter_mut() {
            if s.spec.source && !sources_started {
                continue;
            }
            if s.restart_at.is_some_and(|t| t <= now) && s.state != ChildState::Failed {
                if s.child.is_some() {
                    continue;
                }
                let _ = remove_dead_nodes(&prefix); // the dead stage's stale shared memory
                match spawn(&s.spec, &prefix) {
                    Ok(child) => {
                        tracing::info!("started {} (pid {})", s.spec.name, child.id());
                        s.child = Some(child);
                        s.state = ChildState::Starting;
                        s.started = now;
                        s.last_beat = None;
                        s.restart_at = None;
                    }
                    Err(e) => {
                        failure = Some(format!("cannot start {} ({}): {e}", s.spec.name, s.spec.program.display()));
                        break 'run;
                    }
                }
            }
        }
        // Next instant something has to be checked: a heartbeat deadline, a restart, the end.
        let mut next = now + Duration::from_millis(500);
        if !sources_started {
            next = next.min(started + startup_grace);
        }
        for s in &stages {
            if s.spec.source && !sources_started {
                continue;
            }
            if let Some(t) = s.restart_at {
                next = next.min(t);
            }
            if s.child.is_some() {
                let (since, limit) = s.last_beat.map_or((s.started, startup_grace), |b| (b, heartbeat_timeout));
                next = next.min(silence.hung_at(since, limit));
            }
        }
        if let Some(e) = end {
            next = next.min(e);
        }
        let timeout = next.saturating_duration_since(Instant::now()).max(Duration::from_millis(1));
        waits.clear();
        waits.extend(status_subs.iter().map(|s| s.doorbell()).chain([detections.doorbell()]).zip(seen.iter().copied()));
        let deadline = Instant::now() + timeout;
        swarm_runtime::doorbell::wait_any(&waits, Some(deadline))?;
        if let Some(late) = silence.woke(deadline, Instant::now()) {
            // A few ms late is common under load (counted in the status file); a freeze is news.
            if late > Duration::from_millis(100) {
                tracing::warn!("the supervisor woke {late:?} late (the machine stalled): stage silence counts anew");
            } else {
                tracing::debug!("the supervisor woke {late:?} late: stage silence counts anew");
            }
        }
        if SignalHandler::termination_requested() {
            break;
        }
        for (i, sub) in status_subs.iter().enumerate() {
            seen[i] = sub.doorbell().rings();
            while let Ok(Some(st)) = sub.receive() {
                let s = &mut stages[i];
                // Only the current child's heartbeat counts (not a killed one's last).
                if s.child.as_ref().is_some_and(|c| c.id() == st.pid) {
                    s.last_beat = Some(Instant::now());
                    s.status = Some(*st);
                    if s.state == ChildState::Starting {
                        s.state = ChildState::Running;
                        // Real-time policy only once the stage is up: iceoryx2's set-up may spin
                        // on locks another starting stage holds, which a higher FIFO priority on
                        // the same CPU would starve.
                        apply_scheduling(&s.spec.name, st.pid, &s.spec.scheduling);
                    }
                }
            }
        }
        seen[status_subs.len()] = detections.doorbell().rings();
        let mut last_one = false;
        while let Ok(Some(d)) = detections.receive() {
            detection_sets += 1;
            if cfg.runtime.print_every > 0 && detection_sets % cfg.runtime.print_every == 0 {
                print_detections(&d, started);
            }
            last_one |= options.until_sequence.is_some_and(|n| d.header.sequence >= n);
        }
        // Every warning (for the counts) as the detection sets come; they come with them.
        while let Ok(Some(w)) = warnings_in.receive() {
            tracking.get_or_insert_with(Default::default).warning(&w);
        }
        let now = Instant::now();
        if last_one || end.is_some_and(|e| now >= e) {
            break;
        }
        // Dead or hung children.
        for s in stages.iter_mut() {
            let Some(child) = s.child.as_mut() else { continue };
            let exited = matches!(child.try_wait(), Ok(Some(_)) | Err(_));
            let since = s.last_beat.unwrap_or(s.started);
            let silent = silence.silent_for(since, now);
            let limit = if s.last_beat.is_some() { heartbeat_timeout } else { startup_grace };
            let hung = !exited && silence.hung(since, limit, now);
            if hung {
                tracing::warn!("{} missed its heartbeat for {silent:?}: killing it", s.spec.name);
                signal(child, libc::SIGKILL);
                let _ = child.wait();
            } else if exited {
                let code = child.try_wait().ok().flatten();
                tracing::warn!("{} exited ({code:?})", s.spec.name);
            } else {
                continue;
            }
            s.child = None;
            s.recent.push_back(now);
            while s.recent.front().is_some_and(|t| now.duration_since(*t) > Duration::from_secs(cfg.restart.window_s)) {
                s.recent.pop_front();
            }
            if s.recent.len() as u32 > cfg.restart.max_restarts {
                s.state = ChildState::Failed;
                failure = Some(format!(
                    "{} exceeded its restart budget ({} in {} s)",
                    s.spec.name, cfg.restart.max_restarts, cfg.restart.window_s
                ));
                break 'run;
            }
            // The backoff doubles for a stage that keeps dying soon after its start (a crash
            // loop); one that had run longer than the longest backoff is restarted at once,
            // however often it was restarted before (all restarts count against the budget).
            let crash_loop = now.duration_since(s.started) < Duration::from_millis(cfg.restart.backoff_max_ms);
            s.quick_deaths = if crash_loop { s.quick_deaths + 1 } else { 0 };
            let exp = s.quick_deaths.saturating_sub(1).min(16);
            let backoff = Duration::from_millis((cfg.restart.backoff_initial_ms << exp).min(cfg.restart.backoff_max_ms));
            s.restarts += 1;
            s.state = ChildState::Restarting;
            s.restart_at = Some(now + backoff);
        }
        if now >= next_status_write {
            next_status_write = now + Duration::from_millis(500);
            let mut report = report(&prefix, started, detection_sets, &mut stages);
            report.clock = clock_report(&mut fleet_clock);
            report.stalls = (silence.stalls, silence.longest.as_secs_f64() * 1e3);
            while let Ok(Some(l)) = link_status.receive() {
                peer_table.link = Some(*l);
            }
            while let Ok(Some(g)) = gate_status.receive() {
                peer_table.gate = Some(*g);
            }
            report.peers = peer_table.rows(fleet_clock.now().stamp.ns);
            report.link_drops = peer_table.link.map(|l| l.drops);
            while let Ok(Some(t)) = tracks_in.receive() {
                tracking.get_or_insert_with(Default::default).tracks(&t);
            }
            report.tracking = tracking.clone();
            while let Ok(Some(r)) = ros2_status.receive() {
                ros2_rows = r.topics.as_slice().to_vec();
            }
            report.ros2 = ros2_rows.clone();
            let tmp = status_file.with_extension("tmp");
            // Never `?` inside the loop: an early return would skip stopping the children.
            if let Ok(bytes) = serde_json::to_vec_pretty(&report) {
                if std::fs::write(&tmp, bytes).is_ok() {
                    let _ = std::fs::rename(&tmp, &status_file);
                }
            }
        }
    }
    shutdown(&mut stages);
    drop(waits);
    drop(status_subs);
    drop(detections);
    drop(link_status);
    drop(gate_status);
    drop(ros2_status);
    drop((tracks_in, warnings_in));
    drop(fleet_clock);
    drop(runtime);
    if let Err(e) = swarm_runtime::cleanup_instance(&prefix) {
        tracing::warn!("cleanup of {prefix}: {e}");
    }
    let _ = std::fs::remove_file(&status_file);
    println!("stopped after {:.1} s, {detection_sets} detection sets", started.elapsed().as_secs_f64());
    match failure {
        Some(f) => Err(f.into()),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::ensure_private_dir;
    use std::os::unix::fs::PermissionsExt;

    /// What the supervisor writes, each stage reads with its own type (a renamed key fails here,
    /// not at run time).
    #[test]
    fn every_stage_reads_the_configuration_the_supervisor_writes() {
        let fleet_vehicle = crate::supervisor::config::DEFAULT_VEHICLE_TOML.to_string()
            + "\n[link]\nfleet = \"hall\"\nlisten = [\"udp/127.0.0.1:7447\"]\nkey_file = \"/nonexistent\"\npeers = [{ vehicle = 5, sensors = [0] }]\n"
            + "\n[ros2]\nscans = [{ topic = \"/scan\", sensor = 1 }]\nodometry = \"/odom\"\n";
        for text in [crate::supervisor::config::DEFAULT_VEHICLE_TOML.to_string(), fleet_vehicle] {
            let cfg = match crate::supervisor::config::VehicleConfig::from_toml(&text) {
                Ok(c) => c,
                Err(e) => panic!("{e}"),
            };
            for child in super::children(&cfg, std::path::Path::new("swarm")).unwrap() {
                let c = &child.config;
                let kind = <super::StageKind as clap::ValueEnum>::from_str(&child.args[1], false).expect("a built-in kind");
                let parsed = match kind {
                    super::StageKind::Clock => toml::from_str::<swarm_stages::clock::ClockProcessConfig>(c).map(drop),
                    super::StageKind::Scanner => toml::from_str::<swarm_stages::scanner::ScannerProcessConfig>(c).map(drop),
                    super::StageKind::Transform => toml::from_str::<swarm_stages::transform::TransformProcessConfig>(c).map(drop),
                    super::StageKind::Segment => toml::from_str::<swarm_segment::SegmentConfig>(c).map(drop),
                    super::StageKind::Classify => toml::from_str::<swarm_classify::ClassifyConfig>(c).map(drop),
                    super::StageKind::Detect => toml::from_str::<swarm_stages::detect::DetectProcessConfig>(c).map(drop),
                    super::StageKind::Link => toml::from_str::<swarm_link::config::LinkProcessConfig>(c).map(drop),
                    super::StageKind::Ros2 => toml::from_str::<swarm_stages::ros2::Ros2ProcessConfig>(c).map(drop),
                    super::StageKind::Localise => toml::from_str::<swarm_stages::localise::LocaliseProcessConfig>(c).map(drop),
                };
                parsed.unwrap_or_else(|e| panic!("{}: {e}\n{c}", child.name));
            }
        }
    }

    #[test]
    fn the_status_directory_is_private_and_never_a_symlink() {
        let base = std::env::temp_dir().join(format!("swarm-status-dir-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&base);
        std::fs::create_dir_all(&base).unwrap();
        let dir = base.join("status");
        ensure_private_dir(&dir).unwrap();
        assert_eq!(std::fs::metadata(&dir).unwrap().permissions().mode() & 0o777, 0o700);
        ensure_private_dir(&dir).unwrap(); // already there: fine

        let open = base.join("open");
        std::fs::create_dir(&open).unwrap();
        std::fs::set_permissions(&open, std::fs::Permissions::from_mode(0o777)).unwrap();
        assert!(ensure_private_dir(&open).unwrap_err().to_string().contains("open to other users"));

        let link = base.join("link");
        std::os::unix::fs::symlink(&dir, &link).unwrap();
        assert!(ensure_private_dir(&link).unwrap_err().to_string().contains("symbolic link"));
        std::fs::remove_dir_all(&base).unwrap();
    }
}
