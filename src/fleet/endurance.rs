//! The hour of faults (`swarm fleet --random-faults SEED`): a seeded random fault every 20–60 s,
//! and what the fleet lost meanwhile, watched from inside every vehicle's own instance (its ego
//! scans and detection sets) and from its status file (gate rejections, processes).
//!
//! What counts as lost is what the issue asks to be zero:
//! - an ego scan without a detection set, outside the vehicle's own downtime: each vehicle is
//!   watched from the moment all its stages run until just before it is killed, and a scan
//!   counts when a later scan of the same incarnation has its set (newer ones were in flight);
//! - a foreign scan the gate refused as "clock unsynchronised" or "too old" while no fault was
//!   in progress: from a fault's start until it recovered (and [`STATUS_SLACK`] more, the status
//!   file's period) refusals are the fault's.

use std::collections::BTreeSet;
use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};
use swarm_schemas::FleetStamp;

use super::faults::{Fault, Tracked};
use crate::supervisor::StatusReport;

/// The gap between one fault's end and the next fault's start (s): the "every 20–60 s".
pub const GAP_S: std::ops::Range<f64> = 20.0..60.0;
/// Start-up before the first fault (s): the fleet elects its master and merges everyone.
pub const WARMUP_S: f64 = 20.0;
/// How often memory is sampled.
pub const MEMORY_PERIOD: Duration = Duration::from_secs(5);
/// A status file is up to 0.5 s old; refusals seen that much after a fault's recovery are its.
pub const STATUS_SLACK: Duration = Duration::from_secs(1);

/// A seeded schedule for `duration_s`: from [`WARMUP_S`] on, one fault at a time, each [`GAP_S`]
/// after the previous one ended; kind, vehicle and length uniform. Every fault ends (killed
/// vehicles come back) at least 10 s before the run does, so the run's end shows the recovery.
/// With `routers`, a killed router is a sixth kind.
pub fn random_schedule(seed: u64, duration_s: f64, vehicles: u32, routers: u32) -> Vec<Fault> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mut faults = Vec::new();
    let mut at = WARMUP_S;
    loop {
        let vehicle = rng.random_range(0..vehicles);
        let fault = match rng.random_range(0..if routers > 0 { 6 } else { 5 }) {
            0 => Fault::Kill { vehicle, at, down: Some(rng.random_range(5.0..20.0f64).round()) },
            1 => Fault::KillMaster { at, down: Some(rng.random_range(5.0..20.0f64).round()) },
            2 => Fault::LinkDown { vehicle, at, down: rng.random_range(2.0..60.0f64).round() },
            3 => Fault::Flap { vehicle, at, span: rng.random_range(3.0..10.0f64).round() },
            5 => {
                Fault::RouterKill { router: rng.random_range(0..routers), at, down: Some(rng.random_range(5.0..20.0f64).round()) }
            }
            _ => Fault::Reboot { vehicle, at },
        };
        let end = fault.end().expect("every random fault ends");
        if end + 10.0 > duration_s {
            return faults;
        }
        faults.push(fault);
        at = (end + rng.random_range(GAP_S)).round();
    }
}

/// One vehicle watched from inside its instance, from start-up to its next kill.
struct Observer {
    _runtime: swarm_runtime::Runtime,
    supervisor_pid: u32,
    scans: swarm_runtime::Subscriber<swarm_schemas::LaserScan>,
    detections: swarm_runtime::Subscriber<swarm_schemas::DetectionSet>,
    scanned: BTreeSet<u64>,
    sets: BTreeSet<u64>,
}

impl Observer {
    fn drain(&mut self, stamps: &mut Vec<(u64, FleetStamp)>) {
        while let Ok(Some(s)) = self.scans.receive() {
            self.scanned.insert(s.header.sequence);
            stamps.push((s.header.sequence, s.header.stamp));
        }
        while let Ok(Some(d)) = self.detections.receive() {
            self.sets.insert(d.header.sequence);
        }
    }

    /// Ego scans without a set, of those between the first and the newest set seen (a scan
    /// before the first may have had its set published before the watch subscribed).
    fn missing(&self) -> u64 {
        let (Some(&first), Some(&newest)) = (self.sets.first(), self.sets.last()) else { return 0 };
        self.scanned.range(first..newest).filter(|s| !self.sets.contains(s)).count() as u64
    }
}

