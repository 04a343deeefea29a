//! One stamp convention for every scan source: `Header.stamp` is the fleet time of the first
//! beam. Each source runs as the real scanner stage process; the scans it publishes are checked
//! against the instants they must carry. (The `s300` source: tests/s300_pty.rs, per telegram.)

mod common;

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use swarm_runtime::{topics, Runtime, PREFIX_ENV, STAGE_CONFIG_ENV};
use swarm_schemas::{host_now_ns, LaserScan};

/// The scanner stage process `name` of instance `prefix`, with `config`.
fn scanner_stage(name: &str, prefix: &str, config: &str) -> Child {
    Command::new(env!("CARGO_BIN_EXE_swarm"))
        .args(["stage", "scanner", name])
        .env(PREFIX_ENV, prefix)
        .env(STAGE_CONFIG_ENV, config)
        .stdout(Stdio::null())
        .spawn()
        .unwrap()
}

/// Stops a stage as the supervisor does (SIGTERM); it must end cleanly.
fn stop(mut child: Child) {
    // SAFETY: signalling our own child.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    assert!(child.wait().unwrap().success(), "the stage stops cleanly");
}

/// A fresh instance prefix `tag…`, its temporary directory, and a recording being written there.
fn recording(tag: &str) -> (String, std::path::PathBuf, std::path::PathBuf, swarm_record::RecordingWriter) {
    let prefix = common::unique_prefix(tag);
    let dir = std::env::temp_dir().join(&prefix);
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("run.mcap");
    let writer = swarm_record::RecordingWriter::create(&path, Default::default()).unwrap();
    (prefix, dir, path, writer)
}

/// Writes a three-beam scan of v0/s0, number `sequence`, stamped `stamp`, into `writer`.
fn record_scan(writer: &mut swarm_record::RecordingWriter, bytes: &mut Vec<u8>, sequence: u64, stamp: swarm_schemas::FleetStamp) {
    let mut scan = LaserScan::default();
    scan.header.sequence = sequence;
    scan.header.stamp = stamp;
    scan.angle_increment = 0.01;
    scan.ranges.copy_from_slice(&[1.0, 2.0, 3.0]).unwrap();
    bytes.clear();
    swarm_record::encode(&scan, bytes).unwrap();
    writer.write(&topics::scan(0, 0), stamp.ns as u64, stamp.ns as u64, bytes).unwrap();
}

/// A scanner stage started with `config`; its first `n` scans with the host instant each was
/// received at. The stage is stopped and the instance cleaned before returning.
fn scans_of(tag: &str, config: &str, n: usize) -> Vec<(LaserScan, i64)> {
    scans_of_with(tag, config, n, |_| {})
}

/// [`scans_of`], calling `beside` with the instance's runtime at least every 100 ms meanwhile
/// (dropped, with the ports it holds, before the instance is cleaned).
fn scans_of_with(tag: &str, config: &str, n: usize, mut beside: impl FnMut(&Runtime)) -> Vec<(LaserScan, i64)> {
    let prefix = common::unique_prefix(tag);
    let rt = Runtime::new(&prefix, "test-observer").unwrap();
    let sub = rt.subscriber::<LaserScan>(&topics::scan(0, 0)).unwrap();
    beside(&rt);
    let child = scanner_stage(tag, &prefix, config);
    let mut got = Vec::new();
    let t0 = Instant::now();
    while got.len() < n && t0.elapsed() < Duration::from_secs(10) {
        beside(&rt);
        if let Some(s) = sub.receive_timeout(Duration::from_millis(100)).unwrap() {
            got.push((*s, host_now_ns()));
        }
    }
    stop(child);
    drop(beside);
    drop(sub);
    drop(rt);
    swarm_runtime::cleanup_instance(&prefix).unwrap();
    assert!(common::leftovers(&prefix).is_empty(), "{:?}", common::leftovers(&prefix));
    assert_eq!(got.len(), n, "{tag}: {} of {n} scans", got.len());
    got
}

