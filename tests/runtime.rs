//! The process runtime, with real processes in isolated iceoryx2 prefixes.

mod common;

use std::time::{Duration, Instant};

use common::{alive, leftovers, unique_prefix, Instance};
use swarm_runtime::{topics, Runtime};
use swarm_schemas::{DetectionSet, Pose2};
use swarm_sim::{Scenario, Simulator, VehicleState};

fn in_frame(ego: &Pose2, v: &Pose2) -> Pose2 {
    let (c, s) = (ego.theta.cos(), ego.theta.sin());
    let (dx, dy) = (v.x - ego.x, v.y - ego.y);
    Pose2::new(c * dx + s * dy, -s * dx + c * dy, v.theta - ego.theta)
}

/// Collects detection sets of instance `prefix` for `time`.
fn collect(prefix: &str, time: Duration) -> Vec<DetectionSet> {
    let rt = Runtime::new(prefix, "test-observer").unwrap();
    let sub = rt.subscriber::<DetectionSet>(topics::DETECTIONS).unwrap();
    let end = Instant::now() + time;
    let mut out = Vec::new();
    while Instant::now() < end {
        if let Some(d) = sub.receive_timeout(Duration::from_millis(100)).unwrap() {
            out.push(*d);
        }
    }
    out
}

#[test]
fn detections_arrive_and_match_the_simulated_ground_truth() {
    let prefix = unique_prefix("gt");
    let instance = Instance::start(&prefix, None, 40.0); // stopped when dropped
    instance.wait_running(Duration::from_secs(8));
    let sets = collect(&prefix, Duration::from_secs(4));
    // Other tests run their instances in parallel on the same cores: ask for ≥ 10 Hz, not 25.
    assert!(sets.len() >= 40, "{} detection sets in 4 s", sets.len());
    // The simulated scanners take scan k at its scheduled instant (a virtual clock), so the
    // ground truth of every set is the simulator's at that scan, however late it was processed.
    let mut sim = Simulator::new(Scenario::livinglab());
    let (mut scan, mut truth) = (swarm_schemas::LaserScan::default(), swarm_sim::ScanTruth::default());
    let (mut detections, mut correct, mut visible, mut found) = (0, 0, 0, 0);
    let matches = |ego: &Pose2, v: &VehicleState, d: &swarm_schemas::Detection| {
        let t = in_frame(ego, &v.pose);
        (t.x - d.pose.x).hypot(t.y - d.pose.y) < 0.15
            && swarm::eval::heading_error_mod_pi(d.pose.theta, t.theta) < 10f64.to_radians()
    };
    for set in &sets {
        assert_eq!(set.header.vehicle_id, 0);
        sim.scan(0, set.header.sequence, &mut scan, &mut truth);
        // The ego's pose is its localisation's (the default configuration localises every
        // vehicle on its odometry): within 2 cm and 0.5° of the truth at that scan.
        let ego = set.header.vehicle_pose;
        let real = truth.vehicle(0).unwrap().pose;
        assert!(
            (ego.x - real.x).hypot(ego.y - real.y) < 0.02
                && swarm_schemas::wrap_angle(ego.theta - real.theta).abs() < 0.5f64.to_radians(),
            "the set is of ego scan {}: {ego:?} against the truth {real:?}",
            set.header.sequence
        );
        assert_eq!(set.header.localisation, swarm_schemas::LocalisationState::Tracking as u8);
        let others = || truth.vehicles.iter().zip(&truth.beams_on).filter(|(v, _)| v.id != 0);
        for d in set.detections.iter() {
            detections += 1;
            correct += others().any(|(v, _)| matches(&ego, v, d)) as usize;
        }
        // Recall among the vehicles the ego scan itself sees well (≥ 10 beams, within 6 m: the
        // evaluation's candidate-recall cases), which fusion cannot be needed for.
        for (v, _) in
            others().filter(|(v, &beams)| beams >= 10 && in_frame(&ego, &v.pose).x.hypot(in_frame(&ego, &v.pose).y) <= 6.0)
        {
            visible += 1;
            found += set.detections.iter().any(|d| matches(&ego, v, d)) as usize;
        }
    }
    let (precision, recall) = (correct as f64 / detections as f64, found as f64 / visible as f64);
    eprintln!("precision {precision:.4} ({correct}/{detections}), recall {recall:.4} ({found}/{visible})");
    assert!(detections > 30 && visible > 30, "{detections} detections, {visible} visible vehicles");
    // Measured idle, five runs: precision 1.0 (206–209 detections) and recall 1.0 (97–98 cases)
    // every time. `swarm eval` on LivingLab has 0.9987 / 0.9893 (docs/evaluation.md): on ~200
    // detections and ~100 cases the binomial σ is 0.0025 and 0.010, so the floors sit 3σ below
    // those rates — a run fails them only if the live pipeline is really worse.
    assert!(precision >= 0.99, "{correct} of {detections} detections match the ground truth");
    assert!(recall >= 0.95, "{found} of {visible} well-seen vehicles detected");
    // No heap allocation per scan in any stage process in steady state (counted by the `swarm`
    // binary's allocator and reported in every heartbeat): flat over 3 s of scans. A stage
    // restarted within the window (a core of this VM frozen past its heartbeat limit) is no
    // steady state: its counts are of two processes, so that window is measured again.
    let after = common::retry_if_frozen(3, || {
        let before = instance.status().ok_or("no status")?;
        std::thread::sleep(Duration::from_secs(3));
        let after = instance.status().ok_or("no status")?;
        for a in &after.stages {
            let b = before.stages.iter().find(|s| s.name == a.name).unwrap();
            ensure!(a.pid == b.pid, "{} restarted within the window ({} restarts)", a.name, a.restarts);
            let allocations = a.allocations - b.allocations;
            eprintln!("{}: {allocations} allocations in 3 s, {:.0} messages/s in, {:.0} out", a.name, a.in_per_s, a.out_per_s);
            assert!(b.allocations > 0, "{}: allocations not counted", a.name);
            // ~75 scans per scanner in 3 s; a buffer reaching a new high-water mark may still grow once.
            assert!(allocations <= 2, "{}: {allocations} allocations in 3 s of steady state", a.name);
        }
        Ok(after)
    });
    // Resident memory per stage process ≤ 20 MiB (its peak, reported in every heartbeat).
    for s in &after.stages {
        eprintln!("{}: peak resident {:.1} MiB", s.name, s.max_rss_mib);
        assert!(s.max_rss_mib > 1.0 && s.max_rss_mib <= 20.0, "{}: peak resident {:.1} MiB", s.name, s.max_rss_mib);
    }
    // The default vehicle is the fleet master: its clock stage publishes a synchronised state.
    let clock = instance.status().unwrap().clock.expect("clock state in the status");
    assert_eq!(clock.status, "synchronised", "{clock:?}");
    assert!(clock.error_bound_ms.is_some_and(|b| b < 1.0) && clock.offset_ms == 0.0, "{clock:?}");
    drop(instance);
    assert!(leftovers(&prefix).is_empty(), "{:?}", leftovers(&prefix));
}

