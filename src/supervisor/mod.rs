//! `swarm run`: the supervisor. Launches every stage as a child process in its own process
//! group, applies its scheduling policy once its first heartbeat arrives, watches heartbeats
//! (iceoryx2 status topics), restarts dead or hung stages with
//! exponential backoff inside a restart budget after removing their stale iceoryx2 resources,
//! applies per-stage scheduling, prints detections, writes a status file for `swarm status`, and
//! on SIGINT/SIGTERM or `--duration` stops every child and cleans the instance's resources.
//!
//! The merge gate's tolerance is the supervisor's rule: it configures the detect stage with it
//! and reports the gate's counts in `swarm status`.

pub mod config;

use std::collections::VecDeque;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use config::{Policy, Scheduling, VehicleConfig};
use serde::Serialize;
use swarm_runtime::iceoryx2_bb_posix::signal::SignalHandler;
use swarm_runtime::{remove_dead_nodes, topics, Runtime, Subscriber, PREFIX_ENV, STAGE_CONFIG_ENV};
use swarm_schemas::{DetectionSet, StageStatus};

/// How a child is started.
#[derive(Debug, Clone)]
pub struct ChildSpec {
    /// Stage name.
    pub name: String,
    /// Executable.
    pub program: PathBuf,
    /// Arguments.
    pub args: Vec<String>,
    /// Stage configuration (TOML), handed over in `SWARM_STAGE_CONFIG`.
    pub config: String,
    /// Scheduling.
    pub scheduling: Scheduling,
}

/// State of a supervised stage, as `swarm status` shows it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ChildState {
    /// Started, no heartbeat yet.
    Starting,
    /// Heartbeats arrive.
    Running,
    /// Exited or killed; restart pending.
    Restarting,
    /// Restart budget exhausted.
    Failed,
}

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
    /// Merge-gate counts (from the detect stage).
    pub gate: swarm_detect::gate::GateCounts,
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
struct PeerTable {
    link: Option<swarm_schemas::LinkStatus>,
    gate: Option<swarm_schemas::GateStatus>,
    previous: Vec<(u32, Instant, u64, u64)>,
    rates: Vec<(u32, f64, f64)>,
}

