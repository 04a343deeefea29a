//! Object extraction and classification stage (seed §3.2–§3.3).
//!
//! From the point of view of a scanner a vehicle is a block: one visible side (a single line) or
//! two roughly perpendicular sides meeting in a convex corner (an L-shape). Every line or L whose
//! geometry fits the unloaded or the loaded outline within noise becomes a candidate, in both
//! front/back orientations; the classification is deliberately generous (seed §3.3, figure 10c):
//! incorrect candidates are expected and removed by verification, missed vehicles are not
//! recoverable. Everything else is "no vehicle".
//!
//! Tolerances account for the beam spacing: a side's measured length is short of its true length
//! by up to one beam spacing at each end, because the true corners lie between beams.
#![deny(missing_docs)]

use serde::{Deserialize, Serialize};
use swarm_schemas::{CandidateSet, CandidateShape, LineScan, LineSegment, Point2, PointScan, Pose2, VehicleCandidate};

/// A rectangular vehicle outline at scan height.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Outline {
    /// Along the heading (m).
    pub length: f64,
    /// Across the heading (m).
    pub width: f64,
}

/// Parameters of the classifier.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ClassifyConfig {
    /// Outline of an unloaded vehicle.
    pub unloaded: Outline,
    /// Outline of a loaded vehicle.
    pub loaded: Outline,
    /// Length tolerance on top of the beam spacing (m).
    pub length_tolerance: f64,
    /// Allowed deviation of an L-shape's angle from 90° (rad).
    pub corner_angle_tolerance: f64,
    /// Largest distance between the facing ends of the two lines of an L (m).
    pub corner_gap: f64,
    /// Shortest leg of an L (m).
    pub min_leg: f64,
    /// Range noise used for the pose uncertainty (m).
    pub range_sigma: f64,
    /// The ego vehicle's own outline (centred at the ego frame origin): candidates there are the
    /// ego seen by a peer and are dropped.
    pub ego_outline: Outline,
}

impl Default for ClassifyConfig {
    fn default() -> Self {
        Self {
            unloaded: Outline { length: 0.70, width: 0.50 },
            loaded: Outline { length: 0.80, width: 0.60 },
            length_tolerance: 0.04,
            corner_angle_tolerance: 15f64.to_radians(),
            corner_gap: 0.12,
            min_leg: 0.08,
            range_sigma: 0.0067,
            ego_outline: Outline { length: 0.80, width: 0.60 },
        }
    }
}

/// Counts from one classification.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ClassifyStats {
    /// Candidates written.
    pub candidates: usize,
    /// Candidates on the ego's own outline, dropped.
    pub ego_candidates: usize,
    /// Candidates that did not fit in [`CandidateSet::candidates`]; non-zero means incomplete output.
    pub overflow: usize,
}

/// The classifier. Stateless apart from its configuration.
pub struct Classifier {
    config: ClassifyConfig,
}

type V2 = (f64, f64);

fn v(p: Point2) -> V2 {
    (p.x as f64, p.y as f64)
}
fn sub(a: V2, b: V2) -> V2 {
    (a.0 - b.0, a.1 - b.1)
}
fn add(a: V2, b: V2) -> V2 {
    (a.0 + b.0, a.1 + b.1)
}
fn scale(a: V2, k: f64) -> V2 {
    (a.0 * k, a.1 * k)
}
fn dot(a: V2, b: V2) -> f64 {
    a.0 * b.0 + a.1 * b.1
}
fn cross(a: V2, b: V2) -> f64 {
    a.0 * b.1 - a.1 * b.0
}
fn norm(a: V2) -> f64 {
    dot(a, a).sqrt()
}
fn unit(a: V2) -> V2 {
    scale(a, 1.0 / norm(a).max(1e-12))
}

impl Classifier {
    /// A classifier with the given parameters.
    pub fn new(config: ClassifyConfig) -> Self {
        Self { config }
    }

    /// The parameters.
    pub fn config(&self) -> &ClassifyConfig {
        &self.config
    }

