//! One frame's evidence (per-frame scoring): the fused grid of the frame's scans, every beam's
//! ray, and for each candidate the beam-model term over every contributing scan's beams and the
//! grid term from the fused grid (see the crate docs), with what its ends show. It decides
//! nothing and remembers nothing: `decide` judges the scores, the memories keep what
//! earlier frames saw.

use swarm_schemas::{wrap_angle, PointScan, VehicleCandidate, MAX_BEAMS, MAX_CONTRIBUTORS};

use crate::geometry::{same_rectangle, Rect};
use crate::grid::{atan2_fast, CellBox, LocalGrid};
use crate::{ScanInput, VerifyConfig, VerifyStats};

/// Evidence gathered for one candidate.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct CandidateScore {
    /// Index of the scan (in the inputs) the candidate came from.
    pub scan: usize,
    /// Index of the candidate in that scan's set.
    pub candidate: usize,
    /// Identity feature in [0, 1].
    pub identity: f64,
    /// Sum of hit likelihoods.
    pub support: f64,
    /// Beams against.
    pub against: f64,
    /// Grid term.
    pub grid: f64,
    /// The outline and its ring lie entirely inside the grid (else the grid term is 0: the
    /// grid could not judge it).
    pub inside_grid: bool,
    /// Bit `s` set when scan `s` supports the candidate.
    pub contributors: u32,
    /// Beams through the outline stopped in front of it (by an occluder), over all scans.
    pub occluded: u32,
    /// Most beams of one supporting scan that entered the outline through a side other than its
    /// best-seen one and went out of it without a return, on a side that at least half of the
    /// beams crossing it went through like that: a side the sensor faces, seen empty.
    pub empty_side: u32,
    /// Of those beams, the most that passed deeper than `margin_tolerance` inside the outline
    /// (not a corner or an edge clipped by a vehicle a few centimetres smaller than its
    /// outline): what [`VerifyConfig::refusal_frames`] remembers.
    ///
    /// [`VerifyConfig::refusal_frames`]: crate::VerifyConfig::refusal_frames
    pub empty_side_deep: u32,
    /// The supporting scans see past two corners of the outline or more (see [`FrameEvidence::end_seen`]),
    /// or past one of an L-shape in full view; judged (with `side_continues`) only for
    /// candidates that reach the end check.
    pub ends_seen: bool,
    /// Corners of the outline the supporting scans see past (judged with `ends_seen`).
    pub corners_past: u8,
    /// Some supporting scan sees the surface go on along a side past its end.
    pub side_continues: bool,
    /// Per scan, the first and last beam through the outline (`(u16::MAX, 0)`: none, or the
    /// scan does not support it), for judging the ends later.
    pub edges: [(u16, u16); MAX_CONTRIBUTORS],
    /// It continues a vehicle verified in the previous frame (the track prior's match).
    pub continues_track: bool,
    /// Net evidence used for ranking: (support − weight · against) · grid term · shape weight,
    /// times `track_weight` when it matches a vehicle of the previous frame.
    pub net: f64,
    /// Accepted as a detection.
    pub verified: bool,
}

impl CandidateScore {
    /// In full view: the beams through the outline stopped in front of it are at most `share`
    /// of its support.
    pub fn in_full_view(&self, share: f64) -> bool {
        self.occluded as f64 <= share * self.support
    }
}

/// What the beams just past one end of an outline show.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum End {
    /// Something behind the side's line, or a run of beams without return (nothing within
    /// range): the outline ends there.
    Past,
    /// A return on the side's line: the surface goes on.
    Continued,
    /// A return in front of the side's line: an occluder hides the end.
    Occluded,
    /// The field of view ends before anything past it is seen.
    Unseen,
}

/// Cell counts behind the grid term.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct GridEvidence {
    /// The ring lies entirely inside the grid.
    pub inside_grid: bool,
    /// Cells in the ring around the outline.
    pub ring: u32,
    /// Of those, occupied.
    pub ring_occupied: u32,
    /// Cells inside the outline.
    pub interior: u32,
    /// Of those, free.
    pub interior_free: u32,
}

