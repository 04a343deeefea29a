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
use swarm_schemas::{
    wrap_angle, CandidateSet, CandidateShape, LineScan, LineSegment, Point2, PointScan, Pose2, VehicleCandidate,
};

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
    /// Shortest partial side (one free end, one cut) that yields candidates (m).
    pub min_partial_side: f64,

    /// Range noise used for the pose uncertainty (m).
    pub range_sigma: f64,
    /// Collinear lines separated by at most this many missing or stray beams (and any number of
    /// points on the side) form one side: a no-return beam or a stray reading splits segments,
    /// not objects.
    pub join_max_beams: u16,
    /// Largest offset of the end points of joined lines from the longer one's line (m).
    pub join_offset: f64,
    /// A point beyond a line's end within this distance of the line's extension continues the
    /// same surface (m): the end is not a vehicle's corner.
    pub continuation_distance: f64,
    /// The ego vehicle's own outline (centred at the ego frame origin): candidates there are the
    /// ego seen by a peer and are dropped.
    pub ego_outline: Outline,
    /// Sides longer than this are structures, not vehicles (m): reported in
    /// [`CandidateSet::structures`] for the verifier to reject candidates on them. The longest
    /// outline side (0.8 m) and 0.1 m for the real vehicles being a few centimetres larger and
    /// for range noise at the ends: chosen on the development halls (0.85 m refused vehicles'
    /// sides; 1.0 m let the 0.9–1.0 m faces of boxes pass for a vehicle's side and body).
    pub structure_length: f64,
    /// A long side is a structure only where it was seen densely: it is split wherever two of
    /// its consecutive points are more than this apart (m), and only the pieces longer than
    /// `structure_length` are kept. Seen at a grazing angle, the fronts of vehicles standing
    /// side by side (a dock, a parking row) line up into one long side, their gap hidden between
    /// two points. About the 0.25 m that vehicles keep between them; chosen on the development
    /// scenarios.
    pub structure_max_gap: f64,
    /// An L-shape whose far ends were both seen past and that is smaller than every outline (a
    /// box), or one of whose faces, seen squarely and clearly ending, is narrower than any
    /// vehicle's side (a thin box), is reported with its two faces among the structures: one
    /// face of it seen alone later cannot pass for a vehicle's side, the body in the box's shadow.
    pub remember_whole_objects: bool,
    /// How far the real vehicles' sides may differ from the configured outlines (m, one σ).
    /// Where an L-shape shows a leg whole, its length — the measured leg plus half the beam
    /// spacing beyond its free end — is weighed against the outline's with this prior, and the
    /// candidate takes the estimate as its extent. 0 trusts the outlines as exact.
    pub outline_size_sigma: f64,
    /// Weigh a side seen with two free ends by how well its length fits each outline's side
    /// ([`VehicleCandidate::size_fit_log`], used by the verifier's ranking): where a vehicle's
    /// 0.7 m side and another outline's 0.6 m end both explain one face, the length the beam
    /// spacing left unseen beyond its ends tells them apart.
    pub size_fit: bool,
    /// The length a fitted side misses beyond its two free ends, in mean beam spacings at its
    /// ends. Each true corner lies up to a spacing beyond its end point (half of one on
    /// average), but an end's outermost return also falls to the next face at a corner, off
    /// the line at a grazing end, and real vehicles are a few centimetres off their outlines:
    /// 1.5 with a spread (σ) of 2 spacings, chosen on the development scenarios and halls.
    pub size_fit_missing: f64,
    /// σ of that missing length, in mean beam spacings.
    pub size_fit_spread: f64,
    /// A side with a free end that turns into another line of its segment reaches to that
    /// line's farthest point along it (see `Classifier::corner_extension`).
    pub corner_extension: bool,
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
            min_partial_side: 0.2,
            range_sigma: 0.0067,
            continuation_distance: 0.06,
            join_max_beams: 2,
            join_offset: 0.03,
            ego_outline: Outline { length: 0.80, width: 0.60 },
            structure_length: 0.9,
            structure_max_gap: 0.3,
            remember_whole_objects: true,
            outline_size_sigma: 0.02,
            size_fit: true,
            size_fit_missing: 1.5,
            size_fit_spread: 2.0,
            corner_extension: true,
        }
    }
}

impl ClassifyConfig {
    /// Checks what the classifier relies on: positive, finite outlines and lengths, a
    /// non-negative size prior.
    pub fn validate(&self) -> Result<(), String> {
        let positive = [
            ("unloaded.length", self.unloaded.length),
            ("unloaded.width", self.unloaded.width),
            ("loaded.length", self.loaded.length),
            ("loaded.width", self.loaded.width),
            ("length_tolerance", self.length_tolerance),
            ("corner_angle_tolerance", self.corner_angle_tolerance),
            ("corner_gap", self.corner_gap),
            ("min_leg", self.min_leg),
            ("min_partial_side", self.min_partial_side),
            ("range_sigma", self.range_sigma),
            ("continuation_distance", self.continuation_distance),
            ("join_offset", self.join_offset),
            ("structure_length", self.structure_length),
            ("structure_max_gap", self.structure_max_gap),
            ("size_fit_spread", self.size_fit_spread),
        ];
        for (key, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(format!("{key} = {value}: must be a positive number"));
            }
        }
        if !(self.size_fit_missing.is_finite() && self.size_fit_missing >= 0.0) {
            return Err(format!("size_fit_missing = {}: must be 0 or more", self.size_fit_missing));
        }
        if !(self.outline_size_sigma.is_finite() && self.outline_size_sigma >= 0.0) {
            return Err(format!("outline_size_sigma = {}: must be 0 or more", self.outline_size_sigma));
        }
        Ok(())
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
    /// Structures that did not fit in [`CandidateSet::structures`] (the shortest are left out).
    pub structures_left_out: usize,
    /// The lines did not fit their points (see [`check_indices`]): nothing was classified.
    pub invalid_input: bool,
}

