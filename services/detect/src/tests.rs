use super::*;
use swarm_schemas::{CandidateShape, Detection, PointScan, VehicleCandidate};
use swarm_sim::raycast::{cast_point_scan, push_box, Owner, Wall};

fn s300(sensor: Pose2, walls: &[Wall]) -> PointScan {
    cast_point_scan(&sensor, (-135f64).to_radians(), 0.5f64.to_radians(), 541, walls, 0.01)
}

fn candidate(x: f64, y: f64, theta: f64, loaded: bool) -> VehicleCandidate {
    let (length, width) = if loaded { (0.8, 0.6) } else { (0.7, 0.5) };
    VehicleCandidate {
        pose: Pose2::new(x, y, theta),
        length,
        width,
        loaded: loaded as u8,
        shape: CandidateShape::LShape as u8,
        position_sigma: 0.01,
        heading_sigma: 0.01,
        ..Default::default()
    }
}

fn scene() -> Vec<Wall> {
    let mut walls = Vec::new();
    push_box(&mut walls, &Pose2::new(3.0, 1.0, 0.3), 0.7, 0.5, Owner::Vehicle(1)); // unloaded vehicle
    push_box(&mut walls, &Pose2::new(5.0, 0.0, 0.0), 12.0, 12.0, Owner::Static); // hall
    walls
}

fn verify(scans: &[PointScan], sets: &[CandidateSet]) -> (DetectionSet, Vec<CandidateScore>) {
    let inputs: Vec<ScanInput> = scans.iter().zip(sets).map(|(points, candidates)| ScanInput { points, candidates }).collect();
    let mut v = Verifier::new(VerifyConfig::default());
    let mut out = DetectionSet::default();
    v.verify(&Pose2::default(), &inputs, &mut out);
    (out, v.scores().to_vec())
}

#[test]
fn the_true_outline_wins_over_wrong_sizes_and_ghosts() {
    let scan = s300(Pose2::default(), &scene());
    let mut set = CandidateSet::default();
    set.candidates.push(candidate(3.0, 1.0, 0.3, false)).unwrap(); // right
    set.candidates.push(candidate(3.0, 1.0, 0.3 + std::f64::consts::PI, false)).unwrap(); // right, flipped
    set.candidates.push(candidate(3.04, 1.05, 0.3, true)).unwrap(); // loaded outline on an unloaded vehicle
    set.candidates.push(candidate(2.0, -2.0, 0.0, false)).unwrap(); // nothing there: beams pass through
    let (out, scores) = verify(&[scan], &[set]);
    assert_eq!(out.detections.len(), 1, "{out:?}");
    let d = out.detections[0];
    assert!((d.pose.x - 3.0).abs() < 1e-6 && (d.pose.y - 1.0).abs() < 1e-6);
    assert_eq!(d.loaded, 0);
    let by = |k: usize| scores.iter().find(|s| s.candidate == k).unwrap().identity;
    assert!(by(0) > 0.9, "{scores:?}");
    assert!(by(2) < by(0));
    assert!(by(3) < 0.2, "{scores:?}");
}

#[test]
fn a_foreign_scan_verifies_what_the_ego_cannot_see() {
    let mut walls = scene();
    // A wall between the ego and the vehicle hides it from the ego.
    push_box(&mut walls, &Pose2::new(1.5, 0.8, 0.0), 0.1, 2.0, Owner::Static);
    let ego = s300(Pose2::default(), &walls);
    // A peer at (6, 1) looking back towards the vehicle.
    let peer = s300(Pose2::new(6.0, 1.5, std::f64::consts::PI), &walls);
    let mut peer_set = CandidateSet::default();
    peer_set.header.vehicle_id = 2;
    peer_set.candidates.push(candidate(3.0, 1.0, 0.3, false)).unwrap();
    let (alone, _) = verify(std::slice::from_ref(&ego), &[CandidateSet::default()]);
    assert!(alone.detections.is_empty());
    let mut peer_points = peer;
    peer_points.header.vehicle_id = 2;
    let (fused, _) = verify(&[ego, peer_points], &[CandidateSet::default(), peer_set]);
    assert_eq!(fused.detections.len(), 1);
    assert_eq!(fused.detections[0].contributors.as_slice(), &[2]);
    assert_eq!(fused.merged_scans, 1);
}

#[test]
fn no_input_no_detection() {
    let (out, scores) = verify(&[], &[]);
    assert!(out.detections.is_empty() && scores.is_empty());
}

#[test]
fn rebase_moves_points_and_candidates_to_the_new_ego_pose() {
    let mut points =
        PointScan { frame_pose: Pose2::new(1.0, 2.0, 0.5), sensor_pose: Pose2::new(0.3, 0.0, 0.0), ..Default::default() };
    points
        .points
        .push(swarm_schemas::ScanPoint { position: swarm_schemas::Point2::new(2.0, 1.0), range: 2.2, beam: 0, reserved: 0 })
        .unwrap();
    let mut set = CandidateSet::default();
    set.candidates.push(candidate(2.0, 1.0, 0.2, false)).unwrap();
    // The same map point seen from two ego poses.
    let to = Pose2::new(1.5, 1.0, -0.3);
    let map =
        |f: &Pose2, x: f64, y: f64| (f.x + f.theta.cos() * x - f.theta.sin() * y, f.y + f.theta.sin() * x + f.theta.cos() * y);
    let before = map(&points.frame_pose, 2.0, 1.0);
    rebase(&mut points, &mut set, &to);
    let p = points.points[0].position;
    let after = map(&to, p.x as f64, p.y as f64);
    assert!((before.0 - after.0).abs() < 1e-5 && (before.1 - after.1).abs() < 1e-5);
    let c = set.candidates[0].pose;
    let after_c = map(&to, c.x, c.y);
    assert!((before.0 - after_c.0).abs() < 1e-9 && (before.1 - after_c.1).abs() < 1e-9);
    assert!((c.theta - (0.2 + 0.5 + 0.3)).abs() < 1e-9);
    assert_eq!(points.frame_pose, to);
}

#[test]
fn the_static_map_rejects_outlines_on_or_inside_it_and_keeps_those_beside_it() {
    let mut v = Verifier::new(VerifyConfig::default());
    // A rack 5 × 1 m with its corner at the origin (x 0…5, y −1…0), and a 0.3 m pillar at (8, 0).
    let rect = |x0: f64, y0: f64, x1: f64, y1: f64| {
        [
            MapSegment { x0, y0, x1, y1: y0 },
            MapSegment { x0: x1, y0, x1, y1 },
            MapSegment { x0: x1, y0: y1, x1: x0, y1 },
            MapSegment { x0, y0: y1, x1: x0, y1: y0 },
        ]
    };
    let map: Vec<MapSegment> = rect(0.0, -1.0, 5.0, 0.0).into_iter().chain(rect(7.85, -0.15, 8.15, 0.15)).collect();
    v.set_static_map(&map);
    v.hall.local.extend(map.iter().map(|m| m.into_frame(&Pose2::default()))); // ego at the map origin
                                                                              // A rack corner read as an L-shape: the outline's two sides are the rack's faces.
    let o = Pose2::default();
    assert!(v.hall.on_static_map(&o, (0.0, 0.0), &candidate(0.35, -0.25, 0.0, false)));
    // Overlapping the pillar: something stands inside the body.
    assert!(v.hall.on_static_map(&o, (0.0, 0.0), &candidate(8.2, 0.1, 0.3, false)));
    // Its short side along the rack's face (the face goes on past both its corners), the rest
    // in the open: a piece of the face, not a vehicle — though only a quarter of its outline
    // lies on it.
    assert!(v.hall.on_static_map(&o, (0.0, 0.0), &candidate(2.0, 0.35, std::f64::consts::FRAC_PI_2, false)));
    // A vehicle parked 20 cm in front of the rack face, and one in the open: kept.
    assert!(!v.hall.on_static_map(&o, (0.0, 0.0), &candidate(2.0, 0.45, 0.0, false)));
    assert!(!v.hall.on_static_map(&o, (0.0, 0.0), &candidate(3.0, 3.0, 1.0, true)));
    // 10 cm in front, within `static_map_clearance` (0.15 m): something standing at the rack,
    // a box whose face is a vehicle's side; with the clearance off, kept.
    assert!(v.hall.on_static_map(&o, (0.0, 0.0), &candidate(2.0, 0.35, 0.0, false)));
    let mut near = Verifier::new(VerifyConfig { static_map_clearance: 0.0, ..VerifyConfig::default() });
    near.set_static_map(&map);
    near.hall.local.extend(map.iter().map(|m| m.into_frame(&Pose2::default())));
    assert!(!near.hall.on_static_map(&o, (0.0, 0.0), &candidate(2.0, 0.35, 0.0, false)));
    // Moving the ego moves the map into its frame.
    let ego = Pose2::new(2.0, 0.45, 0.0);
    v.hall.local.clear();
    v.hall.local.extend(map.iter().map(|m| m.into_frame(&ego)));
    assert!(!v.hall.on_static_map(&ego, (0.0, 0.0), &candidate(0.0, 0.0, 0.0, false)));
    assert!(v.hall.on_static_map(&ego, (0.0, 0.0), &candidate(0.35 - 2.0, -0.25 - 0.45, 0.0, false)));
}

