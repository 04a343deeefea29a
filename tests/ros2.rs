//! The ROS 2 bridge against an independent DDS: Cyclone DDS through Python `cyclonedds`
//! (`tests/ros2/peer.py`), one of ROS 2's tier-1 middlewares, nothing of this project in it.
//!
//! Two runs simulate the same hall (`--sim-epoch-ns`): the "driver" run has the simulated vehicle 0
//! and its localisation, and its bridge (DDS domain A) publishes what a ROS 2 robot has: the laser
//! scans and the localiser's pose. The peer takes them from domain A and publishes them on domain
//! B as a ROS 2 laser driver, a wheel odometry and a localiser do (`/scan`, `/odom`,
//! `/amcl_pose`). The run under test (domain B) has no scanner of its own for vehicle 0: its
//! ego's scans come only through its bridge, its peers (vehicles 1, 2) are simulated. The peer
//! decodes every message of every topic that bridge publishes, field for field, then sends bad
//! input, and the pipeline goes on. Domain A is found as ROS 2 finds nodes by default
//! (`discovery_range = "subnet"`, multicast), domain B on loopback only (`"localhost"`).

mod common;

use std::process::{Command, Stdio};
use std::time::Duration;

use common::Instance;

/// Whether python3 with cyclonedds runs here; without, the test skips (and fails where
/// `SWARM_REQUIRE_PYTHON_CYCLONEDDS` is set, as in CI).
fn python_with_cyclonedds() -> bool {
    let have = Command::new("python3").args(["-c", "import cyclonedds.domain"]).status().is_ok_and(|s| s.success());
    if !have {
        common::skip_unless_required("SWARM_REQUIRE_PYTHON_CYCLONEDDS", "the ROS 2 test needs python3 with cyclonedds 11");
    }
    have
}

fn start(prefix: &str, config: &std::path::Path, epoch_ns: i64, seconds: f64) -> Instance {
    let child = Command::new(env!("CARGO_BIN_EXE_swarm"))
        .args(["run", "--prefix", prefix, "--duration", &seconds.to_string(), "--sim-epoch-ns", &epoch_ns.to_string()])
        .arg("--config")
        .arg(config)
        .env("RUST_LOG", "warn")
        .stdout(Stdio::null())
        .spawn()
        .expect("swarm run starts");
    Instance { child, prefix: prefix.to_string() }
}

fn row<'a>(report: &'a swarm::supervisor::StatusReport, topic: &str) -> &'a swarm_schemas::Ros2TopicCounts {
    report.ros2.iter().find(|t| t.topic() == topic).unwrap_or_else(|| panic!("no status row for {topic}: {:?}", report.ros2))
}