/// Why a [`LineScan`] cannot be read against its [`PointScan`]: both come from another process,
/// so every index in them is checked before use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum IndexError {
    /// A segment's point range is empty, reversed or past the points.
    #[error("segment {0} indexes points outside the scan")]
    Segment(usize),
    /// A line's point range is empty, reversed or past the points.
    #[error("line {0} indexes points outside the scan")]
    LinePoints(usize),
    /// A line names a segment that does not exist, or lies outside it.
    #[error("line {0} names a segment it does not lie in")]
    LineSegment(usize),
}

/// Checks that every index of `lines` lies within `points` (and each line within its segment).
pub fn check_indices(points: &PointScan, lines: &LineScan) -> Result<(), IndexError> {
    let n = points.points.len();
    let within = |a: u16, b: u16| a <= b && (b as usize) < n;
    for (i, seg) in lines.segments.iter().enumerate() {
        if !within(seg.first_point, seg.last_point) {
            return Err(IndexError::Segment(i));
        }
    }
    for (i, line) in lines.lines.iter().enumerate() {
        if !within(line.first_point, line.last_point) {
            return Err(IndexError::LinePoints(i));
        }
        match lines.segments.get(line.segment as usize) {
            Some(seg) if seg.first_point <= line.first_point && line.last_point <= seg.last_point => {}
            _ => return Err(IndexError::LineSegment(i)),
        }
    }
    Ok(())
}

/// The classifier: configuration and a reusable buffer of object sides.
pub struct Classifier {
    config: ClassifyConfig,
    sides: Vec<Side>,
}

/// One straight side of an object: one line, or collinear lines across small gaps.
#[derive(Debug, Clone, Copy)]
struct Side {
    start: V2,
    end: V2,
    first_line: usize,
    last_line: usize,
    /// Indices of its outermost points: the ends of its lines, or past them where the side
    /// goes on beyond a stray return (see [`Classifier::extend_past_strays`]).
    first_point: usize,
    last_point: usize,
    points: usize,
}

type V2 = (f64, f64);

/// The stretches of `side` seen densely, as (from, to) distances along it from its start:
/// split wherever two consecutive points on its line (within `HOLE_LINE_OFFSET`; an occluder in
/// front is not part of it) are more than `max_gap` apart — something may stand unseen there.
/// Calls `piece` for each, in order.
fn dense_pieces(points: &PointScan, side: &Side, max_gap: f64, mut piece: impl FnMut(f64, f64)) {
    let dir = unit(sub(side.end, side.start));
    let on_line = |p: &swarm_schemas::ScanPoint| {
        let d = sub(v(p.position), side.start);
        (cross(dir, d).abs() <= HOLE_LINE_OFFSET).then(|| dot(d, dir))
    };
    let pts = points.points.as_slice();
    let range = side.first_point.min(pts.len())..(side.last_point + 1).min(pts.len());
    let mut along = pts[range].iter().filter_map(on_line);
    let Some(first) = along.next() else { return };
    let (mut from, mut last) = (first, first);
    for a in along {
        if (a - last).abs() > max_gap {
            piece(from.min(last), from.max(last));
            from = a;
        }
        last = a;
    }
    piece(from.min(last), from.max(last));
}

