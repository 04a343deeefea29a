use super::*;
use swarm_schemas::{LineScan, PointScan};
use swarm_segment::{LineExtractor, SegmentConfig};
use swarm_sim::raycast::{cast_point_scan, push_box, Owner};

/// Points of a 541-beam S300 scan from the origin against rectangles `(pose, length, width)`,
/// rounded to whole cm.
fn scan_of(boxes: &[(Pose2, f64, f64)]) -> PointScan {
    let mut walls = Vec::new();
    for (pose, l, w) in boxes {
        push_box(&mut walls, pose, *l, *w, Owner::Static);
    }
    cast_point_scan(&Pose2::default(), (-135f64).to_radians(), 0.5f64.to_radians(), 541, &walls, 0.01)
}

fn candidates(boxes: &[(Pose2, f64, f64)]) -> CandidateSet {
    let scan = scan_of(boxes);
    let mut lines = LineScan::default();
    LineExtractor::new(SegmentConfig::default()).extract(&scan, &mut lines);
    let mut out = CandidateSet::default();
    Classifier::new(ClassifyConfig::default()).classify(&scan, &lines, &mut out);
    out
}

fn best_match(set: &CandidateSet, truth: &Pose2, loaded: u8) -> Option<(f64, f64)> {
    set.candidates
        .iter()
        .filter(|c| c.loaded == loaded)
        .map(|c| {
            let d = ((c.pose.x - truth.x).powi(2) + (c.pose.y - truth.y).powi(2)).sqrt();
            let h = wrap(c.pose.theta - truth.theta).abs();
            (d, h.min(std::f64::consts::PI - h))
        })
        .min_by(|a, b| a.0.total_cmp(&b.0))
}

#[test]
fn l_shape_of_an_unloaded_vehicle_gives_its_pose() {
    let truth = Pose2::new(3.0, 1.2, 0.4);
    let set = candidates(&[(truth, 0.7, 0.5)]);
    let (d, h) = best_match(&set, &truth, 0).expect("a candidate");
    assert!(d < 0.02 && h < 1f64.to_radians(), "d {d} h {h}: {set:?}");
    // Both front/back orientations are kept.
    let near: Vec<_> =
        set.candidates.iter().filter(|c| ((c.pose.x - truth.x).powi(2) + (c.pose.y - truth.y).powi(2)).sqrt() < 0.02).collect();
    assert!(near.iter().any(|c| wrap(c.pose.theta - truth.theta).abs() < 0.05));
    assert!(near.iter().any(|c| wrap(c.pose.theta - truth.theta - std::f64::consts::PI).abs() < 0.05));
}

#[test]
fn single_side_facing_the_sensor() {
    // Width side faces the sensor squarely: only one side is visible.
    let truth = Pose2::new(4.0, 0.0, 0.0);
    let set = candidates(&[(truth, 0.8, 0.6)]);
    let (d, h) = best_match(&set, &truth, 1).expect("a candidate");
    assert!(d < 0.04 && h < 2f64.to_radians(), "d {d} h {h}: {set:?}");
}

#[test]
fn walls_are_no_vehicles() {
    // A 6 m wall and a 0.1 m post: nothing fits a vehicle outline.
    let set = candidates(&[(Pose2::new(5.0, 0.0, 0.0), 0.2, 6.0), (Pose2::new(2.0, -2.0, 0.0), 0.1, 0.1)]);
    assert!(set.candidates.is_empty(), "{set:?}");
}

#[test]
fn ego_outline_is_dropped() {
    let c = Classifier::new(ClassifyConfig::default());
    let mut out = CandidateSet::default();
    let mut stats = ClassifyStats::default();
    c.push(VehicleCandidate { pose: Pose2::new(0.1, 0.0, 0.0), ..Default::default() }, &mut out, &mut stats);
    assert_eq!((out.candidates.len(), stats.ego_candidates), (0, 1));
}
