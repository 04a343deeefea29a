//! Plug-in sensors: an executable named in the configuration is supervised like a built-in
//! stage, and the merge gate and detector use its scans without runtime code changes; a plug-in
//! that publishes garbage or dies does not stop the pipeline.

mod common;

use std::path::PathBuf;
use std::time::Duration;

use common::{unique_prefix, Instance};
use swarm_runtime::{topics, Runtime};
use swarm_schemas::DetectionSet;

fn plugin_binary() -> PathBuf {
    let p = PathBuf::from(env!("CARGO_BIN_EXE_swarm")).with_file_name("swarm-rear-scanner");
    assert!(
        p.exists(),
        "{} missing: build it first: `cargo build --workspace --release` (the README test command does)",
        p.display()
    );
    p
}

fn config_with_plugin(prefix: &str, fault: Option<&str>) -> PathBuf {
    let dir = std::env::temp_dir().join(prefix);
    std::fs::create_dir_all(&dir).unwrap();
    let fault = fault.map_or(String::new(), |f| format!(", fault = \"{f}\""));
    let text = format!(
        "{}\n[[plugins]]\nname = \"rear-scanner\"\ncommand = \"{}\"\nvehicle = 0\nsensor = 1\nconfig = {{ mount = {{ x = -0.30, y = 0.0, theta = 3.141592653589793 }}{fault} }}\n",
        swarm::supervisor::config::DEFAULT_VEHICLE_TOML,
        plugin_binary().display()
    );
    let path = dir.join("vehicle.toml");
    std::fs::write(&path, text).unwrap();
    path
}

fn detections_for(prefix: &str, time: Duration) -> usize {
    let rt = Runtime::new(prefix, "test-observer").unwrap();
    let sub = rt.subscriber::<DetectionSet>(topics::DETECTIONS).unwrap();
    let end = std::time::Instant::now() + time;
    let mut n = 0;
    while std::time::Instant::now() < end {
        n += sub.receive_timeout(Duration::from_millis(100)).unwrap().is_some() as usize;
    }
    n
}

#[test]
fn a_rear_scanner_plugin_is_supervised_and_merged() {
    let prefix = unique_prefix("plug");
    let config = config_with_plugin(&prefix, None);
    let instance = Instance::start(&prefix, Some(&config), 12.0);
    instance.wait_running(Duration::from_secs(8));
    // Rates over seconds: a freeze of this VM (up to 2.2 s) during one is measured again.
    common::retry_if_frozen(3, || {
        let detections = detections_for(&prefix, Duration::from_secs(3));
        ensure!(detections > 20, "{detections} detection sets in 3 s");
        let status = instance.status().unwrap();
        let plugin = status.stages.iter().find(|s| s.name == "rear-scanner").unwrap();
        assert_eq!(plugin.state, "running");
        ensure!(plugin.out_per_s > 10.0, "{plugin:?}");
        assert!(plugin.max_rss_mib > 1.0 && plugin.max_rss_mib <= 20.0, "{plugin:?}");
        // Per ego frame the gate now merges three scans: two peers and the rear scanner.
        let detect = status.stages.iter().find(|s| s.name == "detect").unwrap();
        let frames = detect.counters[0] + detect.counters[1] + detect.counters[2];
        ensure!(status.gate.merged as f64 > 2.5 * (frames as f64 / 3.0), "{:?} {:?}", status.gate, detect);
        Ok(())
    });
    std::fs::remove_dir_all(std::env::temp_dir().join(&prefix)).ok();
}

