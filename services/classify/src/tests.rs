use super::*;
use swarm_schemas::{wrap_angle, LineScan, PointScan};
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
    classified(boxes, ClassifyConfig::default())
}

/// What a classifier of `config` makes of a scan of `boxes`.
fn classified(boxes: &[(Pose2, f64, f64)], config: ClassifyConfig) -> CandidateSet {
    let scan = scan_of(boxes);
    let mut lines = LineScan::default();
    LineExtractor::new(SegmentConfig::default()).extract(&scan, &mut lines);
    let mut out = CandidateSet::default();
    Classifier::new(config).classify(&scan, &lines, &mut out);
    out
}

fn best_match(set: &CandidateSet, truth: &Pose2, loaded: u8) -> Option<(f64, f64)> {
    set.candidates
        .iter()
        .filter(|c| c.loaded == loaded)
        .map(|c| {
            let d = ((c.pose.x - truth.x).powi(2) + (c.pose.y - truth.y).powi(2)).sqrt();
            let h = wrap_angle(c.pose.theta - truth.theta).abs();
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
    assert!(near.iter().any(|c| wrap_angle(c.pose.theta - truth.theta).abs() < 0.05));
    assert!(near.iter().any(|c| wrap_angle(c.pose.theta - truth.theta - std::f64::consts::PI).abs() < 0.05));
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
fn sides_too_long_for_a_vehicle_are_reported_as_structures() {
    // A pallet (1.2 × 0.8) seen on two faces, a vehicle seen on two: the pallet's 1.2 m face is
    // longer than `structure_length`, and its 0.8 m face, meeting it in a corner, belongs to
    // the same object too large for a vehicle; nothing of the vehicle is a structure.
    let set = candidates(&[(Pose2::new(3.0, -1.0, 0.3), 1.2, 0.8), (Pose2::new(3.0, 1.5, 0.0), 0.8, 0.6)]);
    assert_eq!(set.structures.len(), 2, "{:?}", set.structures);
    let length = |l: &swarm_schemas::LineSegment| (l.end.x - l.start.x).hypot(l.end.y - l.start.y);
    let mut lengths: Vec<f32> = set.structures.iter().map(length).collect();
    lengths.sort_by(f32::total_cmp);
    assert!((lengths[0] - 0.8).abs() < 0.05 && (lengths[1] - 1.2).abs() < 0.05, "{lengths:?}");
    // Both on the pallet: their midpoints within its circumscribed circle.
    for l in set.structures.iter() {
        let mid = ((l.start.x + l.end.x) / 2.0, (l.start.y + l.end.y) / 2.0);
        assert!((mid.0 - 3.0).hypot(mid.1 + 1.0) < 0.75, "{mid:?}");
    }
}

#[test]
fn the_length_of_a_face_tells_a_side_from_another_outlines_end() {
    // An unloaded vehicle's 0.7 m side seen square on from 6–11 m, where a few beams span it: the
    // loaded outline's 0.6 m end fits the same face if both its corners sit on the outermost
    // returns, which the beam spacing makes unlikely. Wherever both are candidates, the
    // side's hypothesis fits better.
    let mut ambiguous = 0;
    for range in [6.0, 7.0, 8.0, 9.0, 10.0, 11.0] {
        let set = candidates(&[(Pose2::new(range, 0.3, std::f64::consts::FRAC_PI_2), 0.7, 0.5)]);
        let fit = |loaded: u8| {
            let c = set.candidates.iter().filter(|c| c.loaded == loaded && c.shape == CandidateShape::SingleSide as u8);
            c.map(|c| c.size_fit_log).fold(f32::NEG_INFINITY, f32::max)
        };
        let (side, end) = (fit(0), fit(1));
        assert!(side.is_finite() && side <= 0.0, "range {range}: the side is a candidate: {set:?}");
        if end.is_finite() {
            ambiguous += 1;
            assert!(side > end, "range {range}: the side fits {side}, the end {end}");
        }
    }
    assert!(ambiguous >= 2, "the end fits the face at {ambiguous} ranges");
    // Switched off, neither is judged.
    let config = ClassifyConfig { size_fit: false, ..Default::default() };
    let set = classified(&[(Pose2::new(8.0, 0.3, std::f64::consts::FRAC_PI_2), 0.7, 0.5)], config);
    assert!(set.candidates.iter().all(|c| c.size_fit_log == 0.0), "{set:?}");
}

#[test]
fn a_face_longer_than_any_vehicle_side_is_a_structure() {
    // A box's 0.95 m face seen alone, square on: no vehicle has a side that long (0.8 m and a
    // few centimetres), so it is a structure for the verifier to remember.
    let set = candidates(&[(Pose2::new(3.0, 0.0, 0.0), 0.5, 0.95)]);
    assert_eq!(set.structures.len(), 1, "{:?}", set.structures);
    let l = &set.structures[0];
    assert!(((l.end.x - l.start.x).hypot(l.end.y - l.start.y) - 0.95).abs() < 0.05, "{l:?}");
}

#[test]
fn ego_outline_is_dropped() {
    let c = Classifier::new(ClassifyConfig::default());
    let mut out = CandidateSet::default();
    let mut stats = ClassifyStats::default();
    c.push(VehicleCandidate { pose: Pose2::new(0.1, 0.0, 0.0), ..Default::default() }, &mut out, &mut stats);
    assert_eq!((out.candidates.len(), stats.ego_candidates), (0, 1));
}

#[test]
fn lines_that_do_not_fit_their_points_are_refused_not_trusted() {
    let scan = scan_of(&[(Pose2::new(3.0, 0.5, 0.3), 0.7, 0.5)]);
    let mut lines = LineScan::default();
    LineExtractor::new(SegmentConfig::default()).extract(&scan, &mut lines);
    assert!(!lines.lines.is_empty());
    assert_eq!(check_indices(&scan, &lines), Ok(()));
    let mut classifier = Classifier::new(ClassifyConfig::default());
    let mut out = CandidateSet::default();
    assert!(!classifier.classify(&scan, &lines, &mut out).invalid_input);
    let n = scan.points.len() as u16;
    type Corruption = (&'static str, fn(&mut LineScan, u16));
    let corruptions: [Corruption; 5] = [
        ("line past the points", |l, n| l.lines.as_mut_slice()[0].last_point = n),
        ("reversed line", |l, _| {
            let line = &mut l.lines.as_mut_slice()[0];
            (line.first_point, line.last_point) = (line.last_point, line.first_point.saturating_sub(1));
        }),
        ("unknown segment", |l, _| l.lines.as_mut_slice()[0].segment = u16::MAX),
        ("segment past the points", |l, n| l.segments.as_mut_slice()[0].last_point = n + 7),
        ("line outside its segment", |l, _| {
            let last = l.lines.len() - 1;
            l.lines.as_mut_slice()[last].segment = 0;
        }),
    ];
    for (what, corrupt) in corruptions {
        let mut bad = lines;
        corrupt(&mut bad, n);
        if bad == lines {
            continue; // the corruption happens to change nothing on this scan
        }
        let stats = classifier.classify(&scan, &bad, &mut out);
        assert!(stats.invalid_input, "{what}: accepted");
        assert!(out.candidates.is_empty(), "{what}: candidates from a bad sample");
    }
    // Arbitrary indices: never a panic; what passes the check is classified.
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    for _ in 0..2000 {
        let mut bad = lines;
        for line in bad.lines.as_mut_slice() {
            let r = next();
            line.first_point = (r % (n as u64 + 3)) as u16;
            line.last_point = ((r >> 16) % (n as u64 + 3)) as u16;
            line.segment = ((r >> 32) % (bad.segments.len() as u64 + 2)) as u16;
        }
        let stats = classifier.classify(&scan, &bad, &mut out);
        assert_eq!(stats.invalid_input, check_indices(&scan, &bad).is_err());
    }
}

#[test]
fn a_stray_return_near_a_corner_does_not_cut_the_side() {
    // A loaded vehicle shows its 0.6 m width squarely; one beam three from the face's end reads
    // short (the beam model's stray return, dust). The two points beyond it are too few for a
    // line of their own, yet they are the face: the side goes on through the stray, ends free
    // and is a whole single side — not a side cut by an occluder.
    let truth = Pose2::new(2.0, 0.0, 0.0);
    let mut scan = scan_of(&[(truth, 0.8, 0.6)]);
    let face: Vec<usize> = (0..scan.points.len()).filter(|&i| (scan.points[i].position.x - 1.6).abs() < 0.02).collect();
    assert!(face.len() > 30, "the face is seen: {} points", face.len());
    let stray = face[face.len() - 3];
    let p = &mut scan.points.as_mut_slice()[stray];
    let (c, s) = (p.position.x / p.range, p.position.y / p.range);
    p.range = 0.5;
    p.position = swarm_schemas::Point2 { x: 0.5 * c, y: 0.5 * s };
    let set = classify_scan(&scan);
    assert!(
        has_candidate_at(&set, &truth, 1, CandidateShape::SingleSide, 0.02, 2.0),
        "a whole single side at the true pose: {set:?}"
    );
}

#[test]
fn a_stray_return_at_the_corner_does_not_break_the_l_shape() {
    // The beam that would hit an unloaded vehicle's corner reads short: the segment breaks
    // there, but the two legs still meet in the corner of one object.
    let truth = Pose2::new(2.5, 0.3, 0.9);
    let mut scan = scan_of(&[(truth, 0.7, 0.5)]);
    let (c, s) = (truth.theta.cos(), truth.theta.sin());
    let corner = [(0.35, 0.25), (0.35, -0.25), (-0.35, 0.25), (-0.35, -0.25)]
        .map(|(u, v)| (truth.x + c * u - s * v, truth.y + s * u + c * v))
        .into_iter()
        .min_by(|a, b| a.0.hypot(a.1).total_cmp(&b.0.hypot(b.1)))
        .unwrap();
    let at_corner = (0..scan.points.len())
        .min_by(|&i, &j| {
            let d = |k: usize| (scan.points[k].position.x as f64 - corner.0).hypot(scan.points[k].position.y as f64 - corner.1);
            d(i).total_cmp(&d(j))
        })
        .unwrap();
    let p = &mut scan.points.as_mut_slice()[at_corner];
    let (dx, dy) = (p.position.x / p.range, p.position.y / p.range);
    p.range = 1.0;
    p.position = swarm_schemas::Point2 { x: dx, y: dy };
    let set = classify_scan(&scan);
    assert!(has_candidate_at(&set, &truth, 0, CandidateShape::LShape, 0.02, 1.0), "an L-shape at the true pose: {set:?}");
}

#[test]
fn a_vehicle_larger_than_its_outline_is_centred_by_its_measured_legs() {
    // 3 cm longer and 2 cm wider than the unloaded outline, both legs seen whole: the outline
    // alone puts the centre ~1.8 cm off; the measured legs pull it (and the extent) back.
    let truth = Pose2::new(2.0, 0.6, 1.1);
    let scan = scan_of(&[(truth, 0.73, 0.52)]);
    let mut lines = LineScan::default();
    LineExtractor::new(SegmentConfig::default()).extract(&scan, &mut lines);
    let nearest = |config: ClassifyConfig| {
        let mut set = CandidateSet::default();
        Classifier::new(config).classify(&scan, &lines, &mut set);
        set.candidates
            .iter()
            .filter(|c| c.loaded == 0 && c.shape == CandidateShape::LShape as u8)
            .map(|c| ((c.pose.x - truth.x).hypot(c.pose.y - truth.y), c.length as f64, c.width as f64))
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .unwrap_or_else(|| panic!("an L-shape: {set:?}"))
    };
    let (outline_only, l0, w0) = nearest(ClassifyConfig { outline_size_sigma: 0.0, ..Default::default() });
    let (measured, l, w) = nearest(ClassifyConfig::default());
    assert_eq!((l0, w0), (0.70f32 as f64, 0.50f32 as f64), "sigma 0 keeps the outline");
    assert!(outline_only > 0.012, "the outline alone is off: {outline_only}");
    assert!(measured < outline_only / 2.0, "measured legs {measured} vs outline {outline_only}");
    assert!(l > 0.715 && l <= 0.74 && w > 0.505 && w <= 0.54, "extent {l} x {w}");
}

#[test]
fn configurations_the_classifier_cannot_use_are_refused() {
    assert!(ClassifyConfig::default().validate().is_ok());
    let bad = [
        ClassifyConfig { outline_size_sigma: -0.01, ..Default::default() },
        ClassifyConfig { outline_size_sigma: f64::NAN, ..Default::default() },
        ClassifyConfig { range_sigma: 0.0, ..Default::default() },
        ClassifyConfig { unloaded: Outline { length: -0.7, width: 0.5 }, ..Default::default() },
    ];
    for config in bad {
        let error = config.validate().expect_err("refused");
        assert!(error.contains("must be"), "{error}");
    }
}

/// Whether `set` holds a candidate of `loaded` and `shape` within `distance` (m) and
/// `heading_deg` (modulo 180°) of `truth`.
fn has_candidate_at(
    set: &CandidateSet,
    truth: &Pose2,
    loaded: u8,
    shape: CandidateShape,
    distance: f64,
    heading_deg: f64,
) -> bool {
    set.candidates.iter().filter(|c| c.loaded == loaded && c.shape == shape as u8).any(|c| {
        let h = wrap_angle(c.pose.theta - truth.theta).abs();
        (c.pose.x - truth.x).hypot(c.pose.y - truth.y) < distance && h.min(std::f64::consts::PI - h) < heading_deg.to_radians()
    })
}

/// A wall 7 m ahead, 20 m long: the background the beams past an object's ends see.
const BACK_WALL: (Pose2, f64, f64) = (Pose2 { x: 7.0, y: 0.0, theta: std::f64::consts::FRAC_PI_2 }, 20.0, 0.2);

/// Candidates from `scan` with the default configuration.
fn classify_scan(scan: &PointScan) -> CandidateSet {
    let mut lines = LineScan::default();
    LineExtractor::new(SegmentConfig::default()).extract(scan, &mut lines);
    let mut set = CandidateSet::default();
    Classifier::new(ClassifyConfig::default()).classify(scan, &lines, &mut set);
    set
}

#[test]
fn a_box_smaller_than_both_outlines_gives_no_candidate() {
    // A 0.5 × 0.5 m box turned towards the sensor shows two whole 0.5 m faces that end where
    // the next beams see past them. Its 0.5 m face fits an unloaded vehicle's width, but the
    // other face, ending free after 0.5 m, says the body is not 0.7 m deep: no hypothesis fits
    // (neither as an L nor as a single side with its depth in the box's shadow).
    let scan = scan_of(&[(Pose2::new(3.0, 1.0, 1.1), 0.5, 0.5), BACK_WALL]);
    let set = classify_scan(&scan);
    assert!(set.candidates.is_empty(), "{set:?}");
}

#[test]
fn a_dropout_past_a_corner_does_not_shorten_the_vehicle() {
    // The beams on the last 8 cm of an unloaded vehicle's long leg give no echo (max-range
    // readings): the end is unknown, not seen past, so the short leg may be partial and the
    // L-shape still stands.
    let truth = Pose2::new(2.5, -0.4, -0.7);
    let mut scan = scan_of(&[(truth, 0.7, 0.5), BACK_WALL]);
    let (c, s) = (truth.theta.cos(), truth.theta.sin());
    let corners = [(0.35, 0.25), (0.35, -0.25), (-0.35, 0.25), (-0.35, -0.25)]
        .map(|(u, v)| (truth.x + c * u - s * v, truth.y + s * u + c * v));
    let range = |p: &(f64, f64)| p.0.hypot(p.1);
    let near = corners.iter().copied().min_by(|a, b| range(a).total_cmp(&range(b))).unwrap();
    // The far end of the long leg: the corner 0.7 m from the near one.
    let far = corners.iter().copied().find(|p| ((p.0 - near.0).hypot(p.1 - near.1) - 0.7).abs() < 1e-6).unwrap();
    let range_max = scan.range_max;
    for p in scan.points.as_mut_slice() {
        if (p.position.x as f64 - far.0).hypot(p.position.y as f64 - far.1) < 0.08 {
            let (dx, dy) = (p.position.x / p.range, p.position.y / p.range);
            p.range = range_max;
            p.position = swarm_schemas::Point2 { x: dx * range_max, y: dy * range_max };
        }
    }
    let set = classify_scan(&scan);
    assert!(has_candidate_at(&set, &truth, 0, CandidateShape::LShape, 0.03, 2.0), "an L-shape at the true pose: {set:?}");
}

#[test]
fn a_beam_without_return_does_not_cut_the_side() {
    // As with a stray return: two beams three from the end of a loaded vehicle's squarely seen
    // 0.6 m face give no return; the points beyond are the face, which is whole.
    let truth = Pose2::new(2.0, 0.0, 0.0);
    let mut scan = scan_of(&[(truth, 0.8, 0.6)]);
    let face: Vec<usize> = (0..scan.points.len()).filter(|&i| (scan.points[i].position.x - 1.6).abs() < 0.02).collect();
    let dropped = [face[face.len() - 4], face[face.len() - 3]];
    let kept: Vec<_> = scan.points.as_slice().iter().enumerate().filter(|(i, _)| !dropped.contains(i)).map(|(_, p)| *p).collect();
    scan.points.clear();
    for p in kept {
        scan.points.push(p).unwrap();
    }
    let set = classify_scan(&scan);
    assert!(
        has_candidate_at(&set, &truth, 1, CandidateShape::SingleSide, 0.02, 2.0),
        "a whole single side at the true pose: {set:?}"
    );
}

/// Two vehicles standing side by side 0.4 m apart (a dock, a parking row), seen at a grazing
/// angle (their faces on y = 0.6 m, 4–5 m away, about 8° off the line of sight): their faces line up into one long side, the gap hidden between two points. That is
/// no structure (remembered, it would reject both vehicles for a minute); a wall seen densely
/// enough to show such a gap still is.
#[test]
fn vehicles_side_by_side_seen_at_a_grazing_angle_are_no_structure() {
    let row = [
        (Pose2::new(4.0, 1.0, std::f64::consts::FRAC_PI_2), 0.8, 0.6),
        (Pose2::new(5.0, 1.0, std::f64::consts::FRAC_PI_2), 0.8, 0.6),
    ];
    let scan = scan_of(&row);
    let mut lines = LineScan::default();
    LineExtractor::new(SegmentConfig::default()).extract(&scan, &mut lines);
    let structures = |max_gap: f64| {
        let mut set = CandidateSet::default();
        Classifier::new(ClassifyConfig { structure_max_gap: max_gap, ..ClassifyConfig::default() })
            .classify(&scan, &lines, &mut set);
        set.structures
    };
    // Without the split the row is one structure across the gap: the case is the real one.
    let spans_gap = |l: &swarm_schemas::LineSegment| l.start.x.min(l.end.x) < 4.25 && l.start.x.max(l.end.x) > 4.75;
    assert!(structures(10.0).iter().any(spans_gap), "{:?}", structures(10.0));
    assert!(!structures(ClassifyConfig::default().structure_max_gap).iter().any(spans_gap), "{:?}", structures(0.3));
    // A 2 m wall at the same distance, 18° off the line of sight: points 12 cm apart.
    let wall = scan_of(&[(Pose2::new(4.5, 1.6, 0.0), 2.0, 0.2)]);
    let set = classify_scan(&wall);
    assert!(set.structures.iter().any(|l| (l.end.x - l.start.x).abs() > 1.8), "{:?}", set.structures);
}

/// A 0.5 m box seen on two faces, both far ends free (the wall behind seen past them): smaller than every outline and fitting
/// none, it is reported among the structures (so that its face seen alone later is known); a
/// vehicle seen the same way, a few centimetres off its outline, is not.
#[test]
fn a_box_seen_whole_is_remembered_a_vehicle_is_not() {
    let face_count = |boxes: &[(Pose2, f64, f64)], remember: bool| {
        classified(boxes, ClassifyConfig { remember_whole_objects: remember, ..ClassifyConfig::default() }).structures.len()
    };
    // A wall behind, so that the beams past the far ends return.
    // Both faces about 45° off the line of sight.
    let square = [(Pose2::new(2.5, 0.8, 1.1), 0.5, 0.5), BACK_WALL];
    assert_eq!(face_count(&square, true), face_count(&square, false) + 2, "its two faces");
    for (l, w) in [(0.67, 0.47), (0.73, 0.53), (0.77, 0.57), (0.83, 0.63)] {
        let vehicle = [(Pose2::new(2.5, 0.8, 1.1), l, w), BACK_WALL];
        assert_eq!(face_count(&vehicle, true), face_count(&vehicle, false), "{l} × {w}");
    }
}

/// A thin box (a 0.8 m face like a loaded vehicle's side, 0.3 m deep) seen as an L with its
/// long face at a grazing angle: the thin face, seen squarely and clearly ending, says it is no
/// vehicle, and both faces are remembered. Vehicles seen the same way, a few cm off their
/// outlines, are not.
#[test]
fn a_thin_box_seen_at_an_angle_is_remembered_a_vehicle_is_not() {
    let faces = |boxes: &[(Pose2, f64, f64)]| {
        let count = |remember: bool| {
            let set = classified(boxes, ClassifyConfig { remember_whole_objects: remember, ..ClassifyConfig::default() });
            (set.structures.len(), set.candidates.len())
        };
        (count(true), count(false))
    };
    // The long face about 70° off the line of sight, the thin one about 20°.
    let thin_box = [(Pose2::new(2.6, 0.9, 1.553), 0.3, 0.8), BACK_WALL];
    let ((with, candidates), (without, _)) = faces(&thin_box);
    assert_eq!(candidates, 0, "no outline fits a 0.3 m face");
    assert_eq!(with, without + 2, "its two faces");
    for (l, w) in [(0.67, 0.47), (0.73, 0.53), (0.77, 0.57), (0.83, 0.63)] {
        let vehicle = [(Pose2::new(2.6, 0.9, 1.553), w, l), BACK_WALL];
        let ((with, _), (without, _)) = faces(&vehicle);
        assert_eq!(with, without, "{l} × {w}");
    }
}

/// The same thin box twice as far off (its end beams about 5 cm apart): remembered too, so
/// that the long face seen alone from farther still is known before the box is passed close
/// by. Vehicles there, 3 cm off both outlines, are not.
#[test]
fn a_thin_box_seen_from_farther_off_is_remembered_a_vehicle_is_not() {
    let wall = (Pose2::new(9.0, 0.0, std::f64::consts::FRAC_PI_2), 20.0, 0.2);
    let pose = Pose2::new(5.2, 1.8, 1.553);
    let count = |boxes: &[(Pose2, f64, f64)], remember: bool| {
        let set = classified(boxes, ClassifyConfig { remember_whole_objects: remember, ..ClassifyConfig::default() });
        (set.structures.len(), set.candidates.len())
    };
    let thin_box = [(pose, 0.3, 0.8), wall];
    let ((with, candidates), (without, _)) = (count(&thin_box, true), count(&thin_box, false));
    assert_eq!(candidates, 0, "no outline fits a 0.3 m face");
    assert_eq!(with, without + 2, "its two faces");
    for (l, w) in [(0.67, 0.47), (0.73, 0.53), (0.77, 0.57), (0.83, 0.63)] {
        let vehicle = [(pose, w, l), wall];
        assert_eq!(count(&vehicle, true).0, count(&vehicle, false).0, "{l} × {w}");
    }
}

/// `scan` with each range moved by deterministic noise of σ `sigma` (splitmix64 from `seed`,
/// Box–Muller), its points recomputed.
fn noisy(mut scan: PointScan, sigma: f64, seed: u64) -> PointScan {
    let mut x = seed;
    let mut uniform = || {
        x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = x;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    };
    let (angle_min, increment) = (scan.angle_min as f64, scan.angle_increment as f64);
    for p in scan.points.as_mut_slice() {
        let (u1, u2) = (uniform().max(1e-12), uniform());
        let n = sigma * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
        let r = ((p.range as f64 + n) * 100.0).round() / 100.0;
        let a = angle_min + p.beam as f64 * increment;
        p.range = r as f32;
        p.position = swarm_schemas::Point2 { x: (r * a.cos()) as f32, y: (r * a.sin()) as f32 };
    }
    scan
}

fn classified_scan(scan: &PointScan, config: ClassifyConfig) -> CandidateSet {
    let mut lines = LineScan::default();
    LineExtractor::new(SegmentConfig::default()).extract(scan, &mut lines);
    let mut out = CandidateSet::default();
    Classifier::new(config).classify(scan, &lines, &mut out);
    out
}

#[test]
fn a_side_reaches_its_corner_seen_at_a_grazing_angle() {
    // An unloaded vehicle's 0.7 m side seen square on from 1.2–3 m, its end face at a grazing
    // angle, with the S300's range noise: now and then the fit of the end face's few points takes
    // the side's points at the corner, the side alone comes out shorter than 0.7 m by more than
    // its ends' beam spacing, and only the loaded outline's 0.6 m end fits it. Reaching to the
    // end face's points still on the side's line, the side's own outline is a candidate in
    // every such view where it was before, and in some more.
    let (mut gained, mut lost) = (0, 0);
    for x in [1.2, 1.5, 2.0, 2.5, 3.0] {
        for y_end in [-0.03, -0.05, -0.08, -0.1, -0.15, -0.2] {
            for seed in 0..20u64 {
                let pose = Pose2::new(x + 0.25, y_end - 0.35, std::f64::consts::FRAC_PI_2);
                let scan = noisy(scan_of(&[(pose, 0.7, 0.5)]), 0.006, seed);
                let found = |corner_extension: bool| {
                    let set = classified_scan(&scan, ClassifyConfig { corner_extension, ..Default::default() });
                    best_match(&set, &pose, 0).is_some_and(|(d, _)| d < 0.03)
                };
                let (with, without) = (found(true), found(false));
                gained += (with && !without) as u32;
                lost += (!with && without) as u32;
            }
        }
    }
    assert_eq!(lost, 0, "views where the side's outline was lost");
    assert!(gained >= 5, "views where it was gained: {gained}");
}