    /// Extracts objects from `lines` (with their `points`) and writes vehicle candidates to `out`.
    pub fn classify(&self, points: &PointScan, lines: &LineScan, out: &mut CandidateSet) -> ClassifyStats {
        let mut stats = ClassifyStats::default();
        out.header = lines.header;
        out.frame_vehicle_id = lines.frame_vehicle_id;
        out.candidates.clear();
        let sensor = (lines.sensor_pose.x, lines.sensor_pose.y);
        let all = lines.lines.as_slice();
        for (i, line) in all.iter().enumerate() {
            self.single_side(points, sensor, i, line, out, &mut stats);
            if let Some(next) = all.get(i + 1) {
                if next.segment == line.segment {
                    self.l_shape(sensor, i, line, next, out, &mut stats);
                }
            }
        }
        stats
    }

    fn outlines(&self) -> [(Outline, u8); 2] {
        [(self.config.unloaded, 0), (self.config.loaded, 1)]
    }

    fn single_side(&self, scan: &PointScan, sensor: V2, index: usize, line: &LineSegment, out: &mut CandidateSet, stats: &mut ClassifyStats) {
        let (a, b) = (v(line.start), v(line.end));
        let measured = norm(sub(b, a));
        let (gap_a, gap_b) = end_spacings(scan, line);
        let dir = unit(sub(b, a));
        let mut normal = (-dir.1, dir.0);
        let mid = scale(add(a, b), 0.5);
        if dot(sub(mid, sensor), normal) < 0.0 {
            normal = scale(normal, -1.0); // the body lies behind the side, away from the sensor
        }
        let n = line.point_count() as f64;
        let tol = self.config.length_tolerance;
        for (outline, loaded) in self.outlines() {
            for (side, depth, along_heading) in [(outline.length, outline.width, true), (outline.width, outline.length, false)] {
                if measured > side + tol || measured < side - (gap_a + gap_b) - tol {
                    continue;
                }
                // Share the missing length between the ends in proportion to their beam spacing.
                let missing = (side - measured).max(0.0);
                let share_a = if gap_a + gap_b > 0.0 { gap_a / (gap_a + gap_b) } else { 0.5 };
                let centre_on_side = add(mid, scale(dir, missing * (0.5 - share_a)));
                let centre = add(centre_on_side, scale(normal, depth / 2.0));
                let heading_dir = if along_heading { dir } else { normal };
                let theta = heading_dir.1.atan2(heading_dir.0);
                let sigma = self.config.range_sigma;
                let position_sigma = (sigma * sigma / n + ((gap_a + gap_b) / 4.0).powi(2)).sqrt();
                let heading_sigma = sigma * (12.0 / n).sqrt() / measured.max(0.05);
                for flip in [0.0, std::f64::consts::PI] {
                    let c = VehicleCandidate {
                        pose: Pose2::new(centre.0, centre.1, wrap(theta + flip)),
                        length: outline.length as f32,
                        width: outline.width as f32,
                        loaded,
                        shape: CandidateShape::SingleSide as u8,
                        reserved: 0,
                        source_vehicle: lines_source(out),
                        lines: [index as u16, u16::MAX],
                        position_sigma: position_sigma as f32,
                        heading_sigma: heading_sigma as f32,
                    };
                    self.push(c, out, stats);
                }
            }
        }
    }

