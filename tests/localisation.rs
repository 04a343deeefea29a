//! Motion compensation and localisation against the simulator's truth.

use swarm_schemas::{LaserScan, PointScan};
use swarm_sim::{ScanTruth, Scenario, Simulator};
use swarm_transform::ScanTransformer;

/// Distance of `(x, y)` to the nearest segment.
fn distance_to_map(map: &[[f64; 4]], x: f64, y: f64) -> f64 {
    map.iter()
        .map(|s| {
            let (dx, dy) = (s[2] - s[0], s[3] - s[1]);
            let len2 = (dx * dx + dy * dy).max(1e-12);
            let t = (((x - s[0]) * dx + (y - s[1]) * dy) / len2).clamp(0.0, 1.0);
            (x - s[0] - t * dx).hypot(y - s[1] - t * dy)
        })
        .fold(f64::INFINITY, f64::min)
}

/// Median distance to the map of the points of `scan` (in the map frame), from the true pose at
/// the first beam, with or without the sweep's motion.
fn wall_error(scan: &LaserScan, map: &[[f64; 4]], deskew: bool) -> f64 {
    let mut s = *scan;
    if !deskew {
        s.header.vehicle_twist = Default::default();
    }
    let mut out = PointScan::default();
    // The ego frame is the map frame: points come out in map coordinates.
    ScanTransformer::new().transform(&s, 99, &Default::default(), &mut out).unwrap();
    let mut d: Vec<f64> =
        out.points.iter().map(|p| distance_to_map(map, p.position.x as f64, p.position.y as f64)).filter(|d| *d < 0.3).collect();
    d.sort_by(f64::total_cmp);
    d[d.len() / 2]
}

#[test]
fn a_turning_vehicles_sweep_lands_on_the_walls_only_when_compensated() {
    let mut sc = Scenario::livinglab();
    sc.sensor.model.sigma_hit = 1e-4;
    sc.sensor.resolution = 0.0;
    // Vehicle 0 spins at its waypoints: find scans while driving and while turning.
    let map = sc.static_segments();
    let mut sim = Simulator::new(sc);
    let (mut scan, mut truth) = (LaserScan::default(), ScanTruth::default());
    let (mut driving, mut turning) = (None, None);
    for seq in 0..600 {
        sim.scan(0, seq, &mut scan, &mut truth);
        let tw = scan.header.vehicle_twist;
        if tw.vx.abs() > 0.5 && driving.is_none() {
            driving = Some(scan);
        }
        if tw.omega.abs() > 0.3 && turning.is_none() {
            turning = Some(scan);
        }
    }
    for (what, scan) in [("driving", driving.expect("a scan while driving")), ("turning", turning.expect("a scan while turning"))]
    {
        let (with, without) = (wall_error(&scan, &map, true), wall_error(&scan, &map, false));
        eprintln!(
            "{what}: twist {:?}: median distance to the walls {with:.4} m compensated, {without:.4} m not",
            scan.header.vehicle_twist
        );
        // Turning: the beams' directions are exact; driving: the part of the travel along each
        // beam is compensated, the part across it (≤ 3 cm at the sweep's end) is not yet.
        match what {
            "turning" => assert!(with < 0.002 && without > 3.0 * with, "{what}: {with} / {without}"),
            _ => assert!(with < 0.005, "{what}: {with}"),
        }
    }
}
