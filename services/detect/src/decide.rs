//! The decision: which of the frame's scored candidates are vehicles, and where. It weighs a
//! frame's evidence (`evidence`: beams and grid) with what the hall is known to be
//! (`static_map`: the map and the remembered structures) and what earlier frames showed
//! (`track`, `places`), in one pass over the candidates best first:
//!
//! 1. **Rank** by net evidence: support − `against_weight` · against, times the grid term, the
//!    shape's weight, how well the side seen fits the outline's length, and `track_weight` for a
//!    candidate continuing a track (the track prior).
//! 2. **Judge** each candidate above `threshold` and `min_support` in that order: a side seen
//!    empty (noted as a refusal), a refusal there before, a place already taken (non-maximum
//!    suppression), the rules for a face that would start a track (support, body seen through,
//!    a turned rival, a turned track nearby), an occluded side seen by one scan only, its ends
//!    (`end_check`), the static map. A vehicle passing all of them is reported, or tracked but
//!    withheld: a face track the beams keep going through, a place the grid could not judge
//!    whole.
//! 3. **Pose**: the reported vehicle's pose is the inverse-variance average of the candidates
//!    that describe the same rectangle.
//!
//! Every outcome is counted in [`VerifyStats`]; every vehicle reported or withheld is handed to
//! the track memory as a sighting.

use swarm_schemas::{wrap_angle, CandidateShape, Detection, DetectionSet, Pose2, VehicleCandidate};

use crate::evidence::FrameEvidence;
use crate::geometry::{heading_gap_mod_pi, to_map, Rect};
use crate::places::PlaceMemories;
use crate::static_map::HallPrior;
use crate::track::{Sighting, TrackMemory};
use crate::{ScanInput, VerifyConfig, VerifyStats};

/// One frame's decision over the verifier's parts, borrowed for the frame.
pub(crate) struct Decision<'v> {
    pub(crate) config: &'v VerifyConfig,
    pub(crate) evidence: &'v mut FrameEvidence,
    pub(crate) hall: &'v HallPrior,
    pub(crate) tracks: &'v mut TrackMemory,
    pub(crate) places: &'v mut PlaceMemories,
    /// The frame's number, for the place memories.
    pub(crate) frame: u64,
}