#[test]
fn a_plugin_publishing_garbage_is_rejected_and_counted() {
    let prefix = unique_prefix("junk");
    let config = config_with_plugin(&prefix, Some("garbage"));
    let instance = Instance::start(&prefix, Some(&config), 40.0);
    instance.wait_running(Duration::from_secs(8));
    common::retry_if_frozen(3, || {
        let detections = detections_for(&prefix, Duration::from_secs(3));
        ensure!(detections > 20, "pipeline keeps running: {detections} detection sets in 3 s");
        Ok(())
    });
    // A count, not a rate: it must pass 20 (two thirds of the plug-in's 25 scans/s are rejected
    // by transform), however long a freeze of this VM held everything back (one CI run saw 20).
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    let status = loop {
        let status = instance.status().unwrap();
        let transform = status.stages.iter().find(|s| s.name == "transform").unwrap();
        if transform.rejected > 20 {
            break status;
        }
        assert!(std::time::Instant::now() < deadline, "garbage rejected and counted: {transform:?}");
        // The status file is written every 500 ms.
        std::thread::sleep(Duration::from_millis(100));
    };
    assert!(
        status.stages.iter().filter(|s| s.name != "rear-scanner").all(|s| s.restarts == 0),
        "no stage crashed: {:?}",
        status.stages
    );
    std::fs::remove_dir_all(std::env::temp_dir().join(&prefix)).ok();
}

#[test]
fn a_plugin_that_dies_is_restarted_and_the_pipeline_goes_on() {
    let prefix = unique_prefix("die");
    let config = config_with_plugin(&prefix, Some("die"));
    let instance = Instance::start(&prefix, Some(&config), 14.0);
    instance.wait_running(Duration::from_secs(8));
    assert!(detections_for(&prefix, Duration::from_secs(4)) > 20);
    let status = instance.status().unwrap();
    let plugin = status.stages.iter().find(|s| s.name == "rear-scanner").unwrap();
    assert!(plugin.restarts >= 1, "{plugin:?}");
    std::fs::remove_dir_all(std::env::temp_dir().join(&prefix)).ok();
}

/// Whether python3 with iceoryx2 runs here; without, the Python tests skip (and fail where
/// `SWARM_REQUIRE_PYTHON` is set, as in CI).
fn python_with_iceoryx2() -> bool {
    let have = std::process::Command::new("python3").args(["-c", "import iceoryx2"]).status().is_ok_and(|s| s.success());
    if !have {
        common::skip_unless_required("SWARM_REQUIRE_PYTHON", "the Python plug-in test needs python3 with iceoryx2 0.10");
    }
    have
}