/// The frame's fused grid, rays and scores; buffers allocated once.
pub(crate) struct FrameEvidence {
    config: VerifyConfig,
    pub(crate) grid: LocalGrid,
    /// Per scan and beam: the range of its return from the scan's sensor pose (NaN: none).
    ranges: Vec<f32>,
    /// Per scan and beam: the unit direction of its ray from the sensor pose (ego frame).
    directions: Vec<(f64, f64)>,
    /// The blocks of grid cells traced for this frame's candidates.
    blocks: Vec<CellBox>,
    /// Every candidate's evidence, in input order until `decide` ranks them.
    pub(crate) scores: Vec<CandidateScore>,
}

impl FrameEvidence {
    /// Buffers for up to [`MAX_CONTRIBUTORS`] scans.
    pub(crate) fn new(config: VerifyConfig) -> Self {
        Self {
            config,
            grid: LocalGrid::new(config.grid),
            ranges: vec![f32::NAN; MAX_CONTRIBUTORS * MAX_BEAMS],
            directions: vec![(1.0, 0.0); MAX_CONTRIBUTORS * MAX_BEAMS],
            blocks: Vec::with_capacity(MAX_CONTRIBUTORS * swarm_schemas::MAX_CANDIDATES),
            scores: Vec::with_capacity(MAX_CONTRIBUTORS * swarm_schemas::MAX_CANDIDATES),
        }
    }

