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

//!
//! The verifier's parts, one concept each:
//! - `evidence`: one frame's evidence (the fused grid, every beam's ray, each candidate's score);
//! - `static_map`: what the hall is known to be (the map, and the frame's structures);
//! - cross-frame memory: `track` (the vehicles of earlier frames), `structures` (the long
//!   sides seen), `places` (refusals);
//! - `decide`: the decision, which weighs the three.
//!
//! [`Verifier`] owns them and runs a frame: [`Verifier::verify`], then [`Verifier::remember`].

mod config;
mod decide;
mod evidence;
pub mod gate;
mod geometry;
mod grid;
mod places;
mod static_map;
mod structures;
mod track;

pub use config::VerifyConfig;
pub use evidence::{CandidateScore, GridEvidence};
pub use geometry::rebase;
pub use grid::{CellBox, GridConfig, LocalGrid, OccupancyGrid};
pub use static_map::MapSegment;

use decide::Decision;
use evidence::FrameEvidence;
use places::PlaceMemories;
use static_map::HallPrior;
use structures::StructureMemory;
use track::TrackMemory;

use swarm_map::OccupancyMap;
use swarm_schemas::{CandidateSet, DetectionSet, PointScan, Pose2, MAX_CONTRIBUTORS};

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

/// The verifier: its parts (see the crate docs), allocated once.
pub struct Verifier {
    config: VerifyConfig,
    /// The frame's evidence.
    evidence: FrameEvidence,
    /// The map, and the frame's structures.
    hall: HallPrior,
    /// The vehicles of earlier frames.
    tracks: TrackMemory,
    /// The long sides seen in earlier frames.
    structures: StructureMemory,
    /// Refusals.
    places: PlaceMemories,
    /// Frames remembered so far.
    frame: u64,
}

impl Verifier {
    /// A verifier with its grid and buffers for up to [`MAX_CONTRIBUTORS`] scans.
    pub fn new(config: VerifyConfig) -> Self {
        Self {
            config,
            evidence: FrameEvidence::new(config),
            hall: HallPrior::new(config),
            tracks: TrackMemory::new(config),
            structures: StructureMemory::new(config),
            places: PlaceMemories::new(config),
            frame: 0,
        }
    }

    /// Parameters.
    pub fn config(&self) -> &VerifyConfig {
        &self.config
    }

    /// The fused grid of the last verification (cells are evaluated when read).
    pub fn grid(&mut self) -> &mut LocalGrid {
        &mut self.evidence.grid
    }

    /// Evidence of every candidate of the last verification.
    pub fn scores(&self) -> &[CandidateScore] {
        &self.evidence.scores
    }

    /// Grid cells around and inside a candidate's outline, by state, in the last verification's
    /// grid.
    pub fn grid_evidence(&mut self, c: &swarm_schemas::VehicleCandidate) -> GridEvidence {
        self.evidence.grid_evidence(c)
    }

    /// The static map prior (map frame): a candidate whose outline lies on it for at least
    /// `static_map_share` is a piece of the hall, not a vehicle. An extension of the seed's
    /// single-frame method: a vehicle localises in a map of the hall anyway, and one view cannot
    /// tell a partly hidden rack corner from a vehicle's. Empty: no prior.
    pub fn set_static_map(&mut self, segments: &[MapSegment]) {
        self.hall.set_segments(segments);
    }

    /// The static map prior from an occupancy map (map frame; its occupied cells play the
    /// segments' part). `None`: none.
    pub fn set_static_grid(&mut self, map: Option<&OccupancyMap>) {
        self.hall.set_grid(map);
    }

    /// Fuses `inputs` (the ego scan first, then merged foreign scans) and writes the verified
    /// vehicles to `out`. `ego_pose` is the ego's map pose, for [`swarm_schemas::Detection::map_pose`].
    pub fn verify(&mut self, ego_pose: &Pose2, inputs: &[ScanInput<'_>], out: &mut DetectionSet) -> VerifyStats {
        let mut stats = VerifyStats::default();
        let used = inputs.len().min(MAX_CONTRIBUTORS);
        stats.ignored_scans = inputs.len() - used;
        out.detections.clear();
        self.tracks.begin_frame();
        self.places.begin_frame();
        let Some(first) = inputs.first() else {
            out.merged_scans = 0;
            return stats;
        };
        out.header = first.points.header;

        self.hall.begin_frame(ego_pose);
        // The ego's scan, and the foreign ones the map does not contradict.
        let mut kept = [*first; MAX_CONTRIBUTORS];
        let mut n = 1;
        for (s, input) in inputs.iter().enumerate().take(used).skip(1) {
            if self.hall.seen_through_map(ego_pose, input.points) {
                stats.through_map += 1;
                stats.through_map_inputs |= 1 << s;
            } else {
                kept[n] = *input;
                n += 1;
            }
        }
        let inputs = &kept[..n];
        out.merged_scans = n.saturating_sub(1) as u32;
        self.evidence.fuse(inputs);
        self.structures.take(inputs.iter().map(|i| i.candidates));
        self.structures.forget_seen_through(&mut self.evidence.grid, ego_pose, self.frame);
        self.structures.lend_to(&mut self.hall, ego_pose, self.frame);
        self.evidence.score_all(inputs, &mut stats);

        let mut decision = Decision {
            config: &self.config,
            evidence: &mut self.evidence,
            hall: &self.hall,
            tracks: &mut self.tracks,
            places: &mut self.places,
            frame: self.frame,
        };
        decision.rank(ego_pose, inputs);
        decision.decide(ego_pose, inputs, out, &mut stats);
        stats.detections = out.detections.len();
        stats
    }

    /// Keeps the vehicles of `out` (verified at `ego_pose`) for the next frame's ranking, and
    /// those the last verification tracked but withheld, with the frame's structures and
    /// places. A set `verify` did not write counts as vehicles reported.
    pub fn remember(&mut self, ego_pose: &Pose2, out: &DetectionSet) {
        self.frame += 1;
        self.structures.remember(ego_pose, self.frame);
        self.tracks.remember(ego_pose, out);
        self.places.remember(self.frame);
    }
}

#[cfg(test)]
mod tests;
