//! Detection stage (seed §3.4): verifies vehicle candidates in an occupancy grid that fuses the
//! ego scan with time-aligned foreign scans, and computes the poses of the verified vehicles.
//!
//! Each candidate gets an **identity feature** in [0, 1], the product of
//! - a beam-model term: over the beams of every contributing scan that cross the candidate's
//!   outline or a margin around it, `support / (support + against)`. A beam ending on the outline
//!   supports it with its hit likelihood `exp(−½((z − z*)/σ)²)` (σ from the beam model plus the
//!   outline's own tolerance, band ±3σ); a beam passing into the outline (z > z* + band) or returning
//!   nothing, or ending in the empty margin beside it, speaks against it; a beam stopped in front
//!   of it is occluded and says nothing;
//! - a grid term: `(1 − occupied share of a ring around the outline) · (1 − free share of its
//!   interior)`, from the fused grid, so that every scan's free space and hits count. Only the
//!   cells around candidates are evaluated ([`LocalGrid`]), with the values a full traversal of
//!   every beam ([`OccupancyGrid`]) would give them.
//!
//! Candidates are taken best first by net evidence (support − 3·against, times the grid term;
//! non-maximum suppression): one accepted above the identity threshold suppresses every other
//! within `suppression_radius`; agreeing ones refine its pose by an inverse-variance average.
#![deny(missing_docs)]

mod config;
pub mod gate;
mod geometry;
mod grid;
mod places;
mod score;
mod static_map;
mod structures;
mod track;

pub use config::VerifyConfig;
pub use geometry::rebase;
pub use grid::{CellBox, GridConfig, LocalGrid, OccupancyGrid};
pub use score::{CandidateScore, GridEvidence};
pub use static_map::MapSegment;

use geometry::{heading_gap_mod_pi, same_rectangle, to_map, Rect};
use track::{continued, seen_before, turned_track_nearby, Sighting, Track};

use swarm_schemas::{
    wrap_angle, CandidateSet, CandidateShape, Detection, DetectionSet, PointScan, Pose2, VehicleCandidate, MAX_BEAMS,
    MAX_CONTRIBUTORS,
};

/// One scan's share in a verification: its points (ego frame) and its candidates.
#[derive(Clone, Copy)]
pub struct ScanInput<'a> {
    /// Points in the ego frame.
    pub points: &'a PointScan,
    /// Candidates extracted from the same scan.
    pub candidates: &'a CandidateSet,
}

/// Counts from one verification.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct VerifyStats {
    /// Candidates scored.
    pub candidates: usize,
    /// Detections written.
    pub detections: usize,
    /// Scans beyond [`MAX_CONTRIBUTORS`] that were ignored.
    pub ignored_scans: usize,
    /// Verified vehicles beyond the detection capacity.
    pub overflow: usize,
    /// Candidates above the threshold rejected because they lie on the static map.
    pub on_static_map: usize,
    /// Candidates refused unscored: outline not positive or beyond `max_outline`.
    pub refused_outlines: usize,
    /// Candidates above the threshold rejected because a side goes on past their outline.
    pub side_continues: usize,
    /// Candidates above the threshold rejected for a side seen empty (`empty_side_beams`).
    pub empty_side: usize,
    /// Candidates above the threshold rejected where one was refused for a side seen empty in
    /// the last `refusal_frames` frames.
    pub refused_before: usize,
    /// Candidates above the threshold with one supporting scan that does not see past both ends.
    pub ends_unseen: usize,
    /// Vehicles withheld until their body is seen (`confirm_bodies`).
    pub withheld: usize,
    /// Faces that would start a track on less support than `new_track_support`.
    pub weak_new_tracks: usize,
    /// Faces that would start a track where a vehicle of the previous frame stands with
    /// another outline (`new_track_conflict`).
    pub conflicting_outlines: usize,
    /// Faces that would start a track while another outline, turned, explains the beams nearly
    /// as well (`new_track_rival_share`).
    pub rival_outlines: usize,
    /// Face tracks withheld because the beams kept going through their body
    /// (`seen_through_share`).
    pub seen_through: usize,
    /// Vehicles tracked but not reported because an outline at their place reaches past the
    /// grid's edge (`whole_place_in_grid`).
    pub grid_edge: usize,
    /// Foreign scans not fused: their returns lay past mapped walls (`map_through_share`).
    pub through_map: usize,
    /// Which inputs those were (bit `s`: `inputs[s]`).
    pub through_map_inputs: u32,
}