/// Points within this of a side's line count in [`dense_pieces`] (m).
const HOLE_LINE_OFFSET: f64 = 0.1;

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
        Self { config, sides: Vec::with_capacity(swarm_schemas::MAX_LINES) }
    }

    /// The parameters.
    pub fn config(&self) -> &ClassifyConfig {
        &self.config
    }

    /// Extracts objects from `lines` (with their `points`) and writes vehicle candidates to `out`.
    pub fn classify(&mut self, points: &PointScan, lines: &LineScan, out: &mut CandidateSet) -> ClassifyStats {
        let mut stats = ClassifyStats::default();
        out.header = lines.header;
        out.frame_vehicle_id = lines.frame_vehicle_id;
        out.frame_pose = lines.frame_pose;
        out.candidates.clear();
        out.structures.clear();
        if check_indices(points, lines).is_err() {
            stats.invalid_input = true;
            return stats;
        }
        let sensor = (lines.sensor_pose.x, lines.sensor_pose.y);
        self.join_sides(points, lines);
        self.structures(points, lines, out, &mut stats);
        for i in 0..self.sides.len() {
            let side = self.sides[i];
            self.single_side(points, lines, sensor, i, out, &mut stats);
            if let Some(next) = self.sides.get(i + 1) {
                let (a, b) = (&lines.lines[side.last_line], &lines.lines[next.first_line]);
                if a.segment == b.segment || self.strays_between(points, &side, next) {
                    self.l_shape(points, lines, sensor, &side, next, out, &mut stats);
                }
            }
        }
        stats
    }

    /// Groups consecutive collinear lines separated by a few missing or stray beams into sides.
    fn join_sides(&mut self, scan: &PointScan, lines: &LineScan) {
        self.sides.clear();
        let cfg = self.config;
        let pts = scan.points.as_slice();
        for (i, line) in lines.lines.iter().enumerate() {
            let (a, b) = (v(line.start), v(line.end));
            if let Some(side) = self.sides.last_mut() {
                let prev = &lines.lines[side.last_line];
                // The longer of the two defines the line; the shorter one's direction is too
                // noisy to compare, so its end points must lie on the longer one's line.
                let side_len = norm(sub(side.end, side.start));
                let (ref_a, ref_b) = if side_len >= norm(sub(b, a)) { (side.start, side.end) } else { (a, b) };
                let dir = unit(sub(ref_b, ref_a));
                let offset = |p: V2| cross(dir, sub(p, ref_a)).abs();
                // Beams between the two lines that are not on the side: missing or stray.
                let (last, next) = (prev.last_point as usize, line.first_point as usize);
                let between = next.saturating_sub(last + 1);
                let missing = (pts[next].beam.saturating_sub(pts[last].beam) as usize).saturating_sub(1 + between);
                // Lines of one segment share their split point, so `next` can be ≤ `last`.
                let stray =
                    pts.get(last + 1..next).unwrap_or(&[]).iter().filter(|p| offset(v(p.position)) >= cfg.join_offset).count();
                let joins = missing + stray >= 1
                    && missing + stray <= cfg.join_max_beams as usize
                    && norm(sub(a, side.end)) < 0.3
                    && line.segment != prev.segment
                    && dot(unit(sub(b, a)), unit(sub(side.end, side.start))) > 0.0
                    && [side.start, side.end, a, b].iter().all(|p| offset(*p) < cfg.join_offset);
                if joins {
                    // Length-weighted direction and position; end points projected onto it.
                    let (n1, n2) = (side.points as f64, line.point_count() as f64);
                    let whole = add(sub(side.end, side.start), sub(b, a));
                    let d = unit(whole);
                    let anchor =
                        scale(add(scale(add(side.start, side.end), 0.5 * n1), scale(add(a, b), 0.5 * n2)), 1.0 / (n1 + n2));
                    let project = |p: V2| add(anchor, scale(d, dot(sub(p, anchor), d)));
                    side.start = project(side.start);
                    side.end = project(b);
                    side.last_line = i;
                    side.last_point = line.last_point as usize;
                    side.points += line.point_count();
                    continue;
                }
            }
            self.sides.push(Side {
                start: a,
                end: b,
                first_line: i,
                last_line: i,
                first_point: line.first_point as usize,
                last_point: line.last_point as usize,
                points: line.point_count(),
            });
        }
        for k in 0..self.sides.len() {
            let before = k.checked_sub(1).map_or(0, |i| self.sides[i].last_point + 1);
            let after = self.sides.get(k + 1).map_or(pts.len(), |s| s.first_point);
            Self::extend_past_strays(&cfg, pts, &mut self.sides[k], before, after);
        }
    }

    /// Whether sides `a` and `b` are separated by 1 to `join_max_beams` stray returns and no
    /// missing beam: a stray at a corner breaks the segment but not the object, as along a side.
    fn strays_between(&self, scan: &PointScan, a: &Side, b: &Side) -> bool {
        let pts = scan.points.as_slice();
        let between = b.first_point.saturating_sub(a.last_point + 1);
        let beams = pts[b.first_point].beam.saturating_sub(pts[a.last_point].beam) as usize;
        (1..=self.config.join_max_beams as usize).contains(&between) && beams == between + 1
    }

    /// A side whose end is followed by up to `join_max_beams` stray returns (off its line) or
    /// beams without return, and then by points on its line's extension, goes on through them:
    /// the beam model's stray readings and dropouts (dust, dark spots) cut a face as they cut it
    /// between two lines, but the piece beyond
    /// may be too short to make a line of its own. Points from `before` to `after` (exclusive)
    /// are free to take; two on the line at least, so that one noisy point extends nothing.
    fn extend_past_strays(cfg: &ClassifyConfig, pts: &[swarm_schemas::ScanPoint], side: &mut Side, before: usize, after: usize) {
        let dir = unit(sub(side.end, side.start));
        if !(dir.0.is_finite() && dir.1.is_finite()) {
            return;
        }
        let anchor = side.start;
        let offset = |p: V2| cross(dir, sub(p, anchor)).abs();
        let along = |p: V2| dot(sub(p, anchor), dir);
        // Walks from `from` in steps of `step`; returns the last point on the line, if any.
        let walk = |from: usize, step: isize, limit_along: f64, forward: bool| -> Option<(usize, usize)> {
            let in_range = |i: isize| i >= before as isize && i < after as isize;
            let (mut i, mut strays, mut on_line, mut last) = (from as isize + step, 0usize, 0usize, None);
            let mut beam = pts[from].beam as i64;
            while in_range(i) {
                let p = &pts[i as usize];
                // Beams without return count like stray ones: a dark spot splits the segment,
                // not the face, if the face goes on beyond it.
                let missing = ((p.beam as i64 - beam).unsigned_abs() as usize).saturating_sub(1);
                beam = p.beam as i64;
                if missing > 0 {
                    if on_line > 0 {
                        break;
                    }
                    strays += missing;
                    if strays > cfg.join_max_beams as usize {
                        return None;
                    }
                }
                let q = v(p.position);
                let on = offset(q) < cfg.join_offset && (along(q) > limit_along) == forward;
                if on {
                    if strays == 0 && on_line == 0 {
                        return None; // no stray: the line's own end stands
                    }
                    on_line += 1;
                    last = Some(i as usize);
                } else if on_line == 0 {
                    strays += 1;
                    if strays > cfg.join_max_beams as usize {
                        return None;
                    }
                } else {
                    break;
                }
                i += step;
            }
            last.filter(|_| on_line >= 2).map(|l| (l, on_line))
        };
        let project = |p: V2| add(anchor, scale(dir, along(p)));
        let (start_along, end_along) = (along(side.start), along(side.end));
        if let Some((last, n)) = walk(side.last_point, 1, end_along, true) {
            side.last_point = last;
            side.end = project(v(pts[last].position));
            side.points += n;
        }
        if let Some((first, n)) = walk(side.first_point, -1, start_along, false) {
            side.first_point = first;
            side.start = project(v(pts[first].position));
            side.points += n;
        }
    }

    /// The stretches of sides seen densely (see [`dense_pieces`]) longer than `structure_length`
    /// into `out.structures` — and the sides meeting one of those in a corner of the same
    /// segment (a pallet's 0.8 m face beside its 1.2 m one is a face of something too large for
    /// a vehicle, though no longer than a vehicle's side) — the longest kept when more are seen
    /// than fit.
    fn structures(&self, points: &PointScan, lines: &LineScan, out: &mut CandidateSet, stats: &mut ClassifyStats) {
        let (min_length, max_gap) = (self.config.structure_length, self.config.structure_max_gap);
        let long = |side: &Side| norm(sub(side.end, side.start)) > min_length;
        // Long and seen densely from end to end.
        let whole = |side: &Side| {
            let mut pieces = 0;
            dense_pieces(points, side, max_gap, |_, _| pieces += 1);
            long(side) && pieces == 1
        };
        // Consecutive sides `a` → `b` meeting in a corner of one segment.
        let corner = |a: &Side, b: &Side| {
            lines.lines[a.last_line].segment == lines.lines[b.first_line].segment
                && norm(sub(b.start, a.end)) <= self.config.corner_gap
        };
        for (k, side) in self.sides.iter().enumerate() {
            let before = k.checked_sub(1).map(|i| &self.sides[i]);
            let after = self.sides.get(k + 1);
            let beside_long =
                before.is_some_and(|b| whole(b) && corner(b, side)) || after.is_some_and(|a| whole(a) && corner(side, a));
            if !long(side) && !beside_long {
                continue;
            }
            let (first, last) = (&lines.lines[side.first_line], &lines.lines[side.last_line]);
            let rms = lines.lines.as_slice()[side.first_line..=side.last_line].iter().map(|l| l.rms).fold(0.0, f32::max);
            let segment = |a: V2, b: V2| LineSegment {
                start: Point2 { x: a.0 as f32, y: a.1 as f32 },
                end: Point2 { x: b.0 as f32, y: b.1 as f32 },
                first_point: first.first_point,
                last_point: last.last_point,
                segment: first.segment,
                reserved: 0,
                rms,
            };
            let mut push = |line: LineSegment| push_structure(out, stats, line);
            if !long(side) || whole(side) {
                push(segment(side.start, side.end));
                continue;
            }
            // A long side with holes: its dense stretches that are long themselves.
            let dir = unit(sub(side.end, side.start));
            dense_pieces(points, side, max_gap, |from, to| {
                if to - from > min_length {
                    push(segment(add(side.start, scale(dir, from)), add(side.start, scale(dir, to))));
                }
            });
        }
    }

    /// A side's length from the outline's `nominal` one and a leg `measured` whole from the
    /// corner to its last point, whose free end lies up to `spacing` beyond (uniform, so half of
    /// it on average): the inverse-variance mean, within `length_tolerance` of the outline.
    fn measured_extent(&self, nominal: f64, measured: f64, spacing: f64) -> f64 {
        let cfg = &self.config;
        if cfg.outline_size_sigma <= 0.0 {
            return nominal;
        }
        let observed = measured + spacing / 2.0;
        let observed_var = spacing * spacing / 12.0 + 2.0 * cfg.range_sigma * cfg.range_sigma;
        let prior_var = cfg.outline_size_sigma * cfg.outline_size_sigma;
        let fused = (nominal * observed_var + observed * prior_var) / (observed_var + prior_var);
        fused.clamp(nominal - cfg.length_tolerance, nominal + cfg.length_tolerance)
    }

    /// [`VehicleCandidate::size_fit_log`] of a side of `nominal` length seen `measured` long
    /// between two free ends whose beam spacings are `gap_a` and `gap_b` (mean `g`): the length
    /// missing beyond the end points is about `size_fit_missing · g`, give or take
    /// `size_fit_spread · g`, the range noise and the outline's own uncertainty (a Gaussian
    /// log-likelihood against its peak). 0 with `size_fit` off.
    fn size_fit_log(&self, nominal: f64, measured: f64, gap_a: f64, gap_b: f64) -> f64 {
        let cfg = &self.config;
        if !cfg.size_fit {
            return 0.0;
        }
        let g = (gap_a + gap_b) / 2.0;
        let expected = cfg.size_fit_missing * g;
        let var = (cfg.size_fit_spread * g).powi(2)
            + 2.0 * cfg.range_sigma * cfg.range_sigma
            + cfg.outline_size_sigma * cfg.outline_size_sigma;
        -0.5 * (nominal - measured - expected).powi(2) / var.max(1e-6)
    }

    fn outlines(&self) -> [(Outline, u8); 2] {
        [(self.config.unloaded, 0), (self.config.loaded, 1)]
    }

    fn single_side(
        &self,
        scan: &PointScan,
        lines: &LineScan,
        sensor: V2,
        index: usize,
        out: &mut CandidateSet,
        stats: &mut ClassifyStats,
    ) {
        let side = &self.sides[index];
        let (first, last) = (&lines.lines[side.first_line], &lines.lines[side.last_line]);
        // A full side ends in two free corners. A side cut by an occluder (or the field of view)
        // at one end is partial: the vehicle is anchored at its free end, as generous
        // classification asks (seed §3.3). A side continuing past a breakpoint is a wall.
        let (start_kind, end_kind) =
            (self.end_kind(scan, lines, first, End::First, side), self.end_kind(scan, lines, last, End::Last, side));
        let cut = |k: EndKind| match k {
            EndKind::FieldOfView => Some(CandidateShape::PartialSide),
            EndKind::Occluded => Some(CandidateShape::OccludedSide),
            _ => None,
        };
        // A free end that turns into another face of the same segment is an L's corner; where
        // that face ends free, it is the body's depth seen whole, and hypotheses of another
        // depth would put the body where the face ended (a box's, a pallet end's).
        let depth_seen = [self.corner_leg(scan, lines, index, End::First), self.corner_leg(scan, lines, index, End::Last)];
        let (anchored_at, shape) = match (start_kind, end_kind) {
            (EndKind::Free, EndKind::Free) => (None, CandidateShape::SingleSide),
            (EndKind::Free, k) if cut(k).is_some() => (Some(End::First), cut(k).expect("checked")),
            (k, EndKind::Free) if cut(k).is_some() => (Some(End::Last), cut(k).expect("checked")),
            _ => return,
        };
        let dir = unit(sub(side.end, side.start));
        let (a, b) = if self.config.corner_extension {
            let (ext_a, ext_b) =
                (self.corner_extension(scan, lines, side, End::First), self.corner_extension(scan, lines, side, End::Last));
            (sub(side.start, scale(dir, ext_a)), add(side.end, scale(dir, ext_b)))
        } else {
            (side.start, side.end)
        };
        let measured = norm(sub(b, a));
        let (gap_a, gap_b) = end_spacings(scan, side.first_point, side.last_point);
        let mut normal = (-dir.1, dir.0);
        let mid = scale(add(a, b), 0.5);
        if dot(sub(mid, sensor), normal) < 0.0 {
            normal = scale(normal, -1.0); // the body lies behind the side, away from the sensor
        }
        let n = side.points as f64;
        let tol = self.config.length_tolerance;
        for (outline, loaded) in self.outlines() {
            for (side_length, depth, along_heading) in
                [(outline.length, outline.width, true), (outline.width, outline.length, false)]
            {
                if depth_seen.iter().flatten().any(|&(leg, spacing)| leg < depth - spacing - tol || leg > depth + tol) {
                    continue;
                }
                let mut size_fit_log = 0.0;
                let centre_on_side = match anchored_at {
                    None => {
                        if measured > side_length + tol || measured < side_length - (gap_a + gap_b) - tol {
                            continue;
                        }
                        size_fit_log = self.size_fit_log(side_length, measured, gap_a, gap_b);
                        // Share the missing length between the ends in proportion to their spacing.
                        let missing = (side_length - measured).max(0.0);
                        let share_a = if gap_a + gap_b > 0.0 { gap_a / (gap_a + gap_b) } else { 0.5 };
                        add(mid, scale(dir, missing * (0.5 - share_a)))
                    }
                    Some(anchor) => {
                        if measured > side_length + tol || measured < self.config.min_partial_side {
                            continue;
                        }
                        // The true corner lies about half a beam spacing beyond the free end.
                        let (corner, towards, gap) = match anchor {
                            End::First => (a, dir, gap_a),
                            End::Last => (b, scale(dir, -1.0), gap_b),
                        };
                        add(corner, scale(towards, side_length / 2.0 - gap / 2.0))
                    }
                };
                let centre = add(centre_on_side, scale(normal, depth / 2.0));
                let heading_dir = if along_heading { dir } else { normal };
                let theta = heading_dir.1.atan2(heading_dir.0);
                let sigma = self.config.range_sigma;
                let position_sigma = (sigma * sigma / n + ((gap_a + gap_b) / 4.0).powi(2)).sqrt();
                let heading_sigma = sigma * (12.0 / n).sqrt() / measured.max(0.05);
                let template = VehicleCandidate {
                    length: outline.length as f32,
                    width: outline.width as f32,
                    loaded,
                    shape: shape as u8,
                    source_vehicle: out.header.vehicle_id,
                    lines: [side.first_line as u16, u16::MAX],
                    position_sigma: position_sigma as f32,
                    heading_sigma: heading_sigma as f32,
                    size_fit_log: size_fit_log as f32,
                    ..Default::default()
                };
                self.push_both_orientations(template, centre, theta, out, stats);
            }
        }
    }

    /// How far past its `end` side `side` reaches where it turns there into another line of the
    /// same segment (at more than 45°, starting within `corner_gap`): to the farthest point of
    /// that line still on the side's line (within `join_offset`), at most `corner_gap` on. A
    /// corner seen at a grazing angle gives the next face a few points — too few for a right
    /// angle within tolerance (no L-shape) — and the fit of those takes the side's points at
    /// the corner, so the side alone ends short of its corner by more than the beam spacing
    /// (a 0.7 m side seen as 0.62 m).
    fn corner_extension(&self, scan: &PointScan, lines: &LineScan, side: &Side, end: End) -> f64 {
        let lines = lines.lines.as_slice();
        let (own, adjacent) = match end {
            End::First => (side.first_line, side.first_line.checked_sub(1)),
            End::Last => (side.last_line, Some(side.last_line + 1)),
        };
        let Some(next) = adjacent.and_then(|k| lines.get(k)) else { return 0.0 };
        if next.segment != lines[own].segment {
            return 0.0;
        }
        let (corner, out) = match end {
            End::First => (side.start, unit(sub(side.start, side.end))),
            End::Last => (side.end, unit(sub(side.end, side.start))),
        };
        let (p, q) = (v(next.start), v(next.end));
        let turns = dot(unit(sub(q, p)), out).abs() < std::f64::consts::FRAC_1_SQRT_2;
        if !turns || norm(sub(p, corner)).min(norm(sub(q, corner))) > self.config.corner_gap {
            return 0.0;
        }
        let pts = scan.points.as_slice();
        let range = next.first_point as usize..=(next.last_point as usize).min(pts.len().saturating_sub(1));
        let on_line =
            pts[range].iter().map(|p| sub(v(p.position), corner)).filter(|d| cross(out, *d).abs() <= self.config.join_offset);
        on_line.map(|d| dot(d, out)).fold(0.0, f64::max).min(self.config.corner_gap)
    }

    /// The other leg where side `index` turns at `end` into a face of the same segment (a line
    /// of at least `min_leg` at a right angle within tolerance) that ends free: its length and
    /// the beam spacing at its far end. `None` where no such leg bounds the body's depth.
    fn corner_leg(&self, scan: &PointScan, lines: &LineScan, index: usize, end: End) -> Option<(f64, f64)> {
        let side = &self.sides[index];
        let (own, adjacent) = match end {
            End::First => (side.first_line, index.checked_sub(1).and_then(|i| self.sides.get(i))),
            End::Last => (side.last_line, self.sides.get(index + 1)),
        };
        let adjacent = adjacent?;
        let (near, far, far_end) = match end {
            End::First => (adjacent.last_line, adjacent.first_line, End::First),
            End::Last => (adjacent.first_line, adjacent.last_line, End::Last),
        };
        if near.abs_diff(own) != 1 || lines.lines[near].segment != lines.lines[own].segment {
            return None;
        }
        let (d1, d2) = (unit(sub(side.end, side.start)), unit(sub(adjacent.end, adjacent.start)));
        let leg = norm(sub(adjacent.end, adjacent.start));
        let right_angle = cross(d1, d2).abs() >= (std::f64::consts::FRAC_PI_2 - self.config.corner_angle_tolerance).sin();
        if leg < self.config.min_leg || !right_angle {
            return None;
        }
        if self.end_kind(scan, lines, &lines.lines[far], far_end, adjacent) != EndKind::Free
            || !self.seen_past(scan, adjacent, far_end)
        {
            return None;
        }
        let (first_gap, last_gap) = end_spacings(scan, adjacent.first_point, adjacent.last_point);
        Some((leg, if far_end == End::First { first_gap } else { last_gap }))
    }

    /// Whether the beams just past `end` of `side` saw past it: the next beam returned (no
    /// dropout: neither missing nor a max-range reading, which is the scanner's "no echo"), and
    /// the one after does not fall back onto the side's line — one stray reading before the true
    /// corner does not end a face.
    fn seen_past(&self, scan: &PointScan, side: &Side, end: End) -> bool {
        let pts = scan.points.as_slice();
        let (index, step, end_point, inner) = match end {
            End::First => (side.first_point as isize, -1, side.start, side.end),
            End::Last => (side.last_point as isize, 1, side.end, side.start),
        };
        let at = |i: isize| usize::try_from(i).ok().and_then(|i| pts.get(i));
        let consecutive = |a: &swarm_schemas::ScanPoint, b: &swarm_schemas::ScanPoint| a.beam.abs_diff(b.beam) == 1;
        let echo = |q: &swarm_schemas::ScanPoint| q.range < scan.range_max - MAX_RANGE_TOLERANCE;
        let Some(next) = at(index + step).filter(|q| consecutive(q, &pts[index as usize]) && echo(q)) else {
            return false;
        };
        let Some(after) = at(index + 2 * step).filter(|q| consecutive(q, next)) else {
            return true;
        };
        let dir = unit(sub(end_point, inner));
        let off = sub(v(after.position), end_point);
        !(dot(off, dir) > 0.0 && cross(dir, off).abs() < self.config.join_offset)
    }

    /// Whether the `CLEARLY_PAST_BEAMS` beams after `side`'s `end` all return from at least
    /// `CLEARLY_PAST_DEPTH` farther than the end point: the side surely ends there (one beam past
    /// may be a stray reading).
    fn clearly_past(&self, scan: &PointScan, side: &Side, end: End) -> bool {
        let pts = scan.points.as_slice();
        let (index, step) = match end {
            End::First => (side.first_point as isize, -1),
            End::Last => (side.last_point as isize, 1),
        };
        let Some(last) = usize::try_from(index).ok().and_then(|i| pts.get(i)) else {
            return false;
        };
        (1..=CLEARLY_PAST_BEAMS as isize).all(|k| {
            usize::try_from(index + k * step).ok().and_then(|i| pts.get(i)).is_some_and(|q| {
                q.beam.abs_diff(last.beam) == k as u16
                    && q.range < scan.range_max - MAX_RANGE_TOLERANCE
                    && q.range > last.range + CLEARLY_PAST_DEPTH as f32
            })
        })
    }

    fn l_shape(
        &self,
        scan: &PointScan,
        lines: &LineScan,
        sensor: V2,
        s1: &Side,
        s2: &Side,
        out: &mut CandidateSet,
        stats: &mut ClassifyStats,
    ) {
        let cfg = &self.config;
        let (d1, d2) = (unit(sub(s1.end, s1.start)), unit(sub(s2.end, s2.start)));
        let sin = cross(d1, d2);
        if sin.abs() < (std::f64::consts::FRAC_PI_2 - cfg.corner_angle_tolerance).sin() {
            return;
        }
        if norm(sub(s2.start, s1.end)) > cfg.corner_gap {
            return;
        }
        // The far ends may be occluded or outside the field of view (the legs are then
        // partial) but must not continue.
        let (l1, l2) = (&lines.lines[s1.first_line], &lines.lines[s2.last_line]);
        let (end1, end2) = (self.end_kind(scan, lines, l1, End::First, s1), self.end_kind(scan, lines, l2, End::Last, s2));
        if end1 == EndKind::Continues || end2 == EndKind::Continues {
            return;
        }
        // At least one leg must be seen whole (free far end, full side length): two partial legs
        // fit any corner, a rack's or a station's as well as a vehicle's.
        let (free1, free2) = (end1 == EndKind::Free, end2 == EndKind::Free);
        if !free1 && !free2 {
            return;
        }
        let seen_past1 = free1 && self.seen_past(scan, s1, End::First);
        let seen_past2 = free2 && self.seen_past(scan, s2, End::Last);
        let spacing1 = end_spacings(scan, s1.first_point, s1.last_point).0;
        let spacing2 = end_spacings(scan, s2.first_point, s2.last_point).1;
        // Corner: intersection of the two fitted lines.
        let p1 = s1.start;
        let p2 = s2.start;
        let t = cross(sub(p2, p1), d2) / sin;
        let corner = add(p1, scale(d1, t));
        let leg1_vec = sub(s1.start, corner);
        let leg2_vec = sub(s2.end, corner);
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
        let (n1, n2) = (s1.points as f64, s2.points as f64);
        let a = a1 + wrap_angle(a2 - a1) * n2 / (n1 + n2);
        let e1 = (a.cos(), a.sin());
        let e2 = scale((-e1.1, e1.0), turn);
        let sigma = cfg.range_sigma;
        let n = n1 + n2;
        let position_sigma = sigma * (2.0 / n).sqrt() * 2.0;
        let heading_sigma = sigma * (12.0 / n).sqrt() / (leg1 + leg2).max(0.05);
        let tol = cfg.length_tolerance;
        let before = out.candidates.len();
        for (outline, loaded) in self.outlines() {
            for leg1_is_length in [true, false] {
                let (dim1, dim2) = if leg1_is_length { (outline.length, outline.width) } else { (outline.width, outline.length) };
                if leg1 > dim1 + tol || leg2 > dim2 + tol {
                    continue;
                }
                let whole1 = free1 && leg1 >= dim1 - spacing1 - tol;
                let whole2 = free2 && leg2 >= dim2 - spacing2 - tol;
                // A far end the next beam saw past is the object's end: a leg that stops short of
                // the side there belongs to something smaller (a box, a pallet's end), not to
                // this outline. (Next to a beam without return the end is unknown.)
                let (possible1, possible2) = (whole1 || !seen_past1, whole2 || !seen_past2);
                if !(whole1 || whole2) || !possible1 || !possible2 {
                    continue;
                }
                let extent1 = if whole1 { self.measured_extent(dim1, leg1, spacing1) } else { dim1 };
                let extent2 = if whole2 { self.measured_extent(dim2, leg2, spacing2) } else { dim2 };
                let centre = add(corner, add(scale(e1, extent1 / 2.0), scale(e2, extent2 / 2.0)));
                let heading = if leg1_is_length { e1 } else { e2 };
                let theta = heading.1.atan2(heading.0);
                let (length, width) = if leg1_is_length { (extent1, extent2) } else { (extent2, extent1) };
                let template = VehicleCandidate {
                    length: length as f32,
                    width: width as f32,
                    loaded,
                    shape: CandidateShape::LShape as u8,
                    source_vehicle: out.header.vehicle_id,
                    lines: [s1.first_line as u16, s2.first_line as u16],
                    position_sigma: position_sigma as f32,
                    heading_sigma: heading_sigma as f32,
                    ..Default::default()
                };
                self.push_both_orientations(template, centre, theta, out, stats);
            }
        }
        // Both far ends seen past, smaller than every outline and fitting none: the object is
        // seen whole, and it is no vehicle (a box). Its faces join the structures, so that one face of it seen
        // alone later (as a vehicle's side, the body in its shadow) is known for what it is.
        let shortest = self.outlines().iter().map(|(o, _)| o.length.max(o.width)).fold(f64::INFINITY, f64::min);
        // Both legs seen squarely enough that their ends are sharp: a leg seen at a grazing
        // angle may end between two beams far from where it seems to.
        let sharp = |leg: f64, spacing: f64| leg >= WHOLE_OBJECT_MIN_LEG && spacing <= WHOLE_OBJECT_MAX_SPACING;
        // And no outline fits it, give or take twice the tolerance and the beam spacing at the
        // far ends (the real vehicles are a few centimetres off their outlines).
        let fits = |o: &Outline| {
            let near = |leg: f64, dim: f64, spacing: f64| (leg - dim).abs() <= 2.0 * tol + spacing;
            (near(leg1, o.length, spacing1) && near(leg2, o.width, spacing2))
                || (near(leg1, o.width, spacing1) && near(leg2, o.length, spacing2))
        };
        let small_box = (leg1 + spacing1).max(leg2 + spacing2) + tol < shortest
            && sharp(leg1, spacing1)
            && sharp(leg2, spacing2)
            && !self.outlines().iter().any(|(o, _)| fits(o));
        // Or one face seen squarely, end to end (the beams past its far end clearly behind it), is
        // narrower than any vehicle's side: a thin box or a pallet's edge, whatever its other face
        // (often seen at a grazing angle, its end between beams far apart) measures.
        let thinnest = self.outlines().iter().map(|(o, _)| o.length.min(o.width)).fold(f64::INFINITY, f64::min);
        let too_thin = |leg: f64, spacing: f64| sharp(leg, spacing) && leg + spacing + 2.0 * tol < thinnest;
        let thin_box = || {
            (too_thin(leg1, spacing1) && self.clearly_past(scan, s1, End::First))
                || (too_thin(leg2, spacing2) && self.clearly_past(scan, s2, End::Last))
        };
        if cfg.remember_whole_objects && seen_past1 && seen_past2 && out.candidates.len() == before && (small_box || thin_box()) {
            let segment = |a: V2, b: V2, side: &Side| LineSegment {
                start: Point2 { x: a.0 as f32, y: a.1 as f32 },
                end: Point2 { x: b.0 as f32, y: b.1 as f32 },
                first_point: side.first_point as u16,
                last_point: side.last_point as u16,
                segment: lines.lines[side.first_line].segment,
                reserved: 0,
                rms: lines.lines[side.first_line].rms,
            };
            push_structure(out, stats, segment(s1.start, corner, s1));
            push_structure(out, stats, segment(corner, s2.end, s2));
        }
    }

    /// Front and back look alike (seed §3.2): every outline goes out with both headings.
    fn push_both_orientations(
        &self,
        template: VehicleCandidate,
        centre: V2,
        theta: f64,
        out: &mut CandidateSet,
        stats: &mut ClassifyStats,
    ) {
        for flip in [0.0, std::f64::consts::PI] {
            let c = VehicleCandidate { pose: Pose2::new(centre.0, centre.1, wrap_angle(theta + flip)), ..template };
            self.push(c, out, stats);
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

/// Beams past a side's end that [`Classifier::clearly_past`] looks at …
const CLEARLY_PAST_BEAMS: usize = 3;

/// … and how much farther (m) each must return from.
const CLEARLY_PAST_DEPTH: f64 = 0.1;

/// A face of an object seen whole (`remember_whole_objects`) is at least this long (m) …
const WHOLE_OBJECT_MIN_LEG: f64 = 0.25;

/// … with its far end's beams at most this far apart (m): a box's thin face seen squarely from
/// up to about 6 m (S300). Chosen on the development halls: 0.04 / 0.06 / 0.07 / 0.08 gave
/// `generated-8` precision 0.834 / 0.874 / 0.878 / 0.879, but from 0.08 a standing vehicle's
/// corner seen short was remembered as a box (`generated-7` recall 0.94 → 0.64).
const WHOLE_OBJECT_MAX_SPACING: f64 = 0.06;

/// Adds `line` to `out.structures`; when they are full, it takes the place of the shortest if
/// longer.
fn push_structure(out: &mut CandidateSet, stats: &mut ClassifyStats, line: LineSegment) {
    let length = |l: &LineSegment| (l.end.x - l.start.x).hypot(l.end.y - l.start.y);
    if out.structures.push(line).is_err() {
        stats.structures_left_out += 1;
        let shortest = (0..out.structures.len())
            .min_by(|&a, &b| length(&out.structures[a]).total_cmp(&length(&out.structures[b])))
            .expect("full");
        if length(&out.structures[shortest]) < length(&line) {
            out.structures.as_mut_slice()[shortest] = line;
        }
    }
}

/// Which end of a line.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum End {
    First,
    Last,
}

/// What lies beyond a line's end point in the scan.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum EndKind {
    /// Background (farther away, off the line) or no return: the object ends here.
    Free,
    /// The neighbouring beam hit something closer: the object may go on behind it.
    Occluded,
    /// The scanner's field of view ends here: the object may go on outside it.
    FieldOfView,
    /// The neighbouring point lies on the line's extension: the surface goes on.
    Continues,
}