#[test]
fn a_simulated_scan_is_stamped_at_its_scan_instant() {
    // Vehicle 0 scans at start + k / 25 Hz (phase 0), and is published when its tick fires (late
    // under load, never early). Its stamp is that instant as the vehicle's fleet clock reads it:
    // with no clock service here, the host clock and the scenario's 1 ms bound; on the virtual
    // clock, the instant within the scenario's bound. Measured again when a freeze of this VM
    // (up to 2.2 s) hit the scans.
    for clock in ["fleet", "virtual"] {
        common::retry_if_frozen(3, || {
            let start = host_now_ns() + 300_000_000;
            let config = format!("vehicle = 0\nsensor = 0\nsource = \"sim\"\nclock = \"{clock}\"\nstart_unix_ns = {start}\n");
            for (scan, received) in &scans_of("sim", &config, 10) {
                let (due, seq) = (start + scan.header.sequence as i64 * 40_000_000, scan.header.sequence);
                let bound = scan.header.stamp.error_bound_ns;
                assert_eq!(bound, 1_000_000, "{clock} seq {seq}: the scenario's bound");
                if clock == "fleet" {
                    assert_eq!(scan.header.stamp.ns, due, "seq {seq}: the host clock at its instant");
                } else {
                    assert!(
                        (scan.header.stamp.ns - due).abs() < bound,
                        "virtual seq {seq}: {} ns off",
                        scan.header.stamp.ns - due
                    );
                }
                let late_ms = (received - due) as f64 / 1e6;
                ensure!((0.0..30.0).contains(&late_ms), "{clock} seq {seq}: published {late_ms} ms after its instant");
            }
            Ok(())
        });
    }
}

#[test]
fn a_simulated_scan_and_its_odometry_are_stamped_through_the_vehicles_fleet_clock() {
    // A clock service's state, as a follower publishes it: fleet time = host + 123.456 ms + 20 ppm
    // from its reference instant, bound 0.3 ms growing at 100 ppm (holdover). Every scan and
    // odometry message of the localised simulated vehicle carries exactly what `FleetClock` makes
    // of its instant; the scenario's own residual error plays no part.
    let reference = host_now_ns();
    let state = swarm_schemas::ClockState {
        vehicle_id: 0,
        status: swarm_schemas::ClockStatus::Holdover as u8,
        reserved: [0; 3],
        local_reference_ns: reference,
        offset_ns: 123_456_000,
        drift_ppb: 20_000.0,
        error_bound_ns: 300_000,
        bound_growth_ns_per_s: 100_000.0,
        master_bound_ns: 0,
        master_reign: 0,
    };
    let start = reference + 500_000_000;
    let config = format!("vehicle = 0\nsensor = 0\nsource = \"sim\"\nlocalised = true\nstart_unix_ns = {start}\n");
    let (mut clock_out, mut odometry_in) = (None, None);
    let received = std::rc::Rc::new(std::cell::RefCell::new(Vec::new()));
    let odometry = received.clone();
    let scans = scans_of_with("simclock", &config, 8, move |rt| {
        let publisher = clock_out.get_or_insert_with(|| rt.publisher::<swarm_schemas::ClockState>(topics::CLOCK).unwrap());
        publisher
            .publish(|s| {
                *s = state;
                true
            })
            .unwrap();
        let input = odometry_in.get_or_insert_with(|| rt.subscriber::<swarm_schemas::Odometry>(&topics::odom(0)).unwrap());
        while let Some(o) = input.receive().unwrap() {
            received.borrow_mut().push(*o);
        }
    });
    let odometry = odometry.borrow();
    let expected = |host_ns: i64| swarm_runtime::clock::fleet_time_at(&state, host_ns).stamp;
    for (scan, _) in &scans {
        let due = start + scan.header.sequence as i64 * 40_000_000;
        assert_eq!(scan.header.stamp, expected(due), "scan {}", scan.header.sequence);
    }
    assert!(scans.iter().any(|(s, _)| s.header.stamp.error_bound_ns > 300_000), "the bound grows in holdover");
    assert!(odometry.len() >= 8, "{} odometry messages", odometry.len());
    for o in odometry.iter() {
        // Odometry at 50 Hz: message k at k × 20 ms.
        let due = start + ((o.stamp.ns - 123_456_000 - start) as f64 / 20e6).round() as i64 * 20_000_000;
        assert_eq!(o.stamp, expected(due), "odometry {}", o.sequence);
    }
}