#[test]
fn a_killed_stage_is_restarted_within_a_second_and_detections_resume() {
    let prefix = unique_prefix("kill");
    let instance = Instance::start(&prefix, None, 40.0);
    instance.wait_running(Duration::from_secs(8));
    let rt = Runtime::new(&prefix, "test-observer").unwrap();
    let sub = rt.subscriber::<DetectionSet>(topics::DETECTIONS).unwrap();
    for stage in ["segment", "detect", "scanner-v0", "transform", "classify", "peer-v1", "clock"] {
        // A freeze of this VM (up to 2.2 s) during one measures the hypervisor: measured again.
        common::retry_if_frozen(3, || {
            let before = instance.status().unwrap();
            let old = before.stages.iter().find(|s| s.name == stage).unwrap().pid;
            unsafe {
                libc::kill(old as i32, libc::SIGKILL);
            }
            let killed = Instant::now();
            let restarted = loop {
                let now = instance.status().unwrap();
                let s = now.stages.iter().find(|s| s.name == stage).unwrap();
                if s.pid != old && s.pid != 0 && s.state == "running" {
                    break killed.elapsed();
                }
                ensure!(killed.elapsed() < Duration::from_secs(3), "{stage} not restarted: {s:?}");
                std::thread::sleep(Duration::from_millis(20));
            };
            // The status file is written every 0.5 s, so it shows the restart up to 0.5 s late.
            ensure!(restarted < Duration::from_millis(1500), "{stage} restarted after {restarted:?}");
            while sub.receive().unwrap().is_some() {}
            let resumed = Instant::now();
            let got = loop {
                if let Some(d) = sub.receive_timeout(Duration::from_millis(100)).unwrap() {
                    break *d;
                }
                ensure!(resumed.elapsed() < Duration::from_secs(3), "no detections after restarting {stage}");
            };
            assert_eq!(got.header.vehicle_id, 0);
            eprintln!("{stage}: running again after {restarted:?} (status file), detections resumed");
            Ok(())
        });
    }
    let status = instance.status().unwrap();
    assert!(status.stages.iter().filter(|s| s.restarts > 0).count() >= 7);
}

