//! Refusal memory: where a candidate was refused for a side seen empty (`empty_side_beams`), the
//! object stood that had no body there. Seen again a moment later from straight ahead — where a
//! vehicle's sides are in its front's shadow and no view can tell a box's face from a vehicle's
//! front — it is the same object, so for `refusal_frames` frames the same outline there is
//! refused too. Another outline at the same place (a vehicle's right size after its wrong one
//! was refused) is judged afresh.

use swarm_schemas::{Pose2, VehicleCandidate};

use crate::geometry::{heading_gap_mod_pi, to_map};
use crate::{CandidateScore, Verifier};

/// Refusals the memory holds at most; the oldest give way.
pub(crate) const REFUSAL_CAPACITY: usize = 64;

/// Where a candidate was refused (map frame) and in which frame.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Refusal {
    x: f64,
    y: f64,
    theta: f64,
    loaded: u8,
    frame: u64,
}

impl Refusal {
    /// The same outline at about the same place: centre within `radius`, the same size and the
    /// heading within `heading` (mod π). Another outline there is another hypothesis of what
    /// stands there (a vehicle's right size after its wrong one was refused).
    fn same(&self, other: &Refusal, radius: f64, heading: f64) -> bool {
        self.loaded == other.loaded
            && (self.x - other.x).hypot(self.y - other.y) <= radius
            && heading_gap_mod_pi(self.theta, other.theta) <= heading
    }
}

impl Verifier {
    /// Notes that candidate `c` (ego frame at `ego_pose`) was refused for a side seen empty, for
    /// [`Verifier::remember`] to keep — when the beams through that side went deeper than
    /// `margin_tolerance` into the outline (`CandidateScore::empty_side_deep`): a vehicle a few
    /// centimetres smaller than its outline, seen close by, has its right outline's corner
    /// clipped by many beams; that one view's refusal must not last.
    pub(crate) fn note_refusal(&mut self, ego_pose: &Pose2, c: &VehicleCandidate, score: &CandidateScore) {
        let full = self.refusals_pending.len() == self.refusals_pending.capacity();
        if self.config.refusal_frames == 0 || score.empty_side_deep < self.config.empty_side_beams || full {
            return;
        }
        let refusal = self.refusal_of(ego_pose, c);
        self.refusals_pending.push(refusal);
    }

    /// Candidate `c` (ego frame at `ego_pose`) as a refusal of this frame (map frame).
    fn refusal_of(&self, ego_pose: &Pose2, c: &VehicleCandidate) -> Refusal {
        let (x, y) = to_map(ego_pose, c.pose.x, c.pose.y);
        Refusal { x, y, theta: c.pose.theta + ego_pose.theta, loaded: c.loaded, frame: self.frame }
    }

    /// Whether candidate `c` (ego frame at `ego_pose`) is the outline of one refused for a side
    /// seen empty in the last `refusal_frames` frames: the same size, its centre within
    /// `suppression_radius` (the same object) and its heading within `track_still_heading`
    /// (mod π) of that one.
    pub(crate) fn refused_before(&self, ego_pose: &Pose2, c: &VehicleCandidate) -> bool {
        let frames = self.config.refusal_frames as u64;
        if frames == 0 {
            return false;
        }
        let this = self.refusal_of(ego_pose, c);
        let (radius, heading) = (self.config.suppression_radius, self.config.track_still_heading);
        self.refusals.iter().any(|r| self.frame < r.frame + frames && r.same(&this, radius, heading))
    }

    /// Keeps this frame's refusals (one near a kept one refreshes it) and lets those older than
    /// `refusal_frames` go.
    pub(crate) fn remember_refusals(&mut self) {
        let frames = self.config.refusal_frames as u64;
        let now = self.frame;
        self.refusals.retain(|r| now < r.frame + frames);
        let (radius, heading) = (self.config.suppression_radius, self.config.track_still_heading);
        for k in 0..self.refusals_pending.len() {
            let new = self.refusals_pending[k];
            if let Some(r) = self.refusals.iter_mut().find(|r| r.same(&new, radius, heading)) {
                *r = new;
            } else if self.refusals.len() < REFUSAL_CAPACITY {
                self.refusals.push(new);
            } else if let Some(r) = self.refusals.iter_mut().min_by_key(|r| r.frame) {
                *r = new;
            }
        }
        self.refusals_pending.clear();
    }
}