#[test]
fn an_independent_ros_2_node_decodes_every_topic_and_its_scans_become_detections() {
    if !python_with_cyclonedds() {
        return;
    }
    // Domains of their own, apart from any ROS 2 on this machine (ROS 2's default is 0).
    let id = std::process::id();
    let (driver_domain, bridge_domain) = (100 + (id % 60) as u16 * 2, 101 + (id % 60) as u16 * 2);
    let dir = std::env::temp_dir().join(format!("swarm-ros2-test-{id}"));
    std::fs::create_dir_all(&dir).unwrap();
    let driver_config = dir.join("driver.toml");
    std::fs::write(
        &driver_config,
        format!(
            "[vehicle]\nid = 0\n[map]\nscenario = \"livinglab\"\n[localise]\n\
             [[scanners]]\nname = \"scanner-v0\"\nvehicle = 0\nsensor = 0\nsource = \"sim\"\n\
             [ros2]\ndomain_id = {driver_domain}\nnamespace = \"/driver\"\npublish_all_scans = false\n"
        ),
    )
    .unwrap();
    let bridge_config = dir.join("bridge.toml");
    // The driver run's bridge finds the peer as ROS 2 does by default (`subnet`: multicast), the
    // run under test on loopback only (`localhost`), so that one test covers both;
    // `SWARM_ROS2_RANGE=subnet` measures the bridge under test the other way.
    let range = std::env::var("SWARM_ROS2_RANGE").unwrap_or_else(|_| "localhost".into());
    std::fs::write(
        &bridge_config,
        format!(
            "[vehicle]\nid = 0\n[map]\nscenario = \"livinglab\"\n\
             [[scanners]]\nname = \"peer-v1\"\nvehicle = 1\nsensor = 0\nsource = \"sim\"\n\
             [[scanners]]\nname = \"peer-v2\"\nvehicle = 2\nsensor = 0\nsource = \"sim\"\n\
             [ros2]\ndomain_id = {bridge_domain}\ndiscovery_range = \"{range}\"\nscans = [{{ topic = \"/scan\", sensor = 0 }}]\n\
             odometry = \"/odom\"\npose = \"/amcl_pose\"\n"
        ),
    )
    .unwrap();
    // 20 s in the suite; `SWARM_ROS2_SECONDS=60` for the figures of docs/ros2.md.
    let seconds: f64 = std::env::var("SWARM_ROS2_SECONDS").ok().and_then(|s| s.parse().ok()).unwrap_or(20.0);
    let epoch = swarm_schemas::host_now_ns() + 2_000_000_000;
    let (driver_prefix, bridge_prefix) = (common::unique_prefix("rosd"), common::unique_prefix("rosb"));
    let mut driver = start(&driver_prefix, &driver_config, epoch, seconds + 30.0);
    let mut bridge = start(&bridge_prefix, &bridge_config, epoch, seconds + 30.0);
    driver.wait_running(Duration::from_secs(30));
    let running = bridge.wait_running(Duration::from_secs(30));
    let bridge_pid = running.stages.iter().find(|s| s.name == "ros2").expect("a ros2 stage").pid;

    // Every ego scan as it reaches the pipeline (iceoryx2, the run under test), for the latency
    // from the peer's write to here.
    let arrivals = {
        let (stop, prefix) = (std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false)), bridge_prefix.clone());
        let flag = stop.clone();
        let thread = std::thread::spawn(move || {
            let rt = swarm_runtime::Runtime::new(&prefix, "test-ros2-arrivals").unwrap();
            let scans = rt.subscriber::<swarm_schemas::LaserScan>(&swarm_schemas::topics::scan(0, 0)).unwrap();
            let mut seen = Vec::new();
            while !flag.load(std::sync::atomic::Ordering::Relaxed) {
                if let Ok(Some(scan)) = scans.receive_timeout(Duration::from_millis(100)) {
                    seen.push((scan.header.stamp.ns, swarm_schemas::host_now_ns()));
                }
            }
            seen
        });
        (stop, thread)
    };
    // The bridge's CPU time, sampled while the peer runs: read over the window it forwarded in.
    let stop_sampling = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let sampler = {
        let stop = stop_sampling.clone();
        std::thread::spawn(move || {
            let mut samples = Vec::new();
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                samples.push((swarm_schemas::host_now_ns(), swarm::cpu::cpu_ns(&[bridge_pid])));
                std::thread::sleep(Duration::from_millis(50));
            }
            samples
        })
    };
    let mut peer = Command::new("python3");
    if range == "localhost" {
        // Cyclone DDS on loopback only, as ROS 2 sets it up for ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST:
        // no multicast there, so discovery by unicast to the well-known ports of 127.0.0.1.
        peer.env(
            "CYCLONEDDS_URI",
            format!(
                "<CycloneDDS><Domain id=\"{bridge_domain}\"><General><Interfaces><NetworkInterface address=\"127.0.0.1\"/></Interfaces></General>\
                 <Discovery><ParticipantIndex>auto</ParticipantIndex><Peers><Peer address=\"127.0.0.1\"/></Peers></Discovery></Domain></CycloneDDS>"
            ),
        );
    }
    let peer = peer
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/ros2/peer.py"))
        .args([driver_domain.to_string(), bridge_domain.to_string(), seconds.to_string()])
        .stderr(Stdio::inherit())
        .output()
        .expect("python3 runs");
    stop_sampling.store(true, std::sync::atomic::Ordering::Relaxed);
    let samples = sampler.join().unwrap();
    arrivals.0.store(true, std::sync::atomic::Ordering::Relaxed);
    let arrived: std::collections::HashMap<i64, i64> = arrivals.1.join().unwrap().into_iter().collect();
    assert!(peer.status.success(), "peer failed: {}", String::from_utf8_lossy(&peer.stdout));
    let out: serde_json::Value = serde_json::from_slice(peer.stdout.trim_ascii()).expect("the peer's JSON line");
    eprintln!("peer: {out}");
    std::thread::sleep(Duration::from_millis(1200)); // two status writes after the peer fell silent
    let report = bridge.status().expect("status of the run under test");
    let n = |v: &serde_json::Value| v.as_u64().unwrap_or(0);

    // Every message type the bridge publishes, decoded field for field by Cyclone DDS.
    for (topic, got) in out["received"].as_object().unwrap() {
        assert!(n(got) > 0, "{topic}: nothing arrived");
        assert_eq!(n(&out["bad"][topic]), 0, "{topic}: messages that failed their checks");
    }
    // What went out on the topics the peer's own scans drive equals what arrived: nothing is
    // published there once the peer is quiet. The peers' scans never pause: at most what was sent.
    for topic in ["/swarm/v0/s0/scan", "/swarm/detections", "/swarm/tracks", "/swarm/collision_warning", "/tf", "/swarm/markers"] {
        assert_eq!(row(&report, topic).messages, n(&out["received"][topic]), "{topic}: sent against received");
    }
    for topic in ["/swarm/v1/s0/scan", "/swarm/v2/s0/scan"] {
        assert!(n(&out["received"][topic]) <= row(&report, topic).messages);
    }

    // Its scans became the ego's, and detections: every scan sent was taken (or refused by reason).
    let scans = row(&report, "/scan");
    let sent_scans = n(&out["sent"]["/scan"]) + out["sent_bad"].as_object().unwrap().iter().filter(|(k, _)| !k.starts_with("odometry")).map(|(_, v)| n(v)).sum::<u64>();
    let rejected: u64 = scans.rejected.iter().sum();
    assert_eq!(scans.messages + rejected + scans.dropped, sent_scans, "/scan: taken + refused + dropped against sent");
    assert_eq!(scans.dropped, 0);
    use swarm_ros2::Rejection as R;
    for (why, count) in [(R::Malformed, 2), (R::NoValidBeam, 1), (R::Geometry, 1), (R::Future, 1), (R::Stale, 1)] {
        assert_eq!(scans.rejected[why as usize], count, "/scan refused as {}: {:?}", why.name(), scans.rejected);
    }
    let odometry = row(&report, "/odom");
    assert_eq!(odometry.rejected[R::NotFinite as usize], 1);
    assert_eq!(odometry.messages, n(&out["sent"]["/odom"]));
    assert!(n(&out["detections"]) > 0, "no vehicle detected from the ROS scans");
    assert!(n(&out["detections_after_bad_input"]) > 0, "the pipeline did not go on after the bad input");
    // … and `swarm status` says so, per topic and reason.
    let status = Command::new(env!("CARGO_BIN_EXE_swarm")).args(["status", "--prefix", &bridge_prefix]).output().unwrap();
    let text = String::from_utf8_lossy(&status.stdout);
    let scan_line = text.lines().find(|l| l.starts_with("/scan ")).unwrap_or_else(|| panic!("no /scan row in:\n{text}"));
    for says in ["2 malformed", "1 no valid beam", "1 geometry", "1 future", "1 stale"] {
        assert!(scan_line.contains(says), "{scan_line:?} lacks {says:?}");
    }
    let stage = report.stages.iter().find(|s| s.name == "ros2").unwrap();
    assert_eq!((stage.restarts, stage.pid), (0, bridge_pid), "the bridge restarted");
    // The bridge's hop, DDS write (Cyclone) → scan in iceoryx2, beside one iceoryx2 hop of the
    // same scan measured here (publisher stamp → subscriber has it).
    let mut bridge_hop: Vec<f64> = out["published"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|p| {
            let (stamp, written) = (p[0].as_i64()?, p[1].as_i64()?);
            arrived.get(&stamp).map(|&at| (at - written) as f64 / 1e3)
        })
        .collect();
    assert!(bridge_hop.len() as u64 >= n(&out["sent"]["/scan"]) * 9 / 10, "scans seen arriving: {}", bridge_hop.len());
    let iceoryx2_hop = one_hop_us(&bridge_prefix, 250);
    let pct = |v: &mut Vec<f64>, q: f64| {
        v.sort_by(f64::total_cmp);
        v[((v.len() - 1) as f64 * q).round() as usize]
    };
    let mut iceoryx2_hop = iceoryx2_hop;
    eprintln!(
        "ROS write → scan in iceoryx2: p50 {:.0} µs, p99 {:.0} µs ({} scans); one iceoryx2 hop of a 541-beam scan: p50 {:.0} µs, p99 {:.0} µs",
        pct(&mut bridge_hop, 0.5),
        pct(&mut bridge_hop, 0.99),
        bridge_hop.len(),
        pct(&mut iceoryx2_hop, 0.5),
        pct(&mut iceoryx2_hop, 0.99)
    );
    let window = [n(&out["forwarded_ns"][0]) as i64, n(&out["forwarded_ns"][1]) as i64];
    let at = |t: i64| samples.iter().find(|s| s.0 >= t).or(samples.last()).unwrap();
    let (from, until) = (at(window[0]), at(window[1]));
    let (cpu, wall) = (until.1 - from.1, (until.0 - from.0) as f64);
    let in_window = out["published"].as_array().unwrap().iter().filter(|p| (window[0]..=window[1]).contains(&p[1].as_i64().unwrap_or(0))).count();
    let rate = in_window as f64 / ((window[1] - window[0]) as f64 * 1e-9);
    eprintln!(
        "bridge while the peer forwarded ({:.1} s, {rate:.1} ROS scans/s in, every output subscribed): {:.1} % of a core, {:.0} µs CPU per ego scan",
        wall * 1e-9,
        cpu as f64 / wall * 100.0,
        cpu as f64 / 1e3 / (rate * wall * 1e-9)
    );

    assert!(bridge.stop() && driver.stop(), "a run did not stop cleanly");
    drop((bridge, driver));
    for prefix in [&driver_prefix, &bridge_prefix] {
        assert!(common::leftovers(prefix).is_empty(), "left behind: {:?}", common::leftovers(prefix));
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// One iceoryx2 hop of a 541-beam scan in `prefix`, `count` times (µs): loaned, written, stamped
/// and sent in one thread, woken and taken in another, 20 ms apart (a scan's pace, the
/// subscriber asleep in between).
fn one_hop_us(prefix: &str, count: usize) -> Vec<f64> {
    let topic = "test/ros2-hop";
    let rt = swarm_runtime::Runtime::new(prefix, "test-ros2-hop-pub").unwrap();
    let publisher = rt.publisher::<swarm_schemas::LaserScan>(topic).unwrap();
    let receiver = {
        let prefix = prefix.to_string();
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let thread = std::thread::spawn(move || {
            let rt = swarm_runtime::Runtime::new(&prefix, "test-ros2-hop-sub").unwrap();
            let sub = rt.subscriber::<swarm_schemas::LaserScan>(topic).unwrap();
            ready_tx.send(()).unwrap();
            let mut hops = Vec::with_capacity(count);
            while hops.len() < count {
                match sub.receive_timeout(Duration::from_secs(2)) {
                    Ok(Some(scan)) => hops.push((swarm_schemas::host_now_ns() - scan.header.stamp.ns) as f64 / 1e3),
                    _ => break,
                }
            }
            hops
        });
        ready_rx.recv().unwrap();
        thread
    };
    std::thread::sleep(Duration::from_millis(100));
    for _ in 0..count {
        publisher
            .publish(|scan| {
                let _ = scan.ranges.copy_from_slice(&[2.0; 541]);
                scan.header.stamp.ns = swarm_schemas::host_now_ns();
                true
            })
            .unwrap();
        std::thread::sleep(Duration::from_millis(20));
    }
    let hops = receiver.join().unwrap();
    assert_eq!(hops.len(), count, "the hop's subscriber lost scans");
    hops
}