fn send(pid: u32, sig: i32) {
    // SAFETY: kill(2) on a process of this test's instance.
    unsafe {
        libc::kill(pid as i32, sig);
    }
}

/// A whole-machine pause (every process of the instance stopped 1.5 s, the supervisor resumed
/// first, as after a VM freeze) restarts nothing; one stage stopped alone is hung and restarted.
#[test]
fn a_machine_stall_restarts_nothing_and_a_hung_stage_is_restarted() {
    let prefix = unique_prefix("stall");
    let instance = Instance::start(&prefix, None, 60.0);
    let before = instance.wait_running(Duration::from_secs(8));
    let stages: Vec<u32> = before.stages.iter().map(|s| s.pid).collect();
    for &pid in &stages {
        send(pid, libc::SIGSTOP);
    }
    send(before.supervisor_pid, libc::SIGSTOP);
    std::thread::sleep(Duration::from_millis(1500));
    send(before.supervisor_pid, libc::SIGCONT);
    // The supervisor's timer expired long ago: it runs before the stages can beat.
    std::thread::sleep(Duration::from_millis(50));
    for &pid in &stages {
        send(pid, libc::SIGCONT);
    }
    std::thread::sleep(Duration::from_millis(1500));
    let after = instance.status().unwrap();
    assert!(after.stalls.0 >= 1 && after.stalls.1 >= 1000.0, "stall not seen: {:?}", after.stalls);
    for s in &after.stages {
        assert!(s.restarts == 0 && s.state == "running", "{} restarted after a machine stall: {s:?}", s.name);
    }

    let hung = before.stages.iter().find(|s| s.name == "segment").unwrap().pid;
    send(hung, libc::SIGSTOP);
    let stopped = Instant::now();
    loop {
        let s = instance.status().unwrap().stages.into_iter().find(|s| s.name == "segment").unwrap();
        if s.restarts == 1 && s.pid != hung && s.state == "running" {
            break;
        }
        // Heartbeat limit 0.6 s, restart, first beat, status file every 0.5 s.
        assert!(stopped.elapsed() < Duration::from_secs(4), "a hung segment stage was not restarted: {s:?}");
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(!alive(hung), "the hung stage still runs");
    drop(instance);
    assert!(leftovers(&prefix).is_empty(), "{:?}", leftovers(&prefix));
}

/// A stage that falls behind catches up without losing a scan: each stage stopped 300 ms in
/// turn, while the scanners (ego and two simulated peers, 75 scans/s in all) and the other
/// stages run on. A process descheduled that long happens under load, and on this project's VMs
/// one core freezes while the other runs. Before its queues held 128 messages and partners were
/// received as asked for (`Pairing::take_from`), 300 ms behind lost scans.
#[test]
fn a_stage_that_falls_300_ms_behind_loses_no_scan() {
    let prefix = unique_prefix("behind");
    let instance = Instance::start(&prefix, None, 90.0);
    instance.wait_running(Duration::from_secs(8));
    let restarts = |r: &swarm::supervisor::StatusReport| r.stages.iter().map(|s| s.restarts).sum::<u32>();
    common::retry_if_frozen(3, || {
        let status = instance.status().ok_or("no status")?;
        let restarted_before = restarts(&status);
        let mut collector = swarm::fleet::DetectionCollector::new(&prefix, 1)?;
        collector.collect_for(Duration::from_millis(500));
        for name in ["transform", "segment", "classify", "detect"] {
            let pid = status.stages.iter().find(|s| s.name == name).ok_or(name)?.pid;
            send(pid, libc::SIGSTOP);
            collector.collect_for(Duration::from_millis(300));
            send(pid, libc::SIGCONT);
            collector.collect_for(Duration::from_millis(1000));
        }
        let data = collector.into_data();
        let restarted = restarts(&instance.status().ok_or("no status")?) - restarted_before;
        // A stage stopped 300 ms is no hung stage (limit 600 ms), unless a freeze added to it.
        ensure!(restarted == 0, "{restarted} stage restarts");
        // The newest scans' sets may still be on their way.
        let scanned: Vec<u64> = data.scanned.iter().copied().collect();
        let judged = &scanned[..scanned.len().saturating_sub(5)];
        ensure!(judged.len() >= 50, "{} ego scans taken in 5.7 s", judged.len());
        let missing: Vec<u64> = judged.iter().copied().filter(|q| !data.sets.contains_key(q)).collect();
        ensure!(missing.is_empty(), "{} of {} ego scans gave no detection set: {missing:?}", missing.len(), judged.len());
        Ok(())
    });
    drop(instance);
    assert!(leftovers(&prefix).is_empty(), "{:?}", leftovers(&prefix));
}

/// Issue 38: `swarm status --latency` watches a running instance and prints each stream's path
/// through the stages.
#[test]
fn status_latency_breaks_down_a_running_instance() {
    let prefix = unique_prefix("lat");
    let mut instance = Instance::start(&prefix, None, 30.0);
    instance.wait_running(Duration::from_secs(20));
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_swarm"))
        .args(["status", "--latency", "--seconds", "2", "--prefix", &prefix])
        .output()
        .unwrap();
    assert!(instance.stop());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}{}", String::from_utf8_lossy(&out.stderr));
    for path in ["ego v0/s0 → detections", "v1/s0 → detect", "v2/s0 → detect"] {
        assert!(text.contains(path), "{path}: {text}");
    }
    assert!(text.contains("detect     compute") && text.contains("reader     delivery"), "{text}");
    drop(instance);
    assert!(leftovers(&prefix).is_empty(), "{:?}", leftovers(&prefix));
    let nobody = unique_prefix("none");
    let refused = std::process::Command::new(env!("CARGO_BIN_EXE_swarm"))
        .args(["status", "--latency", "--seconds", "1", "--prefix", &nobody])
        .output()
        .unwrap();
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("publishes traces"), "{refused:?}");
    assert!(leftovers(&nobody).is_empty(), "{:?}", leftovers(&nobody));
}

