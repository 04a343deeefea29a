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
            // No segment bridges a no-return gap longer than `bridge_missing_beams`, or a breakpoint.
            let skipped = pts[k].beam - pts[k - 1].beam - 1;
            let most = extractor.config().bridge_missing_beams;
            assert!(skipped <= most, "{name}: segment {seg:?} bridges {skipped} skipped beams at {k}");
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

#[test]
fn vehicle_inserted_into_real_scans_is_detected_at_its_pose() {
    let (found, tried) = inserted_vehicles_found(&ChainConfig::default());
    assert!(found as f64 >= 0.9 * tried as f64, "detected {found} of {tried}");
}

/// Issue 10's insertion target: vehicles of every size within ±3 cm of an outline, any heading,
/// 1–8 m from the scanner, inserted into the LMS111 scans and every 5th scan of the CARMEN log,
/// one vehicle per trial (as the first insertion test) and a fresh chain per trial: no track to
/// lean on. Each stands in free space and wholly inside the field of view (a vehicle cut by the
/// field of view's edge is the shape `PartialSide` stands for, a view no single scan can confirm).
/// The target counts the vehicles that the recorded scene leaves in full view; those that a
/// recorded object hides in part are counted apart (see the assertion's comment).
#[test]
fn inserted_vehicles_of_any_size_and_heading_are_found_where_they_stand() {
    let verbose = std::env::var_os("SWARM_VERBOSE").is_some();
    let model = BeamModel::sick_s300();
    let nominal = [Footprint { length: 0.70, width: 0.50 }, Footprint { length: 0.80, width: 0.60 }];
    let mut rng = rand::rngs::StdRng::seed_from_u64(10);
    let config = ChainConfig::default();
    let mut out = DetectionSet::default();
    let mut transformer = ScanTransformer::new();
    let mut recorded_points = PointScan::default();
    let mut chain = Chain::new(&config);
    let mut scans: Vec<(LaserScan, Pose2)> = common::lms111_scans().into_iter().map(|(_, s)| (s, Pose2::default())).collect();
    scans.extend(common::carmen_scans().into_iter().step_by(5).map(|c| (c.scan, c.laser_pose)));
    // (tried, found) in full view and in part hidden; detections; position errors in full view.
    let (mut clear, mut hidden, mut detections, mut errors) = ((0usize, 0usize), (0usize, 0usize), 0usize, Vec::new());
    for (recorded, laser_pose) in &scans {
        let mut recorded = *recorded;
        recorded.header.vehicle_pose = *laser_pose;
        transformer.transform(&recorded, 0, laser_pose, &mut recorded_points).unwrap();
        let mut empty = recorded;
        empty.ranges.as_mut_slice().fill(f32::NAN);
        let fov = (recorded.angle_min as f64, recorded.beam_angle(recorded.ranges.len() - 1) as f64);
        let inc = recorded.angle_increment as f64;
        let mut trials = 0;
        for _ in 0..300 {
            if trials == 2 {
                break;
            }
            use rand::Rng;
            let loaded = rng.random_bool(0.5);
            let size = nominal[loaded as usize];
            let footprint = Footprint {
                length: size.length + rng.random_range(-0.03..=0.03),
                width: size.width + rng.random_range(-0.03..=0.03),
            };
            let (range, bearing) = (rng.random_range(1.0..8.0), rng.random_range(fov.0..fov.1));
            let pose = Pose2::new(
                range * bearing.cos(),
                range * bearing.sin(),
                rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
            );
            let inside_fov = corners(&pose, footprint).iter().all(|&(x, y)| {
                let a = y.atan2(x);
                a > fov.0 + inc && a < fov.1 - inc
            });
            if !inside_fov || clearance(&recorded_points, &pose, footprint) < 0.4 {
                continue;
            }
            let mut scan = recorded;
            let visible = swarm_sim::insert_vehicle(&mut scan, &pose, footprint, &model, 0.01, &mut rng);
            if visible < 10 {
                continue;
            }
            // The beams the outline would take in an empty scene: fewer visible = in part hidden.
            let full = swarm_sim::insert_vehicle(&mut empty.clone(), &pose, footprint, &model, 0.01, &mut rng);
            trials += 1;
            chain.reset();
            chain.add_scan(&scan, 0, laser_pose).unwrap();
            chain.detect(laser_pose, 1, &mut out);
            detections += out.detections.len();
            let hit = out.detections.iter().find(|d| {
                (d.pose.x - pose.x).hypot(d.pose.y - pose.y) <= 0.15
                    && swarm::eval::heading_error_mod_pi(d.pose.theta, pose.theta) <= 10f64.to_radians()
            });
            if verbose {
                for d in out.detections.iter().filter(|d| !hit.is_some_and(|h| std::ptr::eq(*d, h))) {
                    eprintln!(
                        "false: ({:.3},{:.3},{:.1}°) loaded {} for {:.2}×{:.2} at ({:.3},{:.3},{:.1}°), {visible} beams",
                        d.pose.x,
                        d.pose.y,
                        d.pose.theta.to_degrees(),
                        d.loaded,
                        footprint.length,
                        footprint.width,
                        pose.x,
                        pose.y,
                        pose.theta.to_degrees()
                    );
                }
                if hit.is_none() && visible == full {
                    eprintln!(
                        "missed: {:.2}×{:.2} at ({:.3},{:.3},{:.1}°), {visible} beams",
                        footprint.length,
                        footprint.width,
                        pose.x,
                        pose.y,
                        pose.theta.to_degrees()
                    );
                }
            }
            let tally = if visible < full { &mut hidden } else { &mut clear };
            tally.0 += 1;
            if let Some(d) = hit {
                tally.1 += 1;
                if visible == full {
                    errors.push((d.pose.x - pose.x).hypot(d.pose.y - pose.y));
                }
            }
        }
    }
    let recall = clear.1 as f64 / clear.0 as f64;
    let hidden_recall = hidden.1 as f64 / hidden.0.max(1) as f64;
    let precision = (clear.1 + hidden.1) as f64 / detections.max(1) as f64;
    let median = swarm::stats::percentile(&mut errors, 50.0);
    eprintln!(
        "inserted into {} real scans: in full view {} vehicles, found {} (recall {recall:.4}); in part hidden {}, found {} \
         (recall {hidden_recall:.4}); {detections} detections (precision {precision:.4}); position median in full view {:.4} m",
        scans.len(),
        clear.0,
        clear.1,
        hidden.0,
        hidden.1,
        median
    );
    assert!(clear.0 >= 200, "enough insertions in full view: {}", clear.0);
    // The insertion is seeded and the chain deterministic: a run repeats to the digit (spread 0),
    // so the floors are today's figures — 284 / 277 in full view, 39 / 7 in part hidden, 288
    // detections, median 0.88 cm — and a change that lowers one fails here.
    assert!(precision >= 0.986, "precision {precision:.4}");
    // Issue 10's targets are recall ≥ 0.97 and a median ≤ 1 cm; measured 0.9754 and 0.89 cm
    // (0.9507 and 1.12 before sides went on through stray returns, legs met across one at the
    // corner and the extent of legs seen whole was weighed against the outline). The misses
    // left in full view are outlines two rectangles fit equally (a 0.6 m side is a loaded
    // width and, from afar, an unloaded length) and sides a recorded object's edge lines up
    // with. The median comes from the size mismatch (0.28 cm with exact sizes, 1.09 cm with
    // the outline's size alone).
    assert!(recall >= 0.975, "recall in full view {recall:.4}");
    assert!(median <= 0.0089, "position median {median:.4} m");
    // A vehicle whose end a recorded object hides looks, in one scan, like a wall piece cut by
    // an occluder; the verifier then wants a second view or a track (see `VerifyConfig::
    // ends_seen_required`), which a single scan cannot give. Today's figure (7 of 39) is the floor.
    assert!(hidden_recall >= 0.179, "recall in part hidden {hidden_recall:.4}");
}

