use super::*;
use swarm_schemas::{PointScan, ScanPoint};

/// Ray-casts a polygon set from the origin: 541 beams over 270°, optional per-beam noise.
fn cast(polys: &[&[(f64, f64)]], noise: impl Fn(usize) -> f64) -> PointScan {
    let mut scan = PointScan {
        angle_min: (-135f32).to_radians(),
        angle_increment: 0.5f32.to_radians(),
        range_max: 30.0,
        ..Default::default()
    };
    for i in 0..541 {
        let a = scan.angle_min as f64 + i as f64 * scan.angle_increment as f64;
        let (dx, dy) = (a.cos(), a.sin());
        let mut best = f64::INFINITY;
        for poly in polys {
            for w in poly.windows(2) {
                let ((x1, y1), (x2, y2)) = (w[0], w[1]);
                let (ex, ey) = (x2 - x1, y2 - y1);
                let den = dx * ey - dy * ex;
                if den.abs() < 1e-12 {
                    continue;
                }
                let t = (x1 * ey - y1 * ex) / den;
                let u = (x1 * dy - y1 * dx) / den;
                if t > 0.0 && (0.0..=1.0).contains(&u) {
                    best = best.min(t);
                }
            }
        }
        if best.is_finite() {
            let r = best + noise(i);
            scan.points
                .push(ScanPoint {
                    position: Point2::new((r * dx) as f32, (r * dy) as f32),
                    range: r as f32,
                    beam: i as u16,
                    reserved: 0,
                })
                .unwrap();
        }
    }
    scan
}

const ROOM: &[(f64, f64)] = &[(-4.0, -3.0), (6.0, -3.0), (6.0, 5.0), (-4.0, 5.0), (-4.0, -3.0)];
const BOX: &[(f64, f64)] = &[(2.0, 0.5), (2.7, 0.5), (2.7, 1.0), (2.0, 1.0), (2.0, 0.5)];

fn check_properties(extractor: &LineExtractor, scan: &PointScan, lines: &LineScan) {
    let tol = extractor.config().split_distance;
    let points = scan.points.as_slice();
    for line in lines.lines.iter() {
        let (a, b) = (line.first_point as usize, line.last_point as usize);
        let fit = fit_line(&points[a..=b]);
        for k in a..=b {
            assert!(fit.distance(points[k].position) <= tol + 1e-6, "point {k} off line {line:?}");
        }
        for k in a + 1..=b {
            assert!(
                !extractor.is_breakpoint(&points[k - 1], &points[k], scan.angle_increment as f64),
                "line {line:?} bridges a breakpoint at {k}"
            );
        }
        assert!(line.point_count() >= extractor.config().min_line_points);
    }
}

#[test]
fn room_with_a_box_gives_walls_and_box_sides() {
    let scan = cast(&[ROOM, BOX], |_| 0.0);
    let mut ex = LineExtractor::new(SegmentConfig::default());
    let mut out = LineScan::default();
    let stats = ex.extract(&scan, &mut out);
    assert_eq!(stats.overflow, 0);
    check_properties(&ex, &scan, &out);
    // The box shows two sides to the sensor: its 0.7 m and its 0.5 m side.
    let lengths: Vec<f32> = out.lines.iter().map(|l| l.length()).collect();
    assert!(lengths.iter().any(|&l| (l - 0.5).abs() < 0.05), "{lengths:?}");
    assert!(lengths.iter().any(|&l| (l - 0.7).abs() < 0.06), "{lengths:?}");
    // Walls are long lines.
    assert!(lengths.iter().filter(|&&l| l > 3.0).count() >= 3, "{lengths:?}");
}

#[test]
fn noisy_walls_stay_single_lines() {
    // Deterministic pseudo-noise of ±1 cm.
    let scan = cast(&[ROOM], |i| ((i * 7919 % 101) as f64 / 100.0 - 0.5) * 0.02);
    let mut ex = LineExtractor::new(SegmentConfig::default());
    let mut out = LineScan::default();
    ex.extract(&scan, &mut out);
    check_properties(&ex, &scan, &out);
    // Four walls visible (the room corners split them); noise must not fragment them much.
    assert!(out.lines.len() <= 8, "{} lines", out.lines.len());
}

#[test]
fn no_return_gap_splits_a_segment() {
    let mut scan = cast(&[ROOM], |_| 0.0);
    // Remove beams 200..205: a gap without returns in the middle of a wall.
    let kept: Vec<ScanPoint> = scan.points.iter().copied().filter(|p| !(200..205).contains(&p.beam)).collect();
    scan.points.copy_from_slice(&kept).unwrap();
    let mut ex = LineExtractor::new(SegmentConfig::default());
    let mut out = LineScan::default();
    ex.extract(&scan, &mut out);
    check_properties(&ex, &scan, &out);
    for seg in out.segments.iter() {
        let (a, b) = (scan.points[seg.first_point as usize].beam, scan.points[seg.last_point as usize].beam);
        assert!(!(a < 200 && b >= 205), "segment bridges the gap: {a}..{b}");
    }
}