/// A plug-in written in Python against the `iceoryx2` package (plugins/python/file_scanner.py),
/// replaying a recorded LMS111 scan as vehicle 7: supervised, its scans taken by the pipeline
/// field for field (the ctypes layout is the Rust one) and merged by the gate.
#[test]
fn a_python_plugin_publishes_scans_the_pipeline_takes_and_merges() {
    if !python_with_iceoryx2() {
        return;
    }
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let fixture = root.join("tests/fixtures/real-scans/lms111-kam3k/laser_scan_1.json");
    let prefix = unique_prefix("py");
    let dir = std::env::temp_dir().join(&prefix);
    std::fs::create_dir_all(&dir).unwrap();
    let config = dir.join("vehicle.toml");
    std::fs::write(
        &config,
        format!(
            "{}\n[[plugins]]\nname = \"py-scanner\"\ncommand = \"{}\"\nvehicle = 7\nsensor = 0\n\
             config = {{ files = [\"{}\"], rate_hz = 25.0, pose = [2.0, 3.0, 0.5] }}\n",
            swarm::supervisor::config::DEFAULT_VEHICLE_TOML,
            root.join("plugins/python/file_scanner.py").display(),
            fixture.display()
        ),
    )
    .unwrap();
    let instance = Instance::start(&prefix, Some(&config), 15.0);
    instance.wait_running(Duration::from_secs(10));
    std::thread::sleep(Duration::from_secs(2));

    // The scans as the pipeline's transform stage receives them: every field as the plug-in wrote it.
    let rt = Runtime::new(&prefix, "test-observer").unwrap();
    let sub = rt.subscriber::<swarm_schemas::LaserScan>(&topics::scan(7, 0)).unwrap();
    common::retry_if_frozen(3, || {
        while sub.receive().unwrap().is_some() {}
        let scan = *sub.receive_timeout(Duration::from_secs(2)).unwrap().expect("a scan from the Python plug-in");
        let expected = swarm_scan_file::parse_json(&std::fs::read_to_string(&fixture).unwrap(), 30.0).unwrap();
        assert_eq!((scan.header.vehicle_id, scan.header.sensor_id), (7, 0));
        assert_eq!(scan.header.vehicle_pose, swarm_schemas::Pose2::new(2.0, 3.0, 0.5));
        assert_eq!(scan.ranges.len(), expected.ranges.len());
        assert_eq!(scan.ranges.as_slice(), expected.ranges.as_slice(), "ranges bit for bit");
        assert!(
            (scan.angle_min - expected.angle_min).abs() < 1e-6 && (scan.angle_increment - expected.angle_increment).abs() < 1e-7
        );
        let age_ms = (swarm_schemas::host_now_ns() - scan.header.stamp.ns) as f64 / 1e6;
        ensure!((0.0..500.0).contains(&age_ms), "stamped now: {age_ms} ms old");
        Ok(())
    });
    drop(sub);
    drop(rt);

    // The detect stage's per-stream gate counts: the plug-in's stream is judged and merged. It
    // scans on the run's time base (as the ego scanner does), so its scans are within the 10 ms
    // tolerance of an ego scan unless Python wakes more than ~8 ms late — as it does across a
    // freeze of this VM, when the rate and the share are measured again.
    let rt = Runtime::new(&prefix, "test-gate").unwrap();
    let gate = rt.subscriber::<swarm_schemas::GateStatus>(topics::GATE).unwrap();
    let (mut merged_before, mut attempt) = ((0, 0), 0);
    common::retry_if_frozen(3, || {
        attempt += 1;
        // The rate and the counts are judged over the next seconds, which the freeze watch of
        // this attempt covers (a freeze before it had read as 3.6 scans/s).
        std::thread::sleep(Duration::from_secs(if attempt > 1 { 3 } else { 2 }));
        let status = instance.status().unwrap();
        let plugin = status.stages.iter().find(|s| s.name == "py-scanner").expect("the plug-in is supervised");
        assert_eq!((plugin.state.as_str(), plugin.restarts), ("running", 0), "{plugin:?}");
        ensure!(plugin.out_per_s > 10.0, "{plugin:?}");
        let transform = status.stages.iter().find(|s| s.name == "transform").unwrap();
        assert_eq!(transform.rejected, 0, "no scan refused: {transform:?}");
        while gate.receive().unwrap().is_some() {}
        let g = *gate.receive_timeout(Duration::from_secs(3)).unwrap().expect("gate status");
        let row = *g.streams.iter().find(|r| r.vehicle_id == 7).expect("vehicle 7 is a gate stream");
        eprintln!("gate row: {row:?}");
        // Counted since the previous attempt.
        let (merged, judged) = (row.merged - merged_before.0, row.merged + row.too_old + row.from_the_future - merged_before.1);
        merged_before = (row.merged, row.merged + row.too_old + row.from_the_future);
        assert_eq!(row.clock_not_synchronised, 0, "{row:?}");
        ensure!(merged > 5 && merged * 10 >= judged * 9, "the gate merges the plug-in's scans: {row:?}");
        Ok(())
    });
    std::fs::remove_dir_all(&dir).ok();
}