    /// Fuses `inputs` (at most [`MAX_CONTRIBUTORS`]) into the grid and takes their rays.
    pub(crate) fn fuse(&mut self, inputs: &[ScanInput<'_>]) {
        self.grid.begin();
        for (s, input) in inputs.iter().enumerate() {
            self.grid.add(input.points);
            let range = s * MAX_BEAMS..(s + 1) * MAX_BEAMS;
            rays_of(input.points, &mut self.ranges[range.clone()], &mut self.directions[range]);
        }
    }

    /// Scores every candidate of `inputs` (fused by [`FrameEvidence::fuse`]); an outline not
    /// positive or beyond `max_outline` is refused unscored and counted.
    pub(crate) fn score_all(&mut self, inputs: &[ScanInput<'_>], stats: &mut VerifyStats) {
        // The cells candidates are judged by, traced beam by beam in blocks that merge the
        // overlapping outlines of one vehicle (an outline whose union with others would exceed
        // a block is traced alone).
        self.blocks.clear();
        let max = self.config.max_outline as f32;
        let sized = |c: &VehicleCandidate| c.length > 0.0 && c.width > 0.0 && c.length <= max && c.width <= max;
        for input in inputs {
            for c in input.candidates.candidates.iter().filter(|c| sized(c)) {
                if let Some(b) = self.ring_cells(c) {
                    CellBox::merge_into(b, &mut self.blocks);
                }
            }
        }
        for b in &self.blocks {
            self.grid.trace_block(b);
        }

        self.scores.clear();
        for (s, input) in inputs.iter().enumerate() {
            let set = input.candidates.candidates.as_slice();
            for (k, c) in set.iter().enumerate() {
                // Front and back twins (classify emits them in a row) are one rectangle: the
                // same beams and cells judge both, so the evidence is taken once.
                let twin = k.checked_sub(1).map(|p| &set[p]).is_some_and(|p| same_rectangle(p, c));
                let score = match self.scores.last() {
                    _ if !sized(c) => {
                        stats.refused_outlines += 1;
                        CandidateScore { scan: s, candidate: k, ..Default::default() }
                    }
                    Some(prev) if twin => CandidateScore { candidate: k, ..*prev },
                    _ => self.score(inputs, c, s, k),
                };
                self.scores.push(score);
            }
        }
        stats.candidates = self.scores.len();
    }

    fn score(&mut self, inputs: &[ScanInput<'_>], c: &VehicleCandidate, scan: usize, candidate: usize) -> CandidateScore {
        let cfg = &self.config;
        let rect = Rect::of(c, 0.0);
        let grown = Rect::of(c, cfg.margin);
        let (sigma, band) = self.hit_band();
        let (mut support, mut against) = (0.0, 0.0);
        let mut contributors = 0u32;
        let mut occluded = 0u32;
        let mut empty_side = 0u32;
        let mut empty_side_deep = 0u32;
        let mut edges = [(u16::MAX, 0u16); MAX_CONTRIBUTORS];
        for (s, input) in inputs.iter().enumerate() {
            let p = input.points;
            let (sx, sy, st) = (p.sensor_pose.x, p.sensor_pose.y, p.sensor_pose.theta);
            let (lx, ly) = grown.local(sx, sy);
            if lx.abs() <= grown.half_length && ly.abs() <= grown.half_width {
                continue; // the sensor sits inside: this scan cannot judge it
            }
            // Angular span of the grown rectangle seen from the sensor (by the fast atan2: the
            // span is widened by a beam each way below, and beams outside the rectangle are
            // skipped anyway).
            let centre_angle = atan2_fast(grown.cy - sy, grown.cx - sx);
            let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
            for (x, y) in grown.corners() {
                let d = wrap_angle(atan2_fast(y - sy, x - sx) - centre_angle);
                lo = lo.min(d);
                hi = hi.max(d);
            }
            let inc = p.angle_increment as f64;
            if inc <= 0.0 || p.beam_count == 0 {
                continue;
            }
            let beam_of = |a: f64| (wrap_angle(a - st) - p.angle_min as f64) / inc;
            let first = (beam_of(centre_angle + lo).ceil() - 1.0).max(0.0);
            let last = (beam_of(centre_angle + hi).floor() + 1.0).min(p.beam_count as f64 - 1.0);
            if first > last {
                continue;
            }
            let table = &self.ranges[s * MAX_BEAMS..(s + 1) * MAX_BEAMS];
            let directions = &self.directions[s * MAX_BEAMS..(s + 1) * MAX_BEAMS];
            let mut scan_support = 0.0;
            let (mut hit_first, mut hit_last) = (usize::MAX, 0);
            // Per side of the outline (by where the beam enters it): beams crossing it, hits,
            // and beams that went through the whole outline.
            let (mut crossing, mut hits, mut clear) = ([0u32; 4], [0u32; 4], [0u32; 4]);
            // Of the clear ones, those through the outline inset by `margin_tolerance`.
            let mut deep = [0u32; 4];
            let inset = (rect.half_length - cfg.margin_tolerance, rect.half_width - cfg.margin_tolerance);
            // How far a far outline's ends may be off along its side: a beam spacing there.
            let distance = (grown.cx - sx).hypot(grown.cy - sy);
            let tolerance = cfg.margin_tolerance.max(cfg.spacing_tolerance * distance * p.angle_increment as f64);
            let judged = (rect.half_length - tolerance, rect.half_width - tolerance);
            for (beam, &range) in table.iter().enumerate().take(last as usize + 1).skip(first as usize) {
                let d = directions[beam];
                // One ray through the outline and its margin (same centre and frame).
                let ray = rect.local_ray((sx, sy), d);
                let Some((grown_in, grown_out)) = ray.through(grown.half_length, grown.half_width) else { continue };
                let z = range as f64;
                match ray.through(rect.half_length, rect.half_width) {
                    Some((t_in, t_out)) => {
                        (hit_first, hit_last) = (hit_first.min(beam), hit_last.max(beam));
                        let side = ray.side_at(t_in, rect.half_length, rect.half_width);
                        let through_inset = inset.0 > 0.0 && inset.1 > 0.0 && ray.through(inset.0, inset.1).is_some();
                        // A beam that finds no body there speaks against the outline, unless it
                        // crossed it only within the outline's position error of its edge.
                        let judged_through = || {
                            tolerance <= cfg.margin_tolerance
                                || (judged.0 > 0.0 && judged.1 > 0.0 && ray.through(judged.0, judged.1).is_some())
                        };
                        if z.is_nan() {
                            against += judged_through() as u32 as f64; // no return where the outline should reflect
                            crossing[side] += 1;
                            clear[side] += 1;
                            deep[side] += through_inset as u32;
                        } else if z < t_in - band {
                            occluded += 1; // something in front of the outline: says nothing
                        } else if z <= t_in + band {
                            // A hit: it supports the outline by its likelihood; it never
                            // speaks against it (that is what beams through or beside do).
                            scan_support += (-0.5 * ((z - t_in) / sigma).powi(2)).exp();
                            crossing[side] += 1;
                            hits[side] += 1;
                        } else {
                            against += judged_through() as u32 as f64; // through where the body should be
                            crossing[side] += 1;
                            clear[side] += (z > t_out) as u32;
                            deep[side] += (z > t_out && through_inset) as u32;
                        }
                    }
                    None => {
                        // Only the margin: a return there is unexplained by this outline, unless
                        // it lies so close that the outline's own position error explains it.
                        if !z.is_nan() && z >= grown_in && z <= grown_out {
                            let (u, v) = rect.local(sx + z * d.0, sy + z * d.1);
                            let outside = (u.abs() - rect.half_length).max(v.abs() - rect.half_width);
                            if outside > tolerance {
                                against += 1.0;
                            }
                        }
                    }
                }
            }
            if scan_support > 0.5 {
                // A side facing the sensor next to the one it sees best shows returns on a
                // vehicle; beams going through all of the outline there find no body.
                let seen = (0..4).max_by_key(|&k| hits[k]).unwrap_or(0);
                for k in (0..4).filter(|&k| k != seen && 2 * clear[k] >= crossing[k]) {
                    empty_side = empty_side.max(clear[k]);
                    empty_side_deep = empty_side_deep.max(deep[k]);
                }
                contributors |= 1 << s;
                if hit_first <= hit_last {
                    if let Some(e) = edges.get_mut(s) {
                        *e = (hit_first as u16, hit_last as u16);
                    }
                }
            }
            support += scan_support;
        }
        let beam_term = if support + against > 0.0 { support / (support + against) } else { 0.0 };
        // A scanning vehicle's own rays start inside its outline and clear its interior cells:
        // the interior test does not apply to a candidate that holds a contributing sensor.
        let holds_sensor = inputs.iter().any(|i| {
            let (u, v) = grown.local(i.points.sensor_pose.x, i.points.sensor_pose.y);
            u.abs() <= grown.half_length && v.abs() <= grown.half_width
        });
        let (grid_term, inside_grid) = self.grid_term(c, holds_sensor);
        CandidateScore {
            scan,
            candidate,
            identity: beam_term * grid_term,
            support,
            against,
            grid: grid_term,
            inside_grid,
            contributors,
            occluded,
            empty_side,
            empty_side_deep,
            ends_seen: false,
            corners_past: 0,
            side_continues: false,
            edges,
            continues_track: false,
            net: 0.0,
            verified: false,
        }
    }

    /// Judges the ends of candidate `c` in every scan that supports it ([`FrameEvidence::end_seen`]):
    /// whether the scans, pooled, see past two of its corners — the outline's extent seen free at
    /// both ends (two views of the same free end leave the other one open) — and whether one sees
    /// a side go on.
    pub(crate) fn judge_ends(&self, inputs: &[ScanInput<'_>], c: &VehicleCandidate, score: &mut CandidateScore) {
        let rect = Rect::of(c, 0.0);
        let mut past_corners = 0u8;
        for (s, input) in inputs.iter().enumerate().take(MAX_CONTRIBUTORS) {
            let (first, last) = score.edges[s];
            if first > last {
                continue;
            }
            for (edge, step) in [(first as usize, -1), (last as usize, 1)] {
                let (end, corner) = self.end_seen(input.points, s, &rect, edge, step);
                past_corners |= ((end == End::Past) as u8) << corner;
                score.side_continues |= end == End::Continued;
            }
        }
        // An L-shape shows its convex corner itself: in full view (few beams through the outline
        // stopped in front of it, `occluded_share`), that corner and one end seen past are as
        // good as two ends seen past — its other end may be hidden by what stands beyond.
        let l_shape = c.shape == swarm_schemas::CandidateShape::LShape as u8;
        let past = past_corners.count_ones();
        score.corners_past = past as u8;
        let in_full_view = score.in_full_view(self.config.occluded_share);
        score.ends_seen = past >= 2 || (l_shape && in_full_view && past == 1);
    }

    /// σ of a return on an outline (range noise and outline error together) and the band (3σ)
    /// within which a return is a hit; nearer is in front, farther is through.
    fn hit_band(&self) -> (f64, f64) {
        let sigma = (self.config.model.sigma_hit.powi(2) + self.config.outline_sigma.powi(2)).sqrt();
        (sigma, 3.0 * sigma)
    }

    /// Beams through `c`'s outline in its supporting scans that stopped in front of it on none
    /// of `vehicles` (verified this frame, grown by `margin_tolerance`): what hides part of it
    /// when it is not another vehicle.
    pub(crate) fn occluded_by_other_than(
        &self,
        inputs: &[ScanInput<'_>],
        c: &VehicleCandidate,
        score: &CandidateScore,
        vehicles: &[Rect],
    ) -> u32 {
        let rect = Rect::of(c, 0.0);
        let (_, band) = self.hit_band();
        let mut count = 0;
        for (s, input) in inputs.iter().enumerate().take(MAX_CONTRIBUTORS) {
            let (first, last) = score.edges[s];
            let p = input.points;
            let (sx, sy) = (p.sensor_pose.x, p.sensor_pose.y);
            let table = &self.ranges[s * MAX_BEAMS..(s + 1) * MAX_BEAMS];
            for beam in (first as usize..=last as usize).take_while(|&b| b < table.len()) {
                let z = table[beam] as f64;
                let (cos, sin) = self.directions[s * MAX_BEAMS + beam];
                let Some((t_in, _)) = rect.local_ray((sx, sy), (cos, sin)).through(rect.half_length, rect.half_width) else {
                    continue;
                };
                if z.is_nan() || z >= t_in - band {
                    continue;
                }
                let (x, y) = (sx + z * cos, sy + z * sin);
                let on_vehicle = vehicles.iter().any(|v| {
                    let (u, w) = v.local(x, y);
                    u.abs() <= v.half_length && w.abs() <= v.half_width
                });
                count += !on_vehicle as u32;
            }
        }
        count
    }

    /// What the beams just past one end of the outline show in scan `s`, and which corner (index
    /// into `rect.corners()`) that end is: from the beam next to
    /// `edge_beam` (the last one on the outline) outwards by `step` (±1), the first return
    /// that is not the outline itself, judged against the line of the side that ends there. A
    /// vehicle stands free: past its corner the beam sees something behind that line, or nothing
    /// within range. A return on the line is the same surface going on — a wall split at a gap
    /// or breakpoint; one in front hides the end, as does the edge of the field of view.
    fn end_seen(&self, p: &PointScan, s: usize, rect: &Rect, edge_beam: usize, step: i64) -> (End, usize) {
        let cfg = &self.config;
        let (sx, sy) = (p.sensor_pose.x, p.sensor_pose.y);
        let corners = rect.corners();
        // The corner at this end: the one farthest round in the direction of `step`.
        let centre = atan2_fast(rect.cy - sy, rect.cx - sx);
        let bearings = corners.map(|(x, y)| wrap_angle(atan2_fast(y - sy, x - sx) - centre) * step as f64);
        let k = (0..4).max_by(|&a, &b| bearings[a].total_cmp(&bearings[b])).unwrap_or(0);
        // Of its two sides, the one facing the sensor (corners run counter-clockwise, so the
        // outward normal of side a → b is (b − a) turned clockwise).
        // Also whether the side is seen within `end_edge_on` of edge-on.
        let edge_on_sin = cfg.end_edge_on.sin();
        let facing = |a: (f64, f64), b: (f64, f64)| {
            let n = (b.1 - a.1, -(b.0 - a.0));
            let to_sensor = (sx - (a.0 + b.0) / 2.0, sy - (a.1 + b.1) / 2.0);
            let dot = n.0 * to_sensor.0 + n.1 * to_sensor.1;
            let edge_on = dot <= edge_on_sin * n.0.hypot(n.1) * to_sensor.0.hypot(to_sensor.1);
            ((n, edge_on), dot > 0.0)
        };
        let (prev, next) = (corners[(k + 3) % 4], corners[(k + 1) % 4]);
        // The side's line runs on past the corner away from the side's other corner.
        let (normal, edge_on, other_corner) = match (facing(prev, corners[k]), facing(corners[k], next)) {
            (((n, edge_on), true), _) => (n, edge_on, prev),
            (_, ((n, edge_on), true)) => (n, edge_on, next),
            _ => return (End::Occluded, k), // seen edge-on: no side to go on
        };
        let table = &self.ranges[s * MAX_BEAMS..(s + 1) * MAX_BEAMS];
        let a = corners[k];
        let mut without_return = 0;
        let mut b = edge_beam as i64;
        loop {
            b += step;
            if b < 0 || b >= p.beam_count as i64 {
                return (End::Unseen, k); // the field of view ends here
            }
            let z = table[b as usize] as f64;
            if z.is_nan() {
                without_return += 1;
                if without_return >= cfg.end_beams {
                    return (End::Past, k); // nothing within range behind the corner
                }
                continue;
            }
            let d = self.directions[s * MAX_BEAMS + b as usize];
            let (u, v) = rect.local(sx + z * d.0, sy + z * d.1);
            if (u.abs() - rect.half_length).max(v.abs() - rect.half_width) <= cfg.margin_tolerance {
                continue; // the outline itself, as its pose error explains
            }
            // Where the beam crosses the side's line (its normal is outward, towards the sensor).
            let towards = normal.0 * d.0 + normal.1 * d.1;
            if towards >= -1e-9 {
                return (End::Past, k); // the beam runs away from the line: nothing of it can be there
            }
            let t_line = (normal.0 * (a.0 - sx) + normal.1 * (a.1 - sy)) / towards;
            // Distance from the line.
            let off = (z - t_line) * -towards / normal.0.hypot(normal.1);
            // How far from the corner the return lies: a surface going on starts right past the
            // corner; a return far along the line (a beam grazing a side seen edge-on) only shows
            // that the beam ran along it and found nothing there.
            let (px, py) = (sx + z * d.0, sy + z * d.1);
            let along = (px - a.0).hypot(py - a.1);
            let end = if off > cfg.end_tolerance || (off >= -cfg.end_tolerance && along > cfg.end_gap) {
                End::Past
            } else if off < -cfg.end_tolerance || edge_on {
                End::Occluded
            } else if cfg.end_crossing && along > cfg.margin && self.crosses_line(p, s, b, step, (px, py), (a, other_corner)) {
                // On the line, but the surface there runs across it (a wall behind a vehicle,
                // met by the beam that grazed the vehicle's side): nothing goes on from the corner.
                End::Past
            } else {
                End::Continued
            };
            return (end, k);
        }
    }

    /// Whether the surface of the return at `hit` (beam `b` of scan `s`, on the line of a side
    /// past its corner) runs across that line rather than along it: the return two beams further
    /// out by `step` (the next one if that has none) is not farther along the line within 45° of
    /// it. A wall that goes on
    /// past a gap leaves its next returns farther along its line; a surface behind the corner that
    /// only crosses the line there does not. Without a further return it goes on.
    fn crosses_line(
        &self,
        p: &PointScan,
        s: usize,
        b: i64,
        step: i64,
        hit: (f64, f64),
        (corner, other_corner): ((f64, f64), (f64, f64)),
    ) -> bool {
        let table = &self.ranges[s * MAX_BEAMS..(s + 1) * MAX_BEAMS];
        let further = [b + 2 * step, b + step]
            .into_iter()
            .filter(|&n| n >= 0 && n < p.beam_count as i64)
            .find(|&n| !(table[n as usize] as f64).is_nan());
        let Some(n) = further else { return false };
        let z = table[n as usize] as f64;
        let (cos, sin) = self.directions[s * MAX_BEAMS + n as usize];
        let next = (p.sensor_pose.x + z * cos, p.sensor_pose.y + z * sin);
        let (ax, ay) = (corner.0 - other_corner.0, corner.1 - other_corner.1);
        let norm = ax.hypot(ay);
        if norm < 1e-9 {
            return false;
        }
        let (ux, uy) = (ax / norm, ay / norm);
        let (dx, dy) = (next.0 - hit.0, next.1 - hit.1);
        let para = dx * ux + dy * uy;
        let perp = (dx * uy - dy * ux).abs();
        !(para > 0.0 && perp <= para)
    }

    /// The grid term, `exp(−occupied ring cells / scale) · (1 − free share of the interior)`,
    /// and whether the outline's ring lies inside the grid at all (else the term is 0).
    fn grid_term(&mut self, c: &VehicleCandidate, holds_sensor: bool) -> (f64, bool) {
        let e = self.grid_evidence(c);
        if !e.inside_grid {
            return (0.0, false); // not entirely inside the grid: cannot be verified
        }
        let free_share = if e.interior == 0 || holds_sensor { 0.0 } else { e.interior_free as f64 / e.interior as f64 };
        // A vehicle stands free: every occupied cell around it counts (a surface going on past
        // the outline is a wall or rack, not a vehicle), so the ring term decays per cell.
        ((-(e.ring_occupied as f64) / self.config.ring_cells_scale).exp() * (1.0 - free_share), true)
    }

    /// The grid cells of a candidate's ring box; `None` when it is not entirely inside the grid.
    pub(crate) fn ring_cells(&self, c: &VehicleCandidate) -> Option<CellBox> {
        let outer = Rect::of(c, self.config.ring_outer);
        let (mut min_x, mut min_y, mut max_x, mut max_y) = (f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY);
        for (x, y) in outer.corners() {
            min_x = min_x.min(x);
            min_y = min_y.min(y);
            max_x = max_x.max(x);
            max_y = max_y.max(y);
        }
        let ((i0, j0), (i1, j1)) = (self.grid.cell(min_x, min_y)?, self.grid.cell(max_x, max_y)?);
        Some(CellBox { i0, j0, i1, j1 })
    }

    /// Grid cells around and inside a candidate's outline, by state.
    pub fn grid_evidence(&mut self, c: &VehicleCandidate) -> GridEvidence {
        let rect = Rect::of(c, 0.0);
        let Some(CellBox { i0, j0, i1, j1 }) = self.ring_cells(c) else {
            return GridEvidence::default();
        };
        let cfg = &self.config;
        let mut e = GridEvidence { inside_grid: true, ..Default::default() };
        // Cell centres in the outline's frame, stepped cell by cell (a rotation per cell cost
        // as much as reading it).
        let r = self.grid.config().resolution;
        let (u0, v0) = {
            let (x, y) = self.grid.cell_centre(i0, j0);
            rect.local(x, y)
        };
        let (u_di, v_di, u_dj, v_dj) = (rect.cos * r, -rect.sin * r, rect.sin * r, rect.cos * r);
        if self.grid.is_traced(&CellBox { i0, j0, i1, j1 }) {
            // Every cell known. Per row, the cells surely inside the interior (by the row's
            // interval, a millionth of a cell in) are counted in bulk; the others — the ring and
            // the edges — are tested one by one, without branches (which is which is as good as
            // random to a branch predictor).
            let w = i1 + 1 - i0;
            let interior_half = (rect.half_length - cfg.interior_inset, rect.half_width - cfg.interior_inset);
            let outer_half = (rect.half_length + cfg.ring_outer, rect.half_width + cfg.ring_outer);
            for j in j0..=j1 {
                let (uj, vj) = (u0 + (j - j0) as f64 * u_dj, v0 + (j - j0) as f64 * v_dj);
                let row = self.grid.traced_row(j, i0, i1);
                let (ol, oh) = row_interval((uj, vj), (u_di, v_di), outer_half);
                let first = (ol.floor() - 1.0).max(0.0);
                let last = (oh.ceil() + 1.0).min((w - 1) as f64);
                if first > last {
                    continue; // the row misses the outline and its ring
                }
                let (il, ih) = row_interval((uj, vj), (u_di, v_di), interior_half);
                let (sure0, sure1) = ((il + 1e-6).ceil().max(first), (ih - 1e-6).floor().min(last));
                let (first, last) = (first as usize, last as usize);
                let (sure0, sure1) = if interior_half.0 > 0.0 && interior_half.1 > 0.0 && sure0 <= sure1 {
                    (sure0 as usize, sure1 as usize + 1)
                } else {
                    (last + 1, last + 1)
                };
                let sure = &row[sure0.min(last + 1)..sure1.min(last + 1)];
                e.interior += sure.len() as u32;
                e.interior_free += sure.iter().filter(|&&l| l < cfg.free_log_odds).count() as u32;
                for k in (first..=last).filter(|k| !(sure0..sure1).contains(k)) {
                    let (u, v) = (uj + k as f64 * u_di, vj + k as f64 * v_di);
                    let (du, dv) = (u.abs() - rect.half_length, v.abs() - rect.half_width);
                    let interior = du <= -cfg.interior_inset && dv <= -cfg.interior_inset;
                    let ring = !interior & (du.max(dv) >= cfg.ring_inner) & (du <= cfg.ring_outer) & (dv <= cfg.ring_outer);
                    let l = row[k];
                    e.interior += interior as u32;
                    e.interior_free += (interior & (l < cfg.free_log_odds)) as u32;
                    e.ring += ring as u32;
                    e.ring_occupied += (ring & (l > cfg.occupied_log_odds)) as u32;
                }
            }
            return e;
        }
        for j in j0..=j1 {
            let (uj, vj) = (u0 + (j - j0) as f64 * u_dj, v0 + (j - j0) as f64 * v_dj);
            for i in i0..=i1 {
                let (u, v) = (uj + (i - i0) as f64 * u_di, vj + (i - i0) as f64 * v_di);
                let (du, dv) = (u.abs() - rect.half_length, v.abs() - rect.half_width);
                // Only the cells that count are evaluated.
                if du <= -cfg.interior_inset && dv <= -cfg.interior_inset {
                    e.interior += 1;
                    e.interior_free += (self.grid.log_odds(i, j) < cfg.free_log_odds) as u32;
                } else if du.max(dv) >= cfg.ring_inner && du <= cfg.ring_outer && dv <= cfg.ring_outer {
                    e.ring += 1;
                    e.ring_occupied += (self.grid.log_odds(i, j) > cfg.occupied_log_odds) as u32;
                }
            }
        }
        e
    }
}

/// The real cell offsets `k` of a row where the point `p + k·d` (outline frame) lies within
/// `±half` on both axes; empty when the lower end exceeds the upper one.
fn row_interval(p: (f64, f64), d: (f64, f64), half: (f64, f64)) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
    for (p, d, h) in [(p.0, d.0, half.0), (p.1, d.1, half.1)] {
        if d.abs() < 1e-12 {
            if p.abs() > h {
                return (f64::INFINITY, f64::NEG_INFINITY);
            }
        } else {
            let (a, b) = ((-h - p) / d, (h - p) / d);
            lo = lo.max(a.min(b));
            hi = hi.min(a.max(b));
        }
    }
    (lo, hi)
}

/// The rays of `scan`'s beams from its sensor pose (ego frame): range and unit direction. A beam
/// with a return points at it — a motion-compensated return lies where the beam met the surface,
/// up to the sweep's travel (3 cm at 1 m/s) off the beam's nominal direction — so every later
/// test (hit, through, past an end) sees the ray that ends on the point; a beam without one keeps
/// its nominal direction, rotated beam by beam (a few ulps off after 541 beams).
fn rays_of(scan: &PointScan, ranges: &mut [f32], directions: &mut [(f64, f64)]) {
    ranges.fill(f32::NAN);
    let pose = scan.sensor_pose;
    let beams = (scan.beam_count as usize).min(directions.len());
    let (sin_a, cos_a) = (pose.theta + scan.angle_min as f64).sin_cos();
    let (sin_inc, cos_inc) = (scan.angle_increment as f64).sin_cos();
    let mut d = (cos_a, sin_a);
    for slot in &mut directions[..beams] {
        *slot = d;
        d = (d.0 * cos_inc - d.1 * sin_inc, d.1 * cos_inc + d.0 * sin_inc);
    }
    for p in scan.points.iter() {
        let beam = p.beam as usize;
        let (dx, dy) = (p.position.x as f64 - pose.x, p.position.y as f64 - pose.y);
        let r = dx.hypot(dy);
        if beam < beams && r > 0.0 && r.is_finite() {
            ranges[beam] = r as f32;
            directions[beam] = (dx / r, dy / r);
        }
    }
}