#[test]
fn a_scan_replayed_from_a_file_is_stamped_back_over_its_sweep() {
    // The tick plays the end of the sweep; the first beam is (beams − 1) × time_increment
    // before it (0 for these files, which give no time per beam), dated by FleetClock (no clock
    // service runs here: the host clock with the stage's 1 ms fallback bound).
    let file = common::fixtures().join("lms111-kam3k/laser_scan_1.json");
    common::retry_if_frozen(3, || {
        let scans = scans_of(
            "file",
            &format!("vehicle = 0\nsensor = 0\nsource = \"file\"\npath = \"{}\"\nrate_hz = 25.0\n", file.display()),
            8,
        );
        for (scan, received) in &scans {
            let sweep_ns = ((scan.ranges.len() - 1) as f64 * scan.time_increment as f64 * 1e9) as i64;
            let age_ms = (received - (scan.header.stamp.ns + sweep_ns)) as f64 / 1e6;
            ensure!((0.0..30.0).contains(&age_ms), "end of sweep {age_ms} ms before receipt");
            assert_eq!(scan.header.stamp.error_bound_ns, 1_000_000);
        }
        let gaps: Vec<f64> = scans.windows(2).map(|w| (w[1].0.header.stamp.ns - w[0].0.header.stamp.ns) as f64 / 1e6).collect();
        ensure!(gaps.iter().all(|g| (20.0..60.0).contains(g)), "stamps 40 ms apart: {gaps:?}");
        Ok(())
    });
}

