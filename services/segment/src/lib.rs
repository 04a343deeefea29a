//! Segmentation and line extraction stage (seed §3.1).
//!
//! 1. **Segments** — adaptive breakpoint detector (Borges & Aldon 2004): consecutive points
//!    `p_{n−1}, p_n` are split when `‖p_n − p_{n−1}‖ > r_{n−1}·sin Δφ / sin(λ − Δφ) + 3σ_r`, and
//!    always where more than `bridge_missing_beams` (1) beams were skipped; across one skipped
//!    beam (a dropout) the threshold is that of a single beam step.
//! 2. **Lines** — Iterative End Point Fit per segment: while some point lies farther than
//!    `split_distance` from the total-least-squares fit of the range, split at the point farthest
//!    from the chord (the IEPF corner); an end point off the fit is dropped from the line. So every
//!    point of a line lies within `split_distance` of its fitted line.
//! 3. **Merge** — collinear neighbours within a segment are merged when the refit of their union
//!    still holds every point within `split_distance`.
//!
//! Works on reusable buffers: after construction, no allocation per scan.
#![deny(missing_docs)]

mod fit;

pub use fit::{fit_line, LineFit};

use serde::{Deserialize, Serialize};
use swarm_schemas::{LineScan, LineSegment, Point2, PointScan, ScanPoint, SegmentRange, MAX_LINES};

/// Parameters of segmentation and line extraction.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SegmentConfig {
    /// λ of the adaptive breakpoint detector (rad): the smallest incidence angle of a surface
    /// still treated as continuous.
    pub breakpoint_lambda: f64,
    /// Range noise σ_r used in the breakpoint threshold (m).
    pub range_sigma: f64,
    /// Segments with fewer points are dropped as noise.
    pub min_segment_points: usize,
    /// IEPF split distance and line tolerance (m).
    pub split_distance: f64,
    /// Lines need at least this many points.
    pub min_line_points: usize,
    /// Lines need at least this length (m).
    pub min_line_length: f64,
    /// Neighbouring lines closer in direction than this are merge candidates (rad).
    pub merge_angle: f64,
    /// A segment goes on across up to this many beams without a valid return when the points on
    /// either side lie as close as neighbouring beams' points may (the one-step breakpoint
    /// distance): a dropout on a surface, not an opening, which would leave them farther apart.
    /// Split there, a vehicle's side came out short by the piece beyond the dropout, and its
    /// corner on no line (a 0.7 m side seen from 1.5 m measured as a 0.6 m end). 0: never.
    pub bridge_missing_beams: u16,
}

impl Default for SegmentConfig {
    fn default() -> Self {
        // λ 10° (Borges & Aldon's range 5–10°); σ_r 1 cm covers the S300's 0.61 cm noise plus
        // its 1 cm quantisation; split 3 cm ≈ 4.5σ so noise alone does not split lines.
        Self {
            breakpoint_lambda: 10f64.to_radians(),
            range_sigma: 0.01,
            min_segment_points: 3,
            split_distance: 0.03,
            min_line_points: 4,
            min_line_length: 0.08,
            merge_angle: 5f64.to_radians(),
            bridge_missing_beams: 1,
        }
    }
}

/// Counts from one extraction.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SegmentStats {
    /// Segments found (including dropped ones).
    pub segments: usize,
    /// Segments dropped for having too few points.
    pub small_segments: usize,
    /// Lines dropped for too few points or too short.
    pub short_lines: usize,
    /// Lines that did not fit in [`LineScan::lines`] (capacity), or segments in
    /// [`LineScan::segments`]; non-zero means output was incomplete.
    pub overflow: usize,
}

/// Reusable line extractor.
pub struct LineExtractor {
    config: SegmentConfig,
    stack: Vec<(u16, u16)>,
}

impl LineExtractor {
    /// An extractor with the given parameters.
    pub fn new(config: SegmentConfig) -> Self {
        Self { config, stack: Vec::with_capacity(2 * MAX_LINES) }
    }

    /// The parameters.
    pub fn config(&self) -> &SegmentConfig {
        &self.config
    }

    /// Breakpoint threshold `D_max` after a point at range `r` when `beams` beam steps of
    /// `increment` separate the two points.
    pub fn breakpoint_distance(&self, r: f64, increment: f64) -> f64 {
        let dphi = increment.abs();
        let lambda = self.config.breakpoint_lambda;
        if dphi >= lambda {
            return f64::INFINITY;
        }
        r * dphi.sin() / (lambda - dphi).sin() + 3.0 * self.config.range_sigma
    }