#[test]
fn shutdown_leaves_no_processes_and_no_shared_memory() {
    let prefix = unique_prefix("stop");
    let mut instance = Instance::start(&prefix, None, 60.0);
    let report = instance.wait_running(Duration::from_secs(8));
    std::thread::sleep(Duration::from_secs(1));
    assert!(!leftovers(&prefix).is_empty(), "a running instance has shared memory");
    assert!(instance.stop(), "supervisor exits cleanly on SIGTERM");
    for s in &report.stages {
        assert!(!alive(s.pid), "{} (pid {}) still runs", s.name, s.pid);
    }
    assert!(leftovers(&prefix).is_empty(), "{:?}", leftovers(&prefix));
    assert!(!swarm::supervisor::status_path(&prefix).exists());
}

#[test]
fn the_merge_gate_rejects_a_peer_15_ms_off_and_merges_one_3_ms_off() {
    let prefix = unique_prefix("gate");
    let dir = std::env::temp_dir().join(&prefix);
    std::fs::create_dir_all(&dir).unwrap();
    let config = dir.join("vehicle.toml");
    let text = swarm::supervisor::config::DEFAULT_VEHICLE_TOML
        .replace(
            "name = \"peer-v1\"\nvehicle = 1\nsensor = 0\nsource = \"sim\"",
            "name = \"peer-v1\"\nvehicle = 1\nsensor = 0\nsource = \"sim\"\nclock_error_ms = 15.0",
        )
        .replace(
            "name = \"peer-v2\"\nvehicle = 2\nsensor = 0\nsource = \"sim\"",
            "name = \"peer-v2\"\nvehicle = 2\nsensor = 0\nsource = \"sim\"\nclock_error_ms = 3.0",
        );
    assert!(text.contains("clock_error_ms = 15.0") && text.contains("clock_error_ms = 3.0"));
    std::fs::write(&config, text).unwrap();
    let instance = Instance::start(&prefix, Some(&config), 14.0);
    instance.wait_running(Duration::from_secs(8));
    let sets = collect(&prefix, Duration::from_secs(6));
    let status = instance.status().unwrap();
    let by = |v: u32| sets.iter().flat_map(|s| s.detections.iter()).filter(|d| d.contributors.contains(&v)).count();
    // Simulated scanners stamp their scheduled instant (a virtual clock), so however late a busy
    // machine runs a stage, vehicle 1's stamps stay 12 ms (15 ms error, −3 ms phase) ± its sync
    // noise from the ego's: never within the tolerance.
    assert_eq!(by(1), 0, "vehicle 1 (15 ms off) merged into {} detections", by(1));
    assert!(by(2) > 0, "vehicle 2 (3 ms off) was never merged");
    let rt = Runtime::new(&prefix, "test-gate").unwrap();
    let gate = rt.subscriber::<swarm_schemas::GateStatus>(topics::GATE).unwrap();
    let g = *gate.receive_timeout(Duration::from_secs(3)).unwrap().expect("gate status");
    let row = |v: u32| *g.streams.iter().find(|r| r.vehicle_id == v).expect("a gate stream");
    assert_eq!(row(1).merged, 0, "{:?}", row(1));
    assert!(row(1).from_the_future > 50, "{:?}", row(1));
    assert!(row(2).merged > 50, "{:?}", row(2));
    assert!(status.gate.from_the_future > 50, "{:?}", status.gate);
    assert!(status.gate.merged > 50, "{:?}", status.gate);
    std::fs::remove_dir_all(&dir).ok();
}