#[test]
fn an_occupancy_map_rejects_what_rests_on_its_occupied_cells() {
    use swarm_map::{Cell, OccupancyMap};
    // 10 × 4 m at 5 cm; the rack's faces (y = 0 from x 0..5, x = 5 from y −1..0) occupied, as a
    // map built from scans holds them.
    let (w, h) = (200, 80);
    let mut map =
        OccupancyMap { resolution: 0.05, origin_x: -1.0, origin_y: -2.0, width: w, height: h, cells: vec![Cell::Free; w * h] };
    for i in 0..w {
        for j in 0..h {
            let (x, y) = (-1.0 + (i as f64 + 0.5) * 0.05, -2.0 + (j as f64 + 0.5) * 0.05);
            let on_face =
                ((-0.05..0.0).contains(&y) && (0.0..5.0).contains(&x)) || ((4.95..5.0).contains(&x) && (-1.0..0.0).contains(&y));
            if on_face {
                map.cells[j * w + i] = Cell::Occupied;
            }
        }
    }
    let mut v = Verifier::new(VerifyConfig::default());
    v.set_static_grid(Some(&map));
    let o = Pose2::default();
    let sensor = (2.0, 2.0); // above the rack, looking down at its top face
                             // A single side along the rack's face, its body in the unseen space behind it: the seen side
                             // rests on the map.
    assert!(v.hall.on_static_map(&o, sensor, &candidate(2.0, -0.275, 0.0, false)));
    // Standing on the face: occupied cells inside the body.
    assert!(v.hall.on_static_map(&o, sensor, &candidate(1.0, 0.0, 0.0, false)));
    // A vehicle in the open, 1 m in front of the face, and one 20 cm in front: kept; 5 cm in
    // front, within `static_map_clearance`: something standing at the rack.
    assert!(!v.hall.on_static_map(&o, sensor, &candidate(2.0, 1.0, 0.0, false)));
    assert!(!v.hall.on_static_map(&o, sensor, &candidate(2.0, 0.45, 0.0, false)));
    assert!(v.hall.on_static_map(&o, sensor, &candidate(2.0, 0.30, 0.0, false)));
    // No map, no prior.
    v.set_static_grid(None);
    assert!(!v.hall.has_prior());
}

#[test]
fn a_vehicle_of_the_previous_frame_ranks_its_outline_first() {
    let ego = Pose2::new(1.0, 2.0, 0.5);
    let mut previous = DetectionSet::default();
    let mut d = Detection::default();
    d.pose = Pose2::new(3.0, 0.0, 0.0);
    d.loaded = 1;
    previous.detections.push(d).unwrap();
    let mut v = Verifier::new(VerifyConfig::default());
    v.remember(&ego, &previous);
    // The same outline a little later (moved 5 cm, heading flipped: same outline mod π) matches;
    // the other outline, another heading or a far position do not.
    assert!(v.tracks.seen_before(&ego, &candidate(3.05, 0.0, std::f64::consts::PI, true)));
    assert!(!v.tracks.seen_before(&ego, &candidate(3.05, 0.0, 0.0, false)));
    assert!(!v.tracks.seen_before(&ego, &candidate(3.0, 0.0, std::f64::consts::FRAC_PI_2, true)));
    assert!(!v.tracks.seen_before(&ego, &candidate(3.5, 0.0, 0.0, true)));
    // Seen from another ego pose, the map position is what counts.
    let moved = Pose2::new(ego.x + 0.5 * ego.theta.cos(), ego.y + 0.5 * ego.theta.sin(), ego.theta);
    assert!(v.tracks.seen_before(&moved, &candidate(2.5, 0.0, 0.0, true)));
    // Once the track has moved (here 5 cm per frame along the ego's y axis), the orientation along
    // the motion counts, whatever outline size; across it, only the track's own outline (a body
    // that starts to drive sideways has not turned), not the other size.
    for k in 1..=3 {
        let mut next = DetectionSet::default();
        let mut d = Detection::default();
        d.pose = Pose2::new(3.0, 0.05 * k as f64, 0.0); // claimed heading across its motion
        d.loaded = 1;
        next.detections.push(d).unwrap();
        v.remember(&ego, &next);
    }
    assert!(v.tracks.seen_before(&ego, &candidate(3.0, 0.15, std::f64::consts::FRAC_PI_2, false)));
    assert!(v.tracks.seen_before(&ego, &candidate(3.0, 0.15, 0.0, true)), "its own outline, kept");
    assert!(!v.tracks.seen_before(&ego, &candidate(3.0, 0.15, 0.0, false)), "the other size across");
    assert!(!v.tracks.seen_before(&ego, &candidate(3.0, 0.15, 0.5, true)), "its outline turned 29°");
}

#[test]
fn a_vehicle_seen_driving_sideways_frame_after_frame_keeps_its_orientation() {
    let ego = Pose2::new(0.0, 0.0, 0.0);
    let mut v = Verifier::new(VerifyConfig::default());
    // Ten frames of a vehicle moving along y at 4 cm per frame, its outline along x.
    for k in 0..10 {
        let mut set = DetectionSet::default();
        set.detections.push(Detection { pose: Pose2::new(3.0, 0.04 * k as f64, 0.0), ..Default::default() }).unwrap();
        v.remember(&ego, &set);
    }
    let y = 0.4;
    assert!(v.tracks.seen_before(&ego, &candidate(3.0, y, 0.0, false)), "across its motion, as seen");
    assert!(!v.tracks.seen_before(&ego, &candidate(3.0, y, std::f64::consts::FRAC_PI_2, false)));
}

/// A track that starts to move after standing begins its sideways votes from the outline it stood
/// with; one first seen moving starts undecided (forwards, as most vehicles drive).
#[test]
fn a_vehicle_that_starts_to_move_keeps_the_orientation_it_stood_with() {
    let ego = Pose2::new(0.0, 0.0, 0.0);
    let remember = |v: &mut Verifier, y: f64| {
        let mut set = DetectionSet::default();
        set.detections.push(Detection { pose: Pose2::new(3.0, y, 0.0), ..Default::default() }).unwrap();
        v.remember(&ego, &set);
    };
    // Ten frames standing, its outline along x; then three frames driving along y at 4 cm per
    // frame: sideways for the body it stood with.
    let mut v = Verifier::new(VerifyConfig::default());
    (0..10).for_each(|_| remember(&mut v, 0.0));
    (1..=3).for_each(|k| remember(&mut v, 0.04 * k as f64));
    let along_motion = |loaded| candidate(3.0, 0.16, std::f64::consts::FRAC_PI_2, loaded);
    assert!(v.tracks.seen_before(&ego, &candidate(3.0, 0.16, 0.0, false)), "its own outline");
    assert!(!v.tracks.seen_before(&ego, &along_motion(true)), "the other size along the motion");
    assert!(!v.tracks.seen_before(&ego, &along_motion(false)), "its size turned along the motion");
    // First seen already moving, nothing tells: along the motion continues it (most vehicles
    // drive forwards), until frames of it seen across its motion vote it sideways.
    let mut v = Verifier::new(VerifyConfig::default());
    (0..=3).for_each(|k| remember(&mut v, 0.04 * k as f64));
    assert!(v.tracks.seen_before(&ego, &candidate(3.0, 0.16, std::f64::consts::FRAC_PI_2, true)));
}