/// The verifier: grid and scratch buffers, allocated once.
pub struct Verifier {
    config: VerifyConfig,
    grid: LocalGrid,
    /// Per scan and beam: the range of its return from the scan's sensor pose (NaN: none).
    ranges: Vec<f32>,
    /// Per scan and beam: the unit direction of its ray from the sensor pose (ego frame).
    directions: Vec<(f64, f64)>,
    scores: Vec<CandidateScore>,
    /// The blocks of grid cells traced for this frame's candidates.
    blocks: Vec<CellBox>,
    static_map: Vec<MapSegment>,
    static_local: Vec<MapSegment>,
    static_grid: Option<static_map::StaticGrid>,
    /// Vehicles verified in the previous frame (map frame).
    previous: Vec<Track>,
    /// The frame before, reused.
    older: Vec<Track>,
    /// Structures of the current frame's scans (ego frame).
    pending: structures::Pending,
    /// Structures seen in the last `structure_frames` frames (map frame).
    memory: Vec<structures::Remembered>,
    /// Frames remembered so far.
    frame: u64,
    /// The last verification's vehicles, reported and withheld, for [`Verifier::remember`].
    sightings: Vec<Sighting>,
    /// Where candidates were refused for a side seen empty (map frame).
    refusals: places::PlaceMemory,
    /// Where vehicles whose body was seen stood still (map frame).
    bodies: places::PlaceMemory,
}

impl Verifier {
    /// A verifier with its grid and buffers for up to [`MAX_CONTRIBUTORS`] scans.
    pub fn new(config: VerifyConfig) -> Self {
        Self {
            config,
            grid: LocalGrid::new(config.grid),
            ranges: vec![f32::NAN; MAX_CONTRIBUTORS * MAX_BEAMS],
            directions: vec![(1.0, 0.0); MAX_CONTRIBUTORS * MAX_BEAMS],
            scores: Vec::with_capacity(MAX_CONTRIBUTORS * swarm_schemas::MAX_CANDIDATES),
            blocks: Vec::with_capacity(MAX_CONTRIBUTORS * swarm_schemas::MAX_CANDIDATES),
            static_map: Vec::new(),
            static_local: Vec::with_capacity(structures::MEMORY_CAPACITY + structures::PENDING_CAPACITY),
            static_grid: None,
            previous: Vec::with_capacity(swarm_schemas::MAX_DETECTIONS),
            older: Vec::with_capacity(swarm_schemas::MAX_DETECTIONS),
            pending: Vec::with_capacity(structures::PENDING_CAPACITY),
            memory: Vec::with_capacity(structures::MEMORY_CAPACITY),
            frame: 0,
            sightings: Vec::with_capacity(2 * swarm_schemas::MAX_DETECTIONS),
            refusals: places::PlaceMemory::new(),
            bodies: places::PlaceMemory::new(),
        }
    }

    /// Parameters.
    pub fn config(&self) -> &VerifyConfig {
        &self.config
    }

    /// The fused grid of the last verification (cells are evaluated when read).
    pub fn grid(&mut self) -> &mut LocalGrid {
        &mut self.grid
    }

    /// Evidence of every candidate of the last verification.
    pub fn scores(&self) -> &[CandidateScore] {
        &self.scores
    }