/// What is kept of one vehicle.
#[derive(Debug, Default)]
struct Vehicle {
    observer: Option<Observer>,
    incarnations: u32,
    scans: u64,
    missing: u64,
    stamps: Vec<(u64, FleetStamp)>,
    /// (supervisor pid, its summed [too old, unsynchronised] refusals) of the last status.
    last_refusals: Option<(u32, [u64; 2])>,
    refused_in_faults: [u64; 2],
    refused_outside: [u64; 2],
    rss_start_mib: Option<f64>,
    rss_end_mib: Option<f64>,
    shm_start_bytes: Option<u64>,
    shm_end_bytes: Option<u64>,
    sampled: Option<Instant>,
}

impl std::fmt::Debug for Observer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Observer(supervisor {})", self.supervisor_pid)
    }
}

/// The fleet watched for the hour of faults.
#[derive(Debug)]
pub struct Watch {
    prefixes: Vec<String>,
    vehicles: Vec<Vehicle>,
    started: Instant,
}

impl Watch {
    /// Watches the vehicles of these instances.
    pub fn new(prefixes: Vec<String>) -> Self {
        let vehicles = prefixes.iter().map(|_| Vehicle::default()).collect();
        Self { prefixes, vehicles, started: Instant::now() }
    }

    /// Stops watching vehicle `k` (it is about to be killed): its incarnation is counted.
    pub fn finish(&mut self, k: usize) {
        let v = &mut self.vehicles[k];
        if let Some(mut o) = v.observer.take() {
            o.drain(&mut v.stamps);
            v.scans += o.scanned.len() as u64;
            v.missing += o.missing();
        }
    }

    /// One look at the fleet: joins every vehicle whose stages all run (a new incarnation),
    /// drains the observers, and counts refusals from the status files. `alive[k]` is the pid
    /// of vehicle k's supervisor, if it runs.
    pub fn update(&mut self, statuses: &[Option<StatusReport>], alive: &[Option<u32>], faults: &[Tracked]) {
        let now = Instant::now();
        let in_fault = self.started.elapsed().as_secs_f64() < WARMUP_S
            || faults.iter().any(|t| {
                t.started.is_some_and(|s| s <= now)
                    && match (t.ended, t.recovered_after) {
                        (Some(end), Some(r)) => now < end + r + STATUS_SLACK,
                        _ => true,
                    }
            });
        for (k, v) in self.vehicles.iter_mut().enumerate() {
            let (Some(status), Some(pid)) = (&statuses[k], alive[k]) else { continue };
            if status.supervisor_pid != pid {
                continue; // the status file of the incarnation before
            }
            let running = status.stages.iter().all(|s| s.state == "running");
            if v.observer.is_none() && running {
                match observe(&self.prefixes[k], k as u32, pid) {
                    Ok(o) => {
                        v.observer = Some(o);
                        v.incarnations += 1;
                    }
                    Err(e) => eprintln!("vehicle {k}: not watched yet: {e}"),
                }
            }
            if let Some(o) = &mut v.observer {
                o.drain(&mut v.stamps);
            }
            let refusals = status.peers.iter().fold([0u64; 2], |a, p| [a[0] + p.gate_rejected[0], a[1] + p.gate_rejected[2]]);
            let before = match v.last_refusals {
                Some((p, r)) if p == pid => r,
                _ => [0, 0],
            };
            let into = if in_fault { &mut v.refused_in_faults } else { &mut v.refused_outside };
            for i in 0..2 {
                into[i] += refusals[i].saturating_sub(before[i]);
            }
            v.last_refusals = Some((pid, refusals));
            // Memory every few seconds: the end is the last sample, and /dev/shm holds hundreds
            // of entries per vehicle.
            let due = v.sampled.is_none_or(|t| now.duration_since(t) >= MEMORY_PERIOD);
            if running && due {
                v.sampled = Some(now);
                let rss = resident_mib(pid, status);
                let shm = shared_memory_bytes(&self.prefixes[k]);
                if v.rss_start_mib.is_none() && self.started.elapsed().as_secs_f64() >= WARMUP_S {
                    (v.rss_start_mib, v.shm_start_bytes) = (Some(rss), Some(shm));
                }
                if v.rss_start_mib.is_some() {
                    (v.rss_end_mib, v.shm_end_bytes) = (Some(rss), Some(shm));
                }
            }
        }
    }