/// The grid evidence counted from traced blocks (rows in bulk) equals the cells evaluated one by
/// one, for outlines at every heading and size, one of them around a sensor.
#[test]
fn traced_grid_evidence_equals_cell_by_cell() {
    // Sensors off the cell corners: a beam through a row of exact corners is a tie the two ways
    // of evaluating break differently (the traversal, like the full grid, visits those cells).
    let scans = [s300(Pose2::new(0.013, 0.007, 0.0), &scene()), s300(Pose2::new(4.013, -2.007, 1.9), &scene())];
    let mut v = Verifier::new(VerifyConfig::default());
    let (mut compared, mut with_ring) = (0, 0);
    for k in 0..300 {
        let a = k as f64 * 0.377;
        let (x, y) = if k == 0 { (4.1, -2.05) } else { (2.0 + 4.0 * (a * 1.3).sin().abs(), 3.0 * (a * 0.7).cos()) };
        let mut c = candidate(x, y, a, k % 2 == 0);
        c.length += (k % 7) as f32 * 0.1;
        v.evidence.grid.begin();
        for s in &scans {
            v.evidence.grid.add(s);
        }
        let one_by_one = v.grid_evidence(&c);
        let block = v.evidence.ring_cells(&c).unwrap();
        assert!(v.evidence.grid.trace_block(&block));
        assert!(v.evidence.grid.is_traced(&block));
        let traced = v.grid_evidence(&c);
        assert_eq!(traced, one_by_one, "candidate {k}: {c:?}");
        compared += 1;
        with_ring += (traced.ring_occupied > 0) as usize;
    }
    assert!(compared == 300 && with_ring > 10, "{with_ring} outlines with occupied ring cells");
}

/// Outlines no vehicle has (a corrupt sample's) are refused unscored and counted; the others are
/// judged as before.
#[test]
fn oversized_and_empty_outlines_are_refused_and_counted() {
    let scan = s300(Pose2::new(0.013, 0.007, 0.0), &scene());
    let mut set = CandidateSet::default();
    set.candidates.push(candidate(3.0, 1.0, 0.3, false)).unwrap();
    let mut huge = candidate(3.0, 1.0, 0.3, false);
    huge.length = 15.0;
    set.candidates.push(huge).unwrap();
    let mut empty = candidate(2.0, -1.0, 0.0, true);
    empty.width = f32::NAN;
    set.candidates.push(empty).unwrap();
    let mut v = Verifier::new(VerifyConfig::default());
    let mut out = DetectionSet::default();
    let stats = v.verify(&Pose2::default(), &[ScanInput { points: &scan, candidates: &set }], &mut out);
    assert_eq!(stats.refused_outlines, 2, "{stats:?}");
    assert_eq!(out.detections.len(), 1, "{out:?}");
    assert!(v.scores().iter().filter(|s| s.candidate > 0).all(|s| s.identity == 0.0 && !s.verified));
}

/// A side too long for a vehicle, reported by classify, rejects the candidates on it in its own
/// frame and, remembered in the map frame, for `structure_frames` frames after.
#[test]
fn a_structure_seen_once_rejects_candidates_on_it_while_remembered() {
    let scan = s300(Pose2::default(), &scene());
    let vehicle = candidate(3.0, 1.0, 0.3, false);
    // The vehicle's near side, as if it were a piece of a long face (a pallet's, 1.2 m).
    let (c, s) = (0.3f64.cos(), 0.3f64.sin());
    let near = (3.0 + 0.25 * s, 1.0 - 0.25 * c); // centre of the side facing the sensor
    let face = swarm_schemas::LineSegment {
        start: swarm_schemas::Point2::new((near.0 - 0.6 * c) as f32, (near.1 - 0.6 * s) as f32),
        end: swarm_schemas::Point2::new((near.0 + 0.6 * c) as f32, (near.1 + 0.6 * s) as f32),
        ..Default::default()
    };
    let config = VerifyConfig { structure_frames: 3, ..VerifyConfig::default() };
    let mut v = Verifier::new(config);
    let mut out = DetectionSet::default();
    let ego = Pose2::new(2.0, -1.0, 0.4);
    let run = |v: &mut Verifier, out: &mut DetectionSet, with_structure: bool| {
        let mut set = CandidateSet::default();
        set.candidates.push(vehicle).unwrap();
        if with_structure {
            set.structures.push(face).unwrap();
        }
        v.verify(&ego, &[ScanInput { points: &scan, candidates: &set }], out);
        // Remember without a track: the test is about the structure, not the track prior.
        v.remember(&ego, &DetectionSet::default());
        out.detections.len()
    };
    assert_eq!(run(&mut v, &mut out, false), 1, "a free vehicle is verified");
    assert_eq!(run(&mut v, &mut out, true), 0, "on a structure of its own frame");
    assert_eq!(run(&mut v, &mut out, false), 0, "remembered");
    assert_eq!(run(&mut v, &mut out, false), 0, "remembered");
    assert_eq!(run(&mut v, &mut out, false), 1, "forgotten after structure_frames");
}

/// A remembered structure that a later frame's beams pass through is forgotten: the pallet it
/// was has been taken away, and a vehicle may stand there now. Without that view it stays.
#[test]
fn a_remembered_structure_that_beams_pass_through_is_forgotten() {
    let with_vehicle = s300(Pose2::default(), &scene());
    let mut hall = Vec::new();
    push_box(&mut hall, &Pose2::new(5.0, 0.0, 0.0), 12.0, 12.0, Owner::Static);
    let empty_hall = s300(Pose2::default(), &hall);
    let vehicle = candidate(3.0, 1.0, 0.3, false);
    let (c, s) = (0.3f64.cos(), 0.3f64.sin());
    let near = (3.0 + 0.25 * s, 1.0 - 0.25 * c);
    let face = swarm_schemas::LineSegment {
        start: swarm_schemas::Point2::new((near.0 - 0.6 * c) as f32, (near.1 - 0.6 * s) as f32),
        end: swarm_schemas::Point2::new((near.0 + 0.6 * c) as f32, (near.1 + 0.6 * s) as f32),
        ..Default::default()
    };
    let run = |v: &mut Verifier, scan: &PointScan, with_candidate: bool, with_structure: bool| {
        let mut set = CandidateSet::default();
        if with_candidate {
            set.candidates.push(vehicle).unwrap();
        }
        if with_structure {
            set.structures.push(face).unwrap();
        }
        let mut out = DetectionSet::default();
        v.verify(&Pose2::default(), &[ScanInput { points: scan, candidates: &set }], &mut out);
        v.remember(&Pose2::default(), &DetectionSet::default());
        out.detections.len()
    };
    // Seen, then the hall without it in view (each structure is looked at in one frame of
    // FORGET_EVERY): forgotten, the vehicle there is verified.
    let mut v = Verifier::new(VerifyConfig::default());
    run(&mut v, &empty_hall, false, true);
    for _ in 0..structures::FORGET_EVERY {
        run(&mut v, &empty_hall, false, false);
    }
    assert_eq!(run(&mut v, &with_vehicle, true, false), 1, "seen through, forgotten");
    // Seen, then nothing seen through it: remembered, the candidate on it rejected.
    let mut v = Verifier::new(VerifyConfig::default());
    run(&mut v, &empty_hall, false, true);
    for _ in 0..=structures::FORGET_EVERY {
        assert_eq!(run(&mut v, &with_vehicle, true, false), 0, "remembered: the vehicle's beams end on it");
    }
}