    /// True when points `a` (earlier) and `b` belong to different segments.
    pub fn is_breakpoint(&self, a: &ScanPoint, b: &ScanPoint, increment: f64) -> bool {
        let skipped = b.beam.wrapping_sub(a.beam).wrapping_sub(1);
        if skipped > self.config.bridge_missing_beams {
            return true; // a gap without returns: never bridged beyond `bridge_missing_beams`
        }
        // Across skipped beams, as close as neighbours: the threshold of one beam step.
        let d = distance(a.position, b.position) as f64;
        d > self.breakpoint_distance(a.range as f64, increment)
    }

    /// Segments `scan` and extracts lines into `out` (overwritten).
    pub fn extract(&mut self, scan: &PointScan, out: &mut LineScan) -> SegmentStats {
        let mut stats = SegmentStats::default();
        out.header = scan.header;
        out.frame_vehicle_id = scan.frame_vehicle_id;
        out.frame_pose = scan.frame_pose;
        out.sensor_pose = scan.sensor_pose;
        out.segments.clear();
        out.lines.clear();
        let points = scan.points.as_slice();
        let increment = scan.angle_increment as f64;
        let mut start = 0usize;
        for i in 1..=points.len() {
            if i < points.len() && !self.is_breakpoint(&points[i - 1], &points[i], increment) {
                continue;
            }
            if i > start {
                stats.segments += 1;
                if i - start < self.config.min_segment_points {
                    stats.small_segments += 1;
                } else {
                    let range = SegmentRange { first_point: start as u16, last_point: (i - 1) as u16 };
                    let segment = out.segments.len() as u16;
                    if out.segments.push(range).is_err() {
                        stats.overflow += 1;
                    } else {
                        self.lines_of_segment(points, start, i - 1, segment, out, &mut stats);
                    }
                }
            }
            start = i;
        }
        stats
    }

    fn lines_of_segment(
        &mut self,
        points: &[ScanPoint],
        first: usize,
        last: usize,
        segment: u16,
        out: &mut LineScan,
        stats: &mut SegmentStats,
    ) {
        let first_line = out.lines.len();
        let tol = self.config.split_distance;
        self.stack.clear();
        self.stack.push((first as u16, last as u16));
        // Depth-first, left part first: leaves come out in scan order.
        while let Some((a, b)) = self.stack.pop() {
            let (a, b) = (a as usize, b as usize);
            // Split when the refitted line leaves a point beyond tolerance, at the point farthest
            // from the chord (the classic IEPF corner); judging by the fit rather than the chord
            // keeps noisy end points from fragmenting a straight side.
            let split = if b - a >= 2 {
                let fit = fit_line(&points[a..=b]);
                let (k_fit, d_fit) = farthest_from_fit(points, a, b, &fit);
                if d_fit <= tol {
                    None
                } else {
                    let (k_chord, d_chord) = farthest_from_chord(points, a, b);
                    Some(if d_chord > tol { k_chord } else { k_fit })
                }
            } else {
                None
            };
            match split {
                // An end point off the refitted line is dropped from it, so that every point of
                // a line is within tolerance.
                Some(k) if k == a => self.stack.push(((a + 1) as u16, b as u16)),
                Some(k) if k == b => self.stack.push((a as u16, (b - 1) as u16)),
                Some(k) => {
                    self.stack.push((k as u16, b as u16));
                    self.stack.push((a as u16, k as u16));
                }
                None => self.push_line(points, a, b, segment, out, stats),
            }
        }
        self.grow_into_leftovers(points, first, last, first_line, out);
        self.merge_collinear(points, first_line, out);
    }