/// The Python plug-in API's odometry and pose (plugins/python/motion_source.py, vehicle 7): the
/// messages arrive field for field as the Rust types, and the pose history every stamping
/// stage keeps takes them — the odometry as the twist integrated, the pose as the configured
/// origin moved on by it.
#[test]
fn a_python_plugin_publishes_odometry_and_poses_the_pose_history_takes() {
    if !python_with_iceoryx2() {
        return;
    }
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let prefix = unique_prefix("pymotion");
    let rt = Runtime::new(&prefix, "test-observer").unwrap();
    let odometry = rt.subscriber::<swarm_schemas::Odometry>(&topics::odom(7)).unwrap();
    let poses = rt.subscriber::<swarm_schemas::VehiclePose>(&topics::pose(7)).unwrap();
    let mut child = std::process::Command::new(root.join("plugins/python/motion_source.py"))
        .arg("py-motion")
        .env(swarm_runtime::PREFIX_ENV, &prefix)
        .env(
            swarm_runtime::STAGE_CONFIG_ENV,
            "vehicle = 7\nsensor = 0\nrate_hz = 50.0\ntwist = [0.5, 0.0, 0.2]\npose = [2.0, 3.0, 0.5]\n",
        )
        .spawn()
        .unwrap();
    let (mut got_odometry, mut got_poses) = (Vec::new(), Vec::new());
    let t0 = std::time::Instant::now();
    while (got_odometry.len() < 40 || got_poses.len() < 40) && t0.elapsed() < Duration::from_secs(15) {
        if let Some(o) = odometry.receive_timeout(Duration::from_millis(100)).unwrap() {
            got_odometry.push(*o);
        }
        while let Some(p) = poses.receive().unwrap() {
            got_poses.push(*p);
        }
    }
    // SAFETY: signalling our own child.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    child.wait().unwrap();
    drop((odometry, poses));
    drop(rt);
    swarm_runtime::cleanup_instance(&prefix).unwrap();
    assert!(common::leftovers(&prefix).is_empty(), "{:?}", common::leftovers(&prefix));
    assert!(got_odometry.len() >= 40 && got_poses.len() >= 40, "{} odometry, {} poses", got_odometry.len(), got_poses.len());

    let mut history = swarm_localise::PoseHistory::new(7, Default::default());
    for (o, p) in got_odometry.iter().zip(&got_poses) {
        assert_eq!((o.vehicle_id, p.vehicle_id), (7, 7));
        assert_eq!(o.twist, swarm_schemas::Twist2 { vx: 0.5, vy: 0.0, omega: 0.2 });
        // A constant twist: the odometry pose is the twist integrated from the start.
        let since_start = (o.stamp.ns - got_odometry[0].stamp.ns) as f64 * 1e-9;
        let expected = got_odometry[0].pose.compose(&o.twist.motion(since_start));
        assert!((o.pose.x - expected.x).abs() < 1e-6 && (o.pose.theta - expected.theta).abs() < 1e-6, "{o:?}");
        // The pose: origin ∘ odometry, tracking, external.
        let origin = swarm_schemas::Pose2::new(2.0, 3.0, 0.5);
        let at = origin.compose(&o.pose);
        assert!((p.pose.x - at.x).abs() < 1e-9 && (p.pose.y - at.y).abs() < 1e-9 && p.stamp == o.stamp, "{p:?}");
        assert_eq!(
            (p.state, p.source),
            (swarm_schemas::LocalisationState::Tracking as u8, swarm_schemas::PoseSource::External as u8)
        );
        history.add_odometry(o, swarm_schemas::host_now_ns()).unwrap();
        assert!(history.add_estimate(p), "the history takes the plug-in's pose");
    }
    // Asked between two messages, the history answers with the pose moved on by the odometry.
    let (a, b) = (got_odometry[got_odometry.len() - 2], got_odometry[got_odometry.len() - 1]);
    let mid = (a.stamp.ns + b.stamp.ns) / 2;
    let at = history.pose_at(mid).unwrap();
    let origin = swarm_schemas::Pose2::new(2.0, 3.0, 0.5);
    let truth = origin.compose(&a.pose.compose(&a.twist.motion((mid - a.stamp.ns) as f64 * 1e-9)));
    assert!((at.pose.x - truth.x).hypot(at.pose.y - truth.y) < 1e-3, "{at:?} vs {truth:?}");
}