/// An L-shape in full view shows its convex corner: with one far end seen free, an object
/// standing just past the other end (which hides whether that side goes on) does not stop it.
/// A single side in the same view, or an L-shape that an occluder hides in part, still needs
/// both ends seen.
#[test]
fn an_l_shape_in_full_view_needs_one_free_end_a_single_side_two() {
    let vehicle = Pose2::new(3.0, 1.0, 0.3);
    let corners = crate::geometry::Rect::of(&candidate(vehicle.x, vehicle.y, vehicle.theta, false), 0.0).corners();
    let bearings = corners.map(|(x, y)| y.atan2(x));
    let extreme = bearings.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    // A 0.2 m box at 1.5 m, its near edge about a beam past the vehicle's last corner.
    let post = |bearing: f64| Pose2::new(1.5 * bearing.cos(), 1.5 * bearing.sin(), bearing);
    let beside = {
        let mut walls = scene();
        push_box(&mut walls, &post(extreme + (0.1f64 / 1.4).atan() + 0.2f64.to_radians()), 0.2, 0.2, Owner::Static);
        walls
    };
    let in_front = {
        let mut walls = scene();
        push_box(&mut walls, &post(extreme - 2f64.to_radians()), 0.2, 0.2, Owner::Static);
        walls
    };
    let run = |walls: &[Wall], shape: CandidateShape| {
        let scan = s300(Pose2::default(), walls);
        let mut set = CandidateSet::default();
        let mut c = candidate(vehicle.x, vehicle.y, vehicle.theta, false);
        c.shape = shape as u8;
        set.candidates.push(c).unwrap();
        let mut v = Verifier::new(VerifyConfig::default());
        let mut out = DetectionSet::default();
        let stats = v.verify(&Pose2::default(), &[ScanInput { points: &scan, candidates: &set }], &mut out);
        (out.detections.len(), stats.ends_unseen, v.scores()[0])
    };
    assert_eq!(run(&scene(), CandidateShape::SingleSide).0, 1, "both ends free: verified");
    let (found, unseen, score) = run(&beside, CandidateShape::LShape);
    assert_eq!((found, unseen), (1, 0), "an L-shape with an object past one end: {score:?}");
    assert_eq!(score.occluded, 0);
    let (found, unseen, _) = run(&beside, CandidateShape::SingleSide);
    assert_eq!((found, unseen), (0, 1), "a single side with an object past one end");
    let (found, unseen, score) = run(&in_front, CandidateShape::LShape);
    assert!(score.occluded > 0, "{score:?}");
    assert_eq!((found, unseen), (0, 1), "an L-shape hidden in part: {score:?}");
}

/// A vehicle seen almost along one of its sides (parked ahead, a little to the side) with a
/// wall 0.55 m behind it: past its far corner the beams run along that side's line and meet the
/// wall on it. That is no surface going on; the side seen edge-on leaves the end unknown — which
/// a track can carry — instead of refusing the vehicle as a piece of wall, which nothing can.
#[test]
fn a_side_seen_edge_on_does_not_go_on_into_the_wall_behind() {
    let vehicle = Pose2::new(8.52, 0.45, std::f64::consts::FRAC_PI_2);
    let mut walls = Vec::new();
    push_box(&mut walls, &vehicle, 0.7, 0.5, Owner::Vehicle(1));
    push_box(&mut walls, &Pose2::new(9.4, 0.0, 0.0), 0.2, 12.0, Owner::Static); // the wall behind
    let scan = s300(Pose2::default(), &walls);
    let run = |config: VerifyConfig| {
        let mut set = CandidateSet::default();
        let mut c = candidate(vehicle.x, vehicle.y, vehicle.theta, false);
        c.shape = CandidateShape::SingleSide as u8;
        set.candidates.push(c).unwrap();
        let mut v = Verifier::new(config);
        let mut out = DetectionSet::default();
        let stats = v.verify(&Pose2::default(), &[ScanInput { points: &scan, candidates: &set }], &mut out);
        (v.scores()[0].side_continues, stats.side_continues, stats.ends_unseen)
    };
    assert_eq!(run(VerifyConfig::default()), (false, 0, 1), "edge-on: the end is unknown");
    let judged = VerifyConfig { end_edge_on: 0.0, end_crossing: false, ..VerifyConfig::default() };
    assert_eq!(run(judged), (true, 1, 0), "judged as going on");
}

/// A standing vehicle verified once, then a frame in which nothing was verified: with
/// `track_coast_frames` its track still carries the next frame's candidate (a partial view can
/// only continue a track), for that many frames and no longer.
#[test]
fn a_track_coasts_over_frames_without_its_vehicle() {
    let ego = Pose2::new(1.0, 2.0, 0.5);
    let mut seen = DetectionSet::default();
    seen.detections.push(Detection { pose: Pose2::new(3.0, 0.0, 0.0), loaded: 1, ..Default::default() }).unwrap();
    let nothing = DetectionSet::default();
    let config = VerifyConfig { track_coast_frames: 2, ..VerifyConfig::default() };
    let continued_after = |config: VerifyConfig, gaps: usize| {
        let mut v = Verifier::new(config);
        v.remember(&ego, &seen);
        for _ in 0..gaps {
            v.remember(&ego, &nothing);
        }
        v.tracks.seen_before(&ego, &candidate(3.02, 0.0, 0.0, true))
    };
    assert!(continued_after(config, 0));
    assert!(continued_after(config, 1));
    assert!(continued_after(config, 2));
    assert!(!continued_after(config, 3), "coasts two frames, not three");
    assert!(!continued_after(VerifyConfig { track_coast_frames: 0, ..config }, 1), "0: ends at once");
    // Found again after a gap, the track goes on (and coasts again from there).
    let mut v = Verifier::new(config);
    v.remember(&ego, &seen);
    v.remember(&ego, &nothing);
    v.remember(&ego, &seen);
    v.remember(&ego, &nothing);
    v.remember(&ego, &nothing);
    assert!(v.tracks.seen_before(&ego, &candidate(3.02, 0.0, 0.0, true)));
    assert_eq!(v.tracks.previous.len(), 1, "one track, not one per sighting");
    assert!(VerifyConfig { track_coast_frames: 26, ..config }.validate().is_err());
}

/// A remembered 2.4 m structure of which the beams then pass through a 0.5 m stretch (two
/// things seen lined up, as vehicles side by side at a grazing angle): it is cut there, and the
/// longer piece stays remembered.
#[test]
fn a_remembered_structure_seen_through_in_part_is_cut() {
    let mut walls = Vec::new();
    push_box(&mut walls, &Pose2::new(5.0, 0.0, 0.0), 12.0, 12.0, Owner::Static); // hall
    push_box(&mut walls, &Pose2::new(4.1, -0.8, 0.0), 0.2, 1.2, Owner::Static); // y −1.4 … −0.2
    push_box(&mut walls, &Pose2::new(4.1, 0.65, 0.0), 0.2, 0.7, Owner::Static); // y 0.3 … 1.0
    let scan = s300(Pose2::default(), &walls);
    let row = swarm_schemas::LineSegment {
        start: swarm_schemas::Point2::new(4.0, -1.4),
        end: swarm_schemas::Point2::new(4.0, 1.0),
        ..Default::default()
    };
    let mut v = Verifier::new(VerifyConfig::default());
    let mut frame = |with_structure: bool| {
        let mut set = CandidateSet::default();
        if with_structure {
            set.structures.push(row).unwrap();
        }
        let mut out = DetectionSet::default();
        v.verify(&Pose2::default(), &[ScanInput { points: &scan, candidates: &set }], &mut out);
        v.remember(&Pose2::default(), &out);
    };
    frame(true);
    for _ in 0..structures::FORGET_EVERY {
        frame(false);
    }
    let spans = |v: &Verifier| v.structures.segments().map(|m| (m.y0.min(m.y1), m.y0.max(m.y1))).collect::<Vec<_>>();
    let kept = spans(&v);
    assert_eq!(kept.len(), 1, "{kept:?}");
    let (low, high) = kept[0];
    assert!((low + 1.4).abs() < 0.01 && high < -0.1 && high > -0.5, "the piece below the gap: {kept:?}");
}

/// One frame of `scene()`'s vehicle given as a candidate of `shape`, remembered after: how
/// many vehicles were verified, and the stats.
fn scene_vehicle_frame(v: &mut Verifier, scan: &PointScan, shape: CandidateShape) -> (usize, VerifyStats) {
    let mut set = CandidateSet::default();
    let mut c = candidate(3.0, 1.0, 0.3, false);
    c.shape = shape as u8;
    set.candidates.push(c).unwrap();
    let mut out = DetectionSet::default();
    let stats = v.verify(&Pose2::default(), &[ScanInput { points: scan, candidates: &set }], &mut out);
    v.remember(&Pose2::default(), &out);
    (out.detections.len(), stats)
}

/// A single side of a standing vehicle (its ends seen free) is reported at once: waiting for
/// its body is the tracker's existence model's to decide (`[track] report_existence`), not a
/// rule of the verifier's.
#[test]
fn a_single_side_of_a_standing_vehicle_is_reported_at_once() {
    let scan = s300(Pose2::default(), &scene());
    let mut v = Verifier::new(VerifyConfig::default());
    assert_eq!(scene_vehicle_frame(&mut v, &scan, CandidateShape::SingleSide).0, 1);
    assert_eq!(scene_vehicle_frame(&mut v, &scan, CandidateShape::SingleSide).0, 1, "and on its track");
}

