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

/// A stretch with few map features (`tests/scenarios/long-aisle.toml`: a 70 m aisle whose end
/// walls are beyond the scanner's 30 m in its middle). There the scans fix the vehicles across
/// the aisle only; along it the odometry carries them, and their covariance says so: the gate
/// refuses their scans as "pose uncertain" instead of fusing a drifting pose, nobody is
/// declared lost, and the drift is taken out at the aisle's ends.
#[test]
fn in_a_long_aisle_the_pose_drifts_within_its_covariance_and_is_refused_not_fused() {
    let scenario = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/scenarios/long-aisle.toml");
    let dir = std::env::temp_dir().join(format!("swarm-long-aisle-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let json = dir.join("report.json");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_swarm"))
        .args(["eval", "--scenario", scenario, "--json"])
        .arg(&json)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    std::fs::remove_dir_all(&dir).ok();
    let text = String::from_utf8_lossy(&out.stdout);
    for (id, l) in report["localisation"].as_object().unwrap() {
        let f = |k: &str| l[k].as_f64().unwrap();
        assert_eq!(f("lost"), 0.0, "vehicle {id}: {text}");
        assert!(f("time_not_tracking_s") <= 0.2, "vehicle {id}: {text}");
        // The odometry's 0.2 % scale error over the 30 m without a fix: some 6–11 cm today.
        assert!(f("position_max_m") < 0.2 && f("position_median_m") < 0.015, "vehicle {id}: {text}");
    }
    assert!(report["gate"]["pose_uncertain"].as_u64().unwrap() > 500, "{text}");
    assert_eq!(report["merged_misplaced"].as_u64().unwrap(), 0, "{text}");
    assert!(report["precision"].as_f64().unwrap() >= 0.99, "{text}");
}

/// A vehicle kidnapped (carried 5 m without its wheels turning) in LivingLab: it is found lost
/// or moved within 1 s and relocalised within 3 s; while lost every scan of it is refused by
/// the ego's gate, and before it knows (its first scans from the new place still carry a
/// confident pose) the verifier refuses them for returns past mapped walls: no scan of it is
/// fused with a misplaced pose, so no detection is made from one. At 12 s it lands further
/// down an aisle where its old pose still fits the walls: there the fall of its match's share
/// puts the pose in doubt and the search made then finds it (`doubt_share_ratio`); at 20 s it
/// sees through walls and is lost.
#[test]
fn a_kidnapped_vehicle_is_lost_refused_and_found_again_and_no_misplaced_scan_is_fused() {
    let dir = std::env::temp_dir().join(format!("swarm-kidnap-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let swarm = || std::process::Command::new(env!("CARGO_BIN_EXE_swarm"));
    let out = swarm().args(["eval", "--scenario", "livinglab", "--print-default-scenario"]).output().unwrap();
    let base = String::from_utf8(out.stdout).unwrap();
    for at in [12, 20] {
        let scenario = format!("{base}\n[[events]]\nkind = \"kidnap\"\nvehicle = 1\nat_s = {at}.0\ndistance_m = 5.0\n");
        let (file, json) = (dir.join(format!("kidnap-{at}.toml")), dir.join(format!("report-{at}.json")));
        std::fs::write(&file, scenario).unwrap();
        let scans = (at * 25 + 200).to_string();
        let out = swarm().args(["eval", "--scans", &scans, "--scenario"]).arg(&file).arg("--json").arg(&json).output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        let text = String::from_utf8_lossy(&out.stdout);
        let kidnapped = &report["localisation"]["1"];
        // Not tracking: the start (0.08 s), then lost or moved and confirmed again, under 3 s.
        assert!(kidnapped["time_not_tracking_s"].as_f64().unwrap() < 3.0, "at {at} s: {text}");
        assert!(kidnapped["searches"].as_u64().unwrap() >= 1, "at {at} s: {text}");
        assert!(report["gate"]["pose_lost"].as_u64().unwrap() > 0, "at {at} s, refused while lost: {text}");
        assert_eq!(report["merged_misplaced"].as_u64().unwrap(), 0, "at {at} s: {text}");
        assert_eq!(report["false_with_misplaced"].as_u64().unwrap(), 0, "at {at} s: {text}");
        for quiet in ["0", "2"] {
            assert_eq!(report["localisation"][quiet]["lost"].as_u64().unwrap(), 0, "vehicle {quiet}: {text}");
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}