    /// Extends each line of one segment (`first..=last`, lines from index `from`) over the
    /// neighbouring points no line kept — a piece too short to be a line of its own — while they
    /// lie within `split_distance` of it. IEPF splits at the point farthest from the chord; where
    /// a corner is seen at a grazing angle that is whichever point of the side the range noise
    /// put farthest, the piece beyond it is dropped as too short, and the side came out short
    /// by those points.
    fn grow_into_leftovers(&self, points: &[ScanPoint], first: usize, last: usize, from: usize, out: &mut LineScan) {
        let tol = self.config.split_distance;
        for i in from..out.lines.len() {
            let lines = out.lines.as_slice();
            let line = lines[i];
            let (mut a, mut b) = (line.first_point as usize, line.last_point as usize);
            let floor = if i > from { lines[i - 1].last_point as usize + 1 } else { first };
            let ceiling = lines.get(i + 1).map_or(last, |next| (next.first_point as usize).saturating_sub(1));
            let fit = fit_line(&points[a..=b]);
            while b < ceiling && fit.distance(points[b + 1].position) <= tol {
                b += 1;
            }
            while a > floor && fit.distance(points[a - 1].position) <= tol {
                a -= 1;
            }
            if (a, b) == (line.first_point as usize, line.last_point as usize) {
                continue;
            }
            let grown = fit_line(&points[a..=b]);
            if points[a..=b].iter().all(|p| grown.distance(p.position) <= tol) {
                out.lines.as_mut_slice()[i] = grown.segment(points[a].position, points[b].position, a, b, line.segment);
            }
        }
    }

    fn push_line(&self, points: &[ScanPoint], a: usize, b: usize, segment: u16, out: &mut LineScan, stats: &mut SegmentStats) {
        let fit = fit_line(&points[a..=b]);
        let line = fit.segment(points[a].position, points[b].position, a, b, segment);
        if b + 1 - a < self.config.min_line_points || (line.length() as f64) < self.config.min_line_length {
            stats.short_lines += 1;
            return;
        }
        if out.lines.push(line).is_err() {
            stats.overflow += 1;
        }
    }

    /// Merges consecutive lines of one segment (from index `from`) that are collinear.
    fn merge_collinear(&self, points: &[ScanPoint], from: usize, out: &mut LineScan) {
        let tol = self.config.split_distance;
        let mut i = from;
        while i + 1 < out.lines.len() {
            let (l1, l2) = (out.lines[i], out.lines[i + 1]);
            if direction_difference(&l1, &l2) < self.config.merge_angle {
                let (a, b) = (l1.first_point as usize, l2.last_point as usize);
                let fit = fit_line(&points[a..=b]);
                let (_, d) = farthest_from_fit(points, a, b, &fit);
                if d <= tol {
                    let merged = fit.segment(points[a].position, points[b].position, a, b, l1.segment);
                    let lines = out.lines.as_mut_slice();
                    lines[i] = merged;
                    lines.copy_within(i + 2.., i + 1);
                    let n = out.lines.len();
                    out.lines.truncate(n - 1);
                    continue; // try merging the result with its next neighbour
                }
            }
            i += 1;
        }
    }
}

fn distance(a: Point2, b: Point2) -> f32 {
    ((a.x - b.x).powi(2) + (a.y - b.y).powi(2)).sqrt()
}

fn farthest_from_chord(points: &[ScanPoint], a: usize, b: usize) -> (usize, f64) {
    let (pa, pb) = (points[a].position, points[b].position);
    let (dx, dy) = ((pb.x - pa.x) as f64, (pb.y - pa.y) as f64);
    let len = (dx * dx + dy * dy).sqrt().max(1e-9);
    let mut best = (a, 0.0);
    for (k, p) in points.iter().enumerate().take(b).skip(a + 1) {
        let d = ((p.position.x - pa.x) as f64 * dy - (p.position.y - pa.y) as f64 * dx).abs() / len;
        if d > best.1 {
            best = (k, d);
        }
    }
    best
}

fn farthest_from_fit(points: &[ScanPoint], a: usize, b: usize, fit: &LineFit) -> (usize, f64) {
    let mut best = (a, 0.0);
    for (k, p) in points.iter().enumerate().take(b + 1).skip(a) {
        let d = fit.distance(p.position);
        if d > best.1 {
            best = (k, d);
        }
    }
    best
}

fn direction_difference(l1: &LineSegment, l2: &LineSegment) -> f64 {
    let a1 = ((l1.end.y - l1.start.y) as f64).atan2((l1.end.x - l1.start.x) as f64);
    let a2 = ((l2.end.y - l2.start.y) as f64).atan2((l2.end.x - l2.start.x) as f64);
    let mut d = (a1 - a2).rem_euclid(std::f64::consts::PI);
    if d > std::f64::consts::FRAC_PI_2 {
        d = std::f64::consts::PI - d;
    }
    d
}

#[cfg(test)]
mod tests;