/// Vehicles side by side hide each other's far ends: an L-shape (its corner and one end seen
/// past) hidden in part by a vehicle verified in the same frame counts as in full view; hidden
/// by anything else it does not (`an_l_shape_in_full_view_needs_one_free_end_a_single_side_two`).
#[test]
fn an_l_shape_hidden_in_part_by_a_verified_vehicle_is_in_full_view() {
    let hidden = Pose2::new(3.0, 1.0, 0.3);
    let corners = crate::geometry::Rect::of(&candidate(hidden.x, hidden.y, hidden.theta, false), 0.0).corners();
    let extreme = corners.map(|(x, y)| y.atan2(x)).iter().copied().fold(f64::NEG_INFINITY, f64::max);
    // A vehicle 2 m out whose right edge hides the last few degrees of the other.
    let bearing = extreme + 6f64.to_radians();
    let front = Pose2::new(2.0 * bearing.cos(), 2.0 * bearing.sin(), bearing + 0.5);
    let mut walls = scene();
    push_box(&mut walls, &front, 0.7, 0.5, Owner::Vehicle(2));
    let scan = s300(Pose2::default(), &walls);
    let run = |behind_vehicles: bool| {
        let mut set = CandidateSet::default();
        set.candidates.push(candidate(front.x, front.y, front.theta, false)).unwrap();
        set.candidates.push(candidate(hidden.x, hidden.y, hidden.theta, false)).unwrap();
        let mut v = Verifier::new(VerifyConfig { behind_vehicles, ..VerifyConfig::default() });
        let mut out = DetectionSet::default();
        v.verify(&Pose2::default(), &[ScanInput { points: &scan, candidates: &set }], &mut out);
        let found = |p: &Pose2| out.detections.iter().any(|d| (d.pose.x - p.x).hypot(d.pose.y - p.y) < 0.05);
        let score = *v.scores().iter().find(|s| s.candidate == 1).unwrap();
        (found(&front), found(&hidden), score)
    };
    let (front_found, hidden_found, score) = run(false);
    assert!(front_found, "the vehicle in front");
    assert!(score.occluded > 0 && score.corners_past == 1, "hidden in part, one end seen past: {score:?}");
    assert!(!hidden_found, "without the rule it waits for a track: {score:?}");
    let (front_found, hidden_found, score) = run(true);
    assert!(front_found && hidden_found, "{score:?}");
}

/// A vehicle parked in a dock bay, seen from the aisle at an angle: the beam past its far corner
/// grazes its side and meets the bay's back wall 0.55 m behind, on the side's line. The wall runs
/// across that line, so the side does not go on into it (`end_crossing`); a wall that goes on
/// past a gap leaves its next returns along the line and still refuses the candidate.
#[test]
fn a_wall_across_the_line_of_a_side_does_not_continue_it() {
    // Where the beam past the corner lands on the line (16 of 200 positions 2 mm apart from
    // x = 0.95 m do; every one is verified with the rule).
    let vehicle = Pose2::new(0.97, -3.896, -std::f64::consts::FRAC_PI_2);
    let mut walls = Vec::new();
    push_box(&mut walls, &vehicle, 0.8, 0.6, Owner::Vehicle(1));
    push_box(&mut walls, &Pose2::new(0.0, -4.95, 0.0), 12.0, 0.2, Owner::Static); // the bay's back wall
    let scan = s300(Pose2::default(), &walls);
    let run = |config: VerifyConfig, scan: &PointScan, c: VehicleCandidate| {
        let mut set = CandidateSet::default();
        set.candidates.push(c).unwrap();
        let mut v = Verifier::new(config);
        let mut out = DetectionSet::default();
        let stats = v.verify(&Pose2::default(), &[ScanInput { points: scan, candidates: &set }], &mut out);
        (out.detections.len(), stats.side_continues)
    };
    let mut c = candidate(vehicle.x, vehicle.y, vehicle.theta, true);
    c.shape = CandidateShape::SingleSide as u8;
    assert_eq!(run(VerifyConfig::default(), &scan, c), (1, 0), "the wall crosses the line: verified");
    let without = VerifyConfig { end_crossing: false, ..VerifyConfig::default() };
    assert_eq!(run(without, &scan, c), (0, 1), "judged as going on without the rule");
    // A wall along y = 0.5 seen at a grazing angle, with a dark patch (no returns, fewer than
    // `end_beams`) just past its first 0.8 m: the return after the patch lies on the line of that
    // piece and so do the next ones.
    let mut wall = Vec::new();
    push_box(&mut wall, &Pose2::new(4.55, 0.8, 0.0), 5.0, 0.6, Owner::Static);
    let mut wall_scan = s300(Pose2::new(0.0, -0.3, 0.0), &wall);
    let lit: Vec<_> = wall_scan.points.iter().copied().filter(|p| !(2.87..3.12).contains(&p.position.x)).collect();
    wall_scan.points.clear();
    for p in lit {
        wall_scan.points.push(p).unwrap();
    }
    let mut piece = candidate(2.45, 0.8, 0.0, true);
    piece.shape = CandidateShape::SingleSide as u8;
    // (The ring of wall around it refuses it before the end check: judge its ends directly.)
    let mut set = CandidateSet::default();
    set.candidates.push(piece).unwrap();
    let inputs = [ScanInput { points: &wall_scan, candidates: &set }];
    let mut v = Verifier::new(VerifyConfig::default());
    v.verify(&Pose2::default(), &inputs, &mut DetectionSet::default());
    let mut score = v.scores()[0];
    v.evidence.judge_ends(&inputs, &piece, &mut score);
    assert!(score.side_continues && !score.ends_seen, "a wall going on past a gap: {score:?}");
}

/// A loaded vehicle's outline 3.4 m off at bearing 0.5 rad, its front seen `off_face` off head-on,
/// and where a 4 cm board in that front stands: (outline pose, board pose).
fn front_seen_off_its_face(off_face: f64) -> (Pose2, Pose2) {
    let bearing: f64 = 0.5;
    let heading = bearing + off_face;
    let (dx, dy) = (heading.cos(), heading.sin());
    let pose = Pose2::new(3.4 * bearing.cos() + 0.4 * dx, 3.4 * bearing.sin() + 0.4 * dy, heading);
    (pose, Pose2::new(pose.x - 0.38 * dx, pose.y - 0.38 * dy, heading))
}

/// A board 0.6 m wide and 4 cm thick seen 15° off its face: its face fits a loaded vehicle's
/// front, but the beams past its end, where that vehicle's side would face the sensor, go through
/// the whole outline (`empty_side_beams`). The vehicle itself, standing there, is verified.
#[test]
fn a_side_the_sensor_faces_seen_empty_is_no_vehicle() {
    let (pose, board) = front_seen_off_its_face(15f64.to_radians());
    let mut c = candidate(pose.x, pose.y, pose.theta, true);
    c.shape = CandidateShape::SingleSide as u8;
    let run = |config: VerifyConfig, object: Owner, length: f64, centre: Pose2| {
        let mut walls = Vec::new();
        push_box(&mut walls, &centre, length, 0.6, object);
        let scan = s300(Pose2::default(), &walls);
        let mut set = CandidateSet::default();
        set.candidates.push(c).unwrap();
        let mut v = Verifier::new(config);
        let mut out = DetectionSet::default();
        let stats = v.verify(&Pose2::default(), &[ScanInput { points: &scan, candidates: &set }], &mut out);
        (out.detections.len(), stats.empty_side, v.scores()[0].empty_side)
    };
    let (found, refused, beams) = run(VerifyConfig::default(), Owner::Static, 0.04, board);
    assert_eq!((found, refused), (0, 1), "the board: {beams} beams through the side");
    // (Without the rules for new tracks, which refuse a face with even one beam through, and for
    // face tracks, which withhold one with as many beams through as here in one frame.)
    let without =
        VerifyConfig { empty_side_beams: 0, new_track_empty_share: 0.0, seen_through_share: 0.0, ..VerifyConfig::default() };
    assert_eq!(run(without, Owner::Static, 0.04, board).0, 1, "taken for a vehicle without the rule");
    let (found, refused, beams) = run(VerifyConfig::default(), Owner::Vehicle(1), 0.8, pose);
    assert_eq!((found, refused, beams), (1, 0, 0), "the vehicle");
}