    /// The report, each vehicle's clock scored by `truth_ns(vehicle, sequence)` (host ns) after
    /// the warm-up.
    pub fn report(mut self, truth_ns: impl Fn(u32, u64) -> i64, start_unix_ns: i64) -> Vec<VehicleEndurance> {
        for k in 0..self.vehicles.len() {
            self.finish(k);
        }
        let from = start_unix_ns + (WARMUP_S * 1e9) as i64;
        self.vehicles
            .iter()
            .enumerate()
            .map(|(k, v)| {
                let vehicle = k as u32;
                VehicleEndurance {
                    vehicle,
                    incarnations: v.incarnations,
                    ego_scans: v.scans,
                    ego_scans_without_set: v.missing,
                    refused_outside_faults: v.refused_outside,
                    refused_in_faults: v.refused_in_faults,
                    clock: super::ClockTruth::of(vehicle, &v.stamps, |s| truth_ns(vehicle, s), from..=i64::MAX),
                    rss_start_mib: v.rss_start_mib,
                    rss_end_mib: v.rss_end_mib,
                    shm_start_bytes: v.shm_start_bytes,
                    shm_end_bytes: v.shm_end_bytes,
                }
            })
            .collect()
    }
}

fn observe(prefix: &str, vehicle: u32, supervisor_pid: u32) -> Result<Observer, String> {
    let runtime = swarm_runtime::Runtime::new(prefix, "fleet-watch").map_err(|e| e.to_string())?;
    // The sets first: a scan seen here was published after this subscriber existed, so its set
    // (published after the scan) arrives too. The other order lost the set of a scan that came
    // between the two subscriptions and counted it missing (CI, stop 48).
    let detections = runtime.subscriber(swarm_runtime::topics::DETECTIONS).map_err(|e| e.to_string())?;
    let scans = runtime.subscriber(&swarm_runtime::topics::scan(vehicle, 0)).map_err(|e| e.to_string())?;
    Ok(Observer { _runtime: runtime, supervisor_pid, scans, detections, scanned: BTreeSet::new(), sets: BTreeSet::new() })
}

/// Resident memory of the supervisor and its stages (MiB, from /proc).
fn resident_mib(supervisor_pid: u32, status: &StatusReport) -> f64 {
    let rss = |pid: u32| -> f64 {
        let text = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
        text.lines()
            .find_map(|l| l.strip_prefix("VmRSS:"))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
            .map_or(0.0, |kb| kb / 1024.0)
    };
    rss(supervisor_pid) + status.stages.iter().filter(|s| s.pid != 0).map(|s| rss(s.pid)).sum::<f64>()
}

/// Bytes of /dev/shm the instance `prefix` holds (allocated blocks: its segments are sparse).
pub fn shared_memory_bytes(prefix: &str) -> u64 {
    use std::os::unix::fs::MetadataExt;
    let Ok(entries) = std::fs::read_dir("/dev/shm") else { return 0 };
    entries
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(prefix))
        .filter_map(|e| e.metadata().ok())
        .map(|m| m.blocks() * 512)
        .sum()
}

/// One vehicle over the hour of faults.
#[derive(Debug, Clone, serde::Serialize)]
pub struct VehicleEndurance {
    /// The vehicle.
    pub vehicle: u32,
    /// Times it was watched from start-up to a kill or the end (1 + its restarts).
    pub incarnations: u32,
    /// Ego scans seen.
    pub ego_scans: u64,
    /// Of them, without a detection set (outside its own downtime).
    pub ego_scans_without_set: u64,
    /// Foreign scans the gate refused as [too old, clock unsynchronised] while no fault was in
    /// progress (nor the warm-up).
    pub refused_outside_faults: [u64; 2],
    /// The same during faults and their recovery.
    pub refused_in_faults: [u64; 2],
    /// Its fleet clock against the truth (its own scans' stamps after the warm-up).
    pub clock: super::ClockTruth,
    /// Resident memory of its processes after the warm-up and at the end (MiB).
    pub rss_start_mib: Option<f64>,
    /// See `rss_start_mib`.
    pub rss_end_mib: Option<f64>,
    /// Its /dev/shm bytes after the warm-up and at the end.
    pub shm_start_bytes: Option<u64>,
    /// See `shm_start_bytes`.
    pub shm_end_bytes: Option<u64>,
}

impl VehicleEndurance {
    /// RSS growth from after the warm-up to the end (fraction).
    pub fn rss_growth(&self) -> Option<f64> {
        Some(self.rss_end_mib? / self.rss_start_mib? - 1.0)
    }
}

/// What a fleet could leave behind on this host: its /dev/shm entries and network namespaces.
#[derive(Debug, Clone, PartialEq, Eq, Default, serde::Serialize)]
pub struct HostTraces {
    /// /dev/shm entries.
    pub shm: BTreeSet<String>,
    /// Network namespaces.
    pub namespaces: BTreeSet<String>,
}

