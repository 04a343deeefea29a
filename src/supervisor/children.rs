//! The children: what the supervisor starts (one `ChildSpec` per stage, each with its typed
//! configuration), how it spawns them (own process group, death signal) and how it stops them.

use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use serde::Serialize;
use swarm_runtime::{PREFIX_ENV, STAGE_CONFIG_ENV};

use super::config::{Scheduling, VehicleConfig};
use super::Supervised;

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
    /// A scanner or plug-in: started once the rest of the pipeline listens (see [`children`]).
    pub source: bool,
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

/// The built-in stages: what `swarm stage KIND NAME` runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum StageKind {
    /// Fleet time (NTP client or server).
    Clock,
    /// A scanner source (S300, file, simulator).
    Scanner,
    /// Odometry and map matching: the vehicle's pose.
    Localise,
    /// The vehicle-to-vehicle link (Zenoh).
    Link,
    /// The ROS 2 bridge (DDS).
    Ros2,
    /// Scans into the vehicle frame.
    Transform,
    /// Breakpoints and lines.
    Segment,
    /// Vehicle candidates.
    Classify,
    /// Merge gate, verification, tracking, warning.
    Detect,
}

/// A stage process's result.
pub type StageResult = Result<(), Box<dyn std::error::Error + Send + Sync>>;

impl StageKind {
    /// Its name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Clock => "clock",
            Self::Scanner => "scanner",
            Self::Localise => "localise",
            Self::Link => "link",
            Self::Ros2 => "ros2",
            Self::Transform => "transform",
            Self::Segment => "segment",
            Self::Classify => "classify",
            Self::Detect => "detect",
        }
    }

    /// The stage's process body, reading `config` (the TOML the supervisor wrote).
    pub fn run(self, name: &str, config: &str) -> StageResult {
        match self {
            Self::Clock => swarm_stages::clock::run(name, config),
            Self::Scanner => swarm_stages::scanner::run(name, config),
            Self::Localise => swarm_stages::localise::run(name, config),
            Self::Link => swarm_stages::link::run(name, config),
            Self::Ros2 => swarm_stages::ros2::run(name, config),
            Self::Transform => swarm_stages::transform::run(name, config),
            Self::Segment => swarm_stages::segment::run(name, config),
            Self::Classify => swarm_stages::classify::run(name, config),
            Self::Detect => swarm_stages::detect::run(name, config),
        }
    }
}

/// Builds the child list of a configuration. `exe` is the `swarm` binary (stages run as
/// `swarm stage KIND NAME`). The run's time base (`start_unix_ns` of simulated and replayed
/// sources) is now: the supervisor builds the list again for the sources when it starts them.
pub fn children(cfg: &VehicleConfig, exe: &Path) -> Result<Vec<ChildSpec>, String> {
    children_at(cfg, exe, swarm_schemas::host_now_ns())
}

/// [`children`] with the run's time base `start_unix_ns` given.
pub fn children_at(cfg: &VehicleConfig, exe: &Path, start_unix_ns: i64) -> Result<Vec<ChildSpec>, String> {
    let sched = |name: &str| cfg.scheduling_of(name);
    let builtin = |kind: StageKind, name: &str, config: String| ChildSpec {
        name: name.to_string(),
        program: exe.to_path_buf(),
        args: vec!["stage".into(), kind.name().into(), name.into()],
        config,
        scheduling: sched(name),
        source: kind == StageKind::Scanner,
    };
    let mut out = Vec::new();
    if let Some(clock) = cfg.clock_process_config()? {
        out.push(builtin(StageKind::Clock, "clock", to_toml(&clock)?));
    }
    for s in &cfg.scanners {
        let process = s.process_config_for(start_unix_ns, cfg.localise.is_some(), cfg.clock.is_some())?;
        out.push(builtin(StageKind::Scanner, &s.name, to_toml(&process)?));
    }
    if let Some(localise) = cfg.localise_process_config(start_unix_ns)? {
        out.push(builtin(StageKind::Localise, "localise", to_toml(&localise)?));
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
            source: true,
        });
    }
    if let Some(link) = &cfg.link {
        out.push(builtin(StageKind::Link, "link", to_toml(&cfg.link_process_config(link))?));
    }
    if let Some(ros2) = cfg.ros2_process_config() {
        // A source when it takes ROS scans: started with the other sources, into a listening pipeline.
        let mut spec = builtin(StageKind::Ros2, "ros2", to_toml(&ros2)?);
        spec.source = !ros2.ros2.scans.is_empty();
        out.push(spec);
    }
    out.push(builtin(StageKind::Transform, "transform", to_toml(&cfg.transform_process_config()?)?));
    out.push(builtin(StageKind::Segment, "segment", to_toml(&cfg.segment)?));
    out.push(builtin(StageKind::Classify, "classify", to_toml(&cfg.classify)?));
    let detect = detect_config(cfg)?;
    out.push(builtin(StageKind::Detect, "detect", to_toml(&detect)?));
    Ok(out)
}

/// A stage's configuration as the TOML text it reads from `SWARM_STAGE_CONFIG`: every stage's
/// configuration is one serde type that the supervisor writes and the stage reads back.
pub(super) fn to_toml<T: serde::Serialize>(config: &T) -> Result<String, String> {
    toml::to_string(config).map_err(|e| e.to_string())
}

/// The detect stage's configuration, as the stage will read it.
pub fn detect_config(cfg: &VehicleConfig) -> Result<swarm_stages::detect::DetectProcessConfig, String> {
    let ego = cfg.vehicle.id;
    let window_ms = cfg.runtime.merge_window_ms();
    Ok(swarm_stages::detect::DetectProcessConfig {
        ego_vehicle: ego,
        ego_sensor: cfg.vehicle.primary_sensor,
        streams: cfg
            .all_streams()
            .filter(|&s| s != (ego, cfg.vehicle.primary_sensor))
            .map(|(vehicle, sensor)| swarm_stages::detect::Stream { vehicle, sensor })
            .collect(),
        merge_tolerance_ms: window_ms,
        max_pose_sigma_m: cfg.runtime.max_pose_sigma_m,
        // Wait for a late peer at most as long as a frame it sends could still be admitted, plus
        // its way here; never less than the seed rule's 12 ms.
        hold_ms: (window_ms + 2.0).max(12.0),
        silent_after_ms: swarm_stages::detect::DEFAULT_SILENT_AFTER_MS,
        verify: cfg.verify,
        static_map: crate::map_segments(&cfg.map.segments()?),
        // Absolute: a stage may not start in the directory `swarm run` was started in.
        static_map_file: cfg.map.absolute_file()?,
        track: cfg.track,
        warning: cfg.warning_config(),
    })
}

pub(super) fn spawn(spec: &ChildSpec, prefix: &str) -> std::io::Result<Child> {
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

pub(super) fn signal(child: &Child, sig: i32) {
    // SAFETY: kill(2) on our own child's pid.
    unsafe {
        libc::kill(child.id() as i32, sig);
    }
}

/// SIGTERM to every child, then SIGKILL to those still running after 3 s.
pub(super) fn shutdown(stages: &mut [Supervised]) {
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