/// The board of the test above, seen 20° off its face and refused for its empty side, then a
/// moment later head-on (where a vehicle's sides hide in its front's shadow): the same outline
/// there is refused for `refusal_frames`, and taken for a vehicle without the memory. After the
/// memory has run out, it is judged afresh.
#[test]
fn an_outline_refused_for_an_empty_side_stays_refused_seen_head_on() {
    let (pose, board) = front_seen_off_its_face(20f64.to_radians());
    let (dx, dy) = (pose.theta.cos(), pose.theta.sin());
    let mut walls = Vec::new();
    push_box(&mut walls, &board, 0.04, 0.6, Owner::Static);
    let mut c = candidate(pose.x, pose.y, pose.theta, true);
    c.shape = CandidateShape::SingleSide as u8;
    let mut set = CandidateSet::default();
    set.candidates.push(c).unwrap();
    let oblique = s300(Pose2::default(), &walls);
    let head_on = s300(Pose2::new(board.x - 3.0 * dx, board.y - 3.0 * dy, board.theta), &walls);
    // Frame by frame at one ego pose (the map frame): the views differ by where the sensor was.
    let run = |config: VerifyConfig, views: &[&PointScan]| {
        let mut v = Verifier::new(config);
        let mut last = (0, VerifyStats::default());
        for points in views {
            let mut out = DetectionSet::default();
            let stats = v.verify(&Pose2::default(), &[ScanInput { points, candidates: &set }], &mut out);
            v.remember(&Pose2::default(), &out);
            last = (out.detections.len(), stats);
        }
        last
    };
    let (found, stats) = run(VerifyConfig::default(), &[&oblique]);
    assert_eq!((found, stats.empty_side), (0, 1), "refused for its empty side");
    let (found, stats) = run(VerifyConfig::default(), &[&head_on]);
    assert_eq!((found, stats.empty_side), (1, 0), "head-on alone, the board is a vehicle's front");
    let (found, stats) = run(VerifyConfig::default(), &[&oblique, &head_on]);
    assert_eq!((found, stats.refused_before), (0, 1), "seen head-on after the oblique view");
    let without = VerifyConfig { refusal_frames: 0, ..VerifyConfig::default() };
    assert_eq!(run(without, &[&oblique, &head_on]).0, 1, "taken for a vehicle without the memory");
    let frames = VerifyConfig::default().refusal_frames as usize;
    let mut views = vec![&oblique];
    views.extend(std::iter::repeat_n(&head_on, frames));
    assert_eq!(run(VerifyConfig::default(), &views).0, 1, "judged afresh after {frames} frames");
}

/// A face alone starts a track only on `new_track_support` beams; an L-shape, or a face that
/// continues a track, needs `min_support` only.
#[test]
fn a_weakly_seen_face_starts_no_track_but_continues_one() {
    let scan = s300(Pose2::default(), &scene());
    let face_support = {
        let mut plain = Verifier::new(VerifyConfig::default());
        scene_vehicle_frame(&mut plain, &scan, CandidateShape::SingleSide);
        plain.scores()[0].support
    };
    let config = VerifyConfig { new_track_support: face_support + 1.0, ..VerifyConfig::default() };
    assert!(config.min_support < face_support, "the face alone passes min_support");
    let mut v = Verifier::new(config);
    let frame = |v: &mut Verifier, shape| {
        let (found, stats) = scene_vehicle_frame(v, &scan, shape);
        (found, stats.weak_new_tracks)
    };
    assert_eq!(frame(&mut v, CandidateShape::SingleSide), (0, 1), "a weak face starts nothing");
    assert_eq!(frame(&mut v, CandidateShape::SingleSide), (0, 1), "nor in the next frame");
    assert_eq!(frame(&mut v, CandidateShape::LShape), (1, 0), "an L-shape starts the track");
    assert_eq!(frame(&mut v, CandidateShape::SingleSide), (1, 0), "the face continues it");
}

/// `new_track_conflict`: a face that continues no track is not reported where a vehicle of the
/// previous frame stands turned against it (the other outline of that vehicle); the same heading
/// with the other size (a vehicle loaded or unloaded there) and an L-shape still are.
#[test]
fn a_face_turned_against_a_vehicle_of_the_previous_frame_starts_no_track() {
    let scan = s300(Pose2::default(), &scene());
    let frame = |config: VerifyConfig, track_heading: f64, shape: CandidateShape| {
        let mut v = Verifier::new(config);
        let mut previous = DetectionSet::default();
        let d = Detection { pose: Pose2::new(3.0, 1.0, track_heading), loaded: 1, ..Default::default() };
        previous.detections.push(d).unwrap();
        v.remember(&Pose2::default(), &previous);
        let (found, stats) = scene_vehicle_frame(&mut v, &scan, shape);
        (found, stats.conflicting_outlines)
    };
    let turned = 0.3 + std::f64::consts::FRAC_PI_2;
    let on = VerifyConfig::default();
    let off = VerifyConfig { new_track_conflict: false, ..on };
    assert_eq!(frame(on, turned, CandidateShape::SingleSide), (0, 1), "the vehicle's other outline");
    assert_eq!(frame(off, turned, CandidateShape::SingleSide), (1, 0), "without the rule");
    assert_eq!(frame(on, 0.3, CandidateShape::SingleSide), (1, 0), "the other size, the same heading");
    assert_eq!(frame(on, turned, CandidateShape::LShape), (1, 0), "an L-shape shows the body");
}

/// `new_track_rival_share`: an unloaded vehicle 8 m off, seen on its 0.7 m side, and the loaded
/// outline turned by 90° with its 0.6 m end on that face explain the same beams nearly equally;
/// neither starts a track. Alone, the right outline is reported; from 4 m (within
/// `new_track_rival_range`) the better one is; and a face that continues a track is not held.
#[test]
fn a_far_face_two_outlines_explain_alike_starts_no_track() {
    let frame = |config: VerifyConfig, range: f64, rival: bool, track: bool| {
        // The vehicle's 0.7 m side faces the sensor at the origin, square on (1 cm off the
        // axis, where the beams fall so that the two outlines explain them alike at 8 m).
        let (y, heading) = (0.01, std::f64::consts::FRAC_PI_2);
        let mut walls = Vec::new();
        push_box(&mut walls, &Pose2::new(range + 0.25, y, heading), 0.7, 0.5, Owner::Vehicle(1));
        let scan = s300(Pose2::default(), &walls);
        let mut right = candidate(range + 0.25, y, heading, false);
        right.shape = CandidateShape::SingleSide as u8;
        let mut turned = candidate(range + 0.4, y, 0.0, true);
        turned.shape = CandidateShape::SingleSide as u8;
        let mut set = CandidateSet::default();
        set.candidates.push(right).unwrap();
        if rival {
            set.candidates.push(turned).unwrap();
        }
        let mut v = Verifier::new(config);
        if track {
            let mut previous = DetectionSet::default();
            previous.detections.push(Detection { pose: right.pose, loaded: 0, ..Default::default() }).unwrap();
            v.remember(&Pose2::default(), &previous);
        }
        let mut out = DetectionSet::default();
        let stats = v.verify(&Pose2::default(), &[ScanInput { points: &scan, candidates: &set }], &mut out);
        let nets: Vec<f64> = v.scores().iter().map(|s| s.net).collect();
        (out.detections.first().map(|d| d.loaded), stats.rival_outlines, nets)
    };
    let on = VerifyConfig::default();
    let (found, rivals, nets) = frame(on, 8.0, true, false);
    assert_eq!((found, rivals), (None, 2), "both outlines held: nets {nets:?}");
    let off = VerifyConfig { new_track_rival_share: 0.0, ..on };
    assert!(frame(off, 8.0, true, false).0.is_some(), "without the rule, one of them is a vehicle");
    assert_eq!(frame(on, 8.0, false, false).0, Some(0), "the right outline alone");
    assert_eq!(frame(on, 8.0, true, true).0, Some(0), "a face continuing its track");
    let (found, rivals, nets) = frame(on, 4.0, true, false);
    assert_eq!((found, rivals), (Some(0), 0), "seen from 4 m, the better outline: nets {nets:?}");
}