impl PeerTable {
    fn rows(&mut self, now_fleet_ns: i64) -> Vec<PeerReport> {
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
}

fn clock_report(clock: &mut swarm_runtime::FleetClock) -> Option<ClockReport> {
    let state = clock.state()?;
    let now = clock.now();
    Some(ClockReport {
        status: format!("{:?}", now.status.unwrap_or(swarm_schemas::ClockStatus::Unsynchronised)).to_lowercase(),
        offset_ms: state.offset_ns as f64 / 1e6,
        drift_ppm: state.drift_ppb / 1e3,
        error_bound_ms: now.stamp.is_synchronised().then(|| now.stamp.error_bound_ns as f64 / 1e6),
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

/// Builds the child list of a configuration. `exe` is the `swarm` binary (stages run as
/// `swarm stage KIND NAME`).
pub fn children(cfg: &VehicleConfig, exe: &Path) -> Result<Vec<ChildSpec>, String> {
    let start_unix_ns = swarm_schemas::host_now_ns();
    let sched = |name: &str| cfg.scheduling.get(name).cloned().unwrap_or_default();
    let builtin = |kind: &str, name: &str, config: String| ChildSpec {
        name: name.to_string(),
        program: exe.to_path_buf(),
        args: vec!["stage".into(), kind.into(), name.into()],
        config,
        scheduling: sched(name),
    };
    let mut out = Vec::new();
    if let Some(clock) = cfg.clock_process_config()? {
        out.push(builtin("clock", "clock", to_toml(&clock)?));
    }
    for s in &cfg.scanners {
        let process = s.process_config(start_unix_ns)?;
        out.push(builtin("scanner", &s.name, to_toml(&process)?));
    }
    for p in &cfg.plugins {
        let mut t = p.config.clone();
        t.insert("vehicle".into(), (p.vehicle as i64).into());
        t.insert("sensor".into(), (p.sensor as i64).into());
        // Simulated plug-ins share the run's time base with the built-in simulated scanners.
        t.insert("start_unix_ns".into(), start_unix_ns.into());
        let mut args = vec![p.name.clone()];
        args.extend(p.args.iter().cloned());
        out.push(ChildSpec {
            name: p.name.clone(),
            program: p.command.clone(),
            args,
            config: to_toml(&t)?,
            scheduling: sched(&p.name),
        });
    }
    if let Some(link) = &cfg.link {
        out.push(builtin("link", "link", to_toml(&cfg.link_process_config(link))?));
    }
    out.push(builtin("transform", "transform", to_toml(&cfg.transform_process_config())?));
    out.push(builtin("segment", "segment", to_toml(&cfg.segment)?));
    out.push(builtin("classify", "classify", to_toml(&cfg.classify)?));
    let detect = detect_config(cfg)?;
    out.push(builtin("detect", "detect", to_toml(&detect)?));
    Ok(out)
}

/// A stage's configuration as the TOML text it reads from `SWARM_STAGE_CONFIG`: every stage's
/// configuration is one serde type that the supervisor writes and the stage reads back.
fn to_toml<T: serde::Serialize>(config: &T) -> Result<String, String> {
    toml::to_string(config).map_err(|e| e.to_string())
}

/// The detect stage's configuration, as the stage will read it.
pub fn detect_config(cfg: &VehicleConfig) -> Result<swarm_detect::process::DetectProcessConfig, String> {
    let ego = cfg.vehicle.id;
    let window_ms = cfg.runtime.merge_window_ms();
    Ok(swarm_detect::process::DetectProcessConfig {
        ego_vehicle: ego,
        ego_sensor: cfg.vehicle.primary_sensor,
        streams: cfg
            .all_streams()
            .filter(|&s| s != (ego, cfg.vehicle.primary_sensor))
            .map(|(vehicle, sensor)| swarm_detect::process::Stream { vehicle, sensor })
            .collect(),
        merge_tolerance_ms: window_ms,
        // Wait for a late peer at most as long as a frame it sends could still be admitted, plus
        // its way here; never less than the seed rule's 12 ms.
        hold_ms: (window_ms + 2.0).max(12.0),
        silent_after_ms: swarm_detect::process::DEFAULT_SILENT_AFTER_MS,
        verify: cfg.verify,
        static_map: crate::map_segments(&cfg.map.segments()?),
    })
}

fn spawn(spec: &ChildSpec, prefix: &str) -> std::io::Result<Child> {
    let mut command = Command::new(&spec.program);
    command.args(&spec.args).env(PREFIX_ENV, prefix).env(STAGE_CONFIG_ENV, &spec.config).process_group(0); // terminal signals reach the supervisor only; it stops the children
                                                                                                           // A stage must not outlive a killed supervisor (nobody would stop or restart it); the next
                                                                                                           // `swarm run` removes what the dead instance left.
                                                                                                           // SAFETY: prctl is async-signal-safe; nothing else runs between fork and exec.
    unsafe {
        command.pre_exec(|| {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
            Ok(())
        });
    }
    let child = command.spawn()?;
    Ok(child)
}

/// Applies a scheduling policy, priority and CPU set to process `pid` (0: this process).
pub fn apply_scheduling(name: &str, pid: u32, s: &Scheduling) {
    if s.policy != Policy::Other {
        let policy = if s.policy == Policy::Fifo { libc::SCHED_FIFO } else { libc::SCHED_RR };
        let param = libc::sched_param { sched_priority: s.priority };
        // SAFETY: plain syscall on a child pid with a valid parameter struct.
        if unsafe { libc::sched_setscheduler(pid as i32, policy, &param) } != 0 {
            tracing::warn!(
                "{name}: cannot set {:?} priority {}: {} (needs root or CAP_SYS_NICE)",
                s.policy,
                s.priority,
                std::io::Error::last_os_error()
            );
        }
    }
    if !s.cpus.is_empty() {
        // SAFETY: cpu_set_t is plain data; CPU_SET indexes within it.
        unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            for &c in &s.cpus {
                libc::CPU_SET(c, &mut set);
            }
            if libc::sched_setaffinity(pid as i32, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
                tracing::warn!("{name}: cannot set CPU affinity {:?}: {}", s.cpus, std::io::Error::last_os_error());
            }
        }
    }
}

fn signal(child: &Child, sig: i32) {
    // SAFETY: kill(2) on our own child's pid.
    unsafe {
        libc::kill(child.id() as i32, sig);
    }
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
}

/// Asks the kernel (PM QoS, `/dev/cpu_dma_latency`) to keep every CPU's idle exit latency within
/// `us`; the request lasts while the returned file is open. A failure is logged, not fatal.
fn request_cpu_dma_latency(us: i32) -> Option<std::fs::File> {
    use std::io::Write;
    let result = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/cpu_dma_latency")
        .and_then(|mut f| f.write_all(&us.to_ne_bytes()).map(|()| f));
    match result {
        Ok(f) => {
            tracing::info!("holding a PM QoS request: CPU idle exit latency ≤ {us} µs");
            Some(f)
        }
        Err(e) => {
            tracing::warn!("cannot request a CPU idle latency of {us} µs (/dev/cpu_dma_latency: {e}; needs root)");
            None
        }
    }
}

/// Runs the vehicle until a signal, `duration`, or an exhausted restart budget.
pub fn run(cfg: &VehicleConfig, options: &RunOptions) -> Result<(), Box<dyn std::error::Error>> {
    let prefix = options.prefix.clone().unwrap_or_else(|| cfg.runtime.prefix.clone());
    let exe = std::env::current_exe()?;
    let specs = children(cfg, &exe)?;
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
    let status_file = status_path(&prefix);
    if let Some(parent) = status_dir().parent() {
        std::fs::create_dir_all(parent)?;
    }
    ensure_private_dir(&status_dir())?;
    let mut next_status_write = started;
    let mut detection_sets = 0u64;
    let mut failure: Option<String> = None;
    let end = options.duration.map(|d| started + d);

    'run: loop {
        let now = Instant::now();
        // Launch what is due.
        for s in stages.iter_mut() {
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
        for s in &stages {
            if let Some(t) = s.restart_at {
                next = next.min(t);
            }
            if s.child.is_some() {
                next = next.min(s.last_beat.map_or(s.started + startup_grace, |b| b + heartbeat_timeout));
            }
        }
        if let Some(e) = end {
            next = next.min(e);
        }
        let timeout = next.saturating_duration_since(Instant::now()).max(Duration::from_millis(1));
        waits.clear();
        waits.extend(status_subs.iter().map(|s| s.doorbell()).chain([detections.doorbell()]).zip(seen.iter().copied()));
        swarm_runtime::doorbell::wait_any(&waits, Some(Instant::now() + timeout))?;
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
        let now = Instant::now();
        if last_one || end.is_some_and(|e| now >= e) {
            break;
        }
        // Dead or hung children.
        for s in stages.iter_mut() {
            let Some(child) = s.child.as_mut() else { continue };
            let exited = matches!(child.try_wait(), Ok(Some(_)) | Err(_));
            let silent_since = s.last_beat.unwrap_or(s.started);
            let limit = if s.last_beat.is_some() { heartbeat_timeout } else { startup_grace };
            let hung = !exited && now.duration_since(silent_since) > limit;
            if hung {
                tracing::warn!("{} missed its heartbeat for {:?}: killing it", s.spec.name, now.duration_since(silent_since));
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
            while let Ok(Some(l)) = link_status.receive() {
                peer_table.link = Some(*l);
            }
            while let Ok(Some(g)) = gate_status.receive() {
                peer_table.gate = Some(*g);
            }
            report.peers = peer_table.rows(fleet_clock.now().stamp.ns);
            report.link_drops = peer_table.link.map(|l| l.drops);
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

/// SIGTERM to every child, then SIGKILL to those still running after 3 s.
fn shutdown(stages: &mut [Supervised]) {
    for s in stages.iter() {
        if let Some(c) = &s.child {
            signal(c, libc::SIGTERM);
        }
    }
    let deadline = Instant::now() + Duration::from_secs(3);
    for s in stages.iter_mut() {
        if let Some(mut c) = s.child.take() {
            loop {
                match c.try_wait() {
                    Ok(Some(_)) | Err(_) => break,
                    Ok(None) if Instant::now() >= deadline => {
                        tracing::warn!("{} ignored SIGTERM: killing it", s.spec.name);
                        signal(&c, libc::SIGKILL);
                        let _ = c.wait();
                        break;
                    }
                    // Shutdown only: a short wait for the child to exit is fine here.
                    Ok(None) => std::thread::sleep(Duration::from_millis(10)),
                }
            }
        }
    }
}

fn report(prefix: &str, started: Instant, detection_sets: u64, stages: &mut [Supervised]) -> StatusReport {
    let now = Instant::now();
    let mut gate = swarm_detect::gate::GateCounts::default();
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
        gate,
        clock: None,
        stages: reports,
        peers: Vec::new(),
        link_drops: None,
    }
}

fn print_detections(d: &DetectionSet, started: Instant) {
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
    println!(
        "merge gate: {} merged; rejected {} too old, {} from the future, {} clock not synchronised, {} unknown vehicle",
        r.gate.merged, r.gate.too_old, r.gate.from_the_future, r.gate.clock_not_synchronised, r.gate.unknown_vehicle
    );
    if let Some(c) = &r.clock {
        println!(
            "fleet clock: {}, offset {:+.3} ms, drift {:+.3} ppm, error bound {}",
            c.status,
            c.offset_ms,
            c.drift_ppm,
            c.error_bound_ms.map_or("none".to_string(), |b| format!("{b:.3} ms"))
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

#[cfg(test)]
mod tests {
    use super::ensure_private_dir;
    use std::os::unix::fs::PermissionsExt;

    /// What the supervisor writes, each stage reads with its own type (a renamed key fails here,
    /// not at run time).
    #[test]
    fn every_stage_reads_the_configuration_the_supervisor_writes() {
        let fleet_vehicle = crate::supervisor::config::DEFAULT_VEHICLE_TOML.to_string()
            + "\n[link]\nfleet = \"hall\"\nlisten = [\"udp/127.0.0.1:7447\"]\nkey_file = \"/nonexistent\"\npeers = [{ vehicle = 5, sensors = [0] }]\n";
        for text in [crate::supervisor::config::DEFAULT_VEHICLE_TOML.to_string(), fleet_vehicle] {
            let cfg = match crate::supervisor::config::VehicleConfig::from_toml(&text) {
                Ok(c) => c,
                Err(e) => panic!("{e}"),
            };
            for child in super::children(&cfg, std::path::Path::new("swarm")).unwrap() {
                let c = &child.config;
                let parsed = match child.args.get(1).map(String::as_str) {
                    Some("clock") => toml::from_str::<swarm_clock::process::ClockProcessConfig>(c).map(drop),
                    Some("scanner") => toml::from_str::<swarm_scanner::process::ScannerProcessConfig>(c).map(drop),
                    Some("transform") => toml::from_str::<swarm_transform::process::TransformProcessConfig>(c).map(drop),
                    Some("segment") => toml::from_str::<swarm_segment::SegmentConfig>(c).map(drop),
                    Some("classify") => toml::from_str::<swarm_classify::ClassifyConfig>(c).map(drop),
                    Some("detect") => toml::from_str::<swarm_detect::process::DetectProcessConfig>(c).map(drop),
                    Some("link") => toml::from_str::<swarm_link::config::LinkProcessConfig>(c).map(drop),
                    other => panic!("unknown stage kind {other:?}"),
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