/// The corners of the outline `(pose, footprint)`.
fn corners(pose: &Pose2, footprint: Footprint) -> [(f64, f64); 4] {
    let (c, s) = (pose.theta.cos(), pose.theta.sin());
    let (l, w) = (footprint.length / 2.0, footprint.width / 2.0);
    [(l, w), (-l, w), (-l, -w), (l, -w)].map(|(u, v)| (pose.x + c * u - s * v, pose.y + s * u + c * v))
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

/// Issue 10's real-scan targets: ≤ 0.05 false vehicles per scan on the CARMEN log, none on the
/// LMS111 scans (ego only, no map). The false ones were mostly pieces of wall cut by the 180°
/// field of view or split off at a gap, with the outline's body in the unseen space behind: the
/// end evidence (`end_check`) and the structure memory remove them.
#[test]
fn real_scans_without_vehicles_give_almost_no_false_vehicles() {
    let verbose = std::env::var_os("SWARM_VERBOSE").is_some();
    let carmen: Vec<_> = common::carmen_scans().into_iter().map(|s| (s.scan, s.laser_pose)).collect();
    let lms: Vec<_> = common::lms111_scans().into_iter().map(|(_, s)| (s, Pose2::default())).collect();
    let (c_total, c_scans) = false_vehicles(&carmen, verbose);
    let (l_total, l_scans) = false_vehicles(&lms, verbose);
    let per_scan = c_total as f64 / carmen.len() as f64;
    eprintln!(
        "false vehicles: CARMEN {c_total} in {c_scans} of {} scans ({per_scan:.4}/scan), LMS111 {l_total} in {l_scans} of {}",
        carmen.len(),
        lms.len()
    );
    assert!(per_scan <= 0.05, "CARMEN: {c_total} false vehicles");
    assert_eq!(l_total, 0, "LMS111: {l_total} false vehicles");
    // Without the end evidence, as the seed's method with the structure memory: many more.
    let mut seed_like = ChainConfig::default();
    seed_like.verify.end_check = false;
    let (without, _) = false_vehicles_with_map(&seed_like, &carmen, None, false);
    eprintln!("without the end check: CARMEN {without}");
    assert!(without > 5 * c_total.max(1), "the end check is what removes them: {without} vs {c_total}");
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
    // Issue 10's target: ≤ 0.01 per scan (measured 1 in 778 scans, from 9 without the map; 3
    // before `static_map_clearance`). Fourteen more were one flat 0.59 m face in scans 291–304
    // (a box or cart standing for a few seconds), a vehicle's front seen nearly head-on to the
    // scan and to the map; seen further off its face in scans 281–290, its empty side refuses it
    // (`empty_side_beams`), and since `refusal_frames` that refusal holds while it is seen
    // head-on. (Most of those frames the outline also comes within `static_map_clearance` of the
    // map, so the memory is measured with the clearance off.)
    assert!(per_scan <= 0.01, "{total} false vehicles in {} scans", carmen.len());
    let no_clearance = swarm_detect::VerifyConfig { static_map_clearance: 0.0, ..Default::default() };
    let config = |verify| ChainConfig { verify, ..Default::default() };
    let (with_memory, _) = false_vehicles_with_map(&config(no_clearance), &carmen, Some(&map), false);
    let no_memory = config(swarm_detect::VerifyConfig { refusal_frames: 0, ..no_clearance });
    let (without, _) = false_vehicles_with_map(&no_memory, &carmen, Some(&map), false);
    eprintln!("without static_map_clearance: CARMEN {with_memory}, and without the refusal memory {without}");
    assert!(with_memory <= total + 2, "the clearance removes little else: {with_memory} vs {total}");
    assert!(without > with_memory + 10, "the refusal memory is what removes the box: {without} vs {with_memory}");
}

/// `swarm map build --from laserazosSM3.log`: the map from the log's own laser poses.
fn carmen_map(carmen: &[(LaserScan, Pose2)]) -> swarm_map::OccupancyMap {
    let mut builder = swarm_map::MapBuilder::new(0.05);
    for (scan, pose) in carmen {
        builder.add(*pose, scan);
    }
    builder.build().unwrap()
}