/// `whole_place_in_grid`: an unloaded vehicle 9 m off, seen on its 0.7 m side, whose turned
/// loaded rival (its 0.6 m end on that face, 0.8 m deep) reaches past the grid's edge at 10 m:
/// the grid judged one outline and not the other, so the vehicle is tracked, not reported, frame
/// after frame. Without the rival or without the rule it is reported, and so is a face that
/// continues a track whose outline was chosen inside.
#[test]
fn an_outline_whose_rival_reaches_past_the_grid_edge_is_tracked_not_reported() {
    let (x, y, heading) = (9.3, 0.01, std::f64::consts::FRAC_PI_2);
    let mut walls = Vec::new();
    push_box(&mut walls, &Pose2::new(x, y, heading), 0.7, 0.5, Owner::Vehicle(1));
    let scan = s300(Pose2::default(), &walls);
    let mut right = candidate(x, y, heading, false);
    right.shape = CandidateShape::SingleSide as u8;
    let mut turned = candidate(x + 0.15, y, 0.0, true);
    turned.shape = CandidateShape::SingleSide as u8;
    let run = |config: VerifyConfig, rival: bool, track: bool, frames: usize| {
        let mut set = CandidateSet::default();
        set.candidates.push(right).unwrap();
        if rival {
            set.candidates.push(turned).unwrap();
        }
        let mut v = Verifier::new(config);
        assert_eq!(v.config().grid.size, 20.0, "the grid reaches 10 m from the ego");
        if track {
            let mut previous = DetectionSet::default();
            previous.detections.push(Detection { pose: right.pose, loaded: 0, ..Default::default() }).unwrap();
            v.remember(&Pose2::default(), &previous);
        }
        let mut found = Vec::new();
        for _ in 0..frames {
            let mut out = DetectionSet::default();
            let stats = v.verify(&Pose2::default(), &[ScanInput { points: &scan, candidates: &set }], &mut out);
            let judged: Vec<bool> = v.scores().iter().map(|s| s.inside_grid).collect();
            found.push((out.detections.first().map(|d| d.loaded), stats.grid_edge, judged));
            v.remember(&Pose2::default(), &out);
        }
        found
    };
    let on = VerifyConfig::default();
    for (k, (found, edge, judged)) in run(on, true, false, 3).into_iter().enumerate() {
        assert_eq!(judged, [true, false], "the rival leaves the grid, the vehicle's outline does not");
        assert_eq!((found, edge), (None, 1), "frame {k}: tracked, not reported");
    }
    let off = VerifyConfig { whole_place_in_grid: false, ..on };
    assert_eq!(run(off, true, false, 1)[0].0, Some(0), "without the rule");
    assert_eq!(run(on, false, false, 1)[0].0, Some(0), "without the rival");
    assert_eq!(run(on, true, true, 2)[1].0, Some(0), "continuing a track decided inside");
}

/// `moving_ends_unseen`: a single side with an object past one end (its far end unseen) is no
/// vehicle to one view, and stays none while it stands; once its track has moved
/// `pending_motion` along its heading it is one (a piece of wall keeps its free end in place).
#[test]
fn a_side_with_one_end_unseen_is_a_vehicle_once_it_moves() {
    let heading = 0.3f64;
    // The unloaded vehicle `along` metres along its heading from (3, 1), a 0.2 m post at 1.5 m
    // just past its outermost corner, as in `an_l_shape_in_full_view_needs_one_free_end_a_single_side_two`.
    let frame = |v: &mut Verifier, along: f64| {
        let vehicle = Pose2::new(3.0 + along * heading.cos(), 1.0 + along * heading.sin(), heading);
        let outline = candidate(vehicle.x, vehicle.y, vehicle.theta, false);
        let corners = crate::geometry::Rect::of(&outline, 0.0).corners();
        let extreme = corners.map(|(x, y)| y.atan2(x)).iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let bearing = extreme + (0.1f64 / 1.4).atan() - 0.3f64.to_radians();
        let mut walls = Vec::new();
        push_box(&mut walls, &vehicle, 0.7, 0.5, Owner::Vehicle(1));
        push_box(&mut walls, &Pose2::new(5.0, 0.0, 0.0), 12.0, 12.0, Owner::Static);
        push_box(&mut walls, &Pose2::new(1.5 * bearing.cos(), 1.5 * bearing.sin(), bearing), 0.2, 0.2, Owner::Static);
        let scan = s300(Pose2::default(), &walls);
        let mut set = CandidateSet::default();
        let mut c = outline;
        c.shape = CandidateShape::SingleSide as u8;
        set.candidates.push(c).unwrap();
        let mut out = DetectionSet::default();
        let stats = v.verify(&Pose2::default(), &[ScanInput { points: &scan, candidates: &set }], &mut out);
        v.remember(&Pose2::default(), &out);
        (out.detections.len(), stats.ends_unseen, v.scores()[0].corners_past)
    };
    let mut standing = Verifier::new(VerifyConfig::default());
    assert_eq!(frame(&mut standing, 0.0), (0, 1, 1), "one end seen past, the other not");
    for _ in 0..12 {
        assert_eq!(frame(&mut standing, 0.0).0, 0, "standing: never a vehicle");
    }
    let mut moving = Verifier::new(VerifyConfig::default());
    let step = 0.05;
    let found: Vec<usize> = (0..12).map(|k| frame(&mut moving, k as f64 * step).0).collect();
    let first = found.iter().position(|&n| n == 1).expect("verified once it moved");
    assert!(first as f64 * step > VerifyConfig::default().pending_motion, "not before it moved: {found:?}");
    assert!(found[first..].iter().all(|&n| n == 1), "and from then on: {found:?}");
    let mut off = Verifier::new(VerifyConfig { moving_ends_unseen: false, ..VerifyConfig::default() });
    assert!((0..12).all(|k| frame(&mut off, k as f64 * step).0 == 0), "without the rule, never");
}

/// An unloaded vehicle's 0.7 m side seen square on from 8 m, and two outlines for that one
/// face: its own, and the loaded outline's 0.6 m end with the body behind.
fn one_face_two_outlines(side_fit: f32, end_fit: f32) -> DetectionSet {
    let mut walls = Vec::new();
    push_box(&mut walls, &Pose2::new(8.0, 0.3, std::f64::consts::FRAC_PI_2), 0.7, 0.5, Owner::Vehicle(1));
    push_box(&mut walls, &Pose2::new(5.0, 0.0, 0.0), 12.0, 12.0, Owner::Static);
    let scan = s300(Pose2::default(), &walls);
    let single = |mut c: VehicleCandidate, fit: f32| {
        c.shape = CandidateShape::SingleSide as u8;
        c.size_fit_log = fit;
        c
    };
    let mut set = CandidateSet::default();
    set.candidates.push(single(candidate(8.0, 0.3, std::f64::consts::FRAC_PI_2, false), side_fit)).unwrap();
    set.candidates.push(single(candidate(8.15, 0.3, 0.0, true), end_fit)).unwrap();
    verify(&[scan], &[set]).0
}

#[test]
fn the_outline_whose_size_fits_the_face_ranks_first() {
    // The classifier's size fit ranks the outlines: the one it favours is the vehicle.
    let loaded = |out: DetectionSet| out.detections.iter().map(|d| d.loaded).collect::<Vec<_>>();
    assert_eq!(loaded(one_face_two_outlines(-0.05, -1.5)), [0]);
    assert_eq!(loaded(one_face_two_outlines(-3.0, 0.0)), [1]);
}

/// A board 0.6 m wide and 4 cm thick, 8 m off and seen 10° off its face, and a loaded vehicle
/// whose front lies where the board is: the loaded front candidate both show, and the scans of
/// each.
fn far_board_and_vehicle() -> (CandidateSet, PointScan, PointScan) {
    let (bearing, off, range): (f64, f64, f64) = (0.5, 10f64.to_radians(), 8.0);
    let heading = bearing + off;
    let (dx, dy) = (heading.cos(), heading.sin());
    let pose = Pose2::new(range * bearing.cos() + 0.4 * dx, range * bearing.sin() + 0.4 * dy, heading);
    let board = Pose2::new(pose.x - 0.38 * dx, pose.y - 0.38 * dy, heading);
    let mut c = candidate(pose.x, pose.y, pose.theta, true);
    c.shape = CandidateShape::SingleSide as u8;
    let mut set = CandidateSet::default();
    set.candidates.push(c).unwrap();
    let view = |object: Owner, length: f64, centre: &Pose2| {
        let mut walls = Vec::new();
        push_box(&mut walls, centre, length, 0.6, object);
        s300(Pose2::default(), &walls)
    };
    let (board_scan, vehicle_scan) = (view(Owner::Static, 0.04, &board), view(Owner::Vehicle(1), 0.8, &pose));
    (set, board_scan, vehicle_scan)
}

