//! Place memories: outlines (map frame) remembered for some frames where they stood.
//!
//! - **Refusals**: where a candidate was refused for a side seen empty (`empty_side_beams`), the
//!   object stood that had no body there. Seen again a moment later from straight ahead — where
//!   a vehicle's sides are in its front's shadow and no view can tell a box's face from a
//!   vehicle's front — it is the same object, so for `refusal_frames` frames the same outline
//!   there is refused too. Another outline at the same place (a vehicle's right size after its
//!   wrong one was refused) is judged afresh.
//!
//! Cross-frame memory: the decision asks it ([`PlaceMemories::refused_before`]); it learns from
//! the decision's refusals.

use swarm_schemas::{Pose2, VehicleCandidate};

use crate::geometry::{heading_gap_mod_pi, to_map};
use crate::{CandidateScore, VerifyConfig};

/// Places one memory holds at most; the oldest give way.
pub(crate) const PLACE_CAPACITY: usize = 64;

/// An outline (map frame) and the frame it was seen in.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Place {
    x: f64,
    y: f64,
    theta: f64,
    loaded: u8,
    frame: u64,
}

impl Place {
    /// Candidate `c` (ego frame at `ego_pose`) in the map frame, seen in `frame`.
    fn of(ego_pose: &Pose2, c: &VehicleCandidate, frame: u64) -> Place {
        let (x, y) = to_map(ego_pose, c.pose.x, c.pose.y);
        Place { x, y, theta: c.pose.theta + ego_pose.theta, loaded: c.loaded, frame }
    }

    /// The same outline at about the same place: centre within `radius`, the same size and the
    /// heading within `heading` (mod π). Another outline there is another hypothesis of what
    /// stands there.
    fn same(&self, other: &Place, radius: f64, heading: f64) -> bool {
        self.loaded == other.loaded
            && (self.x - other.x).hypot(self.y - other.y) <= radius
            && heading_gap_mod_pi(self.theta, other.theta) <= heading
    }
}

/// Places kept for `frames` frames, and those noted in the frame under way; both allocated once.
#[derive(Debug)]
pub(crate) struct PlaceMemory {
    kept: Vec<Place>,
    pending: Vec<Place>,
}

impl PlaceMemory {
    pub(crate) fn new() -> Self {
        Self { kept: Vec::with_capacity(PLACE_CAPACITY), pending: Vec::with_capacity(PLACE_CAPACITY) }
    }

    /// Notes a place of the frame under way (dropped when the frame's notes are full).
    fn note(&mut self, place: Place) {
        if self.pending.len() < self.pending.capacity() {
            self.pending.push(place);
        }
    }

    /// Forgets the notes of the frame under way.
    pub(crate) fn clear_pending(&mut self) {
        self.pending.clear();
    }

    /// Whether the memory keeps `place` from the last `frames` frames (see [`Place::same`]).
    fn holds(&self, place: &Place, frames: u64, radius: f64, heading: f64) -> bool {
        self.kept.iter().any(|p| place.frame < p.frame + frames && p.same(place, radius, heading))
    }

    /// Keeps the frame's notes (one near a kept place refreshes it) and lets places older than
    /// `frames` go.
    fn keep(&mut self, now: u64, frames: u64, radius: f64, heading: f64) {
        self.kept.retain(|p| now < p.frame + frames);
        for k in 0..self.pending.len() {
            let new = self.pending[k];
            if let Some(p) = self.kept.iter_mut().find(|p| p.same(&new, radius, heading)) {
                *p = new;
            } else if self.kept.len() < PLACE_CAPACITY {
                self.kept.push(new);
            } else if let Some(p) = self.kept.iter_mut().min_by_key(|p| p.frame) {
                *p = new;
            }
        }
        self.pending.clear();
    }
}

/// The refusals.
#[derive(Debug)]
pub(crate) struct PlaceMemories {
    config: VerifyConfig,
    /// Where candidates were refused for a side seen empty (map frame).
    refusals: PlaceMemory,
}

impl PlaceMemories {
    /// The memory empty.
    pub(crate) fn new(config: VerifyConfig) -> Self {
        Self { config, refusals: PlaceMemory::new() }
    }

    /// Forgets the notes of the frame under way (a frame starts).
    pub(crate) fn begin_frame(&mut self) {
        self.refusals.clear_pending();
    }

    /// The same outline: centre within `suppression_radius` (the same object), heading within
    /// `track_still_heading` (mod π).
    fn place_match(&self) -> (f64, f64) {
        (self.config.suppression_radius, self.config.track_still_heading)
    }

    /// Notes that candidate `c` (ego frame at `ego_pose`) was refused for a side seen empty in
    /// `frame`, for [`PlaceMemories::remember`] to keep — when the beams through that side went deeper than
    /// `margin_tolerance` into the outline (`CandidateScore::empty_side_deep`): a vehicle a few
    /// centimetres smaller than its outline, seen close by, has its right outline's corner
    /// clipped by many beams; that one view's refusal must not last.
    pub(crate) fn note_refusal(&mut self, ego_pose: &Pose2, c: &VehicleCandidate, score: &CandidateScore, frame: u64) {
        if self.config.refusal_frames > 0 && score.empty_side_deep >= self.config.empty_side_beams {
            self.refusals.note(Place::of(ego_pose, c, frame));
        }
    }

    /// Whether candidate `c` (ego frame at `ego_pose`, seen in `frame`) is the outline of one
    /// refused for a side seen empty in the last `refusal_frames` frames.
    pub(crate) fn refused_before(&self, ego_pose: &Pose2, c: &VehicleCandidate, frame: u64) -> bool {
        let (radius, heading) = self.place_match();
        let frames = self.config.refusal_frames as u64;
        frames > 0 && self.refusals.holds(&Place::of(ego_pose, c, frame), frames, radius, heading)
    }

    /// Keeps this frame's refusals (seen in `frame`) and lets old ones go.
    pub(crate) fn remember(&mut self, frame: u64) {
        let (radius, heading) = self.place_match();
        self.refusals.keep(frame, self.config.refusal_frames as u64, radius, heading);
    }
}