impl HostTraces {
    /// The /dev/shm entries of instances whose prefix starts with `prefix_base`, and which of
    /// `namespaces` exist: only the fleet's own, so another fleet running beside it does not count.
    pub fn of_fleet(prefix_base: &str, namespaces: &[String]) -> Self {
        let names = |dir: &str| -> BTreeSet<String> {
            std::fs::read_dir(dir)
                .map(|d| d.flatten().map(|e| e.file_name().to_string_lossy().into_owned()).collect())
                .unwrap_or_default()
        };
        Self {
            shm: names("/dev/shm").into_iter().filter(|n| n.starts_with(prefix_base)).collect(),
            namespaces: names("/run/netns").into_iter().filter(|n| namespaces.contains(n)).collect(),
        }
    }
}

/// Processes whose command line mentions `needle` (a fleet's directory: every vehicle's
/// supervisor is started with its configuration there).
pub fn processes_mentioning(needle: &str) -> Vec<u32> {
    let me = std::process::id();
    let Ok(entries) = std::fs::read_dir("/proc") else { return Vec::new() };
    entries
        .flatten()
        .filter_map(|e| e.file_name().to_str()?.parse::<u32>().ok())
        .filter(|&pid| pid != me)
        .filter(|pid| {
            std::fs::read(format!("/proc/{pid}/cmdline"))
                .is_ok_and(|c| c.split(|&b| b == 0).any(|arg| String::from_utf8_lossy(arg).contains(needle)))
        })
        .collect()
}

/// The hour of faults' report.
#[derive(Debug, Clone, serde::Serialize)]
pub struct EnduranceReport {
    /// The seed of the schedule.
    pub seed: u64,
    /// The run's length (s).
    pub duration_s: f64,
    /// Every vehicle.
    pub vehicles: Vec<VehicleEndurance>,
    /// What each fault did.
    pub faults: Vec<super::faults::FaultOutcome>,
    /// /dev/shm entries and namespaces left after the fleet stopped.
    pub left: HostTraces,
    /// Processes of the fleet left running.
    pub processes_left: Vec<u32>,
}

impl EnduranceReport {
    /// Prints it: one row per vehicle, then what was left.
    pub fn print(&self) {
        println!(
            "{:<8} {:>5} {:>9} {:>11} {:>17} {:>17} {:>11} {:>9} {:>8} {:>15} {:>13}",
            "vehicle",
            "lives",
            "ego scans",
            "without set",
            "refused old/unsync",
            "(during faults)",
            "max |e| ms",
            "max bound",
            "covered",
            "RSS MiB",
            "shm MiB"
        );
        let mib = |b: Option<u64>| b.map_or("-".into(), |b| format!("{:.1}", b as f64 / 1048576.0));
        let f1 = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.1}"));
        for v in &self.vehicles {
            println!(
                "{:<8} {:>5} {:>9} {:>11} {:>17} {:>17} {:>11.4} {:>9.4} {:>8.4} {:>15} {:>13}",
                v.vehicle,
                v.incarnations,
                v.ego_scans,
                v.ego_scans_without_set,
                format!("{} / {}", v.refused_outside_faults[0], v.refused_outside_faults[1]),
                format!("{} / {}", v.refused_in_faults[0], v.refused_in_faults[1]),
                v.clock.max_error_ms,
                v.clock.max_bound_ms,
                v.clock.covered,
                format!("{} → {}", f1(v.rss_start_mib), f1(v.rss_end_mib)),
                format!("{} → {}", mib(v.shm_start_bytes), mib(v.shm_end_bytes)),
            );
        }
        println!(
            "left after the fleet stopped: {} /dev/shm entries, {} namespaces, {} processes",
            self.left.shm.len(),
            self.left.namespaces.len(),
            self.processes_left.len()
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_schedule_is_seeded_spaced_and_ends_in_time() {
        let a = random_schedule(7, 3600.0, 3, 0);
        assert_eq!(a, random_schedule(7, 3600.0, 3, 0));
        assert_ne!(a, random_schedule(8, 3600.0, 3, 0));
        assert!(!a.iter().any(Fault::needs_routers));
        assert!(random_schedule(7, 3600.0, 3, 2).iter().any(Fault::needs_routers));
        assert!(a.len() >= 3600 / 100, "{} faults", a.len());
        assert!(a[0].at() >= WARMUP_S);
        for w in a.windows(2) {
            let gap = w[1].at() - w[0].end().unwrap();
            assert!((GAP_S.start - 0.5..=GAP_S.end + 0.5).contains(&gap), "{w:?}");
        }
        assert!(a.last().unwrap().end().unwrap() + 10.0 <= 3600.0);
        for kind in ["Kill", "KillMaster", "LinkDown", "Flap", "Reboot"] {
            assert!(a.iter().any(|f| format!("{f:?}").starts_with(&format!("{kind} "))), "no {kind}");
        }
    }
}