impl Classifier {
    /// What lies beyond `end` of `side`, whose outermost line at that end is `line`.
    fn end_kind(&self, scan: &PointScan, lines: &LineScan, line: &LineSegment, end: End, side: &Side) -> EndKind {
        let pts = scan.points.as_slice();
        let (index, neighbour, end_point, inner) = match end {
            End::First => (side.first_point, side.first_point.checked_sub(1), side.start, side.end),
            End::Last => (side.last_point, Some(side.last_point + 1), side.end, side.start),
        };
        let e = &pts[index];
        let Some(q) = neighbour.and_then(|n| pts.get(n)) else {
            // Past the first or last valid point: the field of view may end here.
            let edge = e.beam == 0 || e.beam as u32 + 1 >= scan.beam_count;
            return if edge { EndKind::FieldOfView } else { EndKind::Free };
        };
        // The end point's own segment: the line's, or a later one the side went on into.
        let segment = lines.segments.iter().find(|s| (s.first_point as usize..=s.last_point as usize).contains(&index));
        if let Some(seg) = segment.or_else(|| lines.segments.get(line.segment as usize)) {
            let n = neighbour.unwrap_or(usize::MAX);
            if (seg.first_point as usize..=seg.last_point as usize).contains(&n) {
                // Same segment, so no breakpoint: a corner of the same object (a collinear
                // continuation would have been part of this line). A corner ends a vehicle side
                // only if the face around it could be a vehicle's too.
                let adjacent = match end {
                    End::First => side.first_line.checked_sub(1).and_then(|i| lines.lines.get(i)),
                    End::Last => lines.lines.get(side.last_line + 1),
                };
                let longest = self.config.unloaded.length.max(self.config.loaded.length) + self.config.length_tolerance;
                return match adjacent {
                    Some(l)
                        if segment.is_some_and(|s| l.first_point >= s.first_point && l.last_point <= s.last_point)
                            && l.length() as f64 > longest =>
                    {
                        EndKind::Continues
                    }
                    _ => EndKind::Free,
                };
            }
        }
        if q.beam.abs_diff(e.beam) != 1 {
            return EndKind::Free; // beams without return in between: nothing there
        }
        if (q.range as f64) < e.range as f64 - 3.0 * self.config.range_sigma {
            return EndKind::Occluded;
        }
        let dir = unit(sub(end_point, inner));
        let off = sub(v(q.position), end_point);
        let beyond = dot(off, dir);
        let aside = cross(dir, off).abs();
        if beyond > 0.0 && aside < self.config.continuation_distance {
            EndKind::Continues
        } else {
            EndKind::Free
        }
    }
}

/// Spacing between the two outermost points at each end of a side from point `a` to point `b`
/// (m): how far the true side can extend beyond the measured end points.
/// Readings this close to the scan's `range_max` are max-range readings, no echo (m).
const MAX_RANGE_TOLERANCE: f32 = 0.01;

fn end_spacings(scan: &PointScan, a: usize, b: usize) -> (f64, f64) {
    let pts = scan.points.as_slice();
    if b <= a || b >= pts.len() {
        return (0.0, 0.0);
    }
    let d = |i: usize, j: usize| norm(sub(v(pts[i].position), v(pts[j].position)));
    (d(a, a + 1), d(b - 1, b))
}

#[cfg(test)]
mod tests;