impl Decision<'_> {
    /// Ranks the scored candidates best first (step 1).
    pub(crate) fn rank(&mut self, ego_pose: &Pose2, inputs: &[ScanInput<'_>]) {
        // Best first by net evidence, so that of overlapping outlines the one explaining the
        // most beams with the fewest contradictions wins.
        let w = self.config.against_weight;
        let shape_weight = self.config.shape_weight;
        let track = self.config.track_weight;
        for i in 0..self.evidence.scores.len() {
            let sc = self.evidence.scores[i];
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
            let continues = net > 0.0 && self.tracks.seen_before(ego_pose, c);
            if continues {
                net *= track;
            }
            self.evidence.scores[i].net = net;
            self.evidence.scores[i].continues_track = continues;
        }
        // Unstable sort: the stable one allocates; the index tie-break keeps it deterministic.
        self.evidence
            .scores
            .sort_unstable_by(|a, b| b.net.total_cmp(&a.net).then((a.scan, a.candidate).cmp(&(b.scan, b.candidate))));
    }

    /// Judges the ranked candidates (steps 2 and 3) and writes the vehicles reported to `out`.
    pub(crate) fn decide(&mut self, ego_pose: &Pose2, inputs: &[ScanInput<'_>], out: &mut DetectionSet, stats: &mut VerifyStats) {
        let cfg = self.config;
        for i in 0..self.evidence.scores.len() {
            let sc = self.evidence.scores[i];
            if sc.identity < cfg.threshold || sc.support < cfg.min_support {
                continue;
            }
            let c = inputs[sc.scan].candidates.candidates[sc.candidate];
            if cfg.empty_side_beams > 0 && sc.empty_side >= cfg.empty_side_beams {
                stats.empty_side += 1;
                self.places.note_refusal(ego_pose, &c, &sc, self.frame);
                continue;
            }
            if self.places.refused_before(ego_pose, &c, self.frame) {
                stats.refused_before += 1;
                continue;
            }
            let taken = out.detections.iter().any(|d| self.same_place(&d.pose, &c.pose))
                || self.tracks.sightings().iter().any(|s| !s.reported && !s.ends_pending && self.same_place(&s.pose, &c.pose));
            if taken {
                continue;
            }
            let mut sc = sc;
            if sc.net <= 0.0 {
                sc.continues_track = self.tracks.seen_before(ego_pose, &c);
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
            if new_face && cfg.new_track_conflict && self.tracks.turned_track_nearby(ego_pose, &c) {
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
                self.evidence.judge_ends(inputs, &c, &mut sc);
                // An L-shape's corner and one end seen past, the rest hidden by vehicles verified
                // this frame: vehicles parked side by side hide each other's far ends. (A box
                // partly behind a vehicle passes too; a recording without vehicles never does.)
                let l_shape = c.shape == CandidateShape::LShape as u8;
                if !sc.ends_seen && l_shape && sc.corners_past == 1 && cfg.behind_vehicles {
                    let mut vehicles = [Rect::default(); 16];
                    let mut n = 0;
                    for v in self.evidence.scores.iter().filter(|v| v.verified) {
                        if let Some(slot) = vehicles.get_mut(n) {
                            *slot = Rect::of(&inputs[v.scan].candidates.candidates[v.candidate], cfg.margin_tolerance);
                            n += 1;
                        }
                    }
                    if n > 0 {
                        let hidden = self.evidence.occluded_by_other_than(inputs, &c, &sc, &vehicles[..n]);
                        sc.ends_seen = hidden as f64 <= cfg.occluded_share * sc.support;
                    }
                }
            }
            self.evidence.scores[i] = sc;
            if cfg.end_check && sc.side_continues && !sc.ends_seen {
                stats.side_continues += 1;
                continue;
            }
            if cfg.end_check && cfg.ends_seen_required && !sc.ends_seen && !sc.continues_track {
                stats.ends_unseen += 1;
                // One free end seen: tracked unreported, a vehicle once it moves.
                let pending = cfg.moving_ends_unseen && sc.corners_past == 1;
                if pending {
                    let s = Sighting {
                        pose: c.pose,
                        loaded: c.loaded,
                        reported: false,
                        ends_pending: true,
                        through: (0.0, 0.0),
                        decided: !self.undecided_at_edge(inputs, ego_pose, &c),
                    };
                    self.tracks.sight(s);
                }
                continue;
            }
            let sensor = (inputs[0].points.sensor_pose.x, inputs[0].points.sensor_pose.y);
            if self.hall.has_prior() && self.hall.on_static_map(ego_pose, sensor, &c) {
                stats.on_static_map += 1;
                continue;
            }
            // A face track whose body the beams keep going through: tracked, not reported.
            let through = self.tracks.seen_through(ego_pose, &c, &sc);
            let share = cfg.seen_through_share;
            let seen_through = share > 0.0 && through.0 >= cfg.seen_through_beams && through.0 >= share * through.1;
            // Where the grid could not judge every outline of this place: tracked, not reported
            // (a vehicle coming in from the edge is reported once its place is inside).
            let at_edge = self.undecided_at_edge(inputs, ego_pose, &c);
            let reported = !seen_through && !at_edge;
            let decided = !at_edge;
            let sighting = Sighting { pose: c.pose, loaded: c.loaded, reported, ends_pending: false, through, decided };
            if !reported {
                if seen_through {
                    stats.seen_through += 1;
                } else {
                    stats.grid_edge += 1;
                }
                self.tracks.sight(sighting);
                continue;
            }
            let detection = self.detection(inputs, ego_pose, i, &c);
            if out.detections.push(detection).is_err() {
                stats.overflow += 1;
            } else {
                self.evidence.scores[i].verified = true;
                self.tracks.sight(sighting);
            }
        }
    }

    /// Whether another scored candidate than the `i`-th, turned by more than 45° (mod π) against
    /// it with its centre within `suppression_radius`, passes `threshold` and `min_support` on at
    /// least `new_track_rival_share` of its net evidence: the same beams explained by the other
    /// outline (`new_track_rival_share`). Never for a candidate a supporting scan sees from
    /// within `new_track_rival_range`.
    fn turned_rival(&self, inputs: &[ScanInput<'_>], i: usize) -> bool {
        let cfg = &self.config;
        let me = &self.evidence.scores[i];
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
        self.evidence.scores.iter().enumerate().any(|(j, o)| {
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
        let rival_past_edge = self.evidence.scores.iter().any(|o| {
            let r = &inputs[o.scan].candidates.candidates[o.candidate];
            // Unscored (refused for their size) outlines are no rivals.
            let scored = o.support > 0.0 || o.against > 0.0;
            scored && !o.inside_grid && self.same_place(&r.pose, &c.pose)
        });
        rival_past_edge && !self.tracks.continued(ego_pose, c).is_some_and(|t| t.decided)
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
        for sc in &self.evidence.scores {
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
        let sc = &self.evidence.scores[best];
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