#[test]
fn a_recorded_scan_keeps_its_stamp_shifted_to_the_replay_start() {
    let (_, dir, path, mut writer) = recording("mcaprec");
    let recorded_ns = [5_000_000_000i64, 5_040_000_000, 5_080_000_000, 5_200_000_000];
    let mut bytes = Vec::new();
    for (k, &ns) in recorded_ns.iter().enumerate() {
        record_scan(&mut writer, &mut bytes, k as u64, swarm_schemas::FleetStamp::new(ns, 400_000));
    }
    writer.finish().unwrap();
    common::retry_if_frozen(3, || {
        let start = host_now_ns() + 300_000_000;
        let scans = scans_of(
            "mcap",
            &format!("vehicle = 0\nsensor = 0\nsource = \"mcap\"\npath = \"{}\"\nstart_unix_ns = {start}\n", path.display()),
            recorded_ns.len(),
        );
        for ((scan, received), &ns) in scans.iter().zip(&recorded_ns) {
            assert_eq!(scan.header.stamp.ns, start + (ns - recorded_ns[0]), "recorded stamp, shifted");
            assert_eq!(scan.header.stamp.error_bound_ns, 400_000, "its bound kept");
            let late_ms = (received - scan.header.stamp.ns) as f64 / 1e6;
            ensure!((0.0..30.0).contains(&late_ms), "sent when due: {late_ms} ms");
        }
        Ok(())
    });
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_carmen_log_plays_its_odometry_stamped_with_its_scans() {
    // Sensor 0 of a CARMEN log publishes the log's odometry fields on v0/odom at each scan's
    // first-beam instant: the recorded odometry a localisation runs on.
    let log = common::fixtures().join("carmen-laserazos/laserazosSM3.log");
    let recorded = swarm_scan_file::parse_carmen(&std::fs::read_to_string(&log).unwrap()).unwrap();
    let prefix = common::unique_prefix("carmenodom");
    let rt = Runtime::new(&prefix, "test-observer").unwrap();
    let scans = rt.subscriber::<LaserScan>(&topics::scan(0, 0)).unwrap();
    let odometry = rt.subscriber::<swarm_schemas::Odometry>(&topics::odom(0)).unwrap();
    let config = format!("vehicle = 0\nsensor = 0\nsource = \"file\"\npath = \"{}\"\nrate_hz = 25.0\n", log.display());
    let child = scanner_stage("carmen", &prefix, &config);
    let (mut got_scans, mut got_odometry) = (Vec::new(), Vec::new());
    let t0 = Instant::now();
    while got_scans.len() < 10 && t0.elapsed() < Duration::from_secs(10) {
        if let Some(s) = scans.receive_timeout(Duration::from_millis(100)).unwrap() {
            got_scans.push(*s);
        }
        while let Some(o) = odometry.receive().unwrap() {
            got_odometry.push(*o);
        }
    }
    stop(child);
    while let Some(o) = odometry.receive().unwrap() {
        got_odometry.push(*o);
    }
    drop((scans, odometry));
    drop(rt);
    swarm_runtime::cleanup_instance(&prefix).unwrap();
    assert!(common::leftovers(&prefix).is_empty(), "{:?}", common::leftovers(&prefix));
    assert_eq!(got_scans.len(), 10);
    for scan in &got_scans {
        let seq = scan.header.sequence;
        let o = got_odometry.iter().find(|o| o.sequence == seq).unwrap_or_else(|| panic!("no odometry for scan {seq}"));
        assert_eq!(o.stamp, scan.header.stamp, "scan {seq}: odometry of the scan's instant");
        assert_eq!(o.pose, recorded[seq as usize].odometry, "scan {seq}: the log's odometry fields");
        assert!(o.twist.is_finite() && o.increment_covariance.iter().all(|v| v.is_finite() && *v >= 0.0));
        if let Some(p) = got_odometry.iter().find(|p| p.sequence + 1 == seq) {
            // The twist is the increment since the previous message over the time between them.
            let dt = (o.stamp.ns - p.stamp.ns) as f64 * 1e-9;
            let moved = o.twist.motion(dt);
            let d = p.pose.between(&o.pose);
            assert!((moved.x - d.x).abs() < 1e-9 && (moved.theta - d.theta).abs() < 1e-9, "{:?} vs {d:?}", o.twist);
        }
    }
}

#[test]
fn a_recording_replays_its_odometry_on_the_time_base_of_its_scans() {
    // Scans of v0/s0 at 40 ms and odometry of vehicle 0 at 20 ms, recorded; the `mcap` source of
    // sensor 0 plays both, the odometry shifted by the same constant as the scans.
    let (prefix, dir, path, mut writer) = recording("mcapodom");
    let t0 = 7_000_000_000i64;
    let mut bytes = Vec::new();
    let mut recorded_odometry = Vec::new();
    for k in 0..10i64 {
        let ns = t0 + k * 20_000_000;
        let o = swarm_schemas::Odometry {
            vehicle_id: 0,
            sequence: k as u64,
            stamp: swarm_schemas::FleetStamp::new(ns, 300_000),
            pose: swarm_schemas::Pose2::new(0.02 * k as f64, 0.0, 0.001 * k as f64),
            twist: swarm_schemas::Twist2 { vx: 1.0, vy: 0.0, omega: 0.05 },
            ..Default::default()
        };
        bytes.clear();
        swarm_record::encode(&o, &mut bytes).unwrap();
        writer.write(&topics::odom(0), ns as u64, ns as u64, &bytes).unwrap();
        recorded_odometry.push(o);
        if k % 2 == 0 {
            record_scan(&mut writer, &mut bytes, k as u64 / 2, swarm_schemas::FleetStamp::new(ns, 300_000));
        }
    }
    writer.finish().unwrap();
    let rt = Runtime::new(&prefix, "test-observer").unwrap();
    let odometry = rt.subscriber::<swarm_schemas::Odometry>(&topics::odom(0)).unwrap();
    let start = host_now_ns() + 300_000_000;
    let config = format!("vehicle = 0\nsensor = 0\nsource = \"mcap\"\npath = \"{}\"\nstart_unix_ns = {start}\n", path.display());
    let child = scanner_stage("mcapodom", &prefix, &config);
    let mut got = Vec::new();
    let begun = Instant::now();
    // The last scan is at 160 ms; the odometry after it (180 ms) is not due before a scan.
    while got.len() < 9 && begun.elapsed() < Duration::from_secs(10) {
        if let Some(o) = odometry.receive_timeout(Duration::from_millis(100)).unwrap() {
            got.push(*o);
        }
    }
    stop(child);
    drop(odometry);
    drop(rt);
    swarm_runtime::cleanup_instance(&prefix).unwrap();
    assert!(common::leftovers(&prefix).is_empty(), "{:?}", common::leftovers(&prefix));
    std::fs::remove_dir_all(&dir).ok();
    assert_eq!(got.len(), 9, "{got:?}");
    for (o, r) in got.iter().zip(&recorded_odometry) {
        assert_eq!(o.stamp.ns, start + (r.stamp.ns - t0), "shifted as the scans are");
        assert_eq!((o.sequence, o.pose, o.twist), (r.sequence, r.pose, r.twist));
    }
}
