//! Segmentation, lines and detection on real recorded scans (tests/fixtures/real-scans).

mod common;

use rand::SeedableRng;
use swarm::chain::{Chain, ChainConfig};
use swarm_schemas::{DetectionSet, LaserScan, LineScan, PointScan, Pose2};
use swarm_segment::{fit_line, LineExtractor, SegmentConfig};
use swarm_sensor_model::BeamModel;
use swarm_sim::Footprint;
use swarm_transform::ScanTransformer;

/// Asserts the properties every extraction must have, whatever the scene.
fn check(scan: &LaserScan, name: &str) -> (PointScan, LineScan) {
    let mut points = PointScan::default();
    ScanTransformer::new().transform(scan, 0, &Pose2::default(), &mut points).expect("valid geometry");
    // Invalid beams never become points, and every beam is accounted for.
    for p in points.points.iter() {
        assert!(p.range.is_finite() && p.range >= scan.range_min && p.range <= scan.range_max, "{name}: bad point {p:?}");
        assert!(p.position.x.is_finite() && p.position.y.is_finite());
    }
    assert_eq!(points.points.len() + points.invalid.total() as usize, scan.ranges.len(), "{name}");
    let nan = scan.ranges.iter().filter(|r| r.is_nan()).count();
    let zero = scan.ranges.iter().filter(|r| **r <= 0.0).count();
    assert_eq!(points.invalid.nan as usize, nan, "{name}");
    assert_eq!(points.invalid.non_positive as usize, zero, "{name}");

    let mut extractor = LineExtractor::new(SegmentConfig::default());
    let mut lines = LineScan::default();
    let stats = extractor.extract(&points, &mut lines);
    assert_eq!(stats.overflow, 0, "{name}");
    let pts = points.points.as_slice();
    for seg in lines.segments.iter() {
        for k in seg.first_point as usize + 1..=seg.last_point as usize {
            // No segment bridges a no-return gap or a breakpoint.
            assert_eq!(pts[k].beam, pts[k - 1].beam + 1, "{name}: segment {seg:?} bridges skipped beams at {k}");
            assert!(
                !extractor.is_breakpoint(&pts[k - 1], &pts[k], points.angle_increment as f64),
                "{name}: segment bridges a breakpoint"
            );
        }
    }
    for line in lines.lines.iter() {
        let (a, b) = (line.first_point as usize, line.last_point as usize);
        let seg = lines.segments[line.segment as usize];
        assert!(a >= seg.first_point as usize && b <= seg.last_point as usize, "{name}: line outside its segment");
        let fit = fit_line(&pts[a..=b]);
        for p in &pts[a..=b] {
            let d = fit.distance(p.position);
            assert!(d <= SegmentConfig::default().split_distance + 1e-6, "{name}: point {d} m off its line");
        }
    }
    (points, lines)
}

#[test]
fn lms111_scans_segment_into_valid_lines() {
    let mut total_lines = 0;
    for (name, scan) in common::lms111_scans() {
        assert_eq!(scan.ranges.len(), 541);
        let (points, lines) = check(&scan, &name);
        assert!(points.invalid.non_positive > 0, "{name}: the fixture has 0.0 (no return) beams");
        total_lines += lines.lines.len();
    }
    assert!(total_lines >= 30, "real indoor scans show walls: {total_lines} lines");
}

#[test]
fn carmen_log_with_nans_segments_into_valid_lines() {
    let scans = common::carmen_scans();
    assert_eq!(scans.len(), 778);
    let mut nans = 0;
    for (i, s) in scans.iter().enumerate() {
        let (points, _) = check(&s.scan, &format!("carmen scan {i}"));
        nans += points.invalid.nan;
    }
    assert!(nans > 10_000, "the log's NaN ranges are rejected and counted: {nans}");
}

/// Smallest distance from any valid recorded point to the outline `(pose, footprint)`.
fn clearance(points: &PointScan, pose: &Pose2, footprint: Footprint) -> f64 {
    let (c, s) = (pose.theta.cos(), pose.theta.sin());
    points
        .points
        .iter()
        .map(|p| {
            let (dx, dy) = (p.position.x as f64 - pose.x, p.position.y as f64 - pose.y);
            let (u, v) = (c * dx + s * dy, -s * dx + c * dy);
            let (du, dv) = ((u.abs() - footprint.length / 2.0).max(0.0), (v.abs() - footprint.width / 2.0).max(0.0));
            du.hypot(dv)
        })
        .fold(f64::INFINITY, f64::min)
}

/// The verifier's configuration with the end evidence on (`[verify] end_check = true`).
fn with_end_check() -> ChainConfig {
    let mut config = ChainConfig::default();
    config.verify.end_check = true;
    config
}