    /// Fuses `inputs` (the ego scan first, then merged foreign scans) and writes the verified
    /// vehicles to `out`. `ego_pose` is the ego's map pose, for [`Detection::map_pose`].
    pub fn verify(&mut self, ego_pose: &Pose2, inputs: &[ScanInput<'_>], out: &mut DetectionSet) -> VerifyStats {
        let mut stats = VerifyStats::default();
        let used = inputs.len().min(MAX_CONTRIBUTORS);
        stats.ignored_scans = inputs.len() - used;
        out.detections.clear();
        self.sightings.clear();
        self.refusals.clear_pending();
        self.bodies.clear_pending();
        let Some(first) = inputs.first() else {
            out.merged_scans = 0;
            return stats;
        };
        out.header = first.points.header;

        self.static_local.clear();
        self.static_local.extend(self.static_map.iter().map(|m| m.into_frame(ego_pose)));
        // The ego's scan, and the foreign ones the map does not contradict.
        let mut kept = [*first; MAX_CONTRIBUTORS];
        let mut n = 1;
        for (s, input) in inputs.iter().enumerate().take(used).skip(1) {
            if self.seen_through_map(ego_pose, input.points) {
                stats.through_map += 1;
                stats.through_map_inputs |= 1 << s;
            } else {
                kept[n] = *input;
                n += 1;
            }
        }
        let inputs = &kept[..n];
        out.merged_scans = n.saturating_sub(1) as u32;
        self.grid.begin();
        for (s, input) in inputs.iter().enumerate() {
            self.grid.add(input.points);
            let range = s * MAX_BEAMS..(s + 1) * MAX_BEAMS;
            rays_of(input.points, &mut self.ranges[range.clone()], &mut self.directions[range]);
        }
        self.take_structures(inputs.iter().map(|i| i.candidates));
        self.forget_seen_through(ego_pose);
        self.add_structures_to_local(ego_pose);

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

        // Best first by net evidence, so that of overlapping outlines the one explaining the
        // most beams with the fewest contradictions wins.
        let w = self.config.against_weight;
        let shape_weight = self.config.shape_weight;
        let track = self.config.track_weight;
        for i in 0..self.scores.len() {
            let sc = self.scores[i];
            let c = &inputs[sc.scan].candidates.candidates[sc.candidate];
            let mut net = (sc.support - w * sc.against) * sc.grid * shape_weight.get(c.shape as usize).copied().unwrap_or(0.0);
            // How well the side seen fits this outline's length (from another process: a
            // corrupt value counts as no judgement).
            let fit = c.size_fit_log as f64;
            if fit.is_finite() && fit < 0.0 && net > 0.0 {
                net *= fit.exp();
            }
            // Whether it continues a track is needed for the ranking only when the evidence
            // is positive; the verification below asks it again of the rest.
            let continues = net > 0.0 && seen_before(&self.config, &self.previous, ego_pose, c);
            if continues {
                net *= track;
            }
            self.scores[i].net = net;
            self.scores[i].continues_track = continues;
        }
        // Unstable sort: the stable one allocates; the index tie-break keeps it deterministic.
        self.scores.sort_unstable_by(|a, b| b.net.total_cmp(&a.net).then((a.scan, a.candidate).cmp(&(b.scan, b.candidate))));
        let cfg = self.config;
        for i in 0..self.scores.len() {
            let sc = self.scores[i];
            if sc.identity < cfg.threshold || sc.support < cfg.min_support {
                continue;
            }
            let c = inputs[sc.scan].candidates.candidates[sc.candidate];
            if cfg.empty_side_beams > 0 && sc.empty_side >= cfg.empty_side_beams {
                stats.empty_side += 1;
                self.note_refusal(ego_pose, &c, &sc);
                continue;
            }
            if self.refused_before(ego_pose, &c) {
                stats.refused_before += 1;
                continue;
            }
            let taken = out.detections.iter().any(|d| self.same_place(&d.pose, &c.pose))
                || self.sightings.iter().any(|s| !s.reported && !s.ends_pending && self.same_place(&s.pose, &c.pose));
            if taken {
                continue;
            }
            let mut sc = sc;
            if sc.net <= 0.0 {
                sc.continues_track = seen_before(&self.config, &self.previous, ego_pose, &c);
            }
            // A face starts a track only on enough beams and with no body seen through.
            let new_face = !sc.continues_track && c.shape != CandidateShape::LShape as u8;
            let share = cfg.new_track_empty_share;
            let body_seen_through = share > 0.0 && sc.empty_side >= 1 && sc.empty_side as f64 >= share * sc.support;
            if new_face && (sc.support < cfg.new_track_support || body_seen_through) {
                stats.weak_new_tracks += 1;
                continue;
            }
            if new_face && cfg.new_track_rival_share > 0.0 && self.turned_rival(inputs, i) {
                stats.rival_outlines += 1;
                continue;
            }
            if new_face && cfg.new_track_conflict && turned_track_nearby(&cfg, &self.previous, ego_pose, &c) {
                stats.conflicting_outlines += 1;
                continue;
            }
            // A side cut by an occluder looks the same at a rack's corner as at a vehicle's: one
            // view cannot tell them apart, so it needs a second scan's support — or the previous
            // frame's vehicle it continues.
            if c.shape == CandidateShape::OccludedSide as u8 && sc.contributors.count_ones() < 2 && !sc.continues_track {
                continue;
            }
            // With `end_check`: a vehicle stands free, so a side that a scan sees go on past the
            // outline's end is a piece of wall — unless the scans see past two of its corners
            // (then that one view lined up with something behind). And an outline whose extent
            // no scan sees free at two corners (an occluder, the field of view or a run without
            // returns hides an end, in every view) cannot be told from a piece of wall either —
            // unless it continues a vehicle verified in the previous frame.
            if cfg.end_check {
                self.judge_ends(inputs, &c, &mut sc);
                // An L-shape's corner and one end seen past, the rest hidden by vehicles verified
                // this frame: vehicles parked side by side hide each other's far ends. (A box
                // partly behind a vehicle passes too; a recording without vehicles never does.)
                let l_shape = c.shape == CandidateShape::LShape as u8;
                if !sc.ends_seen && l_shape && sc.corners_past == 1 && cfg.behind_vehicles {
                    let mut vehicles = [Rect::default(); 16];
                    let mut n = 0;
                    for v in self.scores.iter().filter(|v| v.verified) {
                        if let Some(slot) = vehicles.get_mut(n) {
                            *slot = Rect::of(&inputs[v.scan].candidates.candidates[v.candidate], cfg.margin_tolerance);
                            n += 1;
                        }
                    }
                    if n > 0 {
                        let hidden = self.occluded_by_other_than(inputs, &c, &sc, &vehicles[..n]);
                        sc.ends_seen = hidden as f64 <= cfg.occluded_share * sc.support;
                    }
                }
            }
            self.scores[i] = sc;
            if cfg.end_check && sc.side_continues && !sc.ends_seen {
                stats.side_continues += 1;
                continue;
            }
            if cfg.end_check && cfg.ends_seen_required && !sc.ends_seen && !sc.continues_track {
                stats.ends_unseen += 1;
                // One free end seen: tracked unreported, a vehicle once it moves.
                let pending = cfg.moving_ends_unseen && sc.corners_past == 1;
                if pending && self.sightings.len() < self.sightings.capacity() {
                    let s = Sighting {
                        pose: c.pose,
                        loaded: c.loaded,
                        confirmed: false,
                        reported: false,
                        ends_pending: true,
                        through: (0.0, 0.0),
                        decided: !self.undecided_at_edge(inputs, ego_pose, &c),
                    };
                    self.sightings.push(s);
                }
                continue;
            }
            let sensor = (inputs[0].points.sensor_pose.x, inputs[0].points.sensor_pose.y);
            if self.has_static_prior() && self.on_static_map(ego_pose, sensor, &c) {
                stats.on_static_map += 1;
                continue;
            }
            // A single face of a standing object cannot tell a vehicle from a pallet's end or a
            // box: with `confirm_bodies` (or, by `confirm_range`, for faces seen from far off),
            // only an L-shape (the body's depth seen), a track that showed one or moved, or a
            // vehicle seen standing at that place confirms it; until then it is tracked but
            // withheld.
            let l_shape = c.shape == CandidateShape::LShape as u8;
            let seen_from = inputs[sc.scan].points.sensor_pose;
            let far = cfg.confirm_range > 0.0 && (c.pose.x - seen_from.x).hypot(c.pose.y - seen_from.y) > cfg.confirm_range;
            let confirmed = !(cfg.confirm_bodies || far)
                || l_shape
                || continued(&self.config, &self.previous, ego_pose, &c).is_some_and(|t| t.confirmed)
                || self.body_seen_here(ego_pose, &c);
            // A face track whose body the beams keep going through: tracked, not reported.
            let through = self.seen_through(ego_pose, &c, &sc);
            let share = cfg.seen_through_share;
            let seen_through = share > 0.0 && through.0 >= cfg.seen_through_beams && through.0 >= share * through.1;
            // Where the grid could not judge every outline of this place: tracked, not reported
            // (a vehicle coming in from the edge is reported once its place is inside).
            let at_edge = self.undecided_at_edge(inputs, ego_pose, &c);
            let reported = confirmed && !seen_through && !at_edge;
            let decided = !at_edge;
            let sighting =
                Sighting { pose: c.pose, loaded: c.loaded, confirmed, reported, ends_pending: false, through, decided };
            if !reported {
                if !confirmed {
                    stats.withheld += 1;
                } else if seen_through {
                    stats.seen_through += 1;
                } else {
                    stats.grid_edge += 1;
                }
                if self.sightings.len() < self.sightings.capacity() {
                    self.sightings.push(sighting);
                }
                continue;
            }
            let detection = self.detection(inputs, ego_pose, i, &c);
            if out.detections.push(detection).is_err() {
                stats.overflow += 1;
            } else {
                self.scores[i].verified = true;
                if self.sightings.len() < self.sightings.capacity() {
                    self.sightings.push(sighting);
                }
            }
        }
        stats.detections = out.detections.len();
        stats
    }

    /// Whether another scored candidate than the `i`-th, turned by more than 45° (mod π) against
    /// it with its centre within `suppression_radius`, passes `threshold` and `min_support` on at
    /// least `new_track_rival_share` of its net evidence: the same beams explained by the other
    /// outline (`new_track_rival_share`). Never for a candidate a supporting scan sees from
    /// within `new_track_rival_range`.
    fn turned_rival(&self, inputs: &[ScanInput<'_>], i: usize) -> bool {
        let cfg = &self.config;
        let me = &self.scores[i];
        let c = &inputs[me.scan].candidates.candidates[me.candidate];
        let nearest_view = inputs
            .iter()
            .enumerate()
            .filter(|(s, _)| me.contributors & (1 << s) != 0)
            .map(|(_, input)| (c.pose.x - input.points.sensor_pose.x).hypot(c.pose.y - input.points.sensor_pose.y))
            .fold(f64::INFINITY, f64::min);
        if nearest_view <= cfg.new_track_rival_range {
            return false;
        }
        self.scores.iter().enumerate().any(|(j, o)| {
            if j == i || o.identity < cfg.threshold || o.support < cfg.min_support || o.net < cfg.new_track_rival_share * me.net {
                return false;
            }
            let r = &inputs[o.scan].candidates.candidates[o.candidate];
            self.same_place(&r.pose, &c.pose) && heading_gap_mod_pi(r.pose.theta, c.pose.theta) > std::f64::consts::FRAC_PI_4
        })
    }

    /// Whether candidate `c`'s outline is not decided (`whole_place_in_grid`): some scored
    /// outline with its centre within `suppression_radius` of `c`'s (`c` itself included)
    /// reaches past the grid's edge, where the grid could not judge it, and `c` continues no
    /// track whose outline was chosen where the grid judged them all.
    fn undecided_at_edge(&self, inputs: &[ScanInput<'_>], ego_pose: &Pose2, c: &VehicleCandidate) -> bool {
        if !self.config.whole_place_in_grid {
            return false;
        }
        let rival_past_edge = self.scores.iter().any(|o| {
            let r = &inputs[o.scan].candidates.candidates[o.candidate];
            // Unscored (refused for their size) outlines are no rivals.
            let scored = o.support > 0.0 || o.against > 0.0;
            scored && !o.inside_grid && self.same_place(&r.pose, &c.pose)
        });
        rival_past_edge && !continued(&self.config, &self.previous, ego_pose, c).is_some_and(|t| t.decided)
    }

    /// Whether two outlines (ego frame) are of the same vehicle: centres within
    /// `suppression_radius`.
    fn same_place(&self, a: &Pose2, b: &Pose2) -> bool {
        (a.x - b.x).hypot(a.y - b.y) < self.config.suppression_radius
    }

    fn detection(&self, inputs: &[ScanInput<'_>], ego_pose: &Pose2, best: usize, c: &VehicleCandidate) -> Detection {
        // Inverse-variance average over candidates that describe the same rectangle.
        let (mut wx, mut wy, mut wsum) = (0.0, 0.0, 0.0);
        let (mut hs, mut hc, mut hsum) = (0.0, 0.0, 0.0);
        let mut contributors = 0u32;
        for sc in &self.scores {
            if sc.identity < self.config.threshold {
                continue;
            }
            let o = &inputs[sc.scan].candidates.candidates[sc.candidate];
            let same = o.loaded == c.loaded
                && (o.pose.x - c.pose.x).hypot(o.pose.y - c.pose.y) < self.config.refine_radius
                && wrap_angle(2.0 * (o.pose.theta - c.pose.theta)).abs() < 2.0 * self.config.refine_heading;
            if !same {
                continue;
            }
            contributors |= sc.contributors;
            let w = 1.0 / (o.position_sigma as f64).max(1e-3).powi(2);
            wx += w * o.pose.x;
            wy += w * o.pose.y;
            wsum += w;
            // Average headings modulo π (front/back twins agree).
            let wh = 1.0 / (o.heading_sigma as f64).max(1e-4).powi(2);
            let d = wrap_angle(2.0 * (o.pose.theta - c.pose.theta)) / 2.0;
            hs += wh * d.sin();
            hc += wh * d.cos();
            hsum += wh;
        }
        let sc = &self.scores[best];
        let pose = Pose2::new(wx / wsum, wy / wsum, wrap_angle(c.pose.theta + hs.atan2(hc)));
        let (mx, my) = to_map(ego_pose, pose.x, pose.y);
        let map_pose = Pose2::new(mx, my, wrap_angle(ego_pose.theta + pose.theta));
        let mut d = Detection {
            pose,
            map_pose,
            position_sigma: (1.0 / wsum).sqrt() as f32,
            heading_sigma: (1.0 / hsum).sqrt() as f32,
            identity: sc.identity as f32,
            loaded: c.loaded,
            heading_resolved: 0,
            reserved: 0,
            ..Default::default()
        };
        for (s, input) in inputs.iter().enumerate() {
            if contributors & (1 << s) != 0 {
                let _ = d.contributors.push(input.points.header.vehicle_id);
            }
        }
        d
    }
}

#[cfg(test)]
mod tests;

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