    fn l_shape(&self, sensor: V2, index: usize, l1: &LineSegment, l2: &LineSegment, out: &mut CandidateSet, stats: &mut ClassifyStats) {
        let cfg = &self.config;
        let (d1, d2) = (unit(sub(v(l1.end), v(l1.start))), unit(sub(v(l2.end), v(l2.start))));
        let sin = cross(d1, d2);
        if sin.abs() < (std::f64::consts::FRAC_PI_2 - cfg.corner_angle_tolerance).sin() {
            return;
        }
        if norm(sub(v(l2.start), v(l1.end))) > cfg.corner_gap {
            return;
        }
        // Corner: intersection of the two fitted lines.
        let p1 = v(l1.start);
        let p2 = v(l2.start);
        let t = cross(sub(p2, p1), d2) / sin;
        let corner = add(p1, scale(d1, t));
        let leg1_vec = sub(v(l1.start), corner);
        let leg2_vec = sub(v(l2.end), corner);
        let (leg1, leg2) = (norm(leg1_vec), norm(leg2_vec));
        if leg1 < cfg.min_leg || leg2 < cfg.min_leg {
            return;
        }
        let (u1, u2) = (unit(leg1_vec), unit(leg2_vec));
        // Convex corner facing the sensor: both sides visible from outside.
        let to_sensor = sub(sensor, corner);
        if dot(to_sensor, u1) >= 0.0 || dot(to_sensor, u2) >= 0.0 {
            return;
        }
        // Orthogonalise: average the two directions, weighted by point count.
        let turn = cross(u1, u2).signum();
        let a1 = u1.1.atan2(u1.0);
        let a2 = u2.1.atan2(u2.0) - turn * std::f64::consts::FRAC_PI_2;
        let (n1, n2) = (l1.point_count() as f64, l2.point_count() as f64);
        let a = a1 + wrap(a2 - a1) * n2 / (n1 + n2);
        let e1 = (a.cos(), a.sin());
        let e2 = scale((-e1.1, e1.0), turn);
        let sigma = cfg.range_sigma;
        let n = n1 + n2;
        let position_sigma = sigma * (2.0 / n).sqrt() * 2.0;
        let heading_sigma = sigma * (12.0 / n).sqrt() / (leg1 + leg2).max(0.05);
        let tol = cfg.length_tolerance;
        for (outline, loaded) in self.outlines() {
            for leg1_is_length in [true, false] {
                let (s1, s2) = if leg1_is_length { (outline.length, outline.width) } else { (outline.width, outline.length) };
                if leg1 > s1 + tol || leg2 > s2 + tol {
                    continue;
                }
                let centre = add(corner, add(scale(e1, s1 / 2.0), scale(e2, s2 / 2.0)));
                let heading = if leg1_is_length { e1 } else { e2 };
                let theta = heading.1.atan2(heading.0);
                for flip in [0.0, std::f64::consts::PI] {
                    let c = VehicleCandidate {
                        pose: Pose2::new(centre.0, centre.1, wrap(theta + flip)),
                        length: outline.length as f32,
                        width: outline.width as f32,
                        loaded,
                        shape: CandidateShape::LShape as u8,
                        reserved: 0,
                        source_vehicle: lines_source(out),
                        lines: [index as u16, index as u16 + 1],
                        position_sigma: position_sigma as f32,
                        heading_sigma: heading_sigma as f32,
                    };
                    self.push(c, out, stats);
                }
            }
        }
    }

    fn push(&self, c: VehicleCandidate, out: &mut CandidateSet, stats: &mut ClassifyStats) {
        let ego = self.config.ego_outline;
        if c.pose.x.abs() <= ego.length / 2.0 && c.pose.y.abs() <= ego.width / 2.0 {
            stats.ego_candidates += 1;
            return;
        }
        match out.candidates.push(c) {
            Ok(()) => stats.candidates += 1,
            Err(_) => stats.overflow += 1,
        }
    }
}

fn lines_source(out: &CandidateSet) -> u32 {
    out.header.vehicle_id
}

/// Spacing between the two outermost points at each end of `line` (m): how far the true side
/// can extend beyond the measured end points.
fn end_spacings(scan: &PointScan, line: &LineSegment) -> (f64, f64) {
    let pts = scan.points.as_slice();
    let (a, b) = (line.first_point as usize, line.last_point as usize);
    if b <= a || b >= pts.len() {
        return (0.0, 0.0);
    }
    let d = |i: usize, j: usize| norm(sub(v(pts[i].position), v(pts[j].position)));
    (d(a, a + 1), d(b - 1, b))
}

/// Angle wrapped to (−π, π].
pub fn wrap(a: f64) -> f64 {
    let t = a.rem_euclid(std::f64::consts::TAU);
    if t > std::f64::consts::PI { t - std::f64::consts::TAU } else { t }
}

#[cfg(test)]
mod tests;