#[test]
fn vehicle_inserted_into_real_scans_is_detected_at_its_pose() {
    let (found, tried) = inserted_vehicles_found(&ChainConfig::default());
    assert!(found as f64 >= 0.9 * tried as f64, "detected {found} of {tried}");
}

#[test]
fn with_the_end_check_vehicles_inserted_into_real_scans_are_still_found() {
    let (found, tried) = inserted_vehicles_found(&with_end_check());
    assert!(found as f64 >= 0.9 * tried as f64, "detected {found} of {tried}");
}

/// Vehicles inserted into the LMS111 scans in free space: (found at their pose, tried).
fn inserted_vehicles_found(config: &ChainConfig) -> (usize, usize) {
    let model = BeamModel::sick_s300();
    let unloaded = Footprint { length: 0.70, width: 0.50 };
    let loaded = Footprint { length: 0.80, width: 0.60 };
    let mut rng = rand::rngs::StdRng::seed_from_u64(5);
    let mut chain = Chain::new(config);
    let mut out = DetectionSet::default();
    let mut transformer = ScanTransformer::new();
    let mut recorded_points = PointScan::default();
    let (mut tried, mut found) = (0, 0);
    for (name, recorded) in common::lms111_scans() {
        transformer.transform(&recorded, 0, &Pose2::default(), &mut recorded_points).unwrap();
        // Vehicles stand in free space: poses on a grid, at least 0.4 m from every recorded point.
        let mut placed = 0;
        for k in 0..200 {
            let pose = Pose2::new(1.2 + (k % 7) as f64 * 0.6, -3.0 + (k / 7 % 9) as f64 * 0.7, k as f64 * 0.37);
            let footprint = if k % 2 == 0 { unloaded } else { loaded };
            if placed == 4 || clearance(&recorded_points, &pose, footprint) < 0.4 {
                continue;
            }
            let mut scan = recorded;
            let hits = swarm_sim::insert_vehicle(&mut scan, &pose, footprint, &model, 0.01, &mut rng);
            if hits < 10 {
                continue;
            }
            placed += 1;
            tried += 1;
            chain.reset();
            chain.add_scan(&scan, 0, &Pose2::default()).unwrap();
            chain.detect(&Pose2::default(), 1, &mut out);
            match out.detections.iter().find(|d| (d.pose.x - pose.x).hypot(d.pose.y - pose.y) < 0.05) {
                Some(d) => {
                    let dh = swarm::eval::heading_error_mod_pi(d.pose.theta, pose.theta);
                    assert!(dh < 3f64.to_radians(), "{name} pose {k}: heading off by {:.1}°", dh.to_degrees());
                    assert_eq!(d.loaded, (k % 2) as u8, "{name} pose {k}: wrong outline");
                    found += 1;
                }
                None => eprintln!("{name} pose {k} {pose:?}: {hits} beams, not detected"),
            }
        }
    }
    assert!(tried >= 18, "enough insertions visible: {tried}");
    eprintln!("detected {found} of {tried} inserted vehicles");
    (found, tried)
}

/// Verified vehicles in real scans that show none: (total, scans with any), ego only, no map.
fn false_vehicles(scans: &[(swarm_schemas::LaserScan, Pose2)], verbose: bool) -> (usize, usize) {
    false_vehicles_with_map(&ChainConfig::default(), scans, None, verbose)
}

/// Like [`false_vehicles`], with an occupancy map as the static-map prior.
fn false_vehicles_with_map(
    config: &ChainConfig,
    scans: &[(swarm_schemas::LaserScan, Pose2)],
    map: Option<&swarm_map::OccupancyMap>,
    verbose: bool,
) -> (usize, usize) {
    let mut chain = Chain::new(config);
    chain.verifier.set_static_grid(map);
    let mut out = DetectionSet::default();
    let (mut total, mut scans_with) = (0, 0);
    for (i, (scan, pose)) in scans.iter().enumerate() {
        let mut scan = *scan;
        scan.header.vehicle_pose = *pose; // the ego's own scan: its vehicle is the ego
        chain.reset();
        chain.add_scan(&scan, 0, pose).unwrap();
        chain.detect(pose, 1, &mut out);
        chain.verifier.remember(pose, &out);
        total += out.detections.len();
        scans_with += (!out.detections.is_empty()) as usize;
        if verbose {
            for d in out.detections.iter() {
                let sc = chain.verifier.scores().iter().find(|s| {
                    s.verified && {
                        let c = &chain.slots()[s.scan].candidates.candidates[s.candidate];
                        (c.pose.x - d.pose.x).hypot(c.pose.y - d.pose.y) < 0.1
                    }
                });
                let shape = sc.map(|s| chain.slots()[s.scan].candidates.candidates[s.candidate].shape);
                eprintln!(
                    "scan {i}: false vehicle at ({:.2}, {:.2}) θ {:.2} loaded {} shape {shape:?} score {sc:?}",
                    d.pose.x, d.pose.y, d.pose.theta, d.loaded
                );
            }
        }
    }
    (total, scans_with)
}