/// A board 0.6 m wide and 4 cm thick, 8 m off and seen 10° off its face: its face fits a loaded
/// vehicle's front on about 8 beams, and one beam past its far end goes through where that
/// vehicle's body would be — fewer than `empty_side_beams`, but one in eight of its support
/// (`new_track_empty_share`): it starts no track. The vehicle standing there is verified, and
/// once its track runs, the same face continues it.
#[test]
fn a_far_face_with_a_beam_through_its_body_starts_no_track() {
    let (set, board_scan, vehicle_scan) = far_board_and_vehicle();
    let frame = |v: &mut Verifier, points: &PointScan| {
        let mut out = DetectionSet::default();
        let stats = v.verify(&Pose2::default(), &[ScanInput { points, candidates: &set }], &mut out);
        v.remember(&Pose2::default(), &out);
        (out.detections.len(), stats.weak_new_tracks, v.scores()[0])
    };
    let mut v = Verifier::new(VerifyConfig::default());
    let (found, weak, score) = frame(&mut v, &board_scan);
    assert!(score.support >= VerifyConfig::default().new_track_support, "enough beams: {score:?}");
    assert!((1..VerifyConfig::default().empty_side_beams).contains(&score.empty_side), "{score:?}");
    assert_eq!((found, weak), (0, 1), "the board starts no track");
    let without = VerifyConfig { new_track_empty_share: 0.0, ..VerifyConfig::default() };
    assert_eq!(frame(&mut Verifier::new(without), &board_scan).0, 1, "a vehicle without the rule");
    let mut v = Verifier::new(VerifyConfig::default());
    let (found, _, score) = frame(&mut v, &vehicle_scan);
    assert_eq!((found, score.empty_side), (1, 0), "the vehicle");
    assert_eq!(frame(&mut v, &board_scan).0, 1, "the same face continues the vehicle's track");
}

/// The board of the test above, once its face continues a track: one beam in eight through the
/// body in every frame adds up (`seen_through_share`), and from the fifth frame on the track is
/// withheld, not reported (the sums remember 16 frames: 1 + 15/16 + … passes 4 beams there).
/// The vehicle itself, frame after frame, stays reported; without the rule, so does the board.
#[test]
fn a_face_track_whose_body_the_beams_keep_going_through_is_withheld() {
    let (set, board_scan, vehicle_scan) = far_board_and_vehicle();
    // The vehicle starts the track, then `scan` is seen for ten frames: which were reported.
    let run = |config: VerifyConfig, scan: &PointScan| -> (Vec<usize>, usize) {
        let mut v = Verifier::new(config);
        let mut frame = |points: &PointScan| {
            let mut out = DetectionSet::default();
            let stats = v.verify(&Pose2::default(), &[ScanInput { points, candidates: &set }], &mut out);
            v.remember(&Pose2::default(), &out);
            (out.detections.len(), stats.seen_through)
        };
        assert_eq!(frame(&vehicle_scan).0, 1, "the vehicle starts the track");
        let frames: Vec<(usize, usize)> = (0..10).map(|_| frame(scan)).collect();
        (frames.iter().map(|f| f.0).collect(), frames.iter().map(|f| f.1).sum())
    };
    let (board_frames, withheld) = run(VerifyConfig::default(), &board_scan);
    assert_eq!(board_frames, [1, 1, 1, 1, 0, 0, 0, 0, 0, 0], "the board's track");
    assert_eq!(withheld, 6);
    assert_eq!(run(VerifyConfig::default(), &vehicle_scan), (vec![1; 10], 0), "the vehicle's track");
    let without = VerifyConfig { seen_through_share: 0.0, ..VerifyConfig::default() };
    assert_eq!(run(without, &board_scan).0, vec![1; 10], "the board without the rule");
}

/// `spacing_tolerance`: an unloaded vehicle 16 m off shows its 0.7 m side on a few beams 14 cm
/// apart, so its outline may lie up to a spacing off along the side; a beam just past the face
/// that crosses the right outline's edge within half a spacing no longer counts against it. A
/// beam through the middle of where the body would be still does, and near by (4 m) nothing
/// changes.
#[test]
fn a_far_outline_is_not_held_to_beams_that_clip_its_edge_within_a_spacing() {
    let heading = std::f64::consts::FRAC_PI_2;
    let against = |config: VerifyConfig, range: f64, shift: f64| {
        let mut walls = Vec::new();
        push_box(&mut walls, &Pose2::new(range + 0.25, 0.0, heading), 0.7, 0.5, Owner::Vehicle(1));
        push_box(&mut walls, &Pose2::new(range + 4.0, 0.0, 0.0), 2.0, 8.0, Owner::Static); // behind it
        let scan = s300(Pose2::default(), &walls);
        let mut right = candidate(range + 0.25, shift, heading, false);
        right.shape = CandidateShape::SingleSide as u8;
        let mut set = CandidateSet::default();
        set.candidates.push(right).unwrap();
        let mut v = Verifier::new(config);
        let mut out = DetectionSet::default();
        v.verify(&Pose2::default(), &[ScanInput { points: &scan, candidates: &set }], &mut out);
        v.scores()[0].against
    };
    let on = VerifyConfig::default();
    let off = VerifyConfig { spacing_tolerance: 0.0, ..on };
    let shifts: Vec<f64> = (0..=7).map(|k| k as f64 * 0.01).collect();
    let far: Vec<(f64, f64)> = shifts.iter().map(|&s| (against(off, 16.0, s), against(on, 16.0, s))).collect();
    assert!(far.iter().all(|(o, n)| n <= o), "never more against with the tolerance: {far:?}");
    assert!(far.iter().any(|&(o, n)| o > 0.0 && n == 0.0), "a beam clipping the edge is forgiven: {far:?}");
    assert!(against(on, 16.0, 0.35) > 0.0, "half a side off, beams go through the body");
    for &s in &shifts {
        assert_eq!(against(on, 4.0, s), against(off, 4.0, s), "at 4 m the tolerance is margin_tolerance");
    }
}

#[test]
fn a_foreign_scan_placed_where_its_returns_lie_past_mapped_walls_is_not_fused() {
    // The hall of `scene` as map segments; the ego and a peer inside it.
    let map: Vec<MapSegment> =
        [(-1.0, -6.0, 11.0, -6.0), (11.0, -6.0, 11.0, 6.0), (11.0, 6.0, -1.0, 6.0), (-1.0, 6.0, -1.0, -6.0)]
            .iter()
            .map(|&(x0, y0, x1, y1)| MapSegment { x0, y0, x1, y1 })
            .collect();
    let walls = scene();
    let ego = s300(Pose2::default(), &walls);
    let peer = s300(Pose2::new(6.0, 1.5, std::f64::consts::PI), &walls);
    // The same peer scan placed 4 m off (a kidnapped sender that does not know it yet): its
    // returns lie up to 4 m past the hall's walls.
    let mut misplaced = peer;
    for p in misplaced.points.as_mut_slice() {
        p.position.x -= 4.0;
    }
    misplaced.sensor_pose.x -= 4.0;
    let sets = [CandidateSet::default(), CandidateSet::default()];
    let mut v = Verifier::new(VerifyConfig::default());
    v.set_static_map(&map);
    let mut out = DetectionSet::default();
    let run = |v: &mut Verifier, foreign: &PointScan, out: &mut DetectionSet| {
        let inputs = [ScanInput { points: &ego, candidates: &sets[0] }, ScanInput { points: foreign, candidates: &sets[1] }];
        v.verify(&Pose2::default(), &inputs, out)
    };
    let stats = run(&mut v, &peer, &mut out);
    assert_eq!((stats.through_map, out.merged_scans), (0, 1), "the peer where it is: fused");
    let stats = run(&mut v, &misplaced, &mut out);
    assert_eq!((stats.through_map, stats.through_map_inputs, out.merged_scans), (1, 0b10, 0), "4 m off: refused, counted");
    // Switched off: fused.
    let mut off = Verifier::new(VerifyConfig { map_through_share: 0.0, ..VerifyConfig::default() });
    off.set_static_map(&map);
    assert_eq!(run(&mut off, &misplaced, &mut out).through_map, 0);
}