/// One beam without a return on a wall (a dark spot) leaves the wall one segment; the same
/// missing beam at the edge of a box in front of the wall does not join box and wall, whose
/// points lie far apart. Without the bridge, the dropout splits the wall.
#[test]
fn a_single_dropout_splits_no_surface_but_joins_no_objects() {
    let without = |scan: &PointScan, beam: u16| {
        let mut scan = *scan;
        let kept: Vec<ScanPoint> = scan.points.iter().copied().filter(|p| p.beam != beam).collect();
        scan.points.copy_from_slice(&kept).unwrap();
        scan
    };
    let spans = |config: SegmentConfig, scan: &PointScan, a: u16, b: u16| {
        let mut ex = LineExtractor::new(config);
        let mut out = LineScan::default();
        ex.extract(scan, &mut out);
        check_properties(&ex, scan, &out);
        out.segments.iter().any(|seg| {
            let (first, last) = (scan.points[seg.first_point as usize].beam, scan.points[seg.last_point as usize].beam);
            first <= a && last >= b
        })
    };
    // Beam 300 looks at the wall x = 6 m, 15° left.
    let wall = without(&cast(&[ROOM], |_| 0.0), 300);
    assert!(spans(SegmentConfig::default(), &wall, 299, 301), "the wall goes on across the dropout");
    let never = SegmentConfig { bridge_missing_beams: 0, ..SegmentConfig::default() };
    assert!(!spans(never, &wall, 299, 301), "split without the bridge");
    // The beam just past the box's far edge would have reached the wall behind it.
    let room_and_box = cast(&[ROOM, BOX], |_| 0.0);
    let last_on_box = room_and_box.points.iter().filter(|p| p.range < 3.0).map(|p| p.beam).max().unwrap();
    let edge = without(&room_and_box, last_on_box + 1);
    assert!(!spans(SegmentConfig::default(), &edge, last_on_box, last_on_box + 2), "box and wall stay apart");
}

#[test]
fn empty_and_tiny_scans() {
    let mut ex = LineExtractor::new(SegmentConfig::default());
    let mut out = LineScan::default();
    let stats = ex.extract(&PointScan::default(), &mut out);
    assert_eq!((stats.segments, out.lines.len()), (0, 0));
    let mut two = PointScan { angle_increment: 0.01, ..Default::default() };
    two.points.push(ScanPoint { position: Point2::new(1.0, 0.0), range: 1.0, beam: 0, reserved: 0 }).unwrap();
    two.points.push(ScanPoint { position: Point2::new(1.0, 0.01), range: 1.0, beam: 1, reserved: 0 }).unwrap();
    let stats = ex.extract(&two, &mut out);
    assert_eq!((stats.segments, stats.small_segments, out.lines.len()), (1, 1, 0));
}

#[test]
fn breakpoint_threshold_matches_borges_aldon() {
    let ex = LineExtractor::new(SegmentConfig { range_sigma: 0.01, ..Default::default() });
    // Δφ 0.5°, λ 10°: factor sin 0.5° / sin 9.5° ≈ 0.0529 → 0.29 m at 5 m with 3σ = 3 cm.
    let d = ex.breakpoint_distance(5.0, 0.5f64.to_radians());
    assert!((d - 0.2945).abs() < 0.002, "{d}");
}

/// A side 0.66 m long seen from 1 m, its corner at a grazing angle: range noise puts a point
/// 4 cm before the corner farthest from the chord, IEPF splits there, and the piece from it to
/// the corner is too short to be a line. Its points on the side belong to the side.
#[test]
fn a_side_keeps_the_points_past_an_early_split() {
    let mut scan = PointScan {
        angle_min: (-135f32).to_radians(),
        angle_increment: 0.5f32.to_radians(),
        range_max: 30.0,
        ..Default::default()
    };
    // In scan order (angle increasing): the far face's first point, then the side from the
    // corner (y = −0.09) to its far end (y = 0.57). The four points next to the corner lie
    // 1 cm towards the far face, the one before them 0.5 cm away from it.
    let mut positions = vec![(1.05, -0.095)];
    for k in (0..=66).rev() {
        let x = match k {
            63..=66 => 1.01,
            62 => 0.995,
            _ => 1.0,
        };
        positions.push((x, 0.57 - 0.01 * k as f64));
    }
    for (beam, &(x, y)) in positions.iter().enumerate() {
        let position = Point2::new(x as f32, y as f32);
        let range = (x * x + y * y).sqrt() as f32;
        scan.points.push(ScanPoint { position, range, beam: beam as u16, reserved: 0 }).unwrap();
    }
    let mut ex = LineExtractor::new(SegmentConfig::default());
    let mut out = LineScan::default();
    ex.extract(&scan, &mut out);
    check_properties(&ex, &scan, &out);
    assert_eq!(out.lines.len(), 1, "{:?}", out.lines);
    let side = out.lines[0];
    assert_eq!((side.first_point, side.last_point), (1, 67), "the side from its corner to its end");
    assert!((side.length() - 0.66).abs() < 0.005, "{}", side.length());
}