#[test]
fn real_scans_without_vehicles_give_no_false_vehicles() {
    let verbose = std::env::var_os("SWARM_VERBOSE").is_some();
    let carmen: Vec<_> = common::carmen_scans().into_iter().map(|s| (s.scan, s.laser_pose)).collect();
    let lms: Vec<_> = common::lms111_scans().into_iter().map(|(_, s)| (s, Pose2::default())).collect();
    let (c_total, c_scans) = false_vehicles(&carmen, verbose);
    let (l_total, l_scans) = false_vehicles(&lms, verbose);
    eprintln!(
        "false vehicles: CARMEN {c_total} in {c_scans} of {} scans ({:.3}/scan), LMS111 {l_total} in {l_scans} of {}",
        carmen.len(),
        c_total as f64 / carmen.len() as f64,
        lms.len()
    );
    // Today's figures as a ceiling, so that no change makes them worse; issue 10's targets
    // (≤ 0.05 per scan on CARMEN, 0 on LMS111) are not met yet. SWARM_VERBOSE=1 lists them.
    assert!(c_total <= 346 && l_total <= 3, "false vehicles: CARMEN {c_total}, LMS111 {l_total}");
}

#[test]
fn with_a_map_built_from_the_log_the_carmen_scans_give_almost_no_false_vehicles() {
    let carmen: Vec<_> = common::carmen_scans().into_iter().map(|s| (s.scan, s.laser_pose)).collect();
    let map = carmen_map(&carmen);
    let (total, scans_with) =
        false_vehicles_with_map(&ChainConfig::default(), &carmen, Some(&map), std::env::var_os("SWARM_VERBOSE").is_some());
    let per_scan = total as f64 / carmen.len() as f64;
    eprintln!(
        "with the built map ({} × {} cells, {} occupied): CARMEN {total} false vehicles in {scans_with} of {} scans ({per_scan:.4}/scan)",
        map.width,
        map.height,
        map.occupied(),
        carmen.len()
    );
    // Issue 10's target is ≤ 0.01 per scan; measured 0.086 (67 in 778 scans, from 346 without the
    // map): the rest stand where the built map is free (seen empty in the other scans: things
    // that moved) or where only a short seen side rests on it. Today's figure is the ceiling,
    // so that no change makes it worse.
    assert!(total <= 67, "{total} false vehicles in {} scans", carmen.len());
}

/// `swarm map build --from laserazosSM3.log`: the map from the log's own laser poses.
fn carmen_map(carmen: &[(LaserScan, Pose2)]) -> swarm_map::OccupancyMap {
    let mut builder = swarm_map::MapBuilder::new(0.05);
    for (scan, pose) in carmen {
        builder.add(*pose, scan);
    }
    builder.build().unwrap()
}

/// Issue 10's real-scan targets, met with the end evidence: the false vehicles of the CARMEN log
/// were mostly pieces of wall cut by the 180° field of view or split off at a gap, with the
/// outline's body in the unseen space behind.
#[test]
fn with_the_end_check_real_scans_give_few_false_vehicles() {
    let verbose = std::env::var_os("SWARM_VERBOSE").is_some();
    let carmen: Vec<_> = common::carmen_scans().into_iter().map(|s| (s.scan, s.laser_pose)).collect();
    let lms: Vec<_> = common::lms111_scans().into_iter().map(|(_, s)| (s, Pose2::default())).collect();
    let config = with_end_check();
    let (c_total, c_scans) = false_vehicles_with_map(&config, &carmen, None, verbose);
    let (l_total, _) = false_vehicles_with_map(&config, &lms, None, verbose);
    let map = carmen_map(&carmen);
    let (m_total, _) = false_vehicles_with_map(&config, &carmen, Some(&map), verbose);
    let per_scan = |n: usize| n as f64 / carmen.len() as f64;
    eprintln!(
        "end check: CARMEN {c_total} false vehicles in {c_scans} of {} scans ({:.4}/scan), LMS111 {l_total}; with the built map {m_total} ({:.4}/scan)",
        carmen.len(),
        per_scan(c_total),
        per_scan(m_total)
    );
    assert!(per_scan(c_total) <= 0.05, "CARMEN, no map: {c_total} false vehicles");
    assert_eq!(l_total, 0, "LMS111: {l_total} false vehicles");
    // Target ≤ 0.01 per scan with the map; measured 13 (0.0167): today's figure as the ceiling.
    assert!(m_total <= 13, "CARMEN with the built map: {m_total} false vehicles");
}
