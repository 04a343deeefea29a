//! Ray casting against line segments (the hall's walls, obstacles and vehicle outlines).

use swarm_schemas::Pose2;

/// What a ray hit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Owner {
    /// Walls and fixed obstacles.
    Static,
    /// The outline of a vehicle.
    Vehicle(u32),
}

/// A segment of some object's outline.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Wall {
    /// First end.
    pub a: (f64, f64),
    /// Second end.
    pub b: (f64, f64),
    /// Object the segment belongs to.
    pub owner: Owner,
}

/// Distance along the ray `origin + t·dir` (unit `dir`) to `wall`, if it is hit at `t > 0`.
pub fn intersect(origin: (f64, f64), dir: (f64, f64), wall: &Wall) -> Option<f64> {
    let (ex, ey) = (wall.b.0 - wall.a.0, wall.b.1 - wall.a.1);
    let den = dir.0 * ey - dir.1 * ex;
    if den.abs() < 1e-12 {
        return None;
    }
    let (wx, wy) = (wall.a.0 - origin.0, wall.a.1 - origin.1);
    let t = (wx * ey - wy * ex) / den;
    let u = (wx * dir.1 - wy * dir.0) / den;
    (t > 1e-9 && (0.0..=1.0).contains(&u)).then_some(t)
}

/// Nearest hit of the ray among `walls`, skipping those owned by `exclude`.
pub fn cast(origin: (f64, f64), dir: (f64, f64), walls: &[Wall], exclude: Option<Owner>) -> Option<(f64, Owner)> {
    let mut best: Option<(f64, Owner)> = None;
    for w in walls {
        if Some(w.owner) == exclude {
            continue;
        }
        if let Some(t) = intersect(origin, dir, w) {
            if best.is_none_or(|(bt, _)| t < bt) {
                best = Some((t, w.owner));
            }
        }
    }
    best
}

/// Corners of a `length × width` rectangle centred at `pose`, counter-clockwise from front-left.
pub fn box_corners(pose: &Pose2, length: f64, width: f64) -> [(f64, f64); 4] {
    let (c, s) = (pose.theta.cos(), pose.theta.sin());
    let (hl, hw) = (length / 2.0, width / 2.0);
    let local = [(hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw)];
    local.map(|(x, y)| (pose.x + c * x - s * y, pose.y + s * x + c * y))
}

/// Appends the four sides of a rectangle to `walls`.
pub fn push_box(walls: &mut Vec<Wall>, pose: &Pose2, length: f64, width: f64, owner: Owner) {
    let k = box_corners(pose, length, width);
    for i in 0..4 {
        walls.push(Wall { a: k[i], b: k[(i + 1) % 4], owner });
    }
}

/// A noise-free scan from a sensor at the origin of its frame (`sensor` in the target frame) as
/// points of the target frame, readings rounded to `resolution`: a test fixture builder for the
/// stage libraries, which work on [`PointScan`](swarm_schemas::PointScan)s.
pub fn cast_point_scan(
    sensor: &Pose2,
    angle_min: f64,
    angle_increment: f64,
    beams: usize,
    walls: &[Wall],
    resolution: f64,
) -> swarm_schemas::PointScan {
    use swarm_schemas::{Point2, PointScan, ScanPoint};
    let mut scan = PointScan {
        sensor_pose: *sensor,
        angle_min: angle_min as f32,
        angle_increment: angle_increment as f32,
        range_max: 30.0,
        beam_count: beams as u32,
        ..Default::default()
    };
    for i in 0..beams.min(swarm_schemas::MAX_BEAMS) {
        let a = sensor.theta + angle_min + i as f64 * angle_increment;
        let d = (a.cos(), a.sin());
        if let Some((t, _)) = cast((sensor.x, sensor.y), d, walls, None) {
            let r = if resolution > 0.0 { (t / resolution).round() * resolution } else { t };
            let _ = scan.points.push(ScanPoint {
                position: Point2::new((sensor.x + r * d.0) as f32, (sensor.y + r * d.1) as f32),
                range: r as f32,
                beam: i as u16,
                reserved: 0,
            });
        }
    }
    scan
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_hit_and_exclusion() {
        let mut walls = Vec::new();
        push_box(&mut walls, &Pose2::new(3.0, 0.0, 0.0), 1.0, 1.0, Owner::Vehicle(1));
        push_box(&mut walls, &Pose2::new(0.0, 0.0, 0.0), 10.0, 10.0, Owner::Static);
        let hit = cast((0.0, 0.0), (1.0, 0.0), &walls, None).unwrap();
        assert!((hit.0 - 2.5).abs() < 1e-12 && hit.1 == Owner::Vehicle(1));
        let hit = cast((0.0, 0.0), (1.0, 0.0), &walls, Some(Owner::Vehicle(1))).unwrap();
        assert!((hit.0 - 5.0).abs() < 1e-12 && hit.1 == Owner::Static);
        assert!(cast((0.0, 0.0), (0.0, 1.0), &walls[..4], None).is_none());
    }
}