/// Every key has its default (the built-in configuration's): a file of one `[[scanners]]` entry
/// runs that one simulated scanner in the LivingLab, with the hall's map; a file of only
/// `[runtime] prefix` runs the built-in vehicle (its three scanners) under that prefix.
#[test]
fn a_configuration_holding_only_what_differs_runs() {
    let prefix = unique_prefix("only");
    let dir = std::env::temp_dir().join(&prefix);
    std::fs::create_dir_all(&dir).unwrap();
    let scanners_only = dir.join("scanners-only.toml");
    std::fs::write(&scanners_only, "[[scanners]]\nsource = \"sim\"\n").unwrap();
    let mut instance = Instance::start(&prefix, Some(&scanners_only), 30.0);
    let status = instance.wait_running(Duration::from_secs(10));
    let mut names: Vec<&str> = status.stages.iter().map(|s| s.name.as_str()).collect();
    names.sort_unstable();
    assert_eq!(names, ["classify", "detect", "scanner-v0-s0", "segment", "transform"], "{status:?}");
    let sets = collect(&prefix, Duration::from_secs(3));
    assert!(sets.len() > 30 && sets.iter().any(|s| !s.detections.is_empty()), "{} sets", sets.len());
    assert!(instance.stop(), "a clean stop");
    assert!(leftovers(&prefix).is_empty(), "{:?}", leftovers(&prefix));

    let prefix = unique_prefix("pfx");
    let prefix_only = dir.join("prefix-only.toml");
    std::fs::write(&prefix_only, format!("[runtime]\nprefix = \"{prefix}\"\n")).unwrap();
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_swarm"))
        .args(["run", "--duration", "30", "--config"])
        .arg(&prefix_only)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let mut instance = Instance { child, prefix: prefix.clone() };
    let status = instance.wait_running(Duration::from_secs(10));
    for name in ["scanner-v0", "peer-v1", "peer-v2", "detect"] {
        assert!(status.stages.iter().any(|s| s.name == name), "{name}: {status:?}");
    }
    assert!(!collect(&prefix, Duration::from_secs(2)).is_empty());
    assert!(instance.stop(), "a clean stop");
    assert!(leftovers(&prefix).is_empty(), "{:?}", leftovers(&prefix));
    std::fs::remove_dir_all(&dir).ok();
}
